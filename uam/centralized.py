"""The paper's single-agent view: one controller commands at most one aircraft a step."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np

from uam import _kernels as K
from uam.core import RewardComponents, changes_speed, global_observation, team_reward_terms
from uam.parallel import MergeParallelEnv
from uam.params import RewardParams, SectorParams, TrafficParams, as_action, check, with_overrides

__all__ = [
    "CentralizedController",
    "CommandMemory",
    "NO_COMMAND",
    "OBSERVATIONS",
    "observation_size",
    "action_masks",
    "decode_action",
    "decode_observation",
    "fold_actions",
]

NO_COMMAND = -1
"""``info["commanded"]`` of a step without a command (action 0), and after reset."""


def decode_action(action: int) -> tuple[int | None, int]:
    """Paper action -> (aircraft index or None, delta): 0 none, 2i+1 slow i, 2i+2 speed up i."""
    if action == 0:
        return None, 0
    i, r = divmod(action - 1, 2)
    return i, (-1 if r == 0 else 1)


# -- the folding: the paper's one agent over per-aircraft commands, for B episodes at once --


def fold_actions(sim, actions: np.ndarray, deltas: np.ndarray) -> tuple[np.ndarray, ...]:
    """Paper actions ``(B,)`` of the episodes of ``sim`` (a :class:`uam.core.BatchSim`) ->
    per-aircraft commands: fills ``deltas`` ``(B, N)`` with -1/0/+1 and returns, per episode,
    ``slot`` (commanded aircraft, ``NO_COMMAND`` for action 0), ``delta`` (-1, 0, +1),
    ``valid`` (no command, or one that changes a speed: :func:`uam.core.changes_speed`) and
    ``inactive`` (a command to an aircraft not in the sector), judged before the step."""
    nb = actions.shape[0]
    s = sim.sector
    if sim.backend == "numba":
        slot = np.empty(nb, dtype=np.int64)
        delta = np.empty(nb, dtype=np.int64)
        valid = np.empty(nb, dtype=bool)
        inactive = np.empty(nb, dtype=bool)
        K.fold(actions, deltas, slot, delta, valid, inactive, sim.flags, sim.floats, s.v_min, s.v_max)
        return slot, delta, valid, inactive
    a = actions
    cmd = a > 0
    slot = np.where(cmd, (a - 1) >> 1, NO_COMMAND)
    delta = np.where(cmd, ((a - 1) & 1) * 2 - 1, 0)
    deltas[...] = 0
    rows = cmd.nonzero()[0]
    if rows.size:
        deltas[rows, slot[rows]] = delta[rows]
    r = np.arange(nb)
    k = np.maximum(slot, 0)
    act = sim.active[r, k]
    valid = ~cmd | changes_speed(act, sim.speed[r, k], delta, s)
    return slot, delta, valid, cmd & ~act


def action_masks(sim, sector: SectorParams) -> np.ndarray:
    """Valid paper actions ``(B, 2N + 1)`` (``(2N + 1,)`` for one episode): no-op always;
    a command when it would change its aircraft's speed (:func:`uam.core.changes_speed`)."""
    active, speed = sim.active, sim.speed
    m = np.empty((*active.shape[:-1], 2 * active.shape[-1] + 1), dtype=bool)
    m[..., 0] = True
    m[..., 1::2] = changes_speed(active, speed, -1, sector)
    m[..., 2::2] = changes_speed(active, speed, 1, sector)
    return m


# -- the observations ------------------------------------------------------------

OBSERVATIONS = ("paper", "compliance")
"""The centralized observations: ``"paper"`` (Eq. 20, ``3N``) and ``"compliance"``
(Eq. 20 followed by, per slot, the last command and whether the speed followed: ``5N``)."""


def observation_size(observation: str, n_aircraft: int) -> int:
    """Length of the centralized observation ``observation`` for ``n_aircraft`` slots."""
    check(observation in OBSERVATIONS, "observation", f"one of {list(OBSERVATIONS)}", observation)
    return (3 if observation == "paper" else 5) * n_aircraft


