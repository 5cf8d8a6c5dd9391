"""Continuous operations: StreamSim (recycled slots, queued arrivals, encounters counted once),
uam/MergeStream-v0 and its vector env, the stream metrics, and the paper's env left as it was."""

import copy
import hashlib
import math
import pickle
import re

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stream_reference import fly_reference

import uam
from uam.centralized import decode_observation
from uam.metrics import poisson_interval, stream_metrics
from uam.params import RewardParams, SectorParams, StreamParams, TrafficParams
from uam.stream import StreamSim, sample_stream, sample_streams, stream_records
from uam.stream_env import MergeStreamEnv, MergeStreamVectorEnv
from uam_baselines.controllers.rules import FCFS, FCFSBlockage, NoAction

SECTOR = SectorParams()
FLOOR = TrafficParams().min_inter_arrival  # 3 s
L = SECTOR.route_length
_FCFS = FCFS(order="merge")


def _fly(sim, deltas=None):
    """Step a one-row StreamSim to its end; per step (the load included) the slot owners and counters."""
    log = {"owner": [sim.owner[0].copy()], "due": [int(sim.n_due[0])], "out": [int(sim.n_out[0])]}
    log["active"], log["waiting"] = [int(sim.active[0].sum())], [int(sim.n_waiting[0])]
    while not sim.done[0]:
        sim.step(deltas)
        log["owner"].append(sim.owner[0].copy())
        for k, v in (("due", sim.n_due), ("out", sim.n_out), ("waiting", sim.n_waiting)):
            log[k].append(int(v[0]))
        log["active"].append(int(sim.active[0].sum()))
    return {k: np.array(v) for k, v in log.items()}


# two aircraft on routes 165 and 195 deg entering together at 50 m/s: with no commands they meet at the
# merge (within 75 m from t = 34 s) and fly together on the exit until both leave at t = 72 s
TWO = uam.Scenario(
    entry_angles=(165.0, 195.0), routes=(165.0, 195.0), arrival_times=(0.0, 0.0), entry_speeds=(50.0, 50.0)
)


# -- slots are recycled ---------------------------------------------------------------------


def test_a_leaving_aircraft_frees_its_slot_in_the_same_step_and_the_queue_respects_the_floor():
    """Hand-computed: three 90 m/s aircraft (40 s crossing) fill the 3 slots; four 50-60 m/s ones
    wait. At 40 s aircraft 0 leaves slot 0 and aircraft 3 (route 135) takes it that step; at 41 s
    slot 1 frees but aircraft 4 (route 135 too) is held by the 3 s floor, so aircraft 5 (route 210,
    scheduled after 4) takes it; at 43 s slot 2 frees and 4 enters, exactly 40 + 3 s; aircraft 6
    (route 135) never passes 4 and takes slot 1 when aircraft 5 leaves at 101 s."""
    sc = uam.Scenario(
        entry_angles=(135.0, 165.0, 195.0, 210.0),
        routes=(165.0, 195.0, 165.0, 135.0, 135.0, 210.0, 135.0),
        arrival_times=(0.0, 1.0, 3.0, 10.0, 13.0, 14.0, 16.0),
        entry_speeds=(90.0, 90.0, 90.0, 50.0, 50.0, 60.0, 50.0),
    )
    sim = StreamSim(SECTOR, StreamParams(slots=3, horizon=200.0))
    sim.load([0], [sc])
    seen = {}
    while not sim.done[0]:
        sim.step()
        if sim.left[0].any() or sim.arrived[0].any():
            seen[float(sim.time[0])] = (sim.left[0].nonzero()[0].tolist(), sim.owner[0].tolist())
    rec = stream_records(sim, 0)
    np.testing.assert_array_equal(rec["entered"], [0, 1, 3, 40, 43, 41, 101])
    np.testing.assert_array_equal(rec["exited"], [40, 41, 43, 112, 115, 101, 173])
    assert seen[40.0] == ([0], [3, 1, 2])  # left slot 0 and was replaced by aircraft 3 in the same step
    assert seen[41.0] == ([1], [3, 5, 2])  # 4 held by the floor: 5 (another route) goes first
    assert seen[43.0] == ([2], [3, 5, 4])
    assert seen[101.0] == ([1], [3, 6, 4])
    assert rec["n_los"] == 0 and rec["losses"].sum() == 0
    ref = fly_reference(sc, SECTOR, 3, FLOOR, 200.0)
    np.testing.assert_array_equal(ref["entered"], rec["entered"])
    np.testing.assert_array_equal(ref["slot"], [0, 1, 2, 0, 2, 1, 1])


def test_aircraft_of_one_route_scheduled_closer_than_the_floor_enter_the_floor_apart():
    """An explicit stream may schedule one route's aircraft closer than min_inter_arrival (here 0, 1
    and 1.5 s apart); the queue spaces their entries by the floor, 3 s, in their order, while an
    aircraft of another route, due at 1 s, enters at once."""
    sc = uam.Scenario(
        entry_angles=(165.0, 195.0),
        routes=(165.0, 165.0, 195.0, 165.0),
        arrival_times=(0.0, 1.0, 1.0, 2.5),
        entry_speeds=(50.0,) * 4,
    )
    sim = StreamSim(SECTOR, StreamParams(slots=10, horizon=30.0))
    sim.load([0], [sc])
    log = _fly(sim)
    np.testing.assert_array_equal(stream_records(sim, 0)["entered"], [0.0, 3.0, 1.0, 6.0])
    np.testing.assert_array_equal(log["waiting"][:8], [0, 1, 1, 1, 1, 1, 0, 0])  # 1 waits from 1 s, then 3


