"""Many seeds (--seeds, --backend local|ray): each seed's folder is the single run's,
seeds.json summarizes them, --resume skips finished seeds, bad values exit 2; the IQM."""

import csv
import importlib
import json
import math
import os
import shutil
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from uam.metrics import across_seeds, interquartile_mean
from uam_baselines.learn import seeds as seeds_mod

FAST = [
    "--steps",
    "2048",
    "--n-steps",
    "256",
    "--eval-freq",
    "1024",
    "--eval-episodes",
    "10",
    "--checkpoint-freq",
    "1024",
    "--n-aircraft",
    "3",
    "--no-progress",
]
FILES = {
    "best_model.zip",
    "card.json",
    "evaluations.csv",
    "final_model.zip",
    "progress.csv",
    "checkpoints/ckpt_1024_steps.zip",
    "checkpoints/ckpt_2048_steps.zip",
}


def train(module: str, *args: str) -> int:
    """The command's main() in this process (what the console script calls); its exit status."""
    main = importlib.import_module(f"uam_scripts.{module}").main
    try:
        main(list(args))
    except SystemExit as e:
        return e.code
    return 0


def files(folder: Path) -> set[str]:
    """The run's files, TensorBoard's one events file (named by time and host) aside."""
    found = {str(p.relative_to(folder)) for p in folder.rglob("*") if p.is_file()}
    events = {f for f in found if f.startswith("events.out.tfevents.")}
    assert len(events) == 1, found
    return found - events


def evals(folder: Path, cols=("timesteps", "success_rate", "mean_return", "mean_crossing_time")) -> list[tuple]:
    with open(folder / "evaluations.csv") as f:
        return [tuple(r[c] for c in cols) for r in csv.DictReader(f)]


def card(folder: Path) -> dict:
    return json.loads((folder / "card.json").read_text())


@pytest.fixture(scope="module")
def local_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("seeds") / "local"
    assert train("train_centralized", "--out", str(out), "--seeds", "0", "1", *FAST) == 0
    return out


# -- the IQM ---------------------------------------------------------------


def test_iqm_hand_computed():
    assert interquartile_mean([1, 2, 3, 4]) == pytest.approx(2.5)
    assert interquartile_mean([4, 1, 3, 2]) == pytest.approx(2.5)
    # 5 values: weights 0, 0.3, 0.4, 0.3, 0 (each value holds 0.2 of [0, 1]; the middle is [0.25, 0.75])
    assert interquartile_mean([1, 2, 3, 4, 10]) == pytest.approx(0.3 * 2 + 0.4 * 3 + 0.3 * 4)
    assert interquartile_mean([0, 0, 1, 1, 1]) == pytest.approx(0.7)
    # 3 values: weights 1/6, 2/3, 1/6; 6 values: 0, 1/6, 1/3, 1/3, 1/6, 0
    assert interquartile_mean([12, 0, 3]) == pytest.approx(0 / 6 + 3 * 2 / 3 + 12 / 6)
    assert interquartile_mean([0, 1, 2, 3, 4, 50]) == pytest.approx(1 / 6 + 2 / 3 + 3 / 3 + 4 / 6)
    # a multiple of 4: the plain mean of the middle half
    assert interquartile_mean([0, 1, 2, 3, 4, 5, 6, 100]) == pytest.approx(3.5)
    assert interquartile_mean([7]) == 7.0 and interquartile_mean([2, 4]) == 3.0
    assert math.isnan(interquartile_mean([]))


def test_across_seeds_bootstrap():
    s = across_seeds([0.5, 0.6, 0.9, 1.0, 0.7])
    assert s["n"] == 5 and s["min"] == 0.5 and s["max"] == 1.0
    assert s["mean"] == pytest.approx(0.74) and s["iqm"] == pytest.approx(0.3 * 0.6 + 0.4 * 0.7 + 0.3 * 0.9)
    assert 0.5 <= s["iqm_ci_low"] <= s["iqm"] <= s["iqm_ci_high"] <= 1.0
    assert across_seeds([0.5, 0.6, 0.9, 1.0, 0.7]) == s  # seeded: reproducible
    # the vectorized bootstrap is the plain one: 2000 resamples of the seeds from default_rng(0)
    v = np.array([0.5, 0.6, 0.9, 1.0, 0.7])
    idx = np.random.default_rng(0).integers(0, 5, size=(2000, 5))
    boot = [interquartile_mean(v[i]) for i in idx]
    assert (s["iqm_ci_low"], s["iqm_ci_high"]) == pytest.approx(tuple(np.quantile(boot, [0.025, 0.975])))
    # two seeds 0 and 1: resampled IQMs are 0, 0.5, 1 with chances 1/4, 1/2, 1/4
    two = across_seeds([0.0, 1.0])
    assert (two["iqm_ci_low"], two["iqm_ci_high"]) == (0.0, 1.0) and two["iqm"] == 0.5
    assert across_seeds([0.8, 0.8, 0.8])["iqm_ci_low"] == pytest.approx(0.8)
    # NaN (no crossing time) is left out; nothing left: NaN
    assert across_seeds([60.0, math.nan, 62.0])["n"] == 2
    assert math.isnan(across_seeds([math.nan])["iqm"])
    with pytest.raises(ValueError, match="resamples"):
        across_seeds([1.0], resamples=0)


