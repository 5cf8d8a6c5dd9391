"""Controllers by name: the one registry of the rules, the shipped policies and policy files.

:func:`make_controller` returns a controller made for the env it is to fly
(``env``: ``"uam/Merge-v0"``, the paper's episodes, by default, or
``"uam/MergeStream-v0"``, continuous operations; an env id or an env object). In the
stream, slots are recycled, so slot order is no longer arrival order: a rule is made
with ``order="merge"`` there (slots sorted by position along the path), and
FCFS-blockage reads the compliance observation. A rule made for the paper's
episodes (``order="slot"``) is refused by the stream's evaluator
(:func:`uam_baselines.evaluation.stream_centralized.fly_streams`) with one line.

A policy file is a ``.zip`` with its card: ``<name>.json`` beside it (shipped
policies), else the run's ``card.json`` (a trainer's ``RUN/best_model.zip``,
``RUN/final_model.zip`` and ``RUN/checkpoints/ckpt_<N>_steps.zip``). It is loaded
as data, never as code (:mod:`uam_baselines.policies.policy_io`).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, NamedTuple

from uam.centralized import CentralizedMergeEnv
from uam.params import SectorParams, check
from uam.stream_env import MergeStreamEnv, MergeStreamVectorEnv
from uam.vector import MergeVectorEnv
from uam_baselines.controllers.learned import load_centralized, load_decentralized
from uam_baselines.controllers.lookahead import Lookahead
from uam_baselines.controllers.rules import RULES
from uam_baselines.policies.cards import policy_files

__all__ = [
    "PRETRAINED",
    "CONTROLLERS",
    "RULE_NAMES",
    "DEFAULT_COMPARISON",
    "MERGE",
    "STREAM",
    "ENVS",
    "env_id",
    "make_rule",
    "make_controller",
    "load_policy",
    "policy_label",
    "pretrained_path",
]

PRETRAINED = Path(__file__).resolve().parent.parent / "pretrained"
"""The shipped policies and their cards (package data: ``baselines/uam_baselines/pretrained/``)."""

MERGE = "uam/Merge-v0"
"""The paper's episodes (N aircraft, slot = arrival order)."""
STREAM = "uam/MergeStream-v0"
"""Continuous operations (S slots, recycled)."""
ENVS = (MERGE, STREAM)


class Entry(NamedTuple):
    """A controller of the registry."""

    display: str
    """Name in tables and plots."""
    kind: str
    """``"rule"``, ``"policy"`` (a shipped file) or ``"shielded policy"`` (a shipped policy flown
    inside a look-ahead shield: made as a rule, of class ``"Lookahead"``)."""
    stem: str | None
    """File stem under ``pretrained/`` for a policy."""
    rule: str | None = None
    """The class name of a rule (a key of :data:`uam_baselines.controllers.rules.RULES`, or ``"Lookahead"``)."""
    observation: str = "paper"
    """The observation a rule reads (``"cleared"``: it knows the speeds it cleared)."""
    options: tuple[tuple[str, object], ...] = ()
    """Keyword arguments of the rule's class (a tuned variant)."""


_LOOKAHEAD_RULES = ("tbs-edf", "tbs", "tbs-defer", "tbs-spaced", "mvp-cleared", "fcfs-cleared")
"""tbs-lookahead's portfolio (chosen on 300 episodes of seed 7, bluesky preset, 1 m/s^2)."""


def _with_seeds(name: str, entry: Entry, seeds: tuple[int, ...] = (1, 2)) -> dict[str, Entry]:
    """A shipped policy and the other seeds of its recipe: ``name-seedK``, shown as ``"..., seed K"``,
    from the files ``stem_seedK`` (the spread over seeds)."""
    out = {name: entry}
    for k in seeds:
        out[f"{name}-seed{k}"] = entry._replace(display=f"{entry.display}, seed {k}", stem=f"{entry.stem}_seed{k}")
    return out


