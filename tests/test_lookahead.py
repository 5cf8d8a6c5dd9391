"""The look-ahead controller (uam_baselines.controllers.lookahead) and the core's model of a
sector started from what a controller sees (BatchSim.load_state)."""

import numpy as np
import pytest

from uam import _kernels as K
from uam.core import BatchSim
from uam.params import SectorParams, TrafficParams
from uam.scenario import sample_scenarios, traffic_preset
from uam.step import CommandMemory
from uam.vehicles import with_vehicles
from uam_baselines.controllers.lookahead import Lookahead
from uam_baselines.controllers.registry import CONTROLLERS, make_controller, make_rule
from uam_baselines.controllers.rules import FCFS, FCFSBlockage, TimeBased
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, scenarios_for


def _state_of(sim, rows):
    """What load_state takes, read from a running sim's rows."""
    return dict(
        active=sim.active[rows],
        angle=sim.route_angle[rows],
        progress=sim.progress[rows],
        speed=sim.speed[rows],
        cleared=sim.cleared[rows],
        v_low=sim.v_low[rows],
        v_high=sim.v_high[rows],
        accel=sim.dv_max[rows] / sim.sector.dt,
        sep_radius=sim.sep_radius[rows],
        blocked=sim.blocked[rows],
    )


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_model_started_from_the_state_flies_as_the_sector_does(backend):
    """Mixed types under accel: once every aircraft has entered, a model loaded from the state
    flies the same commands to the same positions, speeds, exits and losses of separation."""
    if backend == "numba" and not K.AVAILABLE:
        pytest.skip("numba is not installed")
    sector = SectorParams(accel=1.0)
    traffic = with_vehicles(TrafficParams(n_aircraft=5, inter_arrival_mean=5.0, n_routes_choices=(4, 5, 6)), "bluesky",
                            sector)  # fmt: skip
    sc = sample_scenarios(3, 64, traffic, sector)
    sc = [s.with_blocked(k % 5) if k % 3 == 0 else s for k, s in enumerate(sc)]  # some ignore commands
    real = BatchSim(sector, 5, 64, backend=backend)
    real.load(range(64), sc)
    rng = np.random.default_rng(0)
    while not np.all((real._n_arrived == 5) | real.terminated):
        real.step()
    rows = np.flatnonzero(~real.terminated)
    assert rows.size >= 10
    model = BatchSim(sector, 5, rows.size, backend=backend)
    model.load_state(np.arange(rows.size), **_state_of(real, rows))
    assert np.array_equal(model.pair_d, real.pair_d[rows])
    t0 = real.time[rows].copy()
    for _ in range(200):
        d = rng.choice([-1, 0, 1], p=[0.03, 0.94, 0.03], size=(64, 5))
        real.step(d)
        model.step(d[rows])
        for name in ("progress", "speed", "cleared", "x", "y"):
            assert np.array_equal(getattr(model, name), getattr(real, name)[rows]), name
        assert np.array_equal(model.status, real.status[rows])
        assert np.array_equal(model.terminated, real.terminated[rows])
        assert np.array_equal(model.collision, real.collision[rows])
    assert real.terminated[rows].all() and real.collision[rows].any() and np.isfinite(real.exited_at[rows]).any()
    assert np.allclose(model.exited_at, real.exited_at[rows] - t0[:, None], equal_nan=True)


def test_load_state_refuses_what_it_cannot_model():
    sim = BatchSim(SectorParams(), 4, 2)
    ok = dict(active=np.ones((2, 4), bool), angle=np.full((2, 4), 90.0), progress=np.zeros((2, 4)),
              speed=np.full((2, 4), 50.0))  # fmt: skip
    with pytest.raises(ValueError, match="active"):
        sim.load_state([0, 1], **{**ok, "active": np.ones((2, 3), bool)})
    with pytest.raises(ValueError, match="blocked"):
        sim.load_state([0, 1], **{**ok, "blocked": np.ones(4, bool)})
    with pytest.raises(ValueError, match="finite"):
        sim.load_state([0, 1], **{**ok, "speed": np.full((2, 4), np.nan)})
    with pytest.raises(ValueError, match="turn_bank"):
        BatchSim(SectorParams(turn_bank=25.0), 4, 2).load_state([0, 1], **ok)


