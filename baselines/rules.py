"""Rule-based controllers acting through the paper's centralized action space.

Each reads the same observation the PPO agent gets (decoded with
:func:`uam.centralized.decode_observation`) and issues at most one command per
second (``Discrete(2N + 1)``). ``act`` decides a whole batch of observations
``(B, 3N)`` at once with numpy over the batch axis (only the N slots are looped
over where a rule is sequential); ``act_one`` is the same decision for one.

* :class:`NoAction`: never commands (the paper's baseline, ~38 % success, 72 s).
* :class:`FCFS`: first-come-first-served merge scheduler. Aircraft get
  merge-point slots in arrival order, ``headway`` seconds apart and no earlier
  than they can reach the merge at ``v_max``; each gets the grid speed that
  reaches its slot; past the merge everybody goes ``v_max`` unless closing on
  the aircraft ahead. Each step the most urgent change is commanded:
  slow-downs first (soonest at the merge first; ties to the earlier slot), then
  speed-ups in merge order.
* :class:`MVP`: speed-only Modified Voltage Potential (Hoekstra; BlueSky's
  ``MVP`` resolver with heading changes switched off). Straight-line
  state-based conflict detection with look-ahead ``t_lookahead`` and protected
  radius ``r_protect``; each conflict pushes the two velocities apart along the
  line of closest approach; only the component along each aircraft's track (a
  speed change) is kept. One command per step: the largest requested change
  that the envelope allows (:func:`uam.core.changes_speed`; equal changes in
  the order numpy's default ``argsort`` gives them over the active slots).
  Without conflicts aircraft recover towards ``v_max``, earliest arrival first,
  unless the speed-up would create a conflict within the look-ahead.
"""

from __future__ import annotations

import numpy as np

from uam.centralized import decode_observation
from uam.core import changes_speed
from uam.params import SectorParams, check

__all__ = ["NoAction", "FCFS", "MVP", "RULES"]