CONTROLLERS = {
    "none": Entry("NoAction", "rule", None, "NoAction"),
    "fcfs": Entry("FCFS", "rule", None, "FCFS"),
    "mvp": Entry("MVP", "rule", None, "MVP"),
    "fcfs-blockage": Entry("FCFS-blockage", "rule", None, "FCFSBlockage"),
    "tbs": Entry("TBS (time-based)", "rule", None, "TimeBased", "cleared+type"),
    "fcfs-cleared": Entry("FCFS (cleared speed)", "rule", None, "FCFS", "cleared+type"),
    "mvp-cleared": Entry("MVP (cleared speed)", "rule", None, "MVP", "cleared+type"),
    # TBS for a mixed airspace: earliest deadline first, wider spacing (chosen on 300 episodes of
    # seed 7 with the bluesky preset at 1 m/s^2; docs/vehicles.md)
    "tbs-edf": Entry(
        "TBS (earliest deadline first)",
        "rule",
        None,
        "TimeBased",
        "cleared+type",
        (("sequence", "deadline"), ("margin", 100.0), ("min_gap", 100.0), ("push_gap", 300.0)),
    ),  # fmt: skip
    # TBS whose command waits while it would change nothing within the step (an aircraft still
    # ramping toward its cleared speed), and a 100 m in-trail gap past the merge (chosen on 1000
    # episodes of seed 7, training and Figure 2 at 1 m/s^2; docs/dynamics.md)
    "tbs-defer": Entry(
        "TBS (deferred commands)", "rule", None, "TimeBased", "cleared+type", (("defer", True), ("min_gap", 100.0))
    ),
    # tbs-defer with twice the headway at the merge: what BlueSky's bank-limited turns need (its
    # aircraft swing wide of a 90-degree turn and lose separation just past the merge); chosen on
    # 300 BlueSky episodes of seed 7 at 1 m/s^2 (headway 2, 3, 4 s x margin 40, 100, 160 m;
    # docs/bluesky.md)
    "tbs-spaced": Entry(
        "TBS (deferred, 4 s headway)",
        "rule",
        None,
        "TimeBased",
        "cleared+type",
        (("defer", True), ("min_gap", 100.0), ("headway", 4.0)),
    ),
    # each step, the rule of a portfolio whose look-ahead (the aircraft in the sector flown on the
    # core until they have left) keeps every pair separated and gets them out soonest
    # (uam_baselines.controllers.lookahead; the portfolio chosen on 300 episodes of seed 7 with the
    # bluesky preset at 1 m/s^2; docs/vehicles.md)
    "tbs-lookahead": Entry(
        "Look-ahead (TBS portfolio)",
        "rule",
        None,
        "Lookahead",
        "cleared+compliance+type",
        (("portfolio", _LOOKAHEAD_RULES),),
    ),
    # the learned tbs-defer-dagger with a look-ahead shield: the policy decides; a single command of
    # the shield's replaces its command only when the policy's own predicted future (the aircraft in
    # the sector flown on the core with the policy) loses separation (uam_baselines.controllers.lookahead)
    "tbs-defer-dagger-shield": Entry(
        "DAgger of TBS-defer + look-ahead shield",
        "shielded policy",
        None,
        "Lookahead",
        "cleared+compliance+type",
        (("portfolio", ("tbs-defer-dagger",)),),
    ),
    # the learned tbs-defer-dagger as the first member of tbs-lookahead's portfolio: its command
    # stands unless its predicted future loses separation or a rule's gets the aircraft out
    # strictly sooner (a tie is the policy's); uam_baselines.controllers.lookahead
    "tbs-defer-dagger-lookahead": Entry(
        "DAgger of TBS-defer + look-ahead over the rules",
        "shielded policy",
        None,
        "Lookahead",
        "cleared+compliance+type",
        (
            (
                "portfolio",
                ("tbs-defer-dagger", *_LOOKAHEAD_RULES),
            ),
        ),
    ),
    # seeds 1 and 2 of tbs-defer-dagger's recipe in the same place (the spread over seeds)
    **{
        f"tbs-defer-dagger-seed{k}-lookahead": Entry(
            f"DAgger of TBS-defer, seed {k}, + look-ahead over the rules",
            "shielded policy",
            None,
            "Lookahead",
            "cleared+compliance+type",
            (("portfolio", (f"tbs-defer-dagger-seed{k}", *_LOOKAHEAD_RULES)),),
        )
        for k in (1, 2)
    },
    # the stream's learned stream-tbs-defer with the same look-ahead shield
    "stream-tbs-defer-shield": Entry(
        "Stream DAgger of TBS-defer + look-ahead shield",
        "shielded policy",
        None,
        "Lookahead",
        "cleared+compliance+type",
        (("portfolio", ("stream-tbs-defer",)),),
    ),
    # seeds 1 and 2 of stream-tbs-defer's recipe in the same shield (the spread over seeds)
    **{
        f"stream-tbs-defer-seed{k}-shield": Entry(
            f"Stream DAgger of TBS-defer, seed {k}, + look-ahead shield",
            "shielded policy",
            None,
            "Lookahead",
            "cleared+compliance+type",
            (("portfolio", (f"stream-tbs-defer-seed{k}",)),),
        )
        for k in (1, 2)
    },
    # FCFS flown by every aircraft for itself on the ParallelEnv's observation (decentralized)
    "fcfs-local": Entry("FCFS (each aircraft, local view)", "rule", None, "LocalFCFS"),
    "ppo": Entry("PPO (paper)", "policy", "ppo"),
    "masked": Entry("Masked PPO", "policy", "ppo_masked"),
    "fast": Entry("Masked PPO (fast recipe)", "policy", "ppo_fast"),
    "robust": Entry("Robust (DAgger, attention)", "policy", "robust"),
    "stream": Entry("Stream (DAgger, equivariant)", "policy", "stream"),
    "stream-mlp": Entry("Stream MLP (DAgger)", "policy", "stream_mlp"),
    "tbs-dagger": Entry("DAgger of TBS (1 m/s^2)", "policy", "tbs_dagger"),
    **_with_seeds("tbs-defer-dagger", Entry("DAgger of TBS-defer (1 m/s^2, randomized)", "policy", "tbs_defer_dagger")),
    # tbs-defer-dagger taught on its own states by tbs-defer-dagger-lookahead (the policy first in the
    # look-ahead's portfolio): a network that flies alone (uam-train-imitation --init-from; docs/dynamics.md)
    **_with_seeds(
        "lookahead-dagger", Entry("DAgger of the learned look-ahead (1 m/s^2)", "policy", "lookahead_dagger")
    ),
    **_with_seeds("stream-tbs-defer", Entry("Stream DAgger of TBS-defer (1 m/s^2)", "policy", "stream_tbs_defer")),
    "d2ma": Entry("D2MA", "policy", "d2ma"),
    "d2mav-a": Entry("D2MAV-A", "policy", "d2mav_a"),
    "d2mav-a-dagger": Entry("D2MAV-A network, DAgger of FCFS-local", "policy", "d2mav_a_dagger"),
}
_RULE_CLASSES = {**RULES, "Lookahead": Lookahead}
"""The classes a registry rule names: :data:`~uam_baselines.controllers.rules.RULES` and the look-ahead."""
RULE_NAMES = tuple(name for name, entry in CONTROLLERS.items() if entry.kind == "rule")
"""The rules of the registry."""
_MADE = tuple(name for name, entry in CONTROLLERS.items() if entry.rule is not None)
"""What :func:`make_rule` makes: the rules, and the shielded policies (a look-ahead over a policy)."""
DEFAULT_COMPARISON = [
    "none",
    "fcfs",
    "mvp",
    "fcfs-blockage",
    "tbs",
    "tbs-defer",
    "ppo",
    "masked",
    "fast",
    "robust",
    "stream",
    "d2ma",
    "d2mav-a",
    "d2mav-a-dagger",
]