class CommandMemory:
    """What the controller has seen of its own commands, per episode and slot: the state
    behind the ``"compliance"`` observation.

    ``last`` ``(B, N)`` int8: the last command that should have changed the aircraft's
    speed (-1 slow down, +1 speed up, 0 none yet); ``followed`` ``(B, N)`` int8: +1 if the
    speed changed on that step, -1 if it did not (the aircraft ignores commands), 0
    none yet. Commands that cannot change a speed (to an aircraft outside the sector or
    at the envelope limit) are not recorded. Everything here is observable from the
    controller's side: its own commands and the speeds before and after.
    """

    def __init__(self, batch_size: int, n_aircraft: int):
        self.last = np.zeros((batch_size, n_aircraft), dtype=np.int8)
        self.followed = np.zeros((batch_size, n_aircraft), dtype=np.int8)
        self._rows = np.zeros(0, dtype=np.int64)
        self._slots = np.zeros(0, dtype=np.int64)
        self._delta = np.zeros(0, dtype=np.int64)
        self._v0 = np.zeros(0)

    def clear(self, rows) -> None:
        """Forget the episodes in ``rows`` (new episodes start there)."""
        self.last[rows] = 0
        self.followed[rows] = 0

    def before_step(self, sim, slot: np.ndarray, delta: np.ndarray, valid: np.ndarray, rows=None) -> None:
        """Note the step's commands (:func:`fold_actions`' ``slot``, ``delta``, ``valid``)
        and the speeds they should change, before ``sim.step``; ``rows`` (bool ``(B,)``)
        are the episodes that step."""
        go = (slot >= 0) & valid
        if rows is not None:
            go &= rows
        r = np.flatnonzero(go)
        self._rows, self._slots, self._delta = r, slot[r], delta[r]
        self._v0 = sim.speed[r, self._slots].copy()

    def after_step(self, sim) -> None:
        """Record, after ``sim.step``, whether each noted command's speed followed."""
        r, k = self._rows, self._slots
        if r.size:
            self.last[r, k] = self._delta
            self.followed[r, k] = np.where(np.abs(sim.speed[r, k] - self._v0) > 1e-9, 1, -1)
        self._rows = self._rows[:0]

    def observe(self, sim, observation: str, out: np.ndarray | None = None) -> np.ndarray:
        """The observation ``observation`` of every episode of ``sim`` (a BatchSim), ``(B, D)``
        float32: Eq. 20 (:func:`uam.core.global_observation`), then for ``"compliance"``
        ``last`` and ``followed`` of each slot (0 for slots not in the sector)."""
        paper = global_observation(sim)
        if observation == "paper":
            if out is None:
                return paper
            out[...] = paper
            return out
        n = sim.n
        if out is None:
            out = np.empty((sim.batch_size, 5 * n), dtype=np.float32)
        out[:, : 3 * n] = paper
        np.multiply(self.last, sim.active, out=out[:, 3 * n : 4 * n], casting="unsafe")
        np.multiply(self.followed, sim.active, out=out[:, 4 * n :], casting="unsafe")
        return out


