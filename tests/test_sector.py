"""The simulator core and the paper's environment, checked against the paper."""

import numpy as np
import pytest

import uam
from uam.core import ACTIVE, COLLIDED, LEFT, WAITING, MergeSim
from uam.metrics import wilson_interval


def test_paper_verification_step():
    """Part III ch. 2: one step from the hand-computed situation, 'speed up aircraft 3'."""
    env = uam.CentralizedMergeEnv(n_aircraft=3)
    env.reset(seed=0, options={"scenario": uam.scenario_preset("verification")})
    obs, reward, term, trunc, info = env.step(6)  # 2 * 2 + 2: speed up aircraft index 2
    expected = [-1, 1, -0.34, -1, 0.67, -0.97, -0.08, 0.33, 0.26]
    np.testing.assert_array_equal(np.round(obs.astype(np.float64), 2), expected)
    assert round(reward, 2) == -0.03
    d = dict(zip(zip(env.sim.pair_a.tolist(), env.sim.pair_b.tolist()), env.sim.pair_d))
    assert d[(0, 1)] == pytest.approx(560.0, abs=0.5)
    assert d[(1, 2)] == pytest.approx(1159.0, abs=0.5)
    assert d[(0, 2)] == pytest.approx(1707.0, abs=0.5)
    c = info["reward_components"]
    assert c["separation"] == pytest.approx(-0.7333, abs=1e-4)
    assert c["speed"] == pytest.approx(0.8)
    assert c["action"] == pytest.approx(-0.1)
    assert not term and not trunc
    assert info["commanded"] == 2 and info["valid_action"]


def test_no_commands_every_aircraft_crosses_in_72_s():
    sim = MergeSim()
    for sc in uam.sample_scenarios(3, 200):
        sim.reset(sc)
        while not sim.terminated:
            sim.step()
        ct = sim.crossing_times
        exited = ~np.isnan(ct)
        np.testing.assert_array_equal(ct[exited], 72.0)
        if sim.success:
            assert exited.all()


def test_no_controller_success_rate_matches_paper():
    """The paper: ~38 % without a controller. 6000 seeded episodes."""
    sim = MergeSim()
    n, k = 6000, 0
    for sc in uam.sample_scenarios(2023, n):
        sim.reset(sc)
        while not sim.terminated:
            sim.step()
        k += sim.success
    p = k / n
    lo, hi = wilson_interval(k, n)
    assert 0.35 <= p <= 0.41, (p, lo, hi)


def test_step_order_arrival_after_move_and_leave():
    """An aircraft arriving at t appears at the entry point at the end of step t."""
    sc = uam.Scenario(
        entry_angles=(165.0,), routes=(165.0, 165.0), arrival_times=(2.0, 80.0), entry_speeds=(50.0, 50.0)
    )
    sim = MergeSim()
    sim.reset(sc)
    assert (sim.status == WAITING).all()
    sim.step()
    assert (sim.status == WAITING).all()
    ev = sim.step()
    assert ev.arrived.tolist() == [0] and sim.progress[0] == 0.0 and sim.time == 2.0
    x0 = 1800 * np.cos(np.deg2rad(165.0))
    assert sim.x[0] == pytest.approx(x0)
    sim.step()
    assert sim.progress[0] == 50.0
    for _ in range(71):
        sim.step()
    assert sim.status[0] == LEFT and sim.exited_at[0] == 74.0


def test_merge_carries_remainder_onto_exit_route():
    sc = uam.Scenario.placed(routes=[195.0], distances=[30.0], speeds=[90.0])
    sim = MergeSim()
    sim.reset(sc)
    sim.step()
    assert sim.x[0] == pytest.approx(60.0) and sim.y[0] == 0.0


def test_collision_ends_episode_for_everyone():
    sc = uam.Scenario.placed(routes=[165.0, 195.0, 165.0], distances=[300.0, 300.0, 1500.0], speeds=[50.0, 50.0, 50.0])
    env = uam.CentralizedMergeEnv(n_aircraft=3)
    env.reset(options={"scenario": sc})
    steps = 0
    while steps < 10:
        obs, r, term, _, info = env.step(0)
        steps += 1
        if term:
            break
    assert steps == 4  # 2 * 100 m * sin(15 deg) = 52 m <= 75 m after four steps at 50 m/s
    assert term and info["collision"] and not info["success"]
    assert r == -10.0
    assert set(np.flatnonzero(env.sim.status == COLLIDED)) == {0, 1}
    assert info["reward_components"]["episode"] == -10.0


