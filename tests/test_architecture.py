"""Dependencies point one way: the numpy core knows no RL API; the envs know no torch."""

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("module", ["params", "scenario", "core", "_kernels", "local", "metrics"])
def test_core_modules_know_no_rl_api(module):
    found = imports(ROOT / "uam" / f"{module}.py")
    assert not found & {"gymnasium", "pettingzoo", "torch", "stable_baselines3", "sb3_contrib", "supersuit"}


def test_env_package_knows_no_torch():
    for path in (ROOT / "uam").glob("*.py"):
        assert not imports(path) & {
            "torch",
            "stable_baselines3",
            "sb3_contrib",
            "supersuit",
            "baselines",
            "uam_baselines",
        }, path


def test_import_uam_loads_no_learning_stack():
    code = (
        "import sys, uam, gymnasium; gymnasium.make('uam/Merge-v0'); "
        "bad = [m for m in ('torch', 'stable_baselines3', 'supersuit', 'matplotlib') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout + r.stderr


def test_ruff_clean():
    ruff = pytest.importorskip("ruff")
    r = subprocess.run([sys.executable, "-m", "ruff", "check", str(ROOT)], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-3000:]
    assert ruff


def _private_uses(path: Path) -> list[str]:
    """``obj._name`` on anything but ``self``/``cls``, and ``from uam.x import _name``, in a file."""
    tree = ast.parse(path.read_text())
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__"):
            if not (isinstance(node.value, ast.Name) and node.value.id in ("self", "cls")):
                out.append(f"{path.name}:{node.lineno} .{node.attr}")
        elif isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("uam"):
            # the package's own compiled-loops module is private to the package, not to a module
            names = [a.name for a in node.names if a.name.startswith("_") and a.name != "_kernels"]
            out += [f"{path.name}:{node.lineno} import {n}" for n in names]
    return out


def test_no_module_of_uam_uses_another_objects_private_members():
    found = [u for path in sorted((ROOT / "uam").glob("*.py")) for u in _private_uses(path)]
    assert not found, found


def test_the_private_use_check_can_fail(tmp_path):
    bad = tmp_path / "bad.py"
    bad.write_text("from uam.core import _x\n\ndef f(env):\n    return env._sim, self._ok\n")
    assert _private_uses(bad) == ["bad.py:1 import _x", "bad.py:4 ._sim"]
