"""uam-compare runs the paper's three experiments for any controller: --blocked, --entry-speed/--entry-aircraft."""

import json

import pytest
from inprocess import run_main

from uam_baselines.evaluation.runner import Condition, scenarios_for

pytest.importorskip("stable_baselines3")


def _compare(tmp_path, name, *args):
    out = tmp_path / name
    args = [
        "--controllers",
        "none",
        "fcfs",
        "--episodes",
        "60",
        "--workers",
        "1",
        "--out",
        str(out),
        "--no-progress",
        *args,
    ]
    return run_main("compare", *args), out  # in this process, one worker: the flags are tested here


def test_blocked_and_entry_speed_conditions(tmp_path):
    r, plain = _compare(tmp_path, "plain")
    assert r.returncode == 0, r.stderr[-2000:]
    r, blocked = _compare(tmp_path, "blocked", "--blocked")
    assert r.returncode == 0, r.stderr[-2000:]
    r, two = _compare(tmp_path, "two", "--blocked", "2")
    assert r.returncode == 0, r.stderr[-2000:]
    r, fast = _compare(tmp_path, "fast", "--preset", "figure2", "--entry-speed", "80", "--entry-aircraft", "5")
    assert r.returncode == 0, r.stderr[-2000:]
    p, b, t, f = (json.loads((d / "summary.json").read_text()) for d in (plain, blocked, two, fast))
    assert b["condition"].endswith("one aircraft blocked") and t["condition"].endswith("2 aircraft blocked")
    # a second blocked aircraft leaves FCFS fewer episodes it can fly
    assert t["summaries"]["fcfs"]["success_rate"] < b["summaries"]["fcfs"]["success_rate"]
    assert f["condition"] == "figure2 distribution, aircraft 5 enters at 80 m/s"
    # a blocked aircraft ignores FCFS's commands: more commands per aircraft, different outcomes
    assert b["summaries"]["fcfs"]["commands_per_aircraft"] > p["summaries"]["fcfs"]["commands_per_aircraft"]
    # NoAction sends no command, so blocking changes nothing for it
    assert b["summaries"]["none"]["success_rate"] == p["summaries"]["none"]["success_rate"]


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--entry-speed", "95"], "--entry-speed"),
        (["--entry-speed", "80", "--entry-aircraft", "0"], "--entry-aircraft"),
        (["--entry-speed", "80", "--entry-aircraft", "11"], "--entry-aircraft"),
        (["--entry-aircraft", "3"], "--entry-aircraft"),
        (["--entry-speed", "fast"], "--entry-speed"),
        (["--blocked", "0"], "--blocked"),
        (["--blocked", "11"], "--blocked"),
        (["--blocked", "two"], "--blocked"),
    ],
)
def test_bad_condition_flags_are_one_line_errors(tmp_path, args, flag):
    r, out = _compare(tmp_path, "bad", *args)
    assert r.returncode == 2 and flag in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_a_condition_blocks_n_distinct_aircraft_and_refuses_counts_it_cannot():
    one = scenarios_for(Condition(seed=5, episodes=40, blocked="random"))
    three = scenarios_for(Condition(seed=5, episodes=40, blocked="random", n_blocked=3))
    assert all(s.blocked_mask.sum() == 1 for s in one) and all(s.blocked_mask.sum() == 3 for s in three)
    assert len({tuple(s.blocked_mask.nonzero()[0]) for s in three}) > 20  # drawn per episode
    assert all(a.arrival_times == b.arrival_times for a, b in zip(one, three))  # the same traffic
    for bad in (0, 11, 1.5):
        with pytest.raises(ValueError, match="n_blocked"):
            Condition(blocked="random", n_blocked=bad)
