"""Property tests over random scenarios and random actions."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

import uam
from uam.core import ACTIVE, COLLIDED, LEFT, WAITING

TERMINAL_TYPES = {
    "success": (bool, None),
    "collision": (bool, None),
    "crossing_times": (np.ndarray, np.dtype(np.float64)),
    "n_commands": (np.ndarray, np.dtype(np.int64)),
    "n_actions": (int, None),
    "n_invalid": (int, None),
    "n_inactive": (int, None),
}
INFO_KEYS = {"in_sector": bool, "commanded": bool, "success": bool, "collision": bool}


def _types(info):
    """Key -> (type, dtype) of an info; the reward components' types too."""
    out = {k: (type(v), v.dtype if isinstance(v, np.ndarray) else None) for k, v in info.items()}
    for k, v in info.get("reward_components", {}).items():
        out[f"reward_components.{k}"] = (type(v), None)
    return out


traffic = st.builds(
    uam.TrafficParams,
    n_aircraft=st.integers(1, 12),
    n_routes_choices=st.sampled_from([(1,), (2,), (2, 3), (5,), (13,)]),
    inter_arrival_mean=st.floats(2.0, 40.0),
    min_inter_arrival=st.sampled_from([2.6, 3.0, 6.0]),
    entry_speed=st.sampled_from([30.0, 50.0, 55.0, 90.0]),
    arrival_process=st.sampled_from(["poisson", "exponential"]),
)


@settings(max_examples=60, deadline=None)
@given(traffic=traffic, seed=st.integers(0, 2**31 - 1))
def test_centralized_invariants(traffic, seed):
    env = uam.CentralizedMergeEnv(traffic=traffic)
    obs, info = env.reset(seed=seed)
    sim, sec = env.sim, env.sector
    n = traffic.n_aircraft
    rng = np.random.default_rng(seed)
    assert env.observation_space.contains(obs)
    step_types = _types(info)  # reset's info has every per-step key, with the per-step types
    while True:
        prev_progress = sim.progress.copy()
        prev_status = sim.status.copy()
        a = int(rng.integers(2 * n + 1))
        obs, r, term, trunc, info = env.step(a)
        assert np.isfinite(obs).all() and env.observation_space.contains(obs)
        act = sim.status == ACTIVE
        np.testing.assert_array_equal(sim.active, act)  # the maintained mask agrees with the status
        # speeds inside the envelope
        assert ((sim.speed[act] >= sec.v_min) & (sim.speed[act] <= sec.v_max)).all()
        # every aircraft accounted for, and inactive slots are zero
        counts = [(sim.status == s).sum() for s in (WAITING, ACTIVE, LEFT, COLLIDED)]
        assert sum(counts) == n
        assert (obs.reshape(n, 3)[~act] == 0).all()
        np.testing.assert_array_equal(info["active"], act)
        assert {k: t for k, t in _types(info).items() if k in step_types} == step_types
        assert info["commanded"] == (-1 if a == 0 else (a - 1) // 2)
        # reward equals the sum of its components
        assert abs(r - sum(info["reward_components"].values())) < 1e-12
        assert not trunc
        # kinematics: aircraft in the sector before and after advanced v dt
        still = (prev_status == ACTIVE) & (sim.status != WAITING)
        np.testing.assert_allclose(sim.progress[still] - prev_progress[still], sim.speed[still] * sec.dt)
        # positions follow the route geometry
        L = sec.route_length
        for i in np.flatnonzero(act):
            d = L - sim.progress[i]
            if d > 0:
                t = np.deg2rad(sim.route_angle[i])
                np.testing.assert_allclose([sim.x[i], sim.y[i]], [d * np.cos(t), d * np.sin(t)], atol=1e-9)
            else:
                np.testing.assert_allclose([sim.x[i], sim.y[i]], [-d, 0.0], atol=1e-9)
        # no surviving pair inside the inner boundary
        if not sim.collision and sim.pair_d.size:
            assert (sim.pair_d > sec.inner_boundary).all()
        if term:
            assert _types(info).items() - step_types.items() == TERMINAL_TYPES.items()
            assert sim.success != sim.collision
            assert sim.success == (counts[2] == n)
            break


@settings(max_examples=40, deadline=None)
@given(
    traffic=traffic,
    seed=st.integers(0, 2**31 - 1),
    k=st.integers(1, 12),
    team=st.booleans(),
    skip_idle=st.booleans(),
)
def test_parallel_invariants(traffic, seed, k, team, skip_idle):
    env = uam.MergeParallelEnv(traffic=traffic, k_intruders=k, team_reward=team, skip_idle=skip_idle)
    obs, info = env.reset(seed=seed)
    assert set(info) == set(obs) == set(env.agents)
    assert all({k: type(v) for k, v in i.items()} == INFO_KEYS for i in info.values())
    rng = np.random.default_rng(seed)
    space = env.observation_space(env.possible_agents[0])
    while env.agents:
        for o in obs.values():
            assert np.isfinite(o).all() and space.contains(o)
        obs, rew, term, trunc, info = env.step({a: int(rng.integers(3)) for a in env.agents})
        assert set(obs) == set(rew) == set(term) == set(trunc) == set(info)
        assert all({k: type(v) for k, v in i.items()} == INFO_KEYS for i in info.values())
        assert all(np.isfinite(v) for v in rew.values())
        for a, o in obs.items():
            assert space.contains(o), (a, o)
    sim = env.sim
    assert sim.terminated
    assert sum((sim.status == s).sum() for s in (WAITING, ACTIVE, LEFT, COLLIDED)) == traffic.n_aircraft
