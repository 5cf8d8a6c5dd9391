"""``uam/MergeStream-v0``: the centralized controller in continuous operations.

:class:`MergeStreamVectorEnv` flies B streams at once on :class:`uam.stream.StreamSim`
(what ``gymnasium.make_vec("uam/MergeStream-v0", num_envs=B)`` builds);
:class:`MergeStreamEnv` is one of them (``gymnasium.make("uam/MergeStream-v0")``). Both
are siblings over the same two pieces: the simulator and the centralized step
(:class:`uam.step.CentralizedStep`), which folds the paper's action space over the S
slots, observes as the paper does over the slots (:func:`uam.core.global_observation`, or
the ``"compliance"`` observation; a slot's command memory is forgotten when a new aircraft
takes it) and pays :func:`uam.stream.stream_reward_terms`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from gymnasium.utils.seeding import np_random
from gymnasium.vector.vector_env import AutoresetMode

from uam.core import BatchSim, MergeSim, RewardComponents
from uam.metrics import stream_metrics
from uam.params import (
    ACTION_TYPES,
    RewardParams,
    SectorParams,
    StreamParams,
    TrafficParams,
    as_action,
    check,
    check_compatible,
    with_overrides,
)
from uam.scenario import Scenario
from uam.step import NO_COMMAND, OBSERVATIONS, CentralizedStep, StepOutput
from uam.stream import StreamSim, check_stream_traffic, sample_stream, stream_records, stream_reward_terms
from uam.vectorize import (
    CentralizedVectorEnv,
    centralized_spaces,
    check_vector_arguments,
    merge_infos,
    reset_rows,
    restrict_infos,
)

__all__ = ["MergeStreamEnv", "MergeStreamVectorEnv", "stream_arguments"]

_NOT_STREAM = {
    "n_aircraft": "the stream has no fixed aircraft count (set demand and horizon; slots = the observation size)",
    "inter_arrival_mean": "the demand sets the arrival rate in the stream (demand=..., aircraft per hour)",
    "inter_arrival_range": "the demand sets the arrival rate in the stream (demand_range=(low, high))",
}


def stream_arguments(
    sector: SectorParams | None = None,
    traffic: TrafficParams | None = None,
    reward: RewardParams | None = None,
    stream: StreamParams | None = None,
    observation: str = "paper",
    **overrides: Any,
) -> dict[str, Any]:
    """Check the stream env's arguments (as ``uam/Merge-v0`` checks its own) and return the
    dataclasses ``sector``, ``traffic``, ``reward``, ``stream`` and ``observation``."""
    check(
        isinstance(observation, str) and observation in OBSERVATIONS,
        "observation",
        f"one of {list(OBSERVATIONS)}",
        observation,
    )
    for k, why in _NOT_STREAM.items():
        check(k not in overrides, k, f"not given to uam/MergeStream-v0 ({why})", overrides.get(k))
    for name, obj, cls in (
        ("sector", sector, SectorParams),
        ("traffic", traffic, TrafficParams),
        ("reward", reward, RewardParams),
        ("stream", stream, StreamParams),
    ):
        check(obj is None or isinstance(obj, cls), name, f"None or a uam.{cls.__name__}", type(obj).__name__)
    p = with_overrides(
        overrides,
        sector=sector or SectorParams(),
        traffic=traffic or TrafficParams(),
        reward=reward or RewardParams(),
        stream=stream or StreamParams(),
    )
    check_compatible(p["sector"], p["traffic"])
    check_stream_traffic(p["traffic"], p["sector"])
    return {**p, "observation": observation}


class MergeStreamVectorEnv(CentralizedVectorEnv):
    """``num_envs`` streams of ``uam/MergeStream-v0`` advanced together.

    ## Action Space
    Per sub-env ``Discrete(2S + 1)``: 0 no command, ``2i + 1`` slow the aircraft in slot
    i, ``2i + 2`` speed it up; :meth:`action_masks` ``(num_envs, 2S + 1)``.

    ## Observation Space
    Per sub-env ``Box(-1, 1, (3S,))`` (Eq. 20 over the slots; a free slot is zeros) or
    ``(5S,)`` with ``observation="compliance"``. A slot that takes a new aircraft shows it
    at its entry point, with no command memory.

    ## Rewards
    :func:`uam.stream.stream_reward_terms` (any of :data:`uam.params.OBJECTIVES`):
    the paper's terms over the slots, each loss of separation costing the episode term.

    ## Episode End
    Truncated once ``StreamParams.horizon`` has passed (default one hour); terminated at
    the first loss of separation only with ``end_on_loss=True``. Autoreset as
    :class:`uam.vector.MergeVectorEnv` (``"NextStep"`` default, or ``"SameStep"``).

    ## Info
    Every step: ``active`` (S,), ``reward_components``, ``commanded``, ``valid_action``,
    ``waiting`` (aircraft waiting for a slot), ``losses`` (encounters begun this step).
    At the episode's end also ``operations``: :func:`uam.metrics.stream_metrics` of the
    episode (losses per flight hour, throughput, delay, commands, occupancy).

    ## Arguments
    ``num_envs``, ``autoreset_mode``, ``backend``, ``observation``, the dataclasses
    ``sector``, ``traffic``, ``reward``, ``stream`` (:class:`uam.StreamParams`) and any
    of their fields as keywords (``demand=900``, ``slots=20``, ``horizon=600``,
    ``end_on_loss=True``, ``objective="delay"``, ``entry_angles=(165, 195)``, ...);
    ``n_aircraft``, ``inter_arrival_mean`` and ``inter_arrival_range`` are refused (the
    demand sets the traffic). ``reset(options={"scenario": Scenario})`` flies an explicit
    stream (:func:`uam.stream.sample_stream`), ``{"scenarios": [...]}`` one per sub-env,
    ``{"reset_mask": ...}`` resets only some.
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
        p = stream_arguments(**kwargs)
        self.sector, self.traffic, self.reward_params = p["sector"], p["traffic"], p["reward"]
        self.stream, self.observation = p["stream"], p["observation"]
        self.slots = self.stream.slots
        sim = StreamSim(self.sector, self.stream, self.traffic, int(num_envs), backend=backend)
        self._bind(sim, CentralizedStep(sim, self.reward_params, self.observation, stream_reward_terms), num_envs,
                   autoreset_mode)  # fmt: skip

    # -- episodes ----------------------------------------------------------

    def _load(self, rows: np.ndarray, scenarios: list[Scenario] | None) -> None:
        drawn = scenarios is None
        if drawn:
            scenarios = []
            for r in rows.tolist():
                if self._rngs[r] is None:
                    self._rngs[r], _ = np_random()
                scenarios.append(sample_stream(self._rngs[r], self.stream, self.traffic, self.sector))
        self.sim.load(rows, scenarios, validate=not drawn)
        self.step_fn.clear(rows)

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        rows, scenarios = reset_rows(self._rngs, seed, options)
        self._load(rows, scenarios)
        self._autoreset[rows] = False
        self._started = True
        return self._observe().copy(), self._step_infos(rows, reset=True)

    # -- one step ----------------------------------------------------------

    def advance(self, actions) -> tuple[np.ndarray, ...]:
        """One step without Gymnasium's info dicts and without autoreset of the sub-envs that end
        now: ``(fresh, slot, valid, terms, rewards, terminated, truncated, obs)`` (``fresh``: the
        sub-envs reset by a pending NextStep autoreset, whose actions were ignored). For flyers
        that manage episodes themselves (``uam_baselines``' stream evaluation)."""
        if not self._started:
            raise RuntimeError("MergeStreamVectorEnv.step called before reset")
        a = self._parse_actions(actions)
        sim = self.sim
        fresh = self._autoreset.copy()
        if fresh.any():
            a = np.where(fresh, 0, a)
            self._load(np.flatnonzero(fresh), None)
        go = ~fresh & ~sim.done
        out = self.step_fn(a, rows=None if go.all() else go)
        terminated = sim.terminated & go
        truncated = sim.truncated & go & ~terminated
        return fresh, out.slot, out.valid, out.terms, out.reward, terminated, truncated, self._observe()

    def operations(self, row: int) -> dict[str, float]:
        """:func:`uam.metrics.stream_metrics` of sub-env ``row``'s episode so far."""
        return stream_metrics(stream_records(self.sim, row), self.sector, self.stream)

    def step_arrays(self, actions):
        """A step without info dicts, for learners: ``(obs, rewards, done, final)``; sub-envs
        that ended (terminated or truncated) are reset in this same step, ``final["rows"]``
        lists them with their ``operations`` (one dict each) and last ``obs``."""
        _, _, _, _, rewards, terminated, truncated, obs = self.advance(actions)
        done = terminated | truncated
        rows = np.flatnonzero(done)
        final: dict[str, Any] = {"rows": rows}
        if rows.size:
            final["obs"] = obs[rows].copy()
            final["operations"] = [self.operations(r) for r in rows.tolist()]
            final["truncated"] = truncated[rows].copy()
            self._load(rows, None)
            obs = self._observe()
        self._autoreset[...] = False
        return obs.copy(), rewards, done, final

    def step(self, actions):
        fresh, slot, valid, terms, rewards, terminated, truncated, obs = self.advance(actions)
        b = self.num_envs
        infos = self._step_infos(np.arange(b), reset=False, slot=slot, valid=valid, terms=terms)
        end = terminated | truncated
        if end.any():
            ops = [self.operations(r) if end[r] else None for r in range(b)]
            first = next(o for o in ops if o is not None)
            # each key with its own type (int counts, float rates), as SyncVectorEnv batches the single env's
            infos["operations"] = {
                k: np.array([o[k] if o else 0 for o in ops], dtype=type(v)) for k, v in first.items()
            }
            for k in first:
                infos["operations"][f"_{k}"] = end.copy()
            infos["_operations"] = end.copy()
            if self.autoreset_mode == AutoresetMode.SAME_STEP:
                rows = np.flatnonzero(end)
                final_obs = np.full(b, None, dtype=object)
                for r in rows.tolist():
                    final_obs[r] = obs[r].copy()
                final_info = restrict_infos(infos, end)
                self._load(rows, None)
                obs = self._observe()
                reset = self._step_infos(rows, reset=True)
                infos = merge_infos({k: v for k, v in infos.items() if "operations" not in k}, reset, rows)
                infos.update(final_obs=final_obs, _final_obs=end.copy())
                infos.update(final_info=final_info, _final_info=end.copy())
        if self.autoreset_mode == AutoresetMode.NEXT_STEP:
            self._autoreset = end.copy()
        return obs.copy(), rewards, terminated, truncated, infos

    def _step_infos(self, rows: np.ndarray, reset: bool, slot=None, valid=None, terms=None) -> dict[str, Any]:
        b, s, sim = self.num_envs, self.slots, self.sim
        mask = np.zeros(b, dtype=bool)
        mask[rows] = True
        active = np.zeros((b, s), dtype=bool)
        active[rows] = sim.active[rows]
        comps: dict[str, Any] = {}
        for j, k in enumerate(self.reward_params.terms):
            comps[k] = np.zeros(b) if terms is None else terms[:, j].copy()
            comps[f"_{k}"] = mask.copy()
        commanded = np.full(b, NO_COMMAND, dtype=np.int64) if slot is None else slot.copy()
        return {
            "active": active,
            "_active": mask.copy(),
            "reward_components": comps,
            "_reward_components": mask.copy(),
            "commanded": commanded,
            "_commanded": mask.copy(),
            "valid_action": mask.copy() if valid is None else valid.copy(),
            "_valid_action": mask.copy(),
            "waiting": np.where(mask, sim.n_waiting, 0),
            "_waiting": mask.copy(),
            "losses": np.where(mask, 0 if reset else sim.new_los, 0),
            "_losses": mask.copy(),
        }


