"""The SuperSuit pipeline: copies differ, seeds reproduce, empty slots stay few."""

import numpy as np

from uam_baselines.learn.ppo_decentralized import AircraftPool, DecentralizedConfig, make_pool_vec_env


def _rollout(vec, steps, seed):
    vec.seed(seed)
    obs = [vec.reset()]
    rng = np.random.default_rng(0)
    rews, dones = [], []
    for _ in range(steps):
        o, r, d, _ = vec.step(rng.integers(0, 3, size=vec.num_envs))
        obs.append(o)
        rews.append(r)
        dones.append(d)
    return np.stack(obs), np.stack(rews), np.stack(dones)


def test_copies_differ_and_seeds_reproduce():
    cfg = DecentralizedConfig(n_envs=3, n_slots=8, n_sectors=2)
    o1, r1, d1 = _rollout(make_pool_vec_env(cfg), 300, seed=5)
    o2, r2, d2 = _rollout(make_pool_vec_env(cfg), 300, seed=5)
    o3, _, _ = _rollout(make_pool_vec_env(cfg), 300, seed=6)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(d1, d2)
    assert not np.array_equal(o1, o3)
    # the three SuperSuit copies (8 slots each) fly different traffic
    per_copy = o1.reshape(o1.shape[0], 3, 8, -1)
    assert not np.array_equal(per_copy[:, 0], per_copy[:, 1])
    assert not np.array_equal(per_copy[:, 1], per_copy[:, 2])


def test_unseeded_copies_differ():
    cfg = DecentralizedConfig(n_envs=2, n_slots=8, n_sectors=2)
    vec = make_pool_vec_env(cfg)
    obs = vec.reset()
    for _ in range(50):
        obs, *_ = vec.step(np.ones(vec.num_envs, dtype=int))
    a, b = obs.reshape(2, 8, -1)
    assert not np.array_equal(a, b)


def test_empty_slot_transitions_are_a_small_share():
    cfg = DecentralizedConfig()
    vec = make_pool_vec_env(cfg)
    vec.seed(0)
    obs = vec.reset()
    rng = np.random.default_rng(1)
    empty = 0
    n = 2000
    for _ in range(n):
        empty += int((np.abs(obs).sum(axis=1) == 0).sum())
        obs, *_ = vec.step(rng.integers(0, 3, size=vec.num_envs))
    share = empty / (n * vec.num_envs)
    assert share < 0.2, share
    stats = [e.par_env.stats for e in vec.venv.vec_envs]
    counted = sum(s["empty_slot_steps"] for s in stats) / sum(s["slot_steps"] for s in stats)
    assert abs(counted - share) < 0.02
    assert sum(s["sector_episodes"] for s in stats) > 10


def test_slot_terminates_when_its_aircraft_leaves_and_pool_never_ends():
    pool = AircraftPool(n_slots=6, n_sectors=2)
    obs, _ = pool.reset(seed=0)
    ends = 0
    for _ in range(1500):
        occupants = list(pool.occupant)
        obs, rew, term, trunc, info = pool.step({a: 1 for a in pool.agents})
        assert pool.agents == pool.possible_agents
        assert not all(term.values())
        for j, t in enumerate(term.values()):
            if t:
                ends += 1
                assert occupants[j] is not None
    assert ends > 20 and pool.stats["sector_episodes"] >= 10
