"""Every controller side by side on one list of seeded scenarios (paired)."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uam.metrics import mcnemar_test, summarize
from uam.params import check
from uam_baselines.controllers.registry import CONTROLLERS, policy_label
from uam_baselines.evaluation import paper
from uam_baselines.evaluation.paper import num, pct
from uam_baselines.evaluation.runner import Condition, run_conditions
from uam_baselines.report.plots import plot_action_distribution, plot_comparison
from uam_baselines.report.replay import failure_replays

__all__ = [
    "compare",
    "paired_crossing_difference",
    "summary_table",
    "display_name",
    "sim_to_sim",
    "sim_to_sim_table",
    "write_sim_to_sim",
    "SIM_TO_SIM_COLUMNS",
]

COLUMNS = [
    "controller",
    "episodes",
    "success_rate",
    "success_ci_low",
    "success_ci_high",
    "mean_crossing_time",
    "commands_per_aircraft",
    "invalid_share",
    "inactive_share",
    "mean_length",
    "mean_return",
    "mean_return_paper",
    "mean_return_delay",
]


SIM_TO_SIM_COLUMNS = [
    "controller",
    "episodes",
    "core_success_rate",
    "core_success_ci_low",
    "core_success_ci_high",
    "bluesky_success_rate",
    "bluesky_success_ci_low",
    "bluesky_success_ci_high",
    "only_core_won",
    "only_bluesky_won",
    "mcnemar_p",
    "core_crossing_time",
    "bluesky_crossing_time",
    "crossing_pairs",
    "crossing_diff",
    "crossing_diff_ci_low",
    "crossing_diff_ci_high",
]
"""The columns of ``sim_to_sim.csv`` (:func:`sim_to_sim`'s rows); ``crossing_diff`` is BlueSky - core."""

REPLAYS_COLUMN = "replays of failures"
"""The header of ``summary.md``'s column of links to replay pages (``uam-compare --replays``)."""


def display_name(name: str, labels: dict[str, str] | None = None) -> str:
    """A controller's display name: ``labels[name]``, the registry's name, or for a
    policy file its run's name (:func:`uam_baselines.controllers.registry.policy_label`)."""
    if labels and name in labels:
        return labels[name]
    if name in CONTROLLERS:
        return CONTROLLERS[name].display

    return policy_label(name)


def paired_crossing_difference(a: Sequence[dict], b: Sequence[dict]) -> dict:
    """Mean per-episode crossing-time difference a - b over episodes both won, with a 95 % CI."""
    d = np.array(
        [ra["mean_crossing_time"] - rb["mean_crossing_time"] for ra, rb in zip(a, b) if ra["success"] and rb["success"]]
    )
    if d.size < 2:
        return {"pairs": int(d.size), "mean_diff": math.nan, "ci_low": math.nan, "ci_high": math.nan}
    half = 1.959963984540054 * d.std(ddof=1) / math.sqrt(d.size)
    return {
        "pairs": int(d.size),
        "mean_diff": float(d.mean()),
        "ci_low": float(d.mean() - half),
        "ci_high": float(d.mean() + half),
    }


def _fmt(x: float, pct: bool = False, nd: int = 1) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.{nd}f} %" if pct else f"{x:.{nd}f}"


def summary_table(summaries: dict[str, dict], name=display_name) -> list[list[str]]:
    rows = [
        [
            "controller",
            "success [95 % CI]",
            "crossing time [s]",
            "commands / aircraft",
            "invalid share",
            "to inactive aircraft",
            "episode length [s]",
            "return: paper / delay",
        ]
    ]
    for c, s in summaries.items():
        rows.append(
            [
                name(c),
                f"{_fmt(s['success_rate'], True)} "
                f"[{_fmt(s['success_ci_low'], True)}, {_fmt(s['success_ci_high'], True)}]",
                _fmt(s["mean_crossing_time"]),
                _fmt(s["commands_per_aircraft"], nd=2),
                _fmt(s["invalid_share"], True),
                _fmt(s.get("inactive_share", 0.0), True),
                _fmt(s["mean_length"]),
                f"{_fmt(s.get('mean_return_paper', math.nan))} / {_fmt(s.get('mean_return_delay', math.nan), nd=2)}",
            ]
        )
    return rows


def _text_table(rows: list[list[str]]) -> str:
    w = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w[i]) for i, c in enumerate(r)) for r in rows]
    lines.insert(1, "  ".join("-" * x for x in w))
    return "\n".join(lines)


