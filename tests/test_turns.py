"""Fly-by turns at the merge (``SectorParams.turn_bank``): BlueSky's bank-limited turn in the core.

Hand-computed geometry on single aircraft, the compiled kernel against the same source run as
Python, the paper's path untouched, the rules' outcomes it changes, and bad values refused.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from uam.core import BatchSim, G
from uam.params import SectorParams, StreamParams, TrafficParams
from uam.scenario import Scenario, sample_scenario
from uam.stream import StreamSim

ANGLES = SectorParams().entry_angles


def one(route: float, speed: float, **sector) -> Scenario:
    return Scenario(entry_angles=ANGLES, routes=(route,), arrival_times=(0.0,), entry_speeds=(speed,))


def fly(sc: Scenario, sector: SectorParams, commands=None):
    """Positions (x, y), speeds and progress of aircraft 0 after each step, until it leaves."""
    sim = BatchSim(sector, sc.n_aircraft, 1)
    sim.load([0], [sc])
    out = []
    t = 0
    while not sim.terminated[0]:
        d = None
        if commands is not None and t in commands:
            d = np.array([[commands[t]]], dtype=np.int64)
        sim.step(d)
        t += 1
        out.append((sim.x[0, 0], sim.y[0, 0], sim.speed[0, 0], sim.progress[0, 0], bool(sim.active[0, 0])))
    return np.array(out), sim


def test_the_paper_has_no_turn_model():
    s = SectorParams()
    assert s.turn_bank is None
    sim = BatchSim(s, 3, 2)
    assert sim.turn_state.shape == (3, 1, 1)  # nothing allocated for the paper


def test_a_straight_route_flies_as_without_turns():
    """Route 180 meets the exit route head on: no turn, the paper's 72 s at 50 m/s (to 1e-9 m)."""
    flown, sim = fly(one(180.0, 50.0), SectorParams(turn_bank=25.0))
    assert sim.success[0]
    assert sim.crossing_times[0, 0] == pytest.approx(72.0)
    assert np.abs(flown[:, 1]).max() < 1e-9  # never off the line
    ref, _ = fly(one(180.0, 50.0), SectorParams())
    live = flown[:, 4] > 0
    assert np.allclose(flown[live, 3], ref[live, 3], atol=1e-9)


@pytest.mark.parametrize("speed", [40.0, 50.0, 70.0])
def test_a_90_degree_turn_at_constant_speed_is_the_tangent_arc(speed):
    """Route 90 at constant speed, 25 degrees of bank: the turn starts r = v^2 / (g tan 25) before
    the merge (the turn distance of a 90-degree turn is r), passes r (sqrt 2 - 1) from the merge
    point and shortens the path by (2 - pi / 2) r; the steer for the exit point (BlueSky's) adds
    a few metres."""
    sector = SectorParams(turn_bank=25.0)
    r = speed**2 / (G * math.tan(math.radians(25.0)))
    flown, sim = fly(one(90.0, speed), sector)
    assert sim.success[0]
    xy = flown[:, :2]
    # on the entry route until the turn distance (straight down the y axis), then turning
    before = xy[:, 1] > r + speed  # at least a step before the turn starts
    assert np.abs(xy[before, 0]).max() < 1e-9
    assert np.hypot(xy[:, 0], xy[:, 1]).min() == pytest.approx(r * (math.sqrt(2) - 1), rel=0.02, abs=2.0)
    path = 2 * sector.route_length - (2 - math.pi / 2) * r
    assert sim.crossing_times[0, 0] == pytest.approx(path / speed, abs=1.0)
    # it never turns through more than the bank allows: heading change a second <= g tan(bank) / v
    d = np.diff(xy, axis=0)
    hd = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert np.abs(np.diff(hd)).max() <= G * math.tan(math.radians(25.0)) / speed * 1.01
    # and it ends on the exit route's line, heading east
    assert abs(xy[-1, 1]) < 1.0 and d[-1, 0] > 0.99 * speed


