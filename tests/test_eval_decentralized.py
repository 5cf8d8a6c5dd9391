"""Decentralized evaluation on the batched core: the records of a plain per-episode
MergeParallelEnv loop, and one copy of the per-aircraft rules (uam.local) for both."""

import math

import numpy as np
import pytest

import uam
from uam import local
from uam._kernels import AVAILABLE as NUMBA
from uam.core import ACTIVE, COLLIDED, LEFT, WAITING, BatchSim, changes_speed
from uam.metrics import ActionLog, episode_record
from uam.params import LocalRewardParams, TrafficParams
from uam.scenario import EXIT
from uam_baselines.evaluation.evaluate import evaluate


class HashController:
    """Seeded pseudo-random actions that depend on the observation row alone (not on which
    other rows share the call), about 1 in 3 a speed change."""

    kind = "decentralized"

    def __init__(self, seed: int, k_intruders: int = 4):
        self.env_kwargs = {"k_intruders": k_intruders}
        self.w = np.random.default_rng(seed).integers(1, 2**62, size=4 + 5 * k_intruders, dtype=np.uint64) | 1
        self.salt = np.uint64(seed * 0x9E3779B97F4A7C15 % 2**64)

    def act(self, obs: np.ndarray) -> np.ndarray:
        h = (obs.view(np.uint32).astype(np.uint64) * self.w).sum(axis=1, dtype=np.uint64) + self.salt
        h ^= h >> np.uint64(31)
        h *= np.uint64(0xBF58476D1CE4E5B9)
        h ^= h >> np.uint64(29)
        u = (h % np.uint64(6)).astype(np.int64)
        return np.where(u == 0, 0, np.where(u == 1, 2, 1))


def reference_records(controller, scenarios, env_kwargs=None):
    """One MergeParallelEnv per episode, stepped with dicts."""
    kw = {**controller.env_kwargs, **(env_kwargs or {})}
    env = uam.MergeParallelEnv(n_aircraft=scenarios[0].n_aircraft, **kw)
    s = env.sector
    out = []
    for ep, sc in enumerate(scenarios):
        obs, _ = env.reset(options={"scenario": sc})
        ret, n_act, n_inv, log = 0.0, 0, 0, ActionLog(s.crossing_distance)
        while env.agents:
            names = list(env.agents)
            actions = np.asarray(controller.act(np.stack([obs[a] for a in names]))).reshape(-1)
            sim = env.sim
            for a, u in zip(names, actions.tolist()):
                if u != 1:
                    i, d = env.agent_index(a), u - 1
                    n_act += 1
                    if changes_speed(sim.status[i] == ACTIVE, sim.speed[i], d, s):
                        log.add(sim.progress[i], d)
                    else:
                        n_inv += 1
            obs, r, _, _, _ = env.step(dict(zip(names, actions.tolist())))
            ret += sum(r.values())
        out.append(episode_record(env.sim, ep, ret, n_act, n_inv, log))
    return out


def same(x, y) -> bool:
    if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
        return True
    if isinstance(x, list):
        return len(x) == len(y) and all(same(p, q) for p, q in zip(x, y))
    return x == y


def assert_records_equal(got, want):
    assert len(got) == len(want)
    for g, w in zip(got, want):
        # the returns under every objective are the evaluator's own (tests/test_objectives.py)
        g = {k: v for k, v in g.items() if not k.startswith("return_")}
        assert g.keys() == w.keys()
        assert abs(g["return"] - w["return"]) <= 1e-9, (g["episode"], g["return"], w["return"])
        bad = [k for k in g if k != "return" and not same(g[k], w[k])]
        assert not bad, (g["episode"], {k: (g[k], w[k]) for k in bad})


