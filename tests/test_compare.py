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
    a = compare(ctls, tmp_path / "a", episodes=150, seed=7, workers=1, progress=False)
    b = compare(ctls, tmp_path / "b", episodes=150, seed=7, workers=2, progress=False)
    c = compare(ctls, tmp_path / "c", episodes=150, seed=8, workers=2, progress=False)
    assert a["table"] == b["table"]
    assert a["summaries"] == b["summaries"]
    assert (tmp_path / "a" / "episodes.csv").read_text() == (tmp_path / "b" / "episodes.csv").read_text()
    assert a["summaries"] != c["summaries"]


def test_ray_backend_matches_local(tmp_path):
    pytest.importorskip("ray")
    ctls = ["mvp", "ppo"]
    a = compare(ctls, tmp_path / "local", episodes=120, seed=11, workers=2, progress=False)
    b = compare(ctls, tmp_path / "ray", episodes=120, seed=11, workers=2, backend="ray", progress=False)
    assert a["summaries"] == b["summaries"]
    assert (tmp_path / "local" / "episodes.csv").read_text() == (tmp_path / "ray" / "episodes.csv").read_text()


def test_compare_rejects_unknown_controller(tmp_path):
    with pytest.raises(ValueError, match="controller must be one of"):
        compare(["nobody"], tmp_path, episodes=5, workers=1, progress=False)