def test_a_new_aircraft_takes_the_lowest_free_slot():
    """Dense traffic through 4 slots: at every step the slots that took a new aircraft are the lowest
    of those free after the leave phase (free before the step, or left during it)."""
    sp = StreamParams(demand=1500.0, slots=4, horizon=900.0)
    sc = sample_stream(np.random.default_rng(11), sp)
    sim = StreamSim(SECTOR, sp)
    sim.load([0], [sc])
    arrivals = recycled_same_step = 0
    while not sim.done[0]:
        before = sim.active[0].copy()
        sim.step()
        free = np.flatnonzero(~before | sim.left[0])
        new = np.flatnonzero(sim.arrived[0])
        np.testing.assert_array_equal(new, free[: new.size])
        arrivals += new.size
        recycled_same_step += int((sim.left[0] & sim.arrived[0]).sum())
    assert arrivals > 40 and recycled_same_step > 20  # the case was exercised, many times


def test_a_recycled_slot_shows_its_new_aircraft_at_the_entry_point_with_no_command_memory():
    """One slot: aircraft 0 (165 deg, 50 m/s) is sped up to 60 m/s, then again in the step it leaves
    (t = 60 s); aircraft 1 (210 deg, 70 m/s), waiting since 5 s, takes the slot that step. Its
    observation is its own: distance = route_length, its route angle, its entry speed, and the
    compliance features (last command, followed) are 0, not aircraft 0's +1, +1."""
    sc = uam.Scenario(
        entry_angles=(165.0, 210.0), routes=(165.0, 210.0), arrival_times=(0.0, 5.0), entry_speeds=(50.0, 70.0)
    )
    env = MergeStreamEnv(observation="compliance", slots=1, horizon=300.0)
    obs, info = env.reset(options={"scenario": sc})
    assert info["waiting"] == 0 and obs.shape == (5,)
    obs, *_, info = env.step(2)  # speed aircraft 0 up: 50 -> 60 m/s
    assert obs[3] == 1 and obs[4] == 1  # last command +1, followed
    for _ in range(58):
        obs, *_, info = env.step(0)
        assert info["waiting"] == (env.sim.time[0] >= 5.0)
    assert env.sim.owner[0, 0] == 0 and obs[3] == 1 and obs[4] == 1  # t = 59 s, aircraft 0 still flying
    obs, *_, info = env.step(2)  # the leave step: 60 -> 70 m/s, 3540 + 70 m > 3600 m
    sim = env.sim
    assert sim.time[0] == 60.0 and sim.left[0, 0] and sim.arrived[0, 0] and sim.owner[0, 0] == 1
    assert info["waiting"] == 0
    st = decode_observation(obs[:3], SECTOR)
    assert st["active"][0]
    assert st["distance"][0] == pytest.approx(L) and obs[2] == 1.0
    assert st["angle"][0] == pytest.approx(210.0)
    assert st["speed"][0] == pytest.approx(70.0)
    assert obs[3] == 0 and obs[4] == 0  # a new aircraft in the slot: nothing commanded yet
    assert sim.n_commands[0, 0] == 0
    rec = stream_records(sim, 0)
    np.testing.assert_array_equal(rec["commands"], [2, 0])  # the leave step's command is aircraft 0's
    # the paper observation of the same slot is the same three numbers
    env_p = MergeStreamEnv(slots=1, horizon=300.0)
    o, _ = env_p.reset(options={"scenario": sc})
    for a in [2] + [0] * 58 + [2]:
        o, *_ = env_p.step(a)
    np.testing.assert_array_equal(o, obs[:3])


def test_a_recycled_slot_does_not_inherit_the_blockage():
    """Aircraft 0 ignores commands; aircraft 1, which takes its slot, follows them."""
    sc = uam.Scenario(
        entry_angles=(165.0, 195.0),
        routes=(165.0, 195.0),
        arrival_times=(0.0, 5.0),
        entry_speeds=(50.0, 50.0),
        blocked=(True, False),
    )
    env = MergeStreamEnv(slots=1, horizon=200.0)
    env.reset(options={"scenario": sc})
    sim = env.sim
    env.step(2)
    assert sim.speed[0, 0] == 50.0 and sim.owner[0, 0] == 0  # ignored
    while sim.owner[0, 0] == 0:
        env.step(0)
    assert sim.time[0] == 72.0 and sim.speed[0, 0] == 50.0
    env.step(2)
    assert sim.speed[0, 0] == 60.0  # followed


# -- the queue delays and never drops ---------------------------------------------------------


@pytest.fixture(scope="module")
def congested():
    """100 aircraft scheduled in 5 min (1200 / h) through 3 slots (capacity ~150 / h), flown with no
    commands until everybody has left."""
    sc = sample_stream(np.random.default_rng(3), StreamParams(demand=1200.0, horizon=300.0))
    sp = StreamParams(slots=3, horizon=3000.0)
    sim = StreamSim(SECTOR, sp)
    sim.load([0], [sc])
    log = _fly(sim)
    return sc, sim, log


