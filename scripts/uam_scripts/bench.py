"""Print throughput figures for the simulator, both envs, evaluation and PPO training.

uam-bench            # env figures (~1 minute)
uam-bench --ppo      # plus PPO on uam/Merge-v0 vs CartPole-v1, same settings, same run
uam-bench --vector   # plus single and vector envs next to Gymnasium's CartPole-v1, same run
uam-bench --recipes  # plus PPO steps/s: paper recipe, fast recipe (batched core), fast recipe on CartPole
uam-bench --stream   # plus 100 one-hour streams of FCFS at 900 aircraft/h on two workers (the capacity sweep's path)
"""

from __future__ import annotations

from uam_baselines.flags import Parser, positive_int
from uam_baselines.integrations.bluesky_sim import available
from uam_baselines.report.bench import (
    bench_bluesky,
    bench_centralized,
    bench_core,
    bench_no_controller,
    bench_parallel,
    bench_ppo,
    bench_ppo_recipes,
    bench_single,
    bench_stream,
    bench_vector,
    bench_vector_aircraft,
    dynamics_paths,
)


def main(argv=None) -> None:
    p = Parser(__doc__)
    p.add_argument("--ppo", action="store_true", help="also benchmark PPO training against CartPole")
    p.add_argument("--ppo-steps", type=positive_int, default=32_768, help="PPO steps per env id")
    p.add_argument(
        "--vector",
        action="store_true",
        help="also single envs and make_vec at B = 16, 256, 4096 next to CartPole-v1 "
        "(both through their vector_entry_point: Gymnasium's numpy CartPole, uam's batched core; "
        "and uam/Merge-v0 as a SyncVectorEnv of single envs)",
    )
    p.add_argument(
        "--recipes",
        action="store_true",
        help="also PPO training steps/s of the paper recipe, the fast recipe and the fast recipe on CartPole-v1",
    )
    p.add_argument("--stream", action="store_true", help="also 100 simulated hours of FCFS in the stream")
    p.add_argument(
        "--bluesky",
        action="store_true",
        help="also FCFS on 500 episodes (100 with --quick) in the core and in BlueSky with 1 and 2 processes "
        "(the bluesky extra)",
    )
    p.add_argument("--quick", action="store_true", help="fewer steps")
    a = p.parse_args(argv)
    if a.bluesky and not available():
        p.error("--bluesky needs the bluesky extra: pip install 'uam-merge[bluesky]'")
    f = 0.2 if a.quick else 1.0
    rows = [("core (MergeSim), random commands", f"{bench_core(int(100_000 * f)):,.0f} steps/s")]
    rows.append(("uam/Merge-v0 (centralized), random actions", f"{bench_centralized(int(100_000 * f)):,.0f} steps/s"))
    ps, pd = bench_parallel(int(20_000 * f))
    rows.append(("MergeParallelEnv, random actions", f"{ps:,.0f} steps/s ({pd:,.0f} aircraft decisions/s)"))
    core, full = bench_no_controller(int(2000 * f))
    rows.append(("no-controller evaluation, bare core", f"{core:,.0f} episodes/s"))
    rows.append(("no-controller evaluation, uam_baselines.evaluation.evaluate", f"{full:,.0f} episodes/s"))
    rows.append(("BlueSky-Gym MergeEnv-v0 (measured once on this kind of machine, for scale)", "~109 steps/s"))
    if a.ppo:
        r = bench_ppo(a.ppo_steps)
        rows.append(("SB3 PPO on CartPole-v1", f"{r['CartPole-v1']:,.0f} steps/s"))
        rows.append(("SB3 PPO on uam/Merge-v0 (same settings)", f"{r['uam/Merge-v0']:,.0f} steps/s"))
        rows.append(("ratio uam / CartPole", f"{r['ratio']:.1%}"))
    if a.vector:
        cp, me = bench_single("CartPole-v1", int(50_000 * f)), bench_single("uam/Merge-v0", int(50_000 * f))
        rows.append(("CartPole-v1, single env", f"{cp:,.0f} steps/s"))
        rows.append(("uam/Merge-v0, single env", f"{me:,.0f} steps/s ({me / cp:.2f}x CartPole)"))
        for label, kw in dynamics_paths():
            m = bench_single("uam/Merge-v0", int(50_000 * f), **kw)
            rows.append((f"uam/Merge-v0, single env, {label}", f"{m:,.0f} steps/s ({m / cp:.2f}x CartPole)"))
        for b in (16, 256, 4096):
            n = max(2, int(f * 200_000 / b))
            c = bench_vector("CartPole-v1", b, n * 4, "vector_entry_point")
            u, ac = bench_vector_aircraft("uam/Merge-v0", b, n * 2, "vector_entry_point")
            rows.append((f"make_vec B = {b}: CartPole-v1 vector_entry_point", f"{c:,.0f} env-steps/s"))
            rows.append(
                (
                    f"make_vec B = {b}: uam/Merge-v0 vector_entry_point (batched core)",
                    f"{u:,.0f} env-steps/s ({u / c:.3f}x CartPole), {ac:,.0f} aircraft-steps/s",
                )
            )
            if b <= 256:
                s = bench_vector("uam/Merge-v0", b, max(2, n // 4), "sync")
                rows.append((f"make_vec B = {b}: uam/Merge-v0 sync", f"{s:,.0f} env-steps/s ({s / c:.3f}x CartPole)"))
            if b == 256:  # the per-env sampler (the trainers') and the real-dynamics paths, same run
                u, ac = bench_vector_aircraft("uam/Merge-v0", b, n * 2, "vector_entry_point", sampler="per-env")
                rows.append(
                    (
                        f"make_vec B = {b}: uam/Merge-v0 vector_entry_point, sampler='per-env'",
                        f"{u:,.0f} env-steps/s ({u / c:.3f}x CartPole), {ac:,.0f} aircraft-steps/s",
                    )
                )
                for label, kw in dynamics_paths():
                    u, ac = bench_vector_aircraft("uam/Merge-v0", b, n * 2, "vector_entry_point", **kw)
                    rows.append(
                        (
                            f"make_vec B = {b}: uam/Merge-v0 vector_entry_point, {label}",
                            f"{u:,.0f} env-steps/s ({u / c:.3f}x CartPole), {ac:,.0f} aircraft-steps/s",
                        )
                    )
    if a.bluesky:
        res = bench_bluesky(100 if a.quick else 500)
        core = res[0]["rate"]
        for r in res:
            rows.append(
                (
                    f"FCFS, {r['episode_seconds']:,.0f} episode-seconds in {r['sim']}, {r['workers']} worker(s)",
                    f"{r['seconds']:,.1f} s, {r['rate']:,.0f} episode-seconds/s ({r['rate'] / core:.4f}x the core)",
                )
            )
    if a.recipes:
        r = bench_ppo_recipes(a.ppo_steps * 2)
        base = next(iter(r.values()))
        for k, v in r.items():
            rows.append((f"SB3 PPO, {k}", f"{v:,.0f} steps/s ({v / base:.2f}x the paper recipe)"))
    if a.stream:
        r = bench_stream(100)
        rows.append(
            (
                "uam/MergeStream-v0: FCFS, 100 one-hour streams at 900/h, S = 10, 2 workers",
                f"{r['seconds']:.1f} s for {r['sector_hours']:.0f} sector hours ({r['flight_hours']:.0f} aircraft "
                f"flight hours, {r['aircraft']:,} aircraft)",
            )
        )
    w = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{w}}  result")
    print("-" * (w + 30))
    for k, v in rows:
        print(f"{k:<{w}}  {v}")


if __name__ == "__main__":
    main()
