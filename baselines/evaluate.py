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
from typing import Any

import numpy as np

from uam.centralized import CentralizedController, decode_action
from uam.core import ACTIVE
from uam.metrics import ActionLog, episode_record
from uam.parallel import MergeParallelEnv
from uam.params import check
from uam.scenario import Scenario

__all__ = ["evaluate", "DEFAULT_BATCH"]

DEFAULT_BATCH = 64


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


def _run_centralized(controller, scenarios, env_kwargs, batch, bar) -> list[dict]:
    n = scenarios[0].n_aircraft
    kw = {**getattr(controller, "env_kwargs", {}), **env_kwargs}  # the env the policy was trained on
    envs = [CentralizedController(n_aircraft=n, **kw) for _ in range(batch)]
    obs = np.zeros((batch, 3 * n), dtype=np.float32)
    episode = [-1] * batch
    ret = [0.0] * batch
    logs: list[ActionLog | None] = [None] * batch
    records: list[dict] = []
    nxt = 0

    def load(b: int) -> None:
        nonlocal nxt
        if nxt < len(scenarios):
            obs[b] = envs[b].reset(options={"scenario": scenarios[nxt]})[0]
            episode[b], ret[b] = nxt, 0.0
            logs[b] = ActionLog(envs[b].sector.crossing_distance)
            nxt += 1
        else:
            episode[b] = -1

    for b in range(batch):
        load(b)
    while True:
        live = [b for b in range(batch) if episode[b] >= 0]
        if not live:
            break
        masks = np.stack([envs[b].action_masks() for b in live])
        actions = np.asarray(controller.act(obs[live], masks)).reshape(-1)
        for row, (b, a) in enumerate(zip(live, actions)):
            env = envs[b]
            a = int(a)
            i, d = decode_action(a)
            if i is not None and masks[row, a]:
                logs[b].add(env.sim.progress[i], d)
            o, r, term, _, _ = env.step(a)
            ret[b] += r
            if term:
                records.append(
                    episode_record(env.sim, episode[b], ret[b], env.n_actions, env.n_invalid, logs[b], env.n_inactive)
                )
                if bar is not None:
                    bar.update(1)
                load(b)
            else:
                obs[b] = o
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
                    i = env._index[a]
                    d = u - 1
                    n_act[b] += 1
                    ok = sim.status[i] == ACTIVE and (sim.speed[i] > s.v_min if d < 0 else sim.speed[i] < s.v_max)
                    if ok:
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
