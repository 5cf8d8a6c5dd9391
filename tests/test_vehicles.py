"""Mixed airspace: vehicle types with their own envelope, acceleration and size, pair-dependent
separation, presets whose numbers come from the shipped BlueSky measurement."""

import json
from dataclasses import replace
from importlib import resources

import gymnasium
import numpy as np
import pytest

import uam
from uam import _kernels as K
from uam.core import BatchSim
from uam.params import REFERENCE_SPAN, SectorParams, TrafficParams, VehicleType
from uam.scenario import Scenario, sample_scenarios, traffic_preset
from uam.vehicles import PAPER_VEHICLE, entry_gap, vehicle_preset, with_vehicles

HELI = VehicleType("heli", 30.0, 70.0, span=10.2, accel=3.5)
JET = VehicleType("jet", 70.0, 90.0, span=18.0, accel=2.0, entry_speed=80.0)


def test_paper_preset_flies_the_papers_traffic_exactly():
    """One type equal to the sector's own vehicle: the same scenarios (the type draw comes last)
    and the same flight, bit for bit, instant and under accel."""
    for accel in (None, 1.0):
        sector = SectorParams(accel=accel)
        plain = sample_scenarios(3, 40, TrafficParams(), sector)
        typed = sample_scenarios(3, 40, with_vehicles(TrafficParams(), "paper", sector), sector)
        assert all(a == replace(b, vehicles=None) for a, b in zip(plain, typed))
        rng = np.random.default_rng(0)
        sims = [BatchSim(sector, 10, 40, backend="numpy") for _ in range(2)]
        sims[0].load(range(40), plain)
        sims[1].load(range(40), typed)
        for _ in range(150):
            d = rng.integers(-1, 2, size=(40, 10))
            for s in sims:
                s.step(d)
        assert np.array_equal(sims[0].floats[: K.F_CLEARED + 1], sims[1].floats[: K.F_CLEARED + 1], equal_nan=True)
        assert np.array_equal(sims[0].status, sims[1].status)


@pytest.mark.skipif(not K.AVAILABLE, reason="numba is not installed")
def test_numpy_equals_numba_with_mixed_types():
    sector = SectorParams(accel=1.0)
    traffic = TrafficParams(vehicles=(PAPER_VEHICLE, HELI, JET), min_inter_arrival=8.0)
    sc = sample_scenarios(5, 64, traffic, sector)
    assert {t.name for s in sc for t in s.vehicles} == {"eVTOL", "heli", "jet"}
    sims = [BatchSim(sector, 10, 64, backend=b) for b in ("numpy", "numba")]
    for s in sims:
        s.load(range(64), sc)
    rng = np.random.default_rng(1)
    for _ in range(160):
        d = rng.integers(-1, 2, size=(64, 10))
        for s in sims:
            s.step(d)
        assert np.array_equal(sims[0].floats, sims[1].floats, equal_nan=True)
        assert np.array_equal(sims[0].status, sims[1].status)
        assert np.array_equal(sims[0].ends, sims[1].ends)


def test_hand_computed_type_dynamics():
    """A jet (70-90 m/s, 2 m/s^2) and a heli (30-70, 3.5 m/s^2): envelope stops, ramps, and a pair
    separation of the mean radius."""
    sector = SectorParams(accel=1.0)
    sc = Scenario.placed([165.0, 195.0], [1500.0, 1500.0], [80.0, 50.0], entry_angles=[165.0, 195.0])
    sc = replace(sc, vehicles=(JET, HELI))
    sim = BatchSim(sector, 2, 1, backend="numpy")
    sim.load([0], [sc])
    assert sim.sep_radius[0].tolist() == [75.0 * 18.0 / REFERENCE_SPAN, 75.0 * 10.2 / REFERENCE_SPAN]
    assert sim.pair_sep[0, 0] == pytest.approx(0.5 * (150.0 + 85.0))
    p0 = sim.progress[0].copy()
    sim.step(np.array([[-1, 1]]))  # jet 80 -> cleared 70; heli 50 -> 60
    assert sim.cleared[0].tolist() == [70.0, 60.0]
    assert sim.speed[0].tolist() == [78.0, 53.5]  # 2 and 3.5 m/s a step
    assert (sim.progress[0] - p0).tolist() == [79.0, 51.75]  # the mean of the step's speeds
    sim.step(np.array([[-1, 1]]))  # the jet stops at its 70, the heli at its 70
    assert sim.cleared[0].tolist() == [70.0, 70.0]
    sim.step(np.array([[-1, 1]]))
    assert sim.cleared[0].tolist() == [70.0, 70.0]  # commands at the limit change nothing
    masks = uam.step.action_masks(sim, sector)[0]
    assert masks.tolist() == [True, False, True, True, False]  # jet: slow no, up yes; heli: slow yes, up no


