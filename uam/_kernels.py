"""Compiled loops over the batch (numba, the optional ``fast`` extra).

Each kernel does, row by row and aircraft by aircraft, exactly the arithmetic
of the numpy code in :mod:`uam.core` (same operations, same order, sums left
to right), so both give bit-identical states, observations and rewards
(``tests/test_batch.py`` flies both). Without numba, or with the environment
variable ``UAM_NUMBA=0``, :data:`AVAILABLE` is False and :mod:`uam.core` uses
numpy alone.
"""

from __future__ import annotations

import math
import os

import numpy as np

__all__ = ["AVAILABLE", "step", "observe", "reward", "load", "start"]

WAITING, ACTIVE, LEFT, COLLIDED = 0, 1, 2, 3

try:
    if os.environ.get("UAM_NUMBA", "1") == "0":
        raise ImportError("UAM_NUMBA=0")
    import numba

    AVAILABLE = True
    _jit = numba.njit(cache=True, nogil=True)
except ImportError:
    AVAILABLE = False

    def _jit(f):
        return f


# field indices of BatchSim's packed arrays (uam.core keeps the names)
F_ANGLE_NORM, F_UX, F_UY, F_ARRIVAL, F_ENTRY_SPEED, F_START = 0, 1, 2, 3, 4, 5
F_PROGRESS, F_SPEED, F_ENTERED, F_EXITED, F_X, F_Y, F_BEFORE, F_CLEARED = 6, 7, 8, 9, 10, 11, 12, 13
# each aircraft's vehicle type: envelope [m/s], speed change a step [m/s] (inf: instant), separation radius [m]
F_VMIN, F_VMAX, F_DV, F_SEP = 14, 15, 16, 17
N_FLOATS = 18
B_BLOCKED, B_ACTIVE, B_ON_ENTRY, B_ARRIVED, B_LEFT, B_COLLIDED = 0, 1, 2, 3, 4, 5
R_TERMINATED, R_SUCCESS, R_COLLISION = 0, 1, 2
I_STEPS, I_N_ARRIVED, I_N_ACTIVE, I_N_PAIRS = 0, 1, 2, 3
# the fly-by turn (SectorParams.turn_bank): turn floats (3, B, N): heading (unit vector) and the
# distance before the merge at which the turn starts; and (B, N) bool: steering for the exit point
T_HX, T_HY, T_DIST = 0, 1, 2
# BatchSim._prm: v_step, v_min, v_max, dt, L, L2, inner_boundary, dv; g tan(bank) (0: no turn model), substeps
P_GTAN, P_SUBSTEPS = 8, 9


@_jit
def _live_row(b, bo, pair_i, pair_j, pair_live, ri):
    n_pairs = 0
    for p in range(pair_i.size):
        v = bo[B_ACTIVE, b, pair_i[p]] and bo[B_ACTIVE, b, pair_j[p]]
        pair_live[b, p] = v
        n_pairs += v
    n_act = 0
    for i in range(bo.shape[2]):
        n_act += bo[B_ACTIVE, b, i]
    ri[I_N_PAIRS, b] = n_pairs
    ri[I_N_ACTIVE, b] = n_act


@_jit
def _arrive_row(b, t, f, bo, status, next_arrival, arrival_pad, ri):
    """Aircraft of row ``b`` whose arrival time has come appear at time ``t``; True if any."""
    n = status.shape[1]
    for i in range(n):
        bo[B_ARRIVED, b, i] = False
    if next_arrival[b] > t + 1e-9:
        return False
    tt = t + 1e-9
    for i in range(n):
        if status[b, i] == WAITING and f[F_ARRIVAL, b, i] <= tt:
            status[b, i] = ACTIVE
            bo[B_ACTIVE, b, i] = True
            bo[B_ARRIVED, b, i] = True
            f[F_PROGRESS, b, i] = f[F_START, b, i]
            f[F_SPEED, b, i] = f[F_ENTRY_SPEED, b, i]
            f[F_CLEARED, b, i] = f[F_ENTRY_SPEED, b, i]
            f[F_ENTERED, b, i] = t
            ri[I_N_ARRIVED, b] += 1
    next_arrival[b] = arrival_pad[b, ri[I_N_ARRIVED, b]]
    return True