def env_id(env: Any) -> str:
    """The id of the env a controller is to fly: ``env`` itself (one of :data:`ENVS`), or that of
    an env object (``gymnasium.make`` / ``make_vec``'d or built directly)."""
    if isinstance(env, str):
        check(env in ENVS, "env", f"one of {list(ENVS)} (or an env of one of them)", env)
        return env
    u = getattr(env, "unwrapped", env)
    if isinstance(u, (MergeStreamEnv, MergeStreamVectorEnv)):
        return STREAM
    if isinstance(u, (CentralizedMergeEnv, MergeVectorEnv)):
        return MERGE
    check(False, "env", f"one of {list(ENVS)} or an env of one of them", type(u).__name__)
    return MERGE  # pragma: no cover - check raised


def make_rule(
    name: str,
    env: Any = MERGE,
    observation: str | None = None,
    sector: SectorParams | None = None,
    first: str | None = None,
):
    """The rule ``name`` (one of :data:`RULE_NAMES`, or a shielded policy) made for ``env``: in the paper's episodes it
    orders the slots by arrival (``order="slot"``), in the stream by position (``order="merge"``).
    ``observation`` (default the registry's: ``"paper"``, or ``"cleared"`` for the rules that read
    the cleared speed; in the stream FCFS-blockage reads ``"compliance"``, which it needs there);
    ``sector``: the sector flown (its ``accel`` is what the time-based scheduler plans with).
    ``first``: a controller (registry name or policy ``.zip``) put first in a look-ahead's portfolio
    (``make_rule("tbs-lookahead", first="tbs-defer-dagger")`` is ``tbs-defer-dagger-lookahead``)."""
    check(name in _MADE, "rule", f"one of {sorted(_MADE)}", name)
    stream = env_id(env) == STREAM
    entry = CONTROLLERS[name]
    obs = observation or ("compliance" if stream and name == "fcfs-blockage" else entry.observation)
    options = dict(entry.options)
    check(first is None or "portfolio" in options, "first", f"None for {name!r}, which is not a look-ahead", first)
    if "portfolio" in options:  # a look-ahead over other controllers of the registry, each reading its own
        names = options.pop("portfolio")  # observation (or the one asked for), which the look-ahead's contains
        options["policies"] = [
            make_rule(p, env, observation, sector) if p in RULE_NAMES else make_controller(p, env, sector)
            for p in ((first, *names) if first else names)
        ]
    rule = _RULE_CLASSES[entry.rule](sector=sector, observation=obs, order="merge" if stream else "slot", **options)
    rule.name = entry.display  # a tuned variant is named as in the tables (tbs-defer: "TBS (deferred commands)")
    if first:
        rule.name = f"{options['policies'][0].name} + {entry.display}"
    return rule


