"""What a Gymnasium vector env over the batched core needs, shared by ``uam/Merge-v0``'s
(:mod:`uam.vector`) and ``uam/MergeStream-v0``'s (:mod:`uam.stream_env`): the vector
arguments, seeding as ``SyncVectorEnv`` seeds, the sub-envs a reset touches, the actions,
the centralized spaces, and infos batched the way ``SyncVectorEnv`` batches them.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils.seeding import np_random
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import AutoresetMode

from uam.params import check
from uam.scenario import Scenario
from uam.step import CentralizedStep, observation_size

__all__ = [
    "CentralizedVectorEnv",
    "STEP_INFO_KEYS",
    "centralized_spaces",
    "check_vector_arguments",
    "merge_infos",
    "parse_actions",
    "reset_rows",
    "restrict_infos",
    "unbatch_info",
    "vector_seeds",
]


def centralized_spaces(observation: str, n_slots: int) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Discrete]:
    """The centralized env's observation and action spaces over ``n_slots`` aircraft slots:
    ``Box(-1, 1, (3N,) or (5N,), float32)`` and ``Discrete(2N + 1)``."""
    d = observation_size(observation, n_slots)
    return gymnasium.spaces.Box(-1.0, 1.0, (d,), dtype=np.float32), gymnasium.spaces.Discrete(2 * n_slots + 1)


class CentralizedVectorEnv(gymnasium.vector.VectorEnv):
    """What ``uam/Merge-v0``'s and ``uam/MergeStream-v0``'s vector envs share: ``num_envs``
    episodes of one simulator under one :class:`uam.step.CentralizedStep` (``step_fn``), the
    spaces over its slots, one generator per sub-env, the counters and the masks. Each env
    draws, loads and reports its own episodes."""

    def _bind(self, sim, step_fn: CentralizedStep, num_envs: int, autoreset_mode) -> None:
        b = self.num_envs = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.single_observation_space, self.single_action_space = centralized_spaces(step_fn.observation, sim.n)
        self.observation_space = batch_space(self.single_observation_space, b)
        self.action_space = batch_space(self.single_action_space, b)
        self.sim = sim
        self.step_fn = step_fn
        self.memory = step_fn.memory
        self._rngs: list[np.random.Generator | None] = [None] * b
        self._obs = np.zeros((b, self.single_observation_space.shape[0]), dtype=np.float32)
        self._autoreset = np.zeros(b, dtype=bool)
        self._started = False

    @property
    def n_actions(self) -> np.ndarray:
        """Commands (actions != 0) in each sub-env's episode so far."""
        return self.step_fn.n_actions

    @property
    def n_invalid(self) -> np.ndarray:
        """Commands that changed nothing, per sub-env."""
        return self.step_fn.n_invalid

    @property
    def n_inactive(self) -> np.ndarray:
        """Commands to aircraft not in the sector, per sub-env."""
        return self.step_fn.n_inactive

    def _observe(self) -> np.ndarray:
        return self.step_fn.observe(self._obs)

    def _parse_actions(self, actions) -> np.ndarray:
        return parse_actions(actions, self.num_envs, 2 * self.sim.n)

    def action_masks(self) -> np.ndarray:
        """Valid actions of every sub-env, ``(num_envs, 2N + 1)`` (sb3-contrib convention): no-op
        always; a command when its slot's aircraft is in the sector and its cleared speed can
        still change that way (:func:`uam.step.action_masks`)."""
        return self.step_fn.masks()

    def close_extras(self, **kwargs: Any) -> None:
        pass


def check_vector_arguments(num_envs, autoreset_mode, render_mode) -> None:
    """A vector env's own arguments: ``num_envs`` an integer >= 1, ``autoreset_mode`` NextStep or
    SameStep, no ``render_mode``."""
    check(
        isinstance(num_envs, (int, np.integer)) and not isinstance(num_envs, bool) and num_envs >= 1,
        "num_envs",
        "an integer >= 1",
        num_envs,
    )
    modes = [m.value for m in AutoresetMode if m is not AutoresetMode.DISABLED]
    check(
        autoreset_mode in modes or autoreset_mode in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP),
        "autoreset_mode",
        f"one of {modes}",
        autoreset_mode,
    )
    check(render_mode is None, "render_mode", "None (a vector env does not render; use a single env)", render_mode)


