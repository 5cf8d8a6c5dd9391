"""The paper's section 5 for every controller, as one Markdown report with PNGs.

Sections (paper figure numbers): training curves (5-7); experiment I on the
Figure 2 sector: success and crossing time vs lambda (8-9), actions by
distance for lambda = 20 vs 10 (10), success vs the entry speed of aircraft
ID 5 (11); experiment II: 2..6 entry routes (12-14); experiment III: one random
aircraft blocked, with the paper's one-sided Z-test (Eq. 29); and the
coefficient-of-variation curves that justify the sample sizes (Part III ch. 3),
computed on the training distribution, which also gives each controller's
section 5.1 figures.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
from uam_baselines.compare import PAPER, _md_table, display_name, summary_table
from uam_baselines.plots import _plt, color, plot_action_distribution
from uam_baselines.runner import Condition, run_conditions
from uam_baselines.zoo import CONTROLLERS, PRETRAINED

from uam.metrics import cv_curve, mcnemar_test, summarize, z_test_proportion
from uam.scenario import traffic_preset

__all__ = ["ExperimentPlan", "run_experiments"]


@dataclass(frozen=True)
class ExperimentPlan:
    """How many episodes each part flies (defaults: the full report)."""

    lambdas: tuple[int, ...] = tuple(range(5, 21))
    lambda_episodes: int = 300
    speeds: tuple[float, ...] = (30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0)
    speed_episodes: int = 300
    routes: tuple[int, ...] = (2, 3, 4, 5, 6)
    route_episodes: int = 300
    blocked_episodes: int = 1000
    baseline_episodes: int = 6000
    seed: int = 2023

    @classmethod
    def quick(cls) -> ExperimentPlan:
        return cls(
            lambdas=(5, 10, 15, 20),
            lambda_episodes=40,
            speeds=(30.0, 60.0, 90.0),
            speed_episodes=40,
            routes=(2, 4, 6),
            route_episodes=40,
            blocked_episodes=100,
            baseline_episodes=200,
        )


def run_experiments(
    out_dir: str | Path,
    controllers: Sequence[str],
    plan: ExperimentPlan | None = None,
    workers: int | None = None,
    backend: str = "local",
    progress: bool = True,
    training_logs: dict[str, Path] | None = None,
) -> dict:
    plan = plan or ExperimentPlan()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    fig2 = traffic_preset("figure2")
    train = traffic_preset("training")
    conds: list[Condition] = []
    conds += [Condition(replace(train), plan.seed, plan.baseline_episodes, label="baseline")]
    conds += [
        Condition(
            replace(fig2, inter_arrival_mean=float(lam)), plan.seed + 1, plan.lambda_episodes, label=f"lambda={lam}"
        )
        for lam in plan.lambdas
    ]
    conds += [
        Condition(fig2, plan.seed + 2, plan.speed_episodes, entry_speed=(4, v), label=f"speed={v:g}")
        for v in plan.speeds
    ]
    conds += [
        Condition(replace(train, n_routes_choices=(k,)), plan.seed + 3, plan.route_episodes, label=f"routes={k}")
        for k in plan.routes
    ]
    conds += [Condition(train, plan.seed + 4, plan.blocked_episodes, blocked="random", label="blocked")]
    if 10 not in plan.lambdas:
        conds += [
            Condition(replace(fig2, inter_arrival_mean=10.0), plan.seed + 1, plan.lambda_episodes, label="lambda=10")
        ]
    if 20 not in plan.lambdas:
        conds += [Condition(fig2, plan.seed + 1, plan.lambda_episodes, label="lambda=20")]
    results = run_conditions(
        list(controllers), conds, workers=workers, backend=backend, progress=progress, desc="experiments"
    )
    by = {
        c.label: {n: [r for r in recs if r["controller"] == n] for n in controllers} for c, recs in zip(conds, results)
    }
    report: list[str] = [
        "# The paper's results section, for every controller",
        "",
        f"Controllers: {', '.join(display_name(c) for c in controllers)}. Every controller flies "
        "the same seeded scenarios in each condition (paired). Success rates carry 95 % Wilson "
        "intervals; crossing time is the mean over aircraft of successful episodes.",
        "",
    ]
    figures: dict[str, str] = {}
    report += _training_section(out, controllers, training_logs, figures)
    report += _baseline_section(out, controllers, by["baseline"], plan, figures)
    report += _lambda_section(out, controllers, by, plan, figures)
    report += _speed_section(out, controllers, by, plan, figures)
    report += _routes_section(out, controllers, by, plan, figures)
    report += _blocked_section(controllers, by["blocked"], plan, by["baseline"])
    report += [f"_Generated in {time.time() - t0:.0f} s with {workers or 'all'} workers._", ""]
    (out / "report.md").write_text("\n".join(report))
    summary = {label: {n: summarize(v) for n, v in d.items() if v} for label, d in by.items()}
    (out / "results.json").write_text(json.dumps(summary, indent=2, default=float))
    _write_long_csv(out / "results.csv", summary)
    return {"summary": summary, "figures": figures, "seconds": time.time() - t0}


def _write_long_csv(path: Path, summary: dict) -> None:
    rows = []
    for cond, d in summary.items():
        for n, s in d.items():
            rows.append({"condition": cond, "controller": n, **s})
    if rows:
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


def _ci_plot(ax, xs, recs_by_x, name, i, metric):
    ys, lo, hi = [], [], []
    for recs in recs_by_x:
        s = summarize(recs)
        if metric == "success":
            ys.append(100 * s["success_rate"])
            lo.append(100 * s["success_ci_low"])
            hi.append(100 * s["success_ci_high"])
        else:
            ys.append(s["mean_crossing_time"])
    ax.plot(xs, ys, "-o", ms=3, color=color(name, i), label=display_name(name))
    if metric == "success":
        ax.fill_between(xs, lo, hi, color=color(name, i), alpha=0.12)


def _training_section(out, controllers, logs, figures) -> list[str]:
    given = dict(logs or {})
    logs = {}
    for name in controllers:
        entry = CONTROLLERS.get(name)
        if name not in given and entry and entry.stem and (PRETRAINED / f"{entry.stem}.evaluations.csv").exists():
            logs[name] = PRETRAINED / f"{entry.stem}.evaluations.csv"
    logs.update(given)  # the user's own runs last, drawn on top
    lines = ["## Training curves (paper Figures 5-7)", ""]
    if not logs:
        return lines + ["No training logs found.", ""]
    plt = _plt()
    fig, axes = plt.subplots(1, 3, figsize=(15, 4))
    own = [n for n in logs if n not in CONTROLLERS]
    for name, path in logs.items():
        i = own.index(name) if name in own else 0
        with open(path) as f:
            rows = list(csv.DictReader(f))
        x = np.array([int(r["timesteps"]) for r in rows]) / 1e6
        for ax, key, scale in zip(axes, ("success_rate", "mean_return", "mean_length"), (100, 1, 1)):
            ax.plot(
                x,
                [float(r[key]) * scale for r in rows],
                color=color(name, i),
                label=display_name(name),
                lw=1 if name in CONTROLLERS else 1.8,
            )
    axes[0].axhline(38.3, color="r", ls="--", lw=1, label="no controller (paper)")
    axes[0].axhline(100, color="g", ls="--", lw=1)
    axes[0].set_ylabel("success rate [%] (100 evaluation episodes)")
    axes[1].set_ylabel("mean episode return")
    axes[2].set_ylabel("mean episode length [steps]")
    axes[2].axhline(150, color="k", ls=":", lw=1, label="paper: ~150")
    for ax in axes:
        ax.set_xlabel("training steps [millions]")
    axes[0].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "training_curves.png", dpi=110)
    plt.close(fig)
    figures["training"] = "training_curves.png"
    lines += [
        "![training curves](training_curves.png)",
        "",
        "Paper: success quickly passes the no-controller 38 % and converges to ~99-100 %; the mean return "
        "rises from about -20 to about 90; the episode length settles near 150 steps. Decentralized runs "
        "report the sum of their local rewards, which is on another scale, and count aircraft-slot "
        "transitions as steps.",
        "",
    ]
    return lines


def _baseline_section(out, controllers, recs, plan, figures) -> list[str]:
    summaries = {n: summarize(recs[n]) for n in controllers}
    lines = [
        f"## Training distribution (paper section 5.1), {plan.baseline_episodes} episodes",
        "",
        _md_table(summary_table(summaries)),
        "",
        "Paper: PPO 99 % success, 46 s, ~11 % invalid actions, ~150 steps; no controller ~38 %, 72 s.",
        "",
    ]
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for i, n in enumerate(controllers):
        succ = [float(r["success"]) for r in recs[n]]
        ks, cv = cv_curve(succ)
        axes[0].plot(ks, cv, color=color(n, i), label=display_name(n))
        ct = [r["mean_crossing_time"] for r in recs[n] if r["success"]]
        ks, cv = cv_curve(ct)
        axes[1].plot(ks, cv, color=color(n, i), label=display_name(n))
    axes[0].set_title("CV of the success outcomes")
    axes[1].set_title("CV of the episode mean crossing time (successful episodes)")
    for ax in axes:
        ax.set_xlabel("episodes sampled")
        ax.set_ylabel("coefficient of variation sigma / mu")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "cv_curves.png", dpi=110)
    plt.close(fig)
    figures["cv"] = "cv_curves.png"
    lines += [
        "### Coefficient of variation (Part III ch. 3)",
        "",
        "![cv](cv_curves.png)",
        "",
        "Paper: the CV of the success rate stabilises after about 6k episodes, with or without the agent, "
        "and that of the crossing time after about 4k; hence 6000 episodes for section 5.1.",
        "",
    ]
    return lines


def _sweep_pair(out, controllers, by, xs, key, xlabel, title, fname, baseline_time=None) -> None:
    """Success (with CI band) and crossing time against a swept parameter."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for i, n in enumerate(controllers):
        recs = [by[key.format(x)][n] for x in xs]
        _ci_plot(axes[0], xs, recs, n, i, "success")
        _ci_plot(axes[1], xs, recs, n, i, "time")
    axes[0].set_ylabel("success rate [%]")
    axes[1].set_ylabel("mean crossing time [s]")
    if baseline_time is not None:
        axes[1].axhline(baseline_time, color="k", ls=":", lw=1)
    for ax in axes:
        ax.set_xlabel(xlabel)
    axes[0].legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(out / fname, dpi=110)
    plt.close(fig)


