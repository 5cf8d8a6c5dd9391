"""Capacity: every controller in continuous operations, against demand (``uam-capacity``).

For each controller, sector geometry, slot count S and demand, the controller flies
``hours`` one-hour streams (:func:`uam.stream.sample_streams`: stream k of a point is
drawn from ``[seed, k]``, so every controller, and every demand, flies the same sector
geometries; ``"training"`` draws one per hour as the training distribution does,
``"figure2"`` is the paper's Figure 2 sector). :func:`uam.metrics.stream_metrics` pools
each point's hours: losses of separation per aircraft flight hour (95 % exact Poisson
interval) and per sector hour, throughput against demand, mean and 95th-percentile
delay, commands per aircraft, slot occupancy.

A controller's **capacity** at (geometry, S) is the highest demand D of the sweep such
that at D and at every lower demand of the sweep its ``hours`` hours had no loss of
separation and a mean delay under ``max_delay`` (default 10 s). Delays are paired with
a reference controller (default FCFS) per hour (the same aircraft): mean difference
with a 95 % t-interval over the hours.

A fixed-size policy (an MLP or the slot-numbered attention of ``robust``) flies only as
many slots as it was trained for; the size-free ``SlotPolicy`` and the rules fly any S;
the decentralized policies fly the stream's aircraft as agents (S bounds how many are in
the sector).
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from uam.metrics import stream_metrics
from uam.params import SectorParams, StreamParams, TrafficParams, check
from uam.stream import sample_streams
from uam.vehicles import with_vehicles
from uam_baselines.controllers.learned import controller_slots
from uam_baselines.controllers.registry import CONTROLLERS, STREAM, make_controller
from uam_baselines.evaluation.runner import init_worker, run_pool
from uam_baselines.evaluation.stream_centralized import fly_streams
from uam_baselines.evaluation.stream_decentralized import fly_streams_decentralized
from uam_baselines.report.compare import display_name
from uam_baselines.report.plots import color, pyplot

__all__ = [
    "DEMANDS",
    "QUICK_DEMANDS",
    "GEOMETRIES",
    "DEFAULT_CONTROLLERS",
    "CapacityPoint",
    "capacity_sweep",
    "capacity_of",
    "run_point",
    "replot",
]

DEMANDS = (60, 150, 300, 450, 600, 750, 900, 1050, 1200, 1350, 1500, 1650, 1800)
"""The default demand sweep [aircraft per hour] (13 points)."""
QUICK_DEMANDS = (60, 300, 600, 900, 1200, 1800)
GEOMETRIES = {"training": TrafficParams(), "figure2": TrafficParams(entry_angles=(165.0, 195.0))}
"""Sector geometries: drawn per hour as in training (2-3 routes), or the Figure 2 sector."""
DEFAULT_CONTROLLERS = [name for name, entry in CONTROLLERS.items() if entry.rule != "Lookahead"]
"""Every controller of the registry but the look-aheads: the rules, the shipped centralized and
decentralized policies (a look-ahead costs minutes of a core per stream hour: name it)."""
METRICS = (
    "losses",
    "los_per_flight_hour",
    "los_ci_low",
    "los_ci_high",
    "los_per_sector_hour",
    "arrivals_per_hour",
    "throughput_per_hour",
    "mean_delay",
    "p95_delay",
    "mean_entry_wait",
    "mean_crossing_time",
    "commands_per_aircraft",
    "slot_occupancy",
    "all_slots_full",
    "mean_waiting",
    "flight_hours",
    "aircraft",
)


@dataclass(frozen=True)
class CapacityPoint:
    """One point of the sweep: ``hours`` streams of one controller."""

    controller: str
    geometry: str
    slots: int
    demand: float
    seed: int
    hours: int
    horizon: float = 3600.0
    accel: float | None = None
    """``SectorParams.accel`` [m/s^2] of the sector flown (None: the paper's instant change)."""
    vehicles: str | None = None
    """A vehicle-type preset drawn over the geometry's traffic (:func:`uam.vehicles.with_vehicles`)."""


_CACHE: dict[tuple, object] = {}


def stream_controller(name: str, accel: float | None = None):
    """The controller ``name`` (registry name or policy path) made for the stream
    (:func:`uam_baselines.controllers.registry.make_controller`) and for a sector of ``accel``,
    loaded once per process."""
    ctl = _CACHE.get((name, accel))
    if ctl is None:
        ctl = _CACHE[name, accel] = make_controller(name, env=STREAM, sector=SectorParams(accel=accel))
    return ctl


def flies(controller, slots: int) -> bool:
    """Can ``controller`` fly a stream of ``slots`` slots (a fixed-size policy: only its own N)?"""
    if getattr(controller, "kind", "centralized") == "decentralized":
        return True
    need = controller_slots(controller)
    return need is None or need == slots


def run_point(point: CapacityPoint) -> list[dict]:
    """The records of one point: one per stream (``uam.stream.stream_records`` and ``return``)."""
    ctl = stream_controller(point.controller, point.accel)
    stream = StreamParams(demand=point.demand, slots=point.slots, horizon=point.horizon)
    sector = SectorParams(accel=point.accel)
    traffic = with_vehicles(GEOMETRIES[point.geometry], point.vehicles, sector)
    scen = sample_streams(point.seed, point.hours, stream, traffic, sector)
    if getattr(ctl, "kind", "centralized") == "decentralized":
        recs = fly_streams_decentralized(ctl, scen, stream, traffic, sector)
    else:
        recs = fly_streams(ctl, scen, stream, traffic, sector, batch=len(scen))
    for k, r in enumerate(recs):
        r.update(controller=point.controller, geometry=point.geometry, slots=point.slots, demand=point.demand, hour=k)
    return recs


def run_point_task(d: dict) -> list[dict]:
    """:func:`run_point` of a point given as a dict (a task of a process pool)."""
    return run_point(CapacityPoint(**d))


def capacity_of(rows: Sequence[dict], max_delay: float) -> float | None:
    """The capacity of one (controller, geometry, S) from its rows sorted by demand (module
    docstring); None if even the lowest demand fails."""
    cap = None
    for r in sorted(rows, key=lambda r: r["demand"]):
        if r["losses"] == 0 and r["mean_delay"] < max_delay:
            cap = r["demand"]
        else:
            break
    return cap


def _mean_delay(rec: dict, sector: SectorParams) -> float:
    """One stream's mean delay (:func:`uam.metrics.stream_metrics`' ``mean_delay``) alone."""
    out = np.isfinite(rec["exited"])
    if not out.any():
        return math.nan
    d = rec["exited"][out] - rec["scheduled"][out] - sector.crossing_distance / rec["entry_speed"][out]
    return float(d.mean())


def _paired_delay(a: list[dict], b: list[dict], sector: SectorParams) -> dict:
    """Per-hour mean delay of ``a`` minus ``b`` (the same streams): mean and 95 % t-interval."""
    da = np.array([_mean_delay(r, sector) for r in sorted(a, key=lambda r: r["hour"])])
    db = np.array([_mean_delay(r, sector) for r in sorted(b, key=lambda r: r["hour"])])
    diff = da - db
    diff = diff[np.isfinite(diff)]
    n = diff.size
    if n == 0:
        return {"delay_diff": math.nan, "delay_diff_low": math.nan, "delay_diff_high": math.nan, "hours": 0}
    m = float(diff.mean())
    if n < 2:
        return {"delay_diff": m, "delay_diff_low": math.nan, "delay_diff_high": math.nan, "hours": n}
    from scipy import stats

    h = float(stats.t.ppf(0.975, n - 1) * diff.std(ddof=1) / math.sqrt(n))
    return {"delay_diff": m, "delay_diff_low": m - h, "delay_diff_high": m + h, "hours": n}


def plan_points(
    controllers: Sequence[str],
    demands: Sequence[float],
    geometries: Sequence[str],
    slots: Sequence[int],
    hours: int,
    seed: int,
    horizon: float,
    accel: float | None = None,
    vehicles: str | None = None,
) -> tuple[list[dict], list[tuple[str, int]]]:
    """The sweep's points (each a :class:`CapacityPoint` as a dict, the tasks of the pool) and the
    ``(controller, S)`` not flown (a fixed-size policy flies only its own slot count)."""
    skipped: list[tuple[str, int]] = []
    tasks: list[dict] = []
    for c in controllers:
        ctl = stream_controller(c, accel)
        for s in slots:
            if not flies(ctl, s):
                skipped.append((c, s))
                continue
            for g in geometries:
                for d in demands:
                    tasks.append(asdict(CapacityPoint(c, g, int(s), float(d), seed, hours, horizon, accel, vehicles)))
    return tasks, skipped


def _key(point: dict) -> tuple:
    return point["controller"], point["geometry"], point["slots"], point["demand"]


def fly_points(tasks: list[dict], done: dict[tuple, list[dict]], workers: int, progress: bool, hours: int) -> None:
    """Fly every point of ``tasks`` (here, or over ``workers`` processes) into ``done``
    (``(controller, geometry, S, demand)`` -> records); on Ctrl-C ``done`` holds the points flown."""
    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(tasks) * hours, desc="capacity", unit="sim h")

    def collect(i: int, recs: list[dict]) -> None:
        done[_key(tasks[i])] = recs
        if bar is not None:
            bar.update(len(recs))

    try:
        if workers == 1 or len(tasks) <= 1:
            init_worker()
            for i, t in enumerate(tasks):
                collect(i, run_point_task(t))
        else:
            run_pool(tasks, collect, workers, fn=run_point_task)
    finally:
        if bar is not None:
            bar.close()