# -- the commands ------------------------------------------------------------


def test_local_seeds_are_single_runs_with_a_summary(local_run, tmp_path):
    for s in (0, 1):
        folder = local_run / f"seed_{s}"
        assert files(folder) == FILES
        c = card(folder)
        assert c["status"] == "done" and c["timesteps"] == 2048 and c["recipe"]["seed"] == s
    # seed 1 is what --seed 1 --out ... alone gives
    single = tmp_path / "single"
    assert train("train_centralized", "--out", str(single), "--seed", "1", *FAST) == 0
    assert files(single) == FILES
    assert evals(single) == evals(local_run / "seed_1")
    assert evals(local_run / "seed_0") != evals(local_run / "seed_1")

    summary = json.loads((local_run / "seeds.json").read_text())
    assert summary["seeds"] == [0, 1] and summary["backend"] == "local" and summary["interrupted_by"] is None
    finals = []
    for run in summary["runs"]:
        rows = evals(local_run / run["folder"])
        assert run["status"] == "done" and run["evaluations"] == len(rows) == 2
        assert run["final"]["timesteps"] == 2048 and run["final"]["success_rate"] == float(rows[-1][1])
        assert run["best"]["success_rate"] == max(float(r[1]) for r in rows)
        finals.append(run["final"]["success_rate"])
    st = summary["across_seeds"]["final_success_rate"]
    assert st["n"] == 2 and st["mean"] == pytest.approx(np.mean(finals)) and st["iqm"] == pytest.approx(np.mean(finals))
    assert st["iqm_ci_low"] == min(finals) and st["iqm_ci_high"] == max(finals)
    assert set(summary["across_seeds"]) == {
        f"{w}_{k}" for w in ("final", "best") for k in ("success_rate", "mean_crossing_time")
    }


@pytest.mark.xdist_group("ray")  # one local Ray at a time: two side by side starve each other
def test_ray_backend_same_files_and_numbers(local_run, tmp_path, monkeypatch, capsys):
    pytest.importorskip("ray")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a Ray started here (2 CPUs), not a cluster
    # seed 1's task finds no probe of this driver: as on a node without the shared folder,
    # it trains in a temporary folder and sends the files back
    probe = seeds_mod._write_probe
    monkeypatch.setattr(
        seeds_mod,
        "_write_probe",
        lambda folder, name, token: probe(folder, name, token if folder.name != "seed_1" else "another machine"),
    )
    out = tmp_path / "ray"
    assert train("train_centralized", "--out", str(out), "--seeds", "0", "1", "--backend", "ray", *FAST) == 0
    assert "file(s) returned" in capsys.readouterr().out
    for s in (0, 1):
        folder = out / f"seed_{s}"
        assert files(folder) == FILES, s
        assert evals(folder) == evals(local_run / f"seed_{s}"), s
        assert card(folder)["recipe"] == card(local_run / f"seed_{s}")["recipe"]
        assert "uam-seed-" not in (folder / "card.json").read_text()  # no temporary paths
    summary = json.loads((out / "seeds.json").read_text())
    ref = json.loads((local_run / "seeds.json").read_text())
    assert summary["backend"] == "ray" and summary["across_seeds"] == ref["across_seeds"]
    assert [(r["final"], r["best"]) for r in summary["runs"]] == [(r["final"], r["best"]) for r in ref["runs"]]
    assert not list(out.rglob(".uam-ray-probe-*"))


def test_decentralized_seeds_locally(tmp_path):
    out = tmp_path / "dec"
    tiny = ["--steps", "1024", "--n-steps", "64", "--batch-size", "128", "--eval-freq", "512"]
    tiny += ["--eval-episodes", "2", "--checkpoint-freq", "512", "--n-aircraft", "3", "--n-slots", "4"]
    tiny += ["--n-sectors", "2", "--n-envs", "1", "--no-progress"]
    assert train("train_decentralized", "--out", str(out), "--seeds", "3", "5", *tiny) == 0
    summary = json.loads((out / "seeds.json").read_text())
    assert [r["seed"] for r in summary["runs"]] == [3, 5] and {r["status"] for r in summary["runs"]} == {"done"}
    for s in (3, 5):
        c = card(out / f"seed_{s}")
        assert c["kind"] == "decentralized" and c["recipe"]["seed"] == s and c["timesteps"] >= 1024
        assert (out / f"seed_{s}" / "final_model.zip").exists() and len(evals(out / f"seed_{s}")) == 2
    assert summary["across_seeds"]["final_success_rate"]["n"] == 2


