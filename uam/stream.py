"""Continuous operations: a stream of traffic through S recycled observation slots.

The paper's episode is ten aircraft; its conclusion proposes continuous operations
with a fixed number of slots, each new arrival taking a slot freed by an aircraft
that left. :class:`StreamSim` is that, on the same core: a :class:`~uam.core.BatchSim`
whose N = S columns are *slots*, not aircraft, so every batched function of the core
(:func:`~uam.core.global_observation`, :func:`~uam.core.team_reward_terms`,
:func:`~uam.centralized.fold_actions`, :func:`~uam.centralized.action_masks`) works
on it unchanged. One step, in this order:

1. command, move and leave exactly as :class:`~uam.core.BatchSim` (an aircraft that
   leaves frees its slot in the same step);
2. admit: the aircraft whose scheduled arrival has come take the lowest free slots,
   earliest scheduled first, each at its entry point at its entry speed; when no slot
   is free they wait at the entry point (the wait counts as delay), and an aircraft
   never enters less than ``TrafficParams.min_inter_arrival`` after the last entry
   on its route, nor before an earlier aircraft of its route;
3. separation: a pair within ``inner_boundary`` is a loss of separation, counted
   once per encounter (when the pair comes within it; again only after it has
   separated beyond it). By default **the hour goes on**: the simulator has no
   avoidance, so both aircraft keep their speeds and paths and fly on under the
   controller (the encounter ends when they separate or one leaves); with
   ``StreamParams.end_on_loss`` the episode ends there, as the paper's does;
4. the horizon: once ``StreamParams.horizon`` has passed the row is truncated.

A stream scenario is a :class:`~uam.scenario.Scenario` of all the aircraft of the
episode (``M`` of them, in scheduled order), drawn by :func:`sample_stream`.
Without numba (:mod:`uam._kernels`) the same loops run as Python, slowly.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from uam import _kernels as K
from uam.core import BatchSim, paper_terms
from uam.params import RewardParams, SectorParams, StreamParams, TrafficParams, check, is_integer
from uam.scenario import Scenario, check_arrival_spacing, draw_angles, draw_vehicles

__all__ = ["StreamSim", "sample_stream", "sample_streams", "stream_records", "unimpeded_crossing"]


def _per_route_mean_gap(demand: float, n_routes: int) -> float:
    """Mean inter-arrival time per route [s] for ``demand`` aircraft per hour over ``n_routes``."""
    return 3600.0 * n_routes / demand


def check_stream_traffic(traffic: TrafficParams, sector: SectorParams) -> None:
    """The traffic fields the stream does not use must be at their defaults (the demand sets the rate)."""
    check(
        traffic.inter_arrival_range is None,
        "TrafficParams.inter_arrival_range",
        "None in the stream (the demand sets the arrival rate; use StreamParams.demand_range)",
        traffic.inter_arrival_range,
    )
    check(
        traffic.inter_arrival_mean == TrafficParams.inter_arrival_mean,
        "TrafficParams.inter_arrival_mean",
        f"its default {TrafficParams.inter_arrival_mean} in the stream (the demand sets the arrival rate)",
        traffic.inter_arrival_mean,
    )
    grid = sector.entry_angles
    check(
        traffic.entry_angles is None or set(traffic.entry_angles) <= set(grid),
        "TrafficParams.entry_angles",
        f"None or angles on the sector's grid {grid} deg",
        traffic.entry_angles,
    )
    check_arrival_spacing(traffic, sector)


def sample_stream(
    rng: np.random.Generator,
    stream: StreamParams | None = None,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
) -> Scenario:
    """One episode of continuous traffic: every aircraft that arrives before the horizon.

    The sector's entry routes are drawn as :func:`~uam.scenario.sample_scenario` draws
    them (the same first draws of ``rng``: a stream and a paper episode from one seed
    share their geometry). Then the demand (``demand``, or uniform on ``demand_range``),
    and per route the arrival process of the paper (``traffic.arrival_process``, the
    floor ``min_inter_arrival``) with mean gap ``3600 * routes / demand`` s, until the
    horizon. ``perturbed_share`` and ``blocked_share`` apply per aircraft here (each
    aircraft independently), not per episode.
    """
    stream = stream or StreamParams()
    traffic = traffic or TrafficParams()
    sector = sector or SectorParams()
    check_stream_traffic(traffic, sector)
    angles = draw_angles(rng, traffic, sector)
    demand = stream.demand
    if stream.demand_range is not None:
        demand = float(rng.uniform(*stream.demand_range))
    lam = _per_route_mean_gap(demand, len(angles))
    horizon = stream.horizon
    times, route_idx = [], []
    for r in range(len(angles)):
        t, chunks = 0.0, []
        k = int(horizon / max(lam, traffic.min_inter_arrival)) + 8
        while t < horizon:
            if traffic.arrival_process == "poisson":
                gaps = rng.poisson(lam, size=k).astype(float)
            else:
                gaps = rng.exponential(lam, size=k)
            c = t + np.cumsum(np.maximum(gaps, traffic.min_inter_arrival))
            chunks.append(c)
            t = float(c[-1])
        c = np.concatenate(chunks)
        c = c[c < horizon]
        times.append(c)
        route_idx.append(np.full(c.size, r))
    t_all = np.concatenate(times)
    r_all = np.concatenate(route_idx)
    order = np.lexsort((r_all, t_all))  # by time, ties by route
    t_all, r_all = t_all[order], r_all[order]
    m = t_all.size
    check(m >= 1, "StreamParams", "a demand and horizon with at least one arrival", (demand, horizon))
    speeds = np.full(m, float(traffic.entry_speed))
    hit = None
    if traffic.perturbed_share > 0:
        hit = rng.random(m) < traffic.perturbed_share
        pick = rng.integers(len(traffic.perturbed_entry_speeds), size=m)
        speeds = np.where(hit, np.asarray(traffic.perturbed_entry_speeds)[pick], speeds)
    blocked = None
    if traffic.blocked_share > 0:
        blocked = tuple((rng.random(m) < traffic.blocked_share).tolist())
    speeds = speeds.tolist()
    vehicles = draw_vehicles(rng, traffic, speeds, hit)
    return Scenario.unchecked(
        entry_angles=tuple(angles.astype(float).tolist()),
        routes=tuple(angles[r_all].astype(float).tolist()),
        arrival_times=tuple(t_all.tolist()),
        entry_speeds=tuple(speeds),
        blocked=blocked,
        vehicles=vehicles,
    )


def sample_streams(
    seed: int,
    n: int,
    stream: StreamParams | None = None,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
) -> list[Scenario]:
    """``n`` stream episodes, episode ``k`` from ``default_rng([seed, k])`` (independent of ``n``;
    episode ``k`` has the geometry of :func:`~uam.scenario.sample_scenarios`' scenario ``k``)."""
    check(is_integer(n) and n >= 0, "n", "an integer >= 0", n)
    return [sample_stream(np.random.default_rng([seed, k]), stream, traffic, sector) for k in range(n)]


def unimpeded_crossing(sector: SectorParams, entry_speeds) -> np.ndarray:
    """The crossing time of an aircraft alone in the sector, flying its entry speed [s]
    (the reference of the stream's delay)."""
    return sector.crossing_distance / np.asarray(entry_speeds, dtype=float)


class StreamSim(BatchSim):
    """B episodes of continuous traffic through S slots each (module docstring).

    Everything of :class:`~uam.core.BatchSim` holds, with N = S slots: ``status``,
    ``active``, ``speed``, ... are per slot (the slot's current aircraft); ``success``
    stays False. Added, per episode ``(B,)``: ``truncated`` (the horizon has passed),
    ``n_waiting`` (due aircraft not yet in a slot), ``n_los`` (encounters so far),
    ``new_los`` (encounters that began this step), ``n_in`` / ``n_out`` / ``n_due``
    (aircraft entered / left / scheduled so far), ``occupancy_steps`` (sum over steps of
    the aircraft in the sector), ``full_steps`` (steps with every slot taken),
    ``waiting_steps`` (sum over steps of ``n_waiting``); per slot ``(B, S)``:
    ``owner`` (index of its aircraft in the episode's scenario, -1 if free). Per
    aircraft of each episode: :func:`stream_records`.
    """

    def __init__(
        self,
        sector: SectorParams,
        stream: StreamParams | None = None,
        traffic: TrafficParams | None = None,
        batch_size: int = 1,
        backend: str = "auto",
    ):
        self.stream = stream or StreamParams()
        self.traffic = traffic or TrafficParams()
        check_stream_traffic(self.traffic, sector)
        check(sector.turn_bank is None, "SectorParams.turn_bank",
              "None in continuous operations (fly-by turns fly in episodes: uam.core.BatchSim)",
              sector.turn_bank)  # fmt: skip
        super().__init__(sector, self.stream.slots, batch_size, backend)
        b, s = self.batch_size, self.n
        self._grid = {a: g for g, a in enumerate(sector.entry_angles)}
        self._sprm = np.array(
            [self.traffic.min_inter_arrival, float(self.stream.end_on_loss), self.stream.horizon], dtype=float
        )
        self.truncated = np.zeros(b, dtype=bool)
        self.owner = np.full((b, s), -1, dtype=np.int64)
        self.qc = np.zeros((10, b), dtype=np.int64)
        self.last_entry = np.full((b, len(self._grid)), -np.inf)
        self.los_prev = np.zeros((b, self.pair_i.size), dtype=bool)
        self._route_held = np.zeros(len(self._grid), dtype=bool)
        self._alloc(1)
        self.arrival_times[...] = np.inf
        self._arrival_pad[...] = np.inf  # the core's own arrivals never fire: the stream admits

    def _alloc(self, m: int) -> None:
        """Queue arrays for up to ``m`` aircraft per episode (kept rows are copied)."""
        b = self.batch_size
        old = getattr(self, "qf", None)
        qf = np.full((K.N_QFLOATS, b, m), np.nan)
        qi = np.zeros((4, b, m), dtype=np.int64)
        qb = np.zeros((b, m), dtype=bool)
        qi[K.Q_SLOT] = -1
        if old is not None:
            k = old.shape[2]
            qf[:, :, :k], qi[:, :, :k], qb[:, :k] = self.qf, self.qi, self.qb
        self.qf, self.qi, self.qb = qf, qi, qb

    # -- counters -------------------------------------------------------------
    n_in = property(lambda self: self.qc[K.C_IN])
    n_out = property(lambda self: self.qc[K.C_OUT])
    n_due = property(lambda self: self.qc[K.C_DUE])
    n_los = property(lambda self: self.qc[K.C_LOS])
    new_los = property(lambda self: self.qc[K.C_NEW_LOS])
    n_scheduled = property(lambda self: self.qc[K.C_COUNT])
    occupancy_steps = property(lambda self: self.qc[K.C_OCC])
    full_steps = property(lambda self: self.qc[K.C_FULL])
    waiting_steps = property(lambda self: self.qc[K.C_WAIT])

    @property
    def n_waiting(self) -> np.ndarray:
        return self.qc[K.C_DUE] - self.qc[K.C_IN]

    # -- episodes -------------------------------------------------------------
    def load(self, rows: Sequence[int], scenarios: Sequence[Scenario], validate: bool = True) -> None:
        """Start stream episode ``scenarios[k]`` (all its aircraft, scheduled) in row ``rows[k]``."""
        rows = np.asarray(rows, dtype=np.int64).reshape(-1)
        if rows.size == 0:
            return
        for sc in scenarios:
            if validate:
                sc.validate(self.sector)
            check(
                sc.start_progress is None,
                "scenario",
                "a stream scenario (aircraft enter at their entry points: start_progress None)",
                "start_progress given",
            )
        m = max(sc.n_aircraft for sc in scenarios)
        if m > self.qf.shape[2]:
            self._alloc(m)
        qf, qi, qb = self.qf, self.qi, self.qb
        for r, sc in zip(rows.tolist(), scenarios):
            k = sc.n_aircraft
            ang = np.asarray(sc.routes, dtype=float)
            th = np.deg2rad(ang)
            qf[:, r] = np.nan
            qf[K.Q_TIME, r, :k] = sc.arrival_times
            qf[K.Q_TIME, r, k:] = np.inf
            qf[K.Q_ANGLE, r, :k] = ang
            qf[K.Q_ANORM, r, :k] = ang / 180.0 - 1.0
            qf[K.Q_UX, r, :k] = np.cos(th)
            qf[K.Q_UY, r, :k] = np.sin(th)
            qf[K.Q_SPEED, r, :k] = sc.entry_speeds
            if sc.vehicles is None:  # the sector's own vehicle
                for q, v in zip((K.Q_VMIN, K.Q_VMAX, K.Q_DV, K.Q_SEP), self._own_type):
                    qf[q, r, :k] = v
            else:
                s = self.sector
                qf[K.Q_VMIN, r, :k] = [t.v_min for t in sc.vehicles]
                qf[K.Q_VMAX, r, :k] = [t.v_max for t in sc.vehicles]
                qf[K.Q_DV, r, :k] = [t.step_change(s) for t in sc.vehicles]
                qf[K.Q_SEP, r, :k] = [t.separation(s) for t in sc.vehicles]
            qi[:, r] = 0
            qi[K.Q_SLOT, r] = -1
            qi[K.Q_ROUTE, r, :k] = [self._grid[a] for a in sc.routes]
            qb[r] = False
            qb[r, :k] = sc.blocked_mask
            self.qc[:, r] = 0
            self.qc[K.C_COUNT, r] = k
            self.scenarios[r] = sc
        self.owner[rows] = -1
        self.last_entry[rows] = -np.inf
        self.los_prev[rows] = False
        self.truncated[rows] = False
        self.route_angle[rows] = 0.0
        self.blocked[rows] = False
        self._clear(rows)
        K.stream_start(rows, self.floats, self.flags, self.status, self.n_commands, self.route_angle, self.time,
                       self.counts, self.pair_i, self.pair_j, self.pair_d, self.pair_live, self._prm, self._sprm,
                       self.qf, self.qi, self.qb, self.owner, self.qc, self.last_entry, self.los_prev,
                       self._route_held)  # fmt: skip

    def step(self, deltas: np.ndarray | None = None, rows: np.ndarray | None = None) -> None:
        """Advance the episodes in ``rows`` (bool (B,), default all) that are neither terminated
        nor truncated by one ``dt`` (module docstring). Events: ``arrived`` (slots that took
        a new aircraft), ``left``, ``collided`` (slots in loss of separation now), ``new_los``."""
        go = ~(self.terminated | self.truncated)
        if rows is not None:
            go &= rows
        K.stream_step(self.floats, self.flags, self.status, self.n_commands,
                      np.zeros((1, 1), dtype=np.int64) if deltas is None else deltas, deltas is not None, go,
                      self.time, self.counts, self.ends, self.truncated, self.pair_i, self.pair_j, self.pair_d,
                      self.pair_live, self._prm, self._sprm, self.route_angle, self.qf, self.qi, self.qb,
                      self.owner, self.qc, self.last_entry, self.los_prev, self._route_held)  # fmt: skip

    @property
    def done(self) -> np.ndarray:
        """Rows that will not step again (terminated or truncated)."""
        return self.terminated | self.truncated

    def slot_commands(self, row: int) -> np.ndarray:
        """Commands so far to each aircraft of episode ``row`` (in the sector: its slot's count)."""
        k = self.qc[K.C_COUNT, row]
        out = self.qi[K.Q_COMMANDS, row, :k].copy()
        occ = self.owner[row] >= 0
        out[self.owner[row][occ]] = self.n_commands[row][occ]
        return out


def stream_records(sim: StreamSim, row: int) -> dict[str, np.ndarray | float | int]:
    """What happened to every aircraft of episode ``row`` so far, and the episode's counters.

    Per aircraft (in scheduled order): ``scheduled``, ``entered``, ``exited`` [s] (NaN
    until it happens), ``entry_speed`` [m/s], ``route`` [deg], ``blocked``, ``commands``,
    ``losses`` (encounters it was in). Per episode: ``time``, ``slots``, ``n_los``,
    ``occupancy_steps``, ``full_steps``, ``waiting_steps``, ``steps``, ``truncated``,
    ``terminated``.
    """
    k = int(sim.qc[K.C_COUNT, row])
    qf, qi = sim.qf, sim.qi
    return {
        "scheduled": qf[K.Q_TIME, row, :k].copy(),
        "entered": qf[K.Q_ENTERED, row, :k].copy(),
        "exited": qf[K.Q_EXITED, row, :k].copy(),
        "entry_speed": qf[K.Q_SPEED, row, :k].copy(),
        "route": qf[K.Q_ANGLE, row, :k].copy(),
        "blocked": sim.qb[row, :k].copy(),
        "commands": sim.slot_commands(row),
        "losses": qi[K.Q_LOS, row, :k].copy(),
        "time": float(sim.time[row]),
        "slots": int(sim.n),
        "n_los": int(sim.qc[K.C_LOS, row]),
        "occupancy_steps": int(sim.qc[K.C_OCC, row]),
        "full_steps": int(sim.qc[K.C_FULL, row]),
        "waiting_steps": int(sim.qc[K.C_WAIT, row]),
        "steps": int(sim.steps[row]),
        "truncated": bool(sim.truncated[row]),
        "terminated": bool(sim.terminated[row]),
    }


def stream_reward_terms(sim: StreamSim, commanded: np.ndarray, params: RewardParams) -> np.ndarray:
    """The team reward of a stream step, ``(B, 4)`` columns ``params.terms``.

    As :func:`uam.core.team_reward_terms` over the slots, except the episode term: there is
    no success (the stream is truncated, not completed); each encounter that began this
    step costs ``-L`` (``"paper"``) or ``-loss_penalty`` (``"delay"``), whether or not the
    episode ends there. Under ``"delay"`` the delay term also charges the aircraft waiting
    for a slot: ``beta_t (n_active + n_waiting) dt``.
    """
    # the paper's terms as on a live step for every row (a row that ended at an encounter, with
    # end_on_loss, pays that encounter below, not the paper's terminal +-L)
    out = paper_terms(sim, commanded, params.separation_params, ends=np.zeros_like(sim.ends))
    new = sim.new_los
    if params.objective == "delay":
        out[:, 2] = params.beta_t * sim.sector.dt * (sim.n_active + sim.n_waiting)
        out[:, 0] = -params.loss_penalty * new
    else:
        out[:, 0] = -params.terminal * new
    return out


__all__ += ["stream_reward_terms", "check_stream_traffic"]
