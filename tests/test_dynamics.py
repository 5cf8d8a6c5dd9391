"""Acceleration limits in the core (SectorParams.accel): hand-computed ramps, the cleared speed
in the masks and the observation, compliance under lag, numpy == numba, make_vec == SyncVectorEnv."""

import gymnasium
import numpy as np
import pytest

import uam
from uam import _kernels as K
from uam.core import BatchSim
from uam.step import observation_size

# two aircraft far apart: aircraft 0 at the entry of route 165 at 50 m/s, aircraft 1 at t = 30 s
SC = uam.Scenario(
    entry_angles=(165.0, 195.0), routes=(165.0, 195.0), arrival_times=(0.0, 30.0), entry_speeds=(50.0, 50.0)
)
UP0, DOWN0 = 2, 1  # speed up / slow aircraft 0


def env(accel, **kw):
    e = uam.CentralizedMergeEnv(n_aircraft=2, accel=accel, **kw)
    e.reset(options={"scenario": SC})
    return e


def test_a_command_ramps_the_speed_at_accel_and_the_distance_is_the_mean_speeds():
    e = env(1.0)
    sim = e.sim
    assert sim.speed[0] == 50.0 and sim.cleared[0] == 50.0
    e.step(UP0)
    # cleared 60 at once; the speed 51 after the first second; flown (50 + 51) / 2
    assert sim.cleared[0] == 60.0 and sim.speed[0] == 51.0 and sim.progress[0] == 50.5
    for _ in range(9):
        e.step(0)
    assert sim.speed[0] == 60.0
    assert sim.progress[0] == pytest.approx(sum(49.5 + k for k in range(1, 11)))  # 550 m in 10 s
    e.step(0)
    assert sim.speed[0] == 60.0 and sim.progress[0] == pytest.approx(610.0)


def test_a_command_during_a_ramp_moves_the_cleared_speed_from_the_cleared_speed():
    e = env(2.0)
    sim = e.sim
    e.step(UP0)  # cleared 60, speed 52
    e.step(UP0)  # cleared 70 (from the cleared 60, not from the speed 52), speed 54
    assert (sim.cleared[0], sim.speed[0]) == (70.0, 54.0)
    e.step(DOWN0)  # cleared 60: the speed still rises toward it (56)
    e.step(DOWN0)  # cleared 50: now the speed turns around, by at most 2 m/s a step
    assert (sim.cleared[0], sim.speed[0]) == (50.0, 54.0)
    e.step(0)
    e.step(0)
    assert sim.speed[0] == 50.0  # 54 -> 52 -> 50, then it holds
    e.step(0)
    assert sim.speed[0] == 50.0


def test_masks_and_valid_commands_read_the_cleared_speed():
    e = env(0.5)
    for _ in range(4):
        e.step(UP0)  # cleared 90, speed only 52
    assert e.sim.cleared[0] == 90.0 and e.sim.speed[0] == 52.0
    m = e.action_masks()
    assert not m[UP0] and m[DOWN0]
    _, _, _, _, info = e.step(UP0)
    assert info["valid_action"] is False and e.n_invalid == 1


def test_instant_is_the_paper_and_the_cleared_speed_follows_the_speed():
    e = env(None)
    e.step(UP0)
    assert e.sim.speed[0] == 60.0 and e.sim.cleared[0] == 60.0 and e.sim.progress[0] == 60.0


def test_cleared_observation_carries_the_cleared_speed_beside_the_speed():
    e = uam.CentralizedMergeEnv(n_aircraft=2, accel=1.0, observation="cleared")
    assert e.observation_space.shape == (8,) == (observation_size("cleared", 2),)
    obs, _ = e.reset(options={"scenario": SC})
    obs, *_ = e.step(UP0)
    speed, cleared = (51 - 30) / 60 * 2 - 1, (60 - 30) / 60 * 2 - 1
    assert obs[1] == pytest.approx(speed, abs=1e-6) and obs[6] == pytest.approx(cleared, abs=1e-6)
    assert obs[7] == 0.0  # aircraft 1 not in the sector yet
    paper = uam.CentralizedMergeEnv(n_aircraft=2, accel=1.0)
    p, _ = paper.reset(options={"scenario": SC})
    assert np.array_equal(paper.step(UP0)[0], obs[:6])


