"""The BlueSky simulator (uam_baselines.integrations.bluesky_sim): records like the core's, the same
record twice, an aircraft left alone keeps its speed and its route, the vehicle BlueSky flies is the
one defined, and uam-compare's --sim flag. Rules only: the BlueSky CI venv has no torch. Where
BlueSky is needed the test skips without it; BlueSky starts once per process (10-30 s)."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from uam.params import SectorParams, TrafficParams
from uam.scenario import Scenario, sample_scenario
from uam_baselines.controllers.registry import make_controller
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.runner import Condition, run_conditions, scenarios_for
from uam_baselines.integrations import bluesky_sim
from uam_baselines.integrations.bluesky_sim import BlueSkyConfig, BlueSkyWorld
from uam_baselines.integrations.bluesky_types import slope_10_90
from uam_scripts import compare as compare_script


def scenario(k: int = 3) -> Scenario:
    return sample_scenario(np.random.default_rng([2023, k]), TrafficParams())


def same(a, b) -> bool:
    """Equal records, NaN equal to NaN (json writes both as NaN)."""
    return json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


# -- without BlueSky -------------------------------------------------------------------------


def test_module_imports_without_bluesky():
    code = (
        "import sys, uam_baselines.integrations.bluesky_sim, uam_baselines.evaluation.runner; "
        "sys.exit(1 if 'bluesky' in sys.modules else 0)"
    )
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


@pytest.mark.parametrize("sims", [["xplane"], ["core", "xplane"], ["core", "core"]])
def test_bad_sim_exits_2_naming_the_flag(capsys, tmp_path, sims):
    with pytest.raises(SystemExit) as e:
        compare_script.main(["--sim", *sims, "--controllers", "fcfs", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--sim" in err and sims[-1] in err
    assert "core" in err and "bluesky" in err  # the allowed values
    assert not (tmp_path / "o").exists()


def test_sim_without_a_value_names_the_flag_and_its_values(capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        compare_script.main(["--sim", "--controllers", "fcfs", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--sim" in err and "'core'" in err and "'bluesky'" in err


@pytest.mark.parametrize("sims", [["bluesky"], ["core", "bluesky"]])
def test_no_bluesky_says_how_to_install(monkeypatch, capsys, tmp_path, sims):
    monkeypatch.setattr(compare_script, "available", lambda: False)
    with pytest.raises(SystemExit) as e:
        compare_script.main(["--sim", *sims, "--controllers", "fcfs", "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "pip install 'uam-merge[bluesky]'" in err
    assert not (tmp_path / "o").exists()
    monkeypatch.setattr(bluesky_sim, "available", lambda: False)
    with pytest.raises(ImportError, match=r"pip install 'uam-merge\[bluesky\]'"):
        evaluate(make_controller("fcfs"), [scenario()], sim="bluesky")


def test_bench_without_bluesky_says_how_to_install_before_any_benchmark(monkeypatch, capsys):
    from uam_scripts import bench

    monkeypatch.setattr(bench, "available", lambda: False)
    monkeypatch.setattr(bench, "bench_core", lambda *a: pytest.fail("a benchmark ran before the check"))
    with pytest.raises(SystemExit) as e:
        bench.main(["--bluesky", "--quick"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "pip install 'uam-merge[bluesky]'" in err


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="BlueSkyConfig.spacing"):
        BlueSkyConfig(spacing=100.0)
    with pytest.raises(ValueError, match="BlueSkyConfig.dt"):
        BlueSkyConfig(dt=0.3).substeps(SectorParams())
    with pytest.raises(ValueError, match="sim"):
        evaluate(make_controller("fcfs"), [scenario()], sim="xplane")
    with pytest.raises(ValueError, match="sim"):
        Condition(sim="xplane")


# -- in BlueSky ------------------------------------------------------------------------------


def test_fcfs_record_has_every_field_and_repeats():
    pytest.importorskip("bluesky")
    sc, ctl = [scenario()], make_controller("fcfs")
    core = evaluate(ctl, sc)[0]
    rec = evaluate(ctl, sc, sim="bluesky")[0]
    assert set(rec) == set(core)
    for k, v in core.items():
        assert type(rec[k]) is type(v), k
    assert rec["n_aircraft"] == 10 and len(rec["crossing_times"]) == 10
    assert rec["success"] != rec["collision"] and rec["n_actions"] > 0
    assert same(evaluate(ctl, sc, sim="bluesky")[0], rec)  # flown again after a RESET: the same record


def test_the_runner_flies_a_bluesky_condition():
    """uam-compare's path (a Condition with sim="bluesky", its tasks) gives evaluate's records."""
    pytest.importorskip("bluesky")
    cond = Condition(seed=5, episodes=2, sim="bluesky")
    (recs,) = run_conditions(["none"], [cond], workers=1, progress=False)
    want = evaluate(make_controller("none"), scenarios_for(cond), sim="bluesky")
    assert [r["episode"] for r in recs] == [0, 1]
    for r, w in zip(recs, want):
        assert same({k: r[k] for k in w}, w)


def test_compare_both_sims_writes_the_sim_to_sim_table(tmp_path, capsys):
    """uam-compare --sim core bluesky: each simulator's files in its folder, and sim_to_sim.md /
    .csv with one row per controller, its numbers those of the two folders' records."""
    pytest.importorskip("bluesky")
    import csv

    out = tmp_path / "cmp"
    args = ["--sim", "core", "bluesky", "--controllers", "fcfs", "--episodes", "4", "--workers", "1"]
    compare_script.main([*args, "--out", str(out), "--no-progress"])
    assert "core vs BlueSky, paired:" in capsys.readouterr().out
    for sim in ("core", "bluesky"):
        assert (out / sim / "summary.md").exists() and (out / sim / "episodes.csv").exists()
    md = (out / "sim_to_sim.md").read_text()
    assert "| controller | core: success [95 % CI] | BlueSky: success [95 % CI] |" in md
    assert sum(line.startswith("| FCFS |") for line in md.splitlines()) == 1
    with open(out / "sim_to_sim.csv") as f:
        (row,) = list(csv.DictReader(f))
    assert row["controller"] == "fcfs" and row["episodes"] == "4"
    won = {}
    for sim in ("core", "bluesky"):
        with open(out / sim / "episodes.csv") as f:
            won[sim] = [r["success"] == "True" for r in csv.DictReader(f)]
        assert float(row[f"{sim}_success_rate"]) == sum(won[sim]) / 4
    assert int(row["only_core_won"]) == sum(c and not b for c, b in zip(won["core"], won["bluesky"]))
    assert int(row["only_bluesky_won"]) == sum(b and not c for c, b in zip(won["core"], won["bluesky"]))