def test_the_queue_delays_every_aircraft_and_drops_none(congested):
    sc, sim, log = congested
    rec = stream_records(sim, 0)
    m = sc.n_aircraft
    assert m > 80 and rec["truncated"] and not rec["terminated"] and rec["steps"] == 3000
    assert np.isfinite(rec["entered"]).all() and np.isfinite(rec["exited"]).all()  # everybody got through
    assert sim.n_in[0] == sim.n_out[0] == sim.n_due[0] == sim.n_scheduled[0] == m
    wait = rec["entered"] - rec["scheduled"]
    assert (wait >= 0).all() and wait.max() > 1500  # delayed, a lot
    assert log["waiting"].max() > 60
    for r in sc.entry_angles:  # per route: in scheduled order, never closer than the floor
        sel = np.array(sc.routes) == r
        e = rec["entered"][sel]
        assert (np.diff(e) >= FLOOR - 1e-9).all(), r
        np.testing.assert_array_equal(np.argsort(e, kind="stable"), np.arange(sel.sum()))
    # the queue is first come first served across routes too, up to the floor: an aircraft that
    # entered later than one scheduled after it was held by the floor of its own route
    order = np.argsort(rec["entered"], kind="stable")
    for a, b in zip(order[:-1], order[1:]):
        if b < a:  # b was scheduled before a but entered after it
            prev = rec["entered"][(np.array(sc.routes) == sc.routes[b]) & (np.arange(m) < b)]
            assert prev.size and rec["entered"][a] - prev.max() < FLOOR - 1e-9, (a, b)


def test_due_aircraft_are_out_in_the_sector_or_waiting_at_every_step(congested):
    sc, sim, log = congested
    t = np.arange(log["due"].size) * SECTOR.dt
    sched = np.array(sc.arrival_times)
    np.testing.assert_array_equal(log["due"], (sched[None, :] <= t[:, None] + 1e-9).sum(axis=1))
    np.testing.assert_array_equal(log["due"], log["out"] + log["active"] + log["waiting"])
    assert (log["active"] <= 3).all() and (log["active"] == 3).mean() > 0.5
    np.testing.assert_array_equal(log["active"], (log["owner"] >= 0).sum(axis=1))
    rec = stream_records(sim, 0)
    assert rec["waiting_steps"] == log["waiting"][1:].sum()
    assert rec["occupancy_steps"] == log["active"][1:].sum()
    assert rec["full_steps"] == (log["active"][1:] == 3).sum()


def test_the_queue_follows_the_documented_rules_step_by_step(congested):
    """The kernels against a plain-Python reference of the rules (tests/stream_reference.py): the
    same owner of every slot at every step, entry and exit times, counters and encounters."""
    sc, sim, log = congested
    cases = [(sc, 3, 3000.0, log, sim)]
    for seed, demand, slots in ((0, 1500.0, 3), (1, 900.0, 5), (4, 2400.0, 4)):
        sp = StreamParams(demand=demand, slots=slots, horizon=400.0)
        s = sample_stream(np.random.default_rng(seed), sp)
        one = StreamSim(SECTOR, sp)
        one.load([0], [s])
        cases.append((s, slots, 400.0, _fly(one), one))
    n_enc = 0
    for s, slots, horizon, lg, one in cases:
        ref = fly_reference(s, SECTOR, slots, FLOOR, horizon)
        rec = stream_records(one, 0)
        np.testing.assert_array_equal(lg["owner"], ref["owners"])
        np.testing.assert_array_equal(rec["entered"], ref["entered"])
        np.testing.assert_array_equal(rec["exited"], ref["exited"])
        for k in ("due", "out", "waiting"):
            np.testing.assert_array_equal(lg[k], ref[k], err_msg=k)
        assert rec["n_los"] == len(ref["encounters"])
        per = np.zeros(s.n_aircraft, dtype=int)
        for a, b, _ in ref["encounters"]:
            per[a] += 1
            per[b] += 1
        np.testing.assert_array_equal(rec["losses"], per)
        n_enc += rec["n_los"]
    assert n_enc > 10  # encounters were compared too


# -- losses of separation: once per encounter --------------------------------------------------


def test_an_encounter_is_counted_once_though_it_lasts():
    sim = StreamSim(SECTOR, StreamParams(slots=2, horizon=100.0))
    sim.load([0], [TWO])
    close_steps, new = 0, []
    while not sim.done[0]:
        sim.step()
        close_steps += bool(sim.collided[0].any())
        if sim.new_los[0]:
            new.append(float(sim.time[0]))
    assert close_steps > 30  # within 75 m from 34 s until both leave at 72 s
    assert new == [34.0]
    rec = stream_records(sim, 0)
    assert rec["n_los"] == 1 and rec["losses"].tolist() == [1, 1]
    np.testing.assert_array_equal(rec["exited"], [72.0, 72.0])  # the hour went on


