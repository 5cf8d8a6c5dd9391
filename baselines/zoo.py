"""Controllers by name: the rules, the shipped policies, or a policy file."""

from __future__ import annotations

from pathlib import Path

from uam_baselines.rules import FCFS, MVP, NoAction

from uam.params import check

__all__ = ["PRETRAINED", "CONTROLLERS", "DEFAULT_COMPARISON", "make_controller", "pretrained_path"]

PRETRAINED = Path(__file__).resolve().parent / "pretrained"

# name -> (display name, factory kind, shipped file stem)
CONTROLLERS = {
    "none": ("NoAction", "rule", None),
    "fcfs": ("FCFS", "rule", None),
    "mvp": ("MVP", "rule", None),
    "ppo": ("PPO (paper)", "policy", "ppo"),
    "masked": ("Masked PPO", "policy", "ppo_masked"),
    "d2ma": ("D2MA", "policy", "d2ma"),
    "d2mav-a": ("D2MAV-A", "policy", "d2mav_a"),
}
DEFAULT_COMPARISON = ["none", "fcfs", "mvp", "ppo", "masked", "d2ma", "d2mav-a"]
_RULES = {"none": NoAction, "fcfs": FCFS, "mvp": MVP}


def pretrained_path(stem: str) -> Path:
    return PRETRAINED / f"{stem}.zip"


def load_policy(path: str | Path):
    """Load a centralized or decentralized policy; the card beside it says which."""
    from uam_baselines.common import read_card

    p = Path(path)
    check(p.suffix == ".zip" and p.exists(), "policy", "an existing .zip with a .json card beside it", str(p))
    card = read_card(p.with_suffix(".json"))
    if card.get("kind") == "decentralized":
        from uam_baselines.decentralized import load_decentralized

        return load_decentralized(p)
    from uam_baselines.centralized import load_centralized

    return load_centralized(p)


def make_controller(name: str):
    """A controller by registry name (``none``, ``fcfs``, ``mvp``, ``ppo``, ``masked``,
    ``d2ma``, ``d2mav-a``) or by the path of a policy ``.zip``."""
    if name in _RULES:
        return _RULES[name]()
    if name in CONTROLLERS:
        ctl = load_policy(pretrained_path(CONTROLLERS[name][2]))
        ctl.name = CONTROLLERS[name][0]
        return ctl
    check(name.endswith(".zip"), "controller", f"one of {sorted(CONTROLLERS)} or a path to a policy .zip", name)
    ctl = load_policy(name)
    ctl.name = Path(name).stem
    return ctl
