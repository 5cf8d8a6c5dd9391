"""Scenarios: one concrete traffic situation, sampled or given explicitly.

A :class:`Scenario` fixes everything random about an episode: which entry
routes exist, which route every aircraft flies, when it arrives, at what speed,
and whether it ignores commands (communication loss, the paper's experiment
III). Aircraft are indexed in order of arrival; that index is their ID and
their observation slot.

Aircraft can also start mid-route (the paper's verification step, Part III
ch. 2): :meth:`Scenario.placed` builds a scenario whose aircraft are already in
the sector at ``t = 0`` at given distances and speeds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from uam.params import SectorParams, TrafficParams, VehicleType, as_float, as_int, check, is_finite, is_integer

__all__ = [
    "EXIT",
    "Scenario",
    "sample_scenario",
    "sample_scenarios",
    "ScenarioBatch",
    "sample_batch",
    "draw_vehicles",
    "TRAFFIC_PRESETS",
    "traffic_preset",
    "scenario_preset",
    "SCENARIO_PRESETS",
]

EXIT = 0.0
"""Route angle of the exit route."""


@dataclass(frozen=True)
class Scenario:
    """One traffic situation.

    Attributes:
        entry_angles: the sector's entry routes [deg, counter-clockwise from the exit].
        routes: route angle of each aircraft; an entry angle, or ``0.0`` for an
            aircraft placed on the exit route (only with ``start_progress``).
        arrival_times: time at which each aircraft appears [s], non-decreasing.
        entry_speeds: speed of each aircraft on arrival [m/s].
        blocked: aircraft that ignore every command.
        start_progress: distance already flown along the route at arrival [m]
            (0 = the entry point, ``route_length`` = the merge point); ``None``
            means every aircraft starts at its entry point.
        vehicles: each aircraft's :class:`~uam.params.VehicleType` (a mixed airspace);
            ``None`` (the paper) flies every aircraft with the sector's own envelope,
            acceleration and separation.
    """

    entry_angles: tuple[float, ...]
    routes: tuple[float, ...]
    arrival_times: tuple[float, ...]
    entry_speeds: tuple[float, ...]
    blocked: tuple[bool, ...] | None = None
    start_progress: tuple[float, ...] | None = None
    vehicles: tuple[VehicleType, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.routes)
        check(n >= 1, "Scenario.routes", "a sequence of at least one route angle", self.routes)
        if self.vehicles is not None:
            ok = isinstance(self.vehicles, (tuple, list)) and all(isinstance(t, VehicleType) for t in self.vehicles)
            check(ok, "Scenario.vehicles", "None or a sequence of uam.VehicleType, one per aircraft", self.vehicles)
            object.__setattr__(self, "vehicles", tuple(self.vehicles))
        for name in ("arrival_times", "entry_speeds", "blocked", "start_progress", "vehicles"):
            v = getattr(self, name)
            if v is None:
                continue
            check(
                len(v) == n,
                f"Scenario.{name}",
                f"of the same length as Scenario.routes ({n})",
                f"length {len(v)}",
            )
        check(
            all(is_finite(t) and t >= 0 for t in self.arrival_times),
            "Scenario.arrival_times",
            "finite and >= 0 s",
            self.arrival_times,
        )
        # numbers (Python or numpy, never bools) are stored as tuples of plain floats
        for name, unit in (
            ("entry_angles", "deg"),
            ("routes", "deg"),
            ("arrival_times", "s"),
            ("entry_speeds", "m/s"),
            ("start_progress", "m"),
        ):
            v = getattr(self, name)
            if v is None:
                continue
            check(all(is_finite(x) for x in v), f"Scenario.{name}", f"a sequence of finite numbers [{unit}]", v)
            object.__setattr__(self, name, tuple(float(x) for x in v))
        if self.blocked is not None:
            check(
                all(isinstance(b, (bool, np.bool_)) or (is_integer(b) and b in (0, 1)) for b in self.blocked),
                "Scenario.blocked",
                "None or a sequence of booleans, one per aircraft",
                self.blocked,
            )
            object.__setattr__(self, "blocked", tuple(bool(b) for b in self.blocked))
        check(
            all(b >= a for a, b in zip(self.arrival_times, self.arrival_times[1:])),
            "Scenario.arrival_times",
            "non-decreasing (aircraft are numbered in arrival order)",
            self.arrival_times,
        )
        check(
            len(set(self.entry_angles)) == len(self.entry_angles) and len(self.entry_angles) >= 1,
            "Scenario.entry_angles",
            "a non-empty tuple of distinct angles",
            self.entry_angles,
        )
        for i, r in enumerate(self.routes):
            on_exit = r == EXIT and self.start_progress is not None
            check(
                r in self.entry_angles or on_exit,
                f"Scenario.routes[{i}]",
                f"one of the entry angles {self.entry_angles}"
                + (" or 0.0 (exit route) for a placed aircraft" if self.start_progress is not None else ""),
                r,
            )

    @classmethod
    def unchecked(cls, **fields) -> Scenario:
        """A scenario whose fields are already tuples of plain floats that pass every check
        (the sampler's output): built without re-checking them."""
        sc = object.__new__(cls)
        for f in cls.__dataclass_fields__:
            object.__setattr__(sc, f, fields.get(f))
        return sc

    @property
    def n_aircraft(self) -> int:
        return len(self.routes)

    @property
    def blocked_mask(self) -> np.ndarray:
        if self.blocked is None:
            return np.zeros(self.n_aircraft, dtype=bool)
        return np.asarray(self.blocked, dtype=bool)

    def validate(self, sector: SectorParams) -> None:
        """Check the scenario against a sector's grid and envelope."""
        grid = sector.entry_angles
        for a in self.entry_angles:
            check(
                a in grid,
                "Scenario.entry_angles",
                f"angles on the grid {grid} deg (>= {sector.min_entry_angle} deg from the exit route, "
                f"steps of {sector.angle_grid_step} deg)",
                a,
            )
        for i, v in enumerate(self.entry_speeds):
            check(
                isinstance(v, (int, float)) and sector.v_min <= v <= sector.v_max,
                f"Scenario.entry_speeds[{i}]",
                f"in [{sector.v_min}, {sector.v_max}] m/s",
                v,
            )
        for i, t in enumerate(self.vehicles or ()):
            check(
                sector.v_min <= t.v_min and t.v_max <= sector.v_max,
                f"Scenario.vehicles[{i}] ({t.name})",
                f"an envelope inside the sector's [{sector.v_min}, {sector.v_max}] m/s",
                (t.v_min, t.v_max),
            )
            check(
                t.v_min <= self.entry_speeds[i] <= t.v_max,
                f"Scenario.entry_speeds[{i}]",
                f"in the envelope of its vehicle type {t.name!r}, [{t.v_min}, {t.v_max}] m/s",
                self.entry_speeds[i],
            )
        if self.start_progress is not None:
            total = sector.crossing_distance
            for i, (r, s) in enumerate(zip(self.routes, self.start_progress)):
                lo = sector.route_length if r == EXIT else 0.0
                hi = total if r == EXIT else sector.route_length
                ok = isinstance(s, (int, float)) and lo <= s and (s < hi if r == EXIT else s <= hi)
                check(ok, f"Scenario.start_progress[{i}]", f"in [{lo}, {hi}] m on route {r}", s)

    def with_blocked(self, index: int | Sequence[int]) -> Scenario:
        """The same traffic with aircraft ``index`` (one index, or several) ignoring every command."""
        b = [False] * self.n_aircraft
        for i in [index] if np.ndim(index) == 0 else list(index):
            i = as_int(i, "index", f"an integer in 0..{self.n_aircraft - 1}")
            check(0 <= i < self.n_aircraft, "index", f"in 0..{self.n_aircraft - 1}", i)
            b[i] = True
        return replace(self, blocked=tuple(b))

    def with_entry_speed(self, index: int, speed: float) -> Scenario:
        """The same traffic with aircraft ``index`` arriving at ``speed``."""
        index = as_int(index, "index", f"an integer in 0..{self.n_aircraft - 1}")
        check(0 <= index < self.n_aircraft, "index", f"in 0..{self.n_aircraft - 1}", index)
        speeds = list(self.entry_speeds)
        speeds[index] = as_float(speed, "speed", "a finite number [m/s]")
        return replace(self, entry_speeds=tuple(speeds))

    @classmethod
    def placed(
        cls,
        routes: Sequence[float],
        distances: Sequence[float],
        speeds: Sequence[float],
        *,
        entry_angles: Sequence[float] | None = None,
        sector: SectorParams | None = None,
        blocked: Sequence[bool] | None = None,
    ) -> Scenario:
        """Aircraft already in the sector at ``t = 0``.

        ``routes[i]`` is an entry angle, or ``0.0`` for the exit route;
        ``distances[i]`` is the distance to the merge point [m] (before it on an
        entry route, past it on the exit route); ``speeds[i]`` in m/s. Order the
        aircraft as you want them numbered.
        """
        sector = sector or SectorParams()
        n = len(routes)
        for name, v in (("distances", distances), ("speeds", speeds)):
            check(len(v) == n, name, f"of the same length as routes ({n})", f"length {len(v)}")
        L = sector.route_length
        progress = []
        for i, (r, d) in enumerate(zip(routes, distances)):
            check(is_finite(d) and 0 <= d <= L, f"distances[{i}]", f"a number in [0, {L}] m", d)
            progress.append(L + float(d) if r == EXIT else L - float(d))
        if entry_angles is None:
            entry_angles = sorted({float(r) for r in routes if r != EXIT}) or [sector.entry_angles[0]]
        return cls(
            entry_angles=tuple(float(a) for a in entry_angles),
            routes=tuple(float(r) for r in routes),
            arrival_times=(0.0,) * n,
            entry_speeds=tuple(float(v) for v in speeds),
            blocked=None if blocked is None else tuple(bool(b) for b in blocked),
            start_progress=tuple(progress),
        )


def draw_angles(rng: np.random.Generator, traffic: TrafficParams, sector: SectorParams) -> np.ndarray:
    """The episode's entry routes [deg], sorted: ``traffic.entry_angles``, or a route count
    uniform on ``n_routes_choices`` and that many routes without replacement from the grid
    (the first random numbers of :func:`sample_scenario` and of :func:`uam.stream.sample_stream`)."""
    c = _constants(traffic, sector)
    if traffic.entry_angles is not None:
        return c.fixed_angles
    # rng.choice over the route counts draws exactly rng.integers(len) (the frozen digests hold)
    k = int(c.route_counts[rng.integers(c.route_counts.size)])
    check(
        k <= c.grid.size,
        "TrafficParams.n_routes_choices",
        f"route counts <= {c.grid.size} (the size of the angle grid)",
        traffic.n_routes_choices,
    )
    return np.sort(rng.choice(c.grid, size=k, replace=False))


def draw_vehicles(rng: np.random.Generator, traffic: TrafficParams, speeds: list[float],
                  perturbed: np.ndarray | None = None) -> tuple[VehicleType, ...] | None:  # fmt: skip
    """Each aircraft's vehicle type, drawn from ``traffic.vehicles`` with ``vehicle_shares``
    (the last random numbers of a scenario, so that everything else is drawn as without
    types); ``speeds`` (the entry speeds) are set to each type's ``entry_speed`` where it
    has one, except for the ``perturbed`` aircraft (bool per aircraft). ``None`` without types."""
    types = traffic.vehicles
    if types is None:
        return None
    n = len(speeds)
    k = rng.choice(len(types), size=n, p=traffic.vehicle_shares) if len(types) > 1 else np.zeros(n, dtype=int)
    out = tuple(types[j] for j in k.tolist())
    for i, t in enumerate(out):
        if t.entry_speed is not None and not (perturbed is not None and perturbed[i]):
            speeds[i] = t.entry_speed
    return out


def sample_scenario(
    rng: np.random.Generator,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
) -> Scenario:
    """Draw one scenario from the training distribution (docs/design.md, "The paper's sector").

    Route count uniform on ``traffic.n_routes_choices``; routes without
    replacement from the sector's grid; each aircraft's route uniform over the
    episode's routes; per route, Poisson(lambda) integer inter-arrival times
    floored at ``min_inter_arrival``, the first one counted from ``t = 0``.
    Aircraft are then numbered in order of arrival.
    """
    traffic = traffic or _TRAFFIC
    sector = sector or _SECTOR
    angles = draw_angles(rng, traffic, sector)
    n = traffic.n_aircraft
    m = angles.size
    route_idx = rng.integers(m, size=n)
    lam = traffic.inter_arrival_mean
    if traffic.inter_arrival_range is not None:
        lam = float(rng.uniform(*traffic.inter_arrival_range))
    if traffic.arrival_process == "poisson":
        gaps = rng.poisson(lam, size=n).astype(float)
    else:
        gaps = rng.exponential(lam, size=n)
    gaps = np.maximum(gaps, traffic.min_inter_arrival)
    # per route, the cumulative gaps in draw order (a stable sort by route keeps that order)
    by_route = np.argsort(route_idx, kind="stable")
    times = np.empty(n)
    times[by_route] = _segment_cumsum(gaps[by_route], np.bincount(route_idx, minlength=m))
    order = np.argsort(times, kind="stable")
    speeds = [float(traffic.entry_speed)] * n
    blocked = None
    perturbed = None
    # the options beyond the paper draw only when they are on, so the paper's scenarios are unchanged
    if traffic.perturbed_share > 0 and rng.random() < traffic.perturbed_share:
        i = int(rng.integers(n))
        speeds[i] = float(traffic.perturbed_entry_speeds[int(rng.integers(len(traffic.perturbed_entry_speeds)))])
        perturbed = np.arange(n) == i
    if traffic.blocked_share > 0 and rng.random() < traffic.blocked_share:
        j = int(rng.integers(n))
        blocked = tuple(k == j for k in range(n))
    vehicles = draw_vehicles(rng, traffic, speeds, perturbed)
    # built from plain floats that satisfy every Scenario check (tests/test_sector.py compares)
    return Scenario.unchecked(
        entry_angles=tuple(angles.tolist()),
        routes=tuple(angles[route_idx[order]].tolist()),
        arrival_times=tuple(times[order].tolist()),
        entry_speeds=tuple(speeds),
        blocked=blocked,
        vehicles=vehicles,
    )


class ScenarioBatch(NamedTuple):
    """``k`` scenarios of ``n`` aircraft as arrays (what :func:`sample_batch` draws), each
    aircraft in arrival order as in :class:`Scenario`; :meth:`scenario` gives one as a
    :class:`Scenario`."""

    routes: np.ndarray
    """(k, n) route angle of each aircraft [deg]."""
    arrival_times: np.ndarray
    """(k, n) [s], non-decreasing along each row."""
    entry_speeds: np.ndarray
    """(k, n) [m/s]."""
    blocked: np.ndarray | None
    """(k, n) bool, or None when the traffic never blocks an aircraft."""
    vehicles: np.ndarray | None
    """(k, n) index into ``traffic.vehicles``, or None without types."""
    route_sets: np.ndarray
    """(k, G) bool over the sector's angle grid: the episode's entry routes."""
    grid: np.ndarray
    """(G,) the sector's entry angles, ascending [deg]."""
    types: tuple[VehicleType, ...] | None
    """``traffic.vehicles``."""
    any_blocked: np.ndarray | None
    """(k,) bool: the scenario has a blocked aircraft (None: none has)."""

    def __len__(self) -> int:
        return self.routes.shape[0]

    def scenario(self, i: int) -> Scenario:
        """Scenario ``i`` of the batch."""
        blocked = None
        if self.any_blocked is not None and self.any_blocked[i]:
            blocked = tuple(self.blocked[i].tolist())
        return Scenario.unchecked(
            entry_angles=tuple(self.grid[self.route_sets[i]].tolist()),
            routes=tuple(self.routes[i].tolist()),
            arrival_times=tuple(self.arrival_times[i].tolist()),
            entry_speeds=tuple(self.entry_speeds[i].tolist()),
            blocked=blocked,
            vehicles=None if self.vehicles is None else tuple(self.types[j] for j in self.vehicles[i].tolist()),
        )


def sample_batch(
    rng: np.random.Generator,
    k: int,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
) -> ScenarioBatch:
    """``k`` scenarios from the distribution of :func:`sample_scenario`, drawn together with
    array operations (a batched vector env's sampler, tens of times faster per scenario).

    Every draw is the one :func:`sample_scenario` makes (route count, routes without
    replacement, each aircraft's route, gaps, per-route arrival times, the perturbed entry
    speed, the blocked aircraft, the vehicle types), with the same probabilities, so the
    scenarios have the same distribution (``tests/test_sampler.py`` compares their statistics);
    the random numbers are consumed in another order, so a seed gives other scenarios than
    :func:`sample_scenario` with that seed.
    """
    traffic = traffic or _TRAFFIC
    sector = sector or _SECTOR
    check(is_integer(k) and k >= 1, "k", "an integer >= 1", k)
    c = _constants(traffic, sector)
    n = traffic.n_aircraft
    order_g = np.argsort(c.grid, kind="stable")
    grid = c.grid[order_g]
    g = grid.size
    rows = np.arange(k)
    if traffic.entry_angles is not None:
        route_sets = np.broadcast_to(np.isin(grid, c.fixed_angles), (k, g)).copy()
        counts = np.full(k, c.fixed_angles.size)
    else:
        check(
            int(c.route_counts.max()) <= g,
            "TrafficParams.n_routes_choices",
            f"route counts <= {g} (the size of the angle grid)",
            traffic.n_routes_choices,
        )
        counts = c.route_counts[rng.integers(c.route_counts.size, size=k)].astype(np.int64)
        # a uniform subset of size counts[s]: the grid columns of the counts[s] smallest of g uniforms
        rank = np.argsort(np.argsort(rng.random((k, g)), axis=1), axis=1)
        route_sets = rank < counts[:, None]
    # the episode's routes in ascending order, padded: table[s, r] is its r-th route
    pos = np.cumsum(route_sets, axis=1) - 1
    table = np.zeros((k, g))
    ss, cols = np.nonzero(route_sets)
    table[ss, pos[ss, cols]] = grid[cols]
    route_idx = rng.integers(0, counts[:, None], size=(k, n))
    lam = traffic.inter_arrival_mean
    if traffic.inter_arrival_range is not None:
        lam = rng.uniform(*traffic.inter_arrival_range, size=k)[:, None]
    if traffic.arrival_process == "poisson":
        gaps = rng.poisson(lam, size=(k, n)).astype(float)
    else:
        gaps = rng.exponential(lam, size=(k, n))
    gaps = np.maximum(gaps, traffic.min_inter_arrival)
    # per route, the cumulative gaps in draw order (adding the zeros of the other routes changes no sum)
    m = int(counts.max())
    onehot = route_idx[:, :, None] == np.arange(m)
    sums = np.cumsum(np.where(onehot, gaps[:, :, None], 0.0), axis=1)
    times = np.take_along_axis(sums, route_idx[:, :, None], axis=2)[:, :, 0]
    order = np.argsort(times, axis=1, kind="stable")
    times = np.take_along_axis(times, order, axis=1)
    routes = table[rows[:, None], np.take_along_axis(route_idx, order, axis=1)]
    speeds = np.full((k, n), float(traffic.entry_speed))
    perturbed = None
    if traffic.perturbed_share > 0:
        hit = rng.random(k) < traffic.perturbed_share
        who = rng.integers(n, size=k)
        grid_v = np.asarray(traffic.perturbed_entry_speeds, dtype=float)
        v = grid_v[rng.integers(grid_v.size, size=k)]
        perturbed = hit[:, None] & (np.arange(n) == who[:, None])
        speeds = np.where(perturbed, v[:, None], speeds)
    blocked = any_blocked = None
    if traffic.blocked_share > 0:
        any_blocked = rng.random(k) < traffic.blocked_share
        who = rng.integers(n, size=k)
        blocked = any_blocked[:, None] & (np.arange(n) == who[:, None])
    vehicles = None
    types = traffic.vehicles
    if types is not None:
        if len(types) > 1:
            vehicles = rng.choice(len(types), size=(k, n), p=traffic.vehicle_shares)
        else:
            vehicles = np.zeros((k, n), dtype=np.int64)
        own = np.array([np.nan if t.entry_speed is None else t.entry_speed for t in types])[vehicles]
        keep = np.isnan(own) if perturbed is None else np.isnan(own) | perturbed
        speeds = np.where(keep, speeds, own)
    return ScenarioBatch(routes, times, speeds, blocked, vehicles, route_sets, grid, types, any_blocked)


def _segment_cumsum(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """``np.cumsum`` of each consecutive segment of ``values`` (lengths ``counts``), each summed
    left to right from 0 as its own ``np.cumsum`` would (the same floats)."""
    out = np.empty_like(values)
    start = 0
    for c in counts.tolist():
        if c:
            np.cumsum(values[start : start + c], out=out[start : start + c])
        start += c
    return out


class _Constants(NamedTuple):
    grid: np.ndarray
    route_counts: np.ndarray
    fixed_angles: np.ndarray | None


_TRAFFIC, _SECTOR = TrafficParams(), SectorParams()
_CONSTANTS: dict[tuple[int, int], tuple[TrafficParams, SectorParams, _Constants]] = {}


def check_arrival_spacing(traffic: TrafficParams, sector: SectorParams) -> None:
    """Two aircraft drawn from ``traffic`` never appear (or, in a stream, enter) inside each
    other's inner boundary: ``min_inter_arrival`` times the slowest entry speed exceeds it."""
    types = traffic.vehicles or ()
    own = [t.entry_speed for t in types if t.entry_speed is not None]
    slowest = min((traffic.entry_speed, *own, *(traffic.perturbed_entry_speeds or ())))
    sep = max([sector.inner_boundary] + [t.separation(sector) for t in types]) if types else sector.inner_boundary
    check(
        traffic.min_inter_arrival * slowest > sep,
        "TrafficParams.min_inter_arrival",
        f"> the largest separation / slowest entry speed = {sep:g} m / {slowest:g} m/s = {sep / slowest:g} s "
        "(so that two aircraft never appear inside the inner boundary of each other)",
        traffic.min_inter_arrival,
    )


def _constants(traffic: TrafficParams, sector: SectorParams) -> _Constants:
    """What the sampler derives from its (frozen) parameters, once per pair; the checks with it."""
    key = (id(traffic), id(sector))
    hit = _CONSTANTS.get(key)
    if hit is not None and hit[0] is traffic and hit[1] is sector:
        return hit[2]
    check_arrival_spacing(traffic, sector)
    fixed = None if traffic.entry_angles is None else np.asarray(traffic.entry_angles, dtype=float)
    c = _Constants(np.asarray(sector.entry_angles, dtype=float), np.asarray(traffic.n_routes_choices), fixed)
    if len(_CONSTANTS) > 64:
        _CONSTANTS.clear()
    _CONSTANTS[key] = (traffic, sector, c)  # holding the objects keeps their ids unique
    return c


def sample_scenarios(
    seed: int,
    n: int,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
) -> list[Scenario]:
    """``n`` scenarios, scenario ``k`` drawn from ``default_rng([seed, k])``.

    Scenario ``k`` does not depend on ``n``, so a longer list extends a shorter one.
    """
    check(is_integer(n) and n >= 0, "n", "an integer >= 0", n)
    return [sample_scenario(np.random.default_rng([seed, k]), traffic, sector) for k in range(n)]


TRAFFIC_PRESETS: dict[str, TrafficParams] = {
    "training": TrafficParams(),
    "figure2": TrafficParams(entry_angles=(165.0, 195.0)),
    "randomized": TrafficParams(
        n_routes_choices=(2, 3, 4, 5, 6),
        inter_arrival_range=(5.0, 25.0),
        perturbed_entry_speeds=(30.0, 40.0, 60.0, 70.0, 80.0, 90.0),
        perturbed_share=0.25,
        blocked_share=0.25,
    ),
}
"""Named traffic distributions: the paper's training distribution, its Figure 2
sector (entry routes 7 and 9, used in experiment I), and ``randomized``, the
paper's future-work proposal for training across conditions: lambda uniform on
5-25 s, 2-6 entry routes, in a quarter of the episodes one aircraft entering at
another speed of the grid (experiment II), in a quarter one aircraft ignoring
every command (experiment III), independently."""


def traffic_preset(name: str, **overrides: object) -> TrafficParams:
    """A named :class:`TrafficParams`, with fields overridden by keyword."""
    check(name in TRAFFIC_PRESETS, "preset", f"one of {sorted(TRAFFIC_PRESETS)}", name)
    return replace(TRAFFIC_PRESETS[name], **overrides)


def _verification() -> Scenario:
    # Part III ch. 2: aircraft 1 on the exit route 500 m past the merge at 90 m/s,
    # aircraft 2 on route 9 (195 deg) 50 m before it at 80 m/s, aircraft 3 on
    # route 7 (165 deg) 1200 m before it at 60 m/s.
    return Scenario.placed(
        routes=[EXIT, 195.0, 165.0],
        distances=[500.0, 50.0, 1200.0],
        speeds=[90.0, 80.0, 60.0],
        entry_angles=[165.0, 195.0],
    )


SCENARIO_PRESETS = {"verification": _verification}


def scenario_preset(name: str) -> Scenario:
    """A named explicit :class:`Scenario` (``"verification"``: Part III ch. 2)."""
    check(name in SCENARIO_PRESETS, "preset", f"one of {sorted(SCENARIO_PRESETS)}", name)
    return SCENARIO_PRESETS[name]()
