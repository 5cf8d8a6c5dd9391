"""Run any controller over a list of Scenarios -> one record per episode.

Every controller flies the same list of scenarios, so comparisons are paired.
Episodes run in lock-step batches so that a neural policy is queried once per
step for the whole batch.

A controller is any object with ``kind`` and ``act``:

* ``kind == "centralized"``: ``act(obs (B, 3N), masks (B, 2N+1)) -> actions (B,)``
  in the paper's action space (:class:`uam.CentralizedMergeEnv`);
* ``kind == "decentralized"``: ``act(obs (M, D)) -> actions (M,)`` in {0, 1, 2},
  one row per aircraft in the sector (:class:`uam.MergeParallelEnv`), and an
  attribute ``env_kwargs`` (e.g. ``{"k_intruders": 4}``) for the env it expects.

The simulator is the core's (``sim="core"``) or BlueSky (``sim="bluesky"``,
:class:`uam_baselines.integrations.bluesky_sim.BlueSkyWorld`: the same observations, commands,
rewards and records, the motion flown by BlueSky; docs/bluesky.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np

from uam import local
from uam.core import BatchSim, changes_speed, reward_sum, team_reward_terms
from uam.metrics import BIN_WIDTH, ActionLog, episode_record
from uam.parallel import MergeParallelEnv
from uam.params import OBJECTIVES, RewardParams, check, merge_arguments
from uam.scenario import Scenario
from uam.step import CentralizedStep
from uam_baselines.integrations import bluesky_sim
from uam_baselines.progress import progress_bar

__all__ = ["evaluate", "DEFAULT_BATCH", "SIMS", "make_world"]

DEFAULT_BATCH = 1000
SIMS = ("core", "bluesky")
"""The simulators :func:`evaluate` flies (``sim=``)."""


def make_world(sim: Any):
    """``sim`` as the evaluator's simulator: None for ``"core"`` (the batched core itself), a
    :class:`~uam_baselines.integrations.bluesky_sim.BlueSkyWorld` for ``"bluesky"``
    (``ImportError`` saying how to install BlueSky if it is missing), or an object with
    ``open``, ``load``, ``advance`` and ``close`` as it is."""
    if sim is None or sim == "core":
        return None
    if isinstance(sim, str):
        check(sim in SIMS, "sim", f"one of {list(SIMS)}", sim)
        if not bluesky_sim.available():
            raise ImportError(f"sim='bluesky' needs BlueSky: {bluesky_sim.INSTALL_HINT}")
        return bluesky_sim.BlueSkyWorld()
    ok = all(callable(getattr(sim, m, None)) for m in ("open", "load", "advance", "close"))
    check(ok, "sim", f"one of {list(SIMS)} or a simulator with open, load, advance and close", sim)
    return sim


def evaluate(
    controller: Any,
    scenarios: Sequence[Scenario],
    env_kwargs: dict | None = None,
    batch: int = DEFAULT_BATCH,
    progress: bool = False,
    desc: str | None = None,
    episode_offset: int = 0,
    sim: Any = "core",
) -> list[dict]:
    """Fly ``controller`` over ``scenarios``; returns records in scenario order.

    ``env_kwargs`` go to the env (e.g. ``sector=``); ``episode_offset`` is added
    to the episode numbers in the records (for chunks of a longer list); ``sim`` is the
    simulator (:data:`SIMS`, or a world object: :func:`make_world`).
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
    world = make_world(sim)
    bar = progress_bar(len(scenarios), desc, progress)
    run = _run_centralized if kind == "centralized" else _run_decentralized
    try:
        recs = run(controller, scenarios, dict(env_kwargs or {}), min(batch, len(scenarios)), bar, world)
    finally:
        if bar is not None:
            bar.close()
        if world is not None:
            world.close()
    for r in recs:
        r["episode"] += episode_offset
    return sorted(recs, key=lambda r: r["episode"])


class _ObjectiveReturns:
    """Each episode's return under every objective of :data:`uam.params.OBJECTIVES` (their
    default weights), whatever reward the env pays: ``return_paper``, ``return_delay`` in
    the records. A step's action term counts once whatever the number of commands."""

    def __init__(self, batch: int):
        self.params = {name: RewardParams(objective=name) for name in OBJECTIVES}
        self.ret = {name: np.zeros(batch) for name in OBJECTIVES}

    def add(self, sim: BatchSim, commanded: np.ndarray, rows: np.ndarray) -> None:
        for name, rp in self.params.items():
            np.add(self.ret[name], reward_sum(team_reward_terms(sim, commanded, rp)), out=self.ret[name], where=rows)

    def clear(self, rows: np.ndarray) -> None:
        for r in self.ret.values():
            r[rows] = 0.0

    def fields(self, b: int) -> dict[str, float]:
        return {f"return_{name}": float(r[b]) for name, r in self.ret.items()}


