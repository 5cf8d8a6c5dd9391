"""The batched FCFS and MVP decide exactly as the per-observation code they replaced.

``RefFCFS`` and ``RefMVP`` below are copies of the per-observation ``act_one``
implementations (baselines/uam_baselines/controllers/rules.py before batching; the decision code
unchanged, docstrings and argument checks left out); they define the
behaviour, including every tie-break. One change since: both read the speeds they
judge commands by snapped to the speed grid (``_on_grid``), as the rules now decode
them (float32's 80.0000006 read as faster than a plan of 80 m/s). numpy's default ``argsort`` is not stable
on SIMD builds, so the MVP tie order is the one that sort gives, not slot order. The observations are real flown
states (random, rule-driven and uncontrolled episodes; N = 2, 3, 10; two
sectors) plus synthetic edge cases (coincident aircraft, grid and limit speeds).
"""

import time

import numpy as np
import pytest

import uam
from uam.centralized import decode_observation
from uam.params import SectorParams
from uam_baselines.controllers.rules import FCFS, MVP, NoAction

# ----------------------------------------------------------------------------
# Reference: the per-observation implementation, copied unchanged.


def _on_grid(v: np.ndarray, s: SectorParams) -> np.ndarray:
    g = s.v_min + np.round((v - s.v_min) / s.v_step) * s.v_step
    return np.where(np.abs(v - g) < 1e-3, g, v)


def _encode(i: int, delta: int) -> int:
    return 2 * i + (2 if delta > 0 else 1)


class RefFCFS:
    def __init__(self, sector=None, headway=2.5, min_gap=200.0):
        self.sector = sector or SectorParams()
        self.headway = float(headway)
        self.min_gap = float(min_gap)
        self.grid = np.asarray(self.sector.speeds)

    def targets(self, st: dict) -> tuple[np.ndarray, np.ndarray]:
        s = self.sector
        idx = np.flatnonzero(st["active"])
        target = st["speed"].copy()
        t_prev = -np.inf
        prev = None
        for i in idx:  # slots are in arrival order = merge order
            d, v = st["distance"][i], st["speed"][i]
            if st["on_exit"][i]:
                t_i = -d / max(v, 1e-9)
                want = s.v_max
                if prev is not None and st["on_exit"][prev]:
                    gap = st["progress"][prev] - st["progress"][i]
                    if gap < self.min_gap + s.inner_boundary:
                        want = min(want, st["speed"][prev])
                target[i] = want
            else:
                t_i = max(d / s.v_max, t_prev + self.headway)
                need = d / t_i if t_i > 0 else s.v_max
                ok = self.grid[self.grid <= need + 1e-9]
                target[i] = ok.max() if ok.size else s.v_min
            t_prev = t_i
            prev = i
        return target, idx

    def act_one(self, obs: np.ndarray) -> int:
        st = decode_observation(obs, self.sector)
        target, order = self.targets(st)
        cleared = _on_grid(st["speed"], self.sector)
        down = [i for i in order if target[i] < cleared[i] - 1e-9]
        if down:
            tte = [st["distance"][i] / st["speed"][i] if not st["on_exit"][i] else -1.0 for i in down]
            return _encode(down[int(np.argmin(tte))], -1)
        for i in order:
            if target[i] > cleared[i] + 1e-9:
                return _encode(i, +1)
        return 0