def _lambda_section(out, controllers, by, plan, figures) -> list[str]:
    xs = list(plan.lambdas)
    _sweep_pair(
        out,
        controllers,
        by,
        xs,
        "lambda={}",
        "Poisson parameter lambda [s]",
        f"Experiment I: Figure 2 sector (routes 7 and 9), {plan.lambda_episodes} episodes per point",
        "exp1_lambda.png",
        baseline_time=72,
    )
    acting = [n for n in controllers if any(r["n_actions"] for r in by["lambda=20"][n])]
    for lam in (20, 10):
        plot_action_distribution(
            {n: by[f"lambda={lam}"][n] for n in acting},
            out / f"exp1_actions_lambda{lam}.png",
            display_name,
            title=f"Commands by distance travelled, lambda = {lam}",
        )
    figures.update(lambda_="exp1_lambda.png")
    lines = [
        "## Experiment I: arrival rate (paper Figures 8-10)",
        "",
        "![lambda](exp1_lambda.png)",
        "",
        "Paper (Figure 8): an S-shaped success curve, roughly linear between lambda = 6 and 11 and reaching "
        "1 for lambda >= 14. (Figure 9): the crossing time falls linearly as lambda grows (72 s without "
        "commands).",
        "",
        "| controller | commands / ep, lambda 20 | slow-down share | commands / ep, lambda 10 | slow-down share |",
        "|---|---|---|---|---|",
    ]
    for n in acting:
        cells = []
        for lam in (20, 10):
            rs = by[f"lambda={lam}"][n]
            up = np.mean([sum(r["speed_up_by_distance"]) for r in rs])
            dn = np.mean([sum(r["slow_down_by_distance"]) for r in rs])
            cells += [f"{up + dn:.1f}", f"{100 * dn / (up + dn):.0f} %" if up + dn else "-"]
        lines.append(f"| {display_name(n)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "![actions 20](exp1_actions_lambda20.png)",
        "",
        "![actions 10](exp1_actions_lambda10.png)",
        "",
        "Paper (Figure 10, entry route only, valid commands): ~54 commands per episode with ~8 % slow-downs "
        "at lambda = 20; ~58 with ~24 % slow-downs at lambda = 10, concentrated in the first 900 m.",
        "",
    ]
    return lines


