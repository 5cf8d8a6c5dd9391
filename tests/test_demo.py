"""uam-demo as a user meets it: every controller flies (decentralized ones too, and a
user's own run), an episode nobody finishes reads cleanly, and a bad value exits 2
with one line naming the flag before anything is flown."""

import json
import os
import shutil

import pytest
from inprocess import run_main
from PIL import Image

from uam_baselines.controllers.registry import PRETRAINED
from uam_baselines.learn.ppo_centralized import CentralizedConfig, train_centralized


def demo(*args, warnings_as_errors=False, timeout=None):
    """uam-demo in this process (tests/inprocess.py); ``timeout`` is not used."""
    return run_main("demo", *args, errors=(RuntimeWarning,) if warnings_as_errors else ())


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A user's run folder from a tiny real training (card.json only, no best_model.json)."""
    out = tmp_path_factory.mktemp("runs") / "ppo_seed3"
    cfg = CentralizedConfig(
        total_timesteps=1024, n_steps=256, eval_freq=512, eval_episodes=2, checkpoint_freq=512, n_envs=1
    )
    train_centralized(cfg, out, progress_bar=False)
    return out


@pytest.fixture(scope="module")
def broken(tmp_path_factory):
    """A truncated policy zip (with its card) and a zip without any card."""
    d = tmp_path_factory.mktemp("broken")
    raw = (PRETRAINED / "ppo.zip").read_bytes()
    (d / "cut.zip").write_bytes(raw[: len(raw) // 2])
    shutil.copy(PRETRAINED / "ppo.json", d / "cut.json")
    (d / "alone").mkdir()
    shutil.copy(PRETRAINED / "ppo.zip", d / "alone" / "nocard.zip")
    (d / "ro").mkdir()
    return d


BAD = [
    (["--fps", "0"], "--fps", None),
    (["--fps", "-5"], "--fps", None),
    (["--fps", "ten"], "--fps", None),
    (["--seed", "-1"], "--seed", None),
    (["--out", "{d}/nowhere/replay.gif"], "--out", "nowhere"),
    (["--out", "/proc/version/replay.gif"], "--out", "/proc/version"),
    (["--out", "/proc/replay.gif"], "--out", "/proc"),
    (["--out", "{d}"], "--out", None),
    (["--out", "{d}/replay.png"], "--out", None),
    (["--controller", "nonexistent"], "--controller", "nonexistent"),
    (["--controller", "{d}/nowhere.zip"], "--controller", "nowhere.zip"),
    (["--controller", "{d}/cut.zip"], "--controller", "cut.zip"),
    (["--controller", "{d}/alone/nocard.zip"], "--controller", "nocard.zip"),
    (["--preset", "moon"], "--preset", None),
    (["--inter-arrival-mean", "-5"], "--inter-arrival-mean", None),
    (["--n-routes", "20"], "--n-routes", None),
]


@pytest.mark.parametrize("args, flag, names", BAD, ids=[" ".join(a) for a, _, _ in BAD])
def test_bad_value_exits_2_with_one_line_naming_the_flag(broken, tmp_path, args, flag, names):
    out = tmp_path / "replay.gif"
    args = [a.replace("{d}", str(broken)) for a in args]
    r = demo(*(["--out", out] if "--out" not in args else []), *args, timeout=60)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1, r.stderr
    assert flag in lines[0] and "Traceback" not in r.stderr
    if names:
        assert names in lines[0], lines[0]
    assert r.stdout == "" and not out.exists() and not list(broken.glob("*.gif"))


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root writes into read-only folders")
def test_unwritable_out_folder_exits_2(broken):
    ro = broken / "ro"
    ro.chmod(0o500)
    try:
        r = demo("--out", ro / "replay.gif", timeout=60)
    finally:
        ro.chmod(0o700)
    assert r.returncode == 2 and "--out" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("name", ["d2ma"])
def test_decentralized_demo_writes_a_gif(tmp_path, name):
    out = tmp_path / f"{name}.gif"
    r = demo("--controller", name, "--seed", 3, "--fps", 25, "--out", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert out.exists()
    with Image.open(out) as im:
        assert im.n_frames > 60 and im.size[0] >= 320
        assert im.info["duration"] == 40
    line = r.stdout.strip()
    assert line.startswith("D2MA: ") and "aircraft crossed" in line and str(out) in line


def test_run_folders_best_model_flies_in_the_demo(run, tmp_path):
    assert (run / "card.json").exists() and not (run / "best_model.json").exists()
    out = tmp_path / "mine.gif"
    r = demo("--controller", run / "best_model.zip", "--out", out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert out.exists() and r.stdout.startswith("ppo_seed3: ")
    card = json.loads((run / "card.json").read_text())
    assert card["kind"] == "centralized"


@pytest.mark.parametrize(
    "args",
    [
        ["--controller", "none", "--seed", "0"],  # the first aircraft collide before anyone leaves
        ["--controller", "d2ma", "--inter-arrival-mean", "3", "--n-routes", "1"],  # heavy traffic
    ],
    ids=["collision-before-anyone-crossed", "decentralized-heavy-traffic"],
)
def test_episode_nobody_finishes_reads_cleanly(tmp_path, args):
    out = tmp_path / "c.gif"
    r = demo(*args, "--out", out, warnings_as_errors=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "collision" in r.stdout and "0/10 aircraft crossed;" in r.stdout
    assert "nan" not in r.stdout.lower() and "Warning" not in r.stderr
    assert out.exists()
