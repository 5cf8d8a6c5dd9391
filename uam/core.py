"""The merging-point simulator: plain numpy arrays over aircraft.

This module knows nothing of Gymnasium or PettingZoo. :class:`MergeSim` holds
the state of one episode as arrays indexed by aircraft (arrival order) and
advances it one step at a time. One step, in this order (docs/design.md):

1. command: each commanded aircraft's speed changes by ``delta * v_step``,
   clipped to the envelope; commands to inactive or blocked aircraft change
   nothing but are still counted;
2. move: every active aircraft advances ``v dt`` along its path (the part past
   the merge point carries onto the exit route);
3. leave: an aircraft ``route_length`` past the merge leaves the sector;
4. arrive: aircraft whose arrival time has come appear;
5. collision: any pair of active aircraft at ``<= inner_boundary`` ends the episode;
6. success: all aircraft gone without collision ends the episode.

Positions: the merge point is the origin, the exit route points along +x, and
an aircraft ``d`` metres before the merge on entry route ``theta`` is at
``d (cos theta, sin theta)``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from uam.params import RewardParams, SectorParams, check
from uam.scenario import EXIT, Scenario

__all__ = ["MergeSim", "RewardComponents", "StepEvents", "WAITING", "ACTIVE", "LEFT", "COLLIDED", "team_reward"]

WAITING, ACTIVE, LEFT, COLLIDED = 0, 1, 2, 3

_TRIU: dict[int, tuple[np.ndarray, np.ndarray]] = {}
_EMPTY = np.empty(0, dtype=np.int64)


def _triu(n: int) -> tuple[np.ndarray, np.ndarray]:
    p = _TRIU.get(n)
    if p is None:
        p = _TRIU[n] = np.triu_indices(n, 1)
    return p


class StepEvents(NamedTuple):
    """What happened in one step."""

    arrived: np.ndarray
    """Indices of aircraft that appeared this step."""
    left: np.ndarray
    """Indices of aircraft that left the sector this step."""
    collided: np.ndarray
    """Indices of aircraft involved in a loss of separation this step."""
    terminated: bool
    success: bool


class MergeSim:
    """State and dynamics of one episode over a fixed :class:`Scenario`.

    State arrays (length N, aircraft in arrival order): ``status`` (WAITING,
    ACTIVE, LEFT, COLLIDED), ``progress`` (metres flown from the entry point;
    ``route_length`` is the merge), ``speed`` [m/s], ``entered_at`` and
    ``exited_at`` [s] (NaN until it happens), ``n_commands``.
    """

    def __init__(self, sector: SectorParams | None = None):
        self.sector = sector or SectorParams()
        self.scenario: Scenario | None = None

    # -- episode ---------------------------------------------------------
    def reset(self, scenario: Scenario) -> StepEvents:
        scenario.validate(self.sector)
        s = self.sector
        self.scenario = scenario
        n = self.n = scenario.n_aircraft
        self.time = 0.0
        self.steps = 0
        theta = np.deg2rad(np.asarray(scenario.routes, dtype=float))
        self.ux = np.cos(theta)
        self.uy = np.sin(theta)
        self.route_angle = np.asarray(scenario.routes, dtype=float)
        self.arrival_times = np.asarray(scenario.arrival_times, dtype=float)
        self.entry_speeds = np.asarray(scenario.entry_speeds, dtype=float)
        self.blocked = scenario.blocked_mask
        if scenario.start_progress is None:
            self.start_progress = np.zeros(n)
        else:
            self.start_progress = np.asarray(scenario.start_progress, dtype=float)
        self.status = np.full(n, WAITING, dtype=np.int8)
        self.active = np.zeros(n, dtype=bool)  # status == ACTIVE, kept in step with status
        self._L = float(s.route_length)
        self._L2 = float(s.crossing_distance)
        self._dt = float(s.dt)
        self.progress = np.zeros(n)
        self.speed = np.zeros(n)
        self.entered_at = np.full(n, np.nan)
        self.exited_at = np.full(n, np.nan)
        self.n_commands = np.zeros(n, dtype=np.int64)
        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self._next_arrival = 0
        self.angle_norm = self.route_angle / 180.0 - 1.0  # the paper's [0, 360] -> [-1, 1]
        self.terminated = False
        self.success = False
        self.collision = False
        arrived = self._arrive()
        self._positions()
        collided = self._separation()
        check(
            collided.size == 0,
            "Scenario",
            f"aircraft that start more than inner_boundary = {s.inner_boundary} m apart",
            f"aircraft {collided.tolist()} in loss of separation at t = 0",
        )
        return self._finish(arrived, _EMPTY, collided)

    # -- one step --------------------------------------------------------
    def step(self, deltas: np.ndarray | None = None) -> StepEvents:
        """Advance one ``dt``. ``deltas[i]`` in {-1, 0, +1} is aircraft i's command."""
        if self.scenario is None:
            raise RuntimeError("MergeSim.step called before reset")
        if self.terminated:
            raise RuntimeError("MergeSim.step called after the episode ended; call reset")
        s = self.sector
        active = self.active
        if deltas is not None:
            cmd = deltas != 0
            if cmd.any():
                self.n_commands += cmd
                eff = cmd & active & ~self.blocked
                if eff.any():
                    v = self.speed[eff] + deltas[eff] * s.v_step
                    self.speed[eff] = np.clip(v, s.v_min, s.v_max)
        self.time += self._dt
        self.steps += 1
        # move (waiting and departed aircraft stay where they are)
        self.progress += self.speed * active * self._dt
        # leave
        gone = active & (self.progress >= self._L2)
        if gone.any():
            left = gone.nonzero()[0]
            self.status[left] = LEFT
            self.active[left] = False
            self.exited_at[left] = self.time
        else:
            left = _EMPTY
        arrived = self._arrive()
        self._positions()
        collided = self._separation()
        return self._finish(arrived, left, collided)

    def command_one(self, index: int, delta: int) -> None:
        """Apply one command (the paper's action) before :meth:`step` with no deltas."""
        s = self.sector
        self.n_commands[index] += 1
        if self.active[index] and not self.blocked[index]:
            v = self.speed[index] + delta * s.v_step
            self.speed[index] = min(max(v, s.v_min), s.v_max)

    # -- internals -------------------------------------------------------
    def _arrive(self) -> np.ndarray:
        k0 = k = self._next_arrival
        n = self.n
        t = self.time + 1e-9
        while k < n and self.arrival_times[k] <= t:
            k += 1
        if k == k0:
            return _EMPTY
        self._next_arrival = k
        idx = np.arange(k0, k)
        self.status[idx] = ACTIVE
        self.active[idx] = True
        self.progress[idx] = self.start_progress[idx]
        self.speed[idx] = self.entry_speeds[idx]
        self.entered_at[idx] = self.time
        return idx

    def _positions(self) -> None:
        before = self.before_merge = self._L - self.progress
        entry = self.on_entry = before > 0
        self.x = np.where(entry, before * self.ux, -before)
        self.y = np.where(entry, before * self.uy, 0.0)

    def _separation(self) -> np.ndarray:
        """Pairwise distances of active aircraft; returns aircraft in collision."""
        idx = self.active_idx = self.active.nonzero()[0]
        m = idx.size
        if m < 2:
            self.pair_a = self.pair_b = idx[:0]
            self.pair_d = np.empty(0)
            return idx[:0]
        i, j = _triu(m)
        a, b = idx[i], idx[j]
        d = np.hypot(self.x[a] - self.x[b], self.y[a] - self.y[b])
        self.pair_a, self.pair_b, self.pair_d = a, b, d
        hit = d <= self.sector.inner_boundary
        if hit.any():
            return np.unique(np.concatenate([a[hit], b[hit]]))
        return idx[:0]

    def _finish(self, arrived: np.ndarray, left: np.ndarray, collided: np.ndarray) -> StepEvents:
        if collided.size:
            self.status[collided] = COLLIDED
            self.active[collided] = False
            self.terminated = self.collision = True
        elif self._next_arrival == self.n and not self.active.any():
            self.terminated = self.success = True
        return StepEvents(arrived, left, collided, self.terminated, self.success)

    # -- views -----------------------------------------------------------
    @property
    def distance_to_merge(self) -> np.ndarray:
        """Unsigned distance to the merge point along the route [m]."""
        return np.abs(self.sector.route_length - self.progress)

    @property
    def on_exit(self) -> np.ndarray:
        return self.progress >= self.sector.route_length

    @property
    def current_route(self) -> np.ndarray:
        """Route angle now: the entry angle before the merge, 0 after it."""
        return np.where(self.on_exit, EXIT, self.route_angle)

    @property
    def crossing_times(self) -> np.ndarray:
        """Exit time minus entry time per aircraft [s]; NaN if it did not exit."""
        return self.exited_at - self.entered_at