@_jit
def _positions_row(b, f, bo, L):
    for i in range(bo.shape[2]):
        before = L - f[F_PROGRESS, b, i]
        f[F_BEFORE, b, i] = before
        entry = before > 0.0
        bo[B_ON_ENTRY, b, i] = entry
        if entry:
            f[F_X, b, i] = before * f[F_UX, b, i]
            f[F_Y, b, i] = before * f[F_UY, b, i]
        else:
            f[F_X, b, i] = -before
            f[F_Y, b, i] = 0.0


@_jit
def _pairs_row(b, f, bo, status, pair_i, pair_j, pair_d, pair_live):
    """Pair distances of row ``b``; marks aircraft in loss of separation (within the mean of the
    pair's separation radii); True if any. A distance is computed for the pairs of aircraft that
    have both appeared and of which one flew this step (in the sector, or leaving it now); the
    others keep theirs, which is still their distance (neither moved), or which is not read
    (an aircraft waiting to arrive). ``uam.core.BatchSim._separation`` does the same."""
    for i in range(bo.shape[2]):
        bo[B_COLLIDED, b, i] = False
    hit = False
    for p in range(pair_i.size):
        a, c = pair_i[p], pair_j[p]
        if status[b, a] == WAITING or status[b, c] == WAITING:
            continue
        if not (bo[B_ACTIVE, b, a] or bo[B_ACTIVE, b, c] or bo[B_LEFT, b, a] or bo[B_LEFT, b, c]):
            continue
        d = np.hypot(f[F_X, b, a] - f[F_X, b, c], f[F_Y, b, a] - f[F_Y, b, c])  # libm's, as numpy's
        pair_d[b, p] = d
        if d <= 0.5 * (f[F_SEP, b, a] + f[F_SEP, b, c]) and pair_live[b, p]:
            bo[B_COLLIDED, b, a] = True
            bo[B_COLLIDED, b, c] = True
            hit = True
    return hit


@_jit
def _command_row(b, f, bo, n_commands, deltas, v_step):
    """Row ``b``'s commands: counted; the cleared speed changes by ``d v_step`` within the
    aircraft's envelope unless it is not in the sector or ignores commands; for an instant
    vehicle (the paper) the speed is the cleared speed at once."""
    for i in range(deltas.shape[1]):
        d = deltas[b, i]
        if d != 0:
            n_commands[b, i] += 1
            if bo[B_ACTIVE, b, i] and not bo[B_BLOCKED, b, i]:
                v = min(max(f[F_CLEARED, b, i] + d * v_step, f[F_VMIN, b, i]), f[F_VMAX, b, i])
                f[F_CLEARED, b, i] = v
                if f[F_DV, b, i] == math.inf:
                    f[F_SPEED, b, i] = v


@_jit
def _move(b, i, f, dt):
    """Aircraft ``i`` of row ``b`` flies one step: at its speed (its ``F_DV`` infinite: the
    paper's instant change), or with its speed moving toward the cleared speed by at most
    ``dv = F_DV`` (constant acceleration ``dv / dt``), over the mean of the step's start and
    end speeds (exact for constant acceleration)."""
    dv = f[F_DV, b, i]
    if dv == math.inf:
        f[F_PROGRESS, b, i] += f[F_SPEED, b, i] * dt
        return
    v0 = f[F_SPEED, b, i]
    v1 = v0 + min(max(f[F_CLEARED, b, i] - v0, -dv), dv)
    f[F_SPEED, b, i] = v1
    f[F_PROGRESS, b, i] += 0.5 * (v0 + v1) * dt