def test_bad_portfolios_and_horizons_name_the_field():
    s = SectorParams(accel=1.0)
    tbs = TimeBased(s, observation="cleared+type")
    with pytest.raises(ValueError, match="Lookahead.policies"):
        Lookahead(s, policies=[])
    with pytest.raises(ValueError, match="Lookahead.policies.*remembers"):
        Lookahead(s, policies=[FCFSBlockage(s, observation="cleared+type")])
    with pytest.raises(ValueError, match="Lookahead.policies.*reads 'compliance'"):
        Lookahead(s, observation="cleared+type", policies=[tbs, FCFS(s, observation="compliance")])
    Lookahead(s, observation="cleared+type", policies=[tbs, FCFS(s), FCFS(s, observation="cleared")])
    # blocks of the look-ahead's, not its start: each controller is given its own
    Lookahead(s, policies=[tbs, FCFS(s, observation="compliance"), FCFS(s)])
    for h in (0.5, -1, float("nan"), "10"):
        with pytest.raises(ValueError, match="Lookahead.horizon"):
            Lookahead(s, policies=[tbs], horizon=h)
    with pytest.raises(ValueError, match="turn_bank"):
        Lookahead(SectorParams(accel=1.0, turn_bank=25.0), policies=[tbs])


def test_the_registry_makes_the_portfolio_for_the_sector_flown():
    s = SectorParams(accel=0.5)
    la = make_rule("tbs-lookahead", sector=s)
    names = dict(CONTROLLERS["tbs-lookahead"].options)["portfolio"]
    assert [p.name for p in la.policies] == [CONTROLLERS[n].display for n in names]
    assert all(p.sector is s and p.observation == "cleared+type" for p in la.policies)
    assert la.env_kwargs == {"observation": "cleared+compliance+type"}


def test_the_lookahead_wins_mixed_episodes_its_first_rule_loses():
    """Seed 7, bluesky preset, 1 m/s^2: two episodes that tbs-edf (the portfolio's first rule)
    loses (of its 15 losses in the first 300, docs/vehicles.md); the look-ahead flies them, and
    it flies an episode tbs-edf flies as fast or faster."""
    c = Condition(seed=7, episodes=300, accel=1.0, vehicles="bluesky")
    sc = [scenarios_for(c)[k] for k in (6, 27, 1)]
    la, edf = make_controller("tbs-lookahead", sector=c.sector), make_controller("tbs-edf", sector=c.sector)
    kw = {**c.env_kwargs, **la.env_kwargs}
    mine = evaluate(la, sc, env_kwargs=kw)
    theirs = evaluate(edf, sc, env_kwargs={**c.env_kwargs, **edf.env_kwargs})
    assert [r["success"] for r in theirs] == [False, False, True]
    assert all(r["success"] for r in mine)
    assert mine[2]["mean_crossing_time"] <= theirs[2]["mean_crossing_time"] + 1e-9
    assert la.counts["looked_ahead"] > 0 and la.chosen.sum() > 0


def test_the_shield_keeps_the_policy_and_wins_what_it_loses():
    """tbs-defer-dagger at 1 m/s^2 (seed 7): two episodes it loses alone, flown whole inside the
    shield, and one it wins, flown the same (the shield did not replace a command there)."""
    c = Condition(seed=7, episodes=1000, accel=1.0)
    sc = [scenarios_for(c)[k] for k in (222, 344, 0)]
    shield = make_controller("tbs-defer-dagger-shield", sector=c.sector)
    alone = make_controller("tbs-defer-dagger")
    assert shield.policies[0].name == alone.name and CONTROLLERS["tbs-defer-dagger-shield"].kind == "shielded policy"
    theirs = evaluate(alone, sc, env_kwargs={**alone.env_kwargs, **c.env_kwargs})
    assert [r["success"] for r in theirs] == [False, False, True]
    kw = {**alone.env_kwargs, **c.env_kwargs, **shield.env_kwargs}
    mine = evaluate(shield, sc[2:], env_kwargs=kw)
    assert shield.counts["all_rules_lose"] == 0
    assert mine[0]["success"] and mine[0]["crossing_times"] == theirs[2]["crossing_times"]
    mine = evaluate(shield, sc[:2], env_kwargs=kw)
    assert all(r["success"] for r in mine)
    assert 0 < shield.counts["saved_by_a_command"] == shield.counts["all_rules_lose"] == shield.decided[-1]
    assert shield.decided.sum() == shield.counts["decisions"]


