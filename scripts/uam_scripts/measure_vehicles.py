"""Measure what BlueSky makes of vehicle types: speed envelope [m/s TAS], acceleration and
deceleration [m/s^2] and span [m], flown headless (uam_baselines.integrations.bluesky_types).

uam-measure-vehicles                                 # EC35 C550 A320 B744 AMZN -> uam/data/vehicle_types.json
uam-measure-vehicles --types EC35 A320 --out /tmp/vehicles.json
uam-measure-vehicles --altitude-ft 3000 --out /tmp/vehicles_3000ft.json

Needs BlueSky: pip install 'uam-merge[bluesky]' (bluesky-simulator==1.1.1). Starting it takes
10-30 s (it loads the world's navigation data), each type then a few seconds. Prints one line
per type on stderr and a Markdown table of the results on stdout. Every value is checked before
BlueSky starts; a type BlueSky would silently fly as another (a B744) is refused unless
--allow-replaced.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import shlex
import sys
from pathlib import Path

import uam
from uam_baselines.flags import Parser
from uam_baselines.integrations.bluesky_types import (
    BLUESKY_VERSION,
    DEFAULT_TYPES,
    MeasureConfig,
    MeasurementError,
    bluesky_version,
    check_type_name,
    known_types,
    markdown_table,
    measure_types,
    write_json,
)
from uam_baselines.signals import cli_main

DEFAULT_OUT = Path(uam.__file__).resolve().parent / "data" / "vehicle_types.json"


def type_name(s: str) -> str:
    try:
        return check_type_name(s)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


type_name.__name__ = "type name"


def number(s: str) -> float:
    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number; got {s!r}") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number; got {s!r}")
    return v


number.__name__ = "number"


@cli_main
def main(argv=None) -> None:
    argv = sys.argv[1:] if argv is None else list(argv)
    defaults = MeasureConfig()
    p = Parser(__doc__, allow_abbrev=False)
    p.add_argument(
        "--types",
        nargs="+",
        type=type_name,
        default=list(DEFAULT_TYPES),
        metavar="TYPE",
        help="BlueSky type names (2-8 letters or digits, e.g. EC35 A320; any case)",
    )
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="the JSON file to write (its folder is created)")
    p.add_argument(
        "--altitude-ft",
        type=number,
        default=defaults.altitude_ft,
        metavar="FT",
        help="flight altitude [ft], in (75, 40000] (BlueSky's ground phase ends at 75 ft)",
    )
    p.add_argument("--dt", type=number, default=defaults.dt, metavar="S", help="simulation step [s], in (0, 1]")
    p.add_argument(
        "--allow-replaced",
        action="store_true",
        help="measure types BlueSky does not know anyway (it flies a B744 in their place; the entry's notes say so)",
    )
    p.add_argument("--no-progress", action="store_true", help="no per-type lines on stderr")
    a = p.parse_args(argv)
    try:
        cfg = MeasureConfig(altitude_ft=a.altitude_ft, dt=a.dt)
    except ValueError as e:
        p.error(str(e).replace("MeasureConfig.altitude_ft", "--altitude-ft").replace("MeasureConfig.dt", "--dt"))
    if len(set(a.types)) < len(a.types):
        p.error(f"--types: each type once; got {' '.join(a.types)}")
    if a.out.exists() and a.out.is_dir():
        p.error(f"--out must be a file; {a.out} is a folder")
    if importlib.util.find_spec("bluesky") is None:
        p.error(f"needs BlueSky: pip install 'uam-merge[bluesky]' (bluesky-simulator=={BLUESKY_VERSION})")
    version = bluesky_version()
    if version != BLUESKY_VERSION:
        print(f"warning: BlueSky {version} installed; the shipped data is from {BLUESKY_VERSION}", file=sys.stderr)
    if not a.allow_replaced:
        known = known_types()
        unknown = [t for t in a.types if t not in known]
        if unknown:
            p.error(
                f"--types: {' '.join(unknown)} not modelled by BlueSky {version} (it would fly a B744 in its place "
                f"without a word; --allow-replaced measures it anyway); type names are 2-8 letters or digits, "
                f"one of: {' '.join(sorted(known))}"
            )

    def progress(t: str, what: str, seconds: float) -> None:
        if a.no_progress:
            return
        if what == "start":
            note = " (starting BlueSky first, 10-30 s)" if t == a.types[0] else ""
            print(f"[{a.types.index(t) + 1}/{len(a.types)}] {t}: flying{note} ...", file=sys.stderr, flush=True)
        else:
            print(f"[{a.types.index(t) + 1}/{len(a.types)}] {t}: done at {seconds:.0f} s", file=sys.stderr, flush=True)

    command = shlex.join(["uam-measure-vehicles", *argv])
    try:
        doc = measure_types(a.types, cfg, command=command, allow_replaced=a.allow_replaced, progress=progress)
    except MeasurementError as e:
        print(f"{p.prog}: BlueSky measurement failed: {e}", file=sys.stderr)
        raise SystemExit(1) from None
    path = write_json(doc, a.out)
    print(markdown_table(doc))
    print(f"\nwrote {path}", file=sys.stderr)


if __name__ == "__main__":
    main()
