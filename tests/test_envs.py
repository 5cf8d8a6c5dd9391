"""Gymnasium / PettingZoo / SB3 API conformance, determinism, pickling, rendering."""

import pickle

import gymnasium
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import uam
from uam.core import WAITING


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

    check_env(uam.CentralizedMergeEnv(), warn=True)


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
    for env in (uam.MergeParallelEnv(), uam.CentralizedMergeEnv()):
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
    env = uam.CentralizedMergeEnv()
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
    env = uam.CentralizedMergeEnv()
    env.reset(seed=5)
    s1 = env.sim.scenario
    env.reset()
    s2 = env.sim.scenario
    env.reset(seed=5)
    assert env.sim.scenario == s1 and s2 != s1


def test_explicit_scenario_is_flown():
    sc = uam.sample_scenarios(9, 1)[0]
    env = uam.CentralizedMergeEnv()
    env.reset(options={"scenario": sc})
    assert env.sim.scenario is sc
    penv = uam.MergeParallelEnv()
    penv.reset(options={"scenario": sc})
    assert penv.sim.scenario is sc
    # the ParallelEnv flies through the empty sky before the first arrival
    assert penv.sim.time == sc.arrival_times[0] and penv.agents == ["aircraft_0"]


def test_state_is_the_paper_observation():
    penv = uam.MergeParallelEnv()
    cenv = uam.CentralizedMergeEnv()
    sc = uam.sample_scenarios(4, 1)[0]
    penv.reset(options={"scenario": sc})
    cobs, _ = cenv.reset(options={"scenario": sc})
    while cenv.sim.time < penv.sim.time:
        cobs, *_ = cenv.step(0)
    np.testing.assert_array_equal(penv.state(), cobs)
    assert penv.state_space.contains(penv.state())


def test_render_rgb_array_headless(tmp_path):
    env = uam.CentralizedMergeEnv(render_mode="rgb_array")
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


# -- PettingZoo API in both modes ------------------------------------------------------------------


@pytest.mark.parametrize("skip_idle", [True, False])
def test_parallel_api_both_skip_idle_modes(skip_idle):
    parallel_api_test(uam.MergeParallelEnv(n_aircraft=4, skip_idle=skip_idle), num_cycles=1000)


@pytest.mark.parametrize("skip_idle", [True, False])
def test_aec_api_after_parallel_to_aec(skip_idle):
    """skip_idle=False used to leave ``agents`` empty at reset (nobody has arrived at t = 0):
    parallel_to_aec then divided by zero picking the first agent."""
    import warnings

    from pettingzoo.test import api_test
    from pettingzoo.utils.conversions import parallel_to_aec

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="Observation numpy array is all zeros")  # not yet arrived
        api_test(parallel_to_aec(uam.MergeParallelEnv(n_aircraft=4, skip_idle=skip_idle)), num_cycles=1000)


def test_skip_idle_false_agents_from_reset_to_the_end():
    env = uam.MergeParallelEnv(skip_idle=False)
    obs, infos = env.reset(seed=3)
    assert env.sim.time == 0 and not env.sim.active.any()  # nobody in the sky yet
    assert env.agents == env.possible_agents  # ... but every aircraft is an agent
    assert all(not infos[a]["in_sector"] for a in env.agents)
    assert all((o == 0).all() for o in obs.values())
    steps = 0
    while env.agents:
        before = list(env.agents)
        waiting = [a for a in before if env.sim.status[env._index[a]] == WAITING]
        obs, rew, term, trunc, info = env.step({a: 2 for a in before})  # everybody asks to speed up
        steps += 1
        assert set(obs) == set(before)  # nobody joins: everybody is there from reset
        for a in waiting:
            if not info[a]["in_sector"] and not term[a]:  # still waiting: ignored, zero, unpaid
                assert not info[a]["commanded"] and rew[a] == 0.0 and (obs[a] == 0).all()
                assert env.sim.n_commands[env._index[a]] == 0
    assert env.sim.terminated and steps == env.sim.steps  # one PettingZoo step per second


