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


# -- the project's own import graph -------------------------------------------------------------

PACKAGES = {"uam": ROOT / "uam", "uam_baselines": ROOT / "baselines" / "uam_baselines"}
PACKAGES["uam_scripts"] = ROOT / "scripts" / "uam_scripts"

LEAVES = ("uam_baselines.signals", "uam_baselines.flags", "uam_baselines.progress")
LAYERS: dict[str, set[str]] = {
    # unit: the units it may import (docs/design.md, "Layers"); imports inside a unit are free
    "uam": set(),
    "uam_baselines": set(),  # the package's __init__: a docstring
    **{leaf: set() for leaf in LEAVES},
    "uam_baselines.policies": {"uam"},
    "uam_baselines.controllers": {"uam", "uam_baselines.policies"},
    "uam_baselines.evaluation": {
        "uam",
        "uam_baselines.progress",
        "uam_baselines.policies",
        "uam_baselines.controllers",
        "uam_baselines.integrations",  # the BlueSky simulator (integrations/bluesky_sim.py)
    },
    "uam_baselines.learn": {
        "uam",
        *LEAVES,
        "uam_baselines.policies",
        "uam_baselines.controllers",
        "uam_baselines.evaluation",
        "uam_baselines.integrations",  # the RLlib trainer flies the RLlib adapter
    },
    "uam_baselines.integrations": {"uam"},
    "uam_baselines.report": {
        "uam",
        *LEAVES,
        "uam_baselines.policies",
        "uam_baselines.controllers",
        "uam_baselines.evaluation",
        "uam_baselines.learn",
    },
    "uam_baselines.cli": {
        "uam",
        *LEAVES,
        "uam_baselines.policies",
        "uam_baselines.controllers",
        "uam_baselines.evaluation",
        "uam_baselines.learn",
    },
    "uam_scripts": {"uam", "uam_baselines", *(u for u in ("uam_baselines.cli",)), *LEAVES}
    | {f"uam_baselines.{p}" for p in ("policies", "controllers", "evaluation", "learn", "integrations", "report")},
}

OPTIONAL = {"torch", "stable_baselines3", "sb3_contrib", "supersuit", "tqdm", "scipy", "matplotlib", "PIL", "ray"}
OPTIONAL |= {"numba", "rich", "tensorboard", "bluesky", "openap"}
"""Optional dependencies (the extras of pyproject.toml): the only modules a function may import."""


def project_modules() -> dict[str, Path]:
    """Every module of uam, uam_baselines and uam_scripts by its import name."""
    out = {}
    for top, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = [top, *path.relative_to(folder).with_suffix("").parts]
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = project_modules()