CASES = {
    "k4": (4, 10, {}),
    "k2-team": (2, 10, {"team_reward": True}),
    "k9-no-skip": (9, 10, {"skip_idle": False}),
    "k6-n6-command-penalty": (6, 6, {"local_reward": LocalRewardParams(command=-0.01)}),
    "k3-n5-no-skip-team": (3, 5, {"skip_idle": False, "team_reward": True}),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_random_controller_matches_per_episode_loop(case):
    k, n, kw = CASES[case]
    ctl = HashController(seed=len(case), k_intruders=k)
    scen = uam.sample_scenarios(77, 40, TrafficParams(n_aircraft=n))
    want = reference_records(ctl, scen, kw)
    assert sum(r["n_actions"] for r in want) > 100 and sum(r["n_invalid"] for r in want) > 0
    for batch in (40, 7):
        assert_records_equal(evaluate(ctl, scen, kw, batch=batch), want)


@pytest.mark.parametrize("kw", [{}, {"team_reward": True}], ids=["local", "team"])
def test_shipped_policy_matches_per_episode_loop(kw):
    pytest.importorskip("torch")
    from uam_baselines.controllers.registry import make_controller

    ctl = make_controller("d2ma")
    scen = uam.sample_scenarios(2023, 30 if not kw else 10)
    want = reference_records(ctl, scen, kw)
    assert_records_equal(evaluate(ctl, scen, kw, batch=16), want)


# -- one copy of the rules: the env's observations and rewards --------------------
def old_relevance(sim, s, idx):
    """The per-subset rule the env had before uam.local (reference copy)."""
    L = s.route_length
    x, y = sim.x[idx], sim.y[idx]
    d = np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :])
    p = sim.progress[idx]
    on_exit = p >= L
    seg = np.where(on_exit, EXIT, sim.route_angle[idx])
    same_seg = seg[:, None] == seg[None, :]
    both_entry = ~on_exit[:, None] & ~on_exit[None, :]
    near = np.abs(L - p) < s.outer_boundary
    mixed = (on_exit[:, None] != on_exit[None, :]) & near[:, None] & near[None, :]
    rel = same_seg | both_entry | mixed
    np.fill_diagonal(rel, False)
    return d, rel, same_seg


def old_observations(sim, s, k, idx):
    m = idx.size
    out = np.zeros((m, 4 + 5 * k), dtype=np.float32)
    if m == 0:
        return out
    waiting = sim.status[idx] == WAITING
    if waiting.any():
        out[~waiting] = old_observations(sim, s, k, idx[~waiting])
        return out
    L = s.route_length
    p = sim.progress[idx]
    vn = (sim.speed[idx] - s.v_min) / (s.v_max - s.v_min) * 2.0 - 1.0
    out[:, 0] = np.where(p >= L, EXIT, sim.route_angle[idx]) / 180.0 - 1.0
    out[:, 1] = vn
    out[:, 2] = np.minimum(np.abs(L - p), L) / L * 2.0 - 1.0
    out[:, 3] = np.clip((p - L) / L, -1.0, 1.0)
    if m == 1:
        return out
    d, rel, same_seg = old_relevance(sim, s, idx)
    dm = np.where(rel, d, np.inf)
    kk = min(k, m - 1)
    order = np.argsort(dm, axis=1, kind="stable")[:, :kk]
    rows = np.arange(m)[:, None]
    dsel = dm[rows, order]
    present = np.isfinite(dsel)
    block = np.zeros((m, kk, 5), dtype=np.float32)
    block[..., 0] = present
    block[..., 1] = np.where(present, dsel / s.outer_boundary, 0.0)
    block[..., 2] = np.where(present, np.clip((p[order] - p[:, None]) / L, -2, 2), 0.0)
    block[..., 3] = np.where(present, vn[order], 0.0)
    block[..., 4] = np.where(present, same_seg[rows, order], 0.0)
    out[:, 4 : 4 + 5 * kk] = block.reshape(m, 5 * kk)
    return out


def old_rewards(sim, s, rp, commanded, idx):
    r = np.zeros(idx.size)
    if idx.size == 0:
        return r
    status = sim.status[idx]
    flying = status == ACTIVE
    v = (sim.speed[idx] - s.v_min) / (s.v_max - s.v_min)
    r += np.where(flying | (status == LEFT), rp.speed * v, 0.0)
    r += np.where(commanded[idx], rp.command, 0.0)
    r[status == COLLIDED] = rp.collision
    live = idx[flying]
    if live.size > 1:
        d, rel, _ = old_relevance(sim, s, live)
        dm = np.where(rel, d, np.inf).min(axis=1)
        w = 1.0 - (dm - s.inner_boundary) / (s.outer_boundary - s.inner_boundary)
        r[flying] += np.where(dm < s.outer_boundary, rp.conflict * np.clip(w, 0.0, 1.0), 0.0)
    return r


