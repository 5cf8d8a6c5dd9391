"""Policy cards: the one reader and writer, where a policy's card is, and its ``"policy"`` entry.

A card is strict JSON (non-finite numbers are ``null``), written atomically. A trained
policy's card is ``<name>.json`` beside its ``.zip`` (shipped policies) or the run
folder's ``card.json`` (``RUN/best_model.zip``, ``RUN/final_model.zip``,
``RUN/checkpoints/ckpt_<N>_steps.zip``); :mod:`uam_baselines.policies.policy_io` reads
the network it describes.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

__all__ = [
    "RUN_CARD",
    "read_card",
    "write_card",
    "card_candidates",
    "find_card",
    "policy_files",
    "policy_card",
    "policy_card_entry",
]

RUN_CARD = "card.json"
"""A run folder's card."""


def read_card(path: str | Path) -> dict:
    """A card as a dict. ``FileNotFoundError`` naming the file if it is missing, ``ValueError``
    naming it if it is unreadable or not a JSON object."""
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy card {p} not found (every shipped policy has one beside its .zip)")
    try:
        card = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"policy card {p} is not a readable JSON file ({type(e).__name__}: {e})") from None
    if not isinstance(card, dict):
        raise ValueError(f"policy card {p} must be a JSON object; got {type(card).__name__}")
    return card


def _strict(o):
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _strict(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_strict(v) for v in o]
    return o


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return str(o)


def write_card(path: str | Path, card: dict) -> None:
    """Write a card as strict JSON (non-finite numbers become null), atomically."""
    path = Path(path)
    text = json.dumps(_strict(json.loads(json.dumps(card, default=_json_default))), indent=2, allow_nan=False)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)


def card_candidates(zip_path: str | Path) -> list[Path]:
    """Where the card of a policy ``.zip`` may be, in the order looked at: ``<name>.json``
    beside it, the folder's ``card.json`` (a run's ``best_model.zip`` / ``final_model.zip``),
    and for ``RUN/checkpoints/ckpt_<N>_steps.zip`` the run's ``RUN/card.json``."""
    p = Path(zip_path)
    out = [p.with_suffix(".json"), p.parent / RUN_CARD]
    if p.parent.name == "checkpoints":
        out.append(p.parent.parent / RUN_CARD)
    return out


def find_card(zip_path: str | Path) -> Path:
    """The card of a policy ``.zip`` (see :func:`card_candidates`); ``ValueError`` if there is none."""
    cands = card_candidates(zip_path)
    for c in cands:
        if c.is_file():
            return c
    raise ValueError(
        f"policy {zip_path} has no policy card: looked for {', '.join(str(c) for c in cands)} "
        "(a trainer writes card.json into its run folder; a shipped policy has <name>.json beside it)"
    )


def policy_files(path: str | Path, kind: str | None = None) -> tuple[Path, Path, dict]:
    """``(zip path, card path, card)`` of a policy, the card checked to be of ``kind``
    (``"centralized"`` / ``"decentralized"``; ``None``: either)."""
    p = Path(path)
    zip_path = p if p.suffix == ".zip" else p.with_suffix(".zip")
    if not zip_path.is_file():
        what = "is a directory" if zip_path.is_dir() else "does not exist"
        raise ValueError(f"policy {zip_path} {what} (looked for a policy .zip file)")
    card_path = find_card(zip_path)
    card = read_card(card_path)
    kinds = ("centralized", "decentralized") if kind is None else (kind,)
    if card.get("kind") not in kinds:
        allowed = " or ".join(repr(k) for k in kinds)
        raise ValueError(f"policy card {card_path} must have kind {allowed}; got {card.get('kind')!r}")
    return zip_path, card_path, card


def policy_card(path: str | Path, kind: str) -> tuple[Path, dict]:
    """The ``.zip`` of a policy and its card (``<name>.json`` beside it, else the
    run's ``card.json``), checked to be of ``kind``."""
    zip_path, _, card = policy_files(path, kind)
    return zip_path, card


def policy_card_entry(net_arch, features_extractor: dict | None = None, activation: str = "tanh") -> dict:
    """The card's ``"policy"`` entry, what a loader rebuilds the network from
    (:func:`uam_baselines.policies.policy_io.policy_spec`): ``net_arch`` is a list of hidden
    layers (the same for the actor and the critic, as a PPO recipe has it) or
    ``{"pi": [...], "vf": [...]}``."""
    arch = net_arch if isinstance(net_arch, dict) else {"pi": net_arch, "vf": net_arch}
    return {
        "net_arch": {"pi": list(arch["pi"]), "vf": list(arch["vf"])},
        "activation": activation,
        "ortho_init": True,
        "features_extractor": dict(features_extractor) if features_extractor else None,
    }
