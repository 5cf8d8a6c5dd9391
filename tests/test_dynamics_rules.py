"""The rules under acceleration limits: the collapse of the rules that read the actual speed, the
recovery of those that read the cleared speed, the time-based scheduler, and the commands' flags."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import uam
from uam_baselines.controllers.registry import CONTROLLERS, DEFAULT_COMPARISON, make_controller
from uam_baselines.controllers.rules import FCFS, TimeBased
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, run_conditions

SCENARIOS = uam.sample_scenarios(5, 300)  # not the comparison's seed (2023)


def fly(ctl, accel, scenarios=SCENARIOS):
    recs = evaluate(ctl, scenarios, env_kwargs={"accel": accel, **ctl.env_kwargs}, progress=False)
    success = np.mean([r["success"] for r in recs])
    crossing = np.mean([r["mean_crossing_time"] for r in recs if r["success"]])
    return success, crossing, np.mean([r["commands_per_aircraft"] for r in recs])


def test_at_1_m_s2_fcfs_on_the_actual_speed_collapses_and_the_cleared_speed_recovers_it():
    sector = uam.SectorParams(accel=1.0)
    s_actual, _, cmd_actual = fly(FCFS(sector), 1.0)
    s_cleared, _, cmd_cleared = fly(FCFS(sector, observation="cleared"), 1.0)
    assert s_actual < 0.6 and cmd_actual > 8  # it re-commands aircraft still accelerating
    assert s_cleared >= 0.97 and cmd_cleared < 6


def test_the_time_based_scheduler_holds_at_1_and_0_5_m_s2():
    s, crossing, _ = fly(TimeBased(uam.SectorParams(accel=1.0)), 1.0)
    assert s >= 0.99 and crossing <= 50.5  # the floor set by physics is 48.9 s
    s, _, _ = fly(TimeBased(uam.SectorParams(accel=0.5)), 0.5)
    assert s >= 0.98


def test_without_lag_the_time_based_scheduler_is_fcfs_s_schedule():
    s, crossing, _ = fly(TimeBased(), None)
    s_f, crossing_f, cmd_f = fly(FCFS(), None)
    assert s == 1.0 and s_f == 1.0 and abs(crossing - crossing_f) < 0.3
    assert cmd_f == pytest.approx(4.0, abs=0.15)  # the decoded speeds on the grid (was 4.27 a aircraft)


def test_registry_makes_the_rules_for_the_sector_flown():
    for name in ("tbs", "fcfs-cleared", "mvp-cleared"):
        assert CONTROLLERS[name].kind == "rule"
    assert "tbs" in DEFAULT_COMPARISON
    tbs = make_controller("tbs", sector=uam.SectorParams(accel=1.0))
    assert isinstance(tbs, TimeBased) and tbs.accel == 1.0 and tbs.env_kwargs == {"observation": "cleared+type"}
    assert make_controller("tbs").accel == np.inf
    stream = make_controller("tbs", env="uam/MergeStream-v0")
    assert stream.order == "merge"


def test_a_condition_flies_every_controller_at_its_accel():
    cond = Condition(seed=5, episodes=40, accel=1.0)
    (recs,) = run_conditions(["fcfs", "tbs"], [cond], workers=1, progress=False)
    by = {c: [r for r in recs if r["controller"] == c] for c in ("fcfs", "tbs")}
    assert np.mean([r["success"] for r in by["tbs"]]) > np.mean([r["success"] for r in by["fcfs"]])
    with pytest.raises(ValueError, match=r"SectorParams\.accel"):
        Condition(accel=0.0)


@pytest.mark.parametrize("bad", ["0", "-1", "fast", "nan"])
def test_compare_accel_bad_value_exits_2_naming_the_flag(bad):
    exe = Path(sys.executable).with_name("uam-compare")
    r = subprocess.run([str(exe), "--quick", "--accel", bad], capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("uam-compare: error: argument --accel: must be a number > 0")


def test_a_stop_at_success_is_confirmed_on_other_held_out_episodes(tmp_path):
    from uam_baselines.controllers.rules import NoAction
    from uam_baselines.learn.config import CONFIRM_SEED, EVAL_SEED
    from uam_baselines.learn.training import TrainEvalCallback

    assert CONFIRM_SEED not in (EVAL_SEED, 2023)
    confirm = uam.sample_scenarios(CONFIRM_SEED, 100)
    for ctl, ok in ((FCFS(), True), (NoAction(), False)):
        cb = TrainEvalCallback(lambda m, c=ctl: c, [], tmp_path, 1, 1, stop_at_success=0.99, confirm_scenarios=confirm)
        cb.model = None  # SB3 sets it when training starts; the rule needs none
        assert cb.confirmed() is ok
        assert len(cb.confirmations) == 1 and (cb.confirmations[0]["success_rate"] >= 0.99) is ok
    assert TrainEvalCallback(lambda m: NoAction(), [], tmp_path, 1, 1, stop_at_success=0.99).confirmed()


def test_the_capacity_sweep_flies_the_streams_at_the_accel_given():
    from uam_baselines.report.capacity import CapacityPoint, plan_points, run_point, stream_controller

    tasks, skipped = plan_points(["tbs"], [600.0], ["training"], [10], 1, 3, 300.0, accel=1.0)
    assert not skipped and {t["accel"] for t in tasks} == {1.0}
    assert stream_controller("tbs", 1.0).accel == 1.0 and stream_controller("tbs").accel == np.inf
    recs = run_point(CapacityPoint(**tasks[0]))
    instant = run_point(CapacityPoint(**{**tasks[0], "accel": None}))
    assert recs[0]["exited"] is not None and not np.array_equal(recs[0]["exited"], instant[0]["exited"], equal_nan=True)


def test_the_shipped_dynamics_policy_loads_from_its_card_and_flies_the_target_conditions():
    ctl = make_controller("tbs-dagger")
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    s, crossing, _ = fly(ctl, 1.0, uam.sample_scenarios(4242, 300))
    assert s >= 0.97 and crossing <= 50.5  # 99.3 % and 49.6 s on its card's 6000 episodes
    f2 = uam.sample_scenarios(4242, 200, uam.traffic_preset("figure2", inter_arrival_mean=10.0))
    s, _, _ = fly(ctl, 1.0, f2)
    assert s >= 0.75  # 84.9 % on 1000 (README)
    for accel in (None, 0.5):  # other dynamics than its card's: it flies them (less well)
        s, _, _ = fly(ctl, accel, SCENARIOS[:100])
        assert 0.3 <= s <= 1.0


def test_the_learned_controller_for_real_dynamics_loads_from_its_card_and_flies_the_target_conditions():
    ctl = make_controller("tbs-defer-dagger")
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    s, crossing, _ = fly(ctl, 1.0, uam.sample_scenarios(4242, 300))
    assert s >= 0.97 and crossing <= 50.0  # 99.18 % and 49.37 s on its card's 6000 episodes
    f2 = uam.sample_scenarios(4242, 200, uam.traffic_preset("figure2", inter_arrival_mean=10.0))
    s, _, _ = fly(ctl, 1.0, f2)
    assert s >= 0.95  # 99.1 % on 1000 (docs/dynamics.md); tbs-dagger 84.9 %
    f5 = uam.sample_scenarios(4242, 100, uam.traffic_preset("figure2", inter_arrival_mean=5.0))
    s, _, _ = fly(ctl, 1.0, f5)
    assert s >= 0.7  # 81.9 % on 1000; tbs-dagger 3.4 %


def test_the_network_taught_by_the_learned_look_ahead_loads_from_its_card_and_flies_the_target_conditions():
    """lookahead-dagger (tbs-defer-dagger taught on its own states by tbs-defer-dagger-lookahead) flies
    alone, without the planner, and loses fewer episodes than the policy it started from."""
    ctl, start = make_controller("lookahead-dagger"), make_controller("tbs-defer-dagger")
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    assert not hasattr(ctl, "policies")  # a network, not a look-ahead
    scen = uam.sample_scenarios(4242, 300)
    s, crossing, _ = fly(ctl, 1.0, scen)
    s0, crossing0, _ = fly(start, 1.0, scen)
    assert s >= 0.99 and crossing <= 49.6  # 99.92 % / 49.27 s on its card's 6000 (tbs-defer-dagger 99.18 % / 49.37 s)
    assert s >= s0 and crossing < crossing0
    f2 = uam.sample_scenarios(4242, 200, uam.traffic_preset("figure2", inter_arrival_mean=10.0))
    s, _, _ = fly(ctl, 1.0, f2)
    assert s >= 0.97


@pytest.mark.parametrize("k", [1, 2])
def test_the_other_seeds_of_the_network_taught_by_the_look_ahead_load_and_fly_alone(k):
    """lookahead-dagger-seed1/2 (seeds 1 and 2 of lookahead-dagger's recipe, each started from the same
    seed of tbs-defer-dagger) fly alone and lose fewer episodes than the policy each started from."""
    ctl, start = make_controller(f"lookahead-dagger-seed{k}"), make_controller(f"tbs-defer-dagger-seed{k}")
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    assert not hasattr(ctl, "policies")
    scen = uam.sample_scenarios(4242, 300)
    s, crossing, _ = fly(ctl, 1.0, scen)
    s0, _, _ = fly(start, 1.0, scen)
    assert s >= 0.99 and crossing <= 49.6  # 99.95 % / 49.28 s and 99.92 % / 49.26 s on their cards' 6000
    assert s >= s0


@pytest.mark.parametrize("name", ["tbs-defer-dagger-seed1", "tbs-defer-dagger-seed2"])
def test_the_other_seeds_of_the_learned_controller_load_and_fly_1_m_s2(name):
    ctl = make_controller(name)
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    s, crossing, _ = fly(ctl, 1.0, uam.sample_scenarios(4242, 300))
    assert s >= 0.96 and crossing <= 50.5  # 98.37 % / 49.85 s and 98.67 % / 49.48 s on their cards' 6000


@pytest.mark.parametrize("k, success", [(1, 0.9852), (2, 0.9707)])
def test_the_other_seeds_of_the_stream_counterpart_load_fly_and_sit_in_their_shields(k, success):
    """stream-tbs-defer-seed1/2 (seeds 1 and 2 of stream-tbs-defer's recipe) load from their cards,
    fly the paper's episodes at 1 m/s^2 and are the whole portfolio of their shields."""
    name = f"stream-tbs-defer-seed{k}"
    ctl = make_controller(name, env="uam/MergeStream-v0")
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    s, crossing, _ = fly(make_controller(name), 1.0, uam.sample_scenarios(4242, 300))
    assert s >= success - 0.03 and crossing <= 50.5  # their cards' 6000: 98.52 % / 49.31 s, 97.07 % / 49.26 s
    shield = make_controller(f"{name}-shield", env="uam/MergeStream-v0", sector=uam.SectorParams(accel=1.0))
    (inner,) = shield.policies
    assert inner.name == ctl.name and shield.observation == "cleared+compliance+type"


def test_the_stream_counterpart_loads_from_its_card_and_flies_continuous_operations_at_1_m_s2():
    """stream-tbs-defer (the DAgger of tbs-defer in the stream at 1 m/s^2) flies a
    stream at 700/h (20 minutes), tbs-defer's capacity, beside tbs-defer on the same stream."""
    from uam.metrics import stream_metrics
    from uam_baselines.report.capacity import CapacityPoint, run_point

    ctl = make_controller("stream-tbs-defer", env="uam/MergeStream-v0")
    assert ctl.env_kwargs["accel"] == 1.0 and ctl.env_kwargs["observation"] == "cleared"
    got = {}
    for name in ("stream-tbs-defer", "tbs-defer"):
        recs = run_point(CapacityPoint(name, "figure2", 10, 700.0, 11, 1, 1200.0, 1.0))
        got[name] = stream_metrics(recs, uam.SectorParams(accel=1.0))
    learned, rule = got["stream-tbs-defer"], got["tbs-defer"]
    assert learned["aircraft"] == rule["aircraft"] >= 200  # the same stream
    assert learned["losses"] == 0 == rule["losses"]  # 0 in 3 hours at 700/h on the card's sweep
    assert learned["mean_delay"] < 0 and abs(learned["mean_delay"] - rule["mean_delay"]) < 2.0


def _state(speed, cleared, accel):
    n = len(speed)
    one = np.ones((1, n))
    return {
        "active": np.ones((1, n), dtype=bool),
        "on_exit": np.zeros((1, n), dtype=bool),
        "distance": 1000.0 * one,
        "speed": np.asarray([speed], float),
        "cleared": np.asarray([cleared], float),
        "accel": accel * one,
    }


def test_a_deferred_command_waits_while_it_would_change_nothing_within_the_step():
    from uam_baselines.controllers.rules import _command

    # slot 0 still ramps from 40 to its cleared 60 m/s (20 s at 1 m/s^2): a speed-up to 70 would
    # change nothing for 19 s, while slot 1 flies its cleared 50 m/s and wants 60 now
    st, target = _state([40.0, 50.0], [60.0, 50.0], 1.0), np.array([[70.0, 60.0]])
    assert _command(st, target)[0] == 2  # without deferral: speed-ups in slot order, slot 0
    assert _command(st, target, defer_dt=1.0)[0] == 4  # slot 1's, which acts now
    # a slow-down of an aircraft ramping up acts now (it reverses the ramp), and goes first
    assert _command(st, np.array([[50.0, 60.0]]), defer_dt=1.0)[0] == 1
    # within one step of its cleared speed, the ramping aircraft's command acts now
    st = _state([59.5, 50.0], [60.0, 50.0], 1.0)
    assert _command(st, target, defer_dt=1.0)[0] == 2
    # only deferred commands left: the one that can wait least goes
    st = _state([40.0, 55.0], [60.0, 60.0], 1.0)
    assert _command(st, np.array([[70.0, 70.0]]), defer_dt=1.0)[0] == 4
    # under instant speed changes every command acts now: the order without deferral
    st = _state([60.0, 50.0], [60.0, 50.0], np.inf)
    assert _command(st, target, defer_dt=1.0)[0] == _command(st, target)[0] == 2


def test_tbs_defer_holds_the_figure2_sector_at_lambda_5_where_tbs_falls():
    sector = uam.SectorParams(accel=1.0)
    f5 = uam.sample_scenarios(5, 200, uam.traffic_preset("figure2", inter_arrival_mean=5.0))
    s_tbs, _, _ = fly(make_controller("tbs", sector=sector), 1.0, f5)
    s_def, crossing, _ = fly(make_controller("tbs-defer", sector=sector), 1.0, f5)
    assert s_tbs < 0.9 and s_def >= 0.98 and crossing <= 56.0
    s, crossing, _ = fly(make_controller("tbs-defer", sector=sector), 1.0)
    assert s >= 0.995 and crossing <= 50.0
    s, _, _ = fly(make_controller("tbs-defer", sector=uam.SectorParams(accel=0.5)), 0.5)
    assert s >= 0.99
    # under the paper's instant change nothing is deferred: TBS's decisions, less the in-trail gap
    assert make_controller("tbs-defer").defer and make_controller("tbs-defer").min_gap == 100.0