@_jit
def _fly(b, i, f, tf, tb, prm):
    """Aircraft ``i`` of row ``b`` flies one step with fly-by turns (``SectorParams.turn_bank``),
    in ``prm[P_SUBSTEPS]`` substeps of ``h``. Each substep, as BlueSky's autopilot and kinematics
    do: it passes the merge waypoint (and steers for the exit point from then on) once within its
    turn distance of the merge or past it; its speed moves toward the cleared speed by at most
    ``F_DV h / dt``; its heading turns toward the point it steers for (none once past the exit
    point: it flies on) by at most ``g tan(bank) h /
    v`` (v the substep's end speed), or takes that direction if it is nearer; it then flies the
    substep's mean speed times ``h`` along the heading. Its progress is its position projected
    onto the routes (on the entry route while its distance along the entry direction exceeds
    its distance along the exit route). Lengths are ``sqrt(x * x + y * y)``, not ``hypot``:
    Python's ``math.hypot`` is not the C library's, and the source must give the same bits
    compiled and run as Python."""
    dt, L, L2, gtan = prm[3], prm[4], prm[5], prm[P_GTAN]
    n_sub = int(prm[P_SUBSTEPS])
    h = dt / n_sub
    dv = f[F_DV, b, i]
    dvh = dv if dv == math.inf else dv / n_sub
    ux, uy = f[F_UX, b, i], f[F_UY, b, i]
    x, y = f[F_X, b, i], f[F_Y, b, i]
    hx, hy = tf[T_HX, b, i], tf[T_HY, b, i]
    c = f[F_CLEARED, b, i]
    v = f[F_SPEED, b, i]
    ex = L2 - L
    turned = tb[b, i]
    for _ in range(n_sub):
        if not turned and (math.sqrt(x * x + y * y) < tf[T_DIST, b, i] or x * ux + y * uy <= 0.0):
            turned = True
        tx = ex - x if turned else -x
        ty = -y
        dn = math.sqrt(tx * tx + ty * ty)
        if dn > 0.0 and not (turned and tx <= 0.0):
            tx /= dn
            ty /= dn
        else:  # at or past the exit point (the last waypoint): on along its heading
            tx, ty = hx, hy
        v0 = v
        if dvh != math.inf:
            v = v0 + min(max(c - v0, -dvh), dvh)
        turn = math.atan2(hx * ty - hy * tx, hx * tx + hy * ty)
        most = gtan * h / v
        if abs(turn) <= most:
            hx, hy = tx, ty
        else:
            a = most if turn > 0.0 else -most
            ca, sa = math.cos(a), math.sin(a)
            hx, hy = hx * ca - hy * sa, hx * sa + hy * ca
        d = 0.5 * (v0 + v) * h
        x += d * hx
        y += d * hy
    f[F_SPEED, b, i] = v
    f[F_X, b, i], f[F_Y, b, i] = x, y
    tf[T_HX, b, i], tf[T_HY, b, i] = hx, hy
    tb[b, i] = turned
    along = x * ux + y * uy
    f[F_PROGRESS, b, i] = L - along if along > x else L + x


@_jit
def _turn_positions_row(b, f, bo, status, tf, tb, prm):
    """With fly-by turns: every aircraft's signed distance to the merge from its progress; the
    aircraft that arrived this step placed on their path, heading along it, their turn distance
    ``r tan(dpsi / 2)`` sized at their speed now (``r = v^2 / (g tan(bank))``, dpsi the turn onto
    the exit route; BlueSky sizes a turn when its waypoint becomes active); aircraft still
    waiting at their entry point. The others are where :func:`_fly` left them."""
    L, gtan = prm[4], prm[P_GTAN]
    for i in range(bo.shape[2]):
        before = L - f[F_PROGRESS, b, i]
        f[F_BEFORE, b, i] = before
        entry = before > 0.0
        bo[B_ON_ENTRY, b, i] = entry
        if not (bo[B_ARRIVED, b, i] or status[b, i] == WAITING):
            continue
        ux, uy = f[F_UX, b, i], f[F_UY, b, i]
        if entry:
            f[F_X, b, i] = before * ux
            f[F_Y, b, i] = before * uy
        else:
            f[F_X, b, i] = -before
            f[F_Y, b, i] = 0.0
        if not bo[B_ARRIVED, b, i]:
            continue
        if entry:
            tf[T_HX, b, i], tf[T_HY, b, i] = -ux, -uy
            v = f[F_SPEED, b, i]
            tf[T_DIST, b, i] = v * v / gtan * abs(uy) / (1.0 - ux)
            tb[b, i] = False
        else:
            tf[T_HX, b, i], tf[T_HY, b, i] = 1.0, 0.0
            tf[T_DIST, b, i] = 0.0
            tb[b, i] = True