def test_an_aircraft_left_alone_keeps_its_speed_and_route():
    """No command: the TAS stays the entry speed (1e-6 m/s), the aircraft on its route line (10 cm
    across it: BlueSky steers with WGS84 bearings) flying v dt a second along it (1 cm): all the
    way on route 180 (no turn; it crosses in 72 s, as in the core), up to 900 m on route 90
    (BlueSky's fly-by turn at the merge starts about 790 m before it at 60 m/s)."""
    pytest.importorskip("bluesky")
    sc = Scenario(entry_angles=(180.0, 90.0), routes=(180.0, 90.0), arrival_times=(0.0, 0.0), entry_speeds=(50.0, 60.0))
    world = BlueSkyWorld()
    sim = world.open(SectorParams(), 2, 1)
    v0, straight_until = np.array([50.0, 60.0]), np.array([math.inf, 900.0])
    checked = 0
    try:
        sim.load([0], [sc])
        world.load([0])
        while not sim.terminated[0]:
            before, flying = sim.progress[0].copy(), sim.active[0].copy()
            world.advance(None, np.array([True]))
            on = flying & sim.active[0]
            assert np.allclose(sim.speed[0][on], v0[on], atol=1e-6)
            line = on & (sim.progress[0] < straight_until)
            across = -sim.x[0] * sim.uy[0] + sim.y[0] * sim.ux[0]  # off the entry line (route 180: off the exit too)
            assert np.all(np.abs(across[line & sim.on_entry[0]]) < 0.1)
            assert np.allclose((sim.progress[0] - before)[line], v0[line], atol=0.01)
            checked += int(line.sum())
        assert sim.success[0] and checked > 80
        assert sim.crossing_times[0, 0] == pytest.approx(72.0, abs=1.0)
    finally:
        world.close()