def test_a_pair_that_separates_and_closes_again_counts_twice():
    """B (195 deg, 30 m/s from 0 s) and A (165 deg, 90 m/s from 40 s) meet at the merge at 60 s; A pulls
    away beyond 75 m; then A is slowed to 30 and B sped up to 90 m/s, and B catches A on the exit."""
    sc = uam.Scenario(
        entry_angles=(165.0, 195.0), routes=(195.0, 165.0), arrival_times=(0.0, 40.0), entry_speeds=(30.0, 90.0)
    )
    sim = StreamSim(SECTOR, StreamParams(slots=2, horizon=200.0))
    sim.load([0], [sc])
    starts, apart = [], None
    while not sim.done[0]:
        d = np.zeros((1, 2), dtype=np.int64)
        if apart is not None and sim.time[0] < apart + 6:
            d[0] = [1, -1]  # slot 0 (B) faster, slot 1 (A) slower
        sim.step(d)
        if sim.new_los[0]:
            starts.append(float(sim.time[0]))
        if apart is None and starts and not sim.collided[0].any():
            apart = float(sim.time[0])
            assert sim.pair_d[0, 0] > SECTOR.inner_boundary
    assert starts == [59.0, 68.0]
    rec = stream_records(sim, 0)
    assert rec["n_los"] == 2 and rec["losses"].tolist() == [2, 2]
    assert rec["commands"].tolist() == [6, 6]


def test_end_on_loss_terminates_at_the_first_encounter():
    env = MergeStreamEnv(end_on_loss=True, horizon=100.0)
    env.reset(options={"scenario": TWO})
    k, (_, _, term, trunc, info) = _until_end(lambda: env.step(0), 100)
    assert (k, term, trunc) == (34, True, False)
    assert info["losses"] == 1 and info["reward_components"]["episode"] == -10.0
    assert info["operations"]["losses"] == 1
    assert env.sim.terminated[0] and not env.sim.truncated[0]
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(0)
    # the same in the vector env, and by default it goes on to the horizon
    for end_on_loss, want in ((True, 34), (False, 100)):
        vec = MergeStreamVectorEnv(num_envs=2, end_on_loss=end_on_loss, horizon=100.0)
        vec.reset(options={"scenarios": [TWO, TWO]})
        k, (_, _, term, trunc, _) = _until_end(lambda v=vec: v.step(np.zeros(2, dtype=np.int64)), 100)
        assert k == want and term.all() == end_on_loss and trunc.all() != end_on_loss


# -- truncation at the horizon ----------------------------------------------------------------


def _until_end(step, n_max):
    for k in range(1, n_max + 1):
        out = step()
        if np.any(out[2]) or np.any(out[3]):
            return k, out
    raise AssertionError("no end")


def test_truncated_exactly_at_the_horizon_in_every_vectorization():
    """Dense traffic with no commands: encounters happen but the episode goes on to the horizon."""
    kw = dict(horizon=150.0, demand=2400.0)
    env = gymnasium.make("uam/MergeStream-v0", **kw)
    env.reset(seed=0)
    losses = 0

    def step_one():
        nonlocal losses
        out = env.step(0)
        losses += out[4]["losses"]
        return out

    k, (_, _, term, trunc, info) = _until_end(step_one, 1000)
    assert (k, term, trunc) == (150, False, True) and "operations" in info
    assert losses > 0 and info["operations"]["losses"] == losses
    for mode in ("vector_entry_point", "sync"):
        vec = gymnasium.make_vec("uam/MergeStream-v0", num_envs=3, vectorization_mode=mode, **kw)
        vec.reset(seed=0)
        k, (_, _, term, trunc, _) = _until_end(lambda v=vec: v.step(np.zeros(3, dtype=np.int64)), 1000)
        assert k == 150, mode
        assert not term.any() and trunc.all(), mode
        # next step: the autoreset step (no reward), then a new episode of 150 steps
        _, r, term, trunc, _ = vec.step(np.zeros(3, dtype=np.int64))
        assert (r == 0).all() and not term.any() and not trunc.any()
        k, _ = _until_end(lambda v=vec: v.step(np.zeros(3, dtype=np.int64)), 1000)
        assert k == 150, mode
        vec.close()


# -- FCFS keeps a low demand separated ---------------------------------------------------------


def test_fcfs_in_merge_order_flies_ten_hours_of_low_demand_without_a_loss():
    def hour(policy):
        vec = MergeStreamVectorEnv(num_envs=10, demand=120.0)
        obs, _ = vec.reset(seed=0)
        losses = steps = 0
        trunc = np.zeros(10, dtype=bool)
        while not trunc.any():
            obs, _, term, trunc, info = vec.step(policy.act(obs))
            losses += int(info["losses"].sum())
            steps += 1
            assert not term.any()
        assert steps == 3600 and trunc.all()
        ops = info["operations"]
        assert ops["losses"].sum() == losses
        return losses, ops

    losses, ops = hour(_FCFS)
    assert losses == 0
    assert ops["aircraft"].sum() > 1000 and (ops["throughput_per_hour"] > 100).all()
    assert (ops["waiting_at_end"] == 0).all()
    # the traffic is not trivial: with no controller the same hours lose separation
    assert hour(NoAction())[0] > 10


# -- Gymnasium API ----------------------------------------------------------------------------


