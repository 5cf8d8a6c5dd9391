"""The paper's centralized step, once, for every env and the evaluator.

One controller commands at most one aircraft a step (Eq. 21). Over B episodes of a
:class:`uam.core.BatchSim` (or a :class:`uam.stream.StreamSim`, whose columns are
slots) one step is, in this order:

1. fold: each episode's paper action -> per-aircraft commands (:func:`fold_actions`),
   judged before the step (valid: it changes a speed, :func:`uam.core.changes_speed`);
2. count: commands, invalid ones, ones to aircraft not in the sector;
3. command memory (``observation="compliance"``): note the commands that should
   change a speed (:class:`CommandMemory`);
4. core step: the simulator advances (``BatchSim.step``, or an adapter's own
   ``advance`` that calls it, as the centralizer does through its ParallelEnv);
5. command memory: did each noted speed follow; a slot that took a new aircraft
   forgets;
6. reward terms (:func:`uam.core.team_reward_terms`, or the stream's), zero for
   episodes that did not step, and their sum (:func:`uam.core.reward_sum`).

:class:`CentralizedStep` holds the state this needs besides the simulator's (command
memory, counters, the deltas buffer); ``uam/Merge-v0``
(:class:`uam.centralized.CentralizedMergeEnv`), its vector env
(:class:`uam.vector.MergeVectorEnv`), ``uam/MergeStream-v0``
(:mod:`uam.stream_env`) and ``uam_baselines``' evaluator all call it. This module
knows nothing of Gymnasium or PettingZoo.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from uam import _kernels as K
from uam.core import changes_speed, global_observation, reward_sum, team_reward_terms
from uam.params import RewardParams, SectorParams, check

__all__ = [
    "NO_COMMAND",
    "OBSERVATIONS",
    "CentralizedStep",
    "CommandMemory",
    "StepOutput",
    "action_masks",
    "decode_action",
    "fold_actions",
    "observation_blocks",
    "observation_size",
]

NO_COMMAND = -1
"""``info["commanded"]`` of a step without a command (action 0), and after reset."""


def decode_action(action: int) -> tuple[int | None, int]:
    """Paper action -> (aircraft index or None, delta): 0 none, 2i+1 slow i, 2i+2 speed up i."""
    if action == 0:
        return None, 0
    i, r = divmod(action - 1, 2)
    return i, (-1 if r == 0 else 1)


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
        K.fold(actions, deltas, slot, delta, valid, inactive, sim.flags, sim.floats)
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
    valid = ~cmd | changes_speed(act, sim.cleared[r, k], delta, s, sim.v_low[r, k], sim.v_high[r, k])
    return slot, delta, valid, cmd & ~act


def action_masks(sim, sector: SectorParams) -> np.ndarray:
    """Valid paper actions ``(B, 2N + 1)`` (``(2N + 1,)`` for one episode): no-op always;
    a command when it would change its aircraft's speed (:func:`uam.core.changes_speed`)."""
    active, cleared = sim.active, sim.cleared
    m = np.empty((*active.shape[:-1], 2 * active.shape[-1] + 1), dtype=bool)
    m[..., 0] = True
    m[..., 1::2] = changes_speed(active, cleared, -1, sector, sim.v_low, sim.v_high)
    m[..., 2::2] = changes_speed(active, cleared, 1, sector, sim.v_low, sim.v_high)
    return m


OBSERVATIONS = ("paper", "compliance", "cleared", "cleared+compliance", "cleared+type", "cleared+compliance+type")
"""The centralized observations: ``"paper"`` (Eq. 20, ``3N``); then, slot by slot in blocks of
N values each (:func:`observation_blocks`), ``"cleared"`` adds each slot's cleared speed
(scaled as Eq. 20 scales the speed: what a controller knows it cleared, beside the speed it
sees; under ``SectorParams.accel`` the two differ while the aircraft accelerates),
``"compliance"`` adds the last command and whether the speed followed, and
``"cleared+compliance"`` both: ``3N``, ``5N``, ``4N``, ``6N`` values. ``"+type"`` adds what
a flight plan tells a controller of each aircraft's vehicle type (``TrafficParams.vehicles``):
its envelope ``v_low``, ``v_high`` (scaled as the speed), ``ramp`` (``T / (T + 10 s)``, with
``T = v_step dt / dv_max`` the time one command takes: 0 for an instant vehicle, 0.5 at
1 m/s^2) and ``sep`` (``(r - inner_boundary) / (r + inner_boundary)`` of its separation radius
``r``: 0 for the paper's vehicle): ``8N`` and ``10N`` values, all in [-1, 1]."""

_TYPE = ("v_low", "v_high", "ramp", "sep")
_BLOCKS = {
    "paper": (),
    "compliance": ("last", "followed"),
    "cleared": ("cleared",),
    "cleared+compliance": ("cleared", "last", "followed"),
    "cleared+type": ("cleared", *_TYPE),
    "cleared+compliance+type": ("cleared", "last", "followed", *_TYPE),
}


