"""Vehicle types for a mixed airspace, and presets whose every number has a source.

A :class:`~uam.params.VehicleType` is a speed envelope, an acceleration and a span;
``TrafficParams(vehicles=..., vehicle_shares=...)`` draws one per aircraft. Two aircraft
are separated by the mean of their separation radii, each radius the sector's
``inner_boundary`` scaled by ``span / 9 m`` (the paper sets its 75 m for the 9 m Joby S2
and calls the boundary "directly proportional to the wingspan"; :data:`uam.params.REFERENCE_SPAN`).

Presets (:func:`vehicle_preset`):

* ``"paper"``: the paper's one vehicle (30-90 m/s, 9 m, the sector's acceleration) as a
  type: the same traffic as no types at all (a check of the machinery).
* ``"bluesky"``: a third each of the paper's eVTOL, BlueSky's EC35 helicopter and its C550
  business jet, with the envelopes, accelerations and spans measured in BlueSky by
  ``uam-measure-vehicles`` (``uam/data/vehicle_types.json``: the file says how, when and
  with which version). What the preset changes, and why:

  - envelopes are cut to the sector's 30-90 m/s (the observation is scaled to it): the
    EC35 hovers, so its low end is the sector's 30 m/s; the C550's high end is 90 m/s;
  - one acceleration per type: the smaller of the measured acceleration and deceleration
    (the core has one limit for both);
  - the C550 cannot fly the paper's 50 m/s entry speed (its BlueSky minimum is above it):
    it enters at the sector grid speed nearest the middle of its envelope;
  - BlueSky's rotorcraft data has no rotor diameter: the EC35's span is the H135's (EC135)
    published main rotor diameter, 10.2 m (Airbus Helicopters, H135 technical data), cited,
    not measured;
  - the equal shares are a choice, not a measurement;
  - same-route entries are metered: ``min_inter_arrival`` is raised to :func:`entry_gap`,
    the least gap from which a faster follower (the C550 enters at 80 m/s and cannot fly
    below 65) can still be kept clear of a slower leader, both at their limits. Without it
    some episodes hold a loss of separation no controller can avoid.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from functools import lru_cache
from importlib import resources

from uam.params import REFERENCE_SPAN, SectorParams, TrafficParams, VehicleType, check

__all__ = ["VEHICLE_PRESETS", "vehicle_preset", "with_vehicles", "measured_types", "entry_gap", "PAPER_VEHICLE"]

CITED_SPANS = {
    "EC35": (10.2, "the H135 (EC135) main rotor diameter, 10.2 m: Airbus Helicopters, H135 technical data (cited)"),
}
"""Spans [m] of types whose BlueSky data has none, with their citation."""

PAPER_VEHICLE = VehicleType(
    "eVTOL",
    v_min=SectorParams.v_min,
    v_max=SectorParams.v_max,
    span=REFERENCE_SPAN,
    accel=None,
    source="Santana 2023, section 3.1.2: the 30-90 m/s envelope and the 75 m inner boundary of a 9 m "
    "Joby S2; its acceleration is the sector's (SectorParams.accel)",
)
"""The paper's vehicle as a type: the sector's envelope and acceleration, the 9 m span."""

VEHICLE_PRESETS = ("paper", "bluesky")
"""The names :func:`vehicle_preset` knows."""

DATA = "data/vehicle_types.json"


@lru_cache(maxsize=1)
def measured_types() -> dict:
    """The BlueSky measurements shipped with the package (``uam/data/vehicle_types.json``,
    written by ``uam-measure-vehicles``)."""
    with resources.files("uam").joinpath(DATA).open() as f:
        return json.load(f)


def _grid_speed_near(sector: SectorParams, v: float, lo: float, hi: float) -> float:
    inside = [g for g in sector.speeds if lo <= g <= hi]
    check(bool(inside), "vehicle envelope", f"one that holds a grid speed of {sector.speeds}", (lo, hi))
    return min(inside, key=lambda g: (abs(g - v), g))


def _bluesky_type(name: str, key: str, sector: SectorParams) -> VehicleType:
    data = measured_types()
    m = data["types"][key]
    lo, hi = max(float(m["v_min"]), sector.v_min), min(float(m["v_max"]), sector.v_max)
    accel = min(float(m["accel"]), float(m["decel"]))
    span, span_source = m.get("span"), m.get("span_source", "")
    if span is None and key in CITED_SPANS:
        span, span_source = CITED_SPANS[key]
    check(span is not None, f"{DATA} types.{key}.span", "a measured or cited span [m]", span)
    v0 = TrafficParams.entry_speed
    entry = None if lo <= v0 <= hi else _grid_speed_near(sector, 0.5 * (lo + hi), lo, hi)
    cut = []
    if lo > float(m["v_min"]):
        cut.append(f"low end {float(m['v_min']):.1f} -> {lo:g} m/s (the sector's)")
    if hi < float(m["v_max"]):
        cut.append(f"high end {float(m['v_max']):.1f} -> {hi:g} m/s (the sector's)")
    src = (
        f"{data['source']} ({data.get('measured', '')}): {key} envelope {float(m['v_min']):.2f}-"
        f"{float(m['v_max']):.2f} m/s TAS, accel {float(m['accel']):.3f} / decel {float(m['decel']):.3f} m/s^2 "
        f"(the smaller taken), span {float(span):g} m ({span_source})"
        + (f"; envelope cut: {', '.join(cut)}" if cut else "")
        + (f"; enters at {entry:g} m/s (the grid speed nearest its envelope's middle)" if entry is not None else "")
    )
    return VehicleType(name, lo, hi, span=float(span), accel=accel, entry_speed=entry, source=src)


def vehicle_preset(name: str, sector: SectorParams | None = None) -> tuple[tuple[VehicleType, ...], tuple[float, ...]]:
    """The vehicle types and their shares of preset ``name`` (:data:`VEHICLE_PRESETS`, module doc)
    for ``sector`` (default the paper's; the envelopes are cut to its)."""
    check(name in VEHICLE_PRESETS, "vehicles", f"one of {list(VEHICLE_PRESETS)}", name)
    sector = sector or SectorParams()
    if name == "paper":
        return (replace(PAPER_VEHICLE, v_min=sector.v_min, v_max=sector.v_max),), (1.0,)
    types = (
        replace(PAPER_VEHICLE, v_min=sector.v_min, v_max=sector.v_max),
        _bluesky_type("EC35", "EC35", sector),
        _bluesky_type("C550", "C550", sector),
    )
    return types, (1 / 3, 1 / 3, 1 - 2 / 3)


def entry_gap(types, traffic: TrafficParams, sector: SectorParams, dt: float = 0.05) -> float:
    """The least same-route entry gap [s] for which every ordered pair of ``types`` can stay
    separated: the leader, at its entry speed since it entered, accelerates at its limit to
    its top speed; the follower enters at its own entry speed and slows at its limit to its
    low end; the gap must cover the pair's separation plus the distance the follower closes
    until it is no faster (integrated in steps of ``dt``). 0 when no follower is faster."""
    worst = 0.0
    for lead in types:
        for foll in types:
            v0 = v_l = lead.entry(traffic.entry_speed)
            v_f = foll.entry(traffic.entry_speed)
            a_l, a_f = lead.acceleration(sector), foll.acceleration(sector)
            if v_f <= v_l:
                continue
            closed, t = 0.0, 0.0
            while v_f > v_l and t < 1e4:
                nl = lead.v_max if a_l is None else min(v_l + a_l * dt, lead.v_max)
                nf = foll.v_min if a_f is None else max(v_f - a_f * dt, foll.v_min)
                closed += 0.5 * ((v_f - v_l) + (nf - nl)) * dt
                v_l, v_f, t = nl, nf, t + dt
                if a_l is None and a_f is None:
                    break
            need = 0.5 * (lead.separation(sector) + foll.separation(sector)) + max(closed, 0.0)
            worst = max(worst, need / v0)
    return worst


def with_vehicles(traffic: TrafficParams, name: str | None, sector: SectorParams | None = None) -> TrafficParams:
    """``traffic`` with the types of preset ``name`` (``None``: unchanged, the paper), its
    ``min_inter_arrival`` raised to :func:`entry_gap` in whole seconds where that is longer
    (same-route entries metered so that every episode can be flown without a loss)."""
    if name is None:
        return traffic
    sector = sector or SectorParams()
    types, shares = vehicle_preset(name, sector)
    out = replace(traffic, vehicles=types, vehicle_shares=shares)
    gap = float(math.ceil(entry_gap(types, out, sector) - 1e-9))
    return replace(out, min_inter_arrival=max(traffic.min_inter_arrival, gap))