class CentralizedController(gymnasium.Env):
    """Centralized merging-point controller of Santana (2023), ``uam/Merge-v0``.

    Wraps :class:`~uam.parallel.MergeParallelEnv` (flying every idle second, as
    the paper does) and folds its N agents into one.

    ## Action Space
    ``Discrete(2N + 1)`` (Eq. 21): 0 = no command; ``2i + 1`` = slow aircraft i by
    ``v_step``; ``2i + 2`` = speed it up (i from 0, in arrival order). A command to
    an aircraft not in the sector, or one already at the envelope limit, changes
    nothing and is counted as invalid. :meth:`action_masks` gives the valid ones
    (sb3-contrib convention). Blocked aircraft (communication loss) accept the
    command silently and ignore it, so the mask does not reveal them.

    An action is a Python int, a numpy integer scalar or a 0-d integer array (what
    SB3's ``predict`` returns for one observation), the same types
    :class:`~uam.parallel.MergeParallelEnv` accepts per agent. Bools and
    ``np.bool_``, floats (even integral ones, NaN, infinity), strings and ``None``
    raise ``ValueError``, as does a value outside the space; a rejected step
    changes nothing (no counter, no time, no speed).

    ## Observation Space
    ``Box(-1, 1, (3N,), float32)`` (Eq. 20), or with ``observation="compliance"``
    ``(5N,)``: the same 3N values, then for each slot the last command that should
    have changed its speed (-1, 0 none, +1) and whether the speed followed it (+1,
    -1 ignored, 0 none): a blocked aircraft becomes visible after one command
    (:class:`CommandMemory`). Slot i = aircraft i:

    | index | feature | range mapped to [-1, 1] |
    |---|---|---|
    | 3i | route angle, 0 on the exit route | [0, 360] deg |
    | 3i + 1 | speed | [v_min, v_max] = [30, 90] m/s |
    | 3i + 2 | distance to the merge point (always positive) | [0, route_length] = [0, 1800] m |

    Slots of aircraft not yet arrived or already gone are ``[0, 0, 0]``.

    ## Rewards
    Eq. 26 with ``RewardParams`` (Table 2: L = 10, beta_s = -0.005, beta_v = 0.01,
    beta_u = -0.1): on the terminal step +L (success) or -L (collision); otherwise
    separation + speed + action terms. ``info["reward_components"]`` holds the
    named terms; they sum to the reward. ``objective="delay"`` (a field of
    ``RewardParams``, :data:`uam.params.OBJECTIVES`) pays ``beta_t`` per
    aircraft-second in the sector instead of the speed term, and ``-loss_penalty``
    on a collision; its terms are ``episode``, ``separation``, ``delay``, ``action``.

    ## Episode End
    Terminated on the first pair at <= 75 m (collision) or when all N aircraft
    have left (success). Never truncated: every aircraft flies at >= v_min.

    ## Info
    Type-stable, so that Gymnasium's vector envs (which batch an info key with the
    type it first had) and SB3 work. After reset and after every step:

    * ``active`` (bool array (N,)): aircraft in the sector;
    * ``reward_components`` (dict of 4 floats: ``episode``, ``separation``,
      ``speed``, ``action``): they sum to the reward (all 0.0 after reset);
    * ``commanded`` (int): slot commanded this step; ``-1`` (``NO_COMMAND``)
      for action 0 and after reset;
    * ``valid_action`` (bool): the command changed a speed, or there was none
      (True after reset).

    On the terminal step only, also (always these types):

    * ``success``, ``collision`` (bool): how the episode ended;
    * ``crossing_times`` (float array (N,)): s per aircraft, NaN if it did not exit;
    * ``n_commands`` (int array (N,)): commands per aircraft;
    * ``n_actions`` (int): commands (actions != 0) in the episode;
    * ``n_invalid`` (int): commands that changed nothing (aircraft not in the
      sector or at the speed limit);
    * ``n_inactive`` (int): commands to aircraft not in the sector (the paper's
      "invalid actions").

    ## Arguments
    ``n_aircraft``; ``sector``, ``traffic``, ``reward`` dataclasses; any field of
    them as a keyword (``inter_arrival_mean=10``, ``n_routes_choices=(4,)``,
    ``entry_angles=(165, 195)``, ``beta_u=0``, ``objective="delay"``, ...);
    ``observation`` (:data:`OBSERVATIONS`); ``render_mode``. Numbers may
    be Python or numpy scalars (stored as Python int/float); bools are refused
    where a number is expected. The traffic must fit the sector (``entry_speed``
    in ``[v_min, v_max]``, ``dt <= min_inter_arrival``), else ``ValueError`` at
    construction. ``reset(options={"scenario": Scenario})`` flies an explicit
    scenario (``options``: ``None`` or a dict; other keys are ignored);
    :meth:`uam.Scenario.placed` puts aircraft mid-route. The env pickles and
    deep-copies at any time, also after rendering.

    ## Version History
    * v0: initial version.
    * v0, options (defaults unchanged): ``observation="compliance"``,
      ``objective="delay"`` and the traffic fields of the ``randomized`` preset.
    * v0, info update (same id: dynamics, observations and rewards are
      unchanged): ``info["commanded"]`` is ``-1`` after action 0 (was ``None``,
      which crashed ``gymnasium.make_vec``); reset's info has every per-step key
      (was ``active`` only); bad actions and ``options`` raise ``ValueError``
      (``step(inf)`` was an ``OverflowError``, ``np.bool_`` and integral floats
      were accepted).
    """

    metadata = {"render_modes": ["rgb_array", "human"], "render_fps": 10}

    def __init__(
        self,
        n_aircraft: int | None = None,
        sector: SectorParams | None = None,
        traffic: TrafficParams | None = None,
        reward: RewardParams | None = None,
        render_mode: str | None = None,
        observation: str = "paper",
        **overrides: Any,
    ):
        check(
            isinstance(observation, str) and observation in OBSERVATIONS,
            "observation",
            f"one of {list(OBSERVATIONS)}",
            observation,
        )
        self.observation = observation
        p = with_overrides(
            overrides,
            sector=sector or SectorParams(),
            traffic=traffic or TrafficParams(),
            reward=reward or RewardParams(),
        )
        self.parallel = MergeParallelEnv(
            n_aircraft=n_aircraft,
            sector=p["sector"],
            traffic=p["traffic"],
            reward=p["reward"],
            skip_idle=False,
            render_mode=render_mode,
        )
        self.sim = self.parallel.sim
        self.sector = self.parallel.sector
        self.traffic = self.parallel.traffic
        self.reward_params = self.parallel.reward_params
        self.render_mode = render_mode
        n = self.n_aircraft = self.parallel.n_aircraft
        d = observation_size(observation, n)
        self.observation_space = gymnasium.spaces.Box(-1.0, 1.0, (d,), dtype=np.float32)
        self.action_space = gymnasium.spaces.Discrete(2 * n + 1)
        self._deltas = np.zeros((1, n), dtype=np.int64)
        self._action = np.zeros(1, dtype=np.int64)
        self._obs = np.zeros(d, dtype=np.float32)
        self.memory = CommandMemory(1, n)
        self.n_actions = 0
        self.n_invalid = 0
        self.n_inactive = 0
        self.last_commanded: int | None = None

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        check(options is None or isinstance(options, Mapping), "options", "None or a dict", options)
        super().reset(seed=seed)
        # The env's own np_random seeds the traffic, so reset(seed=s) fixes the episode.
        self.parallel.begin(options=options, rng=self.np_random)
        self.n_actions = self.n_invalid = self.n_inactive = 0
        self.last_commanded = None
        self.memory.clear(0)
        obs = self._observe()
        info = {
            "active": self.sim.active.copy(),
            "reward_components": RewardComponents(dict.fromkeys(self.reward_params.terms, 0.0)),
            "commanded": NO_COMMAND,
            "valid_action": True,
        }
        if self.render_mode == "human":
            self.render()
        return obs, info

    def action_masks(self) -> np.ndarray:
        """Valid actions (:func:`action_masks`): no-op always; a command when its
        aircraft is in the sector and can still change speed that way."""
        return action_masks(self.sim, self.sector)

    def _parse_action(self, action) -> int:
        return as_action(action, 2 * self.n_aircraft + 1, "action", f"an integer in [0, {2 * self.n_aircraft}]")

    def step(self, action):
        sim = self.sim
        if sim.scenario is None:
            raise RuntimeError("CentralizedController.step called before reset")
        if sim.terminated:
            raise RuntimeError("CentralizedController.step called after the episode ended; call reset")
        # everything is checked before anything changes: a rejected step changes nothing;
        # the plain int SB3 and users pass skips the full check (same rule, fewer calls)
        if type(action) is int and 0 <= action <= 2 * self.n_aircraft:
            a = action
        else:
            a = self._parse_action(action)
        self._action[0] = a
        slot, delta, ok, inactive = fold_actions(sim.batch, self._action, self._deltas)
        i = int(slot[0])
        valid = bool(ok[0])
        compliance = self.observation == "compliance"
        if compliance:
            self.memory.before_step(sim.batch, slot, delta, ok)
        if i >= 0:
            self.n_actions += 1
            self.n_invalid += not valid
            self.n_inactive += bool(inactive[0])
            ev = self.parallel.advance(self._deltas[0])
        else:
            ev = self.parallel.advance(None)
        if compliance:
            self.memory.after_step(sim.batch)
        self.last_commanded = None if i < 0 else i
        terms = team_reward_terms(sim.batch, slot >= 0, self.reward_params)[0].tolist()
        comps = RewardComponents(zip(self.reward_params.terms, terms))
        reward = terms[0] + terms[1] + terms[2] + terms[3]
        obs = self._observe()
        info: dict[str, Any] = {
            "active": sim.active.copy(),
            "reward_components": comps,
            "commanded": i,
            "valid_action": valid,
        }
        if ev.terminated:
            info.update(
                success=bool(sim.success),
                collision=bool(sim.collision),
                crossing_times=sim.crossing_times.astype(np.float64, copy=True),
                n_commands=sim.n_commands.copy(),
                n_actions=self.n_actions,
                n_invalid=self.n_invalid,
                n_inactive=self.n_inactive,
            )
        if self.render_mode == "human":
            self.render()
        return obs, float(reward), bool(ev.terminated), False, info

    def _observe(self) -> np.ndarray:
        if self.observation == "paper":
            return global_observation(self.sim, self._obs).copy()
        return self.memory.observe(self.sim.batch, self.observation)[0]

    def render(self):
        i = self.last_commanded
        return self.parallel.render(highlight=np.array([] if i is None else [i], dtype=int))

    def close(self):
        self.parallel.close()