def point_rows(tasks: list[dict], done: dict[tuple, list[dict]], sector: SectorParams) -> list[dict]:
    """One row of :data:`METRICS` per point flown (:func:`uam.metrics.stream_metrics` of its hours)."""
    points = []
    for t in tasks:
        key = _key(t)
        if key in done:
            m = stream_metrics(done[key], sector)
            points.append(
                {
                    "controller": key[0],
                    "geometry": key[1],
                    "slots": key[2],
                    "demand": key[3],
                    "hours": len(done[key]),
                    **{k: m[k] for k in METRICS},
                }
            )
    return points


def capacity_rows(points, controllers, slots, geometries, max_delay: float) -> list[dict]:
    """Each (controller, geometry, S)'s capacity (:func:`capacity_of`) and mean delay there."""
    caps = []
    for c in controllers:
        for s in slots:
            for g in geometries:
                rows = [p for p in points if p["controller"] == c and p["slots"] == s and p["geometry"] == g]
                if rows:
                    cap = capacity_of(rows, max_delay)
                    at = next((p for p in rows if p["demand"] == cap), None)
                    caps.append(
                        {
                            "controller": c,
                            "geometry": g,
                            "slots": s,
                            "capacity": cap,
                            "mean_delay_at_capacity": at["mean_delay"] if at else math.nan,
                        }
                    )
    return caps


