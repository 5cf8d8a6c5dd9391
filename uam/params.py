"""Parameters of the merging-point sector, its traffic and its rewards.

All values are SI (metres, seconds, metres per second, degrees for route
angles). Every dataclass is frozen and validates itself on construction; an
invalid value raises ``ValueError`` naming the field and the allowed values.
Derived quantities are properties, never defaults.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, fields, replace

import numpy as np

__all__ = [
    "merge_arguments",
    "SectorParams",
    "TrafficParams",
    "VehicleType",
    "REFERENCE_SPAN",
    "RewardParams",
    "LocalRewardParams",
    "StreamParams",
    "OBJECTIVES",
    "ACTION_TYPES",
    "as_action",
    "as_float",
    "as_int",
    "check",
    "check_compatible",
]


def check(ok: bool, name: str, allowed: str, value: object) -> None:
    """Raise ``ValueError`` for field ``name`` unless ``ok``."""
    if not ok:
        raise ValueError(f"{name} must be {allowed}; got {value!r}")


def _is_bool(x: object) -> bool:
    return isinstance(x, (bool, np.bool_))


def is_finite(x: object) -> bool:
    """A finite real number: Python or numpy int/float, not a bool."""
    return isinstance(x, numbers.Real) and not _is_bool(x) and math.isfinite(x)


def is_integer(x: object) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(x, numbers.Integral) and not _is_bool(x)


def as_float(value: object, name: str, allowed: str = "a finite number") -> float:
    """``value`` as a plain Python float; ``ValueError`` naming ``name`` unless it is a
    finite real number (Python or numpy int or float; never a bool)."""
    check(is_finite(value), name, allowed, value)
    return float(value)  # type: ignore[arg-type]


def as_int(value: object, name: str, allowed: str = "an integer") -> int:
    """``value`` as a plain Python int; ``ValueError`` naming ``name`` unless it is a
    Python or numpy integer (never a bool, never a float)."""
    check(is_integer(value), name, allowed, value)
    return int(value)  # type: ignore[call-overload]


ACTION_TYPES = "a Python int, a numpy integer or a 0-d integer array; not a bool, a float or a string"
"""The action types both envs accept, for error messages and docstrings."""


def as_action(value: object, n: int, name: str, allowed: str) -> int:
    """A ``Discrete(n)`` action as a plain Python int.

    Accepted: a Python int, a numpy integer scalar, or a 0-d numpy array of an
    integer dtype (what SB3's ``predict`` returns for one observation), with a
    value in ``[0, n)``. Anything else (bools and ``np.bool_``, floats even when
    integral, NaN or infinity, strings, ``None``, arrays of other shapes) raises
    ``ValueError`` naming ``name`` and ``allowed``.
    """
    if type(value) is int:
        a = value
    elif isinstance(value, np.integer):
        a = int(value)
    elif isinstance(value, np.ndarray) and value.shape == () and value.dtype.kind in "iu":
        a = int(value)
    elif isinstance(value, int) and not isinstance(value, bool):  # int subclasses such as IntEnum
        a = int(value)
    else:
        a = -1
    if not 0 <= a < n:
        raise ValueError(f"{name} must be {allowed} ({ACTION_TYPES}); got {value!r}")
    return a


def _normalize_numbers(obj: object) -> None:
    """Check every ``int``/``float`` field and store it as a plain Python int/float
    (so numpy scalars are accepted and never leak into infos, cards or reprs)."""
    for f in fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        name = f"{type(obj).__name__}.{f.name}"
        if f.type in ("float", float):
            object.__setattr__(obj, f.name, as_float(v, name))
        elif f.type in ("int", int):
            object.__setattr__(obj, f.name, as_int(v, name))


@dataclass(frozen=True)
class SectorParams:
    """Geometry and dynamics of the sector (Santana 2023, section 3.1.2).

    Attributes:
        route_length: controlled length of every route, before and after the
            merge point [m]. Aircraft appear this far before the merge and leave
            this far after it.
        v_min: lowest commandable speed [m/s].
        v_max: highest commandable speed [m/s].
        v_step: speed change of one command [m/s]; must divide ``v_max - v_min``.
        inner_boundary: loss-of-separation (collision) distance [m].
        outer_boundary: distance inside which a pair is in conflict [m].
        dt: simulation step [s].
        angle_grid_step: spacing of the entry-route angle grid [deg].
        min_entry_angle: smallest entry angle, measured counter-clockwise from
            the exit route [deg]; the grid runs from it to ``360 - min_entry_angle``.
        accel: how fast a speed changes [m/s^2]. ``None`` (the paper) changes it
            within the step of the command. Otherwise a command changes the
            *cleared* speed by ``v_step`` and the speed moves toward it by at most
            ``accel dt`` a step (``uam.core``, "One step").
        turn_bank: how aircraft turn onto the exit route [deg of bank]. ``None`` (the paper)
            turns on the spot at the merge point. Otherwise the turn is BlueSky's fly-by turn
            (docs/dynamics.md, "Turns"): it starts ``r tan(dpsi / 2)`` before the merge, ``r =
            v^2 / (g tan(turn_bank))`` sized at the speed the aircraft enters with, and the
            aircraft turns at the bank-limited rate ``g tan(turn_bank) / v`` of its speed
            toward the exit point, integrated in steps of ``turn_dt``; its progress is its
            position projected onto the routes. BlueSky's default bank is 25 deg.
        turn_dt: integration step of the fly-by turn [s] (``turn_bank`` set); must divide
            ``dt``. BlueSky's default 0.05 s.
    """

    route_length: float = 1800.0
    v_min: float = 30.0
    v_max: float = 90.0
    v_step: float = 10.0
    inner_boundary: float = 75.0
    outer_boundary: float = 1000.0
    dt: float = 1.0
    angle_grid_step: float = 15.0
    min_entry_angle: float = 90.0
    accel: float | None = None
    turn_bank: float | None = None
    turn_dt: float = 0.05

    def __post_init__(self) -> None:
        _normalize_numbers(self)
        n = "SectorParams"
        if self.turn_bank is not None:
            msg = "None (turns on the spot, the paper) or a bank angle in (0, 90) deg"
            b = as_float(self.turn_bank, f"{n}.turn_bank", msg)
            check(0 < b < 90, f"{n}.turn_bank", msg, self.turn_bank)
            object.__setattr__(self, "turn_bank", b)
        if self.accel is not None:
            a = as_float(self.accel, f"{n}.accel", "None (instant speed changes) or a finite number > 0 m/s^2")
            check(a > 0, f"{n}.accel", "None (instant speed changes) or a finite number > 0 m/s^2", self.accel)
            object.__setattr__(self, "accel", a)
        check(self.route_length > 0, f"{n}.route_length", "> 0 m", self.route_length)
        check(self.v_min > 0, f"{n}.v_min", "> 0 m/s", self.v_min)
        check(self.v_max > self.v_min, f"{n}.v_max", f"> v_min ({self.v_min} m/s)", self.v_max)
        check(self.v_step > 0, f"{n}.v_step", "> 0 m/s", self.v_step)
        span = (self.v_max - self.v_min) / self.v_step
        check(
            abs(span - round(span)) < 1e-9,
            f"{n}.v_step",
            f"a divisor of v_max - v_min = {self.v_max - self.v_min} m/s",
            self.v_step,
        )
        check(self.inner_boundary > 0, f"{n}.inner_boundary", "> 0 m", self.inner_boundary)
        check(
            self.outer_boundary > self.inner_boundary,
            f"{n}.outer_boundary",
            f"> inner_boundary ({self.inner_boundary} m)",
            self.outer_boundary,
        )
        check(self.dt > 0, f"{n}.dt", "> 0 s", self.dt)
        check(self.turn_dt > 0 and abs(self.dt / self.turn_dt - round(self.dt / self.turn_dt)) < 1e-9,
              f"{n}.turn_dt", f"> 0 s and a divisor of dt = {self.dt} s", self.turn_dt)  # fmt: skip
        check(
            0 < self.angle_grid_step <= 90,
            f"{n}.angle_grid_step",
            "in (0, 90] deg",
            self.angle_grid_step,
        )
        check(
            0 < self.min_entry_angle <= 180,
            f"{n}.min_entry_angle",
            "in (0, 180] deg",
            self.min_entry_angle,
        )

    @property
    def speeds(self) -> tuple[float, ...]:
        """The commandable speed grid [m/s]."""
        k = round((self.v_max - self.v_min) / self.v_step)
        return tuple(self.v_min + i * self.v_step for i in range(k + 1))

    @property
    def entry_angles(self) -> tuple[float, ...]:
        """Allowed entry-route angles [deg], counter-clockwise from the exit route."""
        lo, hi, step = self.min_entry_angle, 360.0 - self.min_entry_angle, self.angle_grid_step
        k = int(math.floor((hi - lo) / step + 1e-9))
        return tuple(lo + i * step for i in range(k + 1))

    @property
    def turn_substeps(self) -> int:
        """Integration steps of a fly-by turn in one ``dt`` (``turn_bank`` set)."""
        return round(self.dt / self.turn_dt)

    @property
    def crossing_distance(self) -> float:
        """Path length from the entry point to the exit point [m]."""
        return 2.0 * self.route_length

    def route_number(self, angle: float) -> int:
        """Paper's route number: 1 is the exit route, 2.. the entry grid."""
        if angle == 0:
            return 1
        return 2 + self.entry_angles.index(float(angle))

    def angle_of_route(self, number: int) -> float:
        """Inverse of :meth:`route_number` for entry routes."""
        angles = self.entry_angles
        check(
            is_integer(number) and 2 <= number <= len(angles) + 1,
            "route number",
            f"an integer in 2..{len(angles) + 1} (1 is the exit route)",
            number,
        )
        return angles[int(number) - 2]


REFERENCE_SPAN = 9.0
"""The span [m] that ``SectorParams.inner_boundary`` is the separation of: the Joby S2 eVTOL's
9 m wingspan, for which the paper sets its 75 m inner boundary (Santana 2023, section 3.1.2:
"directly proportional to the wingspan")."""


@dataclass(frozen=True)
class VehicleType:
    """One kind of vehicle in a mixed airspace (``TrafficParams.vehicles``).

    Attributes:
        name: a label (cards, tables, replays).
        v_min: lowest speed it flies [m/s]; commands stop there.
        v_max: highest speed it flies [m/s].
        span: wingspan or rotor diameter [m]. Its separation radius is the sector's
            ``inner_boundary`` scaled by ``span / REFERENCE_SPAN`` (the paper's rule: the
            boundary is proportional to the span); a pair is separated by the mean of its two
            radii (:meth:`separation`): two circles, each the size of its vehicle, touching.
        accel: how fast its speed changes [m/s^2]; ``None`` takes the sector's
            ``SectorParams.accel`` (instant where that is ``None``).
        entry_speed: its speed on arrival [m/s]; ``None`` takes ``TrafficParams.entry_speed``.
        source: where the numbers come from (a measurement, a citation).

    The envelope must lie inside the sector's ``[v_min, v_max]`` (the observation scales
    speeds to it) and contain the entry speed; both are checked when the traffic meets
    the sector (:func:`check_compatible`).
    """

    name: str
    v_min: float
    v_max: float
    span: float = REFERENCE_SPAN
    accel: float | None = None
    entry_speed: float | None = None
    source: str = ""

    def __post_init__(self) -> None:
        n = f"VehicleType({self.name!r})" if isinstance(self.name, str) else "VehicleType"
        check(isinstance(self.name, str) and self.name.strip() != "", "VehicleType.name", "a non-empty string",
              self.name)  # fmt: skip
        check(isinstance(self.source, str), f"{n}.source", "a string", self.source)
        for f in ("v_min", "v_max", "span"):
            object.__setattr__(self, f, as_float(getattr(self, f), f"{n}.{f}", "a finite number > 0"))
            check(getattr(self, f) > 0, f"{n}.{f}", "a finite number > 0", getattr(self, f))
        check(self.v_max > self.v_min, f"{n}.v_max", f"> v_min ({self.v_min} m/s)", self.v_max)
        for f, allowed in (("accel", "None (the sector's accel) or a finite number > 0 m/s^2"),
                           ("entry_speed", "None (the traffic's entry_speed) or a finite number > 0 m/s")):  # fmt: skip
            v = getattr(self, f)
            if v is not None:
                v = as_float(v, f"{n}.{f}", allowed)
                check(v > 0, f"{n}.{f}", allowed, v)
                object.__setattr__(self, f, v)

    def separation(self, sector: SectorParams) -> float:
        """Its separation radius [m]: ``inner_boundary * span / REFERENCE_SPAN``."""
        return sector.inner_boundary * self.span / REFERENCE_SPAN

    def acceleration(self, sector: SectorParams) -> float | None:
        """Its acceleration [m/s^2] in ``sector``: its own, else the sector's (None: instant)."""
        return self.accel if self.accel is not None else sector.accel

    def entry(self, traffic_speed: float) -> float:
        """Its entry speed [m/s]: its own, else the traffic's ``traffic_speed``."""
        return traffic_speed if self.entry_speed is None else self.entry_speed

    def step_change(self, sector: SectorParams) -> float:
        """The most its speed changes in one step [m/s] (inf: instant)."""
        a = self.acceleration(sector)
        return math.inf if a is None else a * sector.dt


@dataclass(frozen=True)
class TrafficParams:
    """The training distribution of scenarios (docs/design.md, "The paper's sector").

    Attributes:
        n_aircraft: aircraft per episode (N).
        n_routes_choices: entry-route counts, one drawn uniformly per episode.
        inter_arrival_mean: Poisson expectation lambda of the per-route
            inter-arrival time [s].
        min_inter_arrival: floor applied to every inter-arrival time [s].
        entry_speed: speed of every aircraft on arrival [m/s].
        arrival_process: ``"poisson"`` (the paper: integer Poisson gaps per
            route) or ``"exponential"`` (continuous gaps, an alternative
            reading; gives a lower no-controller success rate).
        entry_angles: if given, every episode uses exactly these entry routes
            [deg] (e.g. the paper's Figure 2 sector, ``(165.0, 195.0)``) and
            ``n_routes_choices`` is ignored; if ``None`` the routes are drawn
            without replacement from the sector's angle grid.
        inter_arrival_range: if given, ``(low, high)`` [s]: each episode draws its
            lambda uniformly from it (``inter_arrival_mean`` is then ignored).
        perturbed_entry_speeds: the speeds [m/s] a perturbed aircraft may enter at
            (one drawn uniformly); used with ``perturbed_share``.
        perturbed_share: share of episodes in which one aircraft (uniform over the
            N) enters at one of ``perturbed_entry_speeds`` instead of ``entry_speed``.
        blocked_share: share of episodes in which one aircraft (uniform over the N)
            ignores every command (the paper's experiment III).
        vehicles: if given, a mixed airspace: each aircraft's :class:`VehicleType` is drawn
            from these (independently, with ``vehicle_shares``), after every other draw;
            ``None`` (the paper) flies the sector's own envelope, acceleration and
            separation. Presets: :func:`uam.vehicles.vehicle_preset`.
        vehicle_shares: the probability of each of ``vehicles`` (``None``: equal shares).

    With the last six at their defaults the sampler draws exactly the paper's
    scenarios (no extra random numbers are drawn).
    """

    n_aircraft: int = 10
    n_routes_choices: tuple[int, ...] = (2, 3)
    inter_arrival_mean: float = 20.0
    min_inter_arrival: float = 3.0
    entry_speed: float = 50.0
    arrival_process: str = "poisson"
    entry_angles: tuple[float, ...] | None = None
    inter_arrival_range: tuple[float, float] | None = None
    perturbed_entry_speeds: tuple[float, ...] | None = None
    perturbed_share: float = 0.0
    blocked_share: float = 0.0
    vehicles: tuple[VehicleType, ...] | None = None
    vehicle_shares: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        _normalize_numbers(self)
        n = "TrafficParams"
        types = self.vehicles
        if types is not None:
            ok = isinstance(types, (tuple, list)) and len(types) > 0 and all(isinstance(t, VehicleType) for t in types)
            check(ok, f"{n}.vehicles", "None or a non-empty tuple of uam.VehicleType", types)
            names = [t.name for t in types]
            check(len(set(names)) == len(names), f"{n}.vehicles", "vehicle types of distinct names", names)
            object.__setattr__(self, "vehicles", tuple(types))
        shares = self.vehicle_shares
        if shares is not None:
            k = 0 if types is None else len(types)
            ok = isinstance(shares, (tuple, list, np.ndarray)) and np.ndim(shares) == 1 and len(shares) == k
            ok = ok and all(is_finite(x) and x >= 0 for x in shares) and abs(sum(shares) - 1.0) < 1e-9
            check(ok, f"{n}.vehicle_shares", f"None or {k} shares >= 0 that sum to 1, one per vehicle type", shares)
            object.__setattr__(self, "vehicle_shares", tuple(float(x) for x in shares))
        rng = self.inter_arrival_range
        if rng is not None:
            ok = isinstance(rng, (tuple, list, np.ndarray)) and np.ndim(rng) == 1 and len(rng) == 2
            ok = ok and all(is_finite(x) for x in rng) and 0 < rng[0] <= rng[1]
            check(ok, f"{n}.inter_arrival_range", "None or (low, high) with 0 < low <= high [s]", rng)
            object.__setattr__(self, "inter_arrival_range", (float(rng[0]), float(rng[1])))
        speeds = self.perturbed_entry_speeds
        if speeds is not None:
            ok = isinstance(speeds, (tuple, list, np.ndarray)) and np.ndim(speeds) == 1 and len(speeds) > 0
            ok = ok and all(is_finite(x) and x > 0 for x in speeds)
            check(ok, f"{n}.perturbed_entry_speeds", "None or a non-empty tuple of speeds > 0 [m/s]", speeds)
            object.__setattr__(self, "perturbed_entry_speeds", tuple(float(x) for x in speeds))
        for name in ("perturbed_share", "blocked_share"):
            v = getattr(self, name)
            check(0.0 <= v <= 1.0, f"{n}.{name}", "in [0, 1]", v)
        check(
            self.perturbed_share == 0.0 or speeds is not None,
            f"{n}.perturbed_share",
            "0 unless perturbed_entry_speeds is given",
            self.perturbed_share,
        )
        angles = self.entry_angles
        if angles is not None:
            seq = isinstance(angles, (tuple, list, np.ndarray)) and np.ndim(angles) == 1
            check(
                seq and len(angles) > 0 and all(is_finite(a) for a in angles) and len(set(angles)) == len(angles),
                f"{n}.entry_angles",
                "None or a non-empty tuple of distinct angles in degrees",
                angles,
            )
            object.__setattr__(self, "entry_angles", tuple(float(a) for a in angles))
        check(self.n_aircraft >= 1, f"{n}.n_aircraft", "an integer >= 1", self.n_aircraft)
        choices = self.n_routes_choices
        check(
            isinstance(choices, (tuple, list, np.ndarray))
            and np.ndim(choices) == 1
            and len(choices) > 0
            and all(is_integer(c) and c >= 1 for c in choices),
            f"{n}.n_routes_choices",
            "a non-empty tuple of integers >= 1",
            choices,
        )
        object.__setattr__(self, "n_routes_choices", tuple(int(c) for c in choices))
        check(
            self.inter_arrival_mean > 0,
            f"{n}.inter_arrival_mean",
            "> 0 s",
            self.inter_arrival_mean,
        )
        check(
            self.min_inter_arrival >= 0,
            f"{n}.min_inter_arrival",
            ">= 0 s",
            self.min_inter_arrival,
        )
        check(self.entry_speed > 0, f"{n}.entry_speed", "> 0 m/s", self.entry_speed)
        check(
            self.arrival_process in ("poisson", "exponential"),
            f"{n}.arrival_process",
            "one of 'poisson', 'exponential'",
            self.arrival_process,
        )


OBJECTIVES: dict[str, tuple[str, ...]] = {
    "paper": ("episode", "separation", "speed", "action"),
    "delay": ("episode", "separation", "delay", "action"),
}
"""The team objectives and the names of their four reward terms (``info["reward_components"]``).

* ``"paper"`` (Eq. 26, the default): ``+-L`` on the terminal step; otherwise
  ``beta_s mean_pairs(delta_o - d) + beta_v mean(v) + beta_u [command]``. Its speed term is
  positive every step, so a longer episode earns more (docs/design.md, "Options beside the paper").
* ``"delay"``: what an operator pays, the time every aircraft spends in the sector.
  ``+L`` on success, ``-loss_penalty`` on a loss of separation (terminal step only);
  otherwise ``beta_sd mean_pairs(delta_o - d) + beta_t n_active dt + beta_u [command]``.
  Summed over a successful episode, the delay term is ``beta_t`` times the total
  crossing time of the N aircraft (``beta_t = -0.02``: about -8.3 for 10 aircraft of
  41.4 s). The separation term is off by default (``beta_sd = 0``): with the paper's
  weight it sums to about -60 over an episode and outweighs everything else, so that
  an early collision would cost less than a long safe episode.
"""


@dataclass(frozen=True)
class RewardParams:
    """The team reward: the paper's (Eqs. 22-26, Table 2) or another of :data:`OBJECTIVES`.

    Attributes:
        terminal: L, given as +L on success and (``"paper"``) -L on collision (terminal step only).
        beta_s: separation weight, multiplies ``outer_boundary - d`` for pairs in conflict.
        beta_v: speed weight, multiplies each active aircraft's speed [per m/s] (``"paper"``).
        beta_u: action weight, added on any step with a command.
        objective: one of :data:`OBJECTIVES`; ``"paper"`` is Eq. 26.
        beta_t: cost per aircraft-second in the sector (``"delay"``; <= 0).
        loss_penalty: penalty of a loss of separation, given as -loss_penalty (``"delay"``; >= 0).
        beta_sd: separation weight of ``"delay"`` (as ``beta_s``; 0 = no separation term).
    """

    terminal: float = 10.0
    beta_s: float = -0.005
    beta_v: float = 0.01
    beta_u: float = -0.1
    objective: str = "paper"
    beta_t: float = -0.02
    loss_penalty: float = 50.0
    beta_sd: float = 0.0

    def __post_init__(self) -> None:
        _normalize_numbers(self)
        check(self.terminal >= 0, "RewardParams.terminal", ">= 0", self.terminal)
        check(
            isinstance(self.objective, str) and self.objective in OBJECTIVES,
            "RewardParams.objective",
            f"one of {sorted(OBJECTIVES)}",
            self.objective,
        )
        check(self.beta_t <= 0, "RewardParams.beta_t", "<= 0 (a cost per aircraft-second)", self.beta_t)
        check(self.loss_penalty >= 0, "RewardParams.loss_penalty", ">= 0", self.loss_penalty)
        check(self.beta_sd <= 0, "RewardParams.beta_sd", "<= 0 (a penalty)", self.beta_sd)
        # the paper's terms with the separation weight this objective uses (uam.core.team_reward_terms)
        base = self if self.objective == "paper" else replace(self, objective="paper", beta_s=self.beta_sd)
        object.__setattr__(self, "_separation_params", base)

    @property
    def terms(self) -> tuple[str, ...]:
        """Names of the four reward terms of this objective (``info["reward_components"]``)."""
        return OBJECTIVES[self.objective]

    @property
    def separation_params(self) -> RewardParams:
        """The paper's objective with this one's separation weight (``beta_s`` for the paper,
        ``beta_sd`` for ``"delay"``): the parameters of the terms both objectives share."""
        return self._separation_params


@dataclass(frozen=True)
class LocalRewardParams:
    """Per-aircraft reward after Brittain & Wei (D2MA), used by the ParallelEnv.

    Attributes:
        collision: reward of an aircraft involved in a loss of separation.
        conflict: largest shaping penalty, reached when the closest relevant
            intruder is at the inner boundary; it falls linearly to 0 at the outer
            boundary.
        speed: weight of ``(v - v_min) / (v_max - v_min)`` per step, so that holding
            everybody at the slowest speed is not free.
        command: penalty per speed change (D2MAV-A); 0 switches it off.
    """

    collision: float = -1.0
    conflict: float = -0.1
    speed: float = 0.02
    command: float = 0.0

    def __post_init__(self) -> None:
        _normalize_numbers(self)
        check(self.collision <= 0, "LocalRewardParams.collision", "<= 0", self.collision)
        check(self.conflict <= 0, "LocalRewardParams.conflict", "<= 0", self.conflict)
        check(self.command <= 0, "LocalRewardParams.command", "<= 0", self.command)


@dataclass(frozen=True)
class StreamParams:
    """Continuous operations (``uam/MergeStream-v0``, :mod:`uam.stream`).

    Attributes:
        demand: aircraft per hour over the whole sector, split evenly over its
            entry routes (per route Poisson inter-arrivals of mean
            ``3600 * routes / demand`` s, floored at ``TrafficParams.min_inter_arrival``).
        demand_range: if given, ``(low, high)`` aircraft per hour: each episode draws
            its demand uniformly from it (``demand`` is then ignored).
        horizon: traffic arrives for this long [s]; then the episode is truncated.
        slots: observation slots S, the most aircraft in the sector at once; an
            arrival with no free slot waits at its entry point.
        end_on_loss: end the episode (terminated) at the first loss of separation,
            as the paper's episode does (for training); by default the hour goes on.
    """

    demand: float = 600.0
    demand_range: tuple[float, float] | None = None
    horizon: float = 3600.0
    slots: int = 10
    end_on_loss: bool = False

    def __post_init__(self) -> None:
        _normalize_numbers(self)
        n = "StreamParams"
        check(self.demand > 0, f"{n}.demand", "> 0 aircraft per hour", self.demand)
        rng = self.demand_range
        if rng is not None:
            ok = isinstance(rng, (tuple, list, np.ndarray)) and np.ndim(rng) == 1 and len(rng) == 2
            ok = ok and all(is_finite(x) for x in rng) and 0 < rng[0] <= rng[1]
            check(ok, f"{n}.demand_range", "None or (low, high) with 0 < low <= high [aircraft per hour]", rng)
            object.__setattr__(self, "demand_range", (float(rng[0]), float(rng[1])))
        check(self.horizon > 0, f"{n}.horizon", "> 0 s", self.horizon)
        check(self.slots >= 1, f"{n}.slots", "an integer >= 1", self.slots)
        check(_is_bool(self.end_on_loss), f"{n}.end_on_loss", "True or False", self.end_on_loss)
        object.__setattr__(self, "end_on_loss", bool(self.end_on_loss))


def check_compatible(sector: SectorParams, traffic: TrafficParams) -> None:
    """Check a traffic distribution against the sector it is flown in.

    ``entry_speed`` must lie in the speed envelope ``[v_min, v_max]`` (it need not
    be on the ``v_step`` grid: commands step from it and are clipped to the
    envelope); ``dt`` must not exceed ``min_inter_arrival``, or two aircraft of
    one route could appear in the same step, on top of each other.
    """
    check(
        sector.v_min <= traffic.entry_speed <= sector.v_max,
        "TrafficParams.entry_speed",
        f"in the speed envelope [SectorParams.v_min, SectorParams.v_max] = [{sector.v_min}, {sector.v_max}] m/s",
        traffic.entry_speed,
    )
    for v in traffic.perturbed_entry_speeds or ():
        check(
            sector.v_min <= v <= sector.v_max,
            "TrafficParams.perturbed_entry_speeds",
            f"speeds in the envelope [SectorParams.v_min, SectorParams.v_max] = [{sector.v_min}, {sector.v_max}] m/s",
            traffic.perturbed_entry_speeds,
        )
    for k, t in enumerate(traffic.vehicles or ()):
        name = f"TrafficParams.vehicles[{k}] ({t.name})"
        check(
            sector.v_min <= t.v_min and t.v_max <= sector.v_max,
            f"{name}.v_min/v_max",
            f"an envelope inside the sector's [SectorParams.v_min, SectorParams.v_max] = [{sector.v_min}, "
            f"{sector.v_max}] m/s",
            (t.v_min, t.v_max),
        )
        v0 = t.entry(traffic.entry_speed)
        check(
            t.v_min <= v0 <= t.v_max,
            f"{name}.entry_speed" if t.entry_speed is not None else "TrafficParams.entry_speed",
            f"in the envelope of vehicle type {t.name!r}, [{t.v_min}, {t.v_max}] m/s",
            v0,
        )
        for v in traffic.perturbed_entry_speeds or ():
            check(
                t.v_min <= v <= t.v_max,
                "TrafficParams.perturbed_entry_speeds",
                f"speeds in the envelope of every vehicle type ({t.name!r}: [{t.v_min}, {t.v_max}] m/s)",
                traffic.perturbed_entry_speeds,
            )
    check(
        sector.dt <= traffic.min_inter_arrival,
        "SectorParams.dt",
        f"<= TrafficParams.min_inter_arrival = {traffic.min_inter_arrival} s (a larger step lets two aircraft "
        "of one route appear in the same step, on top of each other)",
        sector.dt,
    )


def with_overrides(
    overrides: dict[str, object],
    **bases: object,
) -> dict[str, object]:
    """Apply flat keyword overrides to parameter dataclasses.

    ``bases`` maps a name (``sector``, ``traffic``, ...) to a dataclass instance;
    every key of ``overrides`` must be a field of exactly one of them. Returns
    the updated instances under the same names. Unknown keys raise ``ValueError``
    listing the accepted ones.
    """
    from dataclasses import replace

    owners = {f.name: name for name, obj in bases.items() for f in fields(obj)}  # type: ignore[arg-type]
    unknown = sorted(set(overrides) - set(owners))
    check(not unknown, "keyword arguments", f"among {sorted(owners)}", unknown)
    out = dict(bases)
    for name in bases:
        mine = {k: v for k, v in overrides.items() if owners[k] == name}
        if mine:
            if "n_routes_choices" in mine and is_integer(mine["n_routes_choices"]):
                mine["n_routes_choices"] = (mine["n_routes_choices"],)  # one route count
            out[name] = replace(bases[name], **mine)  # type: ignore[type-var]
    return out


def merge_arguments(
    n_aircraft: object = None,
    sector: SectorParams | None = None,
    traffic: TrafficParams | None = None,
    reward: RewardParams | None = None,
    **overrides: object,
) -> dict[str, object]:
    """The arguments of ``uam/Merge-v0`` (single or vector) checked and resolved, without building
    an env: returns ``sector``, ``traffic`` (with ``n_aircraft`` applied) and ``reward``.

    ``overrides`` are fields of the three dataclasses (``inter_arrival_mean=10``, ``beta_u=0``,
    ...); a bad value raises ``ValueError`` naming the field, as the envs do."""
    for name, value, cls in (("sector", sector, SectorParams), ("traffic", traffic, TrafficParams),
                             ("reward", reward, RewardParams)):  # fmt: skip
        check(value is None or isinstance(value, cls), name, f"None or a uam.{cls.__name__}", value)
    p = with_overrides(
        overrides, sector=sector or SectorParams(), traffic=traffic or TrafficParams(), reward=reward or RewardParams()
    )
    traffic = p["traffic"]
    if n_aircraft is not None:
        n = as_int(n_aircraft, "n_aircraft", "an integer >= 1")
        check(n >= 1, "n_aircraft", "an integer >= 1", n)
        traffic = replace(traffic, n_aircraft=n)
    check_compatible(p["sector"], traffic)
    return {"sector": p["sector"], "traffic": traffic, "reward": p["reward"]}
