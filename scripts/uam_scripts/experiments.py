"""Reproduce the paper's results section for every controller, as one Markdown report.

uam-experiments --out out/report            # full report (~11 min on 2 cores)
uam-experiments --out out/report --quick    # small samples, for a smoke test
uam-experiments --recipe-log fast runs/fast/evaluations.csv --seeds-summary "Masked PPO" runs/seeds/seeds.json

Ctrl-C stops the workers and exits with status 130.
"""

from __future__ import annotations

import json
from pathlib import Path

from uam_baselines.cli import check_out_dir
from uam_baselines.controllers.registry import CONTROLLERS, DEFAULT_COMPARISON
from uam_baselines.flags import Parser, non_negative_int, positive_int
from uam_baselines.report.experiments import ExperimentPlan, run_experiments
from uam_baselines.signals import cli_main


@cli_main
def main(argv=None) -> None:
    p = Parser(__doc__)
    p.add_argument("--out", default="out/report", help="folder for report.md and its PNGs")
    p.add_argument(
        "--controllers",
        nargs="+",
        default=DEFAULT_COMPARISON,
        choices=sorted(CONTROLLERS),
        metavar="NAME",
        help=f"registry names, from {sorted(CONTROLLERS)}",
    )
    p.add_argument("--quick", action="store_true", help="small samples and few sweep points")
    p.add_argument("--seed", type=non_negative_int, default=2023, help="base seed of every condition's scenarios")
    p.add_argument("--workers", type=positive_int, default=None, help="parallel workers (default: all cores)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument(
        "--training-log",
        nargs=2,
        action="append",
        metavar=("CONTROLLER", "CSV"),
        default=[],
        help="extra evaluations.csv (a run's) to plot as a training curve",
    )
    p.add_argument(
        "--recipe-log",
        nargs=2,
        action="append",
        metavar=("LABEL", "CSV"),
        default=[],
        help="evaluations.csv of a training recipe for 'Training in minutes'; without any, the shipped "
        "baselines/uam_baselines/pretrained/recipes/{paper,fast}_masked.evaluations.csv where they exist",
    )
    p.add_argument(
        "--seeds-summary",
        nargs=2,
        action="append",
        metavar=("LABEL", "PATH"),
        default=[],
        help="seeds.json of a --seeds training run (or its folder) for 'Across training seeds'",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    for flag, logs in (("--training-log", a.training_log), ("--recipe-log", a.recipe_log)):
        for name, csv in logs:
            if not Path(csv).is_file():
                p.error(f"{flag} {name}: {csv} is not a file")
            head = Path(csv).read_text().split("\n", 1)[0]
            if "timesteps" not in head or "success_rate" not in head:
                p.error(f"{flag} {name}: {csv} is not a trainer's evaluations.csv (no timesteps/success_rate)")
    for name, path in a.seeds_summary:
        path = Path(path)
        if not (path.is_file() or (path / "seeds.json").is_file() or any(path.glob("seed_*/evaluations.csv"))):
            p.error(f"--seeds-summary {name}: {path} is neither a seeds.json nor a folder with one or seed_*/ runs")
        file = path if path.is_file() else path / "seeds.json"
        if file.is_file():
            try:
                json.loads(file.read_text())
            except (ValueError, UnicodeDecodeError):
                p.error(f"--seeds-summary {name}: {file} is not JSON")
    labels = [n for n, _ in a.recipe_log]
    if len(set(labels)) < len(labels):
        p.error(f"--recipe-log: labels must be unique; got {labels}")
    labels = [n for n, _ in a.seeds_summary]
    if len(set(labels)) < len(labels):
        p.error(f"--seeds-summary: labels must be unique; got {labels}")
    if a.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            p.error("--backend ray needs Ray: pip install 'uam-merge[ray]'")
    out = check_out_dir(p, a.out)
    plan = ExperimentPlan.quick() if a.quick else ExperimentPlan()
    plan = ExperimentPlan(**{**plan.__dict__, "seed": a.seed})
    res = run_experiments(
        out,
        a.controllers,
        plan,
        workers=a.workers,
        backend=a.backend,
        progress=not a.no_progress,
        training_logs={c: Path(f) for c, f in a.training_log},
        recipe_logs={c: Path(f) for c, f in a.recipe_log} or None,
        seed_summaries={c: Path(f) for c, f in a.seeds_summary},
    )
    print(f"report written to {out / 'report.md'} in {res['seconds']:.0f} s")


if __name__ == "__main__":
    main()