SLOT_SIZES = tuple(sorted({3 + len(b) for b in _BLOCKS.values()}))
"""The values per slot the observations have (3, 4, 5, 6, 8, 10): what a slot encoder reads."""


def observation_blocks(observation: str) -> tuple[str, ...]:
    """The blocks of N values (one per slot) that follow the paper's 3N in ``observation``:
    ``"cleared"`` (cleared speed, scaled to [-1, 1] as the speed), ``"last"`` (-1, 0, +1)
    and ``"followed"`` (+1, -1, 0), in this order."""
    check(observation in OBSERVATIONS, "observation", f"one of {list(OBSERVATIONS)}", observation)
    return _BLOCKS[observation]


def observation_size(observation: str, n_aircraft: int) -> int:
    """Length of the centralized observation ``observation`` for ``n_aircraft`` slots."""
    return (3 + len(observation_blocks(observation))) * n_aircraft


class CommandMemory:
    """What the controller has seen of its own commands, per episode and slot: the state
    behind the ``"compliance"`` observation.

    ``last`` ``(B, N)`` int8: the last command that should have changed the aircraft's
    speed (-1 slow down, +1 speed up, 0 none yet); ``followed`` ``(B, N)`` int8: +1 if on
    that step the speed moved toward the speed the command cleared (or was at it), -1 if it
    did not (the aircraft ignores commands), 0 none yet. Under the paper's instant change a
    speed that follows is the cleared speed at once; under an acceleration limit it may
    still be ramping, even the other way (cleared down to 80 m/s while it rises from 77
    toward the 90 it was cleared before: it follows). Commands that cannot change a speed
    (to an aircraft outside the sector or at the envelope limit) are not recorded.
    Everything here is observable from the controller's side: its own commands, the speeds
    they cleared and the speeds before and after.
    """

    def __init__(self, batch_size: int, n_aircraft: int):
        self.last = np.zeros((batch_size, n_aircraft), dtype=np.int8)
        self.followed = np.zeros((batch_size, n_aircraft), dtype=np.int8)
        self._rows = np.zeros(0, dtype=np.int64)
        self._slots = np.zeros(0, dtype=np.int64)
        self._delta = np.zeros(0, dtype=np.int64)
        self._v0 = np.zeros(0)
        self._target = np.zeros(0)

    def clear(self, rows) -> None:
        """Forget the episodes in ``rows`` (new episodes start there)."""
        self.last[rows] = 0
        self.followed[rows] = 0

    def forget(self, where: np.ndarray) -> None:
        """Forget the slots ``where`` (bool ``(B, N)``): a new aircraft took them."""
        self.last[where] = 0
        self.followed[where] = 0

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
        k = self._slots  # the speed the command clears (uam.core: v_step within the aircraft's envelope)
        self._target = np.clip(sim.cleared[r, k] + self._delta * sim.sector.v_step, sim.v_low[r, k], sim.v_high[r, k])

    def after_step(self, sim) -> None:
        """Record, after ``sim.step``, whether each noted command's speed followed."""
        r, k = self._rows, self._slots
        if r.size:
            self.last[r, k] = self._delta
            # followed: the speed moved toward the speed the command cleared, or is at it (under
            # acceleration limits it may still be ramping; the paper's instant change puts it there)
            d0, d1 = np.abs(self._v0 - self._target), np.abs(sim.speed[r, k] - self._target)
            self.followed[r, k] = np.where((d1 < d0 - 1e-9) | (d1 <= 1e-9), 1, -1)
        self._rows = self._rows[:0]

    def observe(self, sim, observation: str, out: np.ndarray | None = None) -> np.ndarray:
        """The observation ``observation`` of every episode of ``sim`` (a BatchSim), ``(B, D)``
        float32: Eq. 20 (:func:`uam.core.global_observation`), then the blocks of
        :func:`observation_blocks` (0 for slots not in the sector): the cleared speed, and
        for ``"compliance"`` ``last`` and ``followed`` of each slot."""
        paper = global_observation(sim)
        if observation == "paper":
            if out is None:
                return paper
            out[...] = paper
            return out
        n = sim.n
        blocks = _BLOCKS[observation]
        if out is None:
            out = np.empty((sim.batch_size, (3 + len(blocks)) * n), dtype=np.float32)
        out[:, : 3 * n] = paper
        c = sim.obs_constants
        for j, name in enumerate(blocks):
            o = out[:, (3 + j) * n : (4 + j) * n]
            if name in ("cleared", "v_low", "v_high"):
                v = sim.cleared if name == "cleared" else sim.v_low if name == "v_low" else sim.v_high
                np.multiply((v * c[0] - c[1]).astype(np.float32), sim.active, out=o)
            elif name == "ramp":
                t = sim.sector.v_step * sim.sector.dt / sim.dv_max
                np.multiply((t / (t + 10.0)).astype(np.float32), sim.active, out=o)
            elif name == "sep":
                r, r0 = sim.sep_radius, sim.sector.inner_boundary
                np.multiply(((r - r0) / (r + r0)).astype(np.float32), sim.active, out=o)
            else:
                np.multiply(self.last if name == "last" else self.followed, sim.active, out=o, casting="unsafe")
        return out


