"""Reproduce the paper's results section for every controller, as one Markdown report.

uam-experiments --out out/report            # full report (~tens of minutes on 2 cores)
uam-experiments --out out/report --quick    # small samples, for a smoke test
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uam_baselines.experiments import ExperimentPlan, run_experiments
from uam_baselines.zoo import CONTROLLERS, DEFAULT_COMPARISON


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="out/report", help="folder for report.md and its PNGs")
    p.add_argument("--controllers", nargs="+", default=DEFAULT_COMPARISON, choices=sorted(CONTROLLERS))
    p.add_argument("--quick", action="store_true", help="small samples and few sweep points")
    p.add_argument("--seed", type=int, default=2023)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument(
        "--training-log",
        nargs=2,
        action="append",
        metavar=("CONTROLLER", "CSV"),
        default=[],
        help="extra evaluations.csv to plot as a training curve",
    )
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    plan = ExperimentPlan.quick() if a.quick else ExperimentPlan()
    plan = ExperimentPlan(**{**plan.__dict__, "seed": a.seed})
    res = run_experiments(
        a.out,
        a.controllers,
        plan,
        workers=a.workers,
        backend=a.backend,
        progress=not a.no_progress,
        training_logs={c: Path(f) for c, f in a.training_log},
    )
    print(f"report written to {Path(a.out) / 'report.md'} in {res['seconds']:.0f} s")


if __name__ == "__main__":
    main()
