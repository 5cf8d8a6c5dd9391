"""``uam-train-decentralized --trainer rllib``: a short run on two env runners of a local Ray exports a
policy file that the project's loader reads as data and its evaluator flies; bad flags exit 2.

Needs the ``rllib`` extra (``.ci/run`` runs this file in the RLlib venv); the training tests skip where
RLlib or torch does not import, the flag tests run anywhere.
"""

import importlib.util
import json
import zipfile

import numpy as np
import pytest

from uam.metrics import summarize
from uam.scenario import sample_scenarios
from uam_baselines.learn.ppo_rllib import rllib_missing
from uam_scripts import train_decentralized

HAVE_RLLIB = rllib_missing() is None
needs_rllib = pytest.mark.skipif(not HAVE_RLLIB, reason="needs the rllib extra (ray[rllib], torch, SB3)")

SHORT = ["--n-steps", "32", "--batch-size", "128", "--n-epochs", "2", "--eval-episodes", "4", "--no-progress"]


def run(capsys, *args):
    with pytest.raises(SystemExit) as e:
        train_decentralized.main(list(args))
    return e.value.code, capsys.readouterr().err.strip().splitlines()


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--trainer", "jax"], "--trainer"),
        (["--trainer", "rllib", "--env-runners", "-1"], "--env-runners"),
        (["--trainer", "rllib", "--backend", "ray"], "--backend"),
    ],
)
def test_bad_flags_exit_2_naming_the_flag(tmp_path, capsys, args, flag):
    code, err = run(capsys, "--out", str(tmp_path / "r"), *args, "--no-progress")
    assert code == 2 and len(err) == 1 and flag in err[0], err
    assert not (tmp_path / "r").exists()


