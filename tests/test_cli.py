"""The command-line tools as a user meets them: bad values, Ctrl-C, resuming, help."""

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from uam_baselines.cli import add_traffic_args
from uam_baselines.flags import Parser, add_config_args
from uam_baselines.learn.ppo_centralized import CentralizedConfig
from uam_baselines.learn.ppo_decentralized import DecentralizedConfig

SHORT = [
    "--n-steps",
    "512",
    "--batch-size",  # a short run's few large minibatches: what these tests check is not the recipe
    "512",
    "--eval-freq",
    "2048",
    "--eval-episodes",
    "4",
    "--checkpoint-freq",
    "2048",
    "--no-progress",
]


def cli(module, *args, timeout=120, cwd=None):
    return subprocess.run(
        [sys.executable, "-m", f"uam_scripts.{module}", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
    )


def strict_json(path: Path) -> dict:
    def refuse(c):
        raise ValueError(f"{path} holds {c}, which is not JSON")

    return json.loads(Path(path).read_text(), parse_constant=refuse)


BAD = [
    ("compare", ["--reference", "nonexistent"], "--reference"),
    ("compare", ["--workers", "-3"], "--workers"),
    ("compare", ["--workers", "0"], "--workers"),
    ("compare", ["--seed", "-1"], "--seed"),
    ("compare", ["--episodes", "0"], "--episodes"),
    ("compare", ["--n-routes", "20"], "--n-routes"),
    ("compare", ["--inter-arrival-mean", "-5"], "--inter-arrival-mean"),
    ("compare", ["--out", "/proc/version/x"], "--out"),
    ("compare", ["--policy", "nowhere.zip"], "--policy"),
    ("compare", ["--policy", "a.zip", "--label", "x", "y"], "--label"),
    ("compare", ["--preset", "moon"], "--preset"),
    ("experiments", ["--workers", "-3"], "--workers"),
    ("experiments", ["--seed", "-1"], "--seed"),
    ("experiments", ["--out", "/proc/version/x"], "--out"),
    ("experiments", ["--training-log", "ppo", "nowhere.csv"], "--training-log"),
    ("train_centralized", ["--out", "{tmp}/r", "--seed", "-1"], "--seed"),
    ("train_centralized", ["--out", "{tmp}/r", "--steps", "0"], "--steps"),
    ("train_centralized", ["--out", "{tmp}/r", "--gamma", "1.5"], "--gamma"),
    ("train_centralized", ["--out", "{tmp}/r", "--n-routes", "20"], "--n-routes"),
    ("train_centralized", ["--out", "{tmp}/r", "--env-kwargs", '{"n_aircraft": 5}'], "--env-kwargs"),
    ("train_centralized", ["--out", "{tmp}/r", "--env-kwargs", '{"warp": 1}'], "--env-kwargs"),
    ("train_centralized", ["--out", "{tmp}/r", "--env-kwargs", "{not json"], "--env-kwargs"),
    ("train_centralized", ["--out", "/proc/version/x"], "--out"),
    ("train_centralized", ["--out", "{tmp}/r", "--resume"], "--resume"),
    ("train_decentralized", ["--out", "{tmp}/r", "--command-penalty", "1"], "--command-penalty"),
    ("train_decentralized", ["--out", "{tmp}/r", "--k-intruders", "0"], "--k-intruders"),
    ("train_decentralized", ["--out", "{tmp}/r", "--n-routes", "0"], "--n-routes"),
    ("train_decentralized", ["--out", "{tmp}/r", "--variant", "d3"], "--variant"),
]


@pytest.mark.parametrize("module, args, flag", BAD, ids=[f"{m}:{' '.join(a)}" for m, a, _ in BAD])
def test_bad_value_exits_2_with_one_line_before_any_work(tmp_path, monkeypatch, capsys, module, args, flag):
    # in-process (the same main() the console script calls): an exception other than
    # SystemExit, i.e. a traceback for the user, fails the test
    import importlib

    main = importlib.import_module(f"uam_scripts.{module}").main
    monkeypatch.chdir(tmp_path)
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    with pytest.raises(SystemExit) as e:
        main([*args, "--no-progress"])
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert e.value.code == 2, err[-2000:]
    assert len(lines) == 1 and flag in lines[0], err
    assert not (tmp_path / "r").exists() and not (tmp_path / "out").exists(), "created files before failing"


def test_bad_value_from_the_console_script(tmp_path):
    r = cli("compare", "--reference", "nonexistent", "--no-progress", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--reference" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def _parser(cls):
    p = Parser("x")
    add_traffic_args(p)
    add_config_args(p, cls)
    return p


@pytest.mark.parametrize("cls", [CentralizedConfig, DecentralizedConfig])
def test_every_config_field_is_a_flag_with_help_and_default(cls):
    from dataclasses import fields

    p = _parser(cls)
    dests = {a.dest: a for a in p._actions}
    for f in fields(cls):
        if f.name == "traffic":  # the traffic flags build it
            continue
        assert f.name in dests, f"{cls.__name__}.{f.name} has no flag"
        assert dests[f.name].help, f.name
    text = p.format_help()
    assert "(default: 50000)" in text or "(default: 100000)" in text  # checkpoint interval is stated
    defaults = p.parse_args([])
    ref = cls()
    for f in fields(cls):
        if f.name != "traffic":
            assert getattr(defaults, f.name) == getattr(ref, f.name), f.name


def test_decentralized_trainer_takes_traffic_options(tmp_path):
    out = tmp_path / "run"
    r = cli(
        "train_decentralized",
        "--out",
        str(out),
        "--steps",
        "2048",
        "--inter-arrival-mean",
        "12",
        "--n-routes",
        "4",
        "--n-steps",
        "64",
        "--batch-size",
        "256",
        "--eval-freq",
        "2048",
        "--eval-episodes",
        "2",
        "--no-progress",
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"training into {out}" in r.stdout
    traffic = strict_json(out / "card.json")["recipe"]["traffic"]
    assert traffic["inter_arrival_mean"] == 12 and traffic["n_routes_choices"] == [4]


def _wait_for(path: Path, timeout: float, proc) -> None:
    t0 = time.time()
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() - t0 < timeout, f"{path} never appeared"
        time.sleep(0.2)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_saves_then_resume_runs_to_the_end(tmp_path, sig):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "uam_scripts.train_centralized", "--out", str(out), "--steps", "8192", *SHORT]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(out / "checkpoints" / "ckpt_2048_steps.zip", 120, proc)
    proc.send_signal(sig)  # the trainer installs its own handlers, so this works even where SIGINT was ignored
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 128 + sig, stderr[-3000:]
    assert "Traceback" not in stderr
    card = strict_json(out / "card.json")
    assert card["status"] == "interrupted"
    n = card["timesteps"]
    assert 2048 <= n < 8192
    saved = out / "checkpoints" / f"ckpt_{n}_steps.zip"
    assert saved.exists() and (out / "final_model.zip").exists()
    assert str(saved) in stdout
    wall1 = card["wall_time_s"]
    assert wall1 > 0
    if sig != signal.SIGINT:
        return  # resuming is the same after either signal
    r = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    card = strict_json(out / "card.json")
    assert card["status"] == "done" and card["timesteps"] >= 8192
    assert card["resumed_from"] == str(saved)
    assert card["wall_time_s"] > wall1  # adds up over segments
    assert not list(out.rglob(".*.tmp")), "temporary files left behind"


def _alive(pgid: int) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


@pytest.mark.parametrize("module", ["compare", "experiments"])
def test_ctrl_c_stops_the_pool_without_traceback_or_orphans(tmp_path, module):
    args = ["--out", str(tmp_path / "o"), "--workers", "2"]
    args += ["--episodes", "20000"] if module == "compare" else []
    proc = subprocess.Popen(
        [sys.executable, "-m", f"uam_scripts.{module}", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal's job
        # a shell that started this suite in the background ignores SIGINT for its children;
        # a terminal's foreground job does not
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    pgid = os.getpgid(proc.pid)
    try:
        buf = ""
        t0 = time.time()
        while "ep/s" not in buf and " 0/" not in buf:  # the progress bar has started: workers are busy
            buf += os.read(proc.stderr.fileno(), 4096).decode(errors="replace")
            assert time.time() - t0 < 120 and proc.poll() is None, buf
        time.sleep(2)
        os.killpg(pgid, signal.SIGINT)  # what Ctrl-C does: the whole foreground group
        _, stderr = proc.communicate(timeout=60)
        stderr = buf + stderr
        assert proc.returncode == 130, stderr[-3000:]
        assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr[-3000:]
        t0 = time.time()
        while _alive(pgid) and time.time() - t0 < 20:
            time.sleep(0.2)
        assert not _alive(pgid), "worker processes outlived the command"
    finally:
        if _alive(pgid):
            os.killpg(pgid, signal.SIGKILL)


# -- abbreviations ------------------------------------------------------------------------------


def console_scripts() -> dict[str, str]:
    """``name -> "module:function"`` of every command pyproject.toml installs."""
    text = (Path(__file__).resolve().parents[1] / "pyproject.toml").read_text()
    section = text.split("[project.scripts]", 1)[1].split("\n[", 1)[0]
    return dict(re.findall(r'^([\w-]+)\s*=\s*"([\w.:]+)"', section, flags=re.M))


ABBREVIATIONS = {
    # command: (a flag's full name, an abbreviation of it, a value the flag refuses). The value is
    # bad so that, were the abbreviation read as the flag, the command would stop there too (the
    # full name's line shows it does) instead of flying, training or benchmarking anything.
    "uam-demo": ("--blocked-share", "--blocked-sh", "2"),
    "uam-compare": ("--episodes", "--episode", "0"),
    "uam-experiments": ("--workers", "--work", "0"),
    "uam-bench": ("--ppo-steps", "--ppo-step", "0"),
    "uam-capacity": ("--max-delay", "--max-del", "0"),
    "uam-train-centralized": ("--steps", "--ste", "0"),
    "uam-train-decentralized": ("--k-intruders", "--k-intr", "0"),
    "uam-train-imitation": ("--inter-arrival-mean", "--inter-arr", "-5"),
    "uam-measure-vehicles": ("--altitude-ft", "--altitude", "0"),
}


def test_every_installed_command_has_an_abbreviation_case():
    assert set(ABBREVIATIONS) == set(console_scripts())


@pytest.mark.parametrize("command", sorted(ABBREVIATIONS))
def test_every_installed_command_refuses_an_abbreviated_flag(tmp_path, monkeypatch, capsys, command):
    # in-process, through the function the console script calls
    import importlib

    module, func = console_scripts()[command].split(":")
    main = getattr(importlib.import_module(module), func)
    full, short, bad = ABBREVIATIONS[command]
    monkeypatch.chdir(tmp_path)
    rest = ["--out", str(tmp_path / "r")] if command.startswith("uam-train") else []
    for flag, says in ((full, full), (short, f"unrecognized arguments: {short} {bad}")):
        with pytest.raises(SystemExit) as e:
            main([flag, bad, *rest])
        err = capsys.readouterr().err
        assert e.value.code == 2, err[-2000:]
        assert len(err.strip().splitlines()) == 1 and says in err, err
    assert not (tmp_path / "r").exists() and not (tmp_path / "out").exists()
