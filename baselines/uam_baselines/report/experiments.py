"""The paper's section 5 for every controller, as one Markdown report with PNGs.

Sections (paper figure numbers): training curves (5-7); experiment I on the
Figure 2 sector: success and crossing time vs lambda (8-9), actions by
distance for lambda = 20 vs 10 (10), success vs the entry speed of aircraft
ID 5 (11); experiment II: 2..6 entry routes (12-14); experiment III: one random
aircraft blocked, with the paper's one-sided Z-test (Eq. 29); and the
coefficient-of-variation curves that justify the sample sizes (Part III ch. 3),
computed on the training distribution, which also gives each controller's
section 5.1 figures. Two more sections: "Training in minutes" (success against
training wall-clock for the paper and the fast recipe, from their
``evaluations.csv``) and "Across training seeds" (from ``seeds.json`` files of
``--seeds`` runs).

Every condition is made, and looked up again, through
:func:`uam_baselines.evaluation.paper.condition` / :func:`~uam_baselines.evaluation.paper.condition_label`;
every figure of the paper quoted comes from :data:`uam_baselines.evaluation.paper.FIGURES`.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uam.metrics import cv_curve, mcnemar_test, summarize, z_test_proportion
from uam.scenario import traffic_preset
from uam_baselines.controllers.registry import CONTROLLERS, PRETRAINED
from uam_baselines.evaluation import paper
from uam_baselines.evaluation.paper import condition, condition_label, num, pct
from uam_baselines.evaluation.runner import Condition, run_conditions
from uam_baselines.learn.seeds import across_runs, final_and_best, read_evaluations
from uam_baselines.report.compare import display_name, md_table, summary_table
from uam_baselines.report.plots import color, plot_action_distribution, pyplot

__all__ = ["ExperimentPlan", "run_experiments", "plan_conditions", "RECIPE_LOGS"]

RECIPE_LOGS = {
    "paper recipe": PRETRAINED / "recipes" / "paper_masked.evaluations.csv",
    "fast recipe": PRETRAINED / "recipes" / "fast_masked.evaluations.csv",
}
"""The default logs of "Training in minutes" (Masked PPO trained with each recipe), used when they exist."""

_LAMBDAS = paper.value("lambda_range")
_ROUTES = paper.value("routes_range")


@dataclass(frozen=True)
class ExperimentPlan:
    """How many episodes each part flies (defaults: the full report)."""

    lambdas: tuple[int, ...] = tuple(range(_LAMBDAS[0], _LAMBDAS[1] + 1))
    lambda_episodes: int = 300
    speeds: tuple[float, ...] = (30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0)
    speed_episodes: int = 300
    routes: tuple[int, ...] = tuple(range(_ROUTES[0], _ROUTES[1] + 1))
    route_episodes: int = 300
    blocked_episodes: int = 1000
    baseline_episodes: int = paper.value("cv_success_episodes")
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


def plan_conditions(plan: ExperimentPlan) -> list[Condition]:
    """The conditions ``plan`` flies, in report order, each made by :func:`uam_baselines.evaluation.paper.condition`:
    the training distribution, the lambda sweep, the entry speeds, the route counts, one aircraft
    blocked, and Figure 10's arrival rates if the sweep lacks them."""
    spec: list[tuple[str, object, int]] = [("baseline", None, plan.baseline_episodes)]
    spec += [("lambda", lam, plan.lambda_episodes) for lam in plan.lambdas]
    spec += [("speed", v, plan.speed_episodes) for v in plan.speeds]
    spec += [("routes", k, plan.route_episodes) for k in plan.routes]
    spec += [("blocked", None, plan.blocked_episodes)]
    spec += [("lambda", lam, plan.lambda_episodes) for lam in sorted(_fig10()) if lam not in plan.lambdas]
    return [condition(kind, v, seed=plan.seed, episodes=n) for kind, v, n in spec]