def test_without_rllib_exit_2_saying_how_to_install(tmp_path, capsys, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    code, err = run(capsys, "--out", str(tmp_path / "r"), "--trainer", "rllib", "--no-progress")
    assert code == 2 and len(err) == 1, err
    assert "--trainer rllib" in err[0] and "uam-merge[rllib]" in err[0] and "torch==2.13.0" in err[0], err
    assert not (tmp_path / "r").exists()


@pytest.fixture(scope="module")
def local_ray():
    if not HAVE_RLLIB:
        pytest.skip("needs the rllib extra")
    import ray

    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    yield
    ray.shutdown()


@needs_rllib
def test_two_env_runners_export_a_policy_that_flies(tmp_path, capsys, local_ray):
    out = tmp_path / "run"
    train_decentralized.main(
        ["--out", str(out), "--trainer", "rllib", "--env-runners", "2", "--variant", "d2mav-a", "--seed", "3"]
        + ["--steps", "2000", "--eval-freq", "1000", "--checkpoint-freq", "1000", "--n-sectors", "2", *SHORT]
    )
    printed = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert printed["status"] == "done" and printed["trainer"] == "rllib" and printed["timesteps"] >= 2000

    card = json.loads((out / "card.json").read_text())
    assert card["trainer"] == "rllib" and card["recipe"]["env_runners"] == 2 and card["recipe"]["seed"] == 3
    assert card["rllib"]["env_runners"] == 2 and card["timesteps"] == printed["timesteps"]
    assert card["attention"] and card["k_intruders"] == 9 and card["policy"]["features_extractor"]["heads"] == 2
    rows = (out / "evaluations.csv").read_text().strip().splitlines()
    assert len(rows) >= 3  # the header and an evaluation every 1000 transitions
    assert (out / "checkpoints").is_dir() and list((out / "checkpoints").glob("ckpt_*_steps.zip"))

    for name in ("best_model.zip", "final_model.zip"):
        with zipfile.ZipFile(out / name) as zf:  # data, no pickled code: a JSON member and a tensor file
            assert sorted(zf.namelist()) == ["data", "policy.pth"]
            assert json.loads(zf.read("data"))["num_timesteps"] > 0

    from uam_baselines.controllers.registry import make_controller
    from uam_baselines.evaluation.evaluate import evaluate

    ctl = make_controller(str(out / "final_model.zip"))
    assert ctl.kind == "decentralized" and ctl.env_kwargs == {"k_intruders": 9} and ctl.name == "run@final"
    recs = evaluate(ctl, sample_scenarios(2023, 6))
    s = summarize(recs)
    assert len(recs) == 6 and 0.0 <= s["success_rate"] <= 1.0
    # a crossing time when an episode was won (2000 steps of two env runners, not seeded to the
    # step, may win none of six: CI saw it once)
    assert np.isfinite(s["mean_crossing_time"]) == (s["success_rate"] > 0)
    assert all(np.isfinite(r["return"]) for r in recs)

    # the exported weights are the trained module's: the final file's greedy actions are its actions
    import torch
    from ray.rllib.core.columns import Columns

    from uam_baselines.learn.rllib_module import SB3PolicyModule
    from uam_baselines.policies.policy_io import read_tensors

    state = read_tensors(out / "final_model.zip")
    obs_space, act_space = ctl.model.observation_space, ctl.model.action_space
    module = SB3PolicyModule(observation_space=obs_space, action_space=act_space, model_config={"card": card})
    module.load_state_dict({f"net.{k}": v for k, v in state.items()})
    obs = np.stack([obs_space.sample() for _ in range(16)])
    logits = module.forward_inference({Columns.OBS: torch.as_tensor(obs)})[Columns.ACTION_DIST_INPUTS]
    assert np.array_equal(logits.argmax(-1).numpy(), ctl.act(obs))


@needs_rllib
def test_resume_restores_rllib_state_and_continues_the_record(tmp_path, capsys, local_ray):
    out = tmp_path / "run"
    base = ["--out", str(out), "--trainer", "rllib", "--env-runners", "1", "--variant", "d2ma", "--seed", "5",
            "--eval-freq", "1000", "--checkpoint-freq", "1000", "--n-sectors", "2", *SHORT]  # fmt: skip
    train_decentralized.main([*base, "--steps", "1500"])
    first = json.loads((out / "card.json").read_text())
    assert first["status"] == "done" and (out / "rllib_state").is_dir()
    assert first["rllib_state"]["timesteps"] == first["timesteps"] >= 1500
    rows_before = (out / "evaluations.csv").read_text().strip().splitlines()
    capsys.readouterr()

    train_decentralized.main([*base, "--steps", "3500", "--resume"])
    card = json.loads((out / "card.json").read_text())
    assert card["status"] == "done" and card["timesteps"] >= 3500
    assert card["resumed_from"]["timesteps"] == first["timesteps"]
    assert card["rllib_state"]["iteration"] > first["rllib_state"]["iteration"]
    assert card["earlier_recipes"][0]["total_timesteps"] == 1500
    assert card["wall_time_s"] >= first["wall_time_s"]
    rows = (out / "evaluations.csv").read_text().strip().splitlines()
    assert rows[: len(rows_before)] == rows_before and len(rows) > len(rows_before)
    steps = [int(r.split(",")[0]) for r in rows[1:]]
    assert steps == sorted(steps) and steps[-1] == card["timesteps"]  # the counters went on, not from 0


def test_resume_without_rllib_state_exits_2_naming_it(tmp_path, capsys):
    if not HAVE_RLLIB:
        pytest.skip("needs the rllib extra")
    import shutil

    from uam_baselines.controllers.registry import PRETRAINED

    (tmp_path / "r" / "checkpoints").mkdir(parents=True)  # a run of the SB3 trainer: checkpoints, no RLlib state
    shutil.copy(PRETRAINED / "d2ma.zip", tmp_path / "r" / "checkpoints" / "ckpt_1000_steps.zip")
    shutil.copy(PRETRAINED / "d2ma.json", tmp_path / "r" / "card.json")
    code, err = run(capsys, "--out", str(tmp_path / "r"), "--trainer", "rllib", "--resume", "--no-progress")
    assert code == 2 and len(err) == 1 and "--resume" in err[0] and "rllib_state" in err[0], err