def _imported(module: str, path: Path, node: ast.AST) -> list[str]:
    """The absolute names an import statement imports (``from a import b``: ``a.b`` if that is a module)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:
        pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
        for _ in range(node.level - 1):
            pkg = pkg.rpartition(".")[0]
        base = f"{pkg}.{base}" if base else pkg
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]


def _project(name: str) -> str | None:
    """The project module ``name`` is (or is in), or None for a third-party or standard module."""
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> tuple[dict[str, set[str]], dict[str, list[tuple[str, int, str]]]]:
    """Project module -> the project modules it imports (at the top or inside a function), and
    project module -> its function-local imports ``(name, line, kind)``."""
    edges: dict[str, set[str]] = {}
    local: dict[str, list[tuple[str, int, str]]] = {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        top = set(tree.body)
        edges[module] = set()
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for name in _imported(module, path, node):
                target = _project(name)
                if target is not None and target != module:
                    edges[module].add(target)
                if node not in top:
                    local.setdefault(module, []).append((name, node.lineno, "project" if target else "external"))
    return edges, local


def unit(module: str) -> str:
    """The layer of ``module``: the longest key of :data:`LAYERS` it is in."""
    return max((u for u in LAYERS if module == u or module.startswith(u + ".")), key=len)


def find_cycles(edges: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(edges.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def needs_optional(edges: dict[str, set[str]]) -> set[str]:
    """The project modules whose top-level imports (directly or through other project modules)
    include an optional dependency: importing one is importing that dependency."""
    direct = set()
    top_edges: dict[str, set[str]] = {}
    for module, path in MODULES.items():
        tree = ast.parse(path.read_text())
        top_edges[module] = set()
        for node in tree.body:
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for name in _imported(module, path, node):
                    target = _project(name)
                    if target is None and name.split(".")[0] in OPTIONAL:
                        direct.add(module)
                    elif target is not None and target != module:
                        top_edges[module].add(target)
    heavy = set(direct)
    grew = True
    while grew:
        grew = False
        for module, targets in top_edges.items():
            if module not in heavy and targets & heavy:
                heavy.add(module)
                grew = True
    return heavy


def test_every_project_module_is_in_a_layer():
    for module in MODULES:
        assert unit(module) in LAYERS, module


def test_layers_import_only_layers_below():
    edges, _ = import_graph()
    bad = []
    for module, targets in edges.items():
        for target in targets:
            u, v = unit(module), unit(target)
            if u != v and v not in LAYERS[u]:
                bad.append(f"{module} -> {target} ({u} may import {sorted(LAYERS[u]) or 'nothing of the project'})")
    assert not bad, "\n".join(sorted(bad))


def test_no_import_cycles():
    edges, _ = import_graph()
    cycles = find_cycles(edges)
    assert not cycles, "import cycles (function-local imports included): " + "; ".join(" <-> ".join(c) for c in cycles)


def test_function_local_imports_are_of_optional_dependencies():
    """A function may import an optional dependency (the extras: torch, SB3, matplotlib, Ray, ...)
    or a project module that imports one at its top; everything else is imported at the top."""
    edges, local = import_graph()
    heavy = needs_optional(edges)
    bad = []
    for module, found in local.items():
        if not module.startswith(("uam_baselines", "uam_scripts")):
            continue  # uam (no extras but numba and the render ones) has its own rules above
        for name, line, kind in found:
            ok = _project(name) in heavy if kind == "project" else name.split(".")[0] in OPTIONAL
            if not ok:
                bad.append(f"{MODULES[module].relative_to(ROOT)}:{line}: import of {name} inside a function")
    assert not bad, "\n".join(bad)


def test_the_checks_catch_what_they_check():
    """The graph checks fail on a violation (they are not vacuous)."""
    assert find_cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert find_cycles({"a": {"b"}, "b": set()}) == []
    edges, local = import_graph()
    assert "uam_baselines.controllers.registry" in edges["uam_baselines.evaluation.runner"]
    assert unit("uam_baselines.learn.seeds") == "uam_baselines.learn" and unit("uam.core") == "uam"
    assert "uam_baselines.learn" not in LAYERS["uam_baselines.evaluation"]
    heavy = needs_optional(edges)
    assert "uam_baselines.policies.slots" in heavy and "uam_baselines.controllers.registry" not in heavy


def test_no_module_uses_another_modules_private_names():
    """``from <project module> import _name`` and ``<imported project module>._name`` are refused in
    uam_baselines and uam_scripts (a name another module needs is public)."""
    bad = []
    for module, path in MODULES.items():
        if not module.startswith(("uam_baselines", "uam_scripts")):
            continue
        tree = ast.parse(path.read_text())
        aliases = set()
        for node in ast.walk(tree):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                for name, a in zip(_imported(module, path, node), node.names):
                    if _project(name) is None:
                        continue
                    if a.name.startswith("_") and not a.name.startswith("__"):
                        bad.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {a.name}")
                    if _project(name) == name:
                        aliases.add(a.asname or a.name.split(".")[0])
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in aliases:
                if node.attr.startswith("_") and not node.attr.startswith("__"):
                    bad.append(f"{path.relative_to(ROOT)}:{node.lineno} uses {node.value.id}.{node.attr}")
    assert not bad, "\n".join(bad)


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
