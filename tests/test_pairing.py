"""python -m uam_scripts.pair: a controller flown in a run of its own, paired with an earlier run."""

import csv

import pytest
from inprocess import run_main

from uam_baselines.report.pairing import pair_runs


def _compare(tmp_path, name, controllers, seed="2023"):
    out = tmp_path / name
    r = run_main("compare", "--controllers", *controllers, "--episodes", "40", "--accel", "1", "--seed", seed,
                 "--workers", "1", "--no-progress", "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    return out


def test_two_runs_pair_as_one_run_pairs(tmp_path):
    both = _compare(tmp_path, "both", ["fcfs-cleared", "mvp-cleared"])  # paired.csv: mvp against fcfs
    new = _compare(tmp_path, "new", ["fcfs-cleared"])
    old = _compare(tmp_path, "old", ["mvp-cleared"])
    (row,) = pair_runs(new, old)
    (one,) = list(csv.DictReader(open(both / "paired.csv")))
    assert (one["controller"], one["reference"]) == ("mvp-cleared", "fcfs-cleared")
    assert row["controller"] == "fcfs-cleared" and row["reference"] == "mvp-cleared" and row["episodes"] == 40
    assert row["only_controller_won"] == int(one["wins_only_reference"])
    assert row["only_reference_won"] == int(one["wins_only_controller"])
    assert row["mcnemar_p"] == pytest.approx(float(one["mcnemar_p"]))
    assert row["crossing_diff"] == pytest.approx(-float(one["crossing_diff"])) and row["crossing_diff"] != 0
    r = run_main("pair", str(new), str(old))
    assert r.returncode == 0 and "fcfs-cleared | mvp-cleared | 40 |" in r.stdout


def test_runs_of_other_seeds_or_no_run_are_one_line_errors(tmp_path):
    a = _compare(tmp_path, "a", ["fcfs-cleared"])
    b = _compare(tmp_path, "b", ["mvp-cleared"], seed="7")
    for args, word in (([a, b], "seed"), ([a, tmp_path / "nothing"], "uam-compare output")):
        r = run_main("pair", *map(str, args))
        assert r.returncode == 2 and word in r.stderr and "Traceback" not in r.stderr
