"""Learned policies as controllers: an SB3 model (a training model, or a policy file loaded
as data by :mod:`uam_baselines.policies.policy_io`) behind the controller interface of
:func:`uam_baselines.evaluation.evaluate.evaluate` (``kind``, ``act``, ``env_kwargs``).

:func:`load_centralized` and :func:`load_decentralized` load a shipped or trained policy
file and check it fits the env it is to fly; :func:`controller_slots` says how many
slots a controller flies.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uam.centralized import observation_size
from uam.parallel import INTRUDER_FEATURES, OWN_FEATURES
from uam.params import check
from uam_baselines.policies.policy_io import load_policy_file

__all__ = ["SB3Centralized", "SB3Decentralized", "load_centralized", "load_decentralized", "controller_slots"]

N_OWN = len(OWN_FEATURES)
N_INT = len(INTRUDER_FEATURES)


class SB3Centralized:
    """An SB3 (Maskable)PPO model as a controller for :func:`uam_baselines.evaluation.evaluate.evaluate`.

    ``model`` is anything with SB3's ``predict`` and ``observation_space``: a training
    model, or the :class:`uam_baselines.policies.policy_io.LoadedPolicy` that :func:`load_centralized`
    builds. ``env_kwargs`` are the ``uam/Merge-v0`` options the policy was trained with."""

    kind = "centralized"

    def __init__(self, model, masked: bool, name: str = "ppo", env_kwargs: dict | None = None):
        self.model = model
        self.masked = masked
        self.name = name
        # the N it flies; None for a size-free policy (uam_baselines.policies.slots.SlotPolicy), which flies any
        size_free = getattr(getattr(model, "policy", None), "size_free", False)
        self.n_aircraft = None if size_free else (model.action_space.n - 1) // 2
        self.env_kwargs = dict(env_kwargs or {})

    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        policy = getattr(self.model, "policy", None)
        if getattr(policy, "size_free", False):  # uam_baselines.policies.slots.SlotPolicy: any number of slots
            return policy.act(obs, masks)
        if self.masked:
            a, _ = self.model.predict(obs, deterministic=True, action_masks=masks)
        else:
            a, _ = self.model.predict(obs, deterministic=True)
        return a


def load_centralized(path: str | Path, n_aircraft: int | None = None) -> SB3Centralized:
    """Load a shipped or trained centralized policy (``.zip`` with its card: ``<name>.json``
    beside it, else the run's ``card.json``).

    The policy is rebuilt from the card and only its weights are read from the zip
    (:mod:`uam_baselines.policies.policy_io`): no code in the file runs. Raises ``ValueError``
    naming the file if the card and the weights disagree, or if the policy was trained
    for another aircraft count or observation layout than ``n_aircraft`` (default: the card's).
    """
    model = load_policy_file(path, "centralized")
    zip_path, spec = model.path, model.spec
    n = n_aircraft if n_aircraft is not None else spec.n_aircraft
    observation = spec.env_kwargs.get("observation", "paper")
    if getattr(model.policy, "size_free", False):  # one network for any number of slots
        return SB3Centralized(model, spec.masked, name=zip_path.stem, env_kwargs=spec.env_kwargs)
    want = (observation_size(observation, n),)
    got = tuple(model.observation_space.shape)
    check(
        got == want and model.action_space.n == 2 * n + 1,
        f"policy {zip_path.name}",
        f"a policy for N = {n} aircraft (observation {want}, {2 * n + 1} actions) to fly this env",
        f"a policy for N = {(model.action_space.n - 1) // 2} (observation {got}, {model.action_space.n} actions)",
    )
    return SB3Centralized(model, spec.masked, name=zip_path.stem, env_kwargs=spec.env_kwargs)


class SB3Decentralized:
    """A shared-parameter SB3 policy as a controller for :func:`uam_baselines.evaluation.evaluate.evaluate`.

    ``model`` is anything with SB3's ``predict``: a training model, or the
    :class:`uam_baselines.policies.policy_io.LoadedPolicy` that :func:`load_decentralized` builds."""

    kind = "decentralized"

    def __init__(self, model, k_intruders: int, name: str = "decentralized"):
        self.model = model
        self.env_kwargs = {"k_intruders": int(k_intruders)}
        self.name = name

    def act(self, obs: np.ndarray) -> np.ndarray:
        a, _ = self.model.predict(obs, deterministic=True)
        return a


def load_decentralized(path: str | Path) -> SB3Decentralized:
    """Load a decentralized policy (``.zip`` with its card: ``<name>.json`` beside it, else
    the run's ``card.json``).

    The policy is rebuilt from the card (K intruders, attention or MLP) and only its
    weights are read from the zip (:mod:`uam_baselines.policies.policy_io`): no code in the
    file runs. The policy sees K intruders whatever the sector's N, so it flies any N."""
    model = load_policy_file(path, "decentralized")
    k = model.spec.k_intruders
    want = (N_OWN + N_INT * k,)
    got = tuple(model.observation_space.shape)
    check(
        got == want,
        f"policy {model.path.name}",
        f"an observation of shape {want} (K = {k} intruders)",
        f"observation {got}",
    )
    return SB3Decentralized(model, k, name=model.path.stem)


def controller_slots(controller) -> int | None:
    """The slot count a controller was built for (None: any, a rule or a size-free policy)."""
    model = getattr(controller, "model", None)
    if model is None:
        return None
    policy = getattr(model, "policy", None)
    if getattr(policy, "size_free", False):
        return None
    return (model.action_space.n - 1) // 2