@pytest.mark.parametrize("kw", [{}, {"observation": "compliance", "objective": "delay", "slots": 4}])
def test_check_env(kw):
    check_env(MergeStreamEnv(**kw), skip_render_check=True)
    env = gymnasium.make("uam/MergeStream-v0", **kw)
    assert isinstance(env.unwrapped, MergeStreamEnv)
    s = kw.get("slots", 10)
    assert env.observation_space.shape == ((5 if kw else 3) * s,) and env.action_space.n == 2 * s + 1


def test_make_vec_equals_sync_vector_step_by_step():
    kw = dict(horizon=200.0, demand=900.0)
    fast = gymnasium.make_vec("uam/MergeStream-v0", num_envs=3, **kw)
    ref = gymnasium.make_vec("uam/MergeStream-v0", num_envs=3, vectorization_mode="sync", **kw)
    assert isinstance(fast, MergeStreamVectorEnv) and isinstance(ref, gymnasium.vector.SyncVectorEnv)
    o1, i1 = fast.reset(seed=5)
    o2, i2 = ref.reset(seed=5)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(i1["waiting"], i2["waiting"])
    ends = commands = 0
    for k in range(450):  # two episodes and a half, across the autoresets
        a = _FCFS.act(o1)
        commands += int((a > 0).sum())
        r1, r2 = fast.step(a), ref.step(a)
        for x, y, name in zip(r1[:4], r2[:4], ("obs", "reward", "terminated", "truncated")):
            assert x.dtype == y.dtype, (k, name)
            np.testing.assert_array_equal(x, y, err_msg=f"{name} at step {k}")
        for key in ("losses", "waiting", "commanded", "active"):
            np.testing.assert_array_equal(r1[4][key], r2[4][key], err_msg=f"{key} at step {k}")
        o1 = r1[0]
        ends += int(r1[3].sum())
    assert ends == 6 and commands > 100


def _assert_same(a, b, path="info"):
    """Exact equality of (batched) infos: keys, dtypes and values (tests/test_batch.py's assert_same)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, sorted(set(a) ^ set(b)))
        for k in a:
            _assert_same(a[k], b[k], f"{path}[{k!r}]")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (path, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype == object:
        for x, y in zip(a.ravel(), b.ravel()):
            assert (x is None) == (y is None), path
            if x is not None:
                _assert_same(x, y, path)
    else:
        np.testing.assert_array_equal(a, b, err_msg=path)


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_infos_equal_sync_vector_infos_at_episode_ends(mode):
    """What tests/test_batch.py asserts for uam/Merge-v0: the batched env's infos are exactly those
    of Gymnasium's SyncVectorEnv of single envs, across episode ends in both autoreset modes."""
    kw = dict(horizon=30.0, demand=1800.0, end_on_loss=True)  # ends by losses and by truncation
    fast = MergeStreamVectorEnv(num_envs=3, autoreset_mode=mode, **kw)
    ref = gymnasium.vector.SyncVectorEnv([lambda: MergeStreamEnv(**kw) for _ in range(3)], autoreset_mode=mode)
    _, i1 = fast.reset(seed=5)
    _, i2 = ref.reset(seed=5)
    _assert_same(i1, i2, "reset")
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(100):
        a = rng.integers(0, 21, 3)
        r1, r2 = fast.step(a), ref.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            np.testing.assert_array_equal(x, y)
        ends += int((r1[2] | r1[3]).sum())
        _assert_same(r1[4], r2[4])
    assert ends >= 3


def test_entry_angles_off_the_grid_are_refused_with_a_value_error():
    """At construction or at the first reset (the single env refuses it at reset, validating its scenario)."""
    with pytest.raises(ValueError, match="entry_angles"):
        MergeStreamEnv(entry_angles=(100.0, 165.0)).reset(seed=0)
    with pytest.raises(ValueError, match="entry_angles"):
        MergeStreamVectorEnv(num_envs=2, entry_angles=(100.0, 165.0)).reset(seed=0)
    with pytest.raises(ValueError, match="entry_angles"):  # and the paper's vector env
        gymnasium.make_vec("uam/Merge-v0", num_envs=2, entry_angles=(100.0, 165.0)).reset(seed=0)


def test_the_numpy_backend_flies_the_same_streams():
    kw = dict(horizon=200.0, demand=1500.0, observation="compliance")
    a, b = MergeStreamVectorEnv(num_envs=2, **kw), MergeStreamVectorEnv(num_envs=2, backend="numpy", **kw)
    assert (a.sim.backend, b.sim.backend) == ("numba", "numpy") or not uam._kernels.AVAILABLE
    o1, _ = a.reset(seed=1)
    o2, _ = b.reset(seed=1)
    for _ in range(210):
        act = _FCFS.act(o1[:, :30])
        r1, r2 = a.step(act), b.step(act)
        for x, y in zip(r1[:4], r2[:4]):
            np.testing.assert_array_equal(x, y)
        o1 = r1[0]


# -- rewards ----------------------------------------------------------------------------------