def pretrained_path(stem: str) -> Path:
    return PRETRAINED / f"{stem}.zip"


def load_policy(path: str | Path):
    """Load a centralized or decentralized policy file; its card says which.

    Raises ``ValueError`` naming the file and what was looked for if the file is
    missing, has no card, or its card and weights disagree."""
    _, _, card = policy_files(path)
    if card["kind"] == "decentralized":
        return load_decentralized(path)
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


def make_controller(name: str, env: Any = MERGE, sector: SectorParams | None = None):
    """A controller by registry name (:data:`CONTROLLERS`) or by the path of a policy ``.zip``
    (named by :func:`policy_label`), made for ``env`` (module docstring) and ``sector`` (the
    sector flown, for the rules that plan with its dynamics): a rule by :func:`make_rule`; a
    policy flies either env as it was trained (a fixed-size policy only its own slot count,
    which the stream's evaluator checks).

    Raises ``ValueError`` for an unknown name or env, or a policy file that does not load
    (naming the file and what was looked for)."""
    if name in _MADE:
        return make_rule(name, env, sector=sector)
    env_id(env)  # an unknown env fails here
    if name in CONTROLLERS:
        ctl = load_policy(pretrained_path(CONTROLLERS[name].stem))
        ctl.name = CONTROLLERS[name].display
        return ctl
    check(str(name).endswith(".zip"), "controller", f"one of {sorted(CONTROLLERS)} or a path to a policy .zip", name)
    ctl = load_policy(name)
    ctl.name = policy_label(name)
    return ctl
