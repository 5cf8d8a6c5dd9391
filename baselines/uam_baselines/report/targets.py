"""The targets of a robust learned controller, measured the way the report pairs them.

:data:`TARGETS` lists each condition (a kind of :data:`uam_baselines.evaluation.paper.CONDITIONS`), its sample
size and its floor; :func:`measure_targets` flies a controller and the rules beside it on the same
seeded scenarios and returns, per condition, the success rate with its 95 % Wilson interval, the
mean crossing time and McNemar's exact test against each rule.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

from uam.metrics import mcnemar_test, summarize
from uam.params import check
from uam_baselines.evaluation import paper
from uam_baselines.evaluation.runner import run_conditions

__all__ = ["Target", "TARGETS", "RIVALS", "measure_targets"]


class Target(NamedTuple):
    kind: str
    value: object
    episodes: int
    floor: float
    """Lowest acceptable success rate."""
    max_crossing: float | None = None
    """Highest acceptable mean crossing time [s], if any."""


TARGETS: tuple[Target, ...] = (
    Target("baseline", None, 6000, 0.999, 42.5),
    *(Target("lambda", lam, 1000, 0.99) for lam in (5.0, 10.0, 14.0, 20.0)),
    *(Target("routes", k, 1000, 0.99) for k in (2, 3, 4, 5, 6)),
    Target("speed", 90.0, 1000, 0.99),
    Target("blocked", None, 6000, 0.95),
)
"""The targets: the training distribution (>= 99.9 %, <= 42.5 s), the Figure 2 sector at
lambda = 5, 10, 14, 20 s, 2 to 6 entry routes, aircraft 5 entering at 90 m/s (Figure 11), one
aircraft ignoring every command (>= 95 %, and significantly above FCFS and MVP)."""

RIVALS = ("fcfs", "mvp", "fcfs-blockage")


def measure_targets(
    controller: str,
    rivals: Sequence[str] = RIVALS,
    scale: float = 1.0,
    seed: int = 2023,
    workers: int | None = None,
    progress: bool = False,
) -> list[dict]:
    """Fly ``controller`` and ``rivals`` over every target's condition (``scale`` times its
    episodes, at least 20) on the scenarios of base seed ``seed``; one dict per target."""
    check(0 < scale <= 1, "scale", "in (0, 1]", scale)
    conds = [paper.condition(t.kind, t.value, seed=seed, episodes=max(20, round(t.episodes * scale))) for t in TARGETS]
    names = [controller, *[r for r in rivals if r != controller]]
    results = run_conditions(names, conds, workers=workers, progress=progress, desc="targets")
    out = []
    for t, c, recs in zip(TARGETS, conds, results):
        by = {n: [r for r in recs if r["controller"] == n] for n in names}
        s = summarize(by[controller])
        row = {
            "condition": c.label,
            "episodes": c.episodes,
            "floor": t.floor,
            "max_crossing": t.max_crossing,
            "success_rate": s["success_rate"],
            "success_ci_low": s["success_ci_low"],
            "success_ci_high": s["success_ci_high"],
            "mean_crossing_time": s["mean_crossing_time"],
            "met": s["success_rate"] >= t.floor
            and (t.max_crossing is None or s["mean_crossing_time"] <= t.max_crossing),
        }
        for r in names[1:]:
            m = mcnemar_test([x["success"] for x in by[controller]], [x["success"] for x in by[r]])
            row[f"{r}_success_rate"] = summarize(by[r])["success_rate"]
            row[f"{r}_only_it_won"] = m["a_only"]
            row[f"{r}_only_rival_won"] = m["b_only"]
            row[f"{r}_mcnemar_p"] = m["p_value"]
        out.append(row)
    return out