def paired_rows(done: dict[tuple, list[dict]], controllers, reference: str, sector: SectorParams) -> list[dict]:
    """Every point's delay paired with the reference controller's on the same hours (none without it)."""
    paired = []
    if reference not in controllers:
        return paired
    for c in controllers:
        if c == reference:
            continue
        for key, recs in done.items():
            if key[0] != c:
                continue
            ref = done.get((reference, *key[1:]))
            if ref:
                paired.append(
                    {
                        "controller": c,
                        "reference": reference,
                        "geometry": key[1],
                        "slots": key[2],
                        "demand": key[3],
                        **_paired_delay(recs, ref, sector),
                    }
                )
    return paired


def capacity_sweep(
    controllers: Sequence[str],
    out_dir: str | Path,
    demands: Sequence[float] = DEMANDS,
    geometries: Sequence[str] = tuple(GEOMETRIES),
    slots: Sequence[int] = (10, 20),
    hours: int = 10,
    seed: int = 2023,
    horizon: float = 3600.0,
    max_delay: float = 10.0,
    reference: str = "fcfs",
    workers: int = 1,
    progress: bool = True,
    labels: dict[str, str] | None = None,
    accel: float | None = None,
    vehicles: str | None = None,
) -> dict:
    """Fly the sweep (every stream in a sector of ``SectorParams.accel = accel``, with the vehicle
    types of preset ``vehicles`` where given), write
    ``out_dir``/points.csv, capacity.csv, capacity.md, capacity.json and capacity.png, and return
    ``{"points", "capacity", "paired", "markdown"}``. Interrupted (Ctrl-C), it writes the points
    done so far to points.csv and re-raises."""
    for g in geometries:
        check(g in GEOMETRIES, "geometry", f"one of {sorted(GEOMETRIES)}", g)
    check(len(demands) > 0 and all(d > 0 for d in demands), "demands", "positive demands [aircraft per hour]", demands)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sector = SectorParams(accel=accel)
    tasks, skipped = plan_points(controllers, demands, geometries, slots, hours, seed, horizon, accel, vehicles)
    done: dict[tuple, list[dict]] = {}
    interrupted = True
    try:
        fly_points(tasks, done, workers, progress, hours)
        interrupted = False
    finally:
        points = point_rows(tasks, done, sector)
        _write_csv(out / "points.csv", points, ["controller", "geometry", "slots", "demand", "hours", *METRICS])
        if interrupted:
            print(f"\ninterrupted: {len(points)} of {len(tasks)} points written to {out / 'points.csv'}")
    caps = capacity_rows(points, controllers, slots, geometries, max_delay)
    paired = paired_rows(done, controllers, reference, sector)
    _write_csv(out / "capacity.csv", caps, ["controller", "geometry", "slots", "capacity", "mean_delay_at_capacity"])
    if paired:
        _write_csv(out / "paired.csv", paired, list(paired[0]))
    name = _namer(labels)
    md = _markdown(points, caps, paired, controllers, geometries, slots, demands, hours, seed, max_delay, skipped, name)
    (out / "capacity.md").write_text(md)
    meta = dict(
        controllers=list(controllers),
        demands=list(demands),
        geometries=list(geometries),
        slots=list(slots),
        hours=hours,
        seed=seed,
        horizon=horizon,
        max_delay=max_delay,
        reference=reference,
    )
    (out / "capacity.json").write_text(json.dumps({**meta, "capacity": caps, "skipped": skipped}, indent=2))
    plot_capacity(points, out / "capacity.png", controllers, geometries, slots, name)
    return {"points": points, "capacity": caps, "paired": paired, "markdown": md}