@_jit
def step(f, bo, status, n_commands, deltas, has_deltas, go, time, next_arrival, arrival_pad, ri, rb,
         pair_i, pair_j, pair_d, pair_live, prm, tf, tb):  # fmt: skip
    """One step of every row with ``go[b]`` (see ``BatchSim.step``); with fly-by turns
    (``prm[P_GTAN] > 0``) the aircraft fly :func:`_fly` and ``tf``/``tb`` hold their turns."""
    v_step, dt, L, L2 = prm[0], prm[3], prm[4], prm[5]
    turns = prm[P_GTAN] > 0.0
    nb, n = status.shape
    for b in range(nb):
        if not go[b]:
            for i in range(n):
                bo[B_ARRIVED, b, i] = False
                bo[B_LEFT, b, i] = False
                bo[B_COLLIDED, b, i] = False
            continue
        if has_deltas:
            _command_row(b, f, bo, n_commands, deltas, v_step)
        time[b] += dt
        ri[I_STEPS, b] += 1
        t = time[b]
        changed = False
        for i in range(n):
            bo[B_LEFT, b, i] = False
            if bo[B_ACTIVE, b, i]:
                if turns:
                    _fly(b, i, f, tf, tb, prm)
                else:
                    _move(b, i, f, dt)
                if f[F_PROGRESS, b, i] >= L2:
                    status[b, i] = LEFT
                    bo[B_ACTIVE, b, i] = False
                    bo[B_LEFT, b, i] = True
                    f[F_EXITED, b, i] = t
                    changed = True
        changed |= _arrive_row(b, t, f, bo, status, next_arrival, arrival_pad, ri)
        if turns:
            _turn_positions_row(b, f, bo, status, tf, tb, prm)
        else:
            _positions_row(b, f, bo, L)
        if changed:
            _live_row(b, bo, pair_i, pair_j, pair_live, ri)
        hit = _pairs_row(b, f, bo, status, pair_i, pair_j, pair_d, pair_live)
        if hit:
            for i in range(n):
                if bo[B_COLLIDED, b, i]:
                    status[b, i] = COLLIDED
                    bo[B_ACTIVE, b, i] = False
            rb[R_TERMINATED, b] = True
            rb[R_COLLISION, b] = True
            _live_row(b, bo, pair_i, pair_j, pair_live, ri)
        elif changed and ri[I_N_ARRIVED, b] == n and ri[I_N_ACTIVE, b] == 0:
            rb[R_TERMINATED, b] = True
            rb[R_SUCCESS, b] = True


@_jit
def observe(f, bo, out, c):
    """The paper's observation (Eq. 20) into ``out`` (B, 3N) float32."""
    a1, a2, a3 = c[0], c[1], c[2]
    nb, n = bo.shape[1], bo.shape[2]
    for b in range(nb):
        for i in range(n):
            act = np.float32(bo[B_ACTIVE, b, i])
            o0 = f[F_ANGLE_NORM, b, i] if bo[B_ON_ENTRY, b, i] else -1.0
            out[b, 3 * i] = np.float32(o0) * act
            out[b, 3 * i + 1] = np.float32(f[F_SPEED, b, i] * a1 - a2) * act
            out[b, 3 * i + 2] = np.float32(abs(f[F_BEFORE, b, i]) * a3 - 1.0) * act


@_jit
def reward(f, bo, rb, ri, pair_d, pair_live, commanded, out, c):
    """The paper's reward terms (Eq. 26) into ``out`` (B, 4)."""
    outer, beta_s, beta_v, beta_u, terminal = c[0], c[1], c[2], c[3], c[4]
    nb, n = bo.shape[1], bo.shape[2]
    for b in range(nb):
        if rb[R_TERMINATED, b]:
            out[b, 0] = terminal if rb[R_SUCCESS, b] else -terminal
            out[b, 1] = 0.0
            out[b, 2] = 0.0
            out[b, 3] = 0.0
            continue
        out[b, 0] = 0.0
        acc = 0.0
        for p in range(pair_d.shape[1]):
            if pair_live[b, p]:
                acc += max(outer - pair_d[b, p], 0.0)
        m = ri[I_N_PAIRS, b]
        out[b, 1] = beta_s * acc / m if m > 0 else 0.0
        acc = 0.0
        for i in range(n):
            if bo[B_ACTIVE, b, i]:
                acc += f[F_SPEED, b, i]
        m = ri[I_N_ACTIVE, b]
        out[b, 2] = beta_v * acc / m if m > 0 else 0.0
        out[b, 3] = beta_u if commanded[b] else 0.0


