"""What BlueSky makes of a vehicle type: its speed envelope, acceleration, deceleration and span,
flown headless, as the sourced data for vehicle-type presets (``uam/data/vehicle_types.json``,
written by ``uam-measure-vehicles``).

BlueSky is an optional dependency (the ``bluesky`` extra: ``pip install 'uam-merge[bluesky]'``,
which pins ``bluesky-simulator==1.1.1``); it is imported inside the functions here, so this
module imports without it.

How one type is measured (:func:`measure_type`), at one altitude and simulation step:

- **Speed envelope** [m/s TAS]: the aircraft is told ``SPD 5`` kt and ``SPD 500`` kt and flown
  until its speed settles; BlueSky clamps a command outside the envelope silently, so the settled
  TAS is the envelope edge (``*_clamped`` says whether it was a clamp, or the command itself was
  flown). Not 1 kt: BlueSky reads a speed below 2 m/s (``casmach_threshold``) as a Mach number,
  so ``SPD 1`` flies Mach 0.51.
- **Acceleration and deceleration** [m/s^2]: from the middle of the envelope, a step of ``step``
  m/s TAS up (and, from the middle again, down); the slope of TAS over time between 10 % and 90 %
  of the change.
- **Span** [m]: the wingspan in the data file the active performance model reads for the type
  (OpenAP's ``data/aircraft/<type>.yml`` for fixed-wing types); BlueSky's rotorcraft file has no
  span or rotor diameter, so it is ``None`` there, and the note says so.

What BlueSky does silently, and what is checked here instead:

- Stack commands take knots (CAS) and feet; ``bluesky.traf`` holds SI arrays, which are replaced
  every step: aircraft are looked up by id (``traf.id2idx``) after every step.
- In detached mode a rejected command is dropped without a word. After every command the effect
  is checked (the aircraft exists at the altitude; the selected speed is the commanded one) and a
  :class:`MeasurementError` says what did not happen, with what BlueSky echoed.
- A type the model does not know is flown as a B744; ``traf.type`` keeps the name asked for and
  only the performance model's ``actype`` shows the swap. :func:`known_types` lists the types it
  knows, and a replaced type is an error unless ``allow_replaced``.
- ``bluesky.init`` switches off Python warnings for the whole process (OpenAP's loader calls
  ``warnings.simplefilter("ignore")``) and prints its loading steps; both are contained here.
- BlueSky is a process-wide singleton: it is started once per process (in a temporary work
  folder, never the current folder or ``~/bluesky``) and every type flies in it, one after another.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import re
import signal
import tempfile
import threading
import time
import warnings
import xml.etree.ElementTree as ET
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from importlib import metadata
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "BLUESKY_PACKAGE",
    "BLUESKY_VERSION",
    "DEFAULT_TYPES",
    "SCRIPT",
    "MeasureConfig",
    "MeasurementError",
    "Session",
    "bluesky_version",
    "said",
    "check_type_name",
    "known_types",
    "measure_type",
    "measure_types",
    "markdown_table",
    "slope_10_90",
    "span_of",
    "write_json",
]

BLUESKY_PACKAGE = "bluesky-simulator"
BLUESKY_VERSION = "1.1.1"
"""The version the ``bluesky`` extra pins and ``uam/data/vehicle_types.json`` was measured with."""
DEFAULT_TYPES = ("EC35", "C550", "A320", "B744", "AMZN")
"""A rotorcraft, a business jet, two airliners and a delivery drone."""
SCRIPT = "uam-measure-vehicles (scripts/uam_scripts/measure_vehicles.py)"

KT = 0.514444  # m/s per knot (BlueSky's bluesky.tools.aero.kts)
FT = 0.3048  # m per foot
GROUND_PHASE_FT = 75.0  # BlueSky's OpenAP phase model: at or below 75 ft a fixed-wing aircraft is on the ground
TYPE_NAME = re.compile(r"^[A-Z0-9]{2,8}$")
ROTOR_FILE = "resources/performance/OpenAP/rotor/aircraft.json"  # inside the bluesky package
LEGACY_DIR = "resources/performance/BS/aircraft"  # the legacy model's type files, inside the bluesky package


class MeasurementError(RuntimeError):
    """BlueSky did not do what a measurement asked of it (a command it dropped, a replaced type, no settling)."""


@dataclass(frozen=True)
class MeasureConfig:
    """How the types are flown.

    Attributes:
        altitude_ft: flight level [ft]; above BlueSky's ground phase (75 ft).
        dt: simulation step [s] (BlueSky's ``DT``; its default is 0.05).
        slow_kt: the far-below speed command [kt CAS]; > 3.9 kt (2 m/s), as BlueSky reads
            smaller speeds as Mach numbers.
        fast_kt: the far-above speed command [kt CAS].
        step: the acceleration and deceleration step [m/s TAS], from the middle of the envelope;
            narrower envelopes get a quarter of their width.
        settle_time: how long the speed must stay put to count as settled [s].
        timeout: the longest a speed change may take before it is an error [s simulated].
    """

    altitude_ft: float = 1000.0
    dt: float = 0.05
    slow_kt: float = 5.0
    fast_kt: float = 500.0
    step: float = 10.0
    settle_time: float = 2.0
    timeout: float = 900.0

    def __post_init__(self):
        def check(name: str, ok: bool, allowed: str) -> None:
            if not ok:
                raise ValueError(f"MeasureConfig.{name} must be {allowed}; got {getattr(self, name)!r}")

        finite = {f: isinstance(getattr(self, f), (int, float)) and math.isfinite(getattr(self, f)) for f in FIELDS}
        check(
            "altitude_ft",
            finite["altitude_ft"] and GROUND_PHASE_FT < self.altitude_ft <= 40_000,
            f"a number in ({GROUND_PHASE_FT:g}, 40000] ft (above BlueSky's ground phase)",
        )
        check("dt", finite["dt"] and 0 < self.dt <= 1, "a number in (0, 1] s")
        check(
            "slow_kt",
            finite["slow_kt"] and 2.0 / KT < self.slow_kt,
            f"a number > {2.0 / KT:.2f} kt (BlueSky reads a speed below 2 m/s as a Mach number)",
        )
        check("fast_kt", finite["fast_kt"] and self.slow_kt < self.fast_kt, "a number > slow_kt")
        check("step", finite["step"] and self.step > 0, "a number > 0 m/s")
        check("settle_time", finite["settle_time"] and self.settle_time >= self.dt, "a number >= dt s")
        check("timeout", finite["timeout"] and self.timeout > self.settle_time, "a number > settle_time s")


FIELDS = tuple(MeasureConfig.__dataclass_fields__)


# -- what BlueSky knows, without starting it ---------------------------------------------------


def bluesky_version() -> str:
    """The installed ``bluesky-simulator`` version (``ImportError`` if it is not installed)."""
    try:
        return metadata.version(BLUESKY_PACKAGE)
    except metadata.PackageNotFoundError:
        raise ImportError(
            f"BlueSky is not installed: pip install 'uam-merge[bluesky]' ({BLUESKY_PACKAGE}=={BLUESKY_VERSION})"
        ) from None


def check_type_name(name: str) -> str:
    """``name`` upper-cased, if it is written like a BlueSky type (2-8 letters or digits, e.g. EC35);
    else ``ValueError``."""
    up = name.strip().upper()
    if not TYPE_NAME.match(up):
        raise ValueError(f"{name!r} is not a BlueSky type name (2-8 letters or digits, e.g. EC35 or A320)")
    return up


def _bluesky_root() -> Path:
    return Path(str(files("bluesky")))


def _rotor_data() -> dict[str, dict]:
    data = json.loads((_bluesky_root() / ROTOR_FILE).read_text())
    data.pop("__comment", None)
    return {k.upper(): v for k, v in data.items()}


def known_types() -> dict[str, str]:
    """Every type BlueSky's OpenAP performance model flies as itself: name -> ``"rotor"`` or
    ``"fixed-wing"``. Any other name it flies as a B744 without a word."""
    from openap import prop

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # OpenAP warns about each synonym it resolves
        fixed = {t.upper(): "fixed-wing" for t in prop.available_aircraft(use_synonym=True)}
    return {**fixed, **{t: "rotor" for t in _rotor_data()}}  # BlueSky looks rotorcraft up first


def span_of(actype: str) -> tuple[float | None, str, str]:
    """``(span [m] or None, the file it was read from (or why there is none), a note)`` for ``actype``,
    from the data the OpenAP performance model reads for it (the note adds the legacy model's value)."""
    actype = actype.upper()
    rotor = _rotor_data()
    if actype in rotor:
        fields = sorted(rotor[actype])
        found = [k for k in fields if re.search(r"span|diam|rotor", k, re.IGNORECASE)]
        if found:  # pragma: no cover (no such field in BlueSky 1.1.1)
            raise MeasurementError(f"{actype}: unexpected size fields {found} in bluesky/{ROTOR_FILE}")
        return (
            None,
            f"none: bluesky/{ROTOR_FILE} (BlueSky {bluesky_version()}) has no span or rotor diameter "
            f"(its {actype} entry has only {', '.join(fields)})",
            "",
        )
    import openap
    from openap import prop

    ac = actype.lower()
    path = Path(prop.dir_aircraft) / f"{ac}.yml"
    via = ""
    if not path.exists():
        syno = prop.aircraft_synonym.query("orig==@ac")
        if syno.shape[0] == 0:
            raise MeasurementError(f"{actype}: OpenAP has no aircraft file and no synonym for it")
        via = str(syno.new.iloc[0])
        path = Path(prop.dir_aircraft) / f"{via}.yml"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        span = float(prop.aircraft(actype, use_synonym=True)["wing"]["span"])
    rel = path.resolve().relative_to(Path(openap.__file__).resolve().parents[1]).as_posix()
    source = f"{rel} (openap {metadata.version('openap')}), wing.span"
    if via:
        source += f"; OpenAP's synonym of {actype}"
    legacy = _legacy_span(actype)
    note = ""
    if legacy is not None and abs(legacy[0] - span) > 1e-9:
        note = f"the legacy model's {legacy[1]} gives {legacy[0]:g} m"
    return span, source, note


def _legacy_span(actype: str) -> tuple[float, str] | None:
    for path in sorted((_bluesky_root() / LEGACY_DIR).glob("*.xml")):
        root = ET.parse(path).getroot()
        if (root.findtext("ac_type") or "").strip().upper() == actype:
            span = root.findtext("dimensions/span")
            if span is not None:
                return float(span), f"bluesky/{LEGACY_DIR}/{path.name}"
    return None


# -- the simulator -------------------------------------------------------------------------------


class Session:
    """BlueSky started once in this process (a singleton: :meth:`get`), in a temporary work folder,
    with what it prints and echoes kept here instead of on the terminal. Shared by the type
    measurements here and the flights of :mod:`uam_baselines.integrations.bluesky_sim`."""

    instance: Session | None = None

    def __init__(self):
        import bluesky as bs

        self.bs = bs
        self.log = io.StringIO()  # BlueSky's prints and tracebacks
        self.echoes: list[str] = []  # what BlueSky echoed (detached mode sends it nowhere)
        if bs.sim is not None:  # started by someone else in this process: use it as it is
            self.workdir = None
        else:
            self.workdir = tempfile.TemporaryDirectory(prefix="uam-bluesky-")
            with self.quiet(), warnings.catch_warnings():  # bluesky.init silences warnings process-wide
                bs.init(mode="sim", detached=True, workdir=self.workdir.name)
        from bluesky.traffic.performance.perfbase import PerfBase

        self.perf_model = PerfBase.selected().__name__
        self.count = 0

    @classmethod
    def get(cls) -> Session:
        if cls.instance is None:
            cls.instance = cls()
        return cls.instance

    @contextlib.contextmanager
    def shielded(self):
        """Hold Ctrl-C and SIGTERM while inside ``with`` and raise them when it ends: BlueSky has
        bare ``except:`` clauses (``traf.id2idx``, its stack) that would swallow the
        KeyboardInterrupt of a signal arriving inside them. Only Python handlers are held (the
        default ``KeyboardInterrupt`` one, ``cli_main``'s); an ignored or default signal (a pool
        worker's) is left as it is."""
        held: list[int] = []
        old = {}
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                h = signal.getsignal(s)
                if callable(h):
                    old[s] = signal.signal(s, lambda signum, frame: held.append(signum))
        try:
            yield
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        if held:
            old[held[0]](held[0], None)  # the handler that was there: it raises

    @contextlib.contextmanager
    def quiet(self):
        with contextlib.redirect_stdout(self.log), contextlib.redirect_stderr(self.log):
            yield

    def _send(self, topic, data="", to_group=b""):
        if topic == "ECHO" and isinstance(data, dict):
            self.echoes.append(str(data.get("text", "")))

    def step(self, n: int = 1) -> None:
        net = self.bs.net
        own = "send" in vars(net)
        send = net.send
        net.send = self._send
        try:
            with self.quiet():
                for _ in range(n):
                    self.bs.sim.step()
        finally:
            if own:
                net.send = send
            else:
                del net.send

    def command(self, line: str) -> list[str]:
        """Stack ``line``, take one step (which runs it) and return what BlueSky echoed."""
        self.echoes.clear()
        self.bs.stack.stack(line)
        self.step()
        return list(self.echoes)

    def idx(self, acid: str) -> int:
        i = self.bs.traf.id2idx(acid)
        if i < 0:
            raise MeasurementError(f"aircraft {acid} is gone from BlueSky")
        return i


def said(echoes: Sequence[str]) -> str:
    """What BlueSky echoed, as the tail of an error message."""
    text = " | ".join(" ".join(e.split()) for e in echoes if e.strip())
    return f"; BlueSky said: {text}" if text else "; BlueSky said nothing (detached mode drops command errors)"


# -- measurements --------------------------------------------------------------------------------


def slope_10_90(t: Sequence[float], v: Sequence[float]) -> float:
    """|dv/dt| [m/s^2] between the times ``v`` first passes 10 % and 90 % of its change from
    ``v[0]`` to ``v[-1]`` (linear interpolation between samples)."""
    t_, v_ = np.asarray(t, dtype=float), np.asarray(v, dtype=float)
    change = v_[-1] - v_[0]
    if len(v_) < 3 or change == 0:
        raise MeasurementError(f"no speed change to measure a slope on ({len(v_)} samples, change {change:g} m/s)")
    u = (v_ - v_[0]) / change  # 0 -> 1 whichever way the speed goes
    if np.any(np.diff(u) < -1e-9):
        raise MeasurementError("the speed did not change monotonically during the step")
    times = []
    for level in (0.1, 0.9):
        k = int(np.argmax(u >= level))
        t0, t1, u0, u1 = t_[k - 1], t_[k], u[k - 1], u[k]
        times.append(t0 + (level - u0) / (u1 - u0) * (t1 - t0))
    return float(0.8 * abs(change) / (times[1] - times[0]))


def _settle(sim: Session, acid: str, cfg: MeasureConfig, what: str) -> tuple[list[float], list[float]]:
    """Step until the speed has not changed for ``settle_time``; the (time, TAS) samples."""
    traf = sim.bs.traf
    i = sim.idx(acid)
    ts, vs = [float(sim.bs.sim.simt)], [float(traf.tas[i])]
    still, need = 0, math.ceil(cfg.settle_time / cfg.dt - 1e-9)
    start = ts[0]
    while still < need:
        sim.step()
        i = sim.idx(acid)  # the arrays are new after every step
        ts.append(float(sim.bs.sim.simt))
        vs.append(float(traf.tas[i]))
        still = still + 1 if float(traf.ax[i]) == 0.0 else 0
        if ts[-1] - start > cfg.timeout:
            raise MeasurementError(f"{acid}: the speed did not settle within {cfg.timeout:g} s after {what}")
    keep = len(ts) - need + 1  # up to the first sample at the settled speed
    return ts[:keep], vs[:keep]


def _speed(sim: Session, acid: str, kt: float, cfg: MeasureConfig, samples: tuple[list, list] | None = None):
    """``SPD acid kt``, checked to have taken effect, then flown until settled. The settled TAS [m/s]
    and the TAS BlueSky would fly for the command unclamped [m/s]."""
    from bluesky.tools.aero import vcas2tas

    traf = sim.bs.traf
    i = sim.idx(acid)
    t0, v0 = float(sim.bs.sim.simt), float(traf.tas[i])
    said = sim.command(f"SPD {acid} {kt:.6f}")
    i = sim.idx(acid)
    if abs(float(traf.selspd[i]) - kt * KT) > 1e-6:
        raise MeasurementError(
            f"SPD {acid} {kt:.6f} did not take: selected speed {float(traf.selspd[i]) / KT:.3f} kt" + said(said)
        )
    ts, vs = _settle(sim, acid, cfg, f"SPD {kt:g} kt")
    if samples is not None:
        samples[0][:] = [t0, *ts]
        samples[1][:] = [v0, *vs]
    wanted = float(vcas2tas(kt * KT, float(traf.alt[sim.idx(acid)])))
    return vs[-1], wanted


def measure_type(actype: str, config: MeasureConfig | None = None, allow_replaced: bool = False) -> dict[str, Any]:
    """Fly ``actype`` in BlueSky (started on first use) and return its entry of
    ``vehicle_types.json``: ``performance_model``, ``kind``, ``v_min``, ``v_max`` [m/s TAS],
    ``v_min_clamped``, ``v_max_clamped``, ``step`` [m/s], ``accel``, ``decel`` [m/s^2], ``span`` [m]
    or None, ``span_source``, ``notes``, and ``flown_as`` (the type BlueSky actually flew)."""
    cfg = config or MeasureConfig()
    actype = check_type_name(actype)
    sim = Session.get()
    bs = sim.bs
    traf = bs.traf
    dt_said = sim.command(f"DT {cfg.dt!r}")  # takes effect once the simulation runs (it has traffic)
    sim.count += 1
    acid = f"UAM{sim.count}"
    said = sim.command(f"CRE {acid} {actype} 52.0 4.0 90 {cfg.altitude_ft:.3f} 100")
    i = traf.id2idx(acid)
    if i < 0:
        raise MeasurementError(f"CRE {acid} {actype}: BlueSky created no aircraft" + said(said))
    try:
        typed = str(traf.type[i]).upper()
        flown = str(traf.perf.actype[i]).upper()
        if typed != actype:
            raise MeasurementError(f"CRE {acid} {actype}: BlueSky made a {typed}" + said(said))
        notes = []
        if flown != actype:
            msg = f"BlueSky flies {actype} as a {flown} (traf.type still says {typed}; traf.perf.actype = {flown})"
            if not allow_replaced:
                raise MeasurementError(msg + ": its performance model does not know the type")
            notes.append(msg + "; every value below is the " + flown + "'s")
        alt = float(traf.alt[i])
        if abs(alt - cfg.altitude_ft * FT) > 0.01:
            raise MeasurementError(f"{actype}: created at {alt / FT:.1f} ft, not {cfg.altitude_ft:g} ft")

        v_max, want_max = _speed(sim, acid, cfg.fast_kt, cfg)
        axmax_at_max = float(traf.perf.axmax[sim.idx(acid)])
        if abs(float(bs.sim.simdt) - cfg.dt) > 1e-12:
            raise MeasurementError(f"DT {cfg.dt!r} did not take: the simulation steps {bs.sim.simdt} s" + said(dt_said))
        v_min, want_min = _speed(sim, acid, cfg.slow_kt, cfg)
        axmax_at_min = float(traf.perf.axmax[sim.idx(acid)])
        clamped_min, clamped_max = abs(v_min - want_min) > 1e-3, abs(v_max - want_max) > 1e-3
        step = min(cfg.step, (v_max - v_min) / 4)
        mid = 0.5 * (v_min + v_max)
        tas_to_kt = _tas_to_kt(sim, acid)
        _speed(sim, acid, tas_to_kt(mid), cfg)
        up: tuple[list, list] = ([], [])
        _speed(sim, acid, tas_to_kt(mid + step), cfg, up)
        accel = slope_10_90(*up)
        _speed(sim, acid, tas_to_kt(mid), cfg)
        down: tuple[list, list] = ([], [])
        _speed(sim, acid, tas_to_kt(mid - step), cfg, down)
        decel = slope_10_90(*down)
        i = sim.idx(acid)
        if abs(float(traf.alt[i]) - cfg.altitude_ft * FT) > 1.0:
            raise MeasurementError(f"{actype}: left {cfg.altitude_ft:g} ft (now {float(traf.alt[i]) / FT:.1f} ft)")
        kind = "rotor" if flown in _rotor_data() else "fixed-wing"
        perf_vmin, perf_vmax = float(traf.perf.vmin[i]), float(traf.perf.vmax[i])
    finally:
        sim.command(f"DEL {acid}")
    if sim.bs.traf.id2idx(acid) >= 0:
        raise MeasurementError(f"DEL {acid} did not take")

    envelope = "CAS" if kind == "fixed-wing" else "TAS"
    how = {True: "clamped", False: "flown as commanded"}
    notes.append(
        f"SPD {cfg.slow_kt:g} kt settled at {v_min:.2f} m/s TAS ({how[clamped_min]}), "
        f"SPD {cfg.fast_kt:g} kt at {v_max:.2f} m/s ({how[clamped_max]}); "
        f"the model's limits for it: vmin {perf_vmin:g}, vmax {perf_vmax:g} m/s {envelope}"
    )
    if not clamped_min:
        notes.append("v_min is the slowest command tried, not a limit (the model lets it fly slower)")
    notes.append(
        f"accel and decel are from {0.5 * (v_min + v_max):.1f} m/s; the model's acceleration limit (perf.axmax) "
        f"is {axmax_at_min:.2f} m/s^2 at v_min and {axmax_at_max:.2f} m/s^2 at v_max"
    )
    if step < cfg.step:
        notes.append(f"the envelope is narrow: accel and decel from a {step:.2f} m/s step")
    span, span_source, span_note = span_of(flown)
    if span is None:
        notes.append("no span in BlueSky's data for this type: span is null")
    if span_note:
        notes.append(span_note)
    return {
        "performance_model": f"{sim.perf_model} (openap {metadata.version('openap')})"
        if sim.perf_model.lower() == "openap"
        else sim.perf_model,
        "kind": kind,
        "flown_as": flown,
        "v_min": round(v_min, 4),
        "v_max": round(v_max, 4),
        "v_min_clamped": bool(clamped_min),
        "v_max_clamped": bool(clamped_max),
        "step": round(step, 4),
        "accel": round(accel, 4),
        "decel": round(decel, 4),
        "span": span,
        "span_source": span_source,
        "notes": "; ".join(notes),
    }


def _tas_to_kt(sim: Session, acid: str) -> Callable[[float], float]:
    from bluesky.tools.aero import vtas2cas

    alt = float(sim.bs.traf.alt[sim.idx(acid)])
    return lambda tas: float(vtas2cas(tas, alt)) / KT


def measure_types(
    types: Iterable[str] = DEFAULT_TYPES,
    config: MeasureConfig | None = None,
    command: str = "",
    allow_replaced: bool = False,
    progress: Callable[[str, str, float], None] | None = None,
) -> dict[str, Any]:
    """The ``vehicle_types.json`` document of ``types``, flown one after another.

    ``progress(type, "start" | "done", seconds)`` is called around each type (seconds: since the
    start, which includes starting BlueSky, 10-30 s)."""
    cfg = config or MeasureConfig()
    version = bluesky_version()
    started = time.perf_counter()
    out: dict[str, Any] = {}
    for t in types:
        if progress:
            progress(t, "start", time.perf_counter() - started)
        out[check_type_name(t)] = measure_type(t, cfg, allow_replaced=allow_replaced)
        if progress:
            progress(t, "done", time.perf_counter() - started)
    return {
        "source": f"BlueSky {version}, measured by {SCRIPT} at {cfg.altitude_ft:g} ft, DT {cfg.dt:g} s",
        "bluesky_version": version,
        "altitude_ft": int(cfg.altitude_ft) if float(cfg.altitude_ft).is_integer() else cfg.altitude_ft,
        "dt": cfg.dt,
        "measured": datetime.now(timezone.utc).date().isoformat(),
        "command": command,
        "config": asdict(cfg),
        "types": out,
    }


# -- output --------------------------------------------------------------------------------------


def markdown_table(doc: dict[str, Any]) -> str:
    """The measured types as a Markdown table."""
    rows = [
        "| type | kind | model | v_min [m/s] | v_max [m/s] | accel [m/s^2] | decel [m/s^2] | span [m] |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for name, e in doc["types"].items():
        v_min = f"{e['v_min']:.1f}" + ("" if e["v_min_clamped"] else " (commanded)")
        v_max = f"{e['v_max']:.1f}" + ("" if e["v_max_clamped"] else " (commanded)")
        span = "n/a" if e["span"] is None else f"{e['span']:g}"
        model = e["performance_model"].split(" ")[0]
        rows.append(
            f"| {name} | {e['kind']} | {model} | {v_min} | {v_max} | {e['accel']:.2f} | {e['decel']:.2f} | {span} |"
        )
    return "\n".join(rows)


def write_json(doc: dict[str, Any], path: str | Path) -> Path:
    """Write ``doc`` to ``path`` (its folder created), through a temporary file so a failed write
    leaves the old file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    tmp.replace(path)
    return path