def _fig10() -> tuple[int, ...]:
    """The arrival rates of the paper's Figure 10 (lambda = 20, then 10)."""
    return tuple(paper.value("fig10_lambdas"))


def _at(by: dict, kind: str, value=None) -> dict:
    """The records of condition ``(kind, value)`` by controller."""
    return by[condition_label(kind, value)]


def run_experiments(
    out_dir: str | Path,
    controllers: Sequence[str],
    plan: ExperimentPlan | None = None,
    workers: int | None = None,
    backend: str = "local",
    progress: bool = True,
    training_logs: dict[str, Path] | None = None,
    recipe_logs: dict[str, Path] | None = None,
    seed_summaries: dict[str, Path] | None = None,
) -> dict:
    """Fly ``plan`` for ``controllers`` and write ``report.md``, its PNGs, ``results.json`` and
    ``results.csv`` into ``out_dir``.

    ``training_logs``: extra ``evaluations.csv`` to draw as training curves (by label).
    ``recipe_logs``: the ``evaluations.csv`` of "Training in minutes" by label (default: the
    :data:`RECIPE_LOGS` that exist). ``seed_summaries``: ``seeds.json`` files (or their run
    folders) of "Across training seeds" by label; without them that section is left out."""
    plan = plan or ExperimentPlan()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    conds = plan_conditions(plan)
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
    report += _training_speed_section(out, recipe_logs, figures)
    report += _seeds_section(seed_summaries)
    report += _baseline_section(out, controllers, _at(by, "baseline"), plan, figures)
    report += _lambda_section(out, controllers, by, plan, figures)
    report += _speed_section(out, controllers, by, plan, figures)
    report += _routes_section(out, controllers, by, plan, figures)
    report += _blocked_section(controllers, _at(by, "blocked"), plan)
    report += _scheduler_section(controllers, conds, by)
    report += [f"_Generated in {time.time() - t0:.0f} s with {workers or 'all'} workers._", ""]
    (out / "report.md").write_text("\n".join(report))
    summary = {label: {n: summarize(v) for n, v in d.items() if v} for label, d in by.items()}
    (out / "results.json").write_text(json.dumps(summary, indent=2, default=float))
    _write_long_csv(out / "results.csv", summary)
    return {"summary": summary, "figures": figures, "seconds": time.time() - t0}