def _namer(labels: dict[str, str] | None):

    return lambda c: (labels or {}).get(c) or display_name(c)


def _fmt_cap(v) -> str:
    return "< lowest" if v is None else f"{v:g}"


def _markdown(points, caps, paired, controllers, geometries, slots, demands, hours, seed, max_delay, skipped, name):
    lines = [
        "# Capacity",
        "",
        f"{hours} one-hour streams per point (seed {seed}; stream k of every point from [seed, k], the same "
        f"for every controller and demand); demands {', '.join(f'{d:g}' for d in demands)} aircraft per hour. "
        f"Capacity: the highest demand at which, and below which, a controller's {hours} hours had no loss "
        f"of separation and a mean delay under {max_delay:g} s. Delay: exit time minus scheduled arrival "
        "(entry wait included) minus the crossing at the entry speed (72 s at 50 m/s); negative when aircraft "
        "fly faster than their entry speed.",
        "",
        "| controller | " + " | ".join(f"{g}, S = {s}" for s in slots for g in geometries) + " |",
        "|---|" + "---|" * (len(slots) * len(geometries)),
    ]
    for c in controllers:
        cells = []
        for s in slots:
            for g in geometries:
                hit = [x for x in caps if x["controller"] == c and x["slots"] == s and x["geometry"] == g]
                cells.append(
                    f"{_fmt_cap(hit[0]['capacity'])} ({hit[0]['mean_delay_at_capacity']:.1f} s)"
                    if hit and hit[0]["capacity"] is not None
                    else (_fmt_cap(None) if hit else "–")
                )
        lines.append(f"| {name(c)} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Capacity in aircraft per hour (mean delay there). –: not flown (a fixed-size policy flies only "
        "the slot count it was trained for).",
    ]
    for s in slots:
        for g in geometries:
            lines += [
                "",
                f"## {g}, S = {s}: losses of separation per flight hour / mean delay [s] / throughput per hour",
                "",
            ]
            lines.append("| controller | " + " | ".join(f"{d:g}/h" for d in demands) + " |")
            lines.append("|---|" + "---|" * len(demands))
            for c in controllers:
                cells = []
                for d in demands:
                    p = next(
                        (
                            p
                            for p in points
                            if p["controller"] == c and p["slots"] == s and p["geometry"] == g and p["demand"] == d
                        ),
                        None,
                    )
                    cells.append(
                        "–"
                        if p is None
                        else f"{p['los_per_flight_hour']:.3g} / {p['mean_delay']:.1f} / {p['throughput_per_hour']:.0f}"
                    )
                if any(x != "–" for x in cells):
                    lines.append(f"| {name(c)} | " + " | ".join(cells) + " |")
    if paired:
        lines += ["", "## Paired delay against the reference (per-hour mean delay difference, 95 % t-interval)", ""]
        lines.append("| controller | geometry | S | demand | delay difference [s] |")
        lines.append("|---|---|---|---|---|")
        for p in paired:
            cap = next(
                (
                    x["capacity"]
                    for x in caps
                    if x["controller"] == p["controller"]
                    and x["slots"] == p["slots"]
                    and x["geometry"] == p["geometry"]
                ),
                None,
            )
            if cap is not None and p["demand"] == cap:
                lines.append(
                    f"| {name(p['controller'])} | {p['geometry']} | {p['slots']} | {p['demand']:g} | "
                    f"{p['delay_diff']:+.2f} [{p['delay_diff_low']:+.2f}, {p['delay_diff_high']:+.2f}] |"
                )
        lines.append("")
        lines.append(f"Rows at each controller's own capacity; every point is in paired.csv against {p['reference']}.")
    if skipped:
        lines += ["", "Not flown: " + ", ".join(f"{name(c)} at S = {s}" for c, s in skipped) + "."]
    return "\n".join(lines) + "\n"


