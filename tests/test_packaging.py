"""The built wheel, installed into a fresh venv outside the checkout, runs the main job.

The project comes from the wheel only; its dependencies (torch, SB3, ...) are
borrowed from the running environment through a path entry, so the test needs
no downloads. The working folder is a temporary one, so nothing of the
checkout can be imported by accident.
"""

import shutil
import subprocess
import sys
import sysconfig
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    src = tmp_path_factory.mktemp("src") / "uam"
    files = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if files.returncode != 0:
        pytest.skip("not a git checkout")
    for rel in files.stdout.split():
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    dist = tmp_path_factory.mktemp("dist")
    r = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(src)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (whl,) = dist.glob("*.whl")
    return whl


def test_wheel_has_unique_names_and_package_data(wheel):
    assert wheel.name.startswith("uam_merge-")
    names = zipfile.ZipFile(wheel).namelist()
    top = {n.split("/")[0] for n in names if not n.split("/")[0].endswith((".dist-info", ".data"))}
    assert top == {"uam", "uam_baselines", "uam_scripts"}, top
    for stem in ("ppo", "ppo_masked", "d2ma", "d2mav_a"):
        for ext in ("zip", "json", "evaluations.csv"):
            assert f"uam_baselines/pretrained/{stem}.{ext}" in names, (stem, ext)
    assert "uam_baselines/report/replay.html" in names  # the replay page's player
    entry = zipfile.ZipFile(wheel).read(next(n for n in names if n.endswith("entry_points.txt"))).decode()
    assert "uam-compare = uam_scripts.compare:main" in entry


def test_wheel_in_fresh_venv_runs_compare_quick(wheel, tmp_path):
    env_dir = tmp_path / "venv"
    venv.create(env_dir, with_pip=False)  # installed into by this environment's pip (--python): no ensurepip
    py = env_dir / "bin" / "python"
    r = subprocess.run(
        [sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index", str(wheel)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    site = Path(
        subprocess.run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    # the dependencies of the running environment, not the project (its editable hook is not processed)
    (site / "_deps_from_test.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    scripts = env_dir / "bin"
    work = tmp_path / "elsewhere"
    work.mkdir()
    where = subprocess.run(
        [
            str(py),
            "-c",
            "import uam, uam_baselines.controllers.registry as z; print(uam.__file__); print(z.PRETRAINED)",
        ],
        capture_output=True,
        text=True,
        cwd=work,
    )
    assert where.returncode == 0, where.stderr
    for line in where.stdout.split():
        assert line.startswith(str(site)), where.stdout  # from the wheel, not the checkout
    r = subprocess.run(
        [str(scripts / "uam-compare"), "--quick", "--no-progress", "--controllers", "fcfs", "ppo", "d2mav-a"]
        + ["--workers", "1"],  # one process compiles the installed copy's kernels, not each worker
        capture_output=True,
        text=True,
        cwd=work,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert (work / "out" / "compare_quick" / "summary.md").exists()
    assert "PPO (paper)" in r.stdout and "D2MAV-A" in r.stdout
    assert not (work / "out" / "compare").exists()
