"""The capacity of every controller in continuous operations (uam_baselines.report.capacity).

uam-capacity              # 13 demands 60-1800/h, 10 h each, training + Figure 2 sectors, S = 10 and 20
uam-capacity --quick      # 6 demands, 2 half-hour streams each -> out/capacity_quick
uam-capacity --controllers fcfs stream --slots 20 --demands 600 900 1200
uam-capacity --policy runs/stream/best_model.zip --label my-policy
uam-capacity --replot --controllers fcfs mvp stream      # redraw out/capacity/capacity.png from its points.csv

Every controller flies the same seeded streams at every point (stream k from [seed, k]).
Writes points.csv, capacity.csv, paired.csv, capacity.md, capacity.json, capacity.png.
Every value is checked (and every --policy loaded) before any stream is flown; Ctrl-C
writes the points done so far and exits with status 130.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from uam.parallel import MergeParallelEnv
from uam.stream_env import MergeStreamEnv
from uam.vehicles import VEHICLE_PRESETS
from uam_baselines.cli import check_out_dir, preload_policies
from uam_baselines.controllers.registry import CONTROLLERS, make_controller
from uam_baselines.evaluation.runner import default_workers
from uam_baselines.flags import Parser, accel_value, non_negative_int, positive_int
from uam_baselines.report.capacity import (
    DEFAULT_CONTROLLERS,
    DEMANDS,
    GEOMETRIES,
    QUICK_DEMANDS,
    capacity_sweep,
    replot,
)
from uam_baselines.signals import cli_main


def positive_float(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {s!r}") from None
    if not (v > 0 and v < float("inf")):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0; got {s!r}")
    return v


@cli_main
def main(argv=None) -> None:
    p = Parser(__doc__)
    names = sorted(CONTROLLERS)
    p.add_argument(
        "--controllers",
        nargs="*",
        default=DEFAULT_CONTROLLERS,
        choices=names,
        metavar="NAME",
        help=f"registry names, from {names}",
    )
    p.add_argument("--policy", nargs="*", default=[], metavar="ZIP", help="extra centralized policy .zip files")
    p.add_argument("--label", nargs="*", default=[], help="display names of the --policy files, one each")
    p.add_argument(
        "--demands",
        nargs="+",
        type=positive_float,
        default=argparse.SUPPRESS,
        metavar="PER_HOUR",
        help=f"demand points [aircraft per hour] (default: {' '.join(map(str, DEMANDS))}; --quick: "
        f"{' '.join(map(str, QUICK_DEMANDS))})",
    )
    p.add_argument(
        "--hours", type=positive_int, default=argparse.SUPPRESS, help="streams per point (default: 10; --quick: 2)"
    )
    p.add_argument(
        "--horizon",
        type=positive_float,
        default=argparse.SUPPRESS,
        help="length of a stream [s] (default: 3600; --quick: 1800)",
    )
    p.add_argument("--slots", nargs="+", type=positive_int, default=[10, 20], help="slot counts S")
    p.add_argument(
        "--geometries",
        nargs="+",
        choices=sorted(GEOMETRIES),
        default=list(GEOMETRIES),
        help="sector geometries: drawn per hour as in training, or the Figure 2 sector",
    )
    p.add_argument("--seed", type=non_negative_int, default=2023, help="stream k of a point is drawn from [seed, k]")
    p.add_argument("--max-delay", type=positive_float, default=10.0, help="capacity's mean-delay bound [s]")
    p.add_argument(
        "--accel",
        type=accel_value,
        default=None,
        metavar="A",
        help="speed changes take time: the speed follows a command at most A m/s^2 (SectorParams.accel; every "
        "controller flies it); 'inf' or omitted: the paper's instant change",
    )
    p.add_argument(
        "--vehicles",
        choices=VEHICLE_PRESETS,
        default=None,
        metavar="PRESET",
        help=f"a mixed airspace, one of {', '.join(VEHICLE_PRESETS)} (uam.vehicles); omitted: the paper's one vehicle",
    )
    p.add_argument(
        "--reference",
        default=None,
        help="controller the delays are paired against (default: fcfs if flown, else the first flown)",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"demands {' '.join(map(str, QUICK_DEMANDS))}, 2 streams of 1800 s each -> out/capacity_quick",
    )
    p.add_argument("--out", default=None, help="output folder (default: out/capacity, or out/capacity_quick)")
    p.add_argument("--workers", type=positive_int, default=None, help="parallel workers (default: all cores)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument(
        "--replot",
        action="store_true",
        help="fly nothing: redraw --out's capacity.png from its points.csv (only --controllers given)",
    )
    a = p.parse_args(argv)
    if a.replot:
        if not (Path(a.out or "out/capacity") / "points.csv").exists():
            p.error(f"--replot needs a points.csv in --out ({a.out or 'out/capacity'})")
        print(replot(a.out or "out/capacity", a.controllers))
        return
    demands = getattr(a, "demands", None) or (QUICK_DEMANDS if a.quick else DEMANDS)
    hours = getattr(a, "hours", None) or (2 if a.quick else 10)
    horizon = getattr(a, "horizon", None) or (1800.0 if a.quick else 3600.0)
    out = check_out_dir(p, a.out or ("out/capacity_quick" if a.quick else "out/capacity"), create=False)
    ctls = list(dict.fromkeys(list(a.controllers) + list(a.policy)))
    if not ctls:
        p.error("--controllers/--policy: nothing to fly")
    if len(set(demands)) != len(demands):
        p.error(f"--demands must be distinct; got {demands}")
    labels = preload_policies(p, a.policy, a.label)
    for path in a.policy:  # the stream takes the options the policy was trained with: refused here, not in a worker
        ctl = make_controller(path)
        kw = dict(getattr(ctl, "env_kwargs", {}))
        try:  # a decentralized policy flies the stream's ParallelEnv, a centralized one uam/MergeStream-v0
            env = MergeParallelEnv(stream=True, **kw) if ctl.kind == "decentralized" else MergeStreamEnv(**kw)
            env.close()
        except ValueError as e:
            p.error(f"--policy {path}: its env options do not fly in continuous operations: {e}")
    if a.reference is None:
        a.reference = "fcfs" if "fcfs" in ctls else ctls[0]
    if a.reference not in ctls:
        p.error(f"--reference must be one of the flown controllers {ctls}; got {a.reference!r}")

    check_out_dir(p, out)
    res = capacity_sweep(
        ctls,
        out,
        demands=sorted(demands),
        geometries=a.geometries,
        slots=sorted(set(a.slots)),
        hours=hours,
        seed=a.seed,
        horizon=horizon,
        max_delay=a.max_delay,
        reference=a.reference,
        workers=a.workers or default_workers(),
        progress=not a.no_progress,
        labels=labels,
        accel=a.accel,
        vehicles=a.vehicles,
    )
    print(res["markdown"])
    print(f"files written to {out}/: points.csv, capacity.csv, paired.csv, capacity.md, capacity.json, capacity.png")


if __name__ == "__main__":
    main()