class RewardComponents(dict):
    """The named terms of one step's reward (read-only); their sum is the reward.

    Read-only, so copying it (SB3's DummyVecEnv deep-copies every info dict every
    step) can hand out the same object.
    """

    __slots__ = ()

    def _read_only(self, *args, **kwargs):
        raise TypeError("reward components are read-only")

    __setitem__ = __delitem__ = update = setdefault = pop = popitem = clear = _read_only

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def __reduce__(self):
        return (RewardComponents, (dict(self),))


def team_reward(sim: MergeSim, commanded: bool, params: RewardParams) -> RewardComponents:
    """The paper's reward (Eqs. 22-26) after a step, as named components.

    On the terminal step only the episode term ``+-L``; otherwise the separation
    term (mean over active pairs of ``beta_s (delta_o - d)`` for pairs in
    ``[delta_i, delta_o)``), the speed term (mean of ``beta_v v`` over active
    aircraft) and the action term (``beta_u`` for any command).
    """
    if sim.terminated:
        return RewardComponents(
            {
                "episode": params.terminal if sim.success else -params.terminal,
                "separation": 0.0,
                "speed": 0.0,
                "action": 0.0,
            }
        )
    sp = sim.sector
    d = sim.pair_d
    # not terminal, so every pair is beyond the inner boundary: only d < outer contributes
    r_s = float(params.beta_s * np.maximum(sp.outer_boundary - d, 0.0).sum() / d.size) if d.size else 0.0
    idx = sim.active_idx
    r_v = float(params.beta_v * sim.speed[idx].sum() / idx.size) if idx.size else 0.0
    return RewardComponents(
        {"episode": 0.0, "separation": r_s, "speed": r_v, "action": params.beta_u if commanded else 0.0}
    )