def test_compliance_under_lag_an_accelerating_aircraft_follows_a_blocked_one_does_not():
    sc = uam.Scenario(
        entry_angles=SC.entry_angles, routes=SC.routes, arrival_times=(0.0, 0.0), entry_speeds=(50.0, 50.0),
        blocked=(False, True),
    )  # fmt: skip
    e = uam.CentralizedMergeEnv(n_aircraft=2, accel=1.0, observation="cleared+compliance")
    assert e.observation_space.shape == (12,)
    e.reset(options={"scenario": sc})
    obs, *_ = e.step(UP0)  # the speed moves 1 m/s toward 60: followed
    assert obs[8] == 1 and obs[10] == 1
    obs, *_ = e.step(UP0)  # still ramping (51 -> 52, cleared 70): followed again
    assert obs[8] == 1 and obs[10] == 1
    obs, *_ = e.step(2 * 1 + 2)  # the blocked aircraft ignores it
    assert obs[9] == 1 and obs[11] == -1
    obs, *_ = e.step(DOWN0)  # cleared 60 while the speed (53) is below it: it still rises, toward 60
    assert e.sim.speed[0] == 54.0 and obs[8] == -1 and obs[10] == 1  # toward what was cleared: it follows
    obs, *_ = e.step(2 * 1 + 1)  # the blocked aircraft ignores this one too
    assert obs[9] == -1 and obs[11] == -1
    for _ in range(6):  # 55 ... 60: at the cleared speed
        obs, *_ = e.step(0)
    assert e.sim.speed[0] == 60.0 and e.sim.cleared[0] == 60.0
    obs, *_ = e.step(DOWN0)  # cleared 50: the speed falls toward it
    assert e.sim.speed[0] == 59.0 and obs[8] == -1 and obs[10] == 1


@pytest.mark.skipif(not K.AVAILABLE, reason="numba not installed")
@pytest.mark.parametrize("accel", [0.5, 1.0, 2.0])
def test_numpy_equals_numba_under_acceleration(accel):
    sector = uam.SectorParams(accel=accel)
    scs = uam.sample_scenarios(5, 24, uam.traffic_preset("randomized"), sector)
    sims = [BatchSim(sector, 10, 24, backend=b) for b in ("numpy", "numba")]
    for s in sims:
        s.load(np.arange(24), scs)
    rng = np.random.default_rng(0)
    for _ in range(150):
        d = rng.integers(-1, 2, size=(24, 10)) * (rng.random((24, 10)) < 0.1)
        for s in sims:
            s.step(d.astype(np.int64))
        a, b = sims
        assert np.array_equal(a.floats, b.floats, equal_nan=True)
        assert np.array_equal(a.flags, b.flags) and np.array_equal(a.ends, b.ends)


def test_make_vec_equals_sync_vector_env_under_acceleration():
    kw = dict(accel=1.0, observation="cleared+compliance")
    vec = gymnasium.make_vec("uam/Merge-v0", num_envs=4, sampler="per-env", **kw)
    sync = gymnasium.make_vec("uam/Merge-v0", num_envs=4, vectorization_mode="sync", **kw)
    o1, _ = vec.reset(seed=3)
    o2, _ = sync.reset(seed=3)
    assert np.array_equal(o1, o2)
    rng = np.random.default_rng(1)
    for _ in range(400):
        a = rng.integers(0, 21, size=4) * (rng.random(4) < 0.3)
        r1 = vec.step(a)
        r2 = sync.step(a)
        for x, y in zip(r1[:4], r2[:4]):
            assert np.array_equal(x, y)


def test_the_stream_and_the_parallel_env_fly_it_too():
    st = gymnasium.make("uam/MergeStream-v0", accel=1.0, horizon=300, demand=600)
    st.reset(seed=0)
    sim = st.unwrapped.sim
    while not sim.active[0, 0]:
        st.step(0)
    v = sim.speed[0, 0]
    st.step(2)  # speed up slot 0
    assert sim.cleared[0, 0] == v + 10 and sim.speed[0, 0] == v + 1
    for mode in ({}, {"stream": True, "horizon": 300}):
        par = uam.MergeParallelEnv(sector=uam.SectorParams(accel=1.0), **mode)
        par.reset(seed=0)
        seen = []
        while par.agents:
            obs, *_ = par.step({a: 2 for a in par.agents})
            speed, active = (np.reshape(x, (-1, par.sim.n))[0] for x in (par.sim.speed, par.sim.active))
            seen.append(speed[active].copy())
        speeds = np.concatenate(seen)
        assert np.any(speeds % 10 != 0) and speeds.max() == 90.0  # ramps of 1 m/s up to the envelope


@pytest.mark.parametrize("bad", [0, 0.0, -1.0, True, float("inf"), float("nan"), "fast"])
def test_bad_accel_is_refused_naming_the_field(bad):
    with pytest.raises(ValueError, match=r"^SectorParams\.accel must be None"):
        uam.SectorParams(accel=bad)
    with pytest.raises(ValueError, match=r"SectorParams\.accel"):
        gymnasium.make("uam/Merge-v0", accel=bad)


def test_the_parallel_env_takes_the_sector_fields_as_keywords():
    env = uam.MergeParallelEnv(accel=1.0, k_intruders=2)
    assert env.sector.accel == 1.0
    assert uam.MergeParallelEnv(stream=True, accel=2.0, demand=300).sector.accel == 2.0
    with pytest.raises(ValueError, match=r"^SectorParams\.accel"):
        uam.MergeParallelEnv(accel=0)
    with pytest.raises(TypeError, match="unexpected keyword argument 'acel'"):
        uam.MergeParallelEnv(acel=1.0)
