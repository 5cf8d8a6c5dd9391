"""The "compliance" observation (CommandMemory): the paper's 3N values, then per slot the last
command that changed or should have changed the speed and whether the speed followed it."""

import json

import gymnasium
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uam
from uam.centralized import OBSERVATIONS, observation_size
from uam.metrics import summarize
from uam.vector import MergeVectorEnv
from uam_baselines.controllers.rules import FCFS, MVP, FCFSBlockage
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, scenarios_for


class Tracker:
    """What the compliance features must be, from the actions sent and the masks and blocked
    flags seen before each step (B episodes)."""

    def __init__(self, b, n):
        self.last = np.zeros((b, n), dtype=np.int64)
        self.followed = np.zeros((b, n), dtype=np.int64)

    def clear(self, rows):
        self.last[rows] = 0
        self.followed[rows] = 0

    def command(self, row, action, mask, blocked):
        if action == 0 or not mask[action]:
            return  # the no-op, or a command that cannot change a speed: not recorded
        i, r = divmod(action - 1, 2)
        self.last[row, i] = -1 if r == 0 else 1
        self.followed[row, i] = -1 if blocked[i] else 1

    def check(self, obs, active, n):
        """obs ``(B, 5N)``, active ``(B, N)``."""
        np.testing.assert_array_equal(obs[:, 3 * n : 4 * n], self.last * active, err_msg="last")
        np.testing.assert_array_equal(obs[:, 4 * n :], self.followed * active, err_msg="followed")
        assert (obs[:, 3 * n :].reshape(-1, 2, n).transpose(0, 2, 1)[~active] == 0).all()  # slots not in the sector


def _action(rng, mask, p_cmd, p_invalid, blocked_slot=None, p_blocked=0.0):
    """Mostly valid commands; some invalid ones (to check they are not recorded); some aimed at the blocked aircraft."""
    u = rng.random()
    if blocked_slot is not None and u < p_blocked:
        a = 2 * blocked_slot + 1 + int(rng.integers(2))
        return a if mask[a] else 0
    if u < p_blocked + p_invalid:
        return int(rng.integers(mask.size))  # any action, valid or not
    if u < p_blocked + p_invalid + p_cmd:
        return int(rng.choice(np.flatnonzero(mask)))
    return 0


def test_observation_sizes_and_spaces():
    assert OBSERVATIONS == (
        "paper", "compliance", "cleared", "cleared+compliance", "cleared+type", "cleared+compliance+type"
    )  # fmt: skip
    assert observation_size("paper", 7) == 21 and observation_size("compliance", 7) == 35
    assert observation_size("cleared", 7) == 28 and observation_size("cleared+compliance", 7) == 42
    assert observation_size("cleared+type", 7) == 56 and observation_size("cleared+compliance+type", 7) == 70
    env = gymnasium.make("uam/Merge-v0", observation="compliance")
    assert env.observation_space.shape == (50,) and env.action_space.n == 21
    vec = gymnasium.make_vec("uam/Merge-v0", num_envs=3, n_aircraft=4, observation="compliance")
    assert vec.observation_space.shape == (3, 20) and vec.single_observation_space.shape == (20,)
    names = r"\['paper', 'compliance', 'cleared', 'cleared\+compliance', 'cleared\+type', 'cleared\+compliance\+type'\]"
    with pytest.raises(ValueError, match=r"^observation must be one of " + names):
        uam.CentralizedMergeEnv(observation="x")
    with pytest.raises(ValueError, match=r"^observation must be"):
        gymnasium.make_vec("uam/Merge-v0", num_envs=2, observation="memory")
    with pytest.raises(ValueError, match=r"^observation must be"):
        observation_size("x", 3)
    with pytest.raises(ValueError, match=r"^FCFS\.observation must be"):
        FCFS(observation="x")
    with pytest.raises(ValueError, match=r"^FCFSBlockage\.observation must be"):
        FCFSBlockage(observation="paper3")


