"""Training commands run end to end from the CLI, reproduce from a seed, and resume."""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from inprocess import run_main

import uam
from uam.metrics import summarize
from uam_baselines.controllers.learned import load_centralized, load_decentralized
from uam_baselines.evaluation.evaluate import evaluate

SHORT = [
    "--steps",
    "4096",
    "--n-steps",
    "512",
    "--batch-size",  # a short run's few large minibatches: what these tests check is not the recipe
    "512",
    "--eval-freq",
    "2048",
    "--eval-episodes",
    "5",
    "--checkpoint-freq",
    "2048",
    "--no-progress",
]

DEC_SHORT = [
    "--n-steps",
    "64",
    "--batch-size",
    "256",
    "--eval-freq",
    "2048",
    "--eval-episodes",
    "4",
    "--checkpoint-freq",
    "2048",
    "--no-progress",
]


def run(module, *args):
    """The command in this process (tests/inprocess.py), which must succeed."""
    r = run_main(module.removeprefix("uam_scripts."), *args)
    assert r.returncode == 0, r.stderr[-3000:]
    return r


def _evals(out):
    with open(Path(out) / "evaluations.csv") as f:
        return [{k: v for k, v in row.items() if k not in ("wall_time", "train_time")} for row in csv.DictReader(f)]


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    """One short PPO run (seed 3) that the files, seed and resume tests below share: each of them
    trained its own first 4096 steps, 3.5 s of start-up apiece."""
    out = tmp_path_factory.mktemp("ppo") / "run"
    run("uam_scripts.train_centralized", "--out", str(out), *SHORT, "--seed", "3")
    return out


def _check_run_files(out: Path, masked: bool) -> None:
    for f in ("final_model.zip", "best_model.zip", "card.json", "evaluations.csv", "progress.csv"):
        assert (out / f).exists(), f
    assert list(out.glob("events.out.tfevents.*")), "no TensorBoard log"
    card = json.loads((out / "card.json").read_text())
    assert card["status"] == "done" and card["timesteps"] >= 4096
    assert card["algorithm"] == ("MaskablePPO" if masked else "PPO")
    ctl = load_centralized(out / "final_model.zip")
    recs = evaluate(ctl, uam.sample_scenarios(5, 8))
    assert len(recs) == 8
    if masked:
        assert summarize(recs)["invalid_share"] == 0.0
    rows = _evals(out)
    assert [int(r["timesteps"]) for r in rows] == [2048, 4096]


@pytest.mark.xdist_group("ppo_run")  # one worker builds the shared run
def test_centralized_cli_writes_loadable_model(ppo_run):
    _check_run_files(ppo_run, masked=False)


def test_masked_cli_writes_loadable_model(tmp_path):
    out = tmp_path / "run"
    run("uam_scripts.train_centralized", "--out", str(out), *SHORT, "--masked")
    _check_run_files(out, masked=True)


@pytest.mark.xdist_group("ppo_run")  # one worker builds the shared run
def test_centralized_same_seed_same_result(ppo_run, tmp_path):
    a, b = ppo_run, tmp_path / "b"
    run("uam_scripts.train_centralized", "--out", str(b), *SHORT, "--seed", "3")
    assert _evals(a) == _evals(b)
    pa = load_centralized(a / "final_model.zip").model.policy.state_dict()
    pb = load_centralized(b / "final_model.zip").model.policy.state_dict()
    for k in pa:
        assert np.array_equal(pa[k].numpy(), pb[k].numpy()), k


@pytest.mark.xdist_group("ppo_run")  # one worker builds the shared run
def test_centralized_resume_continues_step_count(ppo_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(ppo_run, out)  # the shared run stays as it was for the other tests
    assert (out / "checkpoints" / "ckpt_4096_steps.zip").exists()
    args = [a if a != "4096" else "8192" for a in SHORT]
    run("uam_scripts.train_centralized", "--out", str(out), *args, "--seed", "3", "--resume")
    card = json.loads((out / "card.json").read_text())
    assert card["timesteps"] == 8192 and card["resumed_from"] == str(out / "checkpoints" / "ckpt_4096_steps.zip")
    assert [int(r["timesteps"]) for r in _evals(out)] == [2048, 4096, 6144, 8192]


def test_resume_without_checkpoint_fails_clearly(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "uam_scripts.train_centralized", "--out", str(tmp_path), "--resume", *SHORT],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "no checkpoint under" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.xdist_group("ppo_run")  # one worker builds the shared run
def test_resume_skips_a_truncated_checkpoint(ppo_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(ppo_run, out)
    last = out / "checkpoints" / "ckpt_4096_steps.zip"
    last.write_bytes(last.read_bytes()[:1000])  # a crash mid-write, before atomic saves
    args = [a if a != "4096" else "6144" for a in SHORT]
    r = run("uam_scripts.train_centralized", "--out", str(out), *args, "--seed", "3", "--resume")
    assert "skipping checkpoint" in r.stdout and "ckpt_4096_steps.zip" in r.stdout
    card = json.loads((out / "card.json").read_text())
    assert card["resumed_from"].endswith("ckpt_2048_steps.zip") and card["timesteps"] >= 6144


@pytest.fixture(scope="module")
def d2ma_run(tmp_path_factory):
    """One short D2MA run that the files test and the resume test share."""
    out = tmp_path_factory.mktemp("d2ma") / "run"
    run("uam_scripts.train_decentralized", "--out", str(out), "--variant", "d2ma", "--steps", "4096", *DEC_SHORT)
    return out


@pytest.mark.xdist_group("d2ma_run")  # one worker builds the shared run
@pytest.mark.parametrize(
    "variant, extra", [("d2ma", []), ("d2mav-a", []), ("d2ma", ["--team-reward"])], ids=["d2ma", "d2mav-a", "d2ma-team"]
)
def test_decentralized_cli_writes_loadable_model(tmp_path, variant, extra, request):
    if variant == "d2ma" and not extra:
        out = request.getfixturevalue("d2ma_run")  # the run the resume test continues
    else:
        out = tmp_path / "run"
        args = ["--out", str(out), "--variant", variant, "--steps", "4096", *DEC_SHORT]
        run("uam_scripts.train_decentralized", *extra, *args)
    card = json.loads((out / "card.json").read_text())
    assert card["status"] == "done" and card["variant"] == variant
    assert card["team_reward"] == bool(extra)
    assert card["empty_slot_share"] < 0.3
    ctl = load_decentralized(out / "final_model.zip")
    assert len(evaluate(ctl, uam.sample_scenarios(5, 4))) == 4


@pytest.mark.xdist_group("d2ma_run")  # one worker builds the shared run
def test_decentralized_resume(d2ma_run, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(d2ma_run, out)  # the shared run stays as it was
    run("uam_scripts.train_decentralized", "--out", str(out), "--steps", "8192", "--resume", *DEC_SHORT)
    card = json.loads((out / "card.json").read_text())
    assert card["timesteps"] >= 8192 and card["resumed_from"]