class MergeStreamEnv(gymnasium.Env):
    """``uam/MergeStream-v0``: one stream of continuous traffic (see :class:`MergeStreamVectorEnv`
    for the spaces, rewards, episode end and arguments, which are the same).

    Per step ``info``: ``active``, ``reward_components`` (they sum to the reward),
    ``commanded`` (slot, -1 for none), ``valid_action``, ``waiting``, ``losses``; at the
    end also ``operations`` (:func:`uam.metrics.stream_metrics`). Actions as
    ``uam/Merge-v0`` takes them (a Python or numpy integer, or a 0-d integer array).
    ``render_mode`` ``"rgb_array"`` or ``"human"`` draws the sector (slot numbers).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, backend: str = "auto", **kwargs: Any):
        check(
            render_mode is None or render_mode in self.metadata["render_modes"],
            "render_mode",
            f"None or one of {self.metadata['render_modes']}",
            render_mode,
        )
        p = stream_arguments(**kwargs)
        self.sector, self.traffic, self.stream = p["sector"], p["traffic"], p["stream"]
        self.reward_params, self.observation = p["reward"], p["observation"]
        self.slots = self.stream.slots
        self.observation_space, self.action_space = centralized_spaces(self.observation, self.slots)
        self.sim = StreamSim(self.sector, self.stream, self.traffic, 1, backend=backend)
        self.step_fn = CentralizedStep(self.sim, self.reward_params, self.observation, stream_reward_terms)
        self.render_mode = render_mode
        self._renderer = None
        self._view: MergeSim | None = None
        self._a = np.zeros(1, dtype=np.int64)
        self._last_commanded = NO_COMMAND
        self._started = False

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        check(options is None or isinstance(options, Mapping), "options", "None or a dict", options)
        super().reset(seed=seed)
        sc = (options or {}).get("scenario")
        explicit = sc is not None
        if explicit:
            check(isinstance(sc, Scenario), "options['scenario']", "a uam.Scenario", type(sc).__name__)
        else:
            sc = sample_stream(self.np_random, self.stream, self.traffic, self.sector)
        self.sim.load([0], [sc], validate=explicit)  # a drawn one comes from traffic checked against the sector
        self.step_fn.clear(0)
        self._started = True
        self._last_commanded = NO_COMMAND
        obs = self.step_fn.observe()[0].copy()
        info = self._info(None)
        if self.render_mode == "human":
            self.render()
        return obs, info

    def action_masks(self) -> np.ndarray:
        return self.step_fn.masks()[0]

    def step(self, action):
        if not self._started:
            raise RuntimeError("MergeStreamEnv.step called before reset")
        sim = self.sim
        if sim.done[0]:
            raise RuntimeError("MergeStreamEnv.step called after the episode ended; call reset")
        n = 2 * self.slots + 1
        self._a[0] = as_action(action, n, "action", f"an integer in [0, {n - 1}] ({ACTION_TYPES})")
        out = self.step_fn(self._a)
        info = self._info(out)
        terminated, truncated = bool(sim.terminated[0]), bool(sim.truncated[0]) and not sim.terminated[0]
        if terminated or truncated:
            info["operations"] = self.operations()
        self._last_commanded = int(out.slot[0])
        if self.render_mode == "human":
            self.render()
        return self.step_fn.observe()[0].copy(), float(out.reward[0]), terminated, truncated, info

    def operations(self) -> dict[str, float]:
        """:func:`uam.metrics.stream_metrics` of the stream so far (``info["operations"]`` at its end)."""
        return stream_metrics(stream_records(self.sim, 0), self.sector, self.stream)

    def _info(self, out: StepOutput | None) -> dict[str, Any]:
        """The step's info (after reset: ``out`` None), the keys and types of every step."""
        sim, terms = self.sim, self.reward_params.terms
        return {
            "active": sim.active[0].copy(),
            "reward_components": RewardComponents(
                zip(terms, [0.0] * len(terms) if out is None else out.terms[0].tolist())
            ),
            "commanded": NO_COMMAND if out is None else int(out.slot[0]),
            "valid_action": True if out is None else bool(out.valid[0]),
            "waiting": int(sim.n_waiting[0]),
            "losses": 0 if out is None else int(sim.new_los[0]),
        }

    def row_view(self) -> MergeSim:
        """The stream's slots as a :class:`uam.MergeSim` (what the renderer draws)."""
        if self._view is None:
            v = self._view = MergeSim(self.sector)
            v.batch, v.n = self.sim, self.slots
            for name in BatchSim.ROW_ARRAYS:
                setattr(v, name, getattr(self.sim, name)[0])
        self._view.scenario = self.sim.scenarios[0]
        return self._view

    def render(self):
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode")
            return None
        from uam.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.sector, human=self.render_mode == "human")
        hl = [] if self._last_commanded < 0 else [self._last_commanded]
        frame = self._renderer.draw(self.row_view(), commanded=np.array(hl, dtype=int))
        return None if self.render_mode == "human" else frame

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