@pytest.mark.parametrize("objective", ["paper", "delay"])
def test_reward_components_sum_to_the_reward_and_are_the_stream_terms(objective):
    rp = RewardParams(objective=objective)
    env = MergeStreamEnv(objective=objective, demand=1800.0, horizon=400.0, slots=6)
    obs, _ = env.reset(seed=2)
    sim, rng = env.sim, np.random.default_rng(0)
    losses = steps_with_loss = 0
    trunc = False
    while not trunc:
        a = _FCFS.act_one(obs) if rng.random() < 0.5 else int(rng.integers(env.action_space.n))
        obs, r, term, trunc, info = env.step(a)
        c = info["reward_components"]
        assert tuple(c) == rp.terms
        assert sum(c.values()) == pytest.approx(r, abs=1e-12)
        n_act = int(sim.active[0].sum())
        live = sim.pair_live[0]
        sep = np.maximum(SECTOR.outer_boundary - sim.pair_d[0][live], 0.0)
        beta_sep = rp.beta_s if objective == "paper" else rp.beta_sd
        assert c["separation"] == pytest.approx(beta_sep * sep.mean() if live.any() else 0.0, abs=1e-12)
        assert c["action"] == (rp.beta_u if a > 0 else 0.0)
        if objective == "paper":
            v = sim.speed[0][sim.active[0]]
            assert c["speed"] == pytest.approx(rp.beta_v * v.mean() if n_act else 0.0, abs=1e-12)
            assert c["episode"] == -rp.terminal * info["losses"]
        else:
            want = rp.beta_t * SECTOR.dt * (n_act + info["waiting"])
            assert c["delay"] == pytest.approx(want, abs=1e-12)
            assert c["episode"] == -rp.loss_penalty * info["losses"]
        assert not term
        losses += info["losses"]
        steps_with_loss += info["losses"] > 0
    assert steps_with_loss >= 2 and info["operations"]["losses"] == losses


@pytest.mark.parametrize(
    "kw, cost", [({}, -10.0), ({"objective": "delay"}, -50.0), ({"objective": "delay", "loss_penalty": 7.0}, -7.0)]
)
def test_an_encounter_costs_the_episode_term_once(kw, cost):
    env = MergeStreamEnv(horizon=100.0, **kw)
    env.reset(options={"scenario": TWO})
    episode = []
    trunc = False
    while not trunc:
        _, r, term, trunc, info = env.step(0)
        episode.append(info["reward_components"]["episode"])
        assert sum(info["reward_components"].values()) == pytest.approx(r, abs=1e-12)
    assert len(episode) == 100 and not term
    assert episode[33] == cost and sum(episode) == cost


# -- metrics ----------------------------------------------------------------------------------


def _record():
    nan = math.nan
    return {
        "scheduled": np.array([0.0, 10.0, 20.0, 30.0, 150.0]),  # the last one is not due at t = 100 s
        "entered": np.array([0.0, 15.0, 20.0, nan, nan]),
        "exited": np.array([72.0, 90.0, nan, nan, nan]),
        "entry_speed": np.array([50.0, 50.0, 60.0, 50.0, 50.0]),
        "route": np.array([165.0, 195.0, 165.0, 195.0, 165.0]),
        "blocked": np.zeros(5, dtype=bool),
        "commands": np.array([2, 1, 3, 0, 0]),
        "losses": np.array([1, 0, 1, 0, 0]),
        "time": 100.0,
        "slots": 2,
        "n_los": 1,
        "occupancy_steps": 150,
        "full_steps": 40,
        "waiting_steps": 30,
        "steps": 100,
        "truncated": True,
        "terminated": False,
    }


def test_stream_metrics_of_a_hand_made_record():
    m = stream_metrics(_record(), SECTOR)
    # flight: 72 + (90 - 15) + (100 - 20, still flying) = 227 s
    assert m["flight_hours"] == pytest.approx(227 / 3600)
    assert m["hours"] == pytest.approx(100 / 3600)
    assert m["aircraft"] == 3 and m["losses"] == 1 and m["episodes"] == 1
    assert m["los_per_flight_hour"] == pytest.approx(3600 / 227)
    assert m["los_per_sector_hour"] == pytest.approx(36.0)
    lo, hi = poisson_interval(1, 227 / 3600)
    assert (m["los_ci_low"], m["los_ci_high"]) == (pytest.approx(lo), pytest.approx(hi))
    assert lo < m["los_per_flight_hour"] < hi
    assert m["arrivals_per_hour"] == pytest.approx(4 * 36.0)  # 4 due by 100 s
    assert m["throughput_per_hour"] == pytest.approx(2 * 36.0)
    # delay: exit - scheduled - 3600 m / entry speed: 72 - 0 - 72 = 0, 90 - 10 - 72 = 8
    assert m["mean_delay"] == pytest.approx(4.0)
    assert m["p95_delay"] == pytest.approx(7.6)
    assert m["mean_entry_wait"] == pytest.approx(5 / 3)  # 0, 5, 0
    assert m["mean_crossing_time"] == pytest.approx(73.5)  # 72, 75
    assert m["commands_per_aircraft"] == pytest.approx(2.0)  # (2 + 1 + 3) / 3
    assert m["slot_occupancy"] == pytest.approx(0.75)  # 150 aircraft-steps / 2 slots / 100 steps
    assert m["all_slots_full"] == pytest.approx(0.4)
    assert m["mean_waiting"] == pytest.approx(0.3)
    assert m["waiting_at_end"] == 1 and m["in_sector_at_end"] == 1
    # two records pool their aircraft and hours
    two = stream_metrics([_record(), _record()], SECTOR)
    assert two["episodes"] == 2 and two["aircraft"] == 6 and two["losses"] == 2
    assert two["los_per_flight_hour"] == pytest.approx(m["los_per_flight_hour"])
    assert two["hours"] == pytest.approx(2 * m["hours"])
    with pytest.raises(ValueError, match="records"):
        stream_metrics([], SECTOR)


