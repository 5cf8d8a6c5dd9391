"""Put every controller side by side on identical seeded traffic (the project's main job).

uam-compare                              # all controllers, shipped policies, 2000 episodes -> out/compare
uam-compare --quick                      # 200 episodes
uam-compare --policy runs/ppo/best_model.zip --controllers fcfs masked
uam-compare --backend ray                # same results, on Ray (pip install 'uam-merge[ray]')
"""

from __future__ import annotations

import argparse

from uam_baselines.compare import compare
from uam_baselines.runner import Condition
from uam_baselines.zoo import CONTROLLERS, DEFAULT_COMPARISON

from uam.scenario import TRAFFIC_PRESETS, traffic_preset


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--controllers",
        nargs="+",
        default=DEFAULT_COMPARISON,
        choices=sorted(CONTROLLERS),
        help="registry names (default: all)",
    )
    p.add_argument("--policy", nargs="*", default=[], help="extra policy .zip files (card .json beside each)")
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--quick", action="store_true", help="200 episodes")
    p.add_argument("--seed", type=int, default=2023)
    p.add_argument("--preset", default="training", choices=sorted(TRAFFIC_PRESETS), help="traffic distribution")
    p.add_argument("--inter-arrival-mean", type=float, default=None, help="override lambda [s]")
    p.add_argument("--n-routes", type=int, nargs="+", default=None, help="override the entry-route counts")
    p.add_argument("--out", default="out/compare", help="output folder")
    p.add_argument("--workers", type=int, default=None, help="parallel workers (default: all cores)")
    p.add_argument("--backend", choices=["local", "ray"], default="local")
    p.add_argument("--ray-address", default=None, help="an existing Ray cluster (default: start one here)")
    p.add_argument("--reference", default=None, help="controller the paired tests compare against")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.episodes < 1:
        p.error(f"--episodes must be >= 1; got {a.episodes}")
    n = 200 if a.quick else a.episodes
    ctls = list(a.controllers) + list(a.policy)
    overrides, label = {}, f"{a.preset} distribution"
    if a.inter_arrival_mean is not None:
        overrides["inter_arrival_mean"] = a.inter_arrival_mean
        label += f", lambda = {a.inter_arrival_mean:g} s"
    if a.n_routes is not None:
        overrides["n_routes_choices"] = tuple(a.n_routes)
        label += f", {'/'.join(map(str, a.n_routes))} entry routes"
    cond = Condition(traffic=traffic_preset(a.preset, **overrides), seed=a.seed, episodes=n, label=label)
    res = compare(
        ctls,
        a.out,
        workers=a.workers,
        backend=a.backend,
        ray_address=a.ray_address,
        reference=a.reference,
        progress=not a.no_progress,
        condition=cond,
    )
    print(res["table"])
    print(
        f"\n{n} paired episodes (seed {a.seed}); files written to {a.out}/: summary.md, summary.csv, "
        "episodes.csv, paired.csv, summary.json, comparison.png, actions_by_distance.png"
    )


if __name__ == "__main__":
    main()
