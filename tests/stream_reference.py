"""A plain-Python reference of the stream's queue (uam.stream's documented rules), for tests/test_stream.py.

It flies one stream scenario with no commands (every aircraft keeps its entry speed) through
``slots`` recycled slots, one step at a time, written from the rules of the ``uam.stream``
docstring and not from the kernels: move and leave (a leaving aircraft frees its slot this
step), then admit (the due aircraft, earliest scheduled first, take the lowest free slots; an
aircraft waits while no slot is free, or while its route's last entry is less than ``floor``
seconds ago, and no later aircraft of its route passes it), then count the pairs that came
within ``inner`` this step (one encounter until the pair separates beyond ``inner``).
"""

from __future__ import annotations

import math

import numpy as np


def fly_reference(sc, sector, slots: int, floor: float, horizon: float) -> dict:
    """Per aircraft ``slot``, ``entered``, ``exited`` (NaN if not), per step the slot owners and
    the counters ``due``, ``in``, ``out``, ``waiting``; ``encounters`` (pairs of aircraft with the
    time each encounter began)."""
    L, L2, dt, inner = sector.route_length, sector.crossing_distance, sector.dt, sector.inner_boundary
    m = sc.n_aircraft
    sched = list(sc.arrival_times)
    route = list(sc.routes)
    speed = list(sc.entry_speeds)
    ux = np.cos(np.deg2rad(route)).tolist()
    uy = np.sin(np.deg2rad(route)).tolist()
    entered = [math.nan] * m
    exited = [math.nan] * m
    slot_of = [-1] * m
    progress = [0.0] * m
    owner = [-1] * slots
    last_entry: dict[float, float] = {}
    close_before: set[tuple[int, int]] = set()
    encounters: list[tuple[int, int, float]] = []
    owners, due_c, in_c, out_c, wait_c = [], [], [], [], []
    n_out = 0

    def admit(t):
        held = set()
        for k in range(m):
            if sched[k] > t + 1e-9:
                break
            if slot_of[k] >= 0:
                continue
            free = [i for i in range(slots) if owner[i] < 0]
            if not free:
                break
            r = route[k]
            if r in held or t - last_entry.get(r, -math.inf) < floor - 1e-9:
                held.add(r)
                continue
            i = free[0]
            owner[i], slot_of[k], entered[k], progress[k] = k, i, t, 0.0
            last_entry[r] = t

    def separation(t):
        nonlocal close_before
        pos = {}
        for k in owner:
            if k >= 0:
                before = L - progress[k]
                pos[k] = (before * ux[k], before * uy[k]) if before > 0 else (-before, 0.0)
        now = set()
        ks = sorted(pos)
        for a in range(len(ks)):
            for b in range(a + 1, len(ks)):
                p, q = ks[a], ks[b]
                if math.hypot(pos[p][0] - pos[q][0], pos[p][1] - pos[q][1]) <= inner:
                    now.add((p, q))
                    if (p, q) not in close_before:
                        encounters.append((p, q, t))
        close_before = now

    def record(t):
        due = sum(s <= t + 1e-9 for s in sched)
        n_in = sum(e == e for e in entered)
        owners.append(list(owner))
        due_c.append(due)
        in_c.append(n_in)
        out_c.append(n_out)
        wait_c.append(due - n_in)

    t, steps = 0.0, 0
    admit(t)
    separation(t)
    record(t)
    while t < horizon - 1e-9:
        steps += 1
        t += dt
        for i in range(slots):
            k = owner[i]
            if k >= 0:
                progress[k] += speed[k] * dt
                if progress[k] >= L2:
                    exited[k] = t
                    owner[i] = -1
                    n_out += 1
        admit(t)
        separation(t)
        record(t)
    return {
        "slot": np.array(slot_of),
        "entered": np.array(entered),
        "exited": np.array(exited),
        "owners": np.array(owners),
        "due": np.array(due_c),
        "in": np.array(in_c),
        "out": np.array(out_c),
        "waiting": np.array(wait_c),
        "encounters": encounters,
        "steps": steps,
    }