@_jit
def fold(actions, deltas, slot, delta, valid, inactive, bo, f):
    """The centralizer's folding (``uam.centralized.fold_actions`` and ``command_outcome``)."""
    nb, n = deltas.shape
    for b in range(nb):
        for i in range(n):
            deltas[b, i] = 0
        a = actions[b]
        if a > 0:
            i = (a - 1) >> 1
            d = ((a - 1) & 1) * 2 - 1
            slot[b] = i
            delta[b] = d
            deltas[b, i] = d
            act = bo[B_ACTIVE, b, i]
            v = f[F_CLEARED, b, i]
            valid[b] = act and (v > f[F_VMIN, b, i] if d < 0 else v < f[F_VMAX, b, i])
            inactive[b] = not act
        else:
            slot[b] = -1
            delta[b] = 0
            valid[b] = True
            inactive[b] = False


@_jit
def load(rows, angle, ux, uy, arrival, speeds, blocked, start_progress, f, bo, status, n_commands, route_angle, time,
         next_arrival, arrival_pad, ri, rb):  # fmt: skip
    """``BatchSim._load_rows``'s assignments for rows ``rows`` (each input ``(len(rows), N)``): the
    episodes' fields, then the rows cleared to t = 0 with nobody in the sector (``_clear``)."""
    n = status.shape[1]
    for k in range(rows.size):
        b = rows[k]
        for i in range(n):
            route_angle[b, i] = angle[k, i]
            f[F_ANGLE_NORM, b, i] = angle[k, i] / 180.0 - 1.0
            f[F_UX, b, i] = ux[k, i]
            f[F_UY, b, i] = uy[k, i]
            f[F_ARRIVAL, b, i] = arrival[k, i]
            arrival_pad[b, i] = arrival[k, i]
            f[F_ENTRY_SPEED, b, i] = speeds[k, i]
            bo[B_BLOCKED, b, i] = blocked[k, i]
            f[F_START, b, i] = start_progress[k, i]
            status[b, i] = WAITING
            bo[B_ACTIVE, b, i] = False
            f[F_PROGRESS, b, i] = 0.0
            f[F_SPEED, b, i] = 0.0
            f[F_CLEARED, b, i] = 0.0
            f[F_ENTERED, b, i] = math.nan
            f[F_EXITED, b, i] = math.nan
            n_commands[b, i] = 0
            bo[B_LEFT, b, i] = False
            bo[B_ARRIVED, b, i] = False
            bo[B_COLLIDED, b, i] = False
        time[b] = 0.0
        ri[I_STEPS, b] = 0
        ri[I_N_ARRIVED, b] = 0
        rb[R_TERMINATED, b] = False
        rb[R_SUCCESS, b] = False
        rb[R_COLLISION, b] = False
        next_arrival[b] = arrival_pad[b, 0]


@_jit
def start(rows, f, bo, status, time, next_arrival, arrival_pad, ri, pair_i, pair_j, pair_d, pair_live, prm, tf, tb):
    """After ``BatchSim.load`` reset rows ``rows``: arrivals at t = 0, positions, pairs and
    losses of separation (marked in ``collided``), as ``load``'s numpy phases do."""
    L = prm[4]
    for b in rows:
        _arrive_row(b, time[b], f, bo, status, next_arrival, arrival_pad, ri)
        if prm[P_GTAN] > 0.0:
            _turn_positions_row(b, f, bo, status, tf, tb, prm)
        else:
            _positions_row(b, f, bo, L)
        _live_row(b, bo, pair_i, pair_j, pair_live, ri)
        _pairs_row(b, f, bo, status, pair_i, pair_j, pair_d, pair_live)


# -- the stream (uam.stream.StreamSim): slots recycled, arrivals queued -----------------

# stream queue arrays: floats (14, B, M), ints (4, B, M), counters (10, B)
Q_TIME, Q_ANORM, Q_UX, Q_UY, Q_SPEED, Q_ENTERED, Q_EXITED, Q_ANGLE, Q_EXIT_SPEED, Q_EXIT_PROGRESS = range(10)
Q_VMIN, Q_VMAX, Q_DV, Q_SEP = 10, 11, 12, 13  # its vehicle type (F_VMIN ... F_SEP)
N_QFLOATS = 14
Q_ROUTE, Q_SLOT, Q_COMMANDS, Q_LOS = 0, 1, 2, 3
C_COUNT, C_FIRST, C_DUE, C_IN, C_OUT, C_LOS, C_NEW_LOS, C_OCC, C_FULL, C_WAIT = range(10)