def test_poisson_interval():
    lo, hi = poisson_interval(0, 1)
    assert lo == 0.0 and hi == pytest.approx(3.6889, abs=1e-3)
    lo, hi = poisson_interval(10, 1)
    assert lo == pytest.approx(4.7954, abs=1e-3) and hi == pytest.approx(18.390, abs=1e-3)
    lo2, hi2 = poisson_interval(10, 2)
    assert (lo2, hi2) == (pytest.approx(lo / 2), pytest.approx(hi / 2))
    assert all(math.isnan(x) for x in poisson_interval(3, 0.0))


def test_the_episode_operations_are_the_records_metrics():
    env = MergeStreamEnv(horizon=300.0, demand=900.0)
    obs, _ = env.reset(seed=4)
    trunc = False
    while not trunc:
        obs, _, _, trunc, info = env.step(_FCFS.act_one(obs))
    rec = stream_records(env.sim, 0)
    ops = info["operations"]
    assert ops == stream_metrics(rec, SECTOR)
    assert ops["aircraft"] == env.sim.n_in[0] and ops["hours"] == pytest.approx(300 / 3600)
    assert ops["throughput_per_hour"] == pytest.approx(env.sim.n_out[0] * 12)


# -- reproducibility --------------------------------------------------------------------------


def _episode(env, seed, n=250):
    obs, _ = env.reset(seed=seed)
    h = hashlib.sha256(obs.tobytes())
    for _ in range(n):
        obs, r, term, trunc, _ = env.step(_FCFS.act_one(obs))
        h.update(obs.tobytes() + np.float64(r).tobytes())
        if term or trunc:
            break
    return h.hexdigest(), env.sim.scenarios[0]


def test_the_same_seed_gives_the_same_stream_and_episode():
    env = MergeStreamEnv(demand=900.0)
    d1, s1 = _episode(env, 7)
    d2, s2 = _episode(MergeStreamEnv(demand=900.0), 7)
    d3, s3 = _episode(env, 8)
    assert s1 == s2 and d1 == d2
    assert s1 != s3 and d1 != d3
    assert s1 == sample_stream(np.random.default_rng(7), StreamParams(demand=900.0))
    # sub-env i of the vector env seeded s is the single env seeded s + i
    vec = MergeStreamVectorEnv(num_envs=2, demand=900.0)
    vec.reset(seed=7)
    assert vec.sim.scenarios[0] == s1 and vec.sim.scenarios[1] == _episode(env, 8)[1]


def test_sample_streams_episode_k_does_not_depend_on_n_and_shares_the_papers_geometry():
    short, long = sample_streams(3, 2), sample_streams(3, 5)
    assert short == long[:2]
    paper = uam.sample_scenarios(3, 5)
    assert [s.entry_angles for s in long] == [p.entry_angles for p in paper]
    assert len({s.entry_angles for s in long}) > 1
    for s in long:
        assert set(s.routes) <= set(s.entry_angles)
        t = np.array(s.arrival_times)
        assert (np.diff(t) >= 0).all() and t[-1] < 3600.0
        assert 400 < s.n_aircraft < 800  # 600 / h for an hour
    assert sample_streams(4, 1)[0] != long[0]
    rng = StreamParams(demand_range=(100.0, 1000.0))
    counts = [s.n_aircraft for s in sample_streams(0, 12, rng)]
    assert min(counts) < 400 < 700 < max(counts)


# -- bad inputs -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"demand": 0}, "demand"),
        ({"demand": -1}, "demand"),
        ({"demand": float("nan")}, "demand"),
        ({"demand": True}, "demand"),
        ({"slots": 0}, "slots"),
        ({"slots": 2.5}, "slots"),
        ({"horizon": 0}, "horizon"),
        ({"demand_range": (5, 1)}, "demand_range"),
        ({"end_on_loss": "yes"}, "end_on_loss"),
    ],
)
def test_bad_stream_params_name_the_field(kw, field):
    pattern = rf"^StreamParams\.{re.escape(field)} must be"
    with pytest.raises(ValueError, match=pattern):
        StreamParams(**kw)
    with pytest.raises(ValueError, match=pattern):
        gymnasium.make("uam/MergeStream-v0", **kw)


@pytest.mark.parametrize("field", ["n_aircraft", "inter_arrival_mean", "inter_arrival_range"])
def test_the_stream_env_refuses_the_papers_traffic_counts(field):
    value = (5.0, 10.0) if field == "inter_arrival_range" else 5
    for make in (
        lambda: MergeStreamEnv(**{field: value}),
        lambda: MergeStreamVectorEnv(num_envs=2, **{field: value}),
        lambda: gymnasium.make("uam/MergeStream-v0", **{field: value}),
    ):
        with pytest.raises(ValueError, match=rf"^{field} must be not given to uam/MergeStream-v0"):
            make()
    if field == "inter_arrival_range":  # also as a TrafficParams field
        with pytest.raises(ValueError, match=r"^TrafficParams\.inter_arrival_range must be None"):
            MergeStreamEnv(traffic=TrafficParams(inter_arrival_range=value))