class StepOutput(NamedTuple):
    """What one :class:`CentralizedStep` did, per episode ``(B,)``."""

    slot: np.ndarray
    """The commanded aircraft (slot), ``NO_COMMAND`` for none (or an episode that did not step)."""
    delta: np.ndarray
    """-1 slow down, +1 speed up, 0 none."""
    valid: np.ndarray
    """No command, or one that changed a speed (judged before the step)."""
    inactive: np.ndarray
    """A command to an aircraft not in the sector."""
    commanded: np.ndarray
    """A command was given (``slot >= 0``) in an episode that stepped."""
    terms: np.ndarray
    """``(B, 4)``: the reward terms, columns ``RewardParams.terms``; 0 where no step."""
    reward: np.ndarray
    """Their sum (:func:`uam.core.reward_sum`)."""


Advance = Callable[[np.ndarray | None, np.ndarray | None], object]


class CentralizedStep:
    """The paper's centralized step over the B episodes of ``sim`` (see the module's doc).

    ``sim``: a :class:`uam.core.BatchSim` (or :class:`uam.stream.StreamSim`);
    ``reward_params``; ``observation`` (:data:`OBSERVATIONS`); ``reward_terms``: the
    function ``(sim, commanded, params) -> (B, 4)`` terms (default the paper's
    :func:`uam.core.team_reward_terms`; the stream passes its own).

    State besides the simulator's, ``(B,)`` per episode: ``n_actions`` (commands),
    ``n_invalid`` (commands that changed nothing), ``n_inactive`` (commands to aircraft
    not in the sector); ``memory`` (:class:`CommandMemory`); ``deltas`` ``(B, N)``, the
    last step's per-aircraft commands.
    """

    def __init__(
        self,
        sim,
        reward_params: RewardParams,
        observation: str = "paper",
        reward_terms: Callable[..., np.ndarray] = team_reward_terms,
    ):
        observation_size(observation, 1)  # checks the name
        b, n = sim.batch_size, sim.n
        self.sim = sim
        self.reward_params = reward_params
        self.observation = observation
        self.reward_terms = reward_terms
        self.compliance = "last" in observation_blocks(observation)
        self.deltas = np.zeros((b, n), dtype=np.int64)
        self.memory = CommandMemory(b, n)
        self.n_actions = np.zeros(b, dtype=np.int64)
        self.n_invalid = np.zeros(b, dtype=np.int64)
        self.n_inactive = np.zeros(b, dtype=np.int64)

    def clear(self, rows) -> None:
        """New episodes in ``rows`` (after the simulator loaded them): counters and memory at zero."""
        self.n_actions[rows] = 0
        self.n_invalid[rows] = 0
        self.n_inactive[rows] = 0
        self.memory.clear(rows)

    def observe(self, out: np.ndarray | None = None) -> np.ndarray:
        """The observation of every episode, ``(B, D)`` float32 (:meth:`CommandMemory.observe`)."""
        return self.memory.observe(self.sim, self.observation, out)

    def masks(self) -> np.ndarray:
        """Valid actions ``(B, 2N + 1)`` (:func:`action_masks`)."""
        return action_masks(self.sim, self.sim.sector)

    def __call__(
        self,
        actions: np.ndarray,
        rows: np.ndarray | None = None,
        advance: Advance | None = None,
        on_command: Callable[[np.ndarray, np.ndarray, np.ndarray], None] | None = None,
    ) -> StepOutput:
        """One step of the episodes ``rows`` (bool ``(B,)``; default every episode not ended)
        with the paper actions ``actions`` (``(B,)`` int64 in ``[0, 2N]``; give 0 where an
        episode does not step).

        ``advance(deltas, rows)`` advances the simulator (default ``sim.step``); ``deltas`` is
        None when no episode commands. ``on_command(slot, delta, valid)`` is called after the
        fold and before the simulator moves (the evaluator logs where commands are given)."""
        sim = self.sim
        slot, delta, valid, inactive = fold_actions(sim, actions, self.deltas)
        cmd = slot >= 0
        if rows is not None:
            cmd &= rows
        self.n_actions += cmd
        self.n_invalid += cmd & ~valid
        self.n_inactive += inactive & cmd
        if on_command is not None:
            on_command(slot, delta, valid)
        if self.compliance:
            self.memory.before_step(sim, slot, delta, valid, rows=rows)
        deltas = self.deltas if cmd.any() else None
        if advance is None:
            sim.step(deltas, rows=rows)
        else:
            advance(deltas, rows)
        if self.compliance:
            self.memory.after_step(sim)
            self.memory.forget(sim.arrived)  # a new aircraft in the slot: nothing commanded yet
        terms = self.reward_terms(sim, cmd, self.reward_params)
        if rows is not None:
            terms[~rows] = 0.0
        return StepOutput(slot, delta, valid, inactive, cmd, terms, reward_sum(terms))