def test_skip_idle_false_matches_skip_idle_true_in_the_sky():
    """Same scenario, everybody holding: identical observations once both fly the same second."""
    sc = uam.sample_scenarios(5, 1)[0]
    a, b = uam.MergeParallelEnv(), uam.MergeParallelEnv(skip_idle=False)
    oa, _ = a.reset(options={"scenario": sc})
    ob, _ = b.reset(options={"scenario": sc})
    while b.sim.time < a.sim.time:
        ob, *_ = b.step({x: 1 for x in b.agents})
    while a.agents:
        for x in a.agents:
            np.testing.assert_array_equal(oa[x], ob[x])
        oa, ra, *_ = a.step({x: 1 for x in a.agents})
        while b.sim.time < a.sim.time:
            ob, rb, *_ = b.step({x: 1 for x in b.agents})
        for x in ra:
            assert ra[x] == rb[x]
    assert b.sim.terminated and a.sim.success == b.sim.success


# -- type-stable infos -------------------------------------------------------------------------------


def _types(info):
    return {k: (type(v), v.dtype if isinstance(v, np.ndarray) else None) for k, v in info.items()}


def test_centralized_infos_type_stable():
    env = uam.CentralizedMergeEnv()
    rng = np.random.default_rng(0)
    ends = 0
    _, info = env.reset(seed=0)
    assert info["commanded"] == -1 and info["valid_action"] is True
    assert sum(info["reward_components"].values()) == 0.0
    step_types = _types(info)
    terminal_types = None
    for _ in range(1500):
        a = int(rng.integers(21)) if rng.random() < 0.5 else 0
        _, r, term, _, info = env.step(a)
        assert type(info["commanded"]) is int and info["commanded"] == (-1 if a == 0 else (a - 1) // 2)
        assert all(type(v) is float for v in info["reward_components"].values())
        per_step = {k: t for k, t in _types(info).items() if k in step_types}
        assert per_step == step_types
        if term:
            ends += 1
            extra = {k: t for k, t in _types(info).items() if k not in step_types}
            assert terminal_types is None or extra == terminal_types
            terminal_types = extra
            _, info = env.reset()
            assert _types(info) == step_types
        else:
            assert set(info) == set(step_types)
    assert ends >= 3 and set(terminal_types) == {
        "success",
        "collision",
        "crossing_times",
        "n_commands",
        "n_actions",
        "n_invalid",
        "n_inactive",
    }
    assert terminal_types["n_actions"] == (int, None) and terminal_types["success"] == (bool, None)


@pytest.mark.parametrize("skip_idle", [True, False])
def test_parallel_infos_same_keys_every_step(skip_idle):
    env = uam.MergeParallelEnv(skip_idle=skip_idle)
    rng = np.random.default_rng(1)
    keys = {"in_sector": bool, "commanded": bool, "success": bool, "collision": bool}
    for seed in range(4):
        _, infos = env.reset(seed=seed)
        assert set(infos) == set(env.agents)
        steps = [infos]
        while env.agents:
            acts = {a: int(rng.integers(3)) for a in env.agents}
            flying = {a for a in env.agents if env.sim.status[env._index[a]] != WAITING}
            _, _, term, _, infos = env.step(acts)
            assert set(infos) == set(term)
            for a, i in infos.items():
                assert i["commanded"] == (acts.get(a, 1) != 1 and a in flying)
            steps.append(infos)
        for infos in steps:
            for i in infos.values():
                assert {k: type(v) for k, v in i.items()} == keys
        last = steps[-1]
        assert all(i["success"] == env.sim.success and i["collision"] == env.sim.collision for i in last.values())
        assert not any(i["success"] or i["collision"] for s in steps[:-1] for i in s.values())


# -- pickling after render, the legend -------------------------------------------------------------


@pytest.mark.parametrize("make", [uam.CentralizedMergeEnv, uam.MergeParallelEnv])
def test_pickle_and_deepcopy_after_render(make):
    import copy

    env = make(render_mode="rgb_array")
    env.reset(seed=2)
    for _ in range(30):
        if isinstance(env, uam.MergeParallelEnv):
            env.step({a: 2 for a in env.agents})
        else:
            env.step(1)
    frame = env.render()
    for clone in (pickle.loads(pickle.dumps(env)), copy.deepcopy(env)):
        again = clone.render()
        assert again.shape == frame.shape and again.dtype == np.uint8
        np.testing.assert_array_equal(again, frame)  # same state, same picture
    np.testing.assert_array_equal(env.render(), frame)  # the original still draws


def test_frames_carry_a_legend_and_a_scale_bar():
    from uam.render import _BG

    env = uam.CentralizedMergeEnv(render_mode="rgb_array")
    env.reset(seed=0)  # t = 0: nobody in the sky, so nothing else is drawn in the corners
    frame = env.render()
    assert frame.shape == (640, 640, 3) and frame.dtype == np.uint8
    r = env.parallel._renderer
    for box, share in ((r.legend_box, 0.9), (r.scale_box, 0.1)):  # a filled legend box; a bar and its label
        left, top, right, bottom = box
        assert 0 <= left < right <= 640 and 0 <= top < bottom <= 640
        region = frame[top:bottom, left:right].reshape(-1, 3)
        assert (region != _BG).any(axis=1).mean() > share  # drawn over, not background
    # the legend is in the empty top-right corner and shows the aircraft colours
    left, top, right, bottom = r.legend_box
    assert left > 320 and bottom < 200
    colours = {tuple(c) for c in frame[top:bottom, left:right].reshape(-1, 3)}
    from uam.render import _AC, _CMD, _HIT

    assert {_AC, _CMD, _HIT} <= colours
    # and it is on every frame, mid-flight too
    for _ in range(50):
        env.step(2)
    f2 = env.render()
    np.testing.assert_array_equal(f2[top:bottom, left:right], frame[top:bottom, left:right])


def test_aircraft_arriving_as_the_episode_ends_is_not_reported():
    """A loss of separation on the step another aircraft arrives: the newcomer never acted, so it
    is not in that step's dicts, and PettingZoo's parallel_to_aec steps through (it raised a
    KeyError deleting the newcomer's action, about one api_test run in 30)."""
    from pettingzoo.utils.conversions import parallel_to_aec

    sc = uam.Scenario(
        entry_angles=(165.0, 195.0),
        routes=(165.0, 195.0, 165.0),
        arrival_times=(0.0, 0.0, 1.0),
        entry_speeds=(90.0, 90.0, 50.0),
        start_progress=(1650.0, 1650.0, 0.0),
    )
    env = uam.MergeParallelEnv(n_aircraft=3)
    env.reset(options={"scenario": sc})
    assert env.agents == ["aircraft_0", "aircraft_1"]
    _, rewards, terms, _, infos = env.step({a: 1 for a in env.agents})
    assert env.sim.collision and env.sim.status[2] == 1  # aircraft 2 did arrive in the simulator
    assert set(terms) == set(rewards) == set(infos) == {"aircraft_0", "aircraft_1"} and all(terms.values())
    aec = parallel_to_aec(uam.MergeParallelEnv(n_aircraft=3))
    aec.reset(options={"scenario": sc})
    for _agent in aec.agent_iter(max_iter=20):
        *_, term, trunc, _ = aec.last()
        aec.step(None if term or trunc else 1)
    assert not aec.agents


def test_the_old_name_is_a_deprecated_alias_of_the_same_env():
    import uam.centralized

    with pytest.warns(DeprecationWarning, match="CentralizedMergeEnv"):
        old = uam.CentralizedController
    assert old is uam.CentralizedMergeEnv is uam.centralized.CentralizedMergeEnv
    with pytest.warns(DeprecationWarning):
        assert uam.centralized.CentralizedController is old
    assert gymnasium.make("uam/Merge-v0").unwrapped.__class__ is uam.CentralizedMergeEnv
