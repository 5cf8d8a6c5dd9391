"""PettingZoo ParallelEnv over the merging-point simulator: one agent per aircraft."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields
from typing import Any, NamedTuple

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from uam import _kernels as K
from uam import local
from uam.core import ACTIVE, LEFT, WAITING, BatchSim, MergeSim, StepEvents, global_observation, reward_sum
from uam.local import INTRUDER_FEATURES, OWN_FEATURES
from uam.metrics import stream_metrics
from uam.params import (
    LocalRewardParams,
    RewardParams,
    SectorParams,
    StreamParams,
    TrafficParams,
    as_action,
    as_int,
    check,
    check_compatible,
    with_overrides,
)
from uam.scenario import Scenario, sample_scenario
from uam.stream import StreamSim, check_stream_traffic, sample_stream, stream_records, stream_reward_terms

__all__ = ["MergeParallelEnv", "MergeStreamParallelEnv", "global_observation", "OWN_FEATURES", "INTRUDER_FEATURES"]

_NONE = np.empty(0, dtype=np.int64)
_STREAM_FIELDS = tuple(f.name for f in fields(StreamParams))
_PARAM_FIELDS = frozenset(f.name for cls in (SectorParams, TrafficParams, RewardParams) for f in fields(cls)) - {
    "n_aircraft"
}


class MergeParallelEnv(ParallelEnv):
    """Merging-point sector with one agent per aircraft (after Brittain & Wei's D2MA).

    ## Agents
    ``possible_agents`` are ``"aircraft_0" .. "aircraft_{N-1}"`` in arrival order.
    An aircraft joins ``agents`` on the step it arrives (it is in all five dicts
    that step returns) and leaves when it exits the sector (terminated). A loss of
    separation ends the episode for every aircraft in the sector; an aircraft that
    arrives on that very step is not reported (it never acted).

    Steps in which no aircraft is in the sector need no decision; with
    ``skip_idle=True`` (default) reset and step fly through them, so ``agents``
    is empty only once the episode is over.

    With ``skip_idle=False`` every ``dt`` is a step, empty sky included (the mode
    :class:`~uam.centralized.CentralizedMergeEnv` flies, and a frame every
    second for replays). So that ``agents`` is still empty only once the episode
    is over (PettingZoo's contract, and what ``parallel_to_aec`` needs), every
    aircraft that has not finished is an agent from reset on: one that has not
    arrived yet observes all zeros, earns 0, is never terminated before it has
    flown, and its action is ignored (it is no command, is not counted and costs
    nothing). ``info["in_sector"]`` tells them apart.

    ## Stream mode (continuous operations)
    ``MergeParallelEnv(stream=True)`` (or ``stream=StreamParams(...)``, plus any
    :class:`uam.StreamParams` field as a keyword: ``demand=900``, ``horizon=600``,
    ``slots=10``, ``end_on_loss=True``, ``demand_range=(300, 900)``) flies a stream
    of traffic on :class:`uam.stream.StreamSim` (B = 1, its S columns recycled slots;
    ``sim`` is that StreamSim), the traffic of ``uam/MergeStream-v0``. Agents are
    still ``"aircraft_<k>"``, ``k`` the aircraft's index in the stream scenario
    (scheduled order); ``possible_agents`` names every aircraft a stream of this
    env's parameters can hold (routes x ``ceil(horizon / min_inter_arrival)``), fixed
    at construction. An aircraft becomes an agent when it is admitted to a slot (one
    waiting for a free slot is not an agent yet) and leaves ``agents`` after the step
    it exits on (terminated). ``agents`` are in stream order. A loss of separation
    does **not** end the episode: the pair flies on under its own policy (the
    simulator has no avoidance), each of the two gets the ``collision`` reward on
    the step the encounter begins (counted once per encounter, as
    :class:`~uam.stream.StreamSim` counts them) and the conflict shaping after it;
    with ``end_on_loss=True`` the episode ends there for every agent (terminated),
    as in the paper. Once ``horizon`` has passed, every agent present is truncated;
    an aircraft admitted on that last step is not reported (it never acted). Idle
    seconds are always skipped (``skip_idle=False`` is refused: aircraft that have
    not entered are not agents). Observations and rewards are those of the paper
    mode, computed among the reported agents in stream order (so ties between equal
    distances go to the earlier aircraft, as in the paper mode, whatever their
    slots); an aircraft that exits is seen on its last step at its exit point, even
    when its slot is taken by a new aircraft in the same step. With
    ``team_reward=True`` every agent gets :func:`uam.stream.stream_reward_terms`
    (each encounter costs the episode term). ``state()`` is Eq. 20 over the slots
    (3S,). Infos have two more keys: ``loss`` (bool, it began a loss of separation
    this step) and ``slot`` (int, its slot; -1 once it left); ``success`` is always
    False (a stream is truncated, never completed). :meth:`records` and
    :meth:`operations` give :func:`uam.stream.stream_records` and
    :func:`uam.metrics.stream_metrics` of the stream so far. ``n_aircraft`` is refused
    (``self.n_aircraft`` is None) and ``traffic`` must suit the stream
    (:func:`uam.stream.check_stream_traffic`), as for ``uam/MergeStream-v0``.

    ## Action Space
    ``Discrete(3)`` per aircraft: 0 = slow down by ``v_step``, 1 = hold, 2 = speed up.
    An action is a Python int, a numpy integer scalar or a 0-d integer array
    (the same types :class:`~uam.centralized.CentralizedMergeEnv` accepts);
    bools, floats (even integral ones), strings and ``None`` raise ``ValueError``,
    as does an ``actions`` argument that is not a dict (mapping) keyed by agents
    now in ``agents``. Agents left out of ``actions`` hold their speed. A rejected
    step changes nothing.

    ## Observation Space
    ``Box`` of shape ``(4 + 5 K,)``, float32. Ownship (4 values):

    | index | feature | scaling |
    |---|---|---|
    | 0 | route angle (0 on the exit route) | [0, 360] deg -> [-1, 1] |
    | 1 | speed | [v_min, v_max] -> [-1, 1] |
    | 2 | distance to the merge point | [0, route_length] -> [-1, 1] |
    | 3 | progress past the merge | (progress - L) / L, in [-1, 1] |

    then K intruder blocks of 5, the K closest *relevant* intruders by distance
    (same route segment; different entry routes, which converge; or one on the
    exit route and one on an entry route, both within the outer boundary of the
    merge point), padded with zeros:

    | offset | feature | scaling |
    |---|---|---|
    | 0 | present | 1 or 0 (padding) |
    | 1 | distance to ownship | metres / outer_boundary, in [0, 2 L / outer_boundary] |
    | 2 | along-track gap (intruder progress - own) | metres / L, in [-2, 2] |
    | 3 | intruder speed | [v_min, v_max] -> [-1, 1] |
    | 4 | same route segment | 1 or 0 |

    An aircraft not yet in the sector (``skip_idle=False`` only) observes all
    zeros. ``state()`` is the paper's global observation (Eq. 20), float32 (3N,).

    ## Rewards
    Local (default, ``LocalRewardParams``): ``collision`` for an aircraft involved
    in a loss of separation; otherwise ``conflict * (1 - (d - inner) / (outer - inner))``
    for the closest relevant intruder at distance ``d`` inside the outer boundary;
    plus ``speed * (v - v_min) / (v_max - v_min)``; plus ``command`` on any speed
    change request. With ``team_reward=True`` every aircraft in the sector gets the
    paper's centralized reward (Eq. 26) instead. An aircraft not yet in the sector
    earns 0.

    ## Info
    Every agent's info has the same four keys, with the same types, after reset
    and after every step (chosen over terminal-only keys, so wrappers that batch
    infos see a fixed layout):

    * ``in_sector`` (bool): flying in the sector after this step (False before
      it arrives, after it left, and when it was in the loss of separation);
    * ``commanded`` (bool): its action this step asked for a speed change (False
      at reset, and for an aircraft not yet arrived);
    * ``success`` (bool): True on the last step of an episode in which every
      aircraft left;
    * ``collision`` (bool): True on the last step of an episode ended by a loss
      of separation.

    ## Episode End
    Success when every aircraft has left; failure on the first loss of
    separation (distance <= inner boundary). Episodes always end (every aircraft
    flies at >= v_min), so there is no truncation.

    ## Arguments
    ``n_aircraft`` (N), ``k_intruders`` (K, default 4; ``N - 1`` gives all),
    ``sector``/``traffic``/``reward``/``local_reward`` parameter dataclasses,
    ``team_reward``, ``skip_idle`` (bools), ``render_mode`` (``"rgb_array"`` or
    ``"human"``), ``stream`` (None or False: the paper's episodes; True or a
    :class:`uam.StreamParams`: stream mode) and the ``StreamParams`` fields as keywords
    (stream mode only); any field of ``SectorParams``, ``TrafficParams`` or
    ``RewardParams`` as a keyword too (``accel=1.0``, ``inter_arrival_mean=10``, ...).
    Numbers may be Python or numpy scalars (stored as Python int/float); bools are
    refused where a number is expected. ``traffic`` must fit the sector: ``entry_speed``
    in ``[v_min, v_max]`` and ``dt <= min_inter_arrival`` (``ValueError`` at construction
    otherwise).
    ``reset(options={"scenario": Scenario})`` flies an explicit scenario; ``options``
    must be ``None`` or a dict (other keys are ignored).

    An env pickles and deep-copies at any time, also after rendering (the copy
    draws again with a fresh font and window).

    ## Version History
    * v0: initial version.
    * v0, info and input update (same name, since dynamics, observations and
      rewards are unchanged): every agent's info has the keys of "Info" after
      reset and every step (before: ``{}``, and ``success``/``collision`` only on
      the last step); with ``skip_idle=False`` aircraft that have not arrived are
      agents from reset on (before: ``agents`` was empty in idle seconds, which
      broke ``parallel_to_aec``); bad actions, ``actions`` and ``options`` raise
      ``ValueError``.
    * v0, reporting fix: an aircraft arriving on the step a loss of separation
      ends the episode is no longer in that step's dicts (``parallel_to_aec``
      raised a KeyError deleting the action it never had; about one run in 30 of
      PettingZoo's ``api_test``).
    * v0, stream mode (an option; the paper's mode is unchanged).
    """

    metadata = {"name": "uam_merge_parallel_v0", "render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __new__(cls, *args: Any, stream: StreamParams | bool | None = None, **kwargs: Any):
        # MergeParallelEnv(stream=...) builds the stream mode's own class
        if cls is MergeParallelEnv and stream is not None and not (isinstance(stream, (bool, np.bool_)) and not stream):
            cls = MergeStreamParallelEnv
        return super().__new__(cls)

    def __init__(
        self,
        n_aircraft: int | None = None,
        k_intruders: int = 4,
        sector: SectorParams | None = None,
        traffic: TrafficParams | None = None,
        reward: RewardParams | None = None,
        local_reward: LocalRewardParams | None = None,
        team_reward: bool = False,
        skip_idle: bool = True,
        render_mode: str | None = None,
        stream: StreamParams | bool | None = None,
        **fields_given: Any,
    ):
        for k in fields_given:
            if k not in _STREAM_FIELDS and k not in _PARAM_FIELDS:
                raise TypeError(f"MergeParallelEnv.__init__() got an unexpected keyword argument {k!r}")
        self.stream = _stream_params(stream, {k: v for k, v in fields_given.items() if k in _STREAM_FIELDS})
        for name, value, cls in (
            ("sector", sector, SectorParams),
            ("traffic", traffic, TrafficParams),
            ("reward", reward, RewardParams),
            ("local_reward", local_reward, LocalRewardParams),
        ):
            check(value is None or isinstance(value, cls), name, f"None or a uam.{cls.__name__}", value)
        # a field of SectorParams, TrafficParams or RewardParams as a keyword (accel=1.0, ...)
        p = with_overrides(
            {k: v for k, v in fields_given.items() if k in _PARAM_FIELDS},
            sector=sector or SectorParams(),
            traffic=traffic or TrafficParams(),
            reward=reward or RewardParams(),
        )
        self.sector, traffic, reward = p["sector"], p["traffic"], p["reward"]
        self._check_mode(n_aircraft, skip_idle)
        if n_aircraft is not None:
            n_aircraft = as_int(n_aircraft, "n_aircraft", "an integer >= 1")
            check(n_aircraft >= 1, "n_aircraft", "an integer >= 1", n_aircraft)
            traffic = TrafficParams(**{**traffic.__dict__, "n_aircraft": n_aircraft})
        check_compatible(self.sector, traffic)
        self.traffic = traffic
        self.n_aircraft = traffic.n_aircraft
        n = self._columns(traffic)
        k_intruders = as_int(k_intruders, "k_intruders", "an integer >= 1")
        check(k_intruders >= 1, "k_intruders", "an integer >= 1", k_intruders)
        self.k = k_intruders
        self.reward_params = reward or RewardParams()
        self.local_reward = local_reward or LocalRewardParams()
        for name, value in (("team_reward", team_reward), ("skip_idle", skip_idle)):
            check(isinstance(value, (bool, np.bool_)), name, "True or False", value)
        self.team_reward = bool(team_reward)
        self.skip_idle = bool(skip_idle)
        check(
            render_mode is None or render_mode in self.metadata["render_modes"],
            "render_mode",
            f"None or one of {self.metadata['render_modes']}",
            render_mode,
        )
        self.render_mode = render_mode
        self.possible_agents = [f"aircraft_{i}" for i in range(self._most_agents(traffic))]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._agent_idx = np.empty(0, dtype=np.int64)  # indices of ``agents`` (stream: scenario indices)
        self.sim = self._make_sim(traffic)
        self._rng: np.random.Generator | None = None
        self._renderer = None
        self.commanded: np.ndarray = np.zeros(n, dtype=np.int8)
        s = self.sector
        d_hi = s.crossing_distance / s.outer_boundary
        lo = np.concatenate([[-1, -1, -1, -1], np.tile([0, 0, -2, -1, 0], self.k)]).astype(np.float32)
        hi = np.concatenate([[1, 1, 1, 1], np.tile([1, d_hi, 2, 1, 1], self.k)]).astype(np.float32)
        self._obs_space = gymnasium.spaces.Box(lo, hi, dtype=np.float32)
        self._act_space = gymnasium.spaces.Discrete(3)
        self.state_space = gymnasium.spaces.Box(-1.0, 1.0, (3 * n,), dtype=np.float32)
        self._deltas = np.zeros(n, dtype=np.int64)

    # -- the mode's hooks (MergeStreamParallelEnv has its own) ---------------
    def _check_mode(self, n_aircraft: Any, skip_idle: Any) -> None:
        """Arguments only this mode refuses."""

    def _columns(self, traffic: TrafficParams) -> int:
        """The simulator's columns: N aircraft."""
        return traffic.n_aircraft

    def _most_agents(self, traffic: TrafficParams) -> int:
        return traffic.n_aircraft

    def _make_sim(self, traffic: TrafficParams):
        return MergeSim(self.sector)

    # -- spaces: one shared object for every agent ---------------------------
    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        return self._obs_space

    def action_space(self, agent: str) -> gymnasium.spaces.Discrete:
        return self._act_space

    # -- episode -----------------------------------------------------------
    def begin(
        self,
        seed: int | None = None,
        options: dict[str, Any] | None = None,
        *,
        rng: np.random.Generator | None = None,
    ) -> StepEvents:
        """Start an episode in the simulator without building observations.

        ``rng``, if given, is the generator the traffic is drawn from from now on
        (the centralizer passes its own ``np_random``); otherwise ``seed`` reseeds
        the env's generator.
        """
        check(options is None or isinstance(options, Mapping), "options", "None or a dict", options)
        scenario = (options or {}).get("scenario")
        if scenario is not None:
            check(isinstance(scenario, Scenario), "options['scenario']", "a uam.Scenario", type(scenario).__name__)
            self._check_scenario(scenario)
        if rng is not None:
            self._rng = rng
        elif seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        self.commanded[:] = 0
        return self._begin(scenario)

    def _check_scenario(self, scenario: Scenario) -> None:
        check(
            scenario.n_aircraft == self.n_aircraft,
            "options['scenario']",
            f"a scenario of {self.n_aircraft} aircraft (this env's n_aircraft)",
            f"{scenario.n_aircraft} aircraft",
        )

    def _begin(self, scenario: Scenario | None) -> StepEvents:
        if scenario is None:
            scenario = sample_scenario(self._rng, self.traffic, self.sector)
        ev = self.sim.reset(scenario)
        if self.skip_idle:
            ev = self._skip_idle(ev)
        self._set_agents()
        return ev

    def _set_agents(self) -> None:
        """``agents``: aircraft in the sector (``skip_idle``) or not yet finished; none at the end."""
        sim = self.sim
        idx = np.flatnonzero(local.agents(sim.batch, self.skip_idle)[0])
        self._agent_idx = idx
        self.agents = [self.possible_agents[i] for i in idx]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        self.begin(seed, options)
        idx = self._agent_idx
        return self._observations(idx), self._infos(idx)

    def advance(self, deltas: np.ndarray | None = None) -> StepEvents:
        """One step with per-aircraft commands, without building the five dicts.

        The documented way for a wrapper (the paper's centralizer) to fly this env:
        ``deltas[i]`` in {-1, 0, +1} is aircraft i's command (slow, none, speed up),
        counted and applied as :meth:`step` would; read the result through
        :meth:`state`, ``sim`` (read only) and ``agents``. Returns the step's events.
        In stream mode ``i`` is a slot (:meth:`agent_slot`) and the events are slots.
        """
        sim = self.sim
        ev = sim.step(deltas)
        if self.skip_idle and not ev.terminated and not sim.active.any():
            more = self._skip_idle(ev)
            ev = StepEvents(more.arrived, ev.left, ev.collided, more.terminated, more.success)
        if ev.terminated or ev.arrived.size or ev.left.size:
            self._set_agents()
        return ev

    def _skip_idle(self, ev: StepEvents) -> StepEvents:
        sim = self.sim
        while not sim.terminated and not sim.active.any():
            ev = sim.step(None)
        return ev

    def agent_index(self, agent: str) -> int:
        """The aircraft index of agent ``agent``: its slot and arrival order; in stream mode its
        index in the stream scenario (its slot now: :meth:`agent_slot`)."""
        i = self._index.get(agent) if isinstance(agent, str) else None
        check(i is not None, "agent", f"one of {self.possible_agents[:3]} ... (possible_agents)", agent)
        return i

    def agent_slot(self, agent: str) -> int:
        """The slot (column of ``sim``) agent ``agent`` flies in now; -1 if it is not in ``agents``."""
        self.agent_index(agent)
        return self._index[agent] if agent in self.agents else -1

    def _parse_actions(self, actions: Any) -> list[tuple[int, int]]:
        """Validate the whole actions dict before anything changes: [(aircraft index, action)]
        (in stream mode [(slot, action)])."""
        check(
            isinstance(actions, Mapping),
            "actions",
            "a dict mapping agents in the sector to actions 0 (slow), 1 (hold) or 2 (speed up)",
            actions,
        )
        status = self.sim.status
        out = []
        for agent, a in actions.items():
            i = self._index.get(agent) if isinstance(agent, str) else None
            ok = i is not None and (status[i] == ACTIVE or (not self.skip_idle and status[i] == WAITING))
            check(ok, "actions", f"keyed by agents in the sector now ({self.agents})", agent)
            out.append((i, as_action(a, 3, f"actions[{agent!r}]", "0 (slow), 1 (hold) or 2 (speed up)")))
        return out

    def step(self, actions: dict[str, int]):
        sim = self.sim
        if sim.scenario is None:
            raise RuntimeError("MergeParallelEnv.step called before reset")
        if sim.terminated:
            raise RuntimeError("MergeParallelEnv.step called after the episode ended; call reset")
        parsed = self._parse_actions(actions)
        # valid: from here on the step happens
        deltas = self._deltas
        deltas[:] = 0
        status = sim.status
        for i, a in parsed:
            if status[i] == ACTIVE:  # an aircraft that has not arrived has no say yet
                deltas[i] = a - 1
        self.commanded = deltas != 0
        before = self._agent_idx
        ev = self.advance(deltas)
        # an aircraft arriving on the step the episode ends is not reported: it never acted, and
        # an agent that is done before its first action breaks PettingZoo's parallel_to_aec
        was = np.zeros((1, sim.n), dtype=bool)
        was[0, before] = True
        report = np.flatnonzero(local.reported(was, sim.batch)[0])
        obs = self._observations(report)
        rewards = self._rewards(report, ev)
        names = [self.possible_agents[i] for i in report]
        done = sim.terminated
        status = sim.status
        terminations = {a: bool(done or status[i] >= LEFT) for a, i in zip(names, report)}
        truncations = {a: False for a in names}
        infos = self._infos(report)
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    # -- stream mode only (MergeStreamParallelEnv) -------------------------
    def records(self) -> dict[str, Any]:
        """Stream mode: :func:`uam.stream.stream_records` of the stream so far."""
        raise RuntimeError("MergeParallelEnv.records is for stream mode (stream=True)")

    def operations(self) -> dict[str, float]:
        """Stream mode: :func:`uam.metrics.stream_metrics` of the stream so far."""
        raise RuntimeError("MergeParallelEnv.operations is for stream mode (stream=True)")

    def row_view(self) -> MergeSim:
        """Stream mode: the slots as a :class:`uam.MergeSim` (what the renderer draws)."""
        raise RuntimeError("MergeParallelEnv.row_view is for stream mode (stream=True)")

    def _infos(self, idx: np.ndarray) -> dict[str, dict[str, bool]]:
        """The per-agent infos of ``idx``: the same keys and types every step (see "Info")."""
        sim = self.sim
        success, collision = bool(sim.success), bool(sim.collision)
        flying = sim.status[idx] == ACTIVE
        cmd = self.commanded[idx]
        return {
            self.possible_agents[i]: {
                "in_sector": bool(f),
                "commanded": bool(c),
                "success": success,
                "collision": collision,
            }
            for i, f, c in zip(idx, flying, cmd)
        }

    # -- observations ------------------------------------------------------
    def _members(self, idx: np.ndarray) -> np.ndarray:
        """``idx`` as the (1, N) membership mask of :mod:`uam.local`."""
        m = np.zeros((1, self.n_aircraft), dtype=bool)
        m[0, idx] = True
        return m

    def local_observations(self, idx: np.ndarray) -> np.ndarray:
        """Observations (len(idx), 4 + 5K) of the aircraft ``idx``; zeros for one not yet arrived.

        Intruders are looked for among the aircraft ``idx`` (:func:`uam.local.local_observations`,
        ties in slot order)."""
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return np.zeros((0, 4 + 5 * self.k), dtype=np.float32)
        return local.local_observations(self.sim.batch, self._members(idx), self.k)[0, idx]

    def _observations(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        obs = self.local_observations(idx)
        return {self.possible_agents[i]: obs[r] for r, i in enumerate(idx)}

    # -- rewards -----------------------------------------------------------
    def local_rewards(self, idx: np.ndarray, ev: StepEvents) -> np.ndarray:
        """Brittain-style per-aircraft rewards of the aircraft ``idx`` after a step
        (:func:`uam.local.local_rewards`; ``ev`` is not needed, the state has it)."""
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return np.zeros(0)
        cmd = np.asarray(self.commanded, dtype=bool)[None, :]
        return local.local_rewards(self.sim.batch, self._members(idx), cmd, self.local_reward)[0, idx]

    def _rewards(self, idx: np.ndarray, ev: StepEvents) -> dict[str, float]:
        if self.team_reward:
            if idx.size == 0:
                return {}
            any_cmd = np.array([bool(np.any(self.commanded))])
            r = local.team_rewards(self.sim.batch, self._members(idx), any_cmd, self.reward_params)[0, idx]
        else:
            r = self.local_rewards(idx, ev)
        return {self.possible_agents[i]: float(x) for i, x in zip(idx, r)}

    # -- global view -------------------------------------------------------
    def state(self) -> np.ndarray:
        return global_observation(self.sim)

    def render(self, highlight: np.ndarray | None = None):
        """Draw the sector; ``highlight`` (default: aircraft commanded this step) in orange."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode")
            return None
        from uam.render import Renderer

        if self._renderer is None:
            self._renderer = Renderer(self.sector, human=self.render_mode == "human")
        if highlight is None:
            highlight = np.flatnonzero(self.commanded)
        frame = self._renderer.draw(self._drawn(), commanded=highlight)
        return None if self.render_mode == "human" else frame

    def _drawn(self) -> MergeSim:
        return self.sim

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class MergeStreamParallelEnv(MergeParallelEnv):
    """:class:`MergeParallelEnv` in stream mode (continuous operations; its "Stream mode"):
    what ``MergeParallelEnv(stream=True)`` (or ``stream=StreamParams(...)``) builds. The same
    arguments; ``sim`` is a :class:`uam.stream.StreamSim` with B = 1 and S = ``slots``
    columns, agents join when admitted to a slot and are reported in stream order."""

    # -- the mode's hooks ----------------------------------------------------
    def _check_mode(self, n_aircraft: Any, skip_idle: Any) -> None:
        check(
            n_aircraft is None,
            "n_aircraft",
            "None in stream mode (the demand and horizon set the traffic; slots=... the observation size)",
            n_aircraft,
        )
        check(skip_idle is True or skip_idle is np.True_, "skip_idle", "True in stream mode", skip_idle)

    def _columns(self, traffic: TrafficParams) -> int:
        check_stream_traffic(traffic, self.sector)
        self.n_aircraft = None
        return self.stream.slots

    def _most_agents(self, traffic: TrafficParams) -> int:
        return _most_aircraft(self.stream, traffic, self.sector)

    def _make_sim(self, traffic: TrafficParams) -> StreamSim:
        self._agent_slot = np.empty(0, dtype=np.int64)  # the slots of ``agents``
        self._slot_of: dict[str, int] = {}
        self._view: MergeSim | None = None
        return StreamSim(self.sector, self.stream, traffic, 1)

    def _check_scenario(self, scenario: Scenario) -> None:
        m = len(self.possible_agents)
        check(
            scenario.start_progress is None,
            "options['scenario']",
            "a stream scenario (uam.sample_stream: aircraft enter at their entry points)",
            "a scenario with start_progress",
        )
        check(
            scenario.n_aircraft <= m,
            "options['scenario']",
            f"a stream of at most {m} aircraft (possible_agents; a longer horizon allows more)",
            f"{scenario.n_aircraft} aircraft",
        )

    def _set_agents(self) -> None:
        """``agents``: the aircraft in a slot, in stream order; none at the end."""
        sim = self.sim
        slots = _NONE if sim.done[0] else np.flatnonzero(sim.active[0])
        owners = sim.owner[0, slots]
        order = np.argsort(owners, kind="stable")
        self._agent_slot, self._agent_idx = slots[order], owners[order]
        self.agents = [self.possible_agents[k] for k in self._agent_idx.tolist()]
        self._slot_of = dict(zip(self.agents, self._agent_slot.tolist()))

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None):
        self.begin(seed, options)
        idx = self._agent_idx
        n = idx.size
        rep = _Report(idx, self._agent_slot, np.zeros(n, dtype=bool), np.zeros(n, dtype=bool))
        obs = self._stream_observations(rep, self._stream_view(rep))
        return obs, self._stream_infos(rep, np.zeros(n, dtype=bool))

    def agent_slot(self, agent: str) -> int:
        self.agent_index(agent)
        return self._slot_of.get(agent, -1)

    def _parse_actions(self, actions: Any) -> list[tuple[int, int]]:
        """Validate the whole actions dict before anything changes: [(slot, action)]."""
        check(
            isinstance(actions, Mapping),
            "actions",
            "a dict mapping agents in the sector to actions 0 (slow), 1 (hold) or 2 (speed up)",
            actions,
        )
        out = []
        for agent, a in actions.items():
            i = self._slot_of.get(agent) if isinstance(agent, str) else None
            check(i is not None, "actions", f"keyed by agents in the sector now ({self.agents})", agent)
            out.append((i, as_action(a, 3, f"actions[{agent!r}]", "0 (slow), 1 (hold) or 2 (speed up)")))
        return out

    def _stream_events(self) -> StepEvents:
        sim = self.sim
        return StepEvents(_nz(sim.arrived[0]), _nz(sim.left[0]), _nz(sim.collided[0]), bool(sim.done[0]), False)

    def _skip_idle_stream(self) -> StepEvents:
        sim = self.sim
        while not sim.done[0] and not sim.active[0].any():
            sim.step(None)
        return self._stream_events()

    def _begin(self, scenario: Scenario | None) -> StepEvents:
        explicit = scenario is not None
        if not explicit:
            scenario = sample_stream(self._rng, self.stream, self.traffic, self.sector)
        sim = self.sim
        sim.load([0], [scenario], validate=explicit)
        ev = self._stream_events()
        if not ev.terminated and not sim.active[0].any():
            ev = self._skip_idle_stream()
        self._set_agents()
        return ev

    def advance(self, deltas: np.ndarray | None = None) -> StepEvents:
        """One step with per-slot commands ``deltas`` (:meth:`MergeParallelEnv.advance`; ``i`` is a
        slot, :meth:`agent_slot`), without building the five dicts; the events are slots."""
        sim = self.sim
        if deltas is not None:
            deltas = np.asarray(deltas)
            check(
                deltas.shape == (sim.n,) and deltas.dtype.kind in "iu",
                "deltas",
                f"None or an integer array of shape ({sim.n},) (one command per slot)",
                deltas,
            )
            deltas = np.ascontiguousarray(deltas, dtype=np.int64).reshape(1, sim.n)
        sim.step(deltas)
        ev = self._stream_events()
        if not ev.terminated and not sim.active[0].any():
            more = self._skip_idle_stream()
            ev = StepEvents(more.arrived, ev.left, ev.collided, more.terminated, False)
        self._set_agents()
        return ev

    def step(self, actions: dict[str, int]):
        sim = self.sim
        if sim.scenarios[0] is None:
            raise RuntimeError("MergeParallelEnv.step called before reset")
        if sim.done[0]:
            raise RuntimeError("MergeParallelEnv.step called after the episode ended; call reset")
        parsed = self._parse_actions(actions)
        # valid: from here on the step happens
        deltas = self._deltas
        deltas[:] = 0
        for i, a in parsed:
            deltas[i] = a - 1
        self.commanded = deltas != 0
        ks, sl = self._agent_idx, self._agent_slot
        d0 = deltas[sl]
        los0 = sim.qi[K.Q_LOS, 0, ks]
        self.advance(deltas)
        # an aircraft keeps its slot while in the sector: one whose slot has another owner (or
        # none) left it this step, and the slot may already hold a new aircraft, so its state
        # as it left is the one the simulator kept for it
        stay = sim.owner[0, sl] == ks
        v_exit = sim.qf[K.Q_EXIT_SPEED, 0, ks]
        p_exit = sim.qf[K.Q_EXIT_PROGRESS, 0, ks]
        # the new agents (none once the episode is over: an aircraft admitted then never acts)
        fresh = ~np.isin(self._agent_idx, ks)
        new_k, new_s = self._agent_idx[fresh], self._agent_slot[fresh]
        m = new_k.size
        index = np.concatenate([ks, new_k])
        order = np.argsort(index, kind="stable")
        z = np.zeros(m, dtype=bool)
        nan = np.full(m, np.nan)
        rep = _Report(
            index[order],
            np.concatenate([sl, new_s])[order],
            np.concatenate([~stay, z])[order],
            np.concatenate([d0 != 0, z])[order],
            np.concatenate([v_exit, nan])[order],
            np.concatenate([p_exit, nan])[order],
        )
        new_loss = sim.qi[K.Q_LOS, 0, rep.index] > np.concatenate([los0, np.zeros(m, dtype=los0.dtype)])[order]
        view = self._stream_view(rep)
        obs = self._stream_observations(rep, view)
        r = self._stream_rewards(rep, view, new_loss)
        names = [self.possible_agents[k] for k in rep.index.tolist()]
        rewards = dict(zip(names, r.tolist()))
        ended, horizon = bool(sim.terminated[0]), bool(sim.truncated[0])
        term = (rep.gone | ended).tolist()
        terminations = dict(zip(names, term))
        truncations = {a: horizon and not t for a, t in zip(names, term)}
        infos = self._stream_infos(rep, new_loss)
        if self.render_mode == "human":
            self.render()
        return obs, rewards, terminations, truncations, infos

    def _stream_view(self, rep: _Report) -> _AgentView:
        """The reported agents as the one-row state :mod:`uam.local` reads, columns in stream order."""
        sim, s = self.sim, self.sector
        sl = rep.slot
        status = np.full(sl.size, ACTIVE, dtype=sim.status.dtype)
        progress, speed = sim.progress[0, sl], sim.speed[0, sl]
        x, y = sim.x[0, sl], sim.y[0, sl]
        g = rep.gone
        if g.any():
            status[g] = LEFT
            progress[g], speed[g] = rep.exit_progress[g], rep.exit_speed[g]
            x[g] = -(s.route_length - progress[g])  # on the exit route, as uam.core places it
            y[g] = 0.0
        return _AgentView(s, sim.backend, status, progress, speed, sim.qf[K.Q_ANGLE, 0, rep.index], x, y)

    def _stream_observations(self, rep: _Report, view: _AgentView) -> dict[str, np.ndarray]:
        obs = local.local_observations(view, np.ones((1, view.n), dtype=bool), self.k)[0]
        return {self.possible_agents[k]: obs[r] for r, k in enumerate(rep.index.tolist())}

    def _stream_rewards(self, rep: _Report, view: _AgentView, new_loss: np.ndarray) -> np.ndarray:
        if self.team_reward:
            t = stream_reward_terms(self.sim, np.array([bool(self.commanded.any())]), self.reward_params)[0]
            return np.full(view.n, reward_sum(t))
        r = local.local_rewards(view, np.ones((1, view.n), dtype=bool), rep.commanded[None], self.local_reward)[0]
        r[new_loss] = self.local_reward.collision
        return r

    def _stream_infos(self, rep: _Report, new_loss: np.ndarray) -> dict[str, dict[str, Any]]:
        sim = self.sim
        collision = bool(sim.collision[0])
        flying = ~rep.gone
        if collision:  # the loss that ended the episode (end_on_loss): that pair is out, as in the paper
            flying &= ~sim.collided[0, rep.slot]
        slot = np.where(rep.gone, -1, rep.slot)
        return {
            self.possible_agents[k]: {
                "in_sector": f,
                "commanded": c,
                "success": False,
                "collision": collision,
                "loss": n,
                "slot": i,
            }
            for k, f, c, n, i in zip(
                rep.index.tolist(), flying.tolist(), rep.commanded.tolist(), new_loss.tolist(), slot.tolist()
            )
        }

    def records(self) -> dict[str, Any]:
        """:func:`uam.stream.stream_records` of the stream so far (every aircraft of it)."""
        return stream_records(self.sim, 0)

    def operations(self) -> dict[str, float]:
        """:func:`uam.metrics.stream_metrics` of the stream so far."""
        return stream_metrics(self.records(), self.sector, self.stream)

    def row_view(self) -> MergeSim:
        """The slots as a :class:`uam.MergeSim` (what the renderer draws)."""
        if self._view is None:
            v = self._view = MergeSim(self.sector)
            v.batch, v.n = self.sim, self.sim.n
            for name in BatchSim.ROW_ARRAYS:
                setattr(v, name, getattr(self.sim, name)[0])
        self._view.scenario = self.sim.scenarios[0]
        return self._view

    def _drawn(self) -> MergeSim:
        return self.row_view()

    def state(self) -> np.ndarray:
        return global_observation(self.sim)[0]

    def local_observations(self, idx: np.ndarray) -> np.ndarray:
        raise RuntimeError(
            "MergeParallelEnv.local_observations is for the paper's mode; in stream mode reset and step return them"
        )

    def local_rewards(self, idx: np.ndarray, ev: StepEvents) -> np.ndarray:
        raise RuntimeError(
            "MergeParallelEnv.local_rewards is for the paper's mode; in stream mode reset and step return them"
        )


def _nz(a: np.ndarray) -> np.ndarray:
    return a.nonzero()[0] if np.count_nonzero(a) else _NONE


def _stream_params(stream: Any, fields_given: dict[str, Any]) -> StreamParams | None:
    """The env's :class:`StreamParams` (None in the paper's mode) from ``stream`` and the flat fields."""
    check(
        stream is None or isinstance(stream, (bool, np.bool_, StreamParams)),
        "stream",
        "None, True, False or a uam.StreamParams",
        stream,
    )
    if stream is None or (isinstance(stream, (bool, np.bool_)) and not stream):
        for k, v in fields_given.items():
            check(False, k, "given only in stream mode (stream=True or a uam.StreamParams)", v)
        return None
    base = stream if isinstance(stream, StreamParams) else StreamParams()
    return with_overrides(dict(fields_given), stream=base)["stream"]


def _most_aircraft(stream: StreamParams, traffic: TrafficParams, sector: SectorParams) -> int:
    """An upper bound of the aircraft of one stream (:func:`uam.stream.sample_stream`): on each
    route the k-th arrival comes at >= k min_inter_arrival and before the horizon."""
    if traffic.entry_angles is not None:
        routes = len(traffic.entry_angles)
    else:
        routes = min(max(traffic.n_routes_choices), len(sector.entry_angles))
    return routes * math.ceil(stream.horizon / traffic.min_inter_arrival)


class _Report(NamedTuple):
    """The agents one stream step reports, in stream order."""

    index: np.ndarray
    """Their indices in the stream scenario."""
    slot: np.ndarray
    """Their slots (the one it flew in, for an aircraft that left this step)."""
    gone: np.ndarray
    """Left the sector this step."""
    commanded: np.ndarray
    """Asked for a speed change this step."""
    exit_speed: np.ndarray | None = None
    """For an aircraft that left: its speed and progress at the exit."""
    exit_progress: np.ndarray | None = None


_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}


class _AgentView:
    """One row of aircraft state shaped as a :class:`~uam.core.BatchSim`'s, what :mod:`uam.local`
    reads (``sector``, ``backend``, ``n``, ``batch_size``, ``status``, ``progress``, ``speed``,
    ``route_angle``, ``x``, ``y``, ``pair_i``, ``pair_j``, ``pair_d``); columns are the agents a
    stream step reports, not slots."""

    batch_size = 1

    def __init__(self, sector, backend, status, progress, speed, route_angle, x, y):
        n = self.n = int(status.size)
        self.sector, self.backend = sector, backend
        self.status, self.progress, self.speed = status[None], progress[None], speed[None]
        self.route_angle, self.x, self.y = route_angle[None], x[None], y[None]
        if n not in _TRIU:
            _TRIU[n] = np.triu_indices(n, 1)
        i, j = self.pair_i, self.pair_j = _TRIU[n]
        self.pair_d = np.hypot(x[i] - x[j], y[i] - y[j])[None]
