"""Controllers by name: the rules, the shipped policies, or a policy file.

A policy file is a ``.zip`` with its card: ``<name>.json`` beside it (shipped
policies), else the run's ``card.json`` (a trainer's ``RUN/best_model.zip``,
``RUN/final_model.zip`` and ``RUN/checkpoints/ckpt_<N>_steps.zip``). It is loaded
as data, never as code (:mod:`uam_baselines.policy_io`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import NamedTuple

from uam_baselines.rules import FCFS, MVP, FCFSBlockage, NoAction

from uam.params import check

__all__ = [
    "PRETRAINED",
    "CONTROLLERS",
    "DEFAULT_COMPARISON",
    "make_controller",
    "load_policy",
    "policy_label",
    "pretrained_path",
]

PRETRAINED = Path(__file__).resolve().parent / "pretrained"


class Entry(NamedTuple):
    """A controller of the registry."""

    display: str
    """Name in tables and plots."""
    kind: str
    """``"rule"`` or ``"policy"`` (a shipped file)."""
    stem: str | None
    """File stem under ``pretrained/`` for a policy."""


CONTROLLERS = {
    "none": Entry("NoAction", "rule", None),
    "fcfs": Entry("FCFS", "rule", None),
    "mvp": Entry("MVP", "rule", None),
    "fcfs-blockage": Entry("FCFS-blockage", "rule", None),
    "ppo": Entry("PPO (paper)", "policy", "ppo"),
    "masked": Entry("Masked PPO", "policy", "ppo_masked"),
    "fast": Entry("Masked PPO (fast recipe)", "policy", "ppo_fast"),
    "robust": Entry("Robust (DAgger, attention)", "policy", "robust"),
    "stream": Entry("Stream (DAgger, equivariant)", "policy", "stream"),
    "stream-mlp": Entry("Stream MLP (DAgger)", "policy", "stream_mlp"),
    "d2ma": Entry("D2MA", "policy", "d2ma"),
    "d2mav-a": Entry("D2MAV-A", "policy", "d2mav_a"),
}
DEFAULT_COMPARISON = [
    "none",
    "fcfs",
    "mvp",
    "fcfs-blockage",
    "ppo",
    "masked",
    "fast",
    "robust",
    "stream",
    "d2ma",
    "d2mav-a",
]
_RULES = {"none": NoAction, "fcfs": FCFS, "mvp": MVP, "fcfs-blockage": FCFSBlockage}


def pretrained_path(stem: str) -> Path:
    return PRETRAINED / f"{stem}.zip"


def load_policy(path: str | Path):
    """Load a centralized or decentralized policy file; its card says which.

    Raises ``ValueError`` naming the file and what was looked for if the file is
    missing, has no card, or its card and weights disagree."""
    from uam_baselines.policy_io import policy_files

    _, _, card = policy_files(path)
    if card["kind"] == "decentralized":
        from uam_baselines.decentralized import load_decentralized

        return load_decentralized(path)
    from uam_baselines.centralized import load_centralized

    return load_centralized(path)


_RUN_MODELS = {"best_model": "", "final_model": "@final"}
_CKPT = re.compile(r"ckpt_(\d+)_steps")


def policy_label(path: str | Path) -> str:
    """A short display name for a policy file: the run folder's name for a run's
    models (``runs/ppo_seed3/best_model.zip`` -> ``ppo_seed3``, ``final_model.zip`` ->
    ``ppo_seed3@final``, ``checkpoints/ckpt_4096_steps.zip`` -> ``ppo_seed3@ckpt_4096``),
    else the file's stem (``pretrained/ppo.zip`` -> ``ppo``)."""
    p = Path(path)
    stem = p.stem
    parent = p.absolute().parent
    if stem in _RUN_MODELS and parent.name:
        return parent.name + _RUN_MODELS[stem]
    m = _CKPT.fullmatch(stem)
    if m and parent.name == "checkpoints" and parent.parent.name:
        return f"{parent.parent.name}@ckpt_{m.group(1)}"
    return stem


def make_controller(name: str):
    """A controller by registry name (``none``, ``fcfs``, ``mvp``, ``ppo``, ``masked``,
    ``d2ma``, ``d2mav-a``) or by the path of a policy ``.zip`` (named by :func:`policy_label`).

    Raises ``ValueError`` for an unknown name or a policy file that does not load
    (naming the file and what was looked for)."""
    if name in _RULES:
        return _RULES[name]()
    if name in CONTROLLERS:
        ctl = load_policy(pretrained_path(CONTROLLERS[name].stem))
        ctl.name = CONTROLLERS[name].display
        return ctl
    check(str(name).endswith(".zip"), "controller", f"one of {sorted(CONTROLLERS)} or a path to a policy .zip", name)
    ctl = load_policy(name)
    ctl.name = policy_label(name)
    return ctl
