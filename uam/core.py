"""The merging-point simulator: numpy arrays over a batch of episodes.

This module knows nothing of Gymnasium or PettingZoo. :class:`BatchSim` holds
B independent episodes (each its own :class:`~uam.scenario.Scenario`) as
arrays of shape ``(B, N)`` (row = episode, column = aircraft in arrival
order) and advances all of them at once with numpy operations over the batch,
never a Python loop over episodes. One step, in this order (docs/design.md):

1. command: each commanded aircraft's cleared speed changes by ``delta * v_step``,
   clipped to the envelope; commands to inactive or blocked aircraft change
   nothing but are still counted. With ``SectorParams.accel`` None (the paper)
   the speed is the cleared speed at once;
2. move: every active aircraft advances ``v dt`` along its path (the part past
   the merge point carries onto the exit route). With ``accel`` set, the speed
   first moves toward the cleared speed by at most ``accel dt`` and the aircraft
   advances ``(v_start + v_end) / 2 dt`` (exact for constant acceleration). With
   ``SectorParams.turn_bank`` set it flies BlueSky's fly-by turn instead of turning on the
   spot, its progress the position projected onto the routes (``uam._kernels._fly``);
3. leave: an aircraft ``route_length`` past the merge leaves the sector;
4. arrive: aircraft whose arrival time has come appear;
5. collision: any pair of active aircraft at ``<= inner_boundary`` ends the episode;
6. success: all aircraft gone without collision ends the episode.

The paper's observation (Eq. 20, :func:`global_observation`), its reward
(Eqs. 22-26, :func:`team_reward_terms`) and the rule of which command changes a
speed (:func:`changes_speed`) are pure functions of that state, batched the
same way. :class:`MergeSim` is the one-episode view (B = 1) the envs fly: its
arrays are views of row 0 of a :class:`BatchSim`, so there is one copy of the
dynamics.

Positions: the merge point is the origin, the exit route points along +x, and
an aircraft ``d`` metres before the merge on entry route ``theta`` is at
``d (cos theta, sin theta)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from uam import _kernels as K
from uam.params import RewardParams, SectorParams, check
from uam.scenario import EXIT, Scenario, ScenarioBatch

__all__ = [
    "BatchSim",
    "MergeSim",
    "RewardComponents",
    "StepEvents",
    "WAITING",
    "ACTIVE",
    "LEFT",
    "COLLIDED",
    "REWARD_TERMS",
    "changes_speed",
    "global_observation",
    "paper_terms",
    "reward_sum",
    "team_reward",
    "team_reward_terms",
]

WAITING, ACTIVE, LEFT, COLLIDED = 0, 1, 2, 3

REWARD_TERMS = ("episode", "separation", "speed", "action")
"""The named terms of the paper's reward (Eq. 26), in the order of :func:`team_reward_terms`' columns."""

G = 9.80665
"""Standard gravity [m/s^2] (BlueSky's ``g0``), for the bank-limited turn."""

_EMPTY = np.empty(0, dtype=np.int64)
_NO_DELTAS = np.zeros((1, 1), dtype=np.int64)


class StepEvents(NamedTuple):
    """What happened in one step of one episode."""

    arrived: np.ndarray
    """Indices of aircraft that appeared this step."""
    left: np.ndarray
    """Indices of aircraft that left the sector this step."""
    collided: np.ndarray
    """Indices of aircraft involved in a loss of separation this step."""
    terminated: bool
    success: bool


def changes_speed(active, cleared, delta, sector: SectorParams, low=None, high=None):
    """Would a command ``delta`` (-1 slow, +1 speed up) change an aircraft's cleared speed?

    The one rule behind the action masks, ``info["valid_action"]``, the
    invalid-command counts and the rules' choices: the aircraft is in the
    sector and its cleared speed (``BatchSim.cleared``; the speed itself in the
    paper's instant sector, where the two are always equal) is not already at
    the envelope limit in that direction (a blocked aircraft counts as one that
    would change: its blockage is not observable). ``low``/``high``: each aircraft's own
    envelope (``BatchSim.v_low``/``v_high``, its vehicle type's), by default the sector's.
    Works elementwise on scalars or arrays.
    """
    low = sector.v_min if low is None else low
    high = sector.v_max if high is None else high
    return active & np.where(delta < 0, cleared > low, cleared < high)


class BatchSim:
    """State and dynamics of B episodes of N aircraft each.

    Per-episode data, ``(B, N)``: ``route_angle`` [deg], ``ux``/``uy`` (unit
    vector from the merge towards the entry point), ``arrival_times`` [s],
    ``entry_speeds`` [m/s], ``blocked``, ``start_progress`` [m].
    State, ``(B, N)``: ``status`` (WAITING, ACTIVE, LEFT, COLLIDED), ``active``
    (status == ACTIVE), ``progress`` (metres flown from the entry point;
    ``route_length`` is the merge), ``speed`` [m/s], ``cleared`` [m/s] (the speed
    last cleared by a command, toward which ``speed`` moves by at most
    ``SectorParams.accel dt`` a step; with ``accel`` None, the paper, the two are
    equal), ``entered_at`` and
    ``exited_at`` [s] (NaN until it happens), ``n_commands``, position ``x``,
    ``y`` [m], ``before_merge`` (signed distance to the merge [m]) and
    ``on_entry``. Each aircraft's vehicle type (``Scenario.vehicles``; the sector's own
    values where the scenario has none), ``(B, N)``: ``v_low``/``v_high`` (its envelope
    [m/s]), ``dv_max`` (the most its speed changes in a step [m/s]; inf: instant) and
    ``sep_radius`` [m] (a pair is in loss of separation within the mean of its two radii,
    ``pair_sep``). Per episode, ``(B,)``: ``time`` [s], ``steps``,
    ``terminated``, ``success``, ``collision``. Pairs ``(B, P)`` over
    ``pair_i < pair_j`` (all N (N - 1) / 2 pairs, upper-triangle order):
    ``pair_d`` [m] and ``pair_live`` (both aircraft active). Events of the
    last step or load, ``(B, N)`` bool: ``arrived``, ``left``, ``collided``.

    A row that has not been loaded is terminated; :meth:`step` leaves
    terminated rows (and rows outside ``rows``) exactly as they are.
    """

    # every (B, N) array a MergeSim exposes as a row view
    ROW_ARRAYS = (
        "route_angle",
        "angle_norm",
        "ux",
        "uy",
        "arrival_times",
        "entry_speeds",
        "blocked",
        "start_progress",
        "status",
        "active",
        "progress",
        "speed",
        "entered_at",
        "exited_at",
        "n_commands",
        "x",
        "y",
        "before_merge",
        "cleared",
        "v_low",
        "v_high",
        "dv_max",
        "sep_radius",
        "on_entry",
        "arrived",
        "left",
        "collided",
    )

    def __init__(self, sector: SectorParams, n_aircraft: int, batch_size: int = 1, backend: str = "auto"):
        check(backend in ("auto", "numba", "numpy"), "backend", "'auto', 'numba' or 'numpy'", backend)
        check(
            backend != "numba" or K.AVAILABLE,
            "backend",
            "'auto' or 'numpy' (numba is not installed: pip install 'uam-merge[fast]')",
            backend,
        )
        self.backend = "numba" if (backend == "auto" and K.AVAILABLE) or backend == "numba" else "numpy"
        self.sector = sector
        b = self.batch_size = int(batch_size)
        n = self.n = int(n_aircraft)
        s = sector
        self._L = float(s.route_length)
        self._L2 = float(s.crossing_distance)
        self._dt = float(s.dt)
        # the speed change one step allows (inf: the paper's instant change)
        self._dv = math.inf if s.accel is None else float(s.accel) * self._dt
        # fly-by turns (SectorParams.turn_bank): one implementation, uam._kernels._fly, compiled
        # with numba and run as Python without it (whatever the backend)
        self._turns = s.turn_bank is not None
        gtan = G * math.tan(math.radians(s.turn_bank)) if self._turns else 0.0
        self._prm = np.array(
            [s.v_step, s.v_min, s.v_max, s.dt, self._L, self._L2, s.inner_boundary, self._dv, gtan,
             s.turn_substeps], dtype=float,
        )  # fmt: skip
        shape = (b, n) if self._turns else (1, 1)
        self.turn_state = np.zeros((3,) + shape)
        """With fly-by turns, ``(3, B, N)``: each aircraft's heading (unit vector x, y) and the
        distance before the merge at which its turn starts [m]."""
        self.turned = np.zeros(shape, dtype=bool)
        """With fly-by turns, ``(B, N)``: the aircraft steers for the exit point (its turn has begun)."""
        self.pair_i, self.pair_j = np.triu_indices(n, 1)
        # packed storage, public for the compiled kernels (uam._kernels: one array per dtype, so a
        # kernel takes few arguments): floats (18, B, N), flags (6, B, N), counts (4, B), ends (3, B);
        # every named array above is a view of one of them
        self.floats = np.zeros((K.N_FLOATS, b, n))
        self.flags = np.zeros((6, b, n), dtype=bool)
        self.counts = np.zeros((4, b), dtype=np.int64)
        self.ends = np.zeros((3, b), dtype=bool)
        self._bind_views()
        self.route_angle = np.zeros((b, n))
        self.status = np.full((b, n), WAITING, dtype=np.int8)
        self.n_commands = np.zeros((b, n), dtype=np.int64)
        self.entered_at[...] = np.nan
        self.exited_at[...] = np.nan
        self.before_merge[...] = self._L
        # the sector's own vehicle, for scenarios without vehicle types (the paper)
        self._own_type = (float(s.v_min), float(s.v_max), self._dv, float(s.inner_boundary))
        self._mixed = False  # some aircraft loaded so far has a finite dv_max or its own envelope
        for a, v in zip((self.v_low, self.v_high, self.dv_max, self.sep_radius), self._own_type):
            a[...] = v
        p = self.pair_i.size
        self.pair_sep = np.full((b, p), float(s.inner_boundary))
        """Separation of each pair [m]: the mean of the two ``sep_radius``."""
        self.pair_d = np.zeros((b, p))
        self.pair_live = np.zeros((b, p), dtype=bool)
        self.time = np.zeros(b)
        self.terminated[...] = True  # nothing loaded yet
        self._arrival_pad = np.full((b, n + 1), np.inf)  # arrival times and an inf column
        self.next_arrival = np.full(b, np.inf)
        """Time of each episode's next arrival [s] (inf when all have arrived)."""
        self._rows = np.arange(b)
        self.scenarios: list[Scenario | None] = _Scenarios([None] * b)
        """The scenario each row flies (None before its first)."""
        k = 2.0 / (s.v_max - s.v_min)
        self.obs_constants = np.array([k, 2.0 * s.v_min / (s.v_max - s.v_min) + 1.0, 2.0 / s.route_length])
        """Eq. 20's scaling: speed * c0 - c1, distance * c2 - 1."""
        self._reward_constants: dict[int, np.ndarray] = {}
        self._reward_params: list = []

    def __getstate__(self):
        st = dict(self.__dict__)
        for name in self.VIEWS:
            st.pop(name, None)
        st["_reward_constants"], st["_reward_params"] = {}, []  # keyed by id(): not valid in a copy
        return st

    def __setstate__(self, st):
        self.__dict__.update(st)
        self._bind_views()

    VIEWS = ROW_ARRAYS[:0]  # set below the class

    def _bind_views(self) -> None:
        f = self.floats
        self.angle_norm, self.ux, self.uy, self.arrival_times, self.entry_speeds, self.start_progress = f[:6]
        self.progress, self.speed, self.entered_at, self.exited_at, self.x, self.y, self.before_merge = f[6:13]
        self.cleared = f[13]
        self.v_low, self.v_high, self.dv_max, self.sep_radius = f[14:18]
        self.blocked, self.active, self.on_entry, self.arrived, self.left, self.collided = self.flags
        self.steps, self._n_arrived, self.n_active, self.n_pairs = self.counts
        self.terminated, self.success, self.collision = self.ends

    # -- episodes ----------------------------------------------------------
    def load(self, rows: Sequence[int], scenarios: Sequence[Scenario], validate: bool = True) -> None:
        """Start episode ``scenarios[k]`` in row ``rows[k]`` (other rows keep their state).

        Raises ``ValueError`` if a scenario does not fit the sector (checked unless
        ``validate=False``, for scenarios drawn from traffic already checked against
        it) or has aircraft in loss of separation at t = 0 (those rows end).
        """
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if rows.size == 0:
            return
        n = self.n
        for sc in scenarios:
            if validate:
                sc.validate(self.sector)
            check(sc.n_aircraft == n, "scenario", f"a scenario of {n} aircraft", f"{sc.n_aircraft} aircraft")
        types = None
        if any(sc.vehicles is not None for sc in scenarios):
            types = [[None] * n if sc.vehicles is None else list(sc.vehicles) for sc in scenarios]
        self._load_rows(
            rows,
            np.array([sc.routes for sc in scenarios], dtype=float).reshape(rows.size, n),
            [sc.arrival_times for sc in scenarios],
            [sc.entry_speeds for sc in scenarios],
            [sc.blocked_mask for sc in scenarios],
            [sc.start_progress or (0.0,) * n for sc in scenarios],
            None if types is None else self._type_arrays(types),
        )
        for r, sc in zip(rows.tolist(), scenarios):
            self.scenarios[r] = sc

    def load_batch(self, rows: Sequence[int], batch: ScenarioBatch, index: Sequence[int]) -> None:
        """Start scenario ``index[k]`` of ``batch`` (:func:`uam.scenario.sample_batch`, drawn
        for this sector) in row ``rows[k]``: the same as :meth:`load` of those scenarios,
        without building them (``scenarios[r]`` holds them, built when read)."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if rows.size == 0:
            return
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        check(batch.routes.shape[1] == self.n, "batch", f"scenarios of {self.n} aircraft",
              f"{batch.routes.shape[1]} aircraft")  # fmt: skip
        arrays = None
        if batch.vehicles is not None:
            per_type = np.array([self._type_values(t) for t in batch.types])
            arrays = tuple(per_type[batch.vehicles[index], q] for q in range(4))
        blocked = False if batch.blocked is None else batch.blocked[index]
        self._load_rows(rows, batch.routes[index], batch.arrival_times[index], batch.entry_speeds[index],
                        blocked, 0.0, arrays)  # fmt: skip
        for r, i in zip(rows.tolist(), index.tolist()):
            self.scenarios[r] = _Lazy(batch, i)

    def load_state(
        self,
        rows: Sequence[int],
        active: np.ndarray,
        angle: np.ndarray,
        progress: np.ndarray,
        speed: np.ndarray,
        cleared: np.ndarray | None = None,
        v_low: np.ndarray | None = None,
        v_high: np.ndarray | None = None,
        accel: np.ndarray | None = None,
        sep_radius: np.ndarray | None = None,
        blocked: np.ndarray | None = None,
    ) -> None:
        """Start rows ``rows`` from aircraft already in the sector, as a controller sees them:
        a controller's model of the sector's future (look-ahead,
        :class:`uam_baselines.controllers.lookahead.Lookahead`).

        Arrays ``(R, N)``, one row per entry of ``rows``: ``active`` (the slots in the sector),
        ``angle`` (route angle [deg]; any value past the merge), ``progress`` (metres flown from
        the entry point: ``route_length`` is the merge), ``speed`` and ``cleared`` [m/s] (default:
        the speed), and each slot's vehicle type, ``v_low``/``v_high`` [m/s], ``accel`` [m/s^2]
        (inf: instant) and ``sep_radius`` [m] (default: the sector's own vehicle). Slots not
        ``active`` are absent and nobody waits to enter, so a row ends once its aircraft have
        left (``success``) or two lose separation. Time starts at 0; ``blocked`` (bool, default
        nobody): the aircraft that ignore every command (a controller that has seen one not
        follow its command knows)."""
        check(not self._turns, "BatchSim.load_state", "a sector without fly-by turns (turn_bank None)",
              self.sector.turn_bank)  # fmt: skip
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        shape = (rows.size, self.n)
        act = np.asarray(active, dtype=bool)
        check(act.shape == shape, "BatchSim.load_state active", f"an array of shape {shape}", act.shape)
        s = self.sector
        own_a = math.inf if s.accel is None else float(s.accel)

        def arr(x, default):
            v = np.broadcast_to(np.asarray(default if x is None else x, dtype=float), shape)
            check(bool(np.isfinite(v).all()), "BatchSim.load_state", "finite positions, speeds and envelopes",
                  "inf or NaN")  # fmt: skip
            return v

        self.route_angle[rows] = arr(angle, 0.0)
        theta = np.deg2rad(self.route_angle[rows])
        v = arr(speed, 0.0)
        a = np.broadcast_to(np.asarray(own_a if accel is None else accel, dtype=float), shape)
        self.angle_norm[rows] = self.route_angle[rows] / 180.0 - 1.0
        self.ux[rows], self.uy[rows] = np.cos(theta), np.sin(theta)
        self.arrival_times[rows] = 0.0
        self._arrival_pad[rows] = np.inf
        self.next_arrival[rows] = np.inf
        self.entry_speeds[rows] = v
        if blocked is not None:
            blocked = np.asarray(blocked, dtype=bool)
            check(blocked.shape == shape, "BatchSim.load_state blocked", f"an array of shape {shape}", blocked.shape)
        self.blocked[rows] = False if blocked is None else blocked
        self.start_progress[rows] = 0.0
        self.status[rows] = np.where(act, ACTIVE, LEFT)
        self.active[rows] = act
        self.progress[rows] = arr(progress, 0.0)
        self.speed[rows] = v
        self.cleared[rows] = v if cleared is None else arr(cleared, 0.0)
        self.entered_at[rows] = 0.0
        self.exited_at[rows] = np.nan
        self.n_commands[rows] = 0
        self.v_low[rows] = arr(v_low, s.v_min)
        self.v_high[rows] = arr(v_high, s.v_max)
        self.dv_max[rows] = np.where(np.isfinite(a), a * self._dt, np.inf)
        self.sep_radius[rows] = arr(sep_radius, s.inner_boundary)
        sep = self.sep_radius[rows]
        self.pair_sep[rows] = 0.5 * (sep[:, self.pair_i] + sep[:, self.pair_j])
        self._mixed = True  # each aircraft's own envelope and acceleration from here on
        self.time[rows] = 0.0
        self.steps[rows] = 0
        self._n_arrived[rows] = self.n
        self.terminated[rows] = False
        self.success[rows] = False
        self.collision[rows] = False
        for e in (self.arrived, self.left, self.collided):
            e[rows] = False
        for r in rows.tolist():
            self.scenarios[r] = None
        go = np.zeros(self.batch_size, dtype=bool)
        go[rows] = True
        self._positions()
        self._live()
        self._separation(go)

    def _type_arrays(self, types: list[list]) -> tuple[np.ndarray, ...]:
        """(v_low, v_high, dv_max, sep_radius), each (rows, N), of each row's vehicle types
        (None: the sector's own vehicle)."""
        per = np.array([[self._type_values(t) for t in row] for row in types])
        return tuple(per[:, :, q] for q in range(4))

    def _type_values(self, t) -> tuple[float, float, float, float]:
        """(v_low, v_high, dv_max, sep_radius) of vehicle type ``t`` in this sector (None: its own)."""
        if t is None:
            return self._own_type
        s = self.sector
        return (t.v_min, t.v_max, t.step_change(s), t.separation(s))

    def _load_rows(self, rows, angle, arrival, speeds, blocked, start, types) -> None:
        """Rows ``rows`` start the episodes given as arrays (:meth:`load` and :meth:`load_batch`):
        route angles, arrival times, entry speeds, blocked flags, start progress and the
        vehicle-type arrays (``None``: the sector's own vehicle)."""
        n = self.n
        theta = np.deg2rad(angle)
        if self.backend == "numba":  # the same assignments, compiled (uam._kernels.load)
            shape = (rows.size, n)
            K.load(rows, np.ascontiguousarray(angle, dtype=float), np.cos(theta), np.sin(theta),
                   np.broadcast_to(np.asarray(arrival, dtype=float), shape),
                   np.broadcast_to(np.asarray(speeds, dtype=float), shape),
                   np.broadcast_to(np.asarray(blocked, dtype=bool), shape),
                   np.broadcast_to(np.asarray(start, dtype=float), shape),
                   self.floats, self.flags, self.status, self.n_commands, self.route_angle, self.time,
                   self.next_arrival, self._arrival_pad, self.counts, self.ends)  # fmt: skip
            self._load_types(rows, types)
        else:
            self.route_angle[rows] = angle
            self.angle_norm[rows] = angle / 180.0 - 1.0  # the paper's [0, 360] -> [-1, 1]
            self.ux[rows] = np.cos(theta)
            self.uy[rows] = np.sin(theta)
            self.arrival_times[rows] = arrival
            self._arrival_pad[rows, :n] = self.arrival_times[rows]
            self.entry_speeds[rows] = speeds
            self.blocked[rows] = blocked
            self.start_progress[rows] = start
            self._load_types(rows, types)
            self._clear(rows)
            self.next_arrival[rows] = self._arrival_pad[rows, 0]
        if self.backend == "numba" or self._turns:
            K.start(rows, self.floats, self.flags, self.status, self.time, self.next_arrival, self._arrival_pad,
                    self.counts, self.pair_i, self.pair_j, self.pair_d, self.pair_live, self._prm,
                    self.turn_state, self.turned)  # fmt: skip
        else:
            go = np.zeros(self.batch_size, dtype=bool)
            go[rows] = True
            self._arrive(go)
            self._positions()
            self._live()
            self._separation(go)
        bad = self.collided[rows].any(axis=1)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            hit = np.flatnonzero(self.collided[rows[k]]).tolist()
            self.terminated[rows] = True
            check(
                False,
                "Scenario",
                f"aircraft that start more than inner_boundary = {self.sector.inner_boundary} m apart",
                f"aircraft {hit} in loss of separation at t = 0",
            )

    def _load_types(self, rows: np.ndarray, types: tuple[np.ndarray, ...] | None) -> None:
        """Each aircraft's vehicle type into ``v_low``, ``v_high``, ``dv_max``, ``sep_radius``
        and ``pair_sep`` (``types`` None: the sector's own values)."""
        arrays = (self.v_low, self.v_high, self.dv_max, self.sep_radius)
        if types is None and not self._mixed:
            return  # every row still holds the sector's own values
        if types is None:
            for a, v in zip(arrays, self._own_type):
                a[rows] = v
        else:
            for a, v in zip(arrays, types):
                a[rows] = v
            self._mixed = True
        sep = self.sep_radius[rows]
        self.pair_sep[rows] = 0.5 * (sep[:, self.pair_i] + sep[:, self.pair_j])

    def _clear(self, rows: np.ndarray) -> None:
        """Rows ``rows`` at t = 0 with nobody in the sector and no events (before the arrivals)."""
        self.status[rows] = WAITING
        self.active[rows] = False
        self.progress[rows] = 0.0
        self.speed[rows] = 0.0
        self.cleared[rows] = 0.0
        self.entered_at[rows] = np.nan
        self.exited_at[rows] = np.nan
        self.n_commands[rows] = 0
        self.time[rows] = 0.0
        self.steps[rows] = 0
        self.terminated[rows] = False
        self.success[rows] = False
        self.collision[rows] = False
        self.left[rows] = False
        self.arrived[rows] = False
        self.collided[rows] = False
        self._n_arrived[rows] = 0

    # -- one step ----------------------------------------------------------
    def step(self, deltas: np.ndarray | None = None, rows: np.ndarray | None = None, motion=None) -> None:
        """Advance the episodes in ``rows`` (bool (B,), default: all that are not
        terminated) by one ``dt``. ``deltas[b, i]`` in {-1, 0, +1} is aircraft
        i's command in episode b. Events are in ``arrived``, ``left``,
        ``collided``, ``terminated`` and ``success``; rows that did not step
        show no events.

        ``motion(act)``, if given, is another simulator flying the move phase (BlueSky:
        ``uam_baselines.integrations.bluesky_sim``): called after the command phase with
        ``act`` (B, N) bool, the aircraft in the sector that fly this step, it sets their
        ``speed`` and ``progress`` (metres along the path, as the move phase would) and returns
        their positions ``(x, y)`` (B, N) [m], which the separation check then uses instead of
        the route's (an aircraft turning off the route is judged where it is). Leave, arrive,
        collision and success are this step's own rules."""
        go = ~self.terminated if rows is None else rows & ~self.terminated
        if (self.backend == "numba" or self._turns) and motion is None:
            K.step(self.floats, self.flags, self.status, self.n_commands, _NO_DELTAS if deltas is None else deltas,
                   deltas is not None, go, self.time, self.next_arrival, self._arrival_pad, self.counts, self.ends,
                   self.pair_i, self.pair_j, self.pair_d, self.pair_live, self._prm, self.turn_state,
                   self.turned)  # fmt: skip
            return
        g = go[:, None]
        act = self.active & g
        if deltas is not None:
            cmd = (deltas != 0) & g
            self.n_commands += cmd
            eff = cmd & act & ~self.blocked
            if np.count_nonzero(eff):
                s = self.sector
                if self._mixed:  # each aircraft's own envelope; instant ones at once (uam._kernels)
                    v = np.minimum(np.maximum(self.cleared + deltas * s.v_step, self.v_low), self.v_high)
                    np.copyto(self.cleared, v, where=eff)
                    np.copyto(self.speed, v, where=eff & (self.dv_max == math.inf))
                else:
                    v = np.clip(self.cleared + deltas * s.v_step, s.v_min, s.v_max)
                    np.copyto(self.cleared, v, where=eff)
                    if self._dv == math.inf:
                        np.copyto(self.speed, v, where=eff)
        self.time += self._dt * go
        self.steps += go
        # move (waiting and departed aircraft, and other episodes, stay where they are)
        if motion is not None:
            flown = motion(act)
        elif self._dv == math.inf and not self._mixed:
            self.progress += self.speed * act * self._dt
        else:  # toward the cleared speed by at most dv_max, over the mean speed (uam._kernels._move);
            # an instant aircraft's speed is its cleared speed already: it flies v dt exactly
            v0 = self.speed.copy()
            v1 = v0 + np.clip(self.cleared - v0, -self.dv_max, self.dv_max)
            np.copyto(self.speed, v1, where=act)
            self.progress += np.where(act, 0.5 * (v0 + v1) * self._dt, 0.0)
        # leave
        gone = np.greater_equal(self.progress, self._L2, out=self.left)
        gone &= act
        changed = False
        if np.count_nonzero(gone):
            changed = True
            self.status[gone] = LEFT
            self.active &= ~gone
            np.copyto(self.exited_at, self.time[:, None], where=gone)
        changed |= self._arrive(go)
        self._positions()
        if motion is not None:  # where the other simulator flew them (new arrivals are at their entry points)
            kept = act & self.active
            np.copyto(self.x, flown[0], where=kept)
            np.copyto(self.y, flown[1], where=kept)
        if changed:
            self._live()
        self._separation(go)
        if changed:
            # success: nobody waiting, nobody flying (only possible when somebody left)
            done = go & ~self.terminated & (self._n_arrived == self.n) & (self.n_active == 0)
            self.terminated |= done
            self.success |= done

    # -- phases ------------------------------------------------------------
    def _arrive(self, go: np.ndarray) -> bool:
        due = self.next_arrival <= self.time + 1e-9
        due &= go
        if not np.count_nonzero(due):
            self.arrived[...] = False
            return False
        new = np.less_equal(self.arrival_times, (self.time + 1e-9)[:, None], out=self.arrived)
        new &= self.status == WAITING
        new &= due[:, None]
        self.status[new] = ACTIVE
        self.active |= new
        np.copyto(self.progress, self.start_progress, where=new)
        np.copyto(self.speed, self.entry_speeds, where=new)
        np.copyto(self.cleared, self.entry_speeds, where=new)
        np.copyto(self.entered_at, self.time[:, None], where=new)
        self._n_arrived += new.sum(axis=1)
        self.next_arrival[...] = self._arrival_pad[self._rows, self._n_arrived]
        return True

    def _positions(self) -> None:
        before = np.subtract(self._L, self.progress, out=self.before_merge)
        entry = np.greater(before, 0.0, out=self.on_entry)
        self.x[...] = np.where(entry, before * self.ux, -before)
        self.y[...] = np.where(entry, before * self.uy, 0.0)

    def _live(self) -> None:
        """Pairs of active aircraft, and the counts the reward averages over (after a status change)."""
        a = self.active
        np.logical_and(a[:, self.pair_i], a[:, self.pair_j], out=self.pair_live)
        self.n_pairs[...] = self.pair_live.sum(axis=1)
        self.n_active[...] = a.sum(axis=1)

    def _separation(self, go: np.ndarray) -> None:
        """Pairwise distances; marks the aircraft of episodes ``go`` in loss of separation
        and ends their episodes."""
        i, j = self.pair_i, self.pair_j
        # the pairs whose distance can have changed (uam._kernels._pairs_row): both appeared, one flew
        appeared = self.status != WAITING
        flew = self.active | self.left
        fresh = appeared[:, i] & appeared[:, j] & (flew[:, i] | flew[:, j])
        np.hypot(self.x[:, i] - self.x[:, j], self.y[:, i] - self.y[:, j], out=self.pair_d, where=fresh)
        hit = self.pair_d <= (self.pair_sep if self._mixed else self.sector.inner_boundary)
        hit &= self.pair_live
        if not np.count_nonzero(hit):
            self.collided[...] = False
            return
        hit &= go[:, None]
        self.collided[...] = False
        b, p = np.nonzero(hit)
        self.collided[b, i[p]] = True
        self.collided[b, j[p]] = True
        crash = self.collided.any(axis=1)
        self.status[self.collided] = COLLIDED
        self.active &= ~self.collided
        self.terminated |= crash
        self.collision |= crash
        self._live()

    def reward_constants(self, params: RewardParams) -> np.ndarray:
        """The compiled reward kernel's constants for ``params`` (cached per parameter object)."""
        c = self._reward_constants.get(id(params))
        if c is None:
            s = self.sector
            c = np.array([s.outer_boundary, params.beta_s, params.beta_v, params.beta_u, params.terminal])
            self._reward_constants[id(params)] = c
            self._reward_params.append(params)  # keeps id(params) unique while cached
        return c

    # -- views -------------------------------------------------------------
    @property
    def crossing_times(self) -> np.ndarray:
        """Exit time minus entry time per aircraft [s]; NaN if it did not exit."""
        return self.exited_at - self.entered_at


BatchSim.VIEWS = tuple(set(BatchSim.ROW_ARRAYS) - {"route_angle", "status", "n_commands"}) + (
    "steps",
    "_n_arrived",
    "n_active",
    "n_pairs",
    "terminated",
    "success",
    "collision",
)


class _Lazy(NamedTuple):
    """Scenario ``index`` of a :class:`ScenarioBatch`, built when first read."""

    batch: ScenarioBatch
    index: int


class _Scenarios(list):
    """A list of each row's :class:`Scenario` whose entries loaded from a batch
    (:meth:`BatchSim.load_batch`) are built when read."""

    def __getitem__(self, k):
        v = super().__getitem__(k)
        if isinstance(k, slice):
            return [self[i] for i in range(*k.indices(len(self)))]
        if isinstance(v, _Lazy):
            v = v.batch.scenario(v.index)
            super().__setitem__(k, v)
        return v

    def __iter__(self):
        return (self[i] for i in range(len(self)))

    def __reduce__(self):
        return (_Scenarios, (list(self),))


def global_observation(sim, out: np.ndarray | None = None) -> np.ndarray:
    """The paper's observation (Eq. 20), float32 in [-1, 1]; zeros for inactive slots.

    For a :class:`BatchSim`, shape ``(B, 3N)``; for a :class:`MergeSim`, ``(3N,)``.
    """
    one = not isinstance(sim, BatchSim)
    bs = sim.batch if one else sim
    nb, n = bs.batch_size, bs.n
    obs = np.empty((3 * n,) if one else (nb, 3 * n), dtype=np.float32) if out is None else out
    c = bs.obs_constants
    if bs.backend == "numba":
        K.observe(bs.floats, bs.flags, obs.reshape(nb, 3 * n), c)
        return obs
    o = obs.reshape(nb, n, 3)
    o[..., 0] = np.where(bs.on_entry, bs.angle_norm, -1.0)
    o[..., 1] = bs.speed * c[0] - c[1]
    o[..., 2] = np.abs(bs.before_merge) * c[2] - 1.0
    o *= bs.active[..., None]
    return obs


def team_reward_terms(sim: BatchSim, commanded: np.ndarray, params: RewardParams) -> np.ndarray:
    """The team reward after a step, per episode: ``(B, 4)`` columns ``params.terms``
    (:data:`uam.params.OBJECTIVES`); their sum is the reward.

    The paper's (Eqs. 22-26, columns :data:`REWARD_TERMS`): on the terminal step only
    the episode term ``+-L``; otherwise the separation term (mean over active pairs of
    ``beta_s (delta_o - d)`` for pairs in ``[delta_i, delta_o)``), the speed term (mean
    of ``beta_v v`` over active aircraft) and the action term (``beta_u`` where
    ``commanded``). The ``"delay"`` objective weights the separation term by ``beta_sd``
    and replaces the speed term by ``beta_t n_active dt`` and the collision's ``-L`` by
    ``-loss_penalty``.
    """
    out = paper_terms(sim, commanded, params.separation_params)
    if params.objective == "delay":
        live = ~sim.terminated
        out[:, 2] = np.where(live, params.beta_t * sim.sector.dt * sim.n_active, 0.0)
        out[:, 0] = np.where(live, 0.0, np.where(sim.success, params.terminal, -params.loss_penalty))
    return out


def reward_sum(terms: np.ndarray) -> np.ndarray:
    """The reward from its four terms (``(..., 4)`` -> ``(...)``), summed left to right: the one
    place a reward is summed (every env, the evaluator, the per-aircraft team reward)."""
    return terms[..., 0] + terms[..., 1] + terms[..., 2] + terms[..., 3]


def paper_terms(
    sim: BatchSim, commanded: np.ndarray, params: RewardParams, ends: np.ndarray | None = None
) -> np.ndarray:
    """The paper's reward terms (Eq. 26, columns :data:`REWARD_TERMS`) with ``params``' weights,
    ``(B, 4)``; ``ends`` (default ``sim.ends``: terminated, success, collision per episode) says
    which episodes are paid their terminal ``+-L`` instead (the stream pays its encounters
    itself and passes none as terminal)."""
    sp = sim.sector
    ends = sim.ends if ends is None else ends
    out = np.zeros((sim.batch_size, 4))
    if sim.backend == "numba":
        c = sim.reward_constants(params)
        K.reward(sim.floats, sim.flags, ends, sim.counts, sim.pair_d, sim.pair_live, commanded, out, c)
        return out
    # not terminal, so every live pair is beyond the inner boundary: only d < outer contributes;
    # summed left to right (cumsum), the order of the compiled loop
    close = np.maximum(sp.outer_boundary - sim.pair_d, 0.0)
    close *= sim.pair_live
    n_pairs = sim.n_pairs
    if close.shape[1]:
        np.divide(params.beta_s * close.cumsum(axis=1)[:, -1], n_pairs, out=out[:, 1], where=n_pairs > 0)
    n_act = sim.n_active
    v = sim.speed * sim.active
    np.divide(params.beta_v * v.cumsum(axis=1)[:, -1], n_act, out=out[:, 2], where=n_act > 0)
    out[:, 3] = np.where(commanded, params.beta_u, 0.0)
    end = ends[0]
    if end.any():
        out[end] = 0.0
        out[end, 0] = np.where(ends[1][end], params.terminal, -params.terminal)
    return out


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


class MergeSim:
    """One episode over a fixed :class:`Scenario`: the row-0 view of a :class:`BatchSim`.

    Arrays (length N, aircraft in arrival order) are views of the batch's row,
    so they change as the simulator steps: ``status``, ``active``,
    ``progress``, ``speed``, ``entered_at``, ``exited_at``, ``n_commands``,
    ``x``, ``y``, ... (see :class:`BatchSim`); ``time``, ``steps``,
    ``terminated``, ``success``, ``collision`` are plain numbers.
    """

    def __init__(self, sector: SectorParams | None = None):
        self.sector = sector or SectorParams()
        self.scenario: Scenario | None = None
        self.batch: BatchSim | None = None
        self.n = 0

    def _bind(self, n: int) -> None:
        b = self.batch = BatchSim(self.sector, n, 1)
        self.n = n
        for name in BatchSim.ROW_ARRAYS:
            setattr(self, name, getattr(b, name)[0])

    def __getstate__(self):
        st = dict(self.__dict__)
        for name in BatchSim.ROW_ARRAYS:
            st.pop(name, None)
        return st

    def __setstate__(self, st):
        self.__dict__.update(st)
        if self.batch is not None:
            for name in BatchSim.ROW_ARRAYS:
                setattr(self, name, getattr(self.batch, name)[0])

    # -- episode ---------------------------------------------------------
    def reset(self, scenario: Scenario) -> StepEvents:
        if self.batch is None or self.n != scenario.n_aircraft:
            self._bind(scenario.n_aircraft)
        self.batch.load([0], [scenario])
        self.scenario = scenario
        return self.events()

    def step(self, deltas: np.ndarray | None = None) -> StepEvents:
        """Advance one ``dt``. ``deltas[i]`` in {-1, 0, +1} is aircraft i's command."""
        if self.scenario is None:
            raise RuntimeError("MergeSim.step called before reset")
        b = self.batch
        if b.terminated[0]:
            raise RuntimeError("MergeSim.step called after the episode ended; call reset")
        b.step(None if deltas is None else deltas[None, :])
        return self.events()

    def command_one(self, index: int, delta: int) -> None:
        """Apply one command (the paper's action) before :meth:`step` with no deltas: the
        cleared speed changes by ``delta v_step``, and the speed with it when the sector's
        ``accel`` is None (the paper)."""
        s = self.sector
        self.n_commands[index] += 1
        if self.active[index] and not self.blocked[index]:
            v = min(max(self.cleared[index] + delta * s.v_step, s.v_min), s.v_max)
            self.cleared[index] = v
            if s.accel is None:
                self.speed[index] = v

    def events(self) -> StepEvents:
        """What the last step (or reset) did."""
        b = self.batch
        nz = np.count_nonzero
        left = self.left.nonzero()[0] if nz(self.left) else _EMPTY
        hit = self.collided.nonzero()[0] if nz(self.collided) else _EMPTY
        arrived = self.arrived.nonzero()[0] if nz(self.arrived) else _EMPTY
        return StepEvents(arrived, left, hit, bool(b.terminated[0]), bool(b.success[0]))

    # -- views -----------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.batch.time[0])

    @property
    def steps(self) -> int:
        return int(self.batch.steps[0])

    @property
    def terminated(self) -> bool:
        return bool(self.batch.terminated[0]) if self.scenario is not None else False

    @property
    def success(self) -> bool:
        return bool(self.batch.success[0]) if self.scenario is not None else False

    @property
    def collision(self) -> bool:
        return bool(self.batch.collision[0]) if self.scenario is not None else False

    @property
    def active_idx(self) -> np.ndarray:
        """Indices of the aircraft in the sector."""
        return self.active.nonzero()[0]

    @property
    def pair_a(self) -> np.ndarray:
        """First aircraft of each pair of active aircraft (with :attr:`pair_b`, :attr:`pair_d`)."""
        return self.batch.pair_i[self.batch.pair_live[0]]

    @property
    def pair_b(self) -> np.ndarray:
        return self.batch.pair_j[self.batch.pair_live[0]]

    @property
    def pair_d(self) -> np.ndarray:
        """Distances of the pairs of active aircraft [m]."""
        return self.batch.pair_d[0][self.batch.pair_live[0]]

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


def team_reward(sim: MergeSim, commanded: bool, params: RewardParams) -> RewardComponents:
    """The team reward after a step of one episode, as the named components of ``params.terms``
    (:func:`team_reward_terms` for B = 1)."""
    t = team_reward_terms(sim.batch, np.array([commanded]), params)[0]
    return RewardComponents(zip(params.terms, t.tolist()))