def test_the_policy_in_the_rules_portfolio_decides_and_the_rules_win_what_it_loses():
    """tbs-defer-dagger-lookahead: the policy first in tbs-lookahead's portfolio. The two episodes
    the policy loses alone (seed 7, 1 m/s^2) are flown whole, and every decision is accounted
    for, the policy's the largest share."""
    c = Condition(seed=7, episodes=1000, accel=1.0)
    sc = [scenarios_for(c)[k] for k in (222, 344, 0)]
    hyb = make_controller("tbs-defer-dagger-lookahead", sector=c.sector)
    rules = dict(CONTROLLERS["tbs-lookahead"].options)["portfolio"]
    assert [p.name for p in hyb.policies] == [CONTROLLERS[n].display for n in ("tbs-defer-dagger", *rules)]
    kw = {**hyb.policies[0].env_kwargs, **c.env_kwargs, **hyb.env_kwargs}
    assert all(r["success"] for r in evaluate(hyb, sc, env_kwargs=kw))
    assert hyb.decided.sum() == hyb.counts["decisions"] > 0
    assert hyb.decided[0] == hyb.decided.max() and hyb.decided[1:-1].sum() > 0


@pytest.mark.parametrize("accel, episodes", [(1.0, (272, 283)), (None, (19, 69))])
def test_an_aircraft_seen_not_to_follow_is_flown_blocked_in_the_model(accel, episodes):
    """One blocked aircraft (seed 2023, uam-compare --blocked): episodes the look-ahead loses when
    its model assumes every aircraft follows ("cleared+type"), flown whole when it reads the
    compliance blocks and models the aircraft it has seen not follow as blocked."""
    c = Condition(seed=2023, episodes=1000, accel=accel, blocked="random")
    sc = [scenarios_for(c, k, k + 1)[0] for k in episodes]
    la = make_controller("tbs-lookahead", sector=c.sector)
    blind = Lookahead(c.sector, observation="cleared+type", policies=la.policies)
    assert not any(r["success"] for r in evaluate(blind, sc, env_kwargs={**c.env_kwargs, **blind.env_kwargs}))
    assert all(r["success"] for r in evaluate(la, sc, env_kwargs={**c.env_kwargs, **la.env_kwargs}))


def test_the_lookahead_keeps_the_papers_instant_traffic_whole():
    """The paper's instant sector: every episode of a seeded draw, as its first rule does."""
    la = make_controller("tbs-lookahead")
    sc = sample_scenarios(11, 6, traffic_preset("training"))
    assert all(r["success"] for r in evaluate(la, sc, env_kwargs=la.env_kwargs))


def test_stacked_time_based_variants_decide_as_each_alone():
    """TimeBased.stacked (the portfolio's TBS variants in one call) on states of mixed traffic
    under accel and of the paper's instant traffic: each episode's action is its variant's."""
    for accel, vehicles in ((1.0, "bluesky"), (None, None)):
        sector = SectorParams(accel=accel)
        traffic = traffic_preset("training")
        if vehicles:
            traffic = with_vehicles(traffic, vehicles, sector)
        sc = sample_scenarios(5, 48, traffic, sector)
        sim = BatchSim(sector, 10, 48)
        sim.load(range(48), sc)
        memory = CommandMemory(48, 10)
        la = make_rule("tbs-lookahead", sector=sector)
        tbs = [p for p in la.policies if type(p) is TimeBased]
        assert len(tbs) == 4
        rng = np.random.default_rng(2)
        seen = 0
        for step in range(120):
            sim.step(rng.choice([-1, 0, 1], p=[0.05, 0.9, 0.05], size=(48, 10)))
            if step % 10:
                continue
            obs = memory.observe(sim, "cleared+type")
            which = rng.integers(0, len(tbs), size=48)
            mixed = TimeBased.stacked(tbs, which).act(obs)
            alone = np.stack([p.act(obs) for p in tbs])
            assert np.array_equal(mixed, alone[which, np.arange(48)])
            seen += int((alone != alone[0]).any(axis=0).sum())
        assert seen > 0  # the variants disagree somewhere: the check can fail


def test_compare_refuses_a_look_ahead_over_fly_by_turns_in_one_line(tmp_path):
    from inprocess import run_main

    for name in ("tbs-lookahead", "tbs-defer-dagger-shield"):
        out = str(tmp_path / name)
        r = run_main("compare", "--controllers", name, "--turn-bank", "25", "--episodes", "2", "--out", out)
        assert r.returncode == 2 and "Traceback" not in r.stderr
        assert f"--controllers {name}: Lookahead.sector.turn_bank must be None" in r.stderr
        assert not (tmp_path / name).exists()