def plot_capacity(points, path: Path, controllers, geometries, slots, name) -> None:
    """Losses of separation per flight hour (bars: the 95 % exact interval) and mean delay against
    demand, one column per (geometry, S); one legend for every controller."""

    plt = pyplot()
    cols = [(g, s) for s in slots for g in geometries]
    fig, axes = plt.subplots(2, len(cols), figsize=(4.2 * len(cols), 7.6), squeeze=False, sharex=True)
    handles = {}
    for j, (g, s) in enumerate(cols):
        for i, c in enumerate(controllers):
            rows = sorted(
                (p for p in points if p["controller"] == c and p["geometry"] == g and p["slots"] == s),
                key=lambda p: p["demand"],
            )
            if not rows:
                continue
            d = np.array([p["demand"] for p in rows])
            los = np.array([p["los_per_flight_hour"] for p in rows])
            err = np.array(
                [
                    [p["los_per_flight_hour"] - p["los_ci_low"] for p in rows],
                    [p["los_ci_high"] - p["los_per_flight_hour"] for p in rows],
                ]
            )
            col = color(c, i)
            (h,) = axes[0, j].plot(d, los, "o-", color=col, ms=3, lw=1.2)
            axes[0, j].errorbar(d, los, yerr=err, fmt="none", ecolor=col, elinewidth=0.6, alpha=0.5)
            axes[1, j].plot(d, [p["mean_delay"] for p in rows], "o-", color=col, ms=3, lw=1.2)
            handles.setdefault(c, h)
        axes[0, j].set_title(f"{g} sector, S = {s} slots")
        axes[0, j].set_yscale("symlog", linthresh=0.1)
        axes[1, j].set_yscale("symlog", linthresh=10)
        axes[1, j].axhline(10.0, color="k", lw=0.6, ls=":")
        axes[1, j].set_xlabel("demand [aircraft / h]")
    axes[0, 0].set_ylabel("losses of separation per flight hour")
    axes[1, 0].set_ylabel("mean delay [s] (dotted: 10 s)")
    fig.legend(
        list(handles.values()),
        [name(c) for c in handles],
        loc="lower center",
        ncol=min(6, len(handles)),
        fontsize=8,
        frameon=False,
    )
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def replot(out_dir: str | Path, controllers: Sequence[str] | None = None, labels: dict | None = None) -> Path:
    """Redraw ``out_dir``/capacity.png from its points.csv (only ``controllers``, if given)."""
    out = Path(out_dir)
    with open(out / "points.csv") as f:
        pts = [
            {k: (v if k in ("controller", "geometry") else float(v)) for k, v in r.items()} for r in csv.DictReader(f)
        ]
    for p in pts:
        p["slots"] = int(p["slots"])
    have = list(dict.fromkeys(p["controller"] for p in pts))
    ctls = [c for c in (controllers or have) if c in have]
    geos = list(dict.fromkeys(p["geometry"] for p in pts))
    slots = sorted({p["slots"] for p in pts})
    plot_capacity([p for p in pts if p["controller"] in ctls], out / "capacity.png", ctls, geos, slots, _namer(labels))
    return out / "capacity.png"


def _write_csv(path: Path, rows: list[dict], cols: list[str]) -> None:
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