@_jit
def _place(b, i, k, t, f, bo, status, n_commands, route_angle, qf, qi, qb, owner, qc, last_entry, los_prev,
           pair_i, pair_j):  # fmt: skip
    """Aircraft ``k`` of row ``b``'s stream takes slot ``i`` at its entry point at time ``t``."""
    status[b, i] = ACTIVE
    bo[B_ACTIVE, b, i] = True
    bo[B_ARRIVED, b, i] = True
    bo[B_BLOCKED, b, i] = qb[b, k]
    f[F_ANGLE_NORM, b, i] = qf[Q_ANORM, b, k]
    f[F_UX, b, i] = qf[Q_UX, b, k]
    f[F_UY, b, i] = qf[Q_UY, b, k]
    f[F_ARRIVAL, b, i] = qf[Q_TIME, b, k]
    f[F_ENTRY_SPEED, b, i] = qf[Q_SPEED, b, k]
    f[F_START, b, i] = 0.0
    f[F_PROGRESS, b, i] = 0.0
    f[F_SPEED, b, i] = qf[Q_SPEED, b, k]
    f[F_CLEARED, b, i] = qf[Q_SPEED, b, k]
    f[F_VMIN, b, i] = qf[Q_VMIN, b, k]
    f[F_VMAX, b, i] = qf[Q_VMAX, b, k]
    f[F_DV, b, i] = qf[Q_DV, b, k]
    f[F_SEP, b, i] = qf[Q_SEP, b, k]
    f[F_ENTERED, b, i] = t
    f[F_EXITED, b, i] = np.nan
    route_angle[b, i] = qf[Q_ANGLE, b, k]
    n_commands[b, i] = 0
    owner[b, i] = k
    qi[Q_SLOT, b, k] = i
    qf[Q_ENTERED, b, k] = t
    last_entry[b, qi[Q_ROUTE, b, k]] = t
    qc[C_IN, b] += 1
    for p in range(pair_i.size):  # a new pair of aircraft: not in an encounter yet
        if pair_i[p] == i or pair_j[p] == i:
            los_prev[b, p] = False


@_jit
def _admit_row(b, t, floor, f, bo, status, n_commands, route_angle, qf, qi, qb, owner, qc, last_entry, los_prev,
               pair_i, pair_j, route_held):  # fmt: skip
    """Due aircraft of row ``b`` take the lowest free slots, earliest scheduled first, each no
    sooner than ``floor`` s after the last entry on its route (and never before an earlier
    aircraft of its route); True if any entered."""
    n = status.shape[1]
    cnt = qc[C_COUNT, b]
    due = qc[C_DUE, b]
    while due < cnt and qf[Q_TIME, b, due] <= t + 1e-9:
        due += 1
    qc[C_DUE, b] = due
    k = qc[C_FIRST, b]
    if k >= due:
        return False
    for g in range(route_held.size):
        route_held[g] = False
    placed = False
    i = 0
    while k < due:
        if qi[Q_SLOT, b, k] < 0:
            while i < n and status[b, i] == ACTIVE:
                i += 1
            if i == n:
                break  # every slot is taken: the rest wait
            r = qi[Q_ROUTE, b, k]
            if not route_held[r] and t - last_entry[b, r] >= floor - 1e-9:
                _place(b, i, k, t, f, bo, status, n_commands, route_angle, qf, qi, qb, owner, qc, last_entry,
                       los_prev, pair_i, pair_j)  # fmt: skip
                placed = True
            else:
                route_held[r] = True  # later aircraft of this route queue behind it
        k += 1
    first = qc[C_FIRST, b]
    while first < due and qi[Q_SLOT, b, first] >= 0:
        first += 1
    qc[C_FIRST, b] = first
    return placed


@_jit
def _stream_pairs_row(b, f, bo, pair_i, pair_j, pair_d, pair_live, owner, qi, qc, los_prev):
    """Pair distances of row ``b``; marks aircraft in loss of separation now (as
    :func:`_pairs_row`); counts the pairs that came that close this step (an encounter is
    counted once, when it starts)."""
    for i in range(bo.shape[2]):
        bo[B_COLLIDED, b, i] = False
    new = 0
    for p in range(pair_i.size):
        a, c = pair_i[p], pair_j[p]
        d = np.hypot(f[F_X, b, a] - f[F_X, b, c], f[F_Y, b, a] - f[F_Y, b, c])  # libm's, as numpy's
        pair_d[b, p] = d
        close = d <= 0.5 * (f[F_SEP, b, a] + f[F_SEP, b, c]) and pair_live[b, p]
        if close:
            bo[B_COLLIDED, b, a] = True
            bo[B_COLLIDED, b, c] = True
            if not los_prev[b, p]:
                new += 1
                qi[Q_LOS, b, owner[b, a]] += 1
                qi[Q_LOS, b, owner[b, c]] += 1
        los_prev[b, p] = close
    qc[C_LOS, b] += new
    qc[C_NEW_LOS, b] = new
    return new