@settings(max_examples=30, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.integers(2, 10),
    blocked=st.integers(0, 9),
    p_cmd=st.sampled_from([0.05, 0.2, 0.6]),
    p_invalid=st.sampled_from([0.0, 0.1]),
)
def test_single_env_compliance_features(seed, n, blocked, p_cmd, p_invalid):
    traffic = uam.TrafficParams(n_aircraft=n, inter_arrival_mean=12.0)
    sc = uam.sample_scenarios(seed, 1, traffic)[0].with_blocked(blocked % n)
    comp = gymnasium.make("uam/Merge-v0", traffic=traffic, observation="compliance")
    paper = gymnasium.make("uam/Merge-v0", traffic=traffic)
    obs, _ = comp.reset(seed=seed, options={"scenario": sc})
    ref, _ = paper.reset(seed=seed, options={"scenario": sc})
    assert obs.shape == (5 * n,) and obs.dtype == np.float32
    np.testing.assert_array_equal(obs[: 3 * n], ref)
    assert (obs[3 * n :] == 0).all()
    u = comp.unwrapped
    track = Tracker(1, n)
    rng = np.random.default_rng(seed)
    while True:
        mask = u.action_masks()
        a = _action(rng, mask, p_cmd, p_invalid, blocked % n, p_blocked=0.1)
        track.command(0, a, mask, u.sim.blocked)
        obs, r, term, _, info = comp.step(a)
        ref, r_ref, term_ref, _, _ = paper.step(a)
        np.testing.assert_array_equal(obs[: 3 * n], ref)  # the paper's observation, unchanged
        assert (r, term) == (r_ref, term_ref)
        assert comp.observation_space.contains(obs)
        track.check(obs[None], info["active"][None], n)
        if term:
            break


def test_a_blocked_aircraft_shows_after_one_command():
    sc = uam.Scenario.placed(routes=(165.0, 195.0, 0.0), distances=(900.0, 400.0, 300.0), speeds=(50.0, 90.0, 30.0))
    env = uam.CentralizedMergeEnv(n_aircraft=3, observation="compliance")
    obs, _ = env.reset(options={"scenario": sc.with_blocked(0)})
    assert (obs[:9] != 0).any() and (obs[9:] == 0).all()  # in the sector, nothing commanded yet
    obs, *_ = env.step(2)  # speed up aircraft 0: blocked, the speed stays
    np.testing.assert_array_equal(obs[9:12], [1, 0, 0])
    np.testing.assert_array_equal(obs[12:], [-1, 0, 0])
    obs, *_ = env.step(5)  # slow aircraft 2: already at v_min, an invalid command is not recorded
    np.testing.assert_array_equal(obs[9:], [1, 0, 0, -1, 0, 0])
    obs, *_ = env.step(3)  # slow aircraft 1 (90 -> 80): followed
    np.testing.assert_array_equal(obs[9:], [1, -1, 0, -1, 1, 0])
    obs, *_ = env.step(1)  # slow aircraft 0: still blocked, last is now -1
    np.testing.assert_array_equal(obs[9:], [-1, -1, 0, -1, 1, 0])
    obs, *_ = env.step(0)  # the no-op keeps the memory
    np.testing.assert_array_equal(obs[9:], [-1, -1, 0, -1, 1, 0])
    # a reset forgets it, with the aircraft in the sector again
    obs, _ = env.reset(options={"scenario": sc})
    assert (obs[:9] != 0).any() and (obs[9:] == 0).all()
    obs, *_ = env.step(2)  # aircraft 0 is not blocked in this scenario
    np.testing.assert_array_equal(obs[9:], [1, 0, 0, 1, 0, 0])


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_env_equals_single_envs_and_tracks_commands(mode):
    """make_vec's compliance env against Gymnasium's SyncVectorEnv of single compliance envs
    seeded s + i, and against the paper's vector env, over many autoresets with a blocked
    aircraft in every episode."""
    b, n = 4, 10
    kw = dict(observation="compliance", blocked_share=1.0)
    if mode == "NextStep":
        fast = gymnasium.make_vec("uam/Merge-v0", num_envs=b, sampler="per-env", **kw)
    else:
        fast = MergeVectorEnv(num_envs=b, autoreset_mode=mode, sampler="per-env", **kw)
    paper = MergeVectorEnv(num_envs=b, autoreset_mode=mode, sampler="per-env", blocked_share=1.0)
    ref = gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make("uam/Merge-v0", **kw).unwrapped for _ in range(b)], autoreset_mode=mode
    )
    o1, _ = fast.reset(seed=11)
    o2, _ = ref.reset(seed=11)
    o3, _ = paper.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(o1[:, : 3 * n], o3)
    assert (o1[:, 3 * n :] == 0).all()
    track = Tracker(b, n)
    rng = np.random.default_rng(0)
    ended = np.zeros(b, dtype=bool)
    ends = shown = 0
    for _ in range(900):
        masks = fast.action_masks()
        np.testing.assert_array_equal(masks, np.stack(ref.call("action_masks")))
        blocked = fast.sim.blocked.copy()
        slot = np.argmax(blocked, axis=1)
        a = np.array([_action(rng, masks[i], 0.2, 0.05, slot[i], p_blocked=0.05) for i in range(b)])
        if mode == "NextStep":
            track.clear(ended)  # these sub-envs reset on this step, their actions ignored
        for i in range(b):
            if not ended[i] or mode == "SameStep":
                track.command(i, int(a[i]), masks[i], blocked[i])
        r1 = fast.step(a)
        r2 = ref.step(a)
        r3 = paper.step(a)
        for x, y, name in zip(r1[:3], r2[:3], ("obs", "reward", "terminated")):
            np.testing.assert_array_equal(x, y, err_msg=name)
        np.testing.assert_array_equal(r1[0][:, : 3 * n], r3[0], err_msg="paper obs")
        np.testing.assert_array_equal(r1[1], r3[1])
        obs, term, info = r1[0], r1[2], r1[4]
        if mode == "SameStep" and term.any():
            # the ended episodes' last observation moved to final_obs; obs is the new episode's first
            for i in np.flatnonzero(term):
                fo = info["final_obs"][i]
                act = info["final_info"]["active"][i]
                np.testing.assert_array_equal(fo[3 * n : 4 * n], track.last[i] * act)
                np.testing.assert_array_equal(fo[4 * n :], track.followed[i] * act)
            track.clear(term)
            assert (obs[term, 3 * n :] == 0).all()
        track.check(obs, fast.sim.active, n)
        shown += int((obs[:, 4 * n :] == -1).sum())
        ended = term.copy()
        ends += int(term.sum())
    assert ends >= 15 and shown > 0