def test_masks_and_invalid_counts_follow_the_type_envelope():
    sector = SectorParams(accel=1.0)
    traffic = TrafficParams(vehicles=(HELI,), n_aircraft=3, entry_speed=70.0)
    env = uam.CentralizedMergeEnv(sector=sector, traffic=traffic, observation="cleared+type")
    obs, _ = env.reset(seed=0)
    assert obs.shape == (8 * 3,)
    while not env.sim.active[0]:
        obs, *_ = env.step(0)
    m = env.action_masks()
    assert not m[2] and m[1]  # aircraft 0, in the sector at its 70 m/s top, cannot speed up
    _, _, _, _, info = env.step(2)
    assert not info["valid_action"]
    # the type blocks (N values each after the paper's 3N and the cleared speed): v_low, v_high on
    # the speed scale, the ramp of 3.5 m/s^2, the separation radius of a 10.2 m span
    o = obs[9:].reshape(5, 3)
    assert o[1, 0] == np.float32(-1.0)
    assert o[2, 0] == np.float32(70.0 * 2 / 60 - (2 * 30 / 60 + 1))
    t = 10.0 / 3.5
    assert o[3, 0] == np.float32(t / (t + 10.0))
    r = 75.0 * 10.2 / 9.0
    assert o[4, 0] == np.float32((r - 75.0) / (r + 75.0))


def test_make_vec_equals_sync_vector_env_with_types():
    kw = dict(accel=1.0, vehicles=(PAPER_VEHICLE, HELI, JET), min_inter_arrival=8.0, observation="cleared+type")
    a = gymnasium.make_vec("uam/Merge-v0", num_envs=4, vectorization_mode="vector_entry_point", sampler="per-env", **kw)
    b = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make("uam/Merge-v0", **kw) for _ in range(4)])
    oa, _ = a.reset(seed=11)
    ob, _ = b.reset(seed=11)
    np.testing.assert_array_equal(oa, ob)
    rng = np.random.default_rng(2)
    for _ in range(120):
        act = rng.integers(0, 21, size=4)
        ra = a.step(act)
        rb = b.step(act)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)


def test_stream_flies_types():
    sector = SectorParams(accel=1.0)
    traffic = with_vehicles(TrafficParams(), "bluesky", sector)
    env = gymnasium.make("uam/MergeStream-v0", sector=sector, traffic=traffic,
                         stream=uam.StreamParams(horizon=300.0), observation="cleared+type")  # fmt: skip
    obs, _ = env.reset(seed=4)
    sim = env.unwrapped.sim
    seen = set()
    done = False
    while not done:
        obs, _, term, trunc, _ = env.step(0)
        done = term or trunc
        seen |= {float(v) for v in sim.v_high[0][sim.active[0]]}
        assert np.all(sim.speed[0][sim.active[0]] <= sim.v_high[0][sim.active[0]] + 1e-9)
    assert {90.0, 71.95} <= seen


def test_bluesky_preset_numbers_come_from_the_shipped_measurement():
    data = json.loads(resources.files("uam").joinpath("data/vehicle_types.json").read_text())
    types, shares = vehicle_preset("bluesky")
    by = {t.name: t for t in types}
    ec, c5 = data["types"]["EC35"], data["types"]["C550"]
    assert by["EC35"].v_max == pytest.approx(ec["v_max"]) and by["EC35"].v_min == 30.0
    assert by["EC35"].accel == min(ec["accel"], ec["decel"])
    assert by["C550"].v_min == pytest.approx(c5["v_min"]) and by["C550"].v_max == 90.0
    assert by["C550"].accel == min(c5["accel"], c5["decel"]) and by["C550"].span == c5["span"]
    assert by["C550"].entry_speed == 80.0
    assert "cited" in by["EC35"].source and "BlueSky" in by["C550"].source
    assert sum(shares) == pytest.approx(1.0)


def test_entry_gap_is_what_a_pair_needs():
    sector = SectorParams(accel=1.0)
    assert entry_gap((PAPER_VEHICLE,), TrafficParams(), sector) == 0.0  # nobody enters faster
    g = entry_gap((PAPER_VEHICLE, JET), TrafficParams(), sector)
    # jet at 80 behind an eVTOL at 50: closes while slowing at 2 and the eVTOL speeds up at 1
    assert 4.0 < g < 8.0
    t = with_vehicles(TrafficParams(), "bluesky", sector)
    assert t.min_inter_arrival == np.ceil(entry_gap(t.vehicles, t, sector))


def test_bad_vehicle_values_name_the_field():
    with pytest.raises(ValueError, match=r"VehicleType\('x'\).v_max"):
        VehicleType("x", 50.0, 40.0)
    with pytest.raises(ValueError, match=r"VehicleType\('x'\).accel"):
        VehicleType("x", 30.0, 90.0, accel=0.0)
    with pytest.raises(ValueError, match=r"VehicleType\('x'\).span"):
        VehicleType("x", 30.0, 90.0, span=-1.0)
    with pytest.raises(ValueError, match="TrafficParams.vehicles"):
        TrafficParams(vehicles=("eVTOL",))
    with pytest.raises(ValueError, match="TrafficParams.vehicle_shares"):
        TrafficParams(vehicles=(HELI, JET), vehicle_shares=(0.5, 0.6))
    with pytest.raises(ValueError, match="vehicles must be one of"):
        vehicle_preset("zeppelin")
    # a type whose envelope does not contain the entry speed
    with pytest.raises(ValueError, match=r"TrafficParams.entry_speed must be in the envelope of vehicle type 'jet'"):
        uam.CentralizedMergeEnv(traffic=TrafficParams(vehicles=(replace(JET, entry_speed=None),)))
    with pytest.raises(ValueError, match=r"vehicles\[0\] \(heli\).v_min/v_max"):
        uam.CentralizedMergeEnv(traffic=TrafficParams(vehicles=(replace(HELI, v_max=120.0),)))
    with pytest.raises(ValueError, match="TrafficParams.min_inter_arrival"):
        uam.CentralizedMergeEnv(traffic=TrafficParams(vehicles=(replace(HELI, span=60.0),))).reset(seed=0)


