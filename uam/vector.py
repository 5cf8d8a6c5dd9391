"""The paper's environment for B episodes at once: a Gymnasium vector env over the batched core.

``gymnasium.make_vec("uam/Merge-v0", num_envs=B)`` (``vectorization_mode``
``"vector_entry_point"``, the default for this id) builds :class:`MergeVectorEnv`:
the simulator advances all B episodes with array operations
(:class:`uam.core.BatchSim`), and the paper's centralizer folding
(:func:`uam.centralized.fold_actions`, :func:`uam.core.team_reward_terms`,
:func:`uam.core.global_observation`) runs on the whole batch, the same
functions :class:`uam.CentralizedController` runs with B = 1.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils.seeding import np_random
from gymnasium.vector.utils import batch_space
from gymnasium.vector.vector_env import AutoresetMode

from uam.centralized import NO_COMMAND, CentralizedController, CommandMemory, action_masks, fold_actions
from uam.core import BatchSim, team_reward_terms
from uam.params import check
from uam.scenario import Scenario, sample_scenario

__all__ = ["MergeVectorEnv", "unbatch_info"]


class MergeVectorEnv(gymnasium.vector.VectorEnv):
    """``num_envs`` copies of ``uam/Merge-v0`` advanced together.

    Sub-env i behaves exactly as a :class:`uam.CentralizedController` with the
    same arguments: step by step the same observations, rewards, terminations
    and infos (batched as :class:`gymnasium.vector.SyncVectorEnv` batches them:
    each key an array over sub-envs with a ``"_key"`` mask; the terminal-only
    keys are masked to the sub-envs that ended), bit for bit.

    ## Seeding
    As ``SyncVectorEnv``: ``reset(seed=s)`` seeds sub-env i as a single env's
    ``reset(seed=s + i)`` (a list seeds each one), so each sub-env's first
    episode is the single env's, and its later episodes come from its own
    generator (they do not depend on ``num_envs``).

    ## Autoreset
    ``autoreset_mode="NextStep"`` (default, Gymnasium 1.x): the step after a
    sub-env terminated resets it (its action is ignored) and returns the first
    observation of the new episode with reward 0, ``terminated`` False and the
    reset's info. ``"SameStep"``: a sub-env that terminates is reset in the same
    step; the returned observation and info are the new episode's, and the
    terminal ones are in ``info["final_obs"]`` and ``info["final_info"]``
    (masked by ``info["_final_obs"]``). :meth:`action_masks` gives
    ``(num_envs, 2N + 1)`` (sb3-contrib convention).

    ## Arguments
    ``num_envs``, ``autoreset_mode``, ``backend`` (``"auto"``: compiled loops if
    numba is installed, else numpy; identical results), and everything
    :class:`uam.CentralizedController` takes (``n_aircraft``, ``sector``,
    ``traffic``, ``reward``, field overrides), checked the same way. Rendering
    is not offered (render one sub-env with a single env and its scenario).
    ``reset(options=...)``: ``{"reset_mask": bool array}`` resets only those
    sub-envs (Gymnasium's convention); ``{"scenario": Scenario}`` flies it in
    every sub-env reset; ``{"scenarios": [Scenario, ...]}`` one per sub-env reset.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
        backend: str = "auto",
        render_mode: str | None = None,
        **kwargs: Any,
    ):
        check_vector_arguments(num_envs, autoreset_mode, render_mode)
        one = CentralizedController(**kwargs)  # checks every argument exactly as the single env does
        self.sector, self.traffic, self.reward_params = one.sector, one.traffic, one.reward_params
        grid = self.sector.entry_angles
        check(  # the single env refuses them at reset (its scenarios are validated); drawn ones here are not
            self.traffic.entry_angles is None or set(self.traffic.entry_angles) <= set(grid),
            "TrafficParams.entry_angles",
            f"None or angles on the sector's grid {grid} deg",
            self.traffic.entry_angles,
        )
        self.observation = one.observation
        n = self.n_aircraft = one.n_aircraft
        self.num_envs = b = int(num_envs)
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {**self.metadata, "autoreset_mode": self.autoreset_mode}
        self.render_mode = None
        self.single_observation_space = one.observation_space
        self.single_action_space = one.action_space
        self.observation_space = batch_space(self.single_observation_space, b)
        self.action_space = batch_space(self.single_action_space, b)
        one.close()
        self.sim = BatchSim(self.sector, n, b, backend=backend)
        self._rngs: list[np.random.Generator | None] = [None] * b
        self._deltas = np.zeros((b, n), dtype=np.int64)
        self._obs = np.zeros((b, one.observation_space.shape[0]), dtype=np.float32)
        self.memory = CommandMemory(b, n)
        self.n_actions = np.zeros(b, dtype=np.int64)
        self.n_invalid = np.zeros(b, dtype=np.int64)
        self.n_inactive = np.zeros(b, dtype=np.int64)
        self._autoreset = np.zeros(b, dtype=bool)
        self._started = False

    # -- episodes ----------------------------------------------------------

    def _load(self, rows: np.ndarray, scenarios: list[Scenario] | None) -> None:
        drawn = scenarios is None
        if drawn:
            scenarios = []
            for r in rows.tolist():
                if self._rngs[r] is None:
                    self._rngs[r], _ = np_random()
                scenarios.append(sample_scenario(self._rngs[r], self.traffic, self.sector))
        self.sim.load(rows, scenarios, validate=not drawn)  # drawn from traffic checked against the sector
        self.n_actions[rows] = 0
        self.n_invalid[rows] = 0
        self.n_inactive[rows] = 0
        self.memory.clear(rows)

    def _observe(self) -> np.ndarray:
        return self.memory.observe(self.sim, self.observation, self._obs)

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        rows, scenarios = reset_rows(self._rngs, seed, options)
        for sc in scenarios or ():
            check(
                sc.n_aircraft == self.n_aircraft,
                "options['scenario']",
                f"a scenario of {self.n_aircraft} aircraft (this env's n_aircraft)",
                f"{sc.n_aircraft} aircraft",
            )
        self._load(rows, scenarios)
        self._autoreset[rows] = False
        self._started = True
        obs = self._observe()
        return obs.copy(), self._reset_infos(rows)

    def _reset_infos(self, rows: np.ndarray) -> dict[str, Any]:
        b, n = self.num_envs, self.n_aircraft
        mask = np.zeros(b, dtype=bool)
        mask[rows] = True
        active = np.zeros((b, n), dtype=bool)
        active[rows] = self.sim.active[rows]
        comps: dict[str, Any] = {}
        for k in self.reward_params.terms:
            comps[k] = np.zeros(b)
            comps[f"_{k}"] = mask.copy()
        commanded = np.zeros(b, dtype=np.int64)
        commanded[rows] = NO_COMMAND
        return {
            "active": active,
            "_active": mask.copy(),
            "reward_components": comps,
            "_reward_components": mask.copy(),
            "commanded": commanded,
            "_commanded": mask.copy(),
            "valid_action": mask.copy(),
            "_valid_action": mask.copy(),
        }

    # -- one step ----------------------------------------------------------
    def _parse_actions(self, actions) -> np.ndarray:
        return parse_actions(actions, self.num_envs, 2 * self.n_aircraft)

    def _advance(self, actions) -> tuple[np.ndarray, ...]:
        """The step's arrays: (fresh, slot, valid, terms, rewards, terminated, obs)."""
        if not self._started:
            raise RuntimeError("MergeVectorEnv.step called before reset")
        a = self._parse_actions(actions)
        sim = self.sim
        fresh = self._autoreset.copy()  # NextStep: these sub-envs reset now; their actions are ignored
        if fresh.any():
            a = np.where(fresh, 0, a)
            self._load(np.flatnonzero(fresh), None)
        go = ~fresh
        slot, delta, valid, inactive = fold_actions(sim, a, self._deltas)
        cmd = slot >= 0
        self.n_actions += cmd
        self.n_invalid += cmd & ~valid
        self.n_inactive += inactive
        compliance = self.observation == "compliance"
        if compliance:
            self.memory.before_step(sim, slot, delta, valid, rows=go)
        sim.step(self._deltas, rows=go)
        if compliance:
            self.memory.after_step(sim)
        terms = team_reward_terms(sim, cmd, self.reward_params)
        terms[fresh] = 0.0
        rewards = terms[:, 0] + terms[:, 1] + terms[:, 2] + terms[:, 3]
        terminated = sim.terminated & go
        obs = self._observe()
        return fresh, slot, valid, terms, rewards, terminated, obs

    def step_arrays(self, actions) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """A step without Gymnasium's info dicts, for learners that want arrays (SB3):
        ``(obs, rewards, terminated, final)``. Sub-envs that ended are reset in this same
        step (``obs`` holds their new first observation, whatever ``autoreset_mode``);
        ``final`` has, for those rows ``final["rows"]``, their last observation ``obs`` and
        the single env's terminal info fields (``success``, ``collision``,
        ``crossing_times``, ``n_commands``, ``n_actions``, ``n_invalid``, ``n_inactive``)."""
        _, _, _, _, rewards, terminated, obs = self._advance(actions)
        rows = np.flatnonzero(terminated)
        final: dict[str, np.ndarray] = {"rows": rows}
        if rows.size:
            sim = self.sim
            final.update(
                obs=obs[rows].copy(),
                success=sim.success[rows].copy(),
                collision=sim.collision[rows].copy(),
                crossing_times=sim.crossing_times[rows],
                n_commands=sim.n_commands[rows].copy(),
                n_actions=self.n_actions[rows].copy(),
                n_invalid=self.n_invalid[rows].copy(),
                n_inactive=self.n_inactive[rows].copy(),
            )
            self._load(rows, None)
            obs = self._observe()
        self._autoreset[...] = False
        return obs.copy(), rewards, terminated, final

    def step(self, actions):
        fresh, slot, valid, terms, rewards, terminated, obs = self._advance(actions)
        sim, b = self.sim, self.num_envs
        truncated = np.zeros(b, dtype=bool)
        every = np.ones(b, dtype=bool)
        comps: dict[str, Any] = {}
        for k, col in zip(self.reward_params.terms, terms.T):
            comps[k] = col.copy()
            comps[f"_{k}"] = every.copy()
        infos: dict[str, Any] = {
            "active": sim.active.copy(),
            "_active": every.copy(),
            "reward_components": comps,
            "_reward_components": every.copy(),
            "commanded": slot,
            "_commanded": every.copy(),
            "valid_action": valid,
            "_valid_action": every.copy(),
        }
        if terminated.any():
            infos.update(self._terminal_infos(terminated))
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                # as SyncVectorEnv: the ended episodes' last observation and info move to
                # final_obs / final_info, and those sub-envs start their next episode now
                rows = np.flatnonzero(terminated)
                final_obs = np.full(b, None, dtype=object)
                for r in rows.tolist():
                    final_obs[r] = obs[r].copy()
                final_info = _restrict(infos, terminated)
                self._load(rows, None)
                obs = self._observe()
                infos = _merge_rows({k: v for k, v in infos.items() if k in _STEP_KEYS}, self._reset_infos(rows), rows)
                infos.update(final_obs=final_obs, _final_obs=terminated.copy())
                infos.update(final_info=final_info, _final_info=terminated.copy())
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = terminated.copy()
        return obs.copy(), rewards, terminated, truncated, infos

    def _terminal_infos(self, end: np.ndarray) -> dict[str, Any]:
        sim = self.sim
        e = end[:, None]
        out = {
            "success": sim.success & end,
            "collision": sim.collision & end,
            "crossing_times": np.where(e, sim.crossing_times, 0.0),
            "n_commands": np.where(e, sim.n_commands, 0),
            "n_actions": np.where(end, self.n_actions, 0),
            "n_invalid": np.where(end, self.n_invalid, 0),
            "n_inactive": np.where(end, self.n_inactive, 0),
        }
        for k in list(out):
            out[f"_{k}"] = end.copy()
        return out

    def action_masks(self) -> np.ndarray:
        """Valid actions of every sub-env, ``(num_envs, 2N + 1)`` (see
        :meth:`uam.CentralizedController.action_masks`)."""
        return action_masks(self.sim, self.sector)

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


_STEP_KEYS = {k for key in ("active", "reward_components", "commanded", "valid_action") for k in (key, f"_{key}")}


def _restrict(infos: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """Batched ``infos`` as if only the sub-envs ``rows`` (bool) had reported them."""
    out: dict[str, Any] = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        m = infos[f"_{k}"] & rows
        if isinstance(v, dict):
            out[k] = _restrict(v, m)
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


def _merge_rows(infos: dict[str, Any], reset: dict[str, Any], rows: np.ndarray) -> dict[str, Any]:
    """``infos`` with the per-step keys of sub-envs ``rows`` replaced by their reset infos."""
    out = dict(infos)
    for k, v in reset.items():
        if k.startswith("_"):
            continue
        if isinstance(v, dict):
            out[k] = _merge_rows(infos[k], v, rows)
        else:
            x = infos[k].copy()
            x[rows] = v[rows]
            out[k] = x
    return out