def decode_observation(obs: np.ndarray, sector: SectorParams | None = None) -> dict[str, np.ndarray]:
    """Invert Eq. 20: the state of every slot from the paper's observation.

    Returns arrays per slot: ``active`` (non-zero slot), ``angle`` [deg, 0 on
    the exit route], ``speed`` [m/s], ``distance`` to the merge [m], ``progress``
    (metres flown from the entry point), and position ``x``, ``y`` [m]. Values of
    inactive slots are meaningless.
    """
    s = sector or SectorParams()
    o = np.asarray(obs, dtype=float).reshape(-1, 3)
    active = np.any(o != 0.0, axis=1)
    angle = (o[:, 0] + 1.0) * 180.0
    angle = np.where(np.abs(angle) < 1e-3, 0.0, angle)
    speed = (o[:, 1] + 1.0) / 2.0 * (s.v_max - s.v_min) + s.v_min
    dist = (o[:, 2] + 1.0) / 2.0 * s.route_length
    on_exit = angle == 0.0
    progress = np.where(on_exit, s.route_length + dist, s.route_length - dist)
    t = np.deg2rad(angle)
    x = np.where(on_exit, dist, dist * np.cos(t))
    y = np.where(on_exit, 0.0, dist * np.sin(t))
    return {
        "active": active,
        "angle": angle,
        "speed": speed,
        "distance": dist,
        "progress": progress,
        "on_exit": on_exit,
        "x": x,
        "y": y,
    }