class _Row(NamedTuple):
    """One finished episode of a batch, as :func:`uam.metrics.episode_record` reads it."""

    crossing_times: np.ndarray
    success: bool
    collision: bool
    steps: int
    n: int


def _open(world, sector, n: int, batch: int) -> BatchSim:
    return BatchSim(sector, n, batch) if world is None else world.open(sector, n, batch)


def _run_centralized(controller, scenarios, env_kwargs, batch, bar, world=None) -> list[dict]:
    """Lock-step episodes on the batched core, with the centralizer's own step
    (:class:`uam.step.CentralizedStep`, the one ``uam/Merge-v0`` and its vector env take):
    the records of :class:`uam.CentralizedMergeEnv`."""
    n = scenarios[0].n_aircraft
    kw = {**getattr(controller, "env_kwargs", {}), **env_kwargs}  # the env the policy was trained on
    observation = kw.pop("observation", "paper")
    p = merge_arguments(n_aircraft=n, **kw)  # resolves and checks the env's parameters
    sector = p["sector"]
    sim = _open(world, sector, n, batch)
    step = CentralizedStep(sim, p["reward"], observation)
    returns = _ObjectiveReturns(batch)
    episode = np.full(batch, -1)
    ret = np.zeros(batch)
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
            if world is not None:
                world.load(take)
            episode[take] = np.arange(nxt, nxt + k)
            nxt += k
            ret[take] = 0
            up[take] = 0
            down[take] = 0
            step.clear(take)
            returns.clear(take)
        episode[rest] = -1

    def log_commands(slot: np.ndarray, delta: np.ndarray, valid: np.ndarray) -> None:
        good = np.flatnonzero((slot >= 0) & valid)  # the commands that change a speed, by distance flown
        if good.size:
            bins = np.minimum(sim.progress[good, slot[good]] // BIN_WIDTH, log0.n_bins - 1).astype(np.int64)
            np.add.at(up, (good[delta[good] > 0], bins[delta[good] > 0]), 1)
            np.add.at(down, (good[delta[good] < 0], bins[delta[good] < 0]), 1)

    load(np.arange(batch))
    live = episode >= 0
    obs = step.observe()
    while live.any():
        rows = np.flatnonzero(live)
        masks = step.masks()
        a = np.zeros(batch, dtype=np.int64)
        a[rows] = np.asarray(controller.act(obs[rows], masks[rows])).reshape(-1)
        out = step(a, rows=live, on_command=log_commands, advance=None if world is None else world.advance)
        np.add(ret, out.reward, out=ret, where=live)
        returns.add(sim, out.commanded, live)
        ended = np.flatnonzero(live & sim.terminated)
        ct = sim.crossing_times
        for b in ended.tolist():
            log = ActionLog(sector.crossing_distance)
            log.up, log.down = up[b].copy(), down[b].copy()
            row = _Row(ct[b], bool(sim.success[b]), bool(sim.collision[b]), int(sim.steps[b]), n)
            n_act, n_inv, n_ina = int(step.n_actions[b]), int(step.n_invalid[b]), int(step.n_inactive[b])
            rec = episode_record(row, int(episode[b]), float(ret[b]), n_act, n_inv, log, n_ina)
            records.append({**rec, **returns.fields(b)})
            if bar is not None:
                bar.update(1)
        if ended.size:
            load(ended)
            live = episode >= 0
        obs = step.observe()
    return records


def _run_decentralized(controller, scenarios, env_kwargs, batch, bar, world=None) -> list[dict]:
    """Lock-step episodes on the batched core, with :class:`uam.MergeParallelEnv`'s own rules
    (:mod:`uam.local`): the records of flying each scenario through that env's dicts.

    As the env does: the controller is asked for every agent; with ``skip_idle`` (default)
    seconds with no aircraft in the sector are flown without asking (they count in
    ``length``); with ``skip_idle=False`` aircraft that have not arrived are agents too (they
    observe zeros and have no say, but a non-hold action of theirs counts, as invalid).
    Observations and rewards are computed among the aircraft the env reports when its
    ``step`` returns (the agents before the step and the arrivals), so the return includes
    the rewards of aircraft on the step they leave or collide, and the intruders seen
    include an aircraft that has just left. Idle seconds are flown as lock-step steps of
    their own: a row whose ``step`` (or ``reset``) has not returned yet just has no agents.
    """
    n = scenarios[0].n_aircraft
    kw = {**getattr(controller, "env_kwargs", {}), **env_kwargs}
    one = MergeParallelEnv(n_aircraft=n, **kw)  # resolves and checks the env's parameters
    sector, k, skip, team = one.sector, one.k, one.skip_idle, one.team_reward
    lp, rp = one.local_reward, one.reward_params
    one.close()
    sim = _open(world, sector, n, batch)
    returns = _ObjectiveReturns(batch)
    episode = np.full(batch, -1)
    ret = np.zeros(batch)
    n_act = np.zeros(batch, dtype=np.int64)
    n_inv = np.zeros(batch, dtype=np.int64)
    log0 = ActionLog(sector.crossing_distance)
    up = np.zeros((batch, log0.n_bins), dtype=np.int64)
    down = np.zeros_like(up)
    members = np.zeros((batch, n), dtype=bool)  # whom the env reported when step/reset last returned
    before = np.zeros((batch, n), dtype=bool)  # the agents at each row's last commanded step
    commanded = np.zeros((batch, n), dtype=bool)  # and the speed changes it asked for
    fresh = np.zeros(batch, dtype=bool)  # loaded, reset not returned yet (idle seconds to fly)
    records: list[dict] = []
    nxt = 0

    def agents() -> np.ndarray:
        """(B, N): the env's ``agents`` (:func:`uam.local.agents`, the env's own rule)."""
        return local.agents(sim, skip)

    def finish(rows: np.ndarray) -> None:
        ct = sim.crossing_times
        for b in rows.tolist():
            log = ActionLog(sector.crossing_distance)
            log.up, log.down = up[b].copy(), down[b].copy()
            row = _Row(ct[b], bool(sim.success[b]), bool(sim.collision[b]), int(sim.steps[b]), n)
            rec = episode_record(row, int(episode[b]), float(ret[b]), int(n_act[b]), int(n_inv[b]), log)
            records.append({**rec, **returns.fields(b)})
            if bar is not None:
                bar.update(1)

    def load(rows: np.ndarray) -> None:
        """The next scenarios into ``rows`` (the env's reset, up to its idle seconds)."""
        nonlocal nxt
        m = min(rows.size, len(scenarios) - nxt)
        take, rest = rows[:m], rows[m:]
        episode[rest] = -1
        if not m:
            return
        sim.load(take, scenarios[nxt : nxt + m])
        if world is not None:
            world.load(take)
        episode[take] = np.arange(nxt, nxt + m)
        nxt += m
        for arr in (ret, n_act, n_inv):
            arr[take] = 0
        up[take] = 0
        down[take] = 0
        returns.clear(take)
        members[take] = agents()[take]
        fresh[take] = ~members[take].any(axis=1)  # with skip_idle, reset flies on to the first arrival

    load(np.arange(batch))
    deltas = np.zeros((batch, n), dtype=np.int64)
    act = np.ones((batch, n), dtype=np.int64)
    while True:
        live = episode >= 0
        if not live.any():
            break
        ask = agents()  # none in a row still flying the idle seconds of its step or reset
        ask &= live[:, None]
        deltas[...] = 0
        if ask.any():
            obs = local.local_observations(sim, members, k, owners=ask)
            act[...] = 1
            act[ask] = np.asarray(controller.act(obs[ask])).reshape(-1)
            delta = act - 1
            cmd = ask & (delta != 0)
            valid = cmd & changes_speed(sim.active, sim.cleared, delta, sector, sim.v_low, sim.v_high)
            n_act += cmd.sum(axis=1)
            n_inv += (cmd & ~valid).sum(axis=1)
            b, i = np.nonzero(valid)  # the commands that change a speed, by distance flown
            if b.size:
                bins = np.minimum(sim.progress[b, i] // BIN_WIDTH, log0.n_bins - 1).astype(np.int64)
                d = delta[b, i]
                np.add.at(up, (b[d > 0], bins[d > 0]), 1)
                np.add.at(down, (b[d < 0], bins[d < 0]), 1)
            np.multiply(delta, sim.active & ask, out=deltas)  # an aircraft not in the sector has no say
        asking = ask.any(axis=1)  # the rows stepped by the env's step now
        before[asking] = ask[asking]
        commanded[asking] = deltas[asking] != 0
        if world is None:
            sim.step(deltas, rows=live)
        else:
            world.advance(deltas, live)
        returns.add(sim, (deltas != 0).any(axis=1), live)
        # rows whose env.step/reset returns now (with skip_idle, only once an aircraft is in the sector)
        done = live & (sim.terminated | sim.active.any(axis=1)) if skip else live
        stepped = done & ~fresh
        if stepped.any():
            # the env reports these (not an aircraft arriving as the episode ends)
            np.copyto(members, local.reported(before, sim), where=stepped[:, None])
            rep = members & stepped[:, None]
            if team:
                r = local.team_rewards(sim, rep, commanded.any(axis=1), rp)
            else:
                r = local.local_rewards(sim, rep, commanded, lp)
            np.add(ret, r.cumsum(axis=1)[:, -1], out=ret, where=stepped)  # the agents' rewards, in slot order
        reset = done & fresh
        if reset.any():
            members[reset] = agents()[reset]
            fresh &= ~reset
        ended = np.flatnonzero(live & sim.terminated)
        if ended.size:
            finish(ended)
            load(ended)
    return records
