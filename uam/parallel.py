"""PettingZoo ParallelEnv over the merging-point simulator: one agent per aircraft."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np
from pettingzoo import ParallelEnv

from uam import local
from uam.core import ACTIVE, LEFT, WAITING, MergeSim, StepEvents, global_observation
from uam.local import INTRUDER_FEATURES, OWN_FEATURES
from uam.params import (
    LocalRewardParams,
    RewardParams,
    SectorParams,
    TrafficParams,
    as_action,
    as_int,
    check,
    check_compatible,
)
from uam.scenario import Scenario, sample_scenario

__all__ = ["MergeParallelEnv", "global_observation", "OWN_FEATURES", "INTRUDER_FEATURES"]

_NONE = np.empty(0, dtype=np.int64)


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
    :class:`~uam.centralized.CentralizedController` flies, and a frame every
    second for replays). So that ``agents`` is still empty only once the episode
    is over (PettingZoo's contract, and what ``parallel_to_aec`` needs), every
    aircraft that has not finished is an agent from reset on: one that has not
    arrived yet observes all zeros, earns 0, is never terminated before it has
    flown, and its action is ignored (it is no command, is not counted and costs
    nothing). ``info["in_sector"]`` tells them apart.

    ## Action Space
    ``Discrete(3)`` per aircraft: 0 = slow down by ``v_step``, 1 = hold, 2 = speed up.
    An action is a Python int, a numpy integer scalar or a 0-d integer array
    (the same types :class:`~uam.centralized.CentralizedController` accepts);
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
    ``"human"``). Numbers may be Python or numpy scalars (stored as Python
    int/float); bools are refused where a number is expected. ``traffic`` must fit
    the sector: ``entry_speed`` in ``[v_min, v_max]`` and ``dt <= min_inter_arrival``
    (``ValueError`` at construction otherwise).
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
    """

    metadata = {"name": "uam_merge_parallel_v0", "render_modes": ["rgb_array", "human"], "render_fps": 10}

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
    ):
        for name, value, cls in (
            ("sector", sector, SectorParams),
            ("traffic", traffic, TrafficParams),
            ("reward", reward, RewardParams),
            ("local_reward", local_reward, LocalRewardParams),
        ):
            check(value is None or isinstance(value, cls), name, f"None or a uam.{cls.__name__}", value)
        self.sector = sector or SectorParams()
        traffic = traffic or TrafficParams()
        if n_aircraft is not None:
            n_aircraft = as_int(n_aircraft, "n_aircraft", "an integer >= 1")
            check(n_aircraft >= 1, "n_aircraft", "an integer >= 1", n_aircraft)
            traffic = TrafficParams(**{**traffic.__dict__, "n_aircraft": n_aircraft})
        check_compatible(self.sector, traffic)
        self.traffic = traffic
        n = self.n_aircraft = traffic.n_aircraft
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
        self.possible_agents = [f"aircraft_{i}" for i in range(n)]
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self.agents: list[str] = []
        self._agent_idx = np.empty(0, dtype=np.int64)  # indices of ``agents``
        self.sim = MergeSim(self.sector)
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
            check(
                scenario.n_aircraft == self.n_aircraft,
                "options['scenario']",
                f"a scenario of {self.n_aircraft} aircraft (this env's n_aircraft)",
                f"{scenario.n_aircraft} aircraft",
            )
        if rng is not None:
            self._rng = rng
        elif seed is not None:
            self._rng = np.random.default_rng(seed)
        elif self._rng is None:
            self._rng = np.random.default_rng()
        if scenario is None:
            scenario = sample_scenario(self._rng, self.traffic, self.sector)
        self.commanded[:] = 0
        ev = self.sim.reset(scenario)
        if self.skip_idle:
            ev = self._skip_idle(ev)
        self._set_agents()
        return ev

    def _set_agents(self) -> None:
        """``agents``: aircraft in the sector (``skip_idle``) or not yet finished; none at the end."""
        sim = self.sim
        if sim.terminated:
            idx = _NONE
        elif self.skip_idle:
            idx = sim.active_idx
        else:
            idx = np.flatnonzero(sim.status <= ACTIVE)  # WAITING or ACTIVE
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
        """The aircraft index (slot, arrival order) of agent ``agent``."""
        i = self._index.get(agent) if isinstance(agent, str) else None
        check(i is not None, "agent", f"one of {self.possible_agents[:3]} ... (possible_agents)", agent)
        return i

    def _parse_actions(self, actions: Any) -> list[tuple[int, int]]:
        """Validate the whole actions dict before anything changes: [(aircraft index, action)]."""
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
        report = np.union1d(before, ev.arrived) if ev.arrived.size and not ev.terminated else before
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
        frame = self._renderer.draw(self.sim, commanded=highlight)
        return None if self.render_mode == "human" else frame

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