def test_vector_reset_clears_the_memory_and_step_arrays_agree():
    sc = uam.Scenario.placed(routes=(165.0, 195.0, 0.0), distances=(900.0, 400.0, 300.0), speeds=(50.0, 90.0, 30.0))
    vec = MergeVectorEnv(num_envs=2, n_aircraft=3, observation="compliance")
    obs, _ = vec.reset(seed=0, options={"scenario": sc.with_blocked(1)})
    assert (obs[:, 9:] == 0).all() and (obs[:, :9] != 0).any()
    # row 0: slow the blocked aircraft 1 (followed -1); row 1: speed it up, invalid at 90 m/s (not recorded)
    obs, *_ = vec.step(np.array([3, 4]))
    np.testing.assert_array_equal(obs[:, 9:], [[0, -1, 0, 0, -1, 0], [0, 0, 0, 0, 0, 0]])
    obs, *_ = vec.step(np.array([0, 3]))
    np.testing.assert_array_equal(obs[:, 9:], [[0, -1, 0, 0, -1, 0], [0, -1, 0, 0, -1, 0]])
    # resetting sub-env 1 alone forgets its memory only
    obs, _ = vec.reset(options={"scenario": sc, "reset_mask": np.array([False, True])})
    np.testing.assert_array_equal(obs[:, 9:], [[0, -1, 0, 0, -1, 0], [0, 0, 0, 0, 0, 0]])
    obs, _, _, final = vec.step_arrays(np.array([2, 2]))  # speed up aircraft 0 (not blocked in either)
    assert final["rows"].size == 0
    np.testing.assert_array_equal(obs[:, 9:], [[1, -1, 0, 1, -1, 0], [1, 0, 0, 1, 0, 0]])


@pytest.fixture(scope="module")
def blocked_scenarios():
    return scenarios_for(Condition(seed=2027, episodes=200, blocked="random"))


def test_fcfs_blockage_reads_the_compliance_observation(blocked_scenarios):
    memory = summarize(evaluate(FCFSBlockage(), blocked_scenarios))
    seen = summarize(evaluate(FCFSBlockage(observation="compliance"), blocked_scenarios))
    fcfs = summarize(evaluate(FCFS(), blocked_scenarios))
    n = len(blocked_scenarios)
    assert abs(round(memory["success_rate"] * n) - round(seen["success_rate"] * n)) <= 1, (memory, seen)
    assert seen["success_rate"] >= fcfs["success_rate"] + 0.05, (seen, fcfs)  # it does see the blocked aircraft


def _records(recs):
    return [json.dumps(r, sort_keys=True) for r in recs]  # NaN-safe equality


def test_fcfs_reads_the_first_3n_values_of_the_compliance_observation(blocked_scenarios):
    """A rule without memory flies exactly the same on either observation."""
    sc = blocked_scenarios[:60]
    rule = FCFS(observation="compliance")
    assert rule.env_kwargs == {"observation": "compliance"} and FCFS().env_kwargs == {}
    assert _records(evaluate(FCFS(), sc)) == _records(evaluate(rule, sc))


def test_mvp_takes_the_observation_like_every_rule(blocked_scenarios):
    sc = blocked_scenarios[:30]
    assert _records(evaluate(MVP(), sc)) == _records(evaluate(MVP(observation="compliance"), sc))