def test_a_speed_change_after_sizing_swings_the_turn_wide():
    """The turn is sized at the entry speed (BlueSky's rule): an aircraft sped up from 50 to 90 m/s
    starts its turn where 50 m/s would and swings wide of the exit route, further than at 50 m/s."""
    sector = SectorParams(turn_bank=25.0, accel=1.0)
    slow, _ = fly(one(90.0, 50.0), sector)
    fast, _ = fly(one(90.0, 50.0), sector, commands={0: 1, 1: 1, 2: 1, 3: 1})
    assert fast[:, 2].max() == pytest.approx(90.0)
    assert fast[:, 1].min() < slow[:, 1].min() - 100.0  # past the exit line, toward -y


def test_speed_ramps_as_without_turns():
    """The speed under accel moves as the core's ramp does: 1 m/s a second to the cleared speed."""
    sector = SectorParams(turn_bank=25.0, accel=1.0)
    flown, _ = fly(one(90.0, 50.0), sector, commands={0: 1})
    assert np.allclose(flown[:10, 2], 51.0 + np.arange(10), atol=1e-9)
    assert np.allclose(flown[10:, 2], 60.0)
    # the distance flown while straight: the mean speed of each second (exact for a ramp)
    assert flown[0, 3] == pytest.approx(50.5, abs=1e-9)


def test_progress_is_the_position_projected_onto_the_routes():
    sector = SectorParams(turn_bank=25.0)
    sc = sample_scenario(np.random.default_rng([2023, 3]), TrafficParams())
    sim = BatchSim(sector, sc.n_aircraft, 1)
    sim.load([0], [sc])
    L = sector.route_length
    while not sim.terminated[0]:
        sim.step()
        a = sim.active[0]
        x, y, ux, uy = sim.x[0][a], sim.y[0][a], sim.ux[0][a], sim.uy[0][a]
        along = x * ux + y * uy
        assert np.allclose(sim.progress[0][a], np.where(along > x, L - along, L + x))
        assert np.allclose(sim.before_merge[0][a], L - sim.progress[0][a])


_TWIN = textwrap.dedent(
    """
    import hashlib, sys
    import numpy as np
    from uam.core import BatchSim
    from uam.params import SectorParams, TrafficParams
    from uam.scenario import sample_scenario
    from uam.vehicles import with_vehicles
    s = SectorParams(turn_bank=25.0, accel=1.0)
    traffic = with_vehicles(TrafficParams(), "bluesky", s)
    scs = [sample_scenario(np.random.default_rng([7, k]), traffic) for k in range(6)]
    sim = BatchSim(s, scs[0].n_aircraft, len(scs))
    sim.load(range(len(scs)), scs)
    rng = np.random.default_rng(0)
    h = hashlib.md5()
    while not sim.terminated.all():
        sim.step(rng.integers(-1, 2, size=(len(scs), sim.n)))
        for a in (sim.floats, sim.turn_state, sim.turned, sim.status, sim.pair_d):
            h.update(np.ascontiguousarray(a).tobytes())
    print(h.hexdigest(), sim.success.sum(), sim.collision.sum())
    """
)


def test_the_compiled_turn_is_the_python_turn_bit_for_bit():
    """One implementation (uam._kernels._fly): compiled by numba, and run as Python without it
    (``UAM_NUMBA=0``), give the same states to the bit, with accel, mixed types and random commands."""
    pytest.importorskip("numba")
    runs = []
    for flag in ("1", "0"):
        env = dict(os.environ, UAM_NUMBA=flag)
        out = subprocess.run([sys.executable, "-c", _TWIN], env=env, capture_output=True, text=True, check=True)
        runs.append(out.stdout.split())
    assert runs[0] == runs[1]


def test_the_rules_outcomes_the_turn_changes():
    """Episodes of seed 2023 at 1 m/s^2 that tbs-defer loses in BlueSky (tests/test_bluesky_sim.py):
    it flies them all in the paper's core and loses most with the core's fly-by turns, where
    tbs-spaced's 4 s headway (chosen in BlueSky) flies them all."""
    from uam_baselines.controllers.registry import make_controller
    from uam_baselines.evaluation.evaluate import evaluate

    scen = [sample_scenario(np.random.default_rng([2023, k]), TrafficParams()) for k in (81, 93, 101, 126, 136)]

    def won(name, **kw):
        sector = SectorParams(accel=1.0, **kw)
        return [r["success"] for r in evaluate(make_controller(name, sector=sector), scen, {"sector": sector})]

    assert all(won("tbs-defer"))
    assert sum(not w for w in won("tbs-defer", turn_bank=25.0)) >= 3
    assert all(won("tbs-spaced", turn_bank=25.0))


