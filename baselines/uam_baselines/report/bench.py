"""Throughput benchmarks (figures printed, never asserted in tests).

Env figures use random actions from a seeded Generator. The training figure
compares SB3 PPO on ``uam/Merge-v0`` with SB3 PPO on ``CartPole-v1`` under
identical settings (MlpPolicy 64x64, n_steps 2048, batch 64, 10 epochs, 4
DummyVecEnv envs, one torch thread), measured back to back in one process, so
the ratio is what the environment costs PPO.
"""

from __future__ import annotations

import time
from dataclasses import asdict

import gymnasium
import numpy as np

import uam  # noqa: F401  (registers the gymnasium ids)
from uam.centralized import CentralizedMergeEnv
from uam.core import MergeSim
from uam.metrics import stream_metrics
from uam.parallel import MergeParallelEnv
from uam.params import SectorParams
from uam.scenario import sample_scenarios, traffic_preset
from uam.vehicles import with_vehicles
from uam_baselines.controllers.rules import NoAction
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, run_conditions, run_pool
from uam_baselines.learn.ppo_centralized import RECIPES, CentralizedConfig, make_vec_env
from uam_baselines.report.capacity import CapacityPoint, run_point_task

__all__ = [
    "bench_core",
    "bench_centralized",
    "bench_parallel",
    "bench_no_controller",
    "bench_ppo",
    "bench_single",
    "bench_vector",
    "bench_vector_aircraft",
    "bench_ppo_recipes",
    "bench_stream",
    "bench_bluesky",
]


def bench_core(steps: int = 100_000, seed: int = 0) -> float:
    sim = MergeSim()
    rng = np.random.default_rng(seed)
    scen = sample_scenarios(seed, 2000)
    targets = rng.integers(0, 10, size=steps)
    deltas = rng.choice([-1, 1], size=steps)
    sim.reset(scen[0])
    k = 1
    t = time.perf_counter()
    for n in range(steps):
        sim.command_one(int(targets[n]), int(deltas[n]))
        sim.step()
        if sim.terminated:
            sim.reset(scen[k % len(scen)])
            k += 1
    return steps / (time.perf_counter() - t)


def bench_centralized(steps: int = 100_000, seed: int = 0) -> float:
    env = CentralizedMergeEnv()
    env.reset(seed=seed)
    acts = np.random.default_rng(seed).integers(0, env.action_space.n, size=steps).tolist()
    t = time.perf_counter()
    for n in range(steps):
        if env.step(acts[n])[2]:
            env.reset()
    return steps / (time.perf_counter() - t)


def bench_parallel(steps: int = 20_000, seed: int = 0) -> tuple[float, float]:
    """Returns (env steps/s, aircraft decisions/s)."""
    env = MergeParallelEnv()
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    decisions = 0
    t = time.perf_counter()
    for _ in range(steps):
        acts = {a: int(u) for a, u in zip(env.agents, rng.integers(0, 3, size=len(env.agents)))}
        decisions += len(acts)
        env.step(acts)
        if not env.agents:
            env.reset()
    dt = time.perf_counter() - t
    return steps / dt, decisions / dt


def bench_no_controller(episodes: int = 2000, seed: int = 0) -> tuple[float, float]:
    """Episodes/s of the no-controller evaluation: (bare core, through the batched evaluator)."""

    scen = sample_scenarios(seed, episodes)
    sim = MergeSim()
    t = time.perf_counter()
    for sc in scen:
        sim.reset(sc)
        while not sim.terminated:
            sim.step()
    core = episodes / (time.perf_counter() - t)
    t = time.perf_counter()
    evaluate(NoAction(), scen)
    full = episodes / (time.perf_counter() - t)
    return core, full


def bench_ppo(steps: int = 32_768, seed: int = 0) -> dict[str, float]:
    """SB3 PPO steps/s on uam/Merge-v0 and on CartPole-v1, identical settings, one run."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env

    torch.set_num_threads(1)
    out = {}
    for env_id in ("CartPole-v1", "uam/Merge-v0"):
        vec = make_vec_env(env_id, n_envs=4, seed=seed)
        model = PPO("MlpPolicy", vec, n_steps=2048, batch_size=64, n_epochs=10, seed=seed, device="cpu")
        t = time.perf_counter()
        model.learn(total_timesteps=steps)
        out[env_id] = model.num_timesteps / (time.perf_counter() - t)
    out["ratio"] = out["uam/Merge-v0"] / out["CartPole-v1"]
    return out


def dynamics_paths() -> list[tuple[str, dict]]:
    """The real-dynamics env options benchmarked beside the paper's defaults (label, env kwargs):
    a 1 m/s^2 acceleration limit, and the mixed ``bluesky`` vehicle preset at 1 m/s^2 with the
    observation that carries the types."""
    mixed = with_vehicles(traffic_preset("training"), "bluesky", SectorParams(accel=1.0))
    return [
        ("accel 1 m/s^2", {"accel": 1.0}),
        ("mixed preset at 1 m/s^2", {"accel": 1.0, "traffic": mixed, "observation": "cleared+type"}),
    ]


def bench_single(env_id: str, steps: int = 50_000, seed: int = 0, **env_kwargs) -> float:
    """Steps/s of one ``gymnasium.make(env_id, **env_kwargs)`` with random actions (reset on
    episode end)."""

    env = gymnasium.make(env_id, **env_kwargs).unwrapped  # no wrappers: the env's own cost
    env.action_space.seed(seed)
    actions = [int(env.action_space.sample()) for _ in range(steps)]
    env.reset(seed=seed)
    t = time.perf_counter()
    for a in actions:
        _, _, term, trunc, _ = env.step(a)
        if term or trunc:
            env.reset()
    return steps / (time.perf_counter() - t)


def bench_vector(env_id: str, num_envs: int, steps: int, mode: str, seed: int = 0) -> float:
    """Env-steps/s (``num_envs`` x vector steps per second) of ``gymnasium.make_vec`` with
    random actions and Gymnasium's autoreset."""
    return bench_vector_aircraft(env_id, num_envs, steps, mode, seed)[0]


