"""Gymnasium / PettingZoo / SB3 API conformance, determinism, pickling, rendering."""

import pickle

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import uam


def test_gymnasium_make_and_check_env():
    from gymnasium.utils.env_checker import check_env

    env = gymnasium.make("uam/Merge-v0")
    assert env.observation_space.shape == (30,) and env.action_space.n == 21
    check_env(env.unwrapped, skip_render_check=True)
    env = gymnasium.make("uam/Merge-v0", n_aircraft=5, inter_arrival_mean=10.0, n_routes_choices=(4,), beta_u=0.0)
    assert env.observation_space.shape == (15,)
    u = env.unwrapped
    assert u.traffic.inter_arrival_mean == 10.0 and u.traffic.n_routes_choices == (4,)
    assert u.reward_params.beta_u == 0.0
    env.reset(seed=0)
    assert len(u.sim.scenario.entry_angles) == 4


def test_sb3_check_env():
    from stable_baselines3.common.env_checker import check_env

    check_env(uam.CentralizedController(), warn=True)


def test_parallel_api():
    parallel_api_test(uam.MergeParallelEnv(), num_cycles=2000)
    parallel_api_test(uam.MergeParallelEnv(n_aircraft=4, k_intruders=3, team_reward=True), num_cycles=2000)


def test_parallel_seed():
    parallel_seed_test(lambda: uam.MergeParallelEnv())


def test_parallel_agents_join_on_arrival_and_leave_on_exit():
    env = uam.MergeParallelEnv()
    obs, infos = env.reset(seed=3)
    assert env.agents and set(obs) == set(env.agents)
    seen, finished = set(env.agents), set()
    while env.agents:
        before = set(env.agents)
        obs, rew, term, trunc, info = env.step({a: 1 for a in env.agents})
        joined = set(env.agents) - before
        assert set(obs) == before | joined | (set(term) - before)
        assert all(term[a] for a in before - set(env.agents))
        finished |= {a for a, t in term.items() if t}
        assert not (set(env.agents) & finished)
        seen |= set(env.agents)
        for a, o in obs.items():
            assert env.observation_space(a).contains(o)
    assert env.sim.terminated


def test_pickle_both_envs():
    for env in (uam.MergeParallelEnv(), uam.CentralizedController()):
        env.reset(seed=1)
        clone = pickle.loads(pickle.dumps(env))
        if isinstance(env, uam.MergeParallelEnv):
            a = env.step({x: 2 for x in env.agents})
            b = clone.step({x: 2 for x in clone.agents})
            assert a[1] == b[1]
        else:
            a, b = env.step(0), clone.step(0)
            np.testing.assert_array_equal(a[0], b[0])


def _trajectory_central(seed):
    env = uam.CentralizedController()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    while True:
        obs, r, term, _, _ = env.step(int(rng.integers(21)))
        out.append(np.append(obs, r))
        if term:
            return np.concatenate(out)


def _trajectory_parallel(seed):
    env = uam.MergeParallelEnv()
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    while env.agents:
        obs, rew, *_ = env.step({a: int(rng.integers(3)) for a in env.agents})
        out += [v for k in sorted(obs) for v in obs[k]] + [rew[k] for k in sorted(rew)]
    return np.array(out)


@pytest.mark.parametrize("traj", [_trajectory_central, _trajectory_parallel])
def test_same_seed_same_trajectory(traj):
    a, b, c = traj(11), traj(11), traj(12)
    np.testing.assert_array_equal(a, b)
    assert a.shape != c.shape or not np.array_equal(a, c)


def test_seeded_reset_fixes_traffic():
    env = uam.CentralizedController()
    env.reset(seed=5)
    s1 = env.sim.scenario
    env.reset()
    s2 = env.sim.scenario
    env.reset(seed=5)
    assert env.sim.scenario == s1 and s2 != s1


def test_explicit_scenario_is_flown():
    sc = uam.sample_scenarios(9, 1)[0]
    env = uam.CentralizedController()
    env.reset(options={"scenario": sc})
    assert env.sim.scenario is sc
    penv = uam.MergeParallelEnv()
    penv.reset(options={"scenario": sc})
    assert penv.sim.scenario is sc
    # the ParallelEnv flies through the empty sky before the first arrival
    assert penv.sim.time == sc.arrival_times[0] and penv.agents == ["aircraft_0"]


def test_state_is_the_paper_observation():
    penv = uam.MergeParallelEnv()
    cenv = uam.CentralizedController()
    sc = uam.sample_scenarios(4, 1)[0]
    penv.reset(options={"scenario": sc})
    cobs, _ = cenv.reset(options={"scenario": sc})
    while cenv.sim.time < penv.sim.time:
        cobs, *_ = cenv.step(0)
    np.testing.assert_array_equal(penv.state(), cobs)
    assert penv.state_space.contains(penv.state())


def test_render_rgb_array_headless(tmp_path):
    env = uam.CentralizedController(render_mode="rgb_array")
    env.reset(seed=0)
    frames = []
    for _ in range(40):
        env.step(2)
        frames.append(env.render())
    f = frames[-1]
    assert f.shape == (640, 640, 3) and f.dtype == np.uint8
    assert len(np.unique(f.reshape(-1, 3), axis=0)) > 5  # something is drawn
    from uam.render import write_animation

    p = write_animation(frames, str(tmp_path / "a.gif"))
    from PIL import Image

    assert Image.open(p).n_frames == 40