def md_table(rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    out += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(out)


def compare(
    controllers: Sequence[str],
    out_dir: str | Path,
    episodes: int = 2000,
    seed: int = 2023,
    workers: int | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    reference: str | None = None,
    progress: bool = True,
    condition: Condition | None = None,
    labels: dict[str, str] | None = None,
    replays: int = 0,
    demo_flags: Sequence[str] | None = None,
) -> dict:
    """Evaluate ``controllers`` on the same ``episodes`` seeded scenarios and write
    ``summary.csv``, ``episodes.csv``, ``paired.csv``, ``summary.md``, ``summary.json``
    and PNG plots into ``out_dir``. Returns the summaries and paired tests (and ``replays``).

    ``labels`` maps a controller (a policy path) to its display name. With ``replays = K``
    each controller's first K failures are flown again and written as replay pages into
    ``out_dir/replays/`` (:func:`uam_baselines.report.replay.failure_replays`; ``demo_flags``
    puts the ``uam-demo`` command of each on its page), linked from the rows of
    ``summary.md``'s table."""
    check(isinstance(replays, int) and replays >= 0, "replays", "an integer >= 0", replays)
    for c in controllers:
        check(
            c in CONTROLLERS or (str(c).endswith(".zip") and Path(c).exists()),
            "controller",
            f"one of {sorted(CONTROLLERS)} or an existing policy .zip",
            c,
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cond = condition or paper.condition("distribution", "training", seed=seed, episodes=episodes)
    (recs,) = run_conditions(
        controllers,
        [cond],
        workers=workers,
        backend=backend,
        ray_address=ray_address,
        progress=progress,
        desc="compare",
    )
    by = {c: [r for r in recs if r["controller"] == c] for c in controllers}
    summaries = {c: summarize(by[c]) for c in controllers}
    ref = reference or next((c for c in ("ppo", "masked", "fcfs") if c in controllers), controllers[0])
    paired = []
    for c in controllers:
        if c == ref:
            continue
        m = mcnemar_test([r["success"] for r in by[c]], [r["success"] for r in by[ref]])
        t = paired_crossing_difference(by[c], by[ref])
        paired.append(
            {
                "controller": c,
                "reference": ref,
                "success_diff": summaries[c]["success_rate"] - summaries[ref]["success_rate"],
                "wins_only_controller": m["a_only"],
                "wins_only_reference": m["b_only"],
                "mcnemar_p": m["p_value"],
                "crossing_pairs": t["pairs"],
                "crossing_diff": t["mean_diff"],
                "crossing_diff_ci_low": t["ci_low"],
                "crossing_diff_ci_high": t["ci_high"],
            }
        )
    _write_csv(
        out / "summary.csv",
        [{"controller": c, **{k: s[k] for k in COLUMNS[1:]}} for c, s in summaries.items()],
        COLUMNS,
    )
    ep_cols = [
        "controller",
        "episode",
        "success",
        "collision",
        "length",
        "return",
        "return_paper",
        "return_delay",
        "mean_crossing_time",
        "n_actions",
        "n_invalid",
        "n_inactive",
        "commands_per_aircraft",
    ]
    _write_csv(out / "episodes.csv", [{k: r[k] for k in ep_cols} for r in recs], ep_cols)
    if paired:
        _write_csv(out / "paired.csv", paired, list(paired[0]))

    def name(c: str) -> str:
        return display_name(c, labels)

    pages = failure_replays(by, cond, out, replays, name, demo_flags) if replays else {}
    rows = summary_table(summaries, name)
    text = _text_table(rows)
    md = _markdown(summaries, paired, _with_replays(rows, controllers, pages), cond, ref, name)
    (out / "summary.md").write_text(md)
    (out / "summary.json").write_text(
        json.dumps(
            {
                "condition": cond.label,
                "seed": cond.seed,
                "episodes": cond.episodes,
                "labels": {c: name(c) for c in controllers},
                "summaries": summaries,
                "paired": paired,
                **({"replays": pages} if replays else {}),
            },
            indent=2,
            default=float,
        )
    )

    plot_comparison(summaries, out / "comparison.png", paper.by_controller(), name)
    plot_action_distribution(
        {c: by[c] for c in controllers if summaries[c]["n_commands"]}, out / "actions_by_distance.png", name
    )
    return {
        "summaries": summaries,
        "paired": paired,
        "table": text,
        "reference": ref,
        "replays": pages,
        "records": recs,
    }


def _by_episode(records: Sequence[dict], controller: str, which: str) -> list[dict]:
    recs = sorted((r for r in records if r["controller"] == controller), key=lambda r: r["episode"])
    if not recs:
        raise ValueError(f"sim_to_sim: the {which} records have no episode of controller {controller!r}")
    return recs


def sim_to_sim(core: Sequence[dict], bluesky: Sequence[dict], controllers: Sequence[str] | None = None) -> list[dict]:
    """Every controller flown in the core and in BlueSky, paired: one row per controller
    (:data:`SIM_TO_SIM_COLUMNS`).

    ``core`` and ``bluesky`` are the records of the same seeded scenarios flown in each
    simulator (``record["controller"]`` and ``record["episode"]`` pair them; every controller
    must have the same episodes in both, else ValueError). ``controllers``: the rows, in
    order (default: the controllers of ``core``, in order of first appearance). A row has
    each simulator's :func:`uam.metrics.summarize` success rate (Wilson 95 % CI) and crossing
    time, McNemar's exact test on success (:func:`uam.metrics.mcnemar_test`: ``only_core_won``,
    ``only_bluesky_won``, ``mcnemar_p``) and the mean per-episode crossing-time difference
    BlueSky - core over the episodes both won, with its 95 % CI
    (:func:`paired_crossing_difference`)."""
    if controllers is None:
        controllers = list(dict.fromkeys(r["controller"] for r in core))
    rows = []
    for c in controllers:
        a, b = _by_episode(core, c, "core"), _by_episode(bluesky, c, "BlueSky")
        ea, eb = [r["episode"] for r in a], [r["episode"] for r in b]
        if ea != eb:
            raise ValueError(
                f"sim_to_sim: controller {c!r} must have the same episodes in both record lists; "
                f"got {len(ea)} in the core and {len(eb)} in BlueSky, "
                f"{len(set(ea) ^ set(eb))} of them in one only"
            )
        sa, sb = summarize(a), summarize(b)
        m = mcnemar_test([r["success"] for r in a], [r["success"] for r in b])
        t = paired_crossing_difference(b, a)
        rows.append(
            {
                "controller": c,
                "episodes": len(a),
                **{f"core_{k}": sa[k] for k in ("success_rate", "success_ci_low", "success_ci_high")},
                **{f"bluesky_{k}": sb[k] for k in ("success_rate", "success_ci_low", "success_ci_high")},
                "only_core_won": m["a_only"],
                "only_bluesky_won": m["b_only"],
                "mcnemar_p": m["p_value"],
                "core_crossing_time": sa["mean_crossing_time"],
                "bluesky_crossing_time": sb["mean_crossing_time"],
                "crossing_pairs": t["pairs"],
                "crossing_diff": t["mean_diff"],
                "crossing_diff_ci_low": t["ci_low"],
                "crossing_diff_ci_high": t["ci_high"],
            }
        )
    return rows


def sim_to_sim_table(rows: Sequence[dict], name=display_name) -> list[list[str]]:
    """:func:`sim_to_sim`'s rows as table cells (a header row first)."""

    def success(r: dict, sim: str) -> str:
        return (
            f"{_fmt(r[f'{sim}_success_rate'], True)} "
            f"[{_fmt(r[f'{sim}_success_ci_low'], True)}, {_fmt(r[f'{sim}_success_ci_high'], True)}]"
        )

    out = [
        [
            "controller",
            "core: success [95 % CI]",
            "BlueSky: success [95 % CI]",
            "only core won",
            "only BlueSky won",
            "McNemar p",
            "core: crossing [s]",
            "BlueSky: crossing [s]",
            "both won",
            "BlueSky - core [s] (95 % CI)",
        ]
    ]
    for r in rows:
        out.append(
            [
                name(r["controller"]),
                success(r, "core"),
                success(r, "bluesky"),
                str(r["only_core_won"]),
                str(r["only_bluesky_won"]),
                f"{r['mcnemar_p']:.3g}",
                _fmt(r["core_crossing_time"]),
                _fmt(r["bluesky_crossing_time"]),
                str(r["crossing_pairs"]),
                f"{_fmt(r['crossing_diff'], nd=2)} ({_fmt(r['crossing_diff_ci_low'], nd=2)}, "
                f"{_fmt(r['crossing_diff_ci_high'], nd=2)})",
            ]
        )
    return out


def write_sim_to_sim(
    core: Sequence[dict],
    bluesky: Sequence[dict],
    out_dir: str | Path,
    condition: Condition | None = None,
    controllers: Sequence[str] | None = None,
    labels: dict[str, str] | None = None,
) -> dict:
    """Write :func:`sim_to_sim`'s table as ``sim_to_sim.csv`` and ``sim_to_sim.md`` into
    ``out_dir`` (``condition``, the core's, titles the page). Returns the ``rows`` and the
    plain-text ``table``."""
    rows = sim_to_sim(core, bluesky, controllers)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _write_csv(out / "sim_to_sim.csv", rows, SIM_TO_SIM_COLUMNS)

    def name(c: str) -> str:
        return display_name(c, labels)

    cells = sim_to_sim_table(rows, name)
    where = f": {condition.label}" if condition is not None and condition.label else ""
    n = {r["episodes"] for r in rows}
    seeded = f" (seed {condition.seed})" if condition is not None else ""
    md = [
        f"# The core and BlueSky side by side{where}",
        "",
        f"{'/'.join(map(str, sorted(n)))} seeded scenarios{seeded}, each controller flown on the same ones "
        "in the project's core and in BlueSky (docs/bluesky.md). Success: Wilson 95 % CI. "
        "Only core / BlueSky won: the discordant episodes, whose counts McNemar's exact test compares. "
        "Crossing time: mean over the aircraft of successful episodes; BlueSky - core: the mean "
        "per-episode crossing-time difference over the episodes both simulators won (their number: "
        "both won), with its 95 % CI.",
        "",
        md_table(cells),
        "",
    ]
    (out / "sim_to_sim.md").write_text("\n".join(md))
    return {"rows": rows, "table": _text_table(cells)}


def _with_replays(rows: list[list[str]], controllers: Sequence[str], pages: dict[str, list[dict]]) -> list[list[str]]:
    """The table's rows with a column of links to each controller's replays (none asked: as they are)."""
    if not pages:
        return rows
    out = [[*rows[0], REPLAYS_COLUMN]]
    for row, c in zip(rows[1:], controllers):
        links = [f"[episode {p['episode']}]({p['file']})" for p in pages.get(c, [])]
        out.append([*row, ", ".join(links) or "-"])
    return out


def _markdown(summaries, paired, rows, cond, ref, name=display_name) -> str:
    lines = [
        f"# Controllers side by side: {cond.label}",
        "",
        f"{cond.episodes} seeded scenarios (seed {cond.seed}), identical for every controller; "
        "deterministic policies. Crossing time: mean over the aircraft of successful episodes. "
        "Invalid: commands that change nothing (aircraft not in the sector or at the speed limit); "
        "'to inactive aircraft' counts only the former, which is what the paper calls invalid actions. "
        "Return: the mean episode return under the paper's objective (Eq. 26; its speed term pays for "
        "every second in the sector) and under the delay objective (-0.02 per aircraft-second, +10 on "
        "success, -50 on a loss of separation, -0.1 per command; `uam.params.OBJECTIVES`).",
        "",
        md_table(rows),
        "",
        _paper_line(),
        "",
    ]
    if paired:
        lines += [
            f"## Paired against {name(ref)}",
            "",
            "McNemar's exact test on success (same scenarios), and the mean per-episode crossing-time "
            "difference over episodes both controllers won (95 % CI).",
            "",
            "| controller | success diff | only it won | only reference won | McNemar p | "
            "crossing diff [s] (95 % CI) |",
            "|---|---|---|---|---|---|",
        ]
        for p in paired:
            lines.append(
                f"| {name(p['controller'])} | {100 * p['success_diff']:+.1f} pp | "
                f"{p['wins_only_controller']} | {p['wins_only_reference']} | {p['mcnemar_p']:.3g} | "
                f"{_fmt(p['crossing_diff'], nd=2)} ({_fmt(p['crossing_diff_ci_low'], nd=2)}, "
                f"{_fmt(p['crossing_diff_ci_high'], nd=2)}) |"
            )
        lines.append("")
    if rows[0][-1] == REPLAYS_COLUMN:
        lines[4:4] = [
            "Replays: each controller's first failures, flown again from their seeded scenarios; "
            "each link is one self-contained page to open in a browser.",
            "",
        ]
    lines += ["![comparison](comparison.png)", "", "![actions by distance](actions_by_distance.png)", ""]
    return "\n".join(lines)


def _paper_line() -> str:
    """The paper's section 5.1 figures, from :data:`uam_baselines.evaluation.paper.FIGURES`."""
    v = paper.value
    return (
        f"Paper (Santana 2023, section 5.1): PPO {pct(v('ppo_success_rate'))} % success, "
        f"{num(v('ppo_crossing_time'))} s crossing time, ~{pct(v('ppo_invalid_share'))} % invalid actions "
        f"(commands to inactive aircraft), ~{num(v('ppo_episode_length'))} steps per episode; no controller "
        f"~{pct(round(v('none_success_rate'), 2))} % ({num(v('none_success_rate'))}), "
        f"{num(v('none_crossing_time'))} s."
    )


def _write_csv(path: Path, rows: list[dict], cols: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