def test_the_envs_fly_the_turn():
    """The single env takes the field as a keyword, like every SectorParams field."""
    import gymnasium as gym

    import uam  # noqa: F401

    env = gym.make("uam/Merge-v0", turn_bank=25.0)
    env.reset(seed=3)
    assert env.unwrapped.sector.turn_bank == 25.0
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(0)
        done = term or trunc


@pytest.mark.parametrize(
    "kw,field",
    [
        ({"turn_bank": 0}, "turn_bank"),
        ({"turn_bank": 90}, "turn_bank"),
        ({"turn_bank": -10}, "turn_bank"),
        ({"turn_bank": "steep"}, "turn_bank"),
        ({"turn_bank": float("nan")}, "turn_bank"),
        ({"turn_bank": 25, "turn_dt": 0.03}, "turn_dt"),
        ({"turn_bank": 25, "turn_dt": 0}, "turn_dt"),
    ],
)
def test_bad_turn_values_are_refused_naming_the_field(kw, field):
    with pytest.raises(ValueError, match=f"SectorParams.{field}"):
        SectorParams(**kw)


def test_continuous_operations_refuse_the_turn():
    with pytest.raises(ValueError, match="SectorParams.turn_bank"):
        StreamSim(SectorParams(turn_bank=25.0), StreamParams())


def test_the_flag_is_checked_and_reaches_the_condition():
    from uam_baselines.evaluation.runner import Condition

    assert Condition(turn_bank=25.0).sector.turn_bank == 25.0
    assert Condition(turn_bank=25.0).env_kwargs == {"accel": None, "turn_bank": 25.0}
    assert Condition().env_kwargs == {"accel": None}
    with pytest.raises(ValueError, match="SectorParams.turn_bank"):
        Condition(turn_bank=95.0)
    for bad in ("0", "90", "x"):
        out = subprocess.run(
            [sys.executable, "-m", "uam_scripts.compare", "--turn-bank", bad], capture_output=True, text=True
        )
        assert out.returncode == 2
        assert "--turn-bank" in out.stderr and "(0, 90)" in out.stderr
        assert "Traceback" not in out.stderr


def test_a_policy_trained_with_the_turn_flies_compare_and_is_refused_by_capacity(tmp_path):
    """A user's run trained with ``--env-kwargs '{"turn_bank": 25}'``: uam-compare flies it with
    the turn; uam-capacity (continuous operations, which do not fly the turn) exits 2 naming
    --policy before any stream is flown, not with a worker's traceback."""
    from inprocess import run_main

    run = tmp_path / "run"
    r = run_main("train_centralized", "--out", str(run), "--env-kwargs", '{"turn_bank": 25}', "--steps", "512",
                 "--n-steps", "256", "--batch-size", "256", "--eval-freq", "512", "--eval-episodes", "2",
                 "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    policy = str(run / "final_model.zip")
    r = run_main("compare", "--policy", policy, "--controllers", "fcfs", "--episodes", "4", "--workers", "1",
                 "--turn-bank", "25", "--out", str(tmp_path / "c"), "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    r = run_main("capacity", "--controllers", "fcfs", "--policy", policy, "--demands", "300", "--hours", "1",
                 "--slots", "10", "--out", str(tmp_path / "cap"), "--no-progress")  # fmt: skip
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--policy" in lines[0] and "turn_bank" in lines[0], r.stderr
    assert not (tmp_path / "cap").exists()


def test_a_replay_command_carries_the_dynamics_flags():
    """uam-compare's replay command line (condition_flags) names --accel, --vehicles and --turn-bank,
    so a failure from a table flies again under the same dynamics."""
    import argparse

    from uam_baselines.cli import condition_flags

    a = argparse.Namespace(preset="training", inter_arrival_mean=None, n_routes=None, accel=1.0,
                           vehicles="bluesky", turn_bank=25.0, blocked=False, entry_speed=None)  # fmt: skip
    flags = condition_flags(a)
    assert flags == ["--accel", "1", "--vehicles", "bluesky", "--turn-bank", "25"]
