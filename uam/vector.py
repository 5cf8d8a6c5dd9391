"""The paper's environment for B episodes at once: a Gymnasium vector env over the batched core.

``gymnasium.make_vec("uam/Merge-v0", num_envs=B)`` (``vectorization_mode``
``"vector_entry_point"``, the default for this id) builds :class:`MergeVectorEnv`:
the simulator advances all B episodes with array operations
(:class:`uam.core.BatchSim`), and the paper's centralizer folding
(:class:`uam.step.CentralizedStep`) runs on the whole batch, the same step
:class:`uam.CentralizedMergeEnv` runs with B = 1.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils.seeding import np_random
from gymnasium.vector.vector_env import AutoresetMode

from uam.core import BatchSim
from uam.params import check, merge_arguments
from uam.scenario import Scenario, sample_batch, sample_scenario
from uam.step import NO_COMMAND, OBSERVATIONS, CentralizedStep
from uam.vectorize import (
    STEP_INFO_KEYS,
    CentralizedVectorEnv,
    check_vector_arguments,
    merge_infos,
    reset_rows,
    restrict_infos,
    unbatch_info,
)

__all__ = ["MergeVectorEnv", "SAMPLERS", "unbatch_info"]

SAMPLERS = ("batched", "per-env")
"""How :class:`MergeVectorEnv` draws its episodes (see its "Seeding and the sampler")."""


class MergeVectorEnv(CentralizedVectorEnv):
    """``num_envs`` copies of ``uam/Merge-v0`` advanced together.

    With ``sampler="per-env"``, sub-env i behaves exactly as a
    :class:`uam.CentralizedMergeEnv` with the same arguments: step by step the same observations, rewards, terminations
    and infos (batched as :class:`gymnasium.vector.SyncVectorEnv` batches them:
    each key an array over sub-envs with a ``"_key"`` mask; the terminal-only
    keys are masked to the sub-envs that ended), bit for bit.

    ## Seeding and the sampler
    ``sampler="batched"`` (default): the episodes of all sub-envs are drawn from
    one generator, many at once (:func:`uam.scenario.sample_batch`: the same
    distribution as the single env's, drawn with array operations, which makes
    resets nearly free). ``reset(seed=s)`` (an int) seeds that generator; the run
    is reproducible from ``s``, but which scenario a sub-env gets depends on
    ``num_envs`` and on the order episodes end (as in Gymnasium's own batched
    ``CartPoleVectorEnv``).

    ``sampler="per-env"``: as ``SyncVectorEnv``, ``reset(seed=s)`` seeds sub-env i
    as a single env's ``reset(seed=s + i)`` (a list seeds each one), so each
    sub-env's first episode is the single env's, and its later episodes come from
    its own generator (they do not depend on ``num_envs``). With it, sub-env i is
    step for step the single env (the equality below); the project's trainers use
    it, so their recipes give the shipped policies.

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
    ``num_envs``, ``autoreset_mode``, ``sampler``, ``backend`` (``"auto"``: compiled loops if
    numba is installed, else numpy; identical results), and everything
    :class:`uam.CentralizedMergeEnv` takes (``n_aircraft``, ``sector``,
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
        sampler: str = "batched",
        **kwargs: Any,
    ):
        check_vector_arguments(num_envs, autoreset_mode, render_mode)
        check(sampler in SAMPLERS, "sampler", f"one of {list(SAMPLERS)}", sampler)
        self.sampler = sampler
        observation = kwargs.pop("observation", "paper")
        check(
            isinstance(observation, str) and observation in OBSERVATIONS,
            "observation",
            f"one of {list(OBSERVATIONS)}",
            observation,
        )
        p = merge_arguments(**kwargs)  # checks every argument exactly as the single env does
        self.sector, self.traffic, self.reward_params = p["sector"], p["traffic"], p["reward"]
        grid = self.sector.entry_angles
        check(  # the single env refuses them at reset (its scenarios are validated); drawn ones here are not
            self.traffic.entry_angles is None or set(self.traffic.entry_angles) <= set(grid),
            "TrafficParams.entry_angles",
            f"None or angles on the sector's grid {grid} deg",
            self.traffic.entry_angles,
        )
        self.observation = observation
        n = self.n_aircraft = self.traffic.n_aircraft
        sim = BatchSim(self.sector, n, int(num_envs), backend=backend)
        self._bind(sim, CentralizedStep(sim, self.reward_params, observation), num_envs, autoreset_mode)
        self._rng: np.random.Generator | None = None  # the batched sampler's generator
        self._batch = None  # its drawn scenarios not flown yet: (ScenarioBatch, next index)
        self._block = max(int(num_envs), 64)

    # -- episodes ----------------------------------------------------------

    def _load(self, rows: np.ndarray, scenarios: list[Scenario] | None) -> None:
        drawn = scenarios is None
        if drawn and self.sampler == "batched":
            k = rows.size
            if self._batch is None or len(self._batch[0]) - self._batch[1] < k:
                if self._rng is None:
                    self._rng, _ = np_random()
                self._batch = (sample_batch(self._rng, max(self._block, k), self.traffic, self.sector), 0)
            batch, i = self._batch
            self.sim.load_batch(rows, batch, np.arange(i, i + k))
            self._batch = (batch, i + k)
            self.step_fn.clear(rows)
            return
        if drawn:
            scenarios = []
            for r in rows.tolist():
                if self._rngs[r] is None:
                    self._rngs[r], _ = np_random()
                scenarios.append(sample_scenario(self._rngs[r], self.traffic, self.sector))
        self.sim.load(rows, scenarios, validate=not drawn)  # drawn from traffic checked against the sector
        self.step_fn.clear(rows)

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        if self.sampler == "batched":
            check(
                seed is None or (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool)),
                "seed",
                "None or an int (sampler='batched' draws every sub-env's episodes from one generator; "
                "seeds per sub-env need sampler='per-env')",
                seed,
            )
            if seed is not None:
                self._rng, _ = np_random(int(seed))
                self._batch = None
            seed = None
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
    def _advance(self, actions) -> tuple[np.ndarray, ...]:
        """The step's arrays: (fresh, slot, valid, terms, rewards, terminated, obs)."""
        if not self._started:
            raise RuntimeError("MergeVectorEnv.step called before reset")
        a = self._parse_actions(actions)
        fresh = self._autoreset.copy()  # NextStep: these sub-envs reset now; their actions are ignored
        go = None
        if fresh.any():
            a = np.where(fresh, 0, a)
            self._load(np.flatnonzero(fresh), None)
            go = ~fresh
        out = self.step_fn(a, rows=go)
        terminated = self.sim.terminated & ~fresh
        return fresh, out.slot, out.valid, out.terms, out.reward, terminated, self._observe()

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
                final_info = restrict_infos(infos, terminated)
                self._load(rows, None)
                obs = self._observe()
                kept = {k: v for k, v in infos.items() if k in STEP_INFO_KEYS}
                infos = merge_infos(kept, self._reset_infos(rows), rows)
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