def vector_seeds(seed, b: int) -> list[int | None]:
    """A vector env's ``reset(seed=...)`` per sub-env, as ``SyncVectorEnv``: an int ``s`` seeds
    sub-env i with ``s + i``; a list gives one seed (or None) per sub-env."""
    if seed is None:
        return [None] * b
    if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
        return [int(seed) + i for i in range(b)]
    ok = isinstance(seed, Sequence) and len(seed) == b
    check(ok, "seed", f"None, an int or a list of {b} ints or None (one per sub-env)", seed)
    return list(seed)


def reset_rows(rngs: list, seed, options) -> tuple[np.ndarray, list[Scenario] | None]:
    """A vector env's ``reset`` arguments checked: the sub-envs to reset (``options["reset_mask"]``,
    default all), their generators reseeded in ``rngs`` where a seed is given, and the scenarios
    to fly (``options["scenario"]`` in every one, ``options["scenarios"]`` one each, else None)."""
    check(options is None or isinstance(options, Mapping), "options", "None or a dict", options)
    options = dict(options or {})
    b = len(rngs)
    mask = options.pop("reset_mask", None)
    if mask is None:
        mask = np.ones(b, dtype=bool)
    else:
        check(
            isinstance(mask, np.ndarray) and mask.shape == (b,) and mask.dtype == np.bool_ and mask.any(),
            "options['reset_mask']",
            f"a numpy bool array of shape ({b},) with at least one True",
            mask,
        )
    rows = np.flatnonzero(mask)
    for r, s in zip(range(b), vector_seeds(seed, b)):
        if mask[r] and s is not None:
            rngs[r], _ = np_random(s)
    scenarios = None
    if options.get("scenario") is not None:
        sc = options["scenario"]
        check(isinstance(sc, Scenario), "options['scenario']", "a uam.Scenario", type(sc).__name__)
        scenarios = [sc] * rows.size
    elif options.get("scenarios") is not None:
        scenarios = list(options["scenarios"])
        check(
            len(scenarios) == rows.size and all(isinstance(s, Scenario) for s in scenarios),
            "options['scenarios']",
            f"a list of {rows.size} uam.Scenario (one per sub-env reset)",
            f"{len(scenarios)} items",
        )
    return rows, scenarios


def parse_actions(actions, b: int, hi: int) -> np.ndarray:
    """A vector env's actions: an integer array ``(b,)`` (or ``(b, 1)``) with values in ``[0, hi]``."""
    a = np.asarray(actions)
    ok = a.shape in ((b,), (b, 1)) and (a.dtype.kind in "iu")
    if ok:
        a = a.reshape(b).astype(np.int64, copy=False)
        ok = bool(((a >= 0) & (a <= hi)).all())
    check(ok, "actions", f"an integer array of shape ({b},) with values in [0, {hi}]", actions)
    return a


STEP_INFO_KEYS = {k for key in ("active", "reward_components", "commanded", "valid_action") for k in (key, f"_{key}")}


def restrict_infos(infos: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """Batched ``infos`` as if only the sub-envs ``rows`` (bool) had reported them."""
    out: dict[str, Any] = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        m = infos[f"_{k}"] & rows
        if isinstance(v, dict):
            out[k] = restrict_infos(v, m)
        else:
            x = np.zeros_like(v)
            x[m] = v[m]
            out[k] = x
        out[f"_{k}"] = m
    return out


def unbatch_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Sub-env ``i``'s info (the single env's dict) from batched vector-env infos."""
    out: dict[str, Any] = {}
    for k, v in infos.items():
        if k.startswith("_") or not infos[f"_{k}"][i]:
            continue
        if isinstance(v, dict):
            out[k] = unbatch_info(v, i)
        else:
            x = v[i]
            out[k] = x.copy() if isinstance(x, np.ndarray) else x.item() if isinstance(x, np.generic) else x
    return out


def merge_infos(infos: dict[str, Any], reset: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """``infos`` with the per-step keys of sub-envs ``rows`` replaced by their reset infos."""
    out = dict(infos)
    for k, v in reset.items():
        if k.startswith("_"):
            continue
        if isinstance(v, dict):
            out[k] = merge_infos(infos[k], v, rows)
        else:
            x = infos[k].copy()
            x[rows] = v[rows]
            out[k] = x
    return out