@pytest.mark.parametrize("action", [1.0, True, np.bool_(True), -1, 21, "1", None, np.array([1]), np.float32(2.0)])
def test_bad_actions_raise_and_change_nothing(action):
    env = MergeStreamEnv()
    env.reset(seed=0)
    env.step(0)
    t, speed = env.sim.time.copy(), env.sim.speed.copy()
    with pytest.raises(ValueError, match=r"^action must be"):
        env.step(action)
    assert (env.sim.time == t).all() and (env.sim.speed == speed).all()
    env.step(np.int64(1))  # good ones still work
    env.step(np.array(2))


@pytest.mark.parametrize(
    "actions", [np.ones(2), np.ones(2, dtype=bool), np.array([0, 21]), np.array([-1, 0]), np.zeros(3, dtype=int)]
)
def test_bad_vector_actions_raise(actions):
    vec = MergeStreamVectorEnv(num_envs=2)
    vec.reset(seed=0)
    with pytest.raises(ValueError, match=r"^actions must be"):
        vec.step(actions)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="before reset"):
        MergeStreamEnv().step(0)
    with pytest.raises(RuntimeError, match="before reset"):
        MergeStreamVectorEnv(num_envs=2).step(np.zeros(2, dtype=np.int64))
    with pytest.raises(gymnasium.error.ResetNeeded):
        gymnasium.make("uam/MergeStream-v0").step(0)


# -- copies -----------------------------------------------------------------------------------


def _same_step(a, b):
    for x, y in zip(a[:4], b[:4]):
        np.testing.assert_array_equal(x, y)
    assert a[4].keys() == b[4].keys()
    for k in a[4]:
        if k == "operations" and isinstance(a[4][k], dict):
            assert a[4][k].keys() == b[4][k].keys()
            for j in a[4][k]:
                np.testing.assert_array_equal(a[4][k][j], b[4][k][j])
        elif k != "reward_components" or not isinstance(a[4][k], dict):
            np.testing.assert_array_equal(a[4][k], b[4][k], err_msg=k)
        else:
            assert dict(a[4][k]).keys() == dict(b[4][k]).keys()
            for j in a[4][k]:
                np.testing.assert_array_equal(a[4][k][j], b[4][k][j])


def test_pickled_and_deep_copied_envs_continue_identically():
    env = MergeStreamEnv(observation="compliance", demand=1200.0, slots=5, horizon=300.0, blocked_share=0.2)
    obs, _ = env.reset(seed=3)
    for _ in range(150):
        obs, *_ = env.step(_FCFS.act_one(obs[:15]))
    copies = [pickle.loads(pickle.dumps(env)), copy.deepcopy(env)]
    assert copies[0].sim is copies[0].step_fn.sim and copies[0].sim is not env.sim
    end = False
    while not end:
        a = _FCFS.act_one(obs[:15])
        out = env.step(a)
        for c in copies:
            _same_step(out, c.step(a))
        obs, end = out[0], out[3]
    assert "operations" in out[4]
    # the vector env across an autoreset (its random generators are copied too)
    vec = MergeStreamVectorEnv(num_envs=3, demand=1200.0, horizon=120.0)
    obs, _ = vec.reset(seed=9)
    for _ in range(60):
        obs, *_ = vec.step(_FCFS.act(obs))
    copies = [pickle.loads(pickle.dumps(vec)), copy.deepcopy(vec)]
    for _ in range(200):
        a = _FCFS.act(obs)
        out = vec.step(a)
        for c in copies:
            _same_step(out, c.step(a))
        obs = out[0]


# -- the paper's env is unchanged ---------------------------------------------------------------

# sha256 of five seeded episodes (seeds 0-4) of gymnasium.make("uam/Merge-v0") flown by FCFS() of
# bed7178 (the default slot order), which FCFSBlockage() flies action for action on episodes
# without a blocked aircraft (FCFS itself now reads its decoded speeds on the grid, and flies
# other episodes; both digests printed from `git archive 3dc118b`, equal): every observation
# (rounded to 1e-5, the reset's included), reward (rounded to 1e-9; the rounding keeps the digest
# off the last bits of the platform's trigonometry), terminated and truncated. First printed from
# `git archive bed7178 uam baselines` (the commit before the stream work: its own uam first on
# PYTHONPATH, its baselines/rules.py loaded by path) and from this code: equal.
MERGE_V0_DIGEST = "f7d7a058ec3f8c5ee41ae0eb07c25f38968cda874d5082ecd1906e59ccfb4755"


def test_the_papers_merge_v0_is_unchanged():
    h = hashlib.sha256()
    env = gymnasium.make("uam/Merge-v0")
    pol = FCFSBlockage()
    steps = 0
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        h.update(np.round(obs.astype(np.float64), 5).tobytes())
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(pol.act_one(obs))
            h.update(np.round(obs.astype(np.float64), 5).tobytes())
            h.update(np.round(np.float64(r), 9).tobytes())
            h.update(bytes([term, trunc]))
            done = term or trunc
            steps += 1
    assert steps == 674
    assert h.hexdigest() == MERGE_V0_DIGEST
