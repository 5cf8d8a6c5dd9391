"""Pair two ``uam-compare`` runs episode by episode.

``uam-compare`` flies every controller of one run on the same seeded episodes and pairs
them in ``paired.csv``. A controller added later, in a run of its own on the same
condition and seed, flies the same episodes again (scenario ``k`` is drawn from
``[seed, k]``); :func:`pair_runs` pairs it with the earlier run's controllers from their
``episodes.csv``, with the tests of ``paired.csv``: McNemar's exact test on success and the
mean per-episode crossing-time difference over the episodes both won (95 % CI).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from uam.metrics import mcnemar_test
from uam.params import check
from uam_baselines.report.compare import paired_crossing_difference

__all__ = ["read_run", "pair_runs"]


def read_run(folder: str | Path) -> tuple[dict, dict[str, dict[int, dict]]]:
    """A ``uam-compare`` output folder's ``summary.json`` and its ``episodes.csv`` as
    ``{controller: {episode: record}}`` (``success`` a bool, ``mean_crossing_time`` a float)."""
    folder = Path(folder)
    for f in ("summary.json", "episodes.csv"):
        check((folder / f).is_file(), "run", f"a uam-compare output folder (with {f})", str(folder))
    summary = json.loads((folder / "summary.json").read_text())
    runs: dict[str, dict[int, dict]] = {}
    with open(folder / "episodes.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            rec = {"success": row["success"] == "True", "mean_crossing_time": float(row["mean_crossing_time"] or "nan")}
            runs.setdefault(row["controller"], {})[int(row["episode"])] = rec
    return summary, runs


def pair_runs(a: str | Path, b: str | Path) -> list[dict]:
    """Every controller of run ``a`` against every controller of run ``b``, on the episodes both
    flew: rows of ``controller``, ``reference``, ``episodes``, success rates, McNemar's
    discordant counts and p, and the crossing-time difference (controller minus reference).

    Raises ``ValueError`` if the runs are not of one condition and seed (their episodes differ)."""
    (sa, ra), (sb, rb) = read_run(a), read_run(b)
    for key in ("condition", "seed"):
        check(sa.get(key) == sb.get(key), "runs", f"runs of one {key} (the same seeded episodes)",
              f"{sa.get(key)!r} and {sb.get(key)!r}")  # fmt: skip
    rows = []
    for ca, ea in ra.items():
        for cb, eb in rb.items():
            common = sorted(set(ea) & set(eb))
            if not common or ca == cb:
                continue
            x, y = [ea[k] for k in common], [eb[k] for k in common]
            m = mcnemar_test([r["success"] for r in x], [r["success"] for r in y])
            d = paired_crossing_difference(x, y)
            rows.append({
                "controller": ca, "reference": cb, "episodes": len(common),
                "success": sum(r["success"] for r in x) / len(common),
                "reference_success": sum(r["success"] for r in y) / len(common),
                "only_controller_won": m["a_only"], "only_reference_won": m["b_only"], "mcnemar_p": m["p_value"],
                "crossing_pairs": d["pairs"], "crossing_diff": d["mean_diff"],
                "crossing_diff_ci_low": d["ci_low"], "crossing_diff_ci_high": d["ci_high"],
            })  # fmt: skip
    return rows