@_jit
def stream_start(rows, f, bo, status, n_commands, route_angle, time, ri, pair_i, pair_j, pair_d, pair_live, prm,
                 sprm, qf, qi, qb, owner, qc, last_entry, los_prev, route_held):  # fmt: skip
    """After ``StreamSim.load``: the aircraft due at t = 0 enter; positions, pairs, encounters."""
    L, floor = prm[4], sprm[0]
    for b in rows:
        _admit_row(b, time[b], floor, f, bo, status, n_commands, route_angle, qf, qi, qb, owner, qc, last_entry,
                   los_prev, pair_i, pair_j, route_held)  # fmt: skip
        _positions_row(b, f, bo, L)
        _live_row(b, bo, pair_i, pair_j, pair_live, ri)
        _stream_pairs_row(b, f, bo, pair_i, pair_j, pair_d, pair_live, owner, qi, qc, los_prev)


@_jit
def stream_step(f, bo, status, n_commands, deltas, has_deltas, go, time, ri, rb, truncated, pair_i, pair_j, pair_d,
                pair_live, prm, sprm, route_angle, qf, qi, qb, owner, qc, last_entry, los_prev,
                route_held):  # fmt: skip
    """One step of every stream row with ``go[b]`` (see ``StreamSim.step``)."""
    v_step, dt, L, L2 = prm[0], prm[3], prm[4], prm[5]
    floor, end_on_loss, horizon = sprm[0], sprm[1] > 0.5, sprm[2]
    nb, n = status.shape
    for b in range(nb):
        for i in range(n):
            bo[B_ARRIVED, b, i] = False
            bo[B_LEFT, b, i] = False
        if not go[b]:
            for i in range(n):
                bo[B_COLLIDED, b, i] = False
            qc[C_NEW_LOS, b] = 0
            continue
        if has_deltas:
            _command_row(b, f, bo, n_commands, deltas, v_step)
        time[b] += dt
        ri[I_STEPS, b] += 1
        t = time[b]
        changed = False
        for i in range(n):
            if bo[B_ACTIVE, b, i]:
                _move(b, i, f, dt)
                if f[F_PROGRESS, b, i] >= L2:
                    status[b, i] = LEFT
                    bo[B_ACTIVE, b, i] = False
                    bo[B_LEFT, b, i] = True
                    f[F_EXITED, b, i] = t
                    k = owner[b, i]
                    qf[Q_EXITED, b, k] = t
                    qf[Q_EXIT_SPEED, b, k] = f[F_SPEED, b, i]  # its state as it left (the slot is reused)
                    qf[Q_EXIT_PROGRESS, b, k] = f[F_PROGRESS, b, i]
                    qi[Q_COMMANDS, b, k] = n_commands[b, i]
                    owner[b, i] = -1
                    qc[C_OUT, b] += 1
                    changed = True
        changed |= _admit_row(b, t, floor, f, bo, status, n_commands, route_angle, qf, qi, qb, owner, qc,
                              last_entry, los_prev, pair_i, pair_j, route_held)  # fmt: skip
        _positions_row(b, f, bo, L)
        if changed:
            _live_row(b, bo, pair_i, pair_j, pair_live, ri)
        new = _stream_pairs_row(b, f, bo, pair_i, pair_j, pair_d, pair_live, owner, qi, qc, los_prev)
        if new > 0 and end_on_loss:
            rb[R_TERMINATED, b] = True
            rb[R_COLLISION, b] = True
        m = ri[I_N_ACTIVE, b]
        qc[C_OCC, b] += m
        qc[C_FULL, b] += m == n
        qc[C_WAIT, b] += qc[C_DUE, b] - qc[C_IN, b]
        if t >= horizon - 1e-9:
            truncated[b] = True