def bench_vector_aircraft(
    env_id: str, num_envs: int, steps: int, mode: str, seed: int = 0, **env_kwargs
) -> tuple[float, float]:
    """(env-steps/s, aircraft-steps/s) of ``gymnasium.make_vec`` (``env_kwargs`` to the env) with
    random actions and Gymnasium's autoreset; aircraft-steps count the aircraft in the sector
    each step (``info["active"]``; 0 for envs without that key)."""

    envs = gymnasium.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode, **env_kwargs)
    envs.action_space.seed(seed)
    actions = [envs.action_space.sample() for _ in range(steps)]
    envs.reset(seed=seed)
    aircraft = 0
    t = time.perf_counter()
    for a in actions:
        info = envs.step(a)[4]
        if "active" in info:
            aircraft += int(np.count_nonzero(info["active"]))
    dt = time.perf_counter() - t
    envs.close()
    return num_envs * steps / dt, aircraft / dt


def bench_ppo_recipes(steps: int = 65_536, seed: int = 0) -> dict[str, float]:
    """SB3 PPO steps/s, back to back in one process: the paper's recipe on ``uam/Merge-v0``
    (4 DummyVecEnv single envs), the fast recipe on the batched core
    (:data:`uam_baselines.learn.ppo_centralized.RECIPES`), and the fast recipe on ``CartPole-v1``
    (a DummyVecEnv of as many single envs)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env as sb3_make_vec_env

    torch.set_num_threads(1)
    fast = RECIPES["fast"]
    out = {}
    runs = {
        "paper recipe, uam/Merge-v0 (4 DummyVecEnv)": CentralizedConfig(),
        "fast recipe, uam/Merge-v0 (batched core)": CentralizedConfig(**{**fast, "masked": False}),
        "fast recipe, CartPole-v1 (DummyVecEnv)": CentralizedConfig(**{**fast, "masked": False}),
    }
    for name, cfg in runs.items():
        if "CartPole" in name:
            vec = sb3_make_vec_env("CartPole-v1", n_envs=cfg.n_envs, seed=seed)
        else:
            vec = make_vec_env(cfg)
        kw = cfg.ppo_kwargs()
        model = PPO("MlpPolicy", vec, **kw)
        n = max(steps, cfg.n_steps * cfg.n_envs * 2)
        t = time.perf_counter()
        model.learn(total_timesteps=n)
        out[name] = model.num_timesteps / (time.perf_counter() - t)
    return out


def bench_stream(hours: int = 100, demand: float = 900.0, slots: int = 10, workers: int = 2) -> dict[str, float]:
    """Wall time of ``hours`` one-hour streams flown by FCFS (``order="merge"``) at ``demand``,
    in tasks of 10 streams over ``workers`` processes (the capacity sweep's own path,
    :func:`uam_baselines.report.capacity.run_point`); returns seconds, sector hours and the
    aircraft flight hours flown."""

    sizes = [min(10, hours - 10 * k) for k in range(-(-hours // 10))]
    tasks = [asdict(CapacityPoint("fcfs", "training", slots, demand, k, h)) for k, h in enumerate(sizes)]
    recs: list = []
    t = time.perf_counter()
    if workers == 1:
        for task in tasks:
            recs.extend(run_point_task(task))
    else:
        run_pool(tasks, lambda i, r: recs.extend(r), workers, fn=run_point_task)
    wall = time.perf_counter() - t
    m = stream_metrics(recs, SectorParams())
    return {"seconds": wall, "sector_hours": m["hours"], "flight_hours": m["flight_hours"], "aircraft": m["aircraft"]}


def bench_bluesky(episodes: int = 500, workers: tuple[int, ...] = (1, 2), controller: str = "fcfs") -> list[dict]:
    """Wall time of ``episodes`` training-distribution episodes (seed 2023) flown by
    ``controller`` through ``uam-compare``'s own path (:func:`run_conditions`): in the core
    with one worker, then in BlueSky (the ``bluesky`` extra) with each number of ``workers``
    (one BlueSky process each, its start-up included). Rows: sim, workers, seconds,
    episode-seconds flown (the sum of the episodes' lengths) and episode-seconds per second."""
    rows = []
    runs = [("core", 1)] + [("bluesky", w) for w in workers]
    for sim, w in runs:
        cond = Condition(seed=2023, episodes=episodes, sim=sim)
        t = time.perf_counter()
        (recs,) = run_conditions([controller], [cond], workers=w, progress=False)
        wall = time.perf_counter() - t
        flown = float(sum(r["length"] for r in recs))
        rows.append({"sim": sim, "workers": w, "seconds": wall, "episode_seconds": flown, "rate": flown / wall})
    return rows