class RefMVP:
    def __init__(self, sector=None, r_protect=150.0, t_lookahead=30.0):
        self.sector = sector or SectorParams()
        self.r_protect = float(r_protect)
        self.t_lookahead = float(t_lookahead)

    def act_one(self, obs: np.ndarray) -> int:
        s = self.sector
        st = decode_observation(obs, s)
        idx = np.flatnonzero(st["active"])
        if idx.size == 0:
            return 0
        # track direction: towards the merge on an entry route, +x on the exit
        t = np.deg2rad(st["angle"][idx])
        on_exit = st["on_exit"][idx]
        ux = np.where(on_exit, 1.0, -np.cos(t))
        uy = np.where(on_exit, 0.0, -np.sin(t))
        v = _on_grid(st["speed"], s)[idx]
        px, py = st["x"][idx], st["y"][idx]
        vx, vy = v * ux, v * uy
        dv = np.zeros(idx.size)  # requested speed change along track [m/s]
        for a in range(idx.size):
            for b in range(a + 1, idx.size):
                rx, ry = px[b] - px[a], py[b] - py[a]
                wx, wy = vx[b] - vx[a], vy[b] - vy[a]
                w2 = wx * wx + wy * wy
                t_cpa = -(rx * wx + ry * wy) / w2 if w2 > 1e-9 else 0.0
                if t_cpa < 0 or t_cpa > self.t_lookahead:
                    continue
                cx, cy = rx + wx * t_cpa, ry + wy * t_cpa  # b relative to a at CPA
                d_cpa = np.hypot(cx, cy)
                if d_cpa >= self.r_protect:
                    continue
                if d_cpa < 1e-6:  # head-on along the line: push apart along the relative position
                    nx, ny = -rx, -ry
                    nrm = np.hypot(nx, ny) or 1.0
                else:
                    nx, ny = -cx, -cy
                    nrm = d_cpa
                nx, ny = nx / nrm, ny / nrm
                mag = (self.r_protect - d_cpa) / max(t_cpa, 1.0)
                # a moves along -CPA (away from b); b the opposite; keep the along-track part
                dv[a] += 0.5 * mag * (nx * ux[a] + ny * uy[a])
                dv[b] -= 0.5 * mag * (nx * ux[b] + ny * uy[b])
        conflicted = np.abs(dv) > 1e-9
        if conflicted.any():
            # honour the largest requested change that the envelope allows
            order = np.argsort(-np.abs(dv))
            for k in order:
                if not conflicted[k]:
                    break
                delta = 1 if dv[k] > 0 else -1
                vk = v[k]
                if (delta > 0 and vk < s.v_max) or (delta < 0 and vk > s.v_min):
                    return _encode(int(idx[k]), delta)
            return 0
        # no conflict: recover towards v_max, earliest arrival first
        for k in range(idx.size):
            if v[k] < s.v_max - 1e-9 and not self._would_conflict(k, px, py, vx, vy, ux, uy, v):
                return _encode(int(idx[k]), +1)
        return 0

    def _would_conflict(self, k, px, py, vx, vy, ux, uy, v) -> bool:
        nvx, nvy = vx.copy(), vy.copy()
        nv = v[k] + self.sector.v_step
        nvx[k], nvy[k] = nv * ux[k], nv * uy[k]
        for b in range(px.size):
            if b == k:
                continue
            rx, ry = px[b] - px[k], py[b] - py[k]
            wx, wy = nvx[b] - nvx[k], nvy[b] - nvy[k]
            w2 = wx * wx + wy * wy
            t_cpa = -(rx * wx + ry * wy) / w2 if w2 > 1e-9 else 0.0
            if 0 <= t_cpa <= self.t_lookahead and np.hypot(rx + wx * t_cpa, ry + wy * t_cpa) < self.r_protect:
                return True
        return False


# ----------------------------------------------------------------------------
# Observations


SECTORS = {"paper": SectorParams(), "coarse": SectorParams(v_step=20.0)}


def fly(n_aircraft: int, sector: SectorParams, n_episodes: int, seed: int) -> np.ndarray:
    """Observations of seeded episodes flown with random, FCFS, MVP and no commands."""
    rng = np.random.default_rng(seed)
    drivers = [None, RefFCFS(sector), RefMVP(sector), RefFCFS(sector, headway=1.0), RefMVP(sector, r_protect=300.0)]
    out = []
    for ep in range(n_episodes):
        env = uam.CentralizedMergeEnv(n_aircraft=n_aircraft, sector=sector, inter_arrival_mean=[20.0, 10.0][ep % 2])
        obs, _ = env.reset(seed=seed * 1000 + ep)
        driver = drivers[ep % len(drivers)]
        eps = [1.0, 0.2, 0.0][ep % 3]  # share of random commands
        done = False
        while not done:
            out.append(obs)
            if ep % 7 == 6:
                a = 0  # uncontrolled: conflicts and collisions
            elif driver is None or rng.random() < eps:
                a = int(rng.integers(env.action_space.n))
            else:
                a = driver.act_one(obs)
            obs, _, term, trunc, _ = env.step(a)
            done = term or trunc
        out.append(obs)
    return np.array(out, dtype=np.float32)


def synthetic(n_aircraft: int, sector: SectorParams, size: int, seed: int) -> np.ndarray:
    """Edge cases: random slots on grid speeds and exact limits, some on the exit
    route, some aircraft copied onto another (coincident, equal velocities)."""
    rng = np.random.default_rng(seed)
    o = np.zeros((size, n_aircraft, 3), dtype=np.float32)
    angles = np.array((0.0, *sector.entry_angles))
    grid = np.array(sector.speeds)
    ang = rng.choice(angles, (size, n_aircraft))
    spd = rng.choice(grid, (size, n_aircraft))
    dist = rng.choice([0.0, 1.0, 100.0, 150.0, 300.0, 900.0, sector.route_length], (size, n_aircraft))
    dist = np.where(rng.random((size, n_aircraft)) < 0.5, rng.uniform(0, sector.route_length, dist.shape), dist)
    o[..., 0] = ang / 180.0 - 1.0
    o[..., 1] = 2.0 * (spd - sector.v_min) / (sector.v_max - sector.v_min) - 1.0
    o[..., 2] = 2.0 * dist / sector.route_length - 1.0
    if n_aircraft > 1:  # copy slot j onto slot j + 1
        j = rng.integers(0, n_aircraft - 1, size)
        copy = rng.random(size) < 0.3
        o[copy, j[copy] + 1] = o[copy, j[copy]]
    o[rng.random((size, n_aircraft)) < 0.3] = 0.0  # inactive slots
    return o.reshape(size, -1)