def _save(fig, path: Path) -> None:
    """Lay out, write (110 dpi) and close a report figure."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    pyplot().close(fig)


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
    plt = pyplot()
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
    axes[0].axhline(100 * paper.value("none_success_rate"), color="r", ls="--", lw=1, label="no controller (paper)")
    axes[0].axhline(100 * paper.value("optimal_success_rate"), color="g", ls="--", lw=1)
    axes[0].set_ylabel("success rate [%] (100 evaluation episodes)")
    axes[1].set_ylabel("mean episode return")
    axes[2].set_ylabel("mean episode length [steps]")
    length = paper.value("ppo_episode_length")
    axes[2].axhline(length, color="k", ls=":", lw=1, label=f"paper: ~{num(length)}")
    for ax in axes:
        ax.set_xlabel("training steps [millions]")
    axes[0].legend(fontsize=8)
    axes[2].legend(fontsize=8)
    _save(fig, out / "training_curves.png")
    figures["training"] = "training_curves.png"
    lines += [
        "![training curves](training_curves.png)",
        "",
        f"Paper: success quickly passes the no-controller {pct(round(paper.value('none_success_rate'), 2))} % "
        f"and converges to ~{pct(paper.value('ppo_success_rate'))}-{pct(paper.value('optimal_success_rate'))} %; "
        f"the mean return rises from about {num(paper.value('return_start'))} to about "
        f"{num(paper.value('return_end'))}; the episode length settles near {num(length)} steps. Decentralized "
        "runs report the sum of their local rewards, which is on another scale, and count aircraft-slot "
        "transitions as steps.",
        "",
    ]
    return lines


def _read_log(path: Path) -> dict:
    """An ``evaluations.csv`` as arrays: steps, seconds (``train_time``, the wall time without
    the evaluations' own time, where every row has it; else ``wall_time``), success and the clock used."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    clock = "train_time" if rows and all((r.get("train_time") or "").strip() for r in rows) else "wall_time"
    return {
        "steps": np.array([int(float(r["timesteps"])) for r in rows], dtype=np.int64),
        "seconds": np.array([float(r[clock]) for r in rows]),
        "success": np.array([float(r["success_rate"]) for r in rows]),
        "clock": clock,
    }


def _first_at(log: dict, target: float) -> int | None:
    """Index of the first evaluation at ``target`` success or more, else ``None``."""
    hit = np.flatnonzero(log["success"] >= target)
    return int(hit[0]) if hit.size else None


def _training_speed_section(out, recipe_logs, figures) -> list[str]:
    """Success against training wall-clock for each recipe's evaluations.csv."""
    lines = ["## Training in minutes", ""]
    if recipe_logs is None:
        logs = {k: p for k, p in RECIPE_LOGS.items() if p.exists()}
        if not logs:
            names = " and ".join(f"`{p.relative_to(PRETRAINED.parent.parent)}`" for p in RECIPE_LOGS.values())
            return lines + [f"No recipe logs yet: {names} do not exist.", ""]
    else:
        logs = dict(recipe_logs)
        if not logs:
            return lines + ["No recipe logs given.", ""]
    target = paper.value("ppo_success_rate")
    read = {label: _read_log(Path(path)) for label, path in logs.items()}
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    t_all = np.concatenate([d["seconds"] for d in read.values()])
    for i, (label, d) in enumerate(read.items()):
        c = color(label, i)
        ax.plot(d["seconds"], 100 * d["success"], "-o", ms=3, color=c, label=f"{label} ({d['clock']})")
        k = _first_at(d, target)
        if k is not None:
            ax.plot(d["seconds"][k], 100 * d["success"][k], "*", ms=14, color=c, mec="k")
    ax.axhline(100 * target, color="g", ls="--", lw=1, label=f"{pct(target)} % (paper's PPO)")
    if t_all.size and t_all.min() > 0 and t_all.max() / t_all.min() > 20:
        ax.set_xscale("log")
    ax.set_xlabel("training wall-clock [s]")
    ax.set_ylabel("success rate [%] (evaluations during training)")
    ax.set_ylim(0, 102)
    ax.legend(fontsize=8)
    ax.set_title("Success against training time (star: first evaluation at the paper's rate)")
    _save(fig, out / "training_speed.png")
    figures["training_speed"] = "training_speed.png"
    lines += [
        "![training speed](training_speed.png)",
        "",
        f"Success of the evaluations logged during training against the training wall-clock: `train_time` "
        "(without the evaluations' own time) where the log has it, else `wall_time`. The dashed line is the "
        f"paper's PPO {pct(target)} %.",
        "",
    ]
    for label, d in read.items():
        k = _first_at(d, target)
        if not d["steps"].size:
            lines.append(f"- {label}: no evaluations.")
        elif k is None:
            b = int(np.argmax(d["success"]))
            lines.append(
                f"- {label}: no evaluation reached {pct(target)} % in {d['steps'][-1]:,} steps, "
                f"{d['seconds'][-1]:.0f} s (`{d['clock']}`); best {100 * d['success'][b]:.1f} % at "
                f"{d['steps'][b]:,} steps, {d['seconds'][b]:.0f} s."
            )
        else:
            lines.append(
                f"- {label}: first evaluation >= {pct(target)} % at {d['steps'][k]:,} steps, "
                f"{d['seconds'][k]:.0f} s (`{d['clock']}`; {100 * d['success'][k]:.1f} %)."
            )
    return lines + [""]


_SEED_FIGURES = (
    ("final", "success_rate", "success, last evaluation"),
    ("final", "mean_crossing_time", "crossing time [s], last evaluation"),
    ("best", "success_rate", "success, best evaluation"),
    ("best", "mean_crossing_time", "crossing time [s], best evaluation"),
)


def _seed_runs_from_folder(folder: Path) -> list[dict]:
    """Per seed ``OUT/seed_<s>/evaluations.csv``: the last and the best evaluation (the earliest of equals)."""
    runs = []
    for csv_path in sorted(folder.glob("seed_*/evaluations.csv")):
        final, best = final_and_best(read_evaluations(csv_path.parent))
        if final is not None:
            seed = csv_path.parent.name.removeprefix("seed_")
            runs.append({"seed": seed, "status": None, "final": final, "best": best})
    return runs


def _seed_summary(path: Path) -> dict:
    """``across_seeds`` (``<final|best>_<figure>`` -> n, mean, min, max, iqm, iqm_ci_low, iqm_ci_high),
    ``runs`` and the interval's ``confidence``: from ``seeds.json`` as :mod:`uam_baselines.learn.seeds` writes it
    (``path`` the file or its folder), else computed from the folder's ``seed_*/evaluations.csv``
    with :func:`uam_baselines.learn.seeds.across_runs` (as ``seeds.json`` has it)."""
    path = Path(path)
    file = path / "seeds.json" if path.is_dir() else path
    keys = {f"{w}_{k}" for w, k, _ in _SEED_FIGURES}
    data = json.loads(file.read_text()) if file.is_file() else {}
    if keys <= set(data.get("across_seeds") or {}):
        conf = (data.get("bootstrap") or {}).get("confidence", 0.95)
        return {"across_seeds": data["across_seeds"], "runs": data.get("runs") or [], "confidence": conf, "from": file}
    runs = _seed_runs_from_folder(file.parent)
    stats = across_runs(runs)
    return {"across_seeds": stats, "runs": runs, "confidence": 0.95, "from": file.parent}


def _seeds_section(seed_summaries) -> list[str]:
    """Success and crossing time across training seeds, one table per run (label)."""
    if not seed_summaries:
        return []
    lines = [
        "## Across training seeds",
        "",
        "Each learned controller trained with several seeds: per seed its last evaluation and its best "
        "(highest success, the earliest of equals), then across seeds the mean, the range and the "
        "interquartile mean (IQM, the mean of the middle 50 %) with its percentile-bootstrap interval over "
        f"seeds. Paper (one run): PPO {pct(paper.value('ppo_success_rate'))} % success, "
        f"{num(paper.value('ppo_crossing_time'))} s.",
        "",
    ]

    def cell(v, success: bool) -> str:
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return "-"
        return f"{100 * v:.1f}" if success else f"{v:.1f}"

    for label, path in seed_summaries.items():
        s = _seed_summary(Path(path))
        runs = s["runs"]
        status = {}
        for r in runs:
            if r.get("status"):
                status[r["status"]] = status.get(r["status"], 0) + 1
        seeds = ", ".join(str(r.get("seed")) for r in runs)
        how = "; " + ", ".join(f"{n} {st}" for st, n in status.items()) if status else ""
        ci = f"{100 * float(s['confidence']):g} %"
        lines += [
            f"### {label}",
            "",
            f"{len(runs)} seed(s) ({seeds or '-'}{how}), from `{s['from']}`.",
            "",
            f"| figure | seeds | mean | min-max | IQM [{ci} CI] |",
            "|---|---|---|---|---|",
        ]
        for w, k, name in _SEED_FIGURES:
            st = s["across_seeds"][f"{w}_{k}"]
            succ = k == "success_rate"
            unit = " %" if succ else ""
            lines.append(
                f"| {name} | {st.get('n', 0)} | {cell(st.get('mean'), succ)}{unit} | "
                f"{cell(st.get('min'), succ)}-{cell(st.get('max'), succ)}{unit} | "
                f"{cell(st.get('iqm'), succ)}{unit} [{cell(st.get('iqm_ci_low'), succ)}, "
                f"{cell(st.get('iqm_ci_high'), succ)}] |"
            )
        lines.append("")
    return lines


def _baseline_section(out, controllers, recs, plan, figures) -> list[str]:
    summaries = {n: summarize(recs[n]) for n in controllers}
    lines = [
        f"## Training distribution (paper section 5.1), {plan.baseline_episodes} episodes",
        "",
        md_table(summary_table(summaries)),
        "",
        f"Paper: PPO {pct(paper.value('ppo_success_rate'))} % success, {num(paper.value('ppo_crossing_time'))} s, "
        f"~{pct(paper.value('ppo_invalid_share'))} % invalid actions, ~{num(paper.value('ppo_episode_length'))} "
        f"steps; no controller ~{pct(round(paper.value('none_success_rate'), 2))} %, "
        f"{num(paper.value('none_crossing_time'))} s.",
        "",
        "The last column is each controller's mean return under the two objectives of `uam.params.OBJECTIVES`: "
        "the paper's Eq. 26, whose speed term pays for every second an aircraft stays in the sector, and "
        "`delay` (-0.02 per aircraft-second, +10 on success, -50 on a loss of separation, -0.1 per command). "
        "A controller that ranks higher under the first and lower under the second is being paid for delay.",
        "",
    ]
    plt = pyplot()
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
    _save(fig, out / "cv_curves.png")
    figures["cv"] = "cv_curves.png"
    lines += [
        "### Coefficient of variation (Part III ch. 3)",
        "",
        "![cv](cv_curves.png)",
        "",
        f"Paper: the CV of the success rate stabilises after about {_k(paper.value('cv_success_episodes'))} "
        "episodes, with or without the agent, and that of the crossing time after about "
        f"{_k(paper.value('cv_crossing_episodes'))}; hence {paper.value('cv_success_episodes')} episodes for "
        "section 5.1.",
        "",
    ]
    return lines


def _k(n: int) -> str:
    """``6000`` -> ``6k``, as the paper writes sample sizes."""
    return f"{num(n / 1000)}k"


def _sweep_pair(out, controllers, by, xs, kind, xlabel, title, fname, baseline_time=None) -> None:
    """Success (with CI band) and crossing time against a swept parameter (condition ``kind``)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    for i, n in enumerate(controllers):
        recs = [_at(by, kind, x)[n] for x in xs]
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
    _save(fig, out / fname)


def _lambda_section(out, controllers, by, plan, figures) -> list[str]:
    xs = list(plan.lambdas)
    _sweep_pair(
        out,
        controllers,
        by,
        xs,
        "lambda",
        "Poisson parameter lambda [s]",
        f"Experiment I: Figure 2 sector (routes 7 and 9), {plan.lambda_episodes} episodes per point",
        "exp1_lambda.png",
        baseline_time=paper.value("none_crossing_time"),
    )
    lams = _fig10()
    acting = [n for n in controllers if any(r["n_actions"] for r in _at(by, "lambda", lams[0])[n])]
    for lam in lams:
        plot_action_distribution(
            {n: _at(by, "lambda", lam)[n] for n in acting},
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
        "Paper (Figure 8): an S-shaped success curve, roughly linear between lambda = "
        f"{' and '.join(map(num, paper.value('fig8_linear')))} and reaching "
        f"{num(paper.value('optimal_success_rate'))} for lambda >= {num(paper.value('fig8_full_from'))}. "
        "(Figure 9): the crossing time falls linearly as lambda grows "
        f"({num(paper.value('none_crossing_time'))} s without commands).",
        "",
        "| controller | " + " | ".join(f"commands / ep, lambda {num(lam)} | slow-down share" for lam in lams) + " |",
        "|---|" + "---|---|" * len(lams),
    ]
    for n in acting:
        cells = []
        for lam in lams:
            rs = _at(by, "lambda", lam)[n]
            up = np.mean([sum(r["speed_up_by_distance"]) for r in rs])
            dn = np.mean([sum(r["slow_down_by_distance"]) for r in rs])
            cells += [f"{up + dn:.1f}", f"{100 * dn / (up + dn):.0f} %" if up + dn else "-"]
        lines.append(f"| {display_name(n)} | " + " | ".join(cells) + " |")
    lines.append("")
    for lam in lams:
        lines += [f"![actions {lam}](exp1_actions_lambda{lam}.png)", ""]
    (c20, c10), (s20, s10) = paper.value("fig10_commands"), paper.value("fig10_slow_down_share")
    lines += [
        f"Paper (Figure 10, entry route only, valid commands): ~{num(c20)} commands per episode with "
        f"~{pct(s20)} % slow-downs at lambda = {num(lams[0])}; ~{num(c10)} with ~{pct(s10)} % slow-downs at "
        f"lambda = {num(lams[1])}, concentrated in the first {num(paper.value('fig10_distance'))} m.",
        "",
    ]
    return lines


def _speed_section(out, controllers, by, plan, figures) -> list[str]:
    plt = pyplot()
    xs = list(plan.speeds)
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for i, n in enumerate(controllers):
        _ci_plot(ax, xs, [_at(by, "speed", x)[n] for x in xs], n, i, "success")
    ax.set_xlabel(f"entry speed of aircraft ID {paper.value('fig11_aircraft_id')} [m/s]")
    ax.set_ylabel("success rate [%]")
    ax.legend(fontsize=8)
    lam = num(traffic_preset("figure2").inter_arrival_mean)
    ax.set_title(f"Experiment I: Figure 2 sector, lambda = {lam}, {plan.speed_episodes} episodes per point")
    _save(fig, out / "exp1_entry_speed.png")
    figures["speed"] = "exp1_entry_speed.png"
    return [
        "### Entry speed of one aircraft (paper Figure 11)",
        "",
        "![speed](exp1_entry_speed.png)",
        "",
        f"Paper: no loss for entry speeds <= {num(paper.value('fig11_safe_speed'))} m/s; success falls roughly "
        f"linearly above (>= {num(paper.value('fig11_hurts_from'))} m/s hurts).",
        "",
    ]


def _routes_section(out, controllers, by, plan, figures) -> list[str]:
    xs = list(plan.routes)
    _sweep_pair(
        out,
        controllers,
        by,
        xs,
        "routes",
        "number of entry routes",
        f"Experiment II: random routes, lambda = {num(traffic_preset('training').inter_arrival_mean)}, "
        f"{plan.route_episodes} episodes per point",
        "exp2_routes.png",
    )
    trained = paper.value("trained_routes")
    untrained = f"{max(trained) + 1}-{paper.value('routes_range')[1]}"
    two_three = " to ".join(map(str, trained))
    lines = [
        "## Experiment II: number of entry routes (paper Figures 12-14)",
        "",
        "![routes](exp2_routes.png)",
        "",
        f"Paper (Figure 12): success drops for {untrained} routes (not trained on) and already from {two_three}. "
        f"(Figure 13): crossing time grows with the route count, most from {two_three}.",
        "",
    ]
    acting = [n for n in controllers if any(r["n_actions"] for r in _at(by, "routes", xs[0])[n])]
    for k in xs[:2]:
        plot_action_distribution(
            {n: _at(by, "routes", k)[n] for n in acting},
            out / f"exp2_actions_routes{k}.png",
            display_name,
            title=f"Commands by distance travelled, {k} entry routes",
        )
        lines += [f"![actions {k} routes](exp2_actions_routes{k}.png)", ""]
    (s2, s3), (c2, c3) = paper.value("fig14_slow_down_share"), paper.value("fig14_commands")
    lines += [
        f"Paper (Figure 14): slow-downs are {pct(s2)} % of commands with {trained[0]} routes and ~{pct(s3)} % with "
        f"{trained[1]}; total commands per episode {num(c2)} -> {num(c3)}.",
        "",
    ]
    figures["routes"] = "exp2_routes.png"
    return lines


def _blocked_section(controllers, recs, plan) -> list[str]:
    p_paper = paper.value("none_success_rate")
    lines = [
        f"## Experiment III: one random aircraft ignores every command ({plan.blocked_episodes} episodes)",
        "",
        "One-sided Z-test for a proportion (Eq. 29), H1: success with the controller < p0. Two p0: the "
        "no-controller success on these same scenarios (blocking changes nothing without commands), and the "
        f"paper's {num(p_paper)}. McNemar's exact test pairs each controller with no controller on the same "
        "scenarios.",
        "",
        "| controller | success [95 % CI] | p0 (no controller, same scenarios) | Z | p-value | "
        f"Z vs {num(p_paper)} | p-value | McNemar p vs none |",
        "|---|---|---|---|---|---|---|---|",
    ]
    if "none" in recs:
        p0 = summarize(recs["none"])["success_rate"]
    else:
        p0 = p_paper
    for n in controllers:
        s = summarize(recs[n])
        n_ep = s["episodes"]
        z, pv = z_test_proportion(s["success_rate"], p0, n_ep) if 0 < p0 < 1 else (math.nan, math.nan)
        z2, pv2 = z_test_proportion(s["success_rate"], p_paper, n_ep)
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
        f"Paper: the PPO agent reached {paper.value('blocked_success_rate'):.2f} on "
        f"{paper.value('blocked_episodes')} episodes against p0 = {num(p_paper)}, "
        f"Z = {num(paper.value('blocked_z'))}, p = {num(paper.value('blocked_p_value'))}: "
        "with one aircraft not responding, the agent made the sector less safe than no controller.",
        "",
    ]
    return lines


SCHEDULERS = ("fcfs", "mvp", "fcfs-blockage")
"""The rules every learned controller is paired against in "Against the rules"."""


def _scheduler_section(controllers, conds, by) -> list[str]:
    """The robust policy (and any policy file flown) against the rules of :data:`SCHEDULERS` that were
    flown, in every condition: success of both and McNemar's exact test on the same scenarios."""
    rules = [r for r in SCHEDULERS if r in controllers]
    learned = [c for c in controllers if c == "robust" or str(c).endswith(".zip")]
    if not rules or not learned:
        return []
    lines = [
        "## Against the rules",
        "",
        "The robust policy (and any policy file given) against "
        + ", ".join(display_name(r) for r in rules)
        + " in every condition "
        "above, on the same scenarios: success rates, and McNemar's exact test (p) on the episodes only one "
        "of the two won (+: the learned controller won more of them).",
        "",
        "| condition | controller | success | " + " | ".join(f"vs {display_name(r)}" for r in rules) + " |",
        "|---|---|---|" + "---|" * len(rules),
    ]
    for c in conds:
        recs = by[c.label]
        for n in learned:
            s = summarize(recs[n])["success_rate"]
            cells = []
            for r in rules:
                m = mcnemar_test([x["success"] for x in recs[n]], [x["success"] for x in recs[r]])
                sr = summarize(recs[r])["success_rate"]
                sign = "+" if m["a_only"] > m["b_only"] else ("-" if m["a_only"] < m["b_only"] else "=")
                cells.append(f"{100 * sr:.1f} %, {sign} p = {m['p_value']:.2g}")
            lines.append(f"| {c.label} | {display_name(n)} | {100 * s:.1f} % | " + " | ".join(cells) + " |")
    lines.append("")
    return lines
