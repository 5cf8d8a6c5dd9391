"""compare runs end to end on the shipped policies; seeds fix the tables, on either backend."""

import json
import subprocess
import sys

import pytest

from uam_baselines.controllers.registry import DEFAULT_COMPARISON
from uam_baselines.report.compare import compare

FILES = [
    "summary.md",
    "summary.csv",
    "episodes.csv",
    "paired.csv",
    "summary.json",
    "comparison.png",
    "actions_by_distance.png",
]


def test_compare_quick_cli_writes_every_file(tmp_path):
    out = tmp_path / "cmp"
    r = subprocess.run(
        [sys.executable, "-m", "uam_scripts.compare", "--quick", "--out", str(out), "--no-progress"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    for f in FILES:
        assert (out / f).exists() and (out / f).stat().st_size > 0, f
    data = json.loads((out / "summary.json").read_text())
    assert list(data["summaries"]) == DEFAULT_COMPARISON
    assert all(s["episodes"] == 200 for s in data["summaries"].values())
    assert "Masked PPO" in r.stdout and "D2MAV-A" in r.stdout
    assert data["summaries"]["masked"]["invalid_share"] == 0.0


def test_same_seed_same_table_across_workers(tmp_path):
    ctls = ["fcfs", "masked", "d2ma"]
    a = compare(ctls, tmp_path / "a", episodes=60, seed=7, workers=1, progress=False)
    b = compare(ctls, tmp_path / "b", episodes=60, seed=7, workers=2, progress=False)
    c = compare(ctls, tmp_path / "c", episodes=60, seed=8, workers=2, progress=False)
    assert a["table"] == b["table"]
    assert a["summaries"] == b["summaries"]
    assert (tmp_path / "a" / "episodes.csv").read_text() == (tmp_path / "b" / "episodes.csv").read_text()
    assert a["summaries"] != c["summaries"]


@pytest.mark.xdist_group("ray")  # one local Ray at a time: two side by side starve each other
def test_ray_backend_matches_local(tmp_path):
    pytest.importorskip("ray")
    ctls = ["mvp", "ppo"]
    a = compare(ctls, tmp_path / "local", episodes=40, seed=11, workers=1, progress=False)  # workers: tested apart
    b = compare(ctls, tmp_path / "ray", episodes=40, seed=11, workers=2, backend="ray", progress=False)
    assert a["summaries"] == b["summaries"]
    assert (tmp_path / "local" / "episodes.csv").read_text() == (tmp_path / "ray" / "episodes.csv").read_text()


def test_compare_rejects_unknown_controller(tmp_path):
    with pytest.raises(ValueError, match="controller must be one of"):
        compare(["nobody"], tmp_path, episodes=5, workers=1, progress=False)


# -- the sim-to-sim table (uam-compare --sim core bluesky), on core records -----------------------


def _renamed(records, name):
    return [{**r, "controller": name} for r in records]


@pytest.fixture(scope="module")
def two_lists():
    """Two record lists of the same 40 scenarios, flown by two controllers in the core and
    named alike: a stand-in for one controller flown in two simulators."""
    from uam_baselines.evaluation.runner import Condition, run_conditions

    cond = Condition(seed=3, episodes=40)
    (recs,) = run_conditions(["none", "fcfs"], [cond], workers=1, progress=False)
    a = _renamed([r for r in recs if r["controller"] == "none"], "x")
    b = _renamed([r for r in recs if r["controller"] == "fcfs"], "x")
    return cond, a, b


def test_sim_to_sim_pairs_by_episode_and_tests_like_uam_metrics(two_lists):
    from uam.metrics import mcnemar_test, summarize
    from uam_baselines.report.compare import SIM_TO_SIM_COLUMNS, paired_crossing_difference, sim_to_sim

    _, a, b = two_lists
    (row,) = sim_to_sim(a, b)
    assert list(row) == SIM_TO_SIM_COLUMNS and row["controller"] == "x" and row["episodes"] == 40
    m = mcnemar_test([r["success"] for r in a], [r["success"] for r in b])
    t = paired_crossing_difference(b, a)
    sa, sb = summarize(a), summarize(b)
    assert (row["only_core_won"], row["only_bluesky_won"], row["mcnemar_p"]) == (m["a_only"], m["b_only"], m["p_value"])
    assert row["only_bluesky_won"] > 0 and row["mcnemar_p"] < 0.05  # FCFS wins where no controller loses
    assert (row["crossing_pairs"], row["crossing_diff"]) == (t["pairs"], t["mean_diff"]) and t["pairs"] >= 2
    assert (row["crossing_diff_ci_low"], row["crossing_diff_ci_high"]) == (t["ci_low"], t["ci_high"])
    for sim, s in (("core", sa), ("bluesky", sb)):
        assert row[f"{sim}_success_rate"] == s["success_rate"]
        assert (row[f"{sim}_success_ci_low"], row[f"{sim}_success_ci_high"]) == (
            s["success_ci_low"],
            s["success_ci_high"],
        )
        assert row[f"{sim}_crossing_time"] == s["mean_crossing_time"]
    # paired by episode, not by position: the same row from the records in another order
    assert sim_to_sim(a, list(reversed(b))) == [row]
    # a list against itself: no discordant episode, p = 1, no crossing difference
    (same,) = sim_to_sim(a, a)
    assert (same["only_core_won"], same["only_bluesky_won"], same["mcnemar_p"], same["crossing_diff"]) == (
        0,
        0,
        1.0,
        0.0,
    )


def test_sim_to_sim_refuses_unpaired_records(two_lists):
    from uam_baselines.report.compare import sim_to_sim

    _, a, b = two_lists
    with pytest.raises(ValueError, match="same episodes"):
        sim_to_sim(a, b[:-1])
    with pytest.raises(ValueError, match="no episode of controller 'y'"):
        sim_to_sim(a + _renamed(a, "y"), b)


def test_write_sim_to_sim_writes_the_row(two_lists, tmp_path):
    import csv

    from uam_baselines.report.compare import SIM_TO_SIM_COLUMNS, write_sim_to_sim

    cond, a, b = two_lists
    res = write_sim_to_sim(a, b, tmp_path, cond, labels={"x": "Mine"})
    (row,) = res["rows"]
    with open(tmp_path / "sim_to_sim.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == SIM_TO_SIM_COLUMNS and len(rows) == 1
    assert int(rows[0]["only_bluesky_won"]) == row["only_bluesky_won"]
    md = (tmp_path / "sim_to_sim.md").read_text()
    line = next(x for x in md.splitlines() if x.startswith("| Mine |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[3:6] == [str(row["only_core_won"]), str(row["only_bluesky_won"]), f"{row['mcnemar_p']:.3g}"]
    assert cells[8] == str(row["crossing_pairs"])
    assert "40 seeded scenarios (seed 3)" in md and "Mine" in res["table"]