@pytest.fixture(scope="module")
def observations():
    out = {}
    for n, episodes in ((2, 40), (3, 40), (10, 45)):
        for name, sector in SECTORS.items():
            flown = fly(n, sector, episodes if name == "paper" else episodes // 3, seed=10 * n + len(name))
            out[n, name] = (sector, np.concatenate([flown, synthetic(n, sector, 600, seed=n)]), len(flown))
    return out


def _stats(obs: np.ndarray, sector: SectorParams) -> dict[str, int]:
    st = decode_observation(obs.reshape(-1), sector)
    act = st["active"].reshape(len(obs), -1)
    on_exit = act & st["on_exit"].reshape(act.shape)
    v = st["speed"].reshape(act.shape)
    return {
        "exit": int(on_exit.any(axis=1).sum()),
        "v_min": int((act & (v <= sector.v_min)).any(axis=1).sum()),
        "v_max": int((act & (v >= sector.v_max)).any(axis=1).sum()),
    }


def test_observations_cover_the_hard_cases(observations):
    sector, obs, n_flown = observations[10, "paper"]
    assert n_flown >= 2000
    flown = obs[:n_flown]
    st = _stats(flown, sector)
    assert min(st.values()) >= 100, st
    mvp = MVP(sector)
    d = {k: v.reshape(len(flown), -1) for k, v in decode_observation(flown.reshape(-1), sector).items()}
    t = np.deg2rad(d["angle"])
    ux, uy = np.where(d["on_exit"], 1.0, -np.cos(t)), np.where(d["on_exit"], 0.0, -np.sin(t))
    dv = mvp._requested_changes(d["active"], d["x"], d["y"], d["speed"] * ux, d["speed"] * uy, ux, uy)
    conflicted = np.abs(dv) > 1e-9
    assert conflicted.any(axis=1).sum() >= 300
    # equal requested changes in conflict (pairs on one route): the tie order matters
    n_ties = sum(
        np.unique(abs(dv[r][conflicted[r]])).size < conflicted[r].sum()
        for r in np.flatnonzero(conflicted.sum(axis=1) >= 2)
    )
    assert n_ties >= 50


RULE_CASES = [
    ("FCFS", {}),
    ("FCFS", {"headway": 1.0, "min_gap": 0.0}),
    ("FCFS", {"headway": 6.0, "min_gap": 500.0}),
    ("MVP", {}),
    ("MVP", {"r_protect": 300.0, "t_lookahead": 10.0}),
    ("MVP", {"r_protect": 80.0, "t_lookahead": 60.0}),
]


@pytest.mark.parametrize("n", [2, 3, 10])
@pytest.mark.parametrize("rule,kwargs", RULE_CASES, ids=[f"{r}-{i}" for i, (r, _) in enumerate(RULE_CASES)])
def test_batched_act_equals_the_per_observation_code(observations, n, rule, kwargs):
    for sector_name in SECTORS:
        sector, obs, _ = observations[n, sector_name]
        new = {"FCFS": FCFS, "MVP": MVP}[rule](sector, **kwargs)
        ref = {"FCFS": RefFCFS, "MVP": RefMVP}[rule](sector, **kwargs)
        expected = np.array([ref.act_one(o) for o in obs], dtype=np.int64)
        got = new.act(obs)
        assert got.dtype == np.int64 and got.shape == (len(obs),)
        bad = np.flatnonzero(got != expected)
        assert bad.size == 0, (sector_name, bad[:10], got[bad[:10]], expected[bad[:10]])
        # float64 input and the one-observation path decide the same
        assert np.array_equal(new.act(obs.astype(np.float64)), expected)
        for i in range(0, len(obs), 97):
            assert new.act_one(obs[i]) == expected[i]
        assert len(set(expected)) > 3  # the rule does command


def test_one_observation_and_no_action():
    env = uam.CentralizedMergeEnv()
    obs, _ = env.reset(seed=3)
    for rule in (FCFS(), MVP(), NoAction()):
        assert rule.act(obs).shape == (1,)
        assert isinstance(rule.act_one(obs), int)
    assert np.array_equal(NoAction().act(np.zeros((5, 30), np.float32)), np.zeros(5, np.int64))
    for rule in (FCFS(), MVP(), NoAction()):
        empty = rule.act(np.zeros((0, 30), np.float32))
        assert empty.shape == (0,) and empty.dtype == np.int64


def test_speed_figure(observations, capsys):
    """Printed, not asserted: per-observation vs batched act for B = 2000."""
    sector, obs, n_flown = observations[10, "paper"]
    obs = obs[:2000]
    lines = []
    for new, ref in ((FCFS(sector), RefFCFS(sector)), (MVP(sector), RefMVP(sector))):
        t0 = time.perf_counter()
        for o in obs:
            ref.act_one(o)
        per_obs = time.perf_counter() - t0
        batched = []
        for _ in range(3):
            t0 = time.perf_counter()
            new.act(obs)
            batched.append(time.perf_counter() - t0)
        lines.append(
            f"{new.name}: per-observation {1e3 * per_obs:.1f} ms, batched {1e3 * min(batched):.1f} ms "
            f"(x{per_obs / min(batched):.0f}) for B = {len(obs)}"
        )
    with capsys.disabled():
        print("\n" + "\n".join(lines))
