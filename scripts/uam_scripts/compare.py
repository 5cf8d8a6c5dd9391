"""Put every controller side by side on identical seeded traffic (the project's main job).

uam-compare                              # all controllers, shipped policies, 2000 episodes -> out/compare
uam-compare --quick                      # 200 episodes -> out/compare_quick
uam-compare --controllers fcfs masked --policy runs/ppo/best_model.zip --label my-ppo
uam-compare --backend ray                # same results, on Ray (pip install 'uam-merge[ray]')
uam-compare --blocked                    # Experiment III: one random aircraft per episode ignores commands
uam-compare --preset figure2 --inter-arrival-mean 5                 # Experiment I: Figure 2 sector, lambda 5 s
uam-compare --preset figure2 --entry-speed 80 --entry-aircraft 5    # Experiment II: aircraft 5 enters at 80 m/s
uam-compare --quick --replays 3          # and pages replaying each controller's first 3 failures, in summary.md
uam-compare --sim bluesky --controllers none fcfs mvp   # flown in BlueSky (pip install 'uam-merge[bluesky]')
uam-compare --sim core bluesky --controllers fcfs tbs   # both, and OUT/sim_to_sim.md: core vs BlueSky, paired

With both simulators, each one's files go to OUT/core/ and OUT/bluesky/, and sim_to_sim.md /
sim_to_sim.csv in OUT/ put each controller's two results side by side (McNemar's exact test on
success, the paired crossing-time difference).

Every value is checked (and every --policy loaded) before any episode is flown;
Ctrl-C stops the workers and exits with status 130.
"""

from __future__ import annotations

from uam_baselines.cli import (
    add_condition_args,
    add_traffic_args,
    check_out_dir,
    condition_flags,
    condition_from_args,
    preload_policies,
    traffic_from_args,
)
from uam_baselines.controllers.registry import CONTROLLERS, DEFAULT_COMPARISON, make_rule
from uam_baselines.evaluation.evaluate import SIMS
from uam_baselines.evaluation.runner import Condition
from uam_baselines.flags import Parser, non_negative_int, positive_int
from uam_baselines.integrations.bluesky_sim import INSTALL_HINT, available
from uam_baselines.report.compare import compare, display_name, write_sim_to_sim
from uam_baselines.signals import cli_main

QUICK_EPISODES = 200


