"""Pair two uam-compare runs of one condition and seed, episode by episode (uam_baselines.report.pairing).

    python -m uam_scripts.pair out/new_controller out/compare

Every controller of the first run against every controller of the second, on the episodes
both flew: success, McNemar's exact test, and the mean crossing-time difference (first
minus second) over the episodes both won, with a 95 % CI. Exit 2 if a folder is not a
uam-compare output or the runs are of another condition or seed.
"""

from __future__ import annotations

import math

from uam_baselines.flags import Parser
from uam_baselines.report.pairing import pair_runs
from uam_baselines.signals import cli_main


def _f(x: float, nd: int = 3) -> str:
    return "-" if math.isnan(x) else f"{x:+.{nd}f}"


@cli_main
def main(argv=None) -> None:
    p = Parser(__doc__)
    p.add_argument("run", help="a uam-compare output folder: its controllers are compared")
    p.add_argument("reference", help="a uam-compare output folder of the same condition and seed")
    a = p.parse_args(argv)
    try:
        rows = pair_runs(a.run, a.reference)
    except ValueError as e:
        p.error(str(e))
    if not rows:
        p.error("the runs share no episodes of two different controllers")
    print("controller | reference | episodes | success | reference | only it won | only reference won | McNemar p | "
          "crossing diff [s] (95 % CI)")  # fmt: skip
    for r in rows:
        print(
            f"{r['controller']} | {r['reference']} | {r['episodes']} | {100 * r['success']:.2f} % | "
            f"{100 * r['reference_success']:.2f} % | {r['only_controller_won']} | {r['only_reference_won']} | "
            f"{r['mcnemar_p']:.3g} | {_f(r['crossing_diff'])} ({_f(r['crossing_diff_ci_low'])}, "
            f"{_f(r['crossing_diff_ci_high'])})"
        )


if __name__ == "__main__":
    main()