def _decode(obs: np.ndarray, sector: SectorParams) -> dict[str, np.ndarray]:
    """:func:`~uam.centralized.decode_observation` of every row of ``obs (B, 3N)``, as ``(B, N)`` arrays."""
    shape = (obs.shape[0], obs.shape[1] // 3)
    return {k: v.reshape(shape) for k, v in decode_observation(obs, sector).items()}


def _first_argmin(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row, ``np.argmin`` over the masked entries (first index of the minimum, NaN
    counting as the minimum), as an index into the full row. Rows without a masked
    entry give 0."""
    nan = mask & np.isnan(values)
    low = np.where(mask & ~nan, values, np.inf).min(axis=1, keepdims=True)
    hit = np.where(nan.any(axis=1, keepdims=True), nan, mask & (values == low))
    return hit.argmax(axis=1)


class _Rule:
    kind = "centralized"
    name = "rule"

    def __init__(self, sector: SectorParams | None = None):
        self.sector = sector or SectorParams()

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(B,)`` (int64) for observations ``(B, 3N)`` (or one ``(3N,)``); ``masks`` is unused."""
        obs = np.atleast_2d(np.asarray(obs))
        return self._act(_decode(obs, self.sector)).astype(np.int64)

    def act_one(self, obs: np.ndarray) -> int:
        """The action for one observation ``(3N,)``: :meth:`act` on a batch of one."""
        return int(self.act(np.reshape(obs, (1, -1)))[0])

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


class NoAction(_Rule):
    """The paper's baseline: no speed advisories."""

    name = "NoAction"

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        return np.zeros(st["active"].shape[0], dtype=np.int64)


class FCFS(_Rule):
    """First-come-first-served merge scheduler (see module docstring).

    Args:
        headway: time between consecutive merge slots [s].
        min_gap: along-track gap [m] below which a follower past the merge does
            not fly faster than its leader.
    """

    name = "FCFS"

    def __init__(self, sector: SectorParams | None = None, headway: float = 2.5, min_gap: float = 200.0):
        super().__init__(sector)
        check(headway > 0, "FCFS.headway", "> 0 s", headway)
        check(min_gap >= 0, "FCFS.min_gap", ">= 0 m", min_gap)
        self.headway = float(headway)
        self.min_gap = float(min_gap)
        self.grid = np.asarray(self.sector.speeds)

    def targets(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """Target speed ``(B, N)`` per slot of a decoded batch ``st`` (arrays ``(B, N)``).

        Slots are in arrival order = merge order, so the slot times are built
        slot by slot (vectorized over the batch), each after the previous
        active slot's. Inactive slots keep their (meaningless) speed.
        """
        s = self.sector
        active, on_exit, dist, speed, progress = (st[k] for k in ("active", "on_exit", "distance", "speed", "progress"))
        b, n = active.shape
        target = speed.copy()
        t_prev = np.full(b, -np.inf)  # merge time of the previous active slot
        has_prev = np.zeros(b, dtype=bool)
        prev_exit = np.zeros(b, dtype=bool)
        prev_progress = np.zeros(b)
        prev_speed = np.zeros(b)
        close_gap = self.min_gap + s.inner_boundary
        for i in range(n):
            act, ex, d, v = active[:, i], on_exit[:, i], dist[:, i], speed[:, i]
            # past the merge: v_max, unless closing on a leader also past it
            t_exit = -d / np.maximum(v, 1e-9)
            closing = has_prev & prev_exit & (prev_progress - progress[:, i] < close_gap)
            want = np.where(closing, np.minimum(s.v_max, prev_speed), s.v_max)
            # before it: the fastest grid speed that does not arrive before the slot
            t_entry = np.maximum(d / s.v_max, t_prev + self.headway)
            later = t_entry > 0
            need = np.where(later, d / np.where(later, t_entry, 1.0), s.v_max)
            ok = self.grid <= (need + 1e-9)[:, None]
            fastest = np.where(ok.any(axis=1), np.where(ok, self.grid, -np.inf).max(axis=1), s.v_min)
            target[:, i] = np.where(act, np.where(ex, want, fastest), v)
            t_prev = np.where(act, np.where(ex, t_exit, t_entry), t_prev)
            prev_exit = np.where(act, ex, prev_exit)
            prev_progress = np.where(act, progress[:, i], prev_progress)
            prev_speed = np.where(act, v, prev_speed)
            has_prev |= act
        return target

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        active, speed, on_exit = st["active"], st["speed"], st["on_exit"]
        target = self.targets(st)
        down = active & (target < speed - 1e-9)
        with np.errstate(divide="ignore", invalid="ignore"):
            tte = np.where(on_exit, -1.0, st["distance"] / speed)  # time to the merge; -1 past it
        i_down = _first_argmin(tte, down)
        up = active & (target > speed + 1e-9)
        i_up = up.argmax(axis=1)
        return np.where(down.any(axis=1), 2 * i_down + 1, np.where(up.any(axis=1), 2 * i_up + 2, 0))


class MVP(_Rule):
    """Speed-only Modified Voltage Potential resolver (see module docstring).

    Args:
        r_protect: protected-zone radius used for detection and resolution [m].
        t_lookahead: conflict-detection horizon [s].
    """

    name = "MVP"

    def __init__(self, sector: SectorParams | None = None, r_protect: float = 150.0, t_lookahead: float = 30.0):
        super().__init__(sector)
        check(r_protect > 0, "MVP.r_protect", "> 0 m", r_protect)
        check(t_lookahead > 0, "MVP.t_lookahead", "> 0 s", t_lookahead)
        self.r_protect = float(r_protect)
        self.t_lookahead = float(t_lookahead)

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        s = self.sector
        active, v, on_exit = st["active"], st["speed"], st["on_exit"]
        b, n = active.shape
        # track direction: towards the merge on an entry route, +x on the exit
        t = np.deg2rad(st["angle"])
        ux = np.where(on_exit, 1.0, -np.cos(t))
        uy = np.where(on_exit, 0.0, -np.sin(t))
        px, py = st["x"], st["y"]
        vx, vy = v * ux, v * uy
        dv = self._requested_changes(active, px, py, vx, vy, ux, uy)  # along track [m/s]
        conflicted = active & (np.abs(dv) > 1e-9)
        any_conflict = conflicted.any(axis=1)
        out = np.zeros(b, dtype=np.int64)
        # conflicts: the largest requested change that the envelope allows
        delta = np.where(dv > 0, 1, -1)
        allowed = conflicted & changes_speed(active, v, delta, s)
        rank = self._rank(dv, active, any_conflict)
        k = np.where(allowed, rank, n).argmin(axis=1)
        rows = np.flatnonzero(allowed.any(axis=1))
        out[rows] = 2 * k[rows] + np.where(delta[rows, k[rows]] > 0, 2, 1)
        # no conflict: recover towards v_max, earliest arrival first
        rows = np.flatnonzero(active.any(axis=1) & ~any_conflict)
        if rows.size:
            sub = (a[rows] for a in (active, px, py, vx, vy, ux, uy, v))
            recover = self._can_recover(*sub)
            k = recover.argmax(axis=1)
            out[rows] = np.where(recover.any(axis=1), 2 * k + 2, 0)
        return out

    def _requested_changes(self, active, px, py, vx, vy, ux, uy) -> np.ndarray:
        """Speed change ``(B, N)`` each aircraft's conflicts request along its track [m/s]."""
        b, n = active.shape
        ia, ib = np.triu_indices(n, 1)  # pairs a < b
        row, p = np.nonzero(active[:, ia] & active[:, ib])  # active pairs only
        a, c = ia[p], ib[p]
        rx, ry = px[row, c] - px[row, a], py[row, c] - py[row, a]
        wx, wy = vx[row, c] - vx[row, a], vy[row, c] - vy[row, a]
        w2 = wx * wx + wy * wy
        moving = w2 > 1e-9
        t_cpa = np.where(moving, -(rx * wx + ry * wy) / np.where(moving, w2, 1.0), 0.0)
        cx, cy = rx + wx * t_cpa, ry + wy * t_cpa  # b relative to a at CPA
        d_cpa = np.hypot(cx, cy)
        conflict = ~(t_cpa < 0) & ~(t_cpa > self.t_lookahead) & ~(d_cpa >= self.r_protect)
        row, a, c, rx, ry, cx, cy, t_cpa, d_cpa = (x[conflict] for x in (row, a, c, rx, ry, cx, cy, t_cpa, d_cpa))
        head_on = d_cpa < 1e-6  # head-on along the line: push apart along the relative position
        nx, ny = np.where(head_on, -rx, -cx), np.where(head_on, -ry, -cy)
        h = np.hypot(nx, ny)
        nrm = np.where(head_on, np.where(h == 0, 1.0, h), d_cpa)
        with np.errstate(divide="ignore", invalid="ignore"):
            nx, ny = nx / nrm, ny / nrm
        mag = (self.r_protect - d_cpa) / np.maximum(t_cpa, 1.0)
        # a moves along -CPA (away from b); b the opposite; keep the along-track part
        push = np.zeros((b, n, n))  # push[:, k, j]: change pair (k, j) requests of k
        push[row, a, c] = 0.5 * mag * (nx * ux[row, a] + ny * uy[row, a])
        push[row, c, a] = -(0.5 * mag * (nx * ux[row, c] + ny * uy[row, c]))
        dv = np.zeros((b, n))
        for j in range(n):  # summed partner by partner, in the pair order of the resolution
            dv = dv + push[:, :, j]
        return dv

    @staticmethod
    def _rank(dv: np.ndarray, active: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """Position ``(B, N)`` of each active slot when its row's active ``-|dv|`` are
        sorted by numpy's default (unstable) ``argsort``, as the per-observation
        code sorted them; only ``rows`` are ranked (the others get N).

        The tie order of that sort depends on the length of the array sorted, so
        each row's active slots are sorted on their own, rows with the same number
        of active slots together (``argsort`` along the last axis sorts each row
        exactly as it sorts a 1-D array).
        """
        b, n = active.shape
        rank = np.full((b, n), n)
        compact = np.argsort(~active, axis=1, kind="stable")  # active slots first, in slot order
        n_active = active.sum(axis=1)
        for m in np.unique(n_active[rows]):
            r = np.flatnonzero(rows & (n_active == m))
            slots = compact[r, :m]
            order = np.argsort(-np.abs(np.take_along_axis(dv[r], slots, axis=1)), axis=1)
            rank[r[:, None], np.take_along_axis(slots, order, axis=1)] = np.arange(m)
        return rank

    def _can_recover(self, active, px, py, vx, vy, ux, uy, v) -> np.ndarray:
        """Slots ``(B, N)`` below ``v_max`` whose one-step speed-up would create no
        conflict within the look-ahead with any other active aircraft."""
        b, n = active.shape
        slow = active & (v < self.sector.v_max - 1e-9)
        # (row, k, j): aircraft j relative to a sped-up k
        row, k, j = np.nonzero(slow[:, :, None] & active[:, None, :] & ~np.eye(n, dtype=bool))
        nv = v[row, k] + self.sector.v_step  # k's speed after the speed-up
        rx, ry = px[row, j] - px[row, k], py[row, j] - py[row, k]
        wx, wy = vx[row, j] - nv * ux[row, k], vy[row, j] - nv * uy[row, k]
        w2 = wx * wx + wy * wy
        moving = w2 > 1e-9
        t_cpa = np.where(moving, -(rx * wx + ry * wy) / np.where(moving, w2, 1.0), 0.0)
        hit = (0 <= t_cpa) & (t_cpa <= self.t_lookahead)
        hit &= np.hypot(rx + wx * t_cpa, ry + wy * t_cpa) < self.r_protect
        would_conflict = np.zeros((b, n), dtype=bool)
        would_conflict[row[hit], k[hit]] = True
        return slow & ~would_conflict


RULES = {"NoAction": NoAction, "FCFS": FCFS, "MVP": MVP}
