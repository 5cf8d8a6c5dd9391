"""Print throughput figures for the simulator, both envs, evaluation and PPO training.

uam-bench            # env figures (~1 minute)
uam-bench --ppo      # plus PPO on uam/Merge-v0 vs CartPole-v1, same settings, same run
"""

from __future__ import annotations

import argparse

from uam_baselines.bench import bench_centralized, bench_core, bench_no_controller, bench_parallel, bench_ppo


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ppo", action="store_true", help="also benchmark PPO training against CartPole")
    p.add_argument("--ppo-steps", type=int, default=32_768)
    p.add_argument("--quick", action="store_true", help="fewer steps")
    a = p.parse_args(argv)
    f = 0.2 if a.quick else 1.0
    rows = [("core (MergeSim), random commands", f"{bench_core(int(100_000 * f)):,.0f} steps/s")]
    rows.append(("uam/Merge-v0 (centralized), random actions", f"{bench_centralized(int(100_000 * f)):,.0f} steps/s"))
    ps, pd = bench_parallel(int(20_000 * f))
    rows.append(("MergeParallelEnv, random actions", f"{ps:,.0f} steps/s ({pd:,.0f} aircraft decisions/s)"))
    core, full = bench_no_controller(int(2000 * f))
    rows.append(("no-controller evaluation, bare core", f"{core:,.0f} episodes/s"))
    rows.append(("no-controller evaluation, uam_baselines.evaluate", f"{full:,.0f} episodes/s"))
    rows.append(("BlueSky-Gym MergeEnv-v0 (measured once on this kind of machine, for scale)", "~109 steps/s"))
    if a.ppo:
        r = bench_ppo(a.ppo_steps)
        rows.append(("SB3 PPO on CartPole-v1", f"{r['CartPole-v1']:,.0f} steps/s"))
        rows.append(("SB3 PPO on uam/Merge-v0 (same settings)", f"{r['uam/Merge-v0']:,.0f} steps/s"))
        rows.append(("ratio uam / CartPole", f"{r['ratio']:.1%}"))
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  result")
    print("-" * (w + 30))
    for k, v in rows:
        print(f"{k:<{w}}  {v}")


if __name__ == "__main__":
    main()