def test_success_reward_and_info():
    env = uam.CentralizedMergeEnv(n_aircraft=1)
    sc = uam.Scenario(entry_angles=(90.0,), routes=(90.0,), arrival_times=(5.0,), entry_speeds=(50.0,))
    env.reset(options={"scenario": sc})
    steps = 0
    while True:
        obs, r, term, _, info = env.step(0)
        steps += 1
        if term:
            break
    assert steps == 77 and r == 10.0 and info["success"]
    assert info["crossing_times"].tolist() == [72.0]
    assert info["n_commands"].tolist() == [0]


def test_commands_to_inactive_and_blocked_change_nothing_but_count():
    sc = uam.Scenario.placed(
        routes=[165.0, 195.0], distances=[1000.0, 1500.0], speeds=[50.0, 50.0], blocked=[False, True]
    )
    env = uam.CentralizedMergeEnv(n_aircraft=2)
    env.reset(options={"scenario": sc})
    _, r, _, _, info = env.step(4)  # speed up blocked aircraft 1
    assert env.sim.speed.tolist() == [50.0, 50.0]
    assert info["valid_action"] and info["reward_components"]["action"] == -0.1
    assert env.sim.n_commands.tolist() == [0, 1]
    # speed limits: clipped to the envelope, and the mask says so
    for _ in range(6):
        env.step(2)
    assert env.sim.speed[0] == 90.0
    assert not env.action_masks()[2] and env.action_masks()[1]
    _, _, _, _, info = env.step(2)
    assert env.sim.speed[0] == 90.0 and not info["valid_action"]


def test_action_masks_convention():
    env = uam.CentralizedMergeEnv()
    env.reset(seed=4)
    for _ in range(60):
        m = env.action_masks()
        assert m.dtype == bool and m.shape == (21,) and m[0]
        act = env.sim.status == ACTIVE
        np.testing.assert_array_equal(m[1::2], act & (env.sim.speed > 30))
        np.testing.assert_array_equal(m[2::2], act & (env.sim.speed < 90))
        _, _, term, _, info = env.step(int(np.flatnonzero(m)[-1]))
        assert info["valid_action"]
        if term:
            break


def test_invalid_and_inactive_command_counts():
    sc = uam.Scenario(entry_angles=(90.0,), routes=(90.0, 90.0), arrival_times=(0.0, 50.0), entry_speeds=(90.0, 50.0))
    env = uam.CentralizedMergeEnv(n_aircraft=2)
    env.reset(options={"scenario": sc})
    env.step(4)  # speed up aircraft 1: not arrived yet
    env.step(2)  # speed up aircraft 0: already at 90 m/s
    env.step(1)  # slow aircraft 0: valid
    assert (env.n_actions, env.n_invalid, env.n_inactive) == (3, 2, 1)
    while True:
        *_, term, _, info = env.step(0)
        if term:
            break
    assert (info["n_actions"], info["n_invalid"], info["n_inactive"]) == (3, 2, 1)


def test_reward_components_are_read_only_and_copy_cheaply():
    import copy
    import pickle

    env = uam.CentralizedMergeEnv()
    env.reset(seed=0)
    *_, info = env.step(0)
    c = info["reward_components"]
    with pytest.raises(TypeError, match="read-only"):
        c["speed"] = 1.0
    assert copy.deepcopy(c) is c
    back = pickle.loads(pickle.dumps(c))
    assert back == c and isinstance(back, type(c))


def test_centralized_env_flies_the_core_exactly():
    """The env (through the ParallelEnv's skip_idle=False view) is the core plus the paper's
    observation and reward: random commands give the same states as driving MergeSim directly."""
    from uam.core import team_reward

    rng = np.random.default_rng(8)
    for sc in uam.sample_scenarios(21, 5):
        env = uam.CentralizedMergeEnv()
        obs, info = env.reset(options={"scenario": sc})
        sim = MergeSim()
        sim.reset(sc)
        assert info["commanded"] == -1
        while True:
            a = int(rng.integers(21)) if rng.random() < 0.3 else 0
            obs, r, term, _, info = env.step(a)
            i, d = uam.decode_action(a)
            if i is not None:
                sim.command_one(i, d)
            sim.step()
            for k in ("time", "terminated", "success"):
                assert getattr(env.sim, k) == getattr(sim, k)
            for k in ("speed", "progress", "status", "n_commands"):
                np.testing.assert_array_equal(getattr(env.sim, k), getattr(sim, k))
            assert r == pytest.approx(sum(team_reward(sim, i is not None, env.reward_params).values()), abs=1e-12)
            assert info["commanded"] == (-1 if i is None else i)
            if term:
                break