@cli_main
def main(argv=None) -> None:
    p = Parser(__doc__)
    p.add_argument(
        "--controllers",
        nargs="*",
        default=DEFAULT_COMPARISON,
        choices=sorted(CONTROLLERS),
        metavar="NAME",
        help=f"registry names, from {sorted(CONTROLLERS)}",
    )
    p.add_argument(
        "--policy",
        nargs="*",
        default=[],
        metavar="ZIP",
        help="extra policy .zip files: a shipped one, or a run's best_model.zip / final_model.zip / checkpoint",
    )
    p.add_argument(
        "--label",
        nargs="*",
        default=[],
        help="display names of the --policy files, one each (default: the run's folder name)",
    )
    p.add_argument("--episodes", type=positive_int, default=2000, help="paired scenarios")
    p.add_argument("--quick", action="store_true", help=f"{QUICK_EPISODES} episodes, written to out/compare_quick")
    p.add_argument("--seed", type=non_negative_int, default=2023, help="scenario k is drawn from [seed, k]")
    add_traffic_args(p)
    add_condition_args(p)
    p.add_argument("--out", default=None, help="output folder (default: out/compare, or out/compare_quick)")
    p.add_argument("--workers", type=positive_int, default=None, help="parallel workers (default: all cores)")
    p.add_argument(
        "--sim",
        nargs="+",
        choices=SIMS,
        default=["core"],
        metavar="SIM",
        help=f"the simulator, from {list(SIMS)}: the project's core, or BlueSky (every controller flies BlueSky's "
        "dynamics; docs/bluesky.md); both: each flown, and the two side by side in OUT/sim_to_sim.md",
    )
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: start one here)")
    p.add_argument(
        "--reference",
        default=None,
        help="controller the paired tests compare against: a name, a --policy path or its label "
        "(default: ppo, else masked, else fcfs, else the first)",
    )
    p.add_argument(
        "--replays",
        type=non_negative_int,
        default=0,
        metavar="K",
        help="fly each controller's first K failures again and write them as replay pages (OUT/replays/*.html, "
        "one self-contained file each, to open in a browser), linked from summary.md's table",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = p.parse_args(argv)
    n = QUICK_EPISODES if a.quick else a.episodes
    out = check_out_dir(p, a.out or ("out/compare_quick" if a.quick else "out/compare"), create=False)
    ctls = list(dict.fromkeys(list(a.controllers) + list(a.policy)))
    if not ctls:
        p.error("--controllers/--policy: nothing to compare")
    labels = preload_policies(p, a.policy, a.label)
    names = {c: labels.get(c) or display_name(c) for c in ctls}
    dup = sorted({v for v in names.values() if list(names.values()).count(v) > 1})
    if dup:
        p.error(f"--label: display names must be unique; {dup} names more than one controller")
    reference = None
    if a.reference is not None:
        by_name = {**{c: c for c in ctls}, **{v: c for c, v in names.items()}}
        if a.reference not in by_name:
            p.error(f"--reference must be one of the compared controllers {sorted(by_name)}; got {a.reference!r}")
        reference = by_name[a.reference]
    sims = [s for s in SIMS if s in a.sim]
    if len(sims) < len(a.sim):
        p.error(f"--sim takes each of {list(SIMS)} at most once; got {a.sim}")
    if "bluesky" in sims and not available():
        p.error(f"--sim bluesky needs BlueSky: {INSTALL_HINT}")
    if "bluesky" in sims and a.replays:
        p.error("--replays flies the failures again in the core: not with --sim bluesky")
    if a.backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            p.error("--backend ray needs Ray: pip install 'uam-merge[ray]'")
    traffic, label = traffic_from_args(p, a)
    perturb, label = condition_from_args(p, a, traffic, label)
    # a rule refuses a sector it cannot plan for (the look-ahead: fly-by turns): one line, not a worker's traceback
    for c in ctls:
        if c in CONTROLLERS and CONTROLLERS[c].rule is not None:
            try:
                make_rule(c, sector=Condition(traffic=traffic, **perturb).sector)
            except ValueError as e:
                p.error(f"--controllers {c}: {e}")
    check_out_dir(p, out)  # every check passed: now create it
    conds = {
        sim: Condition(
            traffic=traffic,
            seed=a.seed,
            episodes=n,
            label=label + (", flown in BlueSky" if sim == "bluesky" else ""),
            sim=sim,
            **perturb,
        )
        for sim in sims
    }
    results = {}
    for sim, cond in conds.items():
        if len(sims) > 1:
            print(f"{'BlueSky' if sim == 'bluesky' else 'core'}:", flush=True)
        results[sim] = res = compare(
            ctls,
            out if len(sims) == 1 else out / sim,
            workers=a.workers,
            backend=a.backend,
            ray_address=a.ray_address,
            reference=reference,
            progress=not a.no_progress,
            condition=cond,
            labels=labels,
            replays=a.replays,
            demo_flags=condition_flags(a),
        )
        print(res["table"] + ("\n" if len(sims) > 1 else ""))
    files = "summary.md, summary.csv, episodes.csv, paired.csv, summary.json, comparison.png, actions_by_distance.png"
    if len(sims) > 1:
        core, bluesky = results["core"]["records"], results["bluesky"]["records"]
        s2s = write_sim_to_sim(core, bluesky, out, conds["core"], ctls, labels)
        print("core vs BlueSky, paired:")
        print(s2s["table"])
        print(
            f"\n{n} paired episodes (seed {a.seed}); files written to {out}/: sim_to_sim.md, sim_to_sim.csv, "
            f"and in core/ and bluesky/ each: {files}"
        )
        return
    pages = sum(len(v) for v in res["replays"].values())
    print(
        f"\n{n} paired episodes (seed {a.seed}); files written to {out}/: {files}"
        + (f", replays/ ({pages} pages of failures)" if a.replays else "")
    )


if __name__ == "__main__":
    main()
