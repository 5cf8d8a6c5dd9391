"""The documentation site (``mkdocs.yml``, ``docs/``): every ``python`` block of its pages runs,
and ``mkdocs build --strict`` passes (no broken link, no missing reference, no docstring warning).
Also: every field of the parameter dataclasses has its row on its env page, and every flag the
pages give a command is one of that command's flags.

A page's blocks run in order in one namespace (a block may use what an earlier block of its page
defined), in a temporary working folder. A block that must not run (a long training, say) has
``<!-- no-test: why -->`` on the line before its fence; every such block is listed in
:data:`NOT_RUN`, so a new one is a visible change here, and it is still compiled. Keep them few.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import subprocess
import sys
from dataclasses import dataclass, fields
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
FENCE = re.compile(r"^```(?:python|py)\s*$")
MARKER = re.compile(r"^<!--\s*no-test\b:?\s*(.*?)\s*-->\s*$")

NOT_RUN = {
    (
        "training.md",
        "from uam_baselines.learn.ppo_centralized import CentralizedConfig, train_centralized",
    ): "trains the paper's 3M steps",
    ("bluesky.md", "import numpy as np"): "needs BlueSky (the bluesky extra), which the docs venv has not",
    ("bluesky.md", "from dataclasses import replace"): "needs BlueSky (the bluesky extra)",
}
"""The blocks marked ``<!-- no-test -->``: (page, first line of the block) -> why it does not run."""


@dataclass(frozen=True)
class Block:
    page: str  # relative to docs/
    line: int  # of the first code line, 1-based
    code: str
    skip: str | None  # the marker's reason, or None when the block runs

    @property
    def where(self) -> str:
        return f"docs/{self.page}:{self.line}"


def python_blocks(text: str, page: str) -> list[Block]:
    """The ``python`` fences of a Markdown page, with their ``no-test`` markers."""
    lines = text.splitlines()
    out, i = [], 0
    while i < len(lines):
        if FENCE.match(lines[i]):
            prev = next((lines[j] for j in range(i - 1, -1, -1) if lines[j].strip()), "")
            m = MARKER.match(prev.strip())
            start = i + 1
            i += 1
            while i < len(lines) and not lines[i].startswith("```"):
                i += 1
            assert i < len(lines), f"docs/{page}:{start}: a python block that is never closed"
            skip = (m.group(1) or "marked") if m else None
            out.append(Block(page, start + 1, "\n".join(lines[start:i]) + "\n", skip))
        i += 1
    return out


PAGES = sorted(p.relative_to(DOCS).as_posix() for p in DOCS.rglob("*.md"))
BLOCKS = {page: python_blocks((DOCS / page).read_text(encoding="utf-8"), page) for page in PAGES}
RUN_PAGES = [page for page, blocks in BLOCKS.items() if any(b.skip is None for b in blocks)]
SKIPPED = [b for blocks in BLOCKS.values() for b in blocks if b.skip is not None]


def test_the_parser_finds_blocks_and_markers():
    text = "intro\n```python\nx = 1\n```\n\n<!-- no-test: too long -->\n\n"
    text += "```python\ny = 2\nz = 3\n```\n```bash\nls\n```\n"
    a, b = python_blocks(text, "t.md")
    assert (a.line, a.code, a.skip) == (3, "x = 1\n", None)
    assert (b.line, b.code, b.skip) == (9, "y = 2\nz = 3\n", "too long")


def test_the_pages_have_python_blocks():
    indented = [
        f"docs/{page}" for page in PAGES if re.search(r"^[ \t>]+```(?:python|py)\s*$", (DOCS / page).read_text(), re.M)
    ]
    assert not indented, f"python blocks must start at the margin to be run: {indented}"
    assert len(RUN_PAGES) >= 6, RUN_PAGES
    assert sum(len(b) for b in BLOCKS.values()) >= 15


def test_every_skipped_block_is_listed():
    marked = {(b.page, b.code.splitlines()[0]): b.skip for b in SKIPPED}
    assert set(marked) == set(NOT_RUN), (
        "the blocks marked <!-- no-test --> and NOT_RUN disagree: "
        f"marked but not listed {sorted(set(marked) - set(NOT_RUN))}, listed but not marked "
        f"{sorted(set(NOT_RUN) - set(marked))}"
    )


@pytest.mark.parametrize("block", SKIPPED, ids=[b.where for b in SKIPPED])
def test_skipped_block(block):
    compile(block.code, block.where, "exec")  # it does not run, but it parses
    pytest.skip(f"{block.where} not run: {block.skip}")


@pytest.mark.parametrize("page", RUN_PAGES)
def test_page_blocks_run(page, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # whatever a block writes lands here
    monkeypatch.setenv("MPLBACKEND", "Agg")
    namespace: dict = {"__name__": f"docs_{page}"}
    for block in BLOCKS[page]:
        if block.skip is not None:
            continue
        try:
            exec(compile(block.code, block.where, "exec"), namespace)
        except Exception as e:  # name the block: the traceback's file is docs/<page>:<line>
            raise AssertionError(f"the python block at {block.where} fails: {type(e).__name__}: {e}") from e


def test_every_option_is_on_its_env_page():
    """The env pages list every field of the parameter dataclasses and every observation."""
    from uam.params import LocalRewardParams, RewardParams, SectorParams, StreamParams, TrafficParams
    from uam.step import OBSERVATIONS

    pages = {
        "envs/merge.md": [SectorParams, TrafficParams, RewardParams],
        "envs/merge-stream.md": [StreamParams],
        "envs/parallel.md": [LocalRewardParams],
    }
    for page, classes in pages.items():
        text = (DOCS / page).read_text(encoding="utf-8")
        missing = [f"{c.__name__}.{f.name}" for c in classes for f in fields(c) if f"| `{f.name}` |" not in text]
        assert not missing, f"docs/{page} has no table row for {missing}"
    text = (DOCS / "envs/merge.md").read_text(encoding="utf-8")
    assert not [o for o in OBSERVATIONS if f'`"{o}"`' not in text]


COMMANDS = {
    "uam-bench": "bench",
    "uam-capacity": "capacity",
    "uam-compare": "compare",
    "uam-demo": "demo",
    "uam-experiments": "experiments",
    "uam-train-centralized": "train_centralized",
    "uam-train-decentralized": "train_decentralized",
    "uam-train-imitation": "train_imitation",
    "python -m uam_scripts.ship": "ship",
}
"""The commands the pages show (``[project.scripts]``), and their modules under ``uam_scripts``."""


def command_flags() -> dict[str, set[str]]:
    """Per command, the ``--flags`` the pages and the README give it (in ``bash`` blocks and in
    inline code)."""
    texts = [(DOCS / page).read_text(encoding="utf-8") for page in PAGES] + [(ROOT / "README.md").read_text()]
    used: dict[str, set[str]] = {}
    for text in texts:
        shell = [b.replace("\\\n", " ") for b in re.findall(r"^```bash\n(.*?)^```", text, re.S | re.M)]
        prose = re.sub(r"^```.*?^```", "", text, flags=re.S | re.M)
        inline = [c.replace("\n", " ") for c in re.findall(r"`([^`]+)`", prose)]
        lines = [ln.split("#")[0] for b in shell for ln in b.splitlines()] + inline
        for line in lines:
            for part in re.split(r"&&|;|\|", line):
                part = part.strip()
                for cmd, module in COMMANDS.items():
                    if part == cmd or part.startswith(cmd + " "):
                        flags = {t.split("=")[0] for t in part.split() if t.startswith("--") and t != "--"}
                        used.setdefault(module, set()).update(flags)
    return used


FLAGS = command_flags()


def test_the_pages_show_the_commands():
    assert {"compare", "train_centralized", "train_imitation", "capacity"} <= set(FLAGS), sorted(FLAGS)


@pytest.mark.parametrize("module", sorted(FLAGS))
def test_command_flags_exist(module, capsys):
    """Every flag a page gives a command is one of its flags (its ``--help``)."""
    main = importlib.import_module(f"uam_scripts.{module}").main
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    helptext = capsys.readouterr().out
    missing = sorted(f for f in FLAGS[module] if not re.search(re.escape(f) + r"(?![\w-])", helptext))
    assert not missing, f"uam_scripts.{module} has no {missing} (used on the pages)"


MKDOCS = ("mkdocs", "material", "mkdocstrings", "mkdocstrings_handlers")  # mkdocs-material; [python]'s handler


@pytest.mark.skipif(
    any(importlib.util.find_spec(m) is None for m in MKDOCS),
    reason="mkdocs, mkdocs-material or mkdocstrings[python] is not installed (the `docs` extra: pip install '.[docs]')",
)
def test_mkdocs_build_strict(tmp_path):
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}  # Material's banner about MkDocs 2.0, not a warning of ours
    r = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-6000:]
    for page in ("index.html", "envs/merge/index.html", "api/uam/index.html"):
        assert (tmp_path / "site" / page).is_file(), page
    # the docstrings' Sphinx roles became links (docs/_ext/griffe_roles.py), not literal text
    assert ":class:" not in (tmp_path / "site" / "api/uam/index.html").read_text(encoding="utf-8")