def _speed_section(out, controllers, by, plan, figures) -> list[str]:
    plt = _plt()
    xs = list(plan.speeds)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, n in enumerate(controllers):
        _ci_plot(ax, xs, [by[f"speed={x:g}"][n] for x in xs], n, i, "success")
    ax.set_xlabel("entry speed of aircraft ID 5 [m/s]")
    ax.set_ylabel("success rate [%]")
    ax.legend(fontsize=8)
    ax.set_title(f"Experiment I: Figure 2 sector, lambda = 20, {plan.speed_episodes} episodes per point")
    fig.tight_layout()
    fig.savefig(out / "exp1_entry_speed.png", dpi=110)
    plt.close(fig)
    figures["speed"] = "exp1_entry_speed.png"
    return [
        "### Entry speed of one aircraft (paper Figure 11)",
        "",
        "![speed](exp1_entry_speed.png)",
        "",
        "Paper: no loss for entry speeds <= 60 m/s; success falls roughly linearly above (>= 70 m/s hurts).",
        "",
    ]


def _routes_section(out, controllers, by, plan, figures) -> list[str]:
    xs = list(plan.routes)
    _sweep_pair(
        out,
        controllers,
        by,
        xs,
        "routes={}",
        "number of entry routes",
        f"Experiment II: random routes, lambda = 20, {plan.route_episodes} episodes per point",
        "exp2_routes.png",
    )
    lines = [
        "## Experiment II: number of entry routes (paper Figures 12-14)",
        "",
        "![routes](exp2_routes.png)",
        "",
        "Paper (Figure 12): success drops for 4-6 routes (not trained on) and already from 2 to 3. "
        "(Figure 13): crossing time grows with the route count, most from 2 to 3.",
        "",
    ]
    acting = [n for n in controllers if any(r["n_actions"] for r in by[f"routes={xs[0]}"][n])]
    for k in xs[:2]:
        plot_action_distribution(
            {n: by[f"routes={k}"][n] for n in acting},
            out / f"exp2_actions_routes{k}.png",
            display_name,
            title=f"Commands by distance travelled, {k} entry routes",
        )
        lines += [f"![actions {k} routes](exp2_actions_routes{k}.png)", ""]
    lines += [
        "Paper (Figure 14): slow-downs are 7.5 % of commands with 2 routes and ~16 % with 3; total commands "
        "per episode 53 -> 57.",
        "",
    ]
    figures["routes"] = "exp2_routes.png"
    return lines