def test_resume_skips_done_seeds_and_continues_the_others(local_run, tmp_path, capsys):
    out = tmp_path / "r"
    shutil.copytree(local_run, out)
    # seed 1 as Ctrl-C leaves it at step 1024: its checkpoint, final model, card "interrupted"
    (out / "seed_1" / "checkpoints" / "ckpt_2048_steps.zip").unlink()
    c = card(out / "seed_1")
    c.update(status="interrupted", timesteps=1024, interrupted_by="SIGINT")
    (out / "seed_1" / "card.json").write_text(json.dumps(c))
    done_card = (out / "seed_0" / "card.json").read_text()
    done_model = (out / "seed_0" / "final_model.zip").stat().st_mtime_ns
    assert train("train_centralized", "--out", str(out), "--seeds", "0", "1", "--resume", *FAST) == 0
    said = capsys.readouterr().out
    assert "seed 0: done" in said and "skipped" in said
    assert (out / "seed_0" / "card.json").read_text() == done_card
    assert (out / "seed_0" / "final_model.zip").stat().st_mtime_ns == done_model
    c = card(out / "seed_1")
    assert c["status"] == "done" and c["timesteps"] >= 2048
    assert c["resumed_from"].endswith("seed_1/checkpoints/ckpt_1024_steps.zip")
    assert [r[0] for r in evals(out / "seed_1")] == ["1024", "2048"]
    summary = json.loads((out / "seeds.json").read_text())
    assert [r["status"] for r in summary["runs"]] == ["done", "done"]
    # everything done: nothing trains, the summary is rewritten
    (out / "seeds.json").unlink()
    assert train("train_centralized", "--out", str(out), "--seeds", "0", "1", "--resume", *FAST) == 0
    assert (out / "seeds.json").exists() and card(out / "seed_1")["timesteps"] == c["timesteps"]


BAD = [
    ("train_centralized", ["--seeds", "-1"], "--seeds", "integer >= 0"),
    ("train_centralized", ["--seeds", "0", "1", "1"], "--seeds", "integers >= 0"),
    ("train_centralized", ["--seeds", "two"], "--seeds", "integer >= 0"),
    ("train_centralized", ["--seeds", "1.5"], "--seeds", "integer >= 0"),
    ("train_centralized", ["--seeds", "1", "2", "--seed", "3"], "--seed", "not allowed with"),
    ("train_centralized", ["--seeds", "0", "1", "--resume"], "--resume", "no checkpoint"),
    ("train_centralized", ["--backend", "spark"], "--backend", "'local', 'ray'"),
    ("train_decentralized", ["--seeds", "3", "3"], "--seeds", "integers >= 0"),
    ("train_decentralized", ["--seed", "0", "--seeds", "1"], "--seed", "not allowed with"),
]


@pytest.mark.parametrize("module, args, flag, allowed", BAD, ids=[f"{m}:{' '.join(a)}" for m, a, _, _ in BAD])
def test_bad_seeds_exit_2_with_one_line(tmp_path, capsys, module, args, flag, allowed):
    out = tmp_path / "r"
    guard = ["--steps", "64", "--eval-episodes", "1"]  # should the flags pass after all: a short run, not a hang
    assert train(module, "--out", str(out), *guard, *args, "--no-progress") == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and flag in lines[0] and allowed in lines[0], lines
    assert not out.exists(), "created files before failing"


def test_ctrl_c_stops_the_current_seed_and_starts_no_other(tmp_path, capsys):
    out = tmp_path / "c"
    ckpt = out / "seed_0" / "checkpoints" / "ckpt_1024_steps.zip"

    def ctrl_c() -> None:  # once seed 0 is learning (its first checkpoint is written while it learns)
        t0 = time.time()
        while not ckpt.exists() and time.time() - t0 < 120:
            time.sleep(0.05)
        os.kill(os.getpid(), signal.SIGINT)

    threading.Thread(target=ctrl_c, daemon=True).start()
    args = ["--out", str(out), "--seeds", "0", "1", "--steps", "100000", *FAST[2:]]
    assert train("train_centralized", *args) == 130
    said = capsys.readouterr().out
    c = card(out / "seed_0")
    assert c["status"] == "interrupted" and c["interrupted_by"] == "SIGINT"
    assert (out / "seed_0" / f"checkpoints/ckpt_{c['timesteps']}_steps.zip").exists()
    assert (out / "seed_0" / "final_model.zip").exists()
    assert not (out / "seed_1").exists() and "not started: seed 1" in said
    summary = json.loads((out / "seeds.json").read_text())
    assert summary["interrupted_by"] == "SIGINT"
    assert [r["status"] for r in summary["runs"]] == ["interrupted", "not started"]