@pytest.mark.parametrize("k,skip", [(4, True), (9, False), (1, True)])
def test_env_observations_and_rewards_bit_identical_to_the_per_subset_rule(k, skip):
    env = uam.MergeParallelEnv(k_intruders=k, skip_idle=skip, local_reward=LocalRewardParams(command=-0.01))
    ctl = HashController(seed=k, k_intruders=k)
    checked = 0
    for seed in (0, 4, 9, 12, 15, 21, 24):  # some with equal distances to two intruders
        obs, _ = env.reset(seed=seed)
        while env.agents:
            names = list(env.agents)
            acts = ctl.act(np.stack([obs[a] for a in names]))
            before = np.array([env.agent_index(a) for a in names])
            obs, rew, _, _, _ = env.step(dict(zip(names, acts.tolist())))
            idx = np.array(sorted(env.agent_index(a) for a in obs))
            assert set(before) <= set(idx.tolist())
            sim, s = env.sim, env.sector
            got = np.stack([obs[env.possible_agents[i]] for i in idx])
            assert got.tobytes() == old_observations(sim, s, k, idx).tobytes()
            want = old_rewards(sim, s, env.local_reward, np.asarray(env.commanded, bool), idx)
            assert np.array_equal([rew[env.possible_agents[i]] for i in idx], want)
            checked += idx.size
    assert checked > 1000


class RowView:
    """Row ``b`` of a BatchSim, as the per-subset rule reads a MergeSim."""

    def __init__(self, sim, b):
        for name in ("x", "y", "progress", "route_angle", "status", "speed"):
            setattr(self, name, getattr(sim, name)[b])


@pytest.mark.skipif(not NUMBA, reason="numba not installed")
def test_numba_and_numpy_local_rules_bit_identical():
    n, b, k = 8, 48, 5
    sector = uam.SectorParams()
    sim = BatchSim(sector, n, b)
    sim.load(np.arange(b), uam.sample_scenarios(5, b, TrafficParams(n_aircraft=n)))
    rng = np.random.default_rng(0)
    lp = LocalRewardParams(command=-0.01)
    for t in range(400):
        members = rng.random((b, n)) < 0.8
        owners = rng.random((b, n)) < 0.7
        cmd = rng.random((b, n)) < 0.3
        rows = np.sort(rng.choice(b, size=b // 3, replace=False))
        for kw in ({}, {"owners": owners}):
            o = [local.local_observations(sim, members, k, backend=be, **kw) for be in ("numba", "numpy")]
            assert o[0].tobytes() == o[1].tobytes()
        o = [local.local_observations(sim, members[rows], k, rows=rows, backend=be) for be in ("numba", "numpy")]
        assert o[0].tobytes() == o[1].tobytes()
        assert o[0].tobytes() == local.local_observations(sim, members, k)[rows].tobytes()
        r = [local.local_rewards(sim, members, cmd, lp, backend=be) for be in ("numba", "numpy")]
        assert r[0].tobytes() == r[1].tobytes()
        r = [local.local_rewards(sim, members[rows], cmd[rows], lp, rows=rows, backend=be) for be in ("numba", "numpy")]
        assert r[0].tobytes() == r[1].tobytes()
        if t % 10 == 0:  # against the per-subset rule, row by row (ties: aircraft placed symmetrically)
            full = local.local_observations(sim, members, k)
            rew = local.local_rewards(sim, members, cmd, lp)
            for b_ in range(b):
                row = RowView(sim, b_)
                idx = np.flatnonzero(members[b_])
                assert full[b_, idx].tobytes() == old_observations(row, sector, k, idx).tobytes()
                assert np.array_equal(rew[b_, idx], old_rewards(row, sector, lp, cmd[b_], idx))
        deltas = rng.integers(-1, 2, size=(b, n)) * (rng.random((b, n)) < 0.2)
        sim.step(deltas)
        if sim.terminated.all():
            break
        ended = np.flatnonzero(sim.terminated)
        if ended.size:
            sim.load(ended, uam.sample_scenarios(100 + t, ended.size, TrafficParams(n_aircraft=n)))