def _blocked_section(controllers, recs, plan, baseline) -> list[str]:
    lines = [
        f"## Experiment III: one random aircraft ignores every command ({plan.blocked_episodes} episodes)",
        "",
        "One-sided Z-test for a proportion (Eq. 29), H1: success with the controller < p0. Two p0: the "
        "no-controller success on these same scenarios (blocking changes nothing without commands), and the "
        "paper's 0.383. McNemar's exact test pairs each controller with no controller on the same scenarios.",
        "",
        "| controller | success [95 % CI] | p0 (no controller, same scenarios) | Z | p-value | "
        "Z vs 0.383 | p-value | McNemar p vs none |",
        "|---|---|---|---|---|---|---|---|",
    ]
    if "none" in recs:
        p0 = summarize(recs["none"])["success_rate"]
    else:
        p0 = PAPER["none"]["success_rate"]
    for n in controllers:
        s = summarize(recs[n])
        n_ep = s["episodes"]
        z, pv = z_test_proportion(s["success_rate"], p0, n_ep) if 0 < p0 < 1 else (math.nan, math.nan)
        z2, pv2 = z_test_proportion(s["success_rate"], 0.383, n_ep)
        mc = (
            mcnemar_test([r["success"] for r in recs[n]], [r["success"] for r in recs["none"]])["p_value"]
            if "none" in recs
            else math.nan
        )
        lines.append(
            f"| {display_name(n)} | {100 * s['success_rate']:.1f} % [{100 * s['success_ci_low']:.1f}, "
            f"{100 * s['success_ci_high']:.1f}] | {p0:.3f} | {z:.2f} | {pv:.3g} | {z2:.2f} | {pv2:.3g} | "
            f"{mc:.3g} |"
        )
    lines += [
        "",
        "Paper: the PPO agent reached 0.30 on 100 episodes against p0 = 0.383, Z = -1.7, p = 0.0446: "
        "with one aircraft not responding, the agent made the sector less safe than no controller.",
        "",
    ]
    return lines
