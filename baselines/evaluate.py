"""Run any controller over a list of Scenarios -> one record per episode.

Every controller flies the same list of scenarios, so comparisons are paired.
Episodes run in lock-step batches so that a neural policy is queried once per
step for the whole batch.

A controller is any object with ``kind`` and ``act``:

* ``kind == "centralized"``: ``act(obs (B, 3N), masks (B, 2N+1)) -> actions (B,)``
  in the paper's action space (:class:`uam.CentralizedController`);
* ``kind == "decentralized"``: ``act(obs (M, D)) -> actions (M,)`` in {0, 1, 2},
  one row per aircraft in the sector (:class:`uam.MergeParallelEnv`), and an
  attribute ``env_kwargs`` (e.g. ``{"k_intruders": 4}``) for the env it expects.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from uam.centralized import CentralizedController, action_masks, fold_actions
from uam.core import ACTIVE, BatchSim, changes_speed, global_observation, team_reward_terms
from uam.metrics import BIN_WIDTH, ActionLog, episode_record
from uam.parallel import MergeParallelEnv
from uam.params import check
from uam.scenario import Scenario

__all__ = ["evaluate", "DEFAULT_BATCH"]

DEFAULT_BATCH = 1000


def _progress(total: int, desc: str | None, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm.auto import tqdm
    except ImportError:  # tqdm comes with the train extra
        return None
    return tqdm(total=total, desc=desc, unit="ep", leave=False)


def evaluate(
    controller: Any,
    scenarios: Sequence[Scenario],
    env_kwargs: dict | None = None,
    batch: int = DEFAULT_BATCH,
    progress: bool = False,
    desc: str | None = None,
    episode_offset: int = 0,
) -> list[dict]:
    """Fly ``controller`` over ``scenarios``; returns records in scenario order.

    ``env_kwargs`` go to the env (e.g. ``sector=``); ``episode_offset`` is added
    to the episode numbers in the records (for chunks of a longer list).
    """
    kind = getattr(controller, "kind", None)
    check(kind in ("centralized", "decentralized"), "controller.kind", "'centralized' or 'decentralized'", kind)
    check(isinstance(batch, int) and batch >= 1, "batch", "an integer >= 1", batch)
    if not scenarios:
        return []
    n = scenarios[0].n_aircraft
    check(
        all(s.n_aircraft == n for s in scenarios),
        "scenarios",
        f"scenarios of one aircraft count ({n})",
        sorted({s.n_aircraft for s in scenarios}),
    )
    want = getattr(controller, "n_aircraft", None)
    check(
        want is None or want == n,
        "scenarios",
        f"scenarios of {want} aircraft (the policy {getattr(controller, 'name', '')!r} was trained for N = {want})",
        f"{n} aircraft",
    )
    bar = _progress(len(scenarios), desc, progress)
    run = _run_centralized if kind == "centralized" else _run_decentralized
    try:
        recs = run(controller, scenarios, dict(env_kwargs or {}), min(batch, len(scenarios)), bar)
    finally:
        if bar is not None:
            bar.close()
    for r in recs:
        r["episode"] += episode_offset
    return sorted(recs, key=lambda r: r["episode"])


class _Row(NamedTuple):
    """One finished episode of a batch, as :func:`uam.metrics.episode_record` reads it."""

    crossing_times: np.ndarray
    success: bool
    collision: bool
    steps: int
    n: int


def _run_centralized(controller, scenarios, env_kwargs, batch, bar) -> list[dict]:
    """Lock-step episodes on the batched core, with the centralizer's own folding
    (:func:`uam.centralized.fold_actions`, :func:`uam.core.team_reward_terms`,
    :func:`uam.core.global_observation`): the records of :class:`uam.CentralizedController`."""
    n = scenarios[0].n_aircraft
    kw = {**getattr(controller, "env_kwargs", {}), **env_kwargs}  # the env the policy was trained on
    one = CentralizedController(n_aircraft=n, **kw)  # resolves and checks the env's parameters
    sector, rp = one.sector, one.reward_params
    one.close()
    sim = BatchSim(sector, n, batch)
    deltas = np.zeros((batch, n), dtype=np.int64)
    episode = np.full(batch, -1)
    ret = np.zeros(batch)
    n_act = np.zeros(batch, dtype=np.int64)
    n_inv = np.zeros(batch, dtype=np.int64)
    n_ina = np.zeros(batch, dtype=np.int64)
    log0 = ActionLog(sector.crossing_distance)
    up = np.zeros((batch, log0.n_bins), dtype=np.int64)
    down = np.zeros_like(up)
    records: list[dict] = []
    nxt = 0

    def load(rows: np.ndarray) -> None:
        nonlocal nxt
        k = min(rows.size, len(scenarios) - nxt)
        take, rest = rows[:k], rows[k:]
        if k:
            sim.load(take, scenarios[nxt : nxt + k])
            episode[take] = np.arange(nxt, nxt + k)
            nxt += k
            for arr in (ret, n_act, n_inv, n_ina):
                arr[take] = 0
            up[take] = 0
            down[take] = 0
        episode[rest] = -1

    load(np.arange(batch))
    live = episode >= 0
    obs = global_observation(sim)
    while live.any():
        rows = np.flatnonzero(live)
        masks = action_masks(sim, sector)
        a = np.zeros(batch, dtype=np.int64)
        a[rows] = np.asarray(controller.act(obs[rows], masks[rows])).reshape(-1)
        slot, delta, valid, inactive = fold_actions(sim, a, deltas)
        cmd = slot >= 0
        n_act += cmd
        n_inv += cmd & ~valid
        n_ina += inactive
        good = np.flatnonzero(cmd & valid)  # the commands that change a speed, by distance flown
        if good.size:
            bins = np.minimum(sim.progress[good, slot[good]] // BIN_WIDTH, log0.n_bins - 1).astype(np.int64)
            np.add.at(up, (good[delta[good] > 0], bins[delta[good] > 0]), 1)
            np.add.at(down, (good[delta[good] < 0], bins[delta[good] < 0]), 1)
        sim.step(deltas, rows=live)
        t = team_reward_terms(sim, cmd, rp)
        np.add(ret, t[:, 0] + t[:, 1] + t[:, 2] + t[:, 3], out=ret, where=live)
        ended = np.flatnonzero(live & sim.terminated)
        ct = sim.crossing_times
        for b in ended.tolist():
            log = ActionLog(sector.crossing_distance)
            log.up, log.down = up[b].copy(), down[b].copy()
            row = _Row(ct[b], bool(sim.success[b]), bool(sim.collision[b]), int(sim.steps[b]), n)
            records.append(
                episode_record(row, int(episode[b]), float(ret[b]), int(n_act[b]), int(n_inv[b]), log, int(n_ina[b]))
            )
            if bar is not None:
                bar.update(1)
        if ended.size:
            load(ended)
            live = episode >= 0
        obs = global_observation(sim)
    return records


def _run_decentralized(controller, scenarios, env_kwargs, batch, bar) -> list[dict]:
    n = scenarios[0].n_aircraft
    kw = {**getattr(controller, "env_kwargs", {}), **env_kwargs}
    envs = [MergeParallelEnv(n_aircraft=n, **kw) for _ in range(batch)]
    obs: list[dict] = [{} for _ in range(batch)]
    episode = [-1] * batch
    ret = [0.0] * batch
    n_act = [0] * batch
    n_inv = [0] * batch
    logs: list[ActionLog | None] = [None] * batch
    records: list[dict] = []
    nxt = 0
    s = envs[0].sector

    def load(b: int) -> None:
        nonlocal nxt
        if nxt < len(scenarios):
            obs[b] = envs[b].reset(options={"scenario": scenarios[nxt]})[0]
            episode[b], ret[b], n_act[b], n_inv[b] = nxt, 0.0, 0, 0
            logs[b] = ActionLog(s.crossing_distance)
            nxt += 1
        else:
            episode[b] = -1

    def finish(b: int) -> None:
        env = envs[b]
        records.append(episode_record(env.sim, episode[b], ret[b], n_act[b], n_inv[b], logs[b]))
        if bar is not None:
            bar.update(1)
        load(b)

    for b in range(batch):
        load(b)
        while episode[b] >= 0 and not envs[b].agents:  # a scenario that ends at reset
            finish(b)
    while True:
        live = [b for b in range(batch) if episode[b] >= 0]
        if not live:
            break
        names = [list(envs[b].agents) for b in live]
        stacked = np.concatenate([np.stack([obs[b][a] for a in nm]) for b, nm in zip(live, names)])
        actions = np.asarray(controller.act(stacked)).reshape(-1)
        pos = 0
        for b, nm in zip(live, names):
            env = envs[b]
            sim = env.sim
            acts = {}
            for a in nm:
                u = int(actions[pos])
                pos += 1
                acts[a] = u
                if u != 1:
                    i = env.agent_index(a)
                    d = u - 1
                    n_act[b] += 1
                    if changes_speed(sim.status[i] == ACTIVE, sim.speed[i], d, s):
                        logs[b].add(sim.progress[i], d)
                    else:
                        n_inv[b] += 1
            o, r, _, _, _ = env.step(acts)
            ret[b] += sum(r.values())
            obs[b] = o
            if not env.agents:
                finish(b)
                while episode[b] >= 0 and not envs[b].agents:
                    finish(b)
    return records
