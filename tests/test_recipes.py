"""Named training recipes: --recipe sets defaults that explicit flags override."""

import subprocess
import sys

import pytest

pytest.importorskip("stable_baselines3")

from uam_baselines.cli import training_parser  # noqa: E402
from uam_baselines.learn.ppo_centralized import RECIPES, CentralizedConfig  # noqa: E402


def test_recipe_fast_sets_defaults_and_flags_override(tmp_path):
    _, _, cfg = training_parser("doc", CentralizedConfig, ["--out", str(tmp_path / "a"), "--recipe", "fast"])
    for k, v in RECIPES["fast"].items():
        assert getattr(cfg, k) == v, k
    _, _, cfg = training_parser(
        "doc", CentralizedConfig, ["--out", str(tmp_path / "b"), "--recipe", "fast", "--n-envs", "8", "--masked"]
    )
    assert cfg.n_envs == 8 and cfg.vec_env == "batched" and cfg.masked
    _, _, paper = training_parser("doc", CentralizedConfig, ["--out", str(tmp_path / "c"), "--recipe", "paper"])
    assert paper == CentralizedConfig()


def test_bad_recipe_is_a_one_line_error(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "uam_scripts.train_centralized", "--out", str(tmp_path / "x"), "--recipe", "quick"],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert "--recipe" in r.stderr and "fast" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()
