"""Fly ``uam`` scenarios in BlueSky: the simulator behind ``evaluate(..., sim="bluesky")`` and
``uam-compare --sim bluesky`` (docs/bluesky.md).

BlueSky is an optional dependency (the ``bluesky`` extra: ``pip install 'uam-merge[bluesky]'``,
``bluesky-simulator==1.1.1``); it is imported inside the functions here, so this module imports
without it. BlueSky is a process-wide singleton: one :class:`BlueSkyWorld` flies at a time in a
process (its :meth:`~BlueSkyWorld.open` resets BlueSky), in the session of
:mod:`uam_baselines.integrations.bluesky_types` (started once, in a temporary work folder).

What is flown, for B episodes at once (one BlueSky simulation, each episode in its own sector):

- **Sectors.** Episode row ``b`` has its merge point on a grid around the reference
  ``BlueSkyConfig.lat``/``lon``, ``spacing`` metres apart (far beyond the 1000 m outer boundary,
  so sectors never interact; BlueSky's own conflict detection is off). The sector's +x (the exit
  route) is east, +y north. Points are placed and read back in the frame BlueSky moves aircraft
  in: a sphere of radius ``bluesky.tools.aero.Rearth``, flat around each merge point (x from the
  longitude at the mean latitude), so an aircraft at TAS v advances v dt a step to the millimetre.
  BlueSky's autopilot steers with WGS84 bearings (``geo.qdrdist``): on a straight leg an aircraft
  stays within 8 cm of the route line in this frame.
- **Routes.** An aircraft is created at its arrival time (``traf.cre``) at its entry point (or at
  its ``start_progress`` along the path), heading for the merge, at its entry speed converted to
  CAS, at ``altitude_ft``; its route is two waypoints, the merge point and the exit point 1800 m
  past it (``ADDWPT``: fly-by, BlueSky's default; the bank limit is ``bank_deg``). It is deleted
  when it leaves (1800 m past the merge), collides, or its episode ends.
- **Vehicles.** No stock BlueSky type flies 30-90 m/s (docs/vehicles.md): the aircraft fly a
  performance model defined here (:func:`performance_model`, BlueSky's ``PerfBase`` with the
  project's numbers), which BlueSky then applies as it applies any: each aircraft's TAS envelope
  (its vehicle type's ``v_min``..``v_max``, else the sector's 30-90 m/s), where BlueSky clamps
  the speed it is asked to fly, and its constant acceleration limit ``perf.axmax`` (BlueSky's
  kinematics accelerate at exactly that limit until the selected speed is reached: the core's
  model). The acceleration is the vehicle type's, else ``SectorParams.accel``; the paper's
  instant change (``accel`` None) is flown as ``v_step / dt`` = 10 m/s^2, one speed step within
  one control step.
- **Control.** Each control step (the sector's ``dt``, 1 s) the core's command phase decides the
  cleared speeds (one rule for every simulator, :meth:`uam.core.BatchSim.step`); each changed one
  is sent as ``SPD acid kt``, its TAS converted to knots CAS at the aircraft's altitude with
  BlueSky's ``vtas2cas``; BlueSky then runs ``dt / BlueSkyConfig.dt`` steps (20 of 0.05 s). Its
  state is read back into the core's arrays: ``speed`` is the TAS; the position is projected onto
  the routes: an aircraft is on its entry route while its distance along the entry direction
  exceeds its distance along the exit direction (the bisector of the two), and its ``progress``
  is ``route_length`` minus that distance (on the entry) or plus it (on the exit). Observations
  (:data:`uam.step.OBSERVATIONS`), rewards, leaving, the records are then the core's own. Losses
  of separation are judged on BlueSky's positions (the core's rule: ``inner_boundary``, or the
  mean of the pair's radii).

What BlueSky does silently, and is checked instead: a command dropped in detached mode (after
the step that runs them, every created aircraft has its two waypoints and every commanded one
the selected speed sent: :class:`BlueSkyError` otherwise); RESET restores ``DT`` 0.05 and the
default performance model (both set again at :meth:`~BlueSkyWorld.open`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from uam.core import BatchSim
from uam.params import RewardParams, SectorParams, check
from uam.step import CentralizedStep
from uam_baselines.integrations.bluesky_types import BLUESKY_VERSION, FT, KT, Session, bluesky_version, said

__all__ = [
    "BlueSkyConfig",
    "BlueSkyError",
    "BlueSkyWorld",
    "INSTALL_HINT",
    "MERGE_ZONE",
    "SEGMENTS",
    "available",
    "core_commands",
    "cross_check",
    "cross_check_table",
    "flown_accel",
    "performance_model",
]

INSTALL_HINT = f"pip install 'uam-merge[bluesky]' (bluesky-simulator=={BLUESKY_VERSION})"
"""What to run when BlueSky is missing."""


class BlueSkyError(RuntimeError):
    """BlueSky did not do what it was told (a dropped command, a missing aircraft)."""


def available() -> bool:
    """Is BlueSky installed?"""
    try:
        bluesky_version()
    except ImportError:
        return False
    return True


@dataclass(frozen=True)
class BlueSkyConfig:
    """How scenarios are placed and flown in BlueSky.

    Attributes:
        lat: reference latitude [deg] of the first sector's merge point (default: Delft).
        lon: reference longitude [deg].
        altitude_ft: flight altitude [ft], above BlueSky's 75 ft ground phase.
        dt: BlueSky's integration step [s]; a whole number of them makes the control step.
        spacing: distance between neighbouring sectors' merge points [m] (sectors are 4 km wide).
        bank_deg: bank limit in turns [deg] (BlueSky's default is 25).
        instant_accel: the acceleration [m/s^2] that flies the paper's instant speed change
            (``SectorParams.accel`` None and no vehicle type of its own); None: ``v_step / dt``.
        refresh_turns: BlueSky sizes a fly-by turn (where to start it) at the speed the aircraft
            flies when the waypoint becomes active, never again: an aircraft sped up on the entry
            route then starts its turn at the merge too late and overshoots the exit route by
            hundreds of metres. False (default): BlueSky as it is. True: once a commanded speed is
            reached on the entry route, ``DIRECT acid <merge waypoint>`` makes BlueSky size the
            turn again, at that speed (what an FMS does continuously); at 90 m/s and 25 degrees
            the turn then starts up to 1.8 km before the merge (docs/bluesky.md).
    """

    lat: float = 52.0
    lon: float = 4.37
    altitude_ft: float = 1000.0
    dt: float = 0.05
    spacing: float = 20_000.0
    bank_deg: float = 25.0
    instant_accel: float | None = None
    refresh_turns: bool = False

    def __post_init__(self):
        def num(name: str) -> float:
            v = getattr(self, name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            check(ok, f"BlueSkyConfig.{name}", "a finite number", v)
            return float(v)

        check(-60 <= num("lat") <= 60, "BlueSkyConfig.lat", "a latitude in [-60, 60] deg", self.lat)
        check(
            -170 <= num("lon") <= 170,
            "BlueSkyConfig.lon",
            "a longitude in [-170, 170] deg (the grid goes east)",
            self.lon,
        )
        check(75 < num("altitude_ft") <= 40_000, "BlueSkyConfig.altitude_ft", "in (75, 40000] ft", self.altitude_ft)
        check(0 < num("dt") <= 1, "BlueSkyConfig.dt", "in (0, 1] s", self.dt)
        check(num("spacing") >= 10_000, "BlueSkyConfig.spacing", "at least 10000 m (a sector is 4 km)", self.spacing)
        check(0 < num("bank_deg") < 90, "BlueSkyConfig.bank_deg", "in (0, 90) deg", self.bank_deg)
        if self.instant_accel is not None:
            check(num("instant_accel") > 0, "BlueSkyConfig.instant_accel", "None or > 0 m/s^2", self.instant_accel)
        check(isinstance(self.refresh_turns, bool), "BlueSkyConfig.refresh_turns", "True or False", self.refresh_turns)

    def substeps(self, sector: SectorParams) -> int:
        """BlueSky steps per control step (``sector.dt / dt``, a whole number)."""
        k = round(sector.dt / self.dt)
        check(
            k >= 1 and abs(k * self.dt - sector.dt) < 1e-9,
            "BlueSkyConfig.dt",
            f"a whole fraction of the control step {sector.dt:g} s",
            self.dt,
        )
        return k


_MODEL: list = []


def performance_model():
    """The BlueSky performance model the aircraft fly (defined on first use, once per process):
    ``PerfBase`` with each aircraft's ``vmin``/``vmax`` [m/s TAS] applied to the speed BlueSky
    is asked to fly, ``axmax`` [m/s^2] left as set at creation (no phase, drag or thrust
    model: nothing recomputes it). Selected by :meth:`BlueSkyWorld.open`; its name in
    BlueSky is ``UAMPERFORMANCE``."""
    if _MODEL:
        return _MODEL[0]
    from bluesky.traffic.performance.perfbase import PerfBase

    class UAMPerformance(PerfBase):
        """The project's vehicles in BlueSky: a TAS envelope and a constant acceleration limit."""

        def limits(self, intent_v, intent_vs, intent_h, ax):
            return np.minimum(np.maximum(intent_v, self.vmin), self.vmax), intent_vs, intent_h

        def currentlimits(self, id=None):
            lim = (self.vmin, self.vmax, self.vsmin, self.vsmax)
            return lim if id is None else tuple(a[id] for a in lim)

    _MODEL.append(UAMPerformance)
    return UAMPerformance


class BlueSkyWorld:
    """B episodes flown in one BlueSky simulation (the module's doc): the evaluator's
    simulator for ``sim="bluesky"`` (:func:`uam_baselines.evaluation.evaluate.evaluate`).

    The evaluator calls :meth:`open` (a :class:`uam.core.BatchSim` whose motion BlueSky flies),
    :meth:`load` after each ``sim.load``, :meth:`advance` instead of ``sim.step``, and
    :meth:`close`. Every row that has aircraft in BlueSky must step together (BlueSky moves them
    all): the evaluator steps every live row.
    """

    name = "bluesky"

    def __init__(self, config: BlueSkyConfig | None = None):
        self.config = config or BlueSkyConfig()
        self.sim: BatchSim | None = None
        self.session: Session | None = None

    # -- the evaluator's interface -----------------------------------------------------------

    def open(self, sector: SectorParams, n_aircraft: int, batch_size: int) -> BatchSim:
        """Reset BlueSky (RESET, then ``DT``, the performance model) and return the batch it flies."""
        cfg = self.config
        self.substeps = cfg.substeps(sector)
        self.session = s = Session.get()
        bs = s.bs
        with s.quiet():
            bs.sim.reset()
        performance_model().select()
        if abs(bs.sim.simdt - cfg.dt) > 1e-12:
            s.echoes.clear()
            bs.stack.stack(f"DT {cfg.dt!r}")
            s.step()  # the stack runs in a step; DT takes effect once traffic makes BlueSky run
        self.sector = sector
        # BlueSky flies the turns (its own, BlueSkyConfig.bank_deg): the core's fly-by model is not used
        self.sim = sim = BatchSim(replace(sector, turn_bank=None), n_aircraft, batch_size, backend="numpy")
        self.alt = cfg.altitude_ft * FT
        b = np.arange(batch_size)
        cols = max(1, math.ceil(math.sqrt(batch_size)))
        from bluesky.tools.aero import Rearth

        # row b's merge point: a grid south and east of the reference, `spacing` apart
        self.radius = float(Rearth)
        self.lat0 = cfg.lat - np.degrees((b // cols) * cfg.spacing / self.radius)
        self.lon0 = cfg.lon + np.degrees((b % cols) * cfg.spacing / (self.radius * np.cos(np.radians(self.lat0))))
        self.in_bs = np.zeros((batch_size, n_aircraft), dtype=bool)  # an aircraft of ours flies in BlueSky
        self.sent = np.zeros((batch_size, n_aircraft))  # the TAS [m/s] last sent (or created at)
        self.ids = np.empty((batch_size, n_aircraft), dtype=object)
        self.loads = np.zeros(batch_size, dtype=np.int64)
        self.accel = np.zeros((batch_size, n_aircraft))
        self.refresh = np.zeros((batch_size, n_aircraft), dtype=bool)  # a turn to size again at a new speed
        self._pending: tuple[list[str], list[int]] = ([], [])  # created, waypoints to check
        self._commanded: tuple[list[str], np.ndarray] = ([], np.zeros(0))
        return sim

    def load(self, rows) -> None:
        """Episodes just loaded into ``rows`` of the batch (``sim.load``): their aircraft at t = 0 in BlueSky."""
        with self.session.shielded():
            self._load(np.asarray(rows, dtype=np.int64).reshape(-1))

    def _load(self, rows: np.ndarray) -> None:
        sim = self.sim
        self._delete(self.in_bs & np.isin(np.arange(sim.batch_size), rows)[:, None])
        self.loads[rows] += 1
        acc = self.accel
        own = flown_accel(self.sector, self.config)
        for r in rows.tolist():
            sc = sim.scenarios[r]
            if sc.vehicles is None:
                acc[r] = own
            else:
                acc[r] = [t.accel if t.accel is not None else own for t in sc.vehicles]
        go = np.zeros(sim.batch_size, dtype=bool)
        go[rows] = True
        self._create(sim.active & go[:, None])

    def advance(self, deltas, rows) -> None:
        """One control step of the batch (instead of ``sim.step(deltas, rows=rows)``)."""
        sim = self.sim
        with self.session.shielded():  # a Ctrl-C inside BlueSky's bare excepts would be lost
            sim.step(deltas, rows=rows, motion=self._motion)
            # left, collided, or their episode ended (a collision ends it with the others still active)
            self._delete(self.in_bs & ~(sim.active & ~sim.terminated[:, None]))
            self._create(sim.arrived & sim.active & ~sim.terminated[:, None])

    def close(self) -> None:
        """Delete every aircraft of ours from BlueSky."""
        if self.sim is not None and self.session is not None:
            with self.session.shielded():
                self._delete(self.in_bs)
        self.sim = None

    # -- BlueSky -------------------------------------------------------------------------------

    def _motion(self, act: np.ndarray):
        """The core's move phase, flown by BlueSky (:meth:`uam.core.BatchSim.step`'s ``motion``)."""
        from bluesky.tools.aero import vtas2cas

        sim, bs = self.sim, self.session.bs
        stray = self.in_bs & ~act
        if stray.any():
            b, i = np.argwhere(stray)[0]
            raise BlueSkyError(
                f"episode row {b} has aircraft {i} in BlueSky but does not step: every row with aircraft "
                "must step together (BlueSky moves them all)"
            )
        if self.config.refresh_turns:
            self._refresh_turns(act)
        send = act & (sim.cleared != self.sent)
        self.refresh |= send
        if send.any():
            kt = vtas2cas(sim.cleared[send], self.alt) / KT
            ids = self.ids[send].tolist()
            for acid, v in zip(ids, kt.tolist()):
                bs.stack.stack(f"SPD {acid} {v:.6f}")
            self.sent[send] = sim.cleared[send]
            self._commanded = (ids, kt * KT)
        self.session.echoes.clear()
        self.session.step()  # runs the stacked commands, then the first integration step
        if bs.traf.ntraf and abs(bs.sim.simdt - self.config.dt) > 1e-12:
            raise BlueSkyError(f"DT {self.config.dt!r} did not take: BlueSky steps {bs.sim.simdt} s")
        self._check()
        if self.substeps > 1:
            self.session.step(self.substeps - 1)
        return self._read(act)

    def _refresh_turns(self, act: np.ndarray) -> None:
        """``DIRECT`` to the merge waypoint for the aircraft that reached a commanded speed while
        it is still their active waypoint (``BlueSkyConfig.refresh_turns``)."""
        sim, bs = self.sim, self.session.bs
        due = self.refresh & act & (np.abs(sim.speed - sim.cleared) < 1e-6)
        if not due.any():
            return
        self.refresh[due] = False
        ids = self.ids[due].tolist()
        for acid, k in zip(ids, bs.traf.id2idx(ids)):
            route = bs.traf.ap.route[k]
            if k >= 0 and route.nwp == 2 and route.iactwp == 0:  # the merge waypoint: the turn not begun
                bs.stack.stack(f"DIRECT {acid} {route.wpname[0]}")

    def _read(self, act: np.ndarray):
        """BlueSky's state into ``speed``/``progress`` of ``act``; their positions (x, y) [m]."""
        sim, traf = self.sim, self.session.bs.traf
        b, i = np.nonzero(act)
        x, y = np.zeros_like(sim.x), np.zeros_like(sim.y)
        if b.size == 0:
            return x, y
        idx = np.asarray(traf.id2idx(self.ids[b, i].tolist()))
        if (idx < 0).any():
            raise BlueSkyError(f"aircraft {self.ids[b, i][idx < 0][0]} is gone from BlueSky")
        px, py = self._local(b, traf.lat[idx], traf.lon[idx])
        along_entry = px * sim.ux[b, i] + py * sim.uy[b, i]
        L = self.sector.route_length
        sim.progress[b, i] = np.where(along_entry > px, L - along_entry, L + px)
        sim.speed[b, i] = traf.tas[idx]
        x[b, i], y[b, i] = px, py
        return x, y

    def _check(self) -> None:
        """After the step that ran them: the created aircraft have their route, the commanded
        ones their speed (detached BlueSky drops a failed command without a word)."""
        traf = self.session.bs.traf
        ids, nwp = self._pending
        if ids:
            idx = traf.id2idx(ids)
            for acid, k, want in zip(ids, idx, nwp):
                if k < 0 or traf.ap.route[k].nwp != want:
                    raise BlueSkyError(
                        f"ADDWPT {acid}: BlueSky did not take the route ({want} waypoints)" + said(self.session.echoes)
                    )
            self._pending = ([], [])
        ids, cas = self._commanded
        if ids:
            idx = np.asarray(traf.id2idx(ids))
            if (idx < 0).any() or np.abs(traf.selspd[idx] - cas).max() > 1e-6:
                raise BlueSkyError(
                    f"SPD: BlueSky did not take the speeds sent ({ids[0]}, ...)" + said(self.session.echoes)
                )
            self._commanded = ([], np.zeros(0))

    def _create(self, new: np.ndarray) -> None:
        """Create the aircraft ``new`` (B, N) at their position along the path (``sim.progress``)."""
        if not new.any():
            return
        from bluesky.tools.aero import vtas2cas

        sim, bs, cfg = self.sim, self.session.bs, self.config
        traf = bs.traf
        L, L2 = self.sector.route_length, self.sector.crossing_distance
        b, i = np.nonzero(new)
        p = sim.progress[b, i]
        entry = p < L
        ux, uy = sim.ux[b, i], sim.uy[b, i]
        # on the entry route d (ux, uy) with d = L - p, heading for the merge; on the exit (p - L, 0)
        px = np.where(entry, (L - p) * ux, p - L)
        py = np.where(entry, (L - p) * uy, 0.0)
        lat, lon = self._latlon(b, px, py)
        hdg = np.where(entry, np.degrees(np.arctan2(-ux, -uy)) % 360.0, 90.0)
        tas = sim.speed[b, i]
        ids = [f"U{r}E{int(self.loads[r])}A{k}" for r, k in zip(b.tolist(), i.tolist())]
        sc = [sim.scenarios[r] for r in b.tolist()]
        types = [
            ("UAM" if s.vehicles is None else s.vehicles[k].name.upper()[:8] or "UAM") for s, k in zip(sc, i.tolist())
        ]
        m = len(ids)
        with self.session.quiet():
            traf.cre(ids, types, lat, lon, hdg, self.alt, vtas2cas(tas, self.alt))
        perf = traf.perf
        perf.vmin[-m:] = sim.v_low[b, i]
        perf.vmax[-m:] = sim.v_high[b, i]
        perf.axmax[-m:] = self.accel[b, i]
        traf.ap.bankdef[-m:] = math.radians(cfg.bank_deg)
        mlat, mlon = self._latlon(b, np.zeros(m), np.zeros(m))
        xlat, xlon = self._latlon(b, np.full(m, L2 - L), np.zeros(m))
        mlat, mlon, xlat, xlon = (a.tolist() for a in (mlat, mlon, xlat, xlon))  # floats: numpy's repr is no number
        nwp = []
        for k, acid in enumerate(ids):
            if entry[k]:
                bs.stack.stack(f"ADDWPT {acid} {mlat[k]!r} {mlon[k]!r}")
            bs.stack.stack(f"ADDWPT {acid} {xlat[k]!r} {xlon[k]!r}")
            nwp.append(2 if entry[k] else 1)
        self._pending = (self._pending[0] + ids, self._pending[1] + nwp)
        self.ids[b, i] = ids
        self.in_bs[b, i] = True
        self.refresh[b, i] = False
        self.sent[b, i] = tas

    def _latlon(self, b: np.ndarray, px: np.ndarray, py: np.ndarray):
        """Sector-frame points (x east, y north [m]) of rows ``b`` -> lat, lon [deg] (the module's frame)."""
        lat = self.lat0[b] + np.degrees(py / self.radius)
        lon = self.lon0[b] + np.degrees(px / (self.radius * np.cos(np.radians(0.5 * (lat + self.lat0[b])))))
        return lat, lon

    def _local(self, b: np.ndarray, lat: np.ndarray, lon: np.ndarray):
        """lat, lon [deg] -> sector-frame points of rows ``b`` (the inverse of :meth:`_latlon`)."""
        y = np.radians(lat - self.lat0[b]) * self.radius
        x = np.radians(lon - self.lon0[b]) * self.radius * np.cos(np.radians(0.5 * (lat + self.lat0[b])))
        return x, y

    def _delete(self, gone: np.ndarray) -> None:
        if not gone.any():
            return
        traf = self.session.bs.traf
        idx = [k for k in traf.id2idx(self.ids[gone].tolist()) if k >= 0]
        if idx:
            traf.delete(idx)
        self.in_bs[gone] = False


# -- the core and BlueSky side by side -----------------------------------------------------------

SEGMENTS = ("entry", "merge", "exit")
"""Where a cross-check sample is, by the core's position: more than ``MERGE_ZONE`` before the
merge, within it, more than it past the merge."""
MERGE_ZONE = 600.0
"""Half-length [m] of the stretch around the merge a cross-check reports apart (BlueSky's
fly-by turn starts 550 m before the merge at 60 m/s on a 90-degree route)."""


def flown_accel(sector: SectorParams, config: BlueSkyConfig | None = None) -> float:
    """The acceleration [m/s^2] BlueSky flies an aircraft without a vehicle type of its own."""
    cfg = config or BlueSkyConfig()
    if sector.accel is not None:
        return float(sector.accel)
    return float(cfg.instant_accel or sector.v_step / sector.dt)


def core_commands(controller, scenario, sector: SectorParams) -> np.ndarray:
    """The per-aircraft commands ``(T, N)`` (-1, 0, +1 each step) a centralized ``controller``
    (``act(obs, masks)``) gives flying ``scenario`` in the core under ``sector``."""
    sim = BatchSim(sector, scenario.n_aircraft, 1, backend="numpy")
    sim.load([0], [scenario])
    step = CentralizedStep(sim, RewardParams(), getattr(controller, "env_kwargs", {}).get("observation", "paper"))
    out = []
    while not sim.terminated[0]:
        a = np.asarray(controller.act(step.observe(), step.masks())).reshape(1)
        step(a.astype(np.int64))
        out.append(step.deltas[0].copy())
    return np.array(out, dtype=np.int64).reshape(-1, scenario.n_aircraft)


def cross_check(scenario, commands: np.ndarray, sector: SectorParams, config: BlueSkyConfig | None = None) -> dict:
    """Fly ``scenario`` in the core (with BlueSky's acceleration, :func:`flown_accel`) and in
    BlueSky side by side, both given ``commands`` ``(T, N)`` step by step (open loop). Returns,
    per segment (:data:`SEGMENTS`), the samples of every aircraft in the sector in both after each
    step: ``position`` (distance between the two positions [m]), ``along`` (BlueSky's progress
    along the path minus the core's [m]), ``speed`` (BlueSky's TAS minus the core's [m/s]);
    and ``steps`` flown, ``core_end`` and ``bluesky_end`` (``"success"``, ``"collision"`` or
    ``"running"``)."""
    matched = replace(sector, accel=flown_accel(sector, config))
    n = scenario.n_aircraft
    core = BatchSim(matched, n, 1, backend="numpy")
    world = BlueSkyWorld(config)
    blue = world.open(matched, n, 1)
    out = {s: {"position": [], "along": [], "speed": []} for s in SEGMENTS}
    try:
        core.load([0], [scenario])
        blue.load([0], [scenario])
        world.load([0])
        t = 0
        while not (core.terminated[0] or blue.terminated[0]):
            d = commands[t][None, :] if t < len(commands) else np.zeros((1, n), dtype=np.int64)
            core.step(d)
            world.advance(d, np.array([True]))
            t += 1
            both = core.active[0] & blue.active[0]
            seg = np.where(core.before_merge[0] > MERGE_ZONE, 0, np.where(core.before_merge[0] >= -MERGE_ZONE, 1, 2))
            pos = np.hypot(blue.x[0] - core.x[0], blue.y[0] - core.y[0])
            for k, name in enumerate(SEGMENTS):
                m = both & (seg == k)
                out[name]["position"] += pos[m].tolist()
                out[name]["along"] += (blue.progress[0] - core.progress[0])[m].tolist()
                out[name]["speed"] += (blue.speed[0] - core.speed[0])[m].tolist()
    finally:
        world.close()

    def end(s: BatchSim) -> str:
        return "success" if s.success[0] else "collision" if s.collision[0] else "running"

    return {**out, "steps": t, "core_end": end(core), "bluesky_end": end(blue)}


def cross_check_table(checks) -> str:
    """Cross-checks (:func:`cross_check`) pooled as a Markdown table, one row per segment."""
    rows = [
        "| segment | samples | position: mean / max [m] | along-track: mean / max abs [m] | speed: max abs [m/s] |",
        "|---|---:|---:|---:|---:|",
    ]
    for name in SEGMENTS:
        pos = np.concatenate([np.asarray(c[name]["position"]) for c in checks])
        along = np.concatenate([np.asarray(c[name]["along"]) for c in checks])
        speed = np.concatenate([np.asarray(c[name]["speed"]) for c in checks])
        if pos.size == 0:
            rows.append(f"| {name} | 0 | - | - | - |")
            continue
        rows.append(
            f"| {name} | {pos.size} | {pos.mean():.3f} / {pos.max():.3f} | {along.mean():+.3f} / "
            f"{np.abs(along).max():.3f} | {np.abs(speed).max():.2e} |"
        )
    return "\n".join(rows)