def test_bluesky_flies_the_vehicle_as_defined():
    """The performance model: SPD far below and far above the envelope settles at its ends (30 and
    90 m/s TAS), and a step accelerates at the acceleration set (here the sector's 1.5 m/s^2)."""
    pytest.importorskip("bluesky")
    from bluesky.tools.aero import vtas2cas

    sector = SectorParams(accel=1.5)
    sc = Scenario(entry_angles=(180.0,), routes=(180.0,), arrival_times=(0.0,), entry_speeds=(50.0,))
    world = BlueSkyWorld()
    world.open(sector, 1, 1).load([0], [sc])
    world.load([0])
    bs, s = world.session.bs, world.session
    try:
        acid = world.ids[0, 0]
        s.step()
        i = bs.traf.id2idx(acid)
        assert bs.traf.perf.axmax[i] == 1.5 and type(bs.traf.perf).__name__ != "OpenAP"
        kt = float(vtas2cas(80.0, bs.traf.alt[i])) / 0.514444
        bs.stack.stack(f"SPD {acid} {kt:.6f}")
        t, v = [], []
        for _ in range(30 * 20):
            s.step()
            i = bs.traf.id2idx(acid)
            t.append(float(bs.sim.simt))
            v.append(float(bs.traf.tas[i]))
        assert v[-1] == pytest.approx(80.0, abs=1e-6)
        assert slope_10_90(t, v) == pytest.approx(1.5, rel=1e-3)
        for kt, edge in ((5.0, 30.0), (500.0, 90.0)):
            bs.stack.stack(f"SPD {acid} {kt}")
            s.step(60 * 20)
            assert float(bs.traf.tas[bs.traf.id2idx(acid)]) == pytest.approx(edge, abs=1e-6)
    finally:
        world.close()


def test_a_signal_inside_bluesky_is_held_not_lost():
    """BlueSky's bare ``except:`` clauses would swallow a Ctrl-C: inside ``shielded`` it is held
    and raised when the block ends."""
    import os
    import signal

    from uam_baselines.integrations.bluesky_types import Session

    session = Session.__new__(Session)  # shielded needs no running BlueSky
    reached = False
    # Python's own Ctrl-C handler, as a command has it (a pytest-xdist worker ignores SIGINT)
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with session.shielded():
                try:
                    os.kill(os.getpid(), signal.SIGINT)
                except:  # noqa: E722 - what BlueSky does
                    pass
                reached = True
    finally:
        signal.signal(signal.SIGINT, before)
    assert reached


def test_tbs_spaced_flies_the_episodes_the_schedules_lose_in_bluesky():
    """At 1 m/s^2, episodes of seed 2023 that TBS and tbs-defer both lose in BlueSky (a follower
    from a 90-degree turn just past the merge; docs/bluesky.md): tbs-spaced's 4 s headway flies them."""
    pytest.importorskip("bluesky")
    sector = SectorParams(accel=1.0)
    scen = [sample_scenario(np.random.default_rng([2023, k]), TrafficParams()) for k in (81, 93, 101, 126, 136)]
    kw = {"accel": 1.0}
    lost = [not r["success"] for r in evaluate(make_controller("tbs-defer", sector=sector), scen, kw, sim="bluesky")]
    assert sum(lost) >= 3
    won = [r["success"] for r in evaluate(make_controller("tbs-spaced", sector=sector), scen, kw, sim="bluesky")]
    assert all(won)


def test_cross_check_figures_hold_and_the_core_turn_closes_the_merge():
    """The cross-check on the same commands at 1 m/s^2 (docs/bluesky.md): on the straight entry
    the positions agree within 2 m and the speeds within 0.2 m/s (the target); around and past
    the merge the paper's on-the-spot turn is tens of metres off BlueSky's fly-by turn, and the
    core's ``turn_bank=25`` brings it within 10 m, no episode lost in one and not the other."""
    pytest.importorskip("bluesky")
    from dataclasses import replace

    from uam_baselines.integrations.bluesky_sim import core_commands, cross_check, flown_accel

    sector = SectorParams(accel=1.0)
    matched = replace(sector, accel=flown_accel(sector))
    fcfs = make_controller("fcfs-cleared", sector=matched)
    scen = [scenario(k) for k in (0, 1)]
    cmds = [core_commands(fcfs, sc, matched) for sc in scen]
    paper = [cross_check(sc, c, sector) for sc, c in zip(scen, cmds)]
    turned = [cross_check(sc, c, replace(sector, turn_bank=25.0)) for sc, c in zip(scen, cmds)]

    def worst(checks, segment, what):
        return max(np.abs(np.asarray(c[segment][what])).max() for c in checks)

    for checks in (paper, turned):
        assert worst(checks, "entry", "position") < 2.0
        assert worst(checks, "entry", "speed") < 0.2
    assert worst(paper, "merge", "position") > 50.0
    assert worst(turned, "merge", "position") < 10.0 and worst(turned, "exit", "position") < 10.0
    # no loss of separation in one and not the other (one may still fly the step after the other's
    # last aircraft left: the leave rule reads the progress each simulator flew)
    assert all((c["core_end"] == "collision") == (c["bluesky_end"] == "collision") for c in turned)
