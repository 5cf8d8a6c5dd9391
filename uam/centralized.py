"""The paper's single-agent view: one controller commands at most one aircraft a step."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from typing import Any

import gymnasium
import numpy as np

from uam.core import RewardComponents, global_observation
from uam.parallel import MergeParallelEnv
from uam.params import RewardParams, SectorParams, TrafficParams, as_action, check, merge_arguments
from uam.step import (  # the step's pieces, importable from here as before
    NO_COMMAND,
    OBSERVATIONS,
    CentralizedStep,
    CommandMemory,
    action_masks,
    decode_action,
    fold_actions,
    observation_size,
)
from uam.vectorize import centralized_spaces

__all__ = [
    "CentralizedMergeEnv",
    "CommandMemory",
    "NO_COMMAND",
    "OBSERVATIONS",
    "observation_size",
    "action_masks",
    "decode_action",
    "decode_observation",
    "fold_actions",
]


class CentralizedMergeEnv(gymnasium.Env):
    """``uam/Merge-v0``: the environment of Santana's (2023) centralized merging-point controller.

    The centralizer wrapper: wraps :class:`~uam.parallel.MergeParallelEnv` (flying every
    idle second, as the paper does) through its public interface and folds its N agents
    into one; the step's arithmetic is :class:`uam.step.CentralizedStep`. (A *controller*
    in this project is what acts in an env; this is the env. ``CentralizedController`` is
    its old name, kept as a deprecated alias.)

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
    have changed its speed (-1, 0 none, +1) and whether the speed moved that way (+1,
    -1 ignored, 0 none): a blocked aircraft becomes visible after one command
    (:class:`CommandMemory`). ``"cleared"`` (4N) adds after the 3N each slot's cleared
    speed, scaled as the speed; ``"cleared+compliance"`` (6N) both, cleared first
    (:func:`uam.step.observation_blocks`). Slot i = aircraft i:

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
    * v0, options (defaults unchanged, the paper bit for bit): ``accel``
      (``SectorParams.accel``, m/s^2: a command moves the cleared speed, the speed
      follows at most ``accel`` a second; masks and invalid counts judge the cleared
      speed), ``observation="cleared"`` (4N: the cleared speed beside the speed) and
      ``"cleared+compliance"`` (6N). The class is now ``CentralizedMergeEnv``
      (``CentralizedController`` is a deprecated alias).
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
        p = merge_arguments(n_aircraft, sector, traffic, reward, **overrides)
        self.parallel = MergeParallelEnv(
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
        self.observation_space, self.action_space = centralized_spaces(observation, n)
        self._action = np.zeros(1, dtype=np.int64)
        self._obs = np.zeros(self.observation_space.shape[0], dtype=np.float32)
        self._step: CentralizedStep | None = None  # on the simulator's batch, built at the first reset
        self.last_commanded: int | None = None

    @property
    def memory(self) -> CommandMemory | None:
        """The command memory behind the ``"compliance"`` observation (None before reset)."""
        return None if self._step is None else self._step.memory

    @property
    def n_actions(self) -> int:
        """Commands (actions != 0) in the episode so far."""
        return 0 if self._step is None else int(self._step.n_actions[0])

    @property
    def n_invalid(self) -> int:
        """Commands that changed nothing (aircraft not in the sector or at the speed limit)."""
        return 0 if self._step is None else int(self._step.n_invalid[0])

    @property
    def n_inactive(self) -> int:
        """Commands to aircraft not in the sector (the paper's "invalid actions")."""
        return 0 if self._step is None else int(self._step.n_inactive[0])

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        check(options is None or isinstance(options, Mapping), "options", "None or a dict", options)
        super().reset(seed=seed)
        # The env's own np_random seeds the traffic, so reset(seed=s) fixes the episode.
        self.parallel.begin(options=options, rng=self.np_random)
        if self._step is None or self._step.sim is not self.sim.batch:
            self._step = CentralizedStep(self.sim.batch, self.reward_params, self.observation)
        self._step.clear(0)
        self.last_commanded = None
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
        """Valid actions (:func:`uam.step.action_masks`): no-op always; a command when its
        aircraft is in the sector and can still change speed that way."""
        return action_masks(self.sim, self.sector)

    def _parse_action(self, action) -> int:
        return as_action(action, 2 * self.n_aircraft + 1, "action", f"an integer in [0, {2 * self.n_aircraft}]")

    def step(self, action):
        sim = self.sim
        if sim.scenario is None:
            raise RuntimeError("CentralizedMergeEnv.step called before reset")
        if sim.terminated:
            raise RuntimeError("CentralizedMergeEnv.step called after the episode ended; call reset")
        # everything is checked before anything changes: a rejected step changes nothing;
        # the plain int SB3 and users pass skips the full check (same rule, fewer calls)
        if type(action) is int and 0 <= action <= 2 * self.n_aircraft:
            a = action
        else:
            a = self._parse_action(action)
        self._action[0] = a
        out = self._step(self._action, advance=self._advance)
        i = int(out.slot[0])
        valid = bool(out.valid[0])
        self.last_commanded = None if i < 0 else i
        comps = RewardComponents(zip(self.reward_params.terms, out.terms[0].tolist()))
        reward = out.reward[0]
        obs = self._observe()
        info: dict[str, Any] = {
            "active": sim.active.copy(),
            "reward_components": comps,
            "commanded": i,
            "valid_action": valid,
        }
        if sim.terminated:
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
        return obs, float(reward), bool(sim.terminated), False, info

    def _advance(self, deltas: np.ndarray | None, rows) -> None:
        # the core step through the ParallelEnv's public interface (the card's shape)
        self.parallel.advance(None if deltas is None else deltas[0])

    def _observe(self) -> np.ndarray:
        if self.observation == "paper":
            return global_observation(self.sim, self._obs).copy()
        return self._step.observe()[0]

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


def __getattr__(name: str):
    # PEP 562: the old name still works (the same class), with a warning
    if name == "CentralizedController":
        warnings.warn(DEPRECATED_NAME, DeprecationWarning, stacklevel=2)
        return CentralizedMergeEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


DEPRECATED_NAME = (
    "CentralizedController is the env uam/Merge-v0, now named CentralizedMergeEnv (in uam a "
    "controller is what acts in an env); the old name is a deprecated alias of the same class"
)