def test_rules_plan_with_the_type_blocks():
    """TBS reads each slot's type from "cleared+type": better than when it is told nothing."""
    from uam_baselines.controllers.registry import make_controller
    from uam_baselines.evaluation.evaluate import evaluate

    sector = SectorParams(accel=1.0)
    traffic = with_vehicles(traffic_preset("training"), "bluesky", sector)
    sc = sample_scenarios(7, 60, traffic, sector)
    tbs = make_controller("tbs", sector=sector)
    rec = evaluate(tbs, sc, env_kwargs={**tbs.env_kwargs, "sector": sector, "traffic": traffic})
    none = evaluate(make_controller("none"), sc, env_kwargs={"sector": sector, "traffic": traffic})
    assert sum(r["success"] for r in rec) > sum(r["success"] for r in none) + 10


def test_compare_flies_the_vehicle_preset(tmp_path):
    import subprocess
    import sys

    bad = subprocess.run([sys.executable, "-m", "uam_scripts.compare", "--vehicles", "zeppelin"],
                         capture_output=True, text=True)  # fmt: skip
    assert bad.returncode == 2 and "--vehicles" in bad.stderr and "bluesky" in bad.stderr
    r = subprocess.run(
        [sys.executable, "-m", "uam_scripts.compare", "--controllers", "none", "tbs", "--accel", "1",
         "--vehicles", "bluesky", "--episodes", "40", "--workers", "1", "--out", str(tmp_path)],
        capture_output=True, text=True,
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert "vehicles bluesky" in json.dumps(summary)


def test_tbs_edf_holds_the_mixed_airspace_better_than_first_come_first_served():
    """Earliest deadline first (a C550 that cannot slow is not queued behind a slow eVTOL) on the
    bluesky preset at 1 m/s^2; on the paper's instant traffic it still flies every episode."""
    from uam_baselines.controllers.registry import make_controller
    from uam_baselines.evaluation.evaluate import evaluate

    sector = SectorParams(accel=1.0)
    traffic = with_vehicles(traffic_preset("training"), "bluesky", sector)
    sc = sample_scenarios(11, 80, traffic, sector)
    out = {}
    for name in ("tbs", "tbs-edf"):
        ctl = make_controller(name, sector=sector)
        out[name] = sum(r["success"] for r in evaluate(ctl, sc, env_kwargs={**ctl.env_kwargs, "sector": sector}))
    assert out["tbs-edf"] >= 0.85 * len(sc) and out["tbs-edf"] > out["tbs"] + 10
    # the paper's instant sector and traffic: every episode (under accel, on one vehicle type, TBS's
    # first-come order is the better one: docs/vehicles.md)
    edf = make_controller("tbs-edf")
    single = evaluate(edf, sample_scenarios(11, 60, TrafficParams()), env_kwargs=edf.env_kwargs)
    assert all(r["success"] for r in single)


def test_trainers_take_the_vehicle_preset():
    from uam_baselines.learn.imitation import ImitationConfig
    from uam_baselines.learn.ppo_centralized import CentralizedConfig

    for cls in (CentralizedConfig, ImitationConfig):
        cfg = cls(vehicles="bluesky", accel=1.0)
        assert [t.name for t in cfg.traffic.vehicles] == ["eVTOL", "EC35", "C550"]
        assert cfg.traffic.min_inter_arrival == 7.0  # uam.vehicles.entry_gap at 1 m/s^2
        with pytest.raises(ValueError, match="vehicles"):
            cls(vehicles="zeppelin")


def test_a_replay_names_each_aircrafts_vehicle_type(tmp_path):
    from uam_baselines.controllers.registry import make_controller
    from uam_baselines.report.replay import episode_env, record, write_html

    sector = SectorParams(accel=1.0)
    traffic = with_vehicles(TrafficParams(), "bluesky", sector)
    sc = sample_scenarios(2023, 1, traffic, sector)[0]
    ctl = make_controller("tbs-edf", sector=sector)
    env = episode_env(ctl, traffic, accel=1.0)
    replay, _ = record(ctl, env, sc, name="tbs-edf")
    assert replay["types"] == {str(k + 1): t.name for k, t in enumerate(sc.vehicles)}
    assert all("c" in f for f in replay["frames"])  # the cleared speeds, which take time to reach
    page = write_html(replay, tmp_path / "mix.html").read_text()
    assert '"types":{"1":' in page
