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
* :class:`FCFSBlockage`: FCFS that notices a non-responding aircraft and plans
  around it. It remembers, per episode of the batch, the command it sent and
  the speeds it saw; an aircraft whose speed did not change after a command
  that should have changed it (:func:`uam.core.changes_speed`) is marked
  blocked for the rest of the episode and never commanded again. Its merge
  time ``distance / speed`` is then a fixed reservation: the others get the
  first slot no earlier than FCFS would give them that is ``headway`` clear of
  it (behind it when they follow it on its route); past the merge each follows
  the nearest aircraft ahead on the exit. The memory follows the episodes, not
  the batch rows: each row is matched to the previous call's rows by
  continuity of the flight (:meth:`FCFSBlockage._align`), so rows that finish,
  drop out or restart with a new episode (as :func:`uam_baselines.evaluation.evaluate.evaluate`
  passes only the live rows) are handled. With ``observation="compliance"`` it needs
  no memory: an aircraft is blocked when its ``followed`` feature is -1.

Every rule takes ``observation`` (``"paper"``, the default, or ``"compliance"``,
:data:`uam.centralized.OBSERVATIONS`) and reads the first 3N values of either.
"""

from __future__ import annotations

import copy

import numpy as np

from uam.centralized import OBSERVATIONS, decode_observation
from uam.core import changes_speed
from uam.params import SectorParams, check
from uam.step import observation_blocks

__all__ = ["Rule", "NoAction", "FCFS", "MVP", "FCFSBlockage", "TimeBased", "LocalFCFS", "RULES", "ORDERS"]

ORDERS = ("slot", "merge")
"""How a rule orders the slots: ``"slot"`` (slot = arrival order, the paper's episodes)
or ``"merge"`` (by position along the path, nearest the exit first: once slots are
recycled, as in the stream, slot order is no longer arrival order)."""


def _decode(obs: np.ndarray, sector: SectorParams) -> dict[str, np.ndarray]:
    """:func:`~uam.centralized.decode_observation` of every row of ``obs (B, 3N)``, as ``(B, N)`` arrays."""
    shape = (obs.shape[0], obs.shape[1] // 3)
    return {k: v.reshape(shape) for k, v in decode_observation(obs, sector).items()}


def _per_slot(x):
    """A rule's parameter beside ``(B, N)`` arrays: a scalar as it is, one value per episode
    ``(B,)`` (:meth:`TimeBased.stacked`) as a column."""
    return x[:, None] if isinstance(x, np.ndarray) else x


def _first_argmin(values: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Per row, ``np.argmin`` over the masked entries (first index of the minimum, NaN
    counting as the minimum), as an index into the full row. Rows without a masked
    entry give 0."""
    nan = mask & np.isnan(values)
    low = np.where(mask & ~nan, values, np.inf).min(axis=1, keepdims=True)
    hit = np.where(nan.any(axis=1, keepdims=True), nan, mask & (values == low))
    return hit.argmax(axis=1)


def _command(
    st: dict[str, np.ndarray],
    target: np.ndarray,
    free: np.ndarray | None = None,
    urgency: np.ndarray | None = None,
    defer_dt: float | None = None,
) -> np.ndarray:
    """The one command a step toward per-slot target speeds ``(B, N)``: slow-downs first (the
    lowest ``urgency`` first, by default the soonest at the merge; ties to the earlier slot),
    then speed-ups in slot order, each where the target differs from the cleared speed
    (``st["cleared"]``: what the rule knows it cleared).

    With ``defer_dt`` (the step [s]), a command that would change nothing within the next step
    waits: an aircraft still ramping toward its cleared speed, further from it than its
    acceleration (``st["accel"]``) covers in ``defer_dt``, flies the same whether its cleared
    speed moves on now or later. Commands that act now go first (in the order above), then the
    deferred ones by the least time they can wait. Under instant speed changes every command
    acts now, and the order is the one above."""
    active, cleared, on_exit = st["active"], st["cleared"], st["on_exit"]
    free = active if free is None else free
    down = free & (target < cleared - 1e-9)
    if urgency is None:
        with np.errstate(divide="ignore", invalid="ignore"):
            urgency = np.where(on_exit, -1.0, st["distance"] / st["speed"])  # time to the merge; -1 past it
    up = free & (target > cleared + 1e-9)
    if defer_dt is None:
        i_down = _first_argmin(urgency, down)
        i_up = up.argmax(axis=1)
        return np.where(down.any(axis=1), 2 * i_down + 1, np.where(up.any(axis=1), 2 * i_up + 2, 0))
    a, v = st["accel"], st["speed"]
    with np.errstate(divide="ignore", invalid="ignore"):
        gap = np.where(up, cleared - v, v - cleared)  # how far the speed still has to go toward cleared
        wait = np.where(np.isfinite(a), gap / a - defer_dt, -np.inf)
    now = wait <= 1e-9
    i_down = _first_argmin(urgency, down & now)
    i_up = (up & now).argmax(axis=1)
    later = (up | down) & ~now
    i_late = _first_argmin(np.where(later, wait, np.inf), later)
    return np.where(
        (down & now).any(axis=1),
        2 * i_down + 1,
        np.where(
            (up & now).any(axis=1),
            2 * i_up + 2,
            np.where(later.any(axis=1), 2 * i_late + 1 + np.take_along_axis(up, i_late[:, None], 1)[:, 0], 0),
        ),
    )


class _Rule:
    kind = "centralized"
    name = "rule"

    def __init__(self, sector: SectorParams | None = None, observation: str = "paper", order: str = "slot"):
        self.sector = sector or SectorParams()
        check(
            observation in OBSERVATIONS,
            f"{type(self).__name__}.observation",
            f"one of {list(OBSERVATIONS)}",
            observation,
        )
        check(order in ORDERS, f"{type(self).__name__}.order", f"one of {list(ORDERS)}", order)
        self.observation = observation
        self.order = order
        # the env the rule reads (uam_baselines.evaluation.evaluate builds it from env_kwargs)
        self.env_kwargs = {} if observation == "paper" else {"observation": observation}

    def decode(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The state ``(B, N)`` arrays a rule reads from observations ``(B, D)`` of its
        ``observation``: :func:`~uam.centralized.decode_observation`'s, ``cleared`` (the
        cleared speed [m/s]: decoded from the ``"cleared"`` block where the observation has
        it, else the speed; on the speed grid when within 1e-3 of it, so that float32's
        80.0000006 reads as 80), and with ``"compliance"`` ``last`` and ``followed``."""
        blocks = observation_blocks(self.observation)
        n = obs.shape[1] // (3 + len(blocks))
        st = _decode(obs[:, : 3 * n], self.sector)
        s = self.sector
        shape = st["speed"].shape
        # each slot's vehicle type: the "+type" blocks, else the sector's own vehicle
        st["v_low"], st["v_high"] = np.full(shape, s.v_min), np.full(shape, s.v_max)
        st["accel"] = np.full(shape, np.inf if s.accel is None else float(s.accel))
        st["sep"] = np.full(shape, s.inner_boundary)
        cleared = st["speed"]
        for j, name in enumerate(blocks):
            x = obs[:, (3 + j) * n : (4 + j) * n]
            if name in ("cleared", "v_low", "v_high"):
                v = self._on_grid((x.astype(float) + 1.0) / 2.0 * (s.v_max - s.v_min) + s.v_min)
                if name == "cleared":
                    cleared = v
                else:
                    st[name] = np.where(st["active"], v, st[name])
            elif name == "ramp":  # T / (T + 10 s), T = v_step dt / dv_max (uam.step.OBSERVATIONS)
                r = x.astype(float)
                with np.errstate(divide="ignore"):
                    a = np.where(r > 0, s.v_step * (1.0 - r) / (10.0 * r), np.inf)
                own = st["accel"]  # the sector's: read as itself when float32 rounding is all that differs
                with np.errstate(invalid="ignore"):  # inf - inf: both instant
                    same = (a == own) | (np.abs(a - own) <= 1e-5 * np.where(np.isfinite(own), own, 1.0))
                a = np.where(same, own, a)
                st["accel"] = np.where(st["active"], a, own)
            elif name == "sep":
                q = x.astype(float)
                r = np.where(np.abs(q) < 1e-7, s.inner_boundary, s.inner_boundary * (1.0 + q) / (1.0 - q))
                st["sep"] = np.where(st["active"], r, st["sep"])
            else:
                st[name] = x
        st["cleared"] = self._on_grid(cleared)
        return st

    def own_vehicle(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """Slots ``(B, N)`` flying the sector's own vehicle (its envelope, acceleration and
        separation: every slot of the paper's traffic)."""
        s = self.sector
        a = np.inf if s.accel is None else float(s.accel)
        same = (st["v_low"] == s.v_min) & (st["v_high"] == s.v_max)
        return same & (st["accel"] == a) & (st["sep"] == s.inner_boundary)

    def envelope_grid(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """The speeds each slot can be cleared to, ``(B, N, K)``: the sector's grid clipped to the
        slot's envelope (commands stop at its limits)."""
        g = np.asarray(self.sector.speeds, dtype=float)
        return np.clip(g[None, None, :], st["v_low"][:, :, None], st["v_high"][:, :, None])

    def _on_grid(self, v: np.ndarray) -> np.ndarray:
        s = self.sector
        g = s.v_min + np.round((v - s.v_min) / s.v_step) * s.v_step
        return np.where(np.abs(v - g) < 1e-3, g, v)

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(B,)`` (int64) for observations ``(B, D)`` (or one ``(D,)``) of the rule's
        ``observation`` (:func:`uam.step.observation_size`); ``masks`` is unused. The decoded
        state is :meth:`decode`'s."""
        obs = np.atleast_2d(np.asarray(obs))
        st = self.decode(obs)
        if self.order == "slot":
            return self._act(st).astype(np.int64)
        # "merge": the slots sorted by position along the path (furthest past the merge
        # first, then nearest to it), free slots last; the actions mapped back to the slots
        key = np.where(st["active"], np.where(st["on_exit"], -st["distance"], st["distance"]), np.inf)
        perm = np.argsort(key, axis=1, kind="stable")
        a = self._act({k: np.take_along_axis(v, perm, axis=1) for k, v in st.items()}).astype(np.int64)
        cmd = a > 0
        i = np.where(cmd, (a - 1) >> 1, 0)
        slot = np.take_along_axis(perm, i[:, None], axis=1)[:, 0]
        return np.where(cmd, 2 * slot + 1 + ((a - 1) & 1), 0)

    def act_one(self, obs: np.ndarray) -> int:
        """The action for one observation ``(3N,)``: :meth:`act` on a batch of one."""
        return int(self.act(np.reshape(obs, (1, -1)))[0])

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError


Rule = _Rule
"""The base of the centralized rules (``decode``, ``act``; a rule implements ``_act``)."""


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

    def __init__(
        self,
        sector: SectorParams | None = None,
        headway: float = 2.5,
        min_gap: float = 200.0,
        observation: str = "paper",
        order: str = "slot",
    ):
        super().__init__(sector, observation, order)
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
        active, on_exit, dist, speed, progress = (st[k] for k in ("active", "on_exit", "distance", "speed", "progress"))
        b, n = active.shape
        target = speed.copy()
        t_prev = np.full(b, -np.inf)  # merge time of the previous active slot
        has_prev = np.zeros(b, dtype=bool)
        prev_exit = np.zeros(b, dtype=bool)
        prev_progress = np.zeros(b)
        prev_speed = np.zeros(b)
        grids = self.envelope_grid(st)  # the sector's grid, or each vehicle type's part of it
        for i in range(n):
            act, ex, d, v = active[:, i], on_exit[:, i], dist[:, i], speed[:, i]
            lo, hi, grid = st["v_low"][:, i], st["v_high"][:, i], grids[:, i]
            close_gap = self.min_gap + st["sep"][:, i]
            # past the merge: v_max, unless closing on a leader also past it
            t_exit = -d / np.maximum(v, 1e-9)
            closing = has_prev & prev_exit & (prev_progress - progress[:, i] < close_gap)
            want = np.where(closing, np.minimum(hi, prev_speed), hi)
            # before it: the fastest grid speed that does not arrive before the slot
            t_entry = np.maximum(d / hi, t_prev + self.headway)
            later = t_entry > 0
            need = np.where(later, d / np.where(later, t_entry, 1.0), hi)
            ok = grid <= (need + 1e-9)[:, None]
            fastest = np.where(ok.any(axis=1), np.where(ok, grid, -np.inf).max(axis=1), lo)
            target[:, i] = np.where(act, np.where(ex, want, fastest), v)
            t_prev = np.where(act, np.where(ex, t_exit, t_entry), t_prev)
            prev_exit = np.where(act, ex, prev_exit)
            prev_progress = np.where(act, progress[:, i], prev_progress)
            prev_speed = np.where(act, v, prev_speed)
            has_prev |= act
        return target

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        return _command(st, self.targets(st))


class MVP(_Rule):
    """Speed-only Modified Voltage Potential resolver (see module docstring).

    Args:
        r_protect: protected-zone radius used for detection and resolution [m].
        t_lookahead: conflict-detection horizon [s].
    """

    name = "MVP"

    def __init__(
        self,
        sector: SectorParams | None = None,
        r_protect: float = 150.0,
        t_lookahead: float = 30.0,
        observation: str = "paper",
        order: str = "slot",
    ):
        super().__init__(sector, observation, order)
        check(r_protect > 0, "MVP.r_protect", "> 0 m", r_protect)
        check(t_lookahead > 0, "MVP.t_lookahead", "> 0 s", t_lookahead)
        self.r_protect = float(r_protect)
        self.t_lookahead = float(t_lookahead)

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        s = self.sector
        # the cleared speeds: where each aircraft is going (its speed, in the paper's instant sector)
        active, v, on_exit = st["active"], st["cleared"], st["on_exit"]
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
        allowed = conflicted & changes_speed(active, v, delta, s, st["v_low"], st["v_high"])
        rank = self._rank(dv, active, any_conflict)
        k = np.where(allowed, rank, n).argmin(axis=1)
        rows = np.flatnonzero(allowed.any(axis=1))
        out[rows] = 2 * k[rows] + np.where(delta[rows, k[rows]] > 0, 2, 1)
        # no conflict: recover towards v_max, earliest arrival first
        rows = np.flatnonzero(active.any(axis=1) & ~any_conflict)
        if rows.size:
            sub = (a[rows] for a in (active, px, py, vx, vy, ux, uy, v, st["v_high"]))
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

    def _can_recover(self, active, px, py, vx, vy, ux, uy, v, v_high) -> np.ndarray:
        """Slots ``(B, N)`` below their ``v_high`` whose one-step speed-up would create no
        conflict within the look-ahead with any other active aircraft."""
        b, n = active.shape
        slow = active & (v < v_high - 1e-9)
        # (row, k, j): aircraft j relative to a sped-up k
        row, k, j = np.nonzero(slow[:, :, None] & active[:, None, :] & ~np.eye(n, dtype=bool))
        nv = np.minimum(v[row, k] + self.sector.v_step, v_high[row, k])  # k's speed after the speed-up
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


class FCFSBlockage(FCFS):
    """FCFS that detects blocked aircraft and schedules around them (see module docstring).

    Stateful: :meth:`act` must be called once per step with the batch's current
    observations; :meth:`reset` forgets every episode. Same arguments as :class:`FCFS`.
    """

    name = "FCFS-blockage"

    def __init__(
        self,
        sector: SectorParams | None = None,
        headway: float = 2.5,
        min_gap: float = 200.0,
        observation: str = "paper",
        order: str = "slot",
    ):
        super().__init__(sector, headway, min_gap, observation, order)
        check(
            order == "slot" or observation == "compliance",
            "FCFSBlockage.order",
            "'slot' unless observation='compliance' (its memory follows the slots)",
            order,
        )
        self.reset()

    def reset(self) -> None:
        """Forget all episodes (the next call starts fresh)."""
        self._prev: dict[str, np.ndarray] | None = None  # decoded state seen last call
        self._cmd = np.zeros(0, dtype=np.int64)  # action sent last call, per row
        self._seen = np.zeros((0, 0), dtype=bool)  # slots active at some step of the episode
        self.blocked = np.zeros((0, 0), dtype=bool)  # slots detected as blocked, per row

    # -- memory ------------------------------------------------------------
    def _continues(self, old: dict[str, np.ndarray], seen: np.ndarray, new: dict[str, np.ndarray]) -> np.ndarray:
        """Per pair of rows (old[k], new[k]): could ``new`` be the next step of ``old``'s episode?

        Aircraft active in both moved by their new speed times ``dt`` (the speed
        changing by at most one step); an aircraft that disappeared was within a
        step of the end of the exit; an aircraft that appeared was never seen before
        and is within a step of its entry point (an aircraft starting further along,
        ``Scenario.start_progress``, reads as a new episode: the memory is lost).
        A frame with nobody in the sector does not continue anything."""
        s = self.sector
        a0, a1 = old["active"], new["active"]
        both = a0 & a1
        moved = np.abs(new["progress"] - old["progress"] - new["speed"] * s.dt) < 0.5
        dv_ok = np.abs(new["speed"] - old["speed"]) < s.v_step + 1e-3
        ok = ~both | (moved & dv_ok)
        left = ~(a0 & ~a1) | (old["progress"] + s.v_max * s.dt >= 2 * s.route_length - 1e-3)
        arrived = ~(~a0 & a1) | (~seen & (new["progress"] <= s.v_max * s.dt + 1e-3))
        # an empty sector has nothing to remember: start afresh (a new episode's first frames are empty)
        return (ok & left & arrived).all(axis=1) & a1.any(axis=1)

    def _align(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """Index ``(B,)`` of each row's episode among the previous call's rows, -1 for a new episode.

        Rows keep their relative order between calls (the live rows of a fixed
        batch); some may be dropped and some replaced by new episodes in place."""
        b = st["active"].shape[0]
        old = self._prev
        if old is None:
            return np.full(b, -1)
        m = old["active"].shape[0]
        if m == b:
            cont = self._continues(old, self._seen, st)
            return np.where(cont, np.arange(b), -1)
        if m < b:  # not the same batch: start afresh
            return np.full(b, -1)
        drop = m - b
        # cont[j, d]: new row j continues old row j + d
        cont = np.zeros((b, drop + 1), dtype=bool)
        for d in range(drop + 1):
            o = {k: v[d : d + b] for k, v in old.items()}
            cont[:, d] = self._continues(o, self._seen[d : d + b], st)
        out = np.full(b, -1)
        off = 0
        for j in range(b):
            hit = np.flatnonzero(cont[j, off:])
            if hit.size:
                off += int(hit[0])
                out[j] = j + off
            # else: a new episode in old row j + off's place
        return out

    def _remember(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """Update the memory for the batch ``st``; returns the blocked slots ``(B, N)``."""
        b, n = st["active"].shape
        src = self._align(st)
        cont = src >= 0
        k = np.where(cont, src, 0)
        blocked = np.zeros((b, n), dtype=bool)
        seen = st["active"].copy()
        if self._prev is not None and cont.any():
            old = self._prev
            blocked[cont] = self.blocked[k[cont]]
            seen[cont] |= self._seen[k[cont]]
            # the command sent to this episode last step, and whether it took
            a = self._cmd[k]
            slot = np.where(a > 0, (a - 1) // 2, 0)
            delta = np.where(a % 2 == 1, -1, 1)
            r = np.arange(b)
            v0 = old["speed"][k, slot]
            should = cont & (a > 0) & changes_speed(old["active"][k, slot], v0, delta, self.sector)
            should &= st["active"][r, slot]
            ignored = should & (np.abs(st["speed"][r, slot] - v0) < 1e-3)
            blocked[r[ignored], slot[ignored]] = True
        self._prev = {key: v.copy() for key, v in st.items()}
        self._seen = seen
        self.blocked = blocked
        return blocked

    # -- plan --------------------------------------------------------------
    def plan(self, st: dict[str, np.ndarray], blocked: np.ndarray) -> np.ndarray:
        """Target speed ``(B, N)`` per slot with the ``blocked`` slots' merge times fixed."""
        s = self.sector
        h = self.headway
        active, on_exit, dist, speed, progress = (st[k] for k in ("active", "on_exit", "distance", "speed", "progress"))
        b, n = active.shape
        target = speed.copy()
        fixed = blocked & active & ~on_exit
        with np.errstate(divide="ignore", invalid="ignore"):
            reserved = np.where(fixed, dist / np.maximum(speed, 1e-9), np.nan)  # (B, N) merge times
        # a follower may merge at v_max behind the blocked one: leave room to slow down to its speed
        # (one command a step, one step late) on top of the headway
        slow_by = np.clip(s.v_max - speed, 0.0, None)
        closing = sum(np.clip(slow_by - k * s.v_step, 0.0, None) for k in range(len(self.grid)))
        after = reserved + h + closing / np.maximum(speed, 1e-9)  # (B, N) first slot behind a blocked one
        t_prev = np.full(b, -np.inf)
        for i in range(n):
            act, ex, d = active[:, i], on_exit[:, i], dist[:, i]
            t = np.maximum(d / s.v_max, t_prev + h)
            # behind a blocked aircraft on the same route: after it
            behind = fixed & (np.abs(st["angle"] - st["angle"][:, i : i + 1]) < 1e-6) & (dist < d[:, None])
            t = np.maximum(t, np.where(behind, after, -np.inf).max(axis=1))
            for _ in range(n):  # the first time clear of every reservation
                clash = fixed & (t[:, None] > reserved - h + 1e-9) & (t[:, None] < after - 1e-9)
                clash[:, i] = False
                t = np.maximum(t, np.where(clash, after, -np.inf).max(axis=1))
            later = t > 0
            need = np.where(later, d / np.where(later, t, 1.0), s.v_max)
            ok = self.grid <= (need + 1e-9)[:, None]
            fastest = np.where(ok.any(axis=1), np.where(ok, self.grid, -np.inf).max(axis=1), s.v_min)
            go = act & ~ex & ~fixed[:, i]
            target[:, i] = np.where(go, fastest, target[:, i])
            t_prev = np.where(go, t, np.where(act & ex, np.maximum(t_prev, -d / np.maximum(speed[:, i], 1e-9)), t_prev))
        # past the merge: v_max unless closing on the nearest aircraft ahead on the exit
        ex = active & on_exit
        gap = progress[:, None, :] - progress[:, :, None]  # [b, i, j]: j ahead of i by
        ahead = ex[:, None, :] & ex[:, :, None] & (gap > 0)
        gap = np.where(ahead, gap, np.inf)
        j = gap.argmin(axis=2)
        near = gap.min(axis=2) < self.min_gap + s.inner_boundary
        lead_v = np.take_along_axis(speed, j, axis=1)
        want = np.where(near, np.minimum(s.v_max, lead_v), s.v_max)
        return np.where(ex, want, target)

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        # the "compliance" observation shows what the memory reconstructs: no memory needed
        blocked = st["followed"] < -0.5 if "followed" in st else self._remember(st)
        active, speed, on_exit = st["active"], st["speed"], st["on_exit"]
        free = active & ~blocked
        target = self.plan(st, blocked)
        down = free & (target < speed - 1e-9)
        with np.errstate(divide="ignore", invalid="ignore"):
            tte = np.where(on_exit, -1.0, st["distance"] / speed)
        i_down = _first_argmin(tte, down)
        up = free & (target > speed + 1e-9)
        i_up = up.argmax(axis=1)
        out = np.where(down.any(axis=1), 2 * i_down + 1, np.where(up.any(axis=1), 2 * i_up + 2, 0))
        self._cmd = out.astype(np.int64)
        return out


class TimeBased(_Rule):
    """Time-based merge scheduler, as arrival managers schedule: a required time at the merge
    point per aircraft, in first-come order, and speed profiles reachable under the sector's
    acceleration limit that meet it.

    Each step, slot by slot in merge order (slot order: arrival order):

    * the earliest time at the merge, accelerating at ``accel`` to ``v_max`` now;
    * the required time: no earlier, and behind the previous aircraft's by the spacing the
      pair needs: ``headway`` and, since an aircraft that merges faster than its leader
      closes on it on the exit while both accelerate, enough that the gap there stays above
      ``inner_boundary + margin`` (the leader's merge speed taken as the slowest its plan
      allows, the follower's as the fastest);
    * the target: the fastest grid speed whose latest profile still arrives no earlier than
      the required time. The latest profile of a speed ``u`` ramps from the speed now to
      ``u``, holds it, and ramps to ``v_max`` at the last moment (as far as the distance
      allows), so that the delay is absorbed upstream and the aircraft crosses the merge
      as fast as its schedule lets it. Re-planned every step, the target steps up as the
      slack runs out;
    * past the merge: ``v_max``, unless closing on the aircraft ahead on the exit (within
      ``min_gap + inner_boundary``): then no faster than its speed.

    One command a step, toward the targets (:func:`_command`: slow-downs first, soonest at the
    merge first, then speed-ups in merge order), judged on the cleared speed, which the
    default ``observation="cleared+type"`` carries (with each slot's vehicle type in a mixed
    airspace: its envelope, acceleration and separation). With ``accel`` None (the paper's
    instant sector) the profiles are constant speeds and the rule is FCFS's schedule.

    Args:
        sector: the sector flown, ``accel`` included (its limit is what the profiles obey).
        headway: least time between two aircraft at the merge [s].
        margin: room kept above the pair's separation on the exit [m].
        min_gap: along-track gap [m] below which a follower past the merge does not fly
            faster than its leader.
        sequence: ``"arrival"`` (first come, first served) or ``"deadline"`` (earliest latest
            time at the merge first: :meth:`sequence_order`; the registry's ``tbs-edf``).
        push_gap: a leader on an entry route is not cleared below what its follower there can
            slow to, when the follower is within this many metres (never binds on the sector's
            own vehicle).
        defer: a command that would change nothing within the step waits (an aircraft still
            ramping toward its cleared speed flies the same whether that moves on now or later;
            :func:`_command`), so that the one command a step goes where it acts now (the
            registry's ``tbs-defer``). Under instant speed changes it changes nothing.
    """

    name = "TBS"

    def __init__(
        self,
        sector: SectorParams | None = None,
        headway: float = 2.0,
        margin: float = 40.0,
        min_gap: float = 200.0,
        observation: str = "cleared+type",
        order: str = "slot",
        sequence: str = "arrival",
        push_gap: float = 600.0,
        push_time: float = 0.0,
        defer: bool = False,
    ):
        super().__init__(sector, observation, order)
        self.defer = bool(defer)
        check(headway > 0, "TimeBased.headway", "> 0 s", headway)
        check(sequence in ("arrival", "deadline"), "TimeBased.sequence", "'arrival' or 'deadline'", sequence)
        self.sequence = sequence
        self.push_gap = float(push_gap)
        self.push_time = float(push_time)
        check(margin >= 0, "TimeBased.margin", ">= 0 m", margin)
        check(min_gap >= 0, "TimeBased.min_gap", ">= 0 m", min_gap)
        self.headway, self.margin, self.min_gap = float(headway), float(margin), float(min_gap)
        self.grid = np.asarray(self.sector.speeds, dtype=float)
        self.accel = np.inf if self.sector.accel is None else float(self.sector.accel)

    STACKED = ("headway", "margin", "min_gap", "push_gap", "push_time", "sequence", "defer")
    """The options :meth:`stacked` takes one value per episode of."""

    @classmethod
    def stacked(cls, rules: list[TimeBased], which: np.ndarray) -> TimeBased:
        """One TimeBased that decides episode ``k`` of a batch as ``rules[which[k]]`` would (the
        same sector, observation and order; :data:`STACKED` options per episode): many
        variants in one call, so that the per-call cost is paid once (the look-ahead's
        portfolio, :mod:`uam_baselines.controllers.lookahead`)."""
        first = rules[0]
        for r in rules:
            check(
                type(r) is cls and r.sector == first.sector and r.observation == first.observation
                and r.order == first.order,
                "TimeBased.stacked rules",
                "TimeBased rules of one sector, observation and order",
                type(r).__name__,
            )  # fmt: skip
        out = copy.copy(first)
        which = np.asarray(which, dtype=np.int64)
        for name in cls.STACKED:
            values = np.array([getattr(r, name) for r in rules])
            setattr(out, name, values[which])
        return out

    # -- profiles ------------------------------------------------------------
    def latest(self, d, v, u, a=None, vmax=None) -> tuple[np.ndarray, np.ndarray]:
        """Arrival time [s] and merge speed [m/s] of the latest profile of speed ``u`` (class
        doc) for an aircraft ``d`` metres before the merge at speed ``v``, accelerating at
        ``a`` (default the sector's) up to ``vmax`` (default ``v_max``); all broadcast. An
        infinite ``a`` flies ``u`` at once."""
        a = self.accel if a is None else a
        vmax = self.sector.v_max if vmax is None else vmax
        d, v, u, a, vmax = np.broadcast_arrays(*(np.asarray(x, float) for x in (d, v, u, a, vmax)))
        inst = ~np.isfinite(a)
        a = np.where(inst, 1.0, a)
        t1 = np.abs(u - v) / a
        d1 = 0.5 * (v + u) * t1
        t2 = (vmax - u) / a
        d2 = 0.5 * (u + vmax) * t2
        hold = np.maximum(d - d1 - d2, 0.0)
        t_a = t1 + hold / u + t2
        rest = np.maximum(d - d1, 0.0)
        v_b = np.sqrt(u * u + 2.0 * a * rest)
        t_b = t1 + (v_b - u) / a
        sgn = np.sign(u - v)
        v_c = np.sqrt(np.maximum(v * v + 2.0 * sgn * a * d, 0.0))
        with np.errstate(divide="ignore", invalid="ignore"):
            t_c = np.where(sgn == 0, d / v, (v_c - v) / (sgn * a))
            t_i = d / u
        full, ramp = d >= d1 + d2, d >= d1
        t = np.where(full, t_a, np.where(ramp, t_b, t_c))
        vm = np.where(full, vmax, np.where(ramp, v_b, v_c))
        return np.where(inst, t_i, t), np.where(inst, u, vm)

    def spacing(self, v_lead, v_follow, a=None, vmax=None, need=None) -> np.ndarray:
        """Least time [s] between a leader merging at ``v_lead`` and a follower merging at
        ``v_follow``, both accelerating at ``a`` (default the sector's) to ``vmax`` (default
        ``v_max``) on the exit, for the exit gap to stay above ``need`` (default
        ``inner_boundary + margin``); all broadcast."""
        s = self.sector
        a = self.accel if a is None else a
        vmax = s.v_max if vmax is None else vmax
        need = s.inner_boundary + self.margin if need is None else need
        v_lead, v_follow, a, vmax, need = np.broadcast_arrays(
            *(np.asarray(x, float) for x in (v_lead, v_follow, a, vmax, need))
        )
        inst = ~np.isfinite(a)
        a = np.where(inst, 1.0, a)
        dv = np.maximum(v_follow - v_lead, 0.0)
        # the speed difference holds until the follower reaches vmax, then shrinks at a
        close = dv * np.maximum(vmax - np.maximum(v_follow, v_lead), 0.0) / a + dv * dv / (2.0 * a)
        r = need + close
        h = (np.sqrt(v_lead * v_lead + 2.0 * a * r) - v_lead) / a  # the leader's lead at the follower's merge
        h = np.where(inst, need / np.maximum(v_lead, 1e-9), h)
        return np.maximum(self.headway, h)

    # -- plan ------------------------------------------------------------------
    def targets(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """Target speed ``(B, N)`` per slot (class doc); inactive slots keep their cleared speed.
        Each slot flies its vehicle type's envelope and acceleration (``decode``'s ``v_low``,
        ``v_high``, ``accel``), and a pair keeps the mean of its two separation radii
        (``sep``) plus ``margin`` on the exit."""
        active, on_exit, dist, speed, cleared, progress = (
            st[k] for k in ("active", "on_exit", "distance", "speed", "cleared", "progress")
        )
        b, n = active.shape
        target = cleared.copy()
        t_prev = np.full(b, -np.inf)  # merge time of the previous aircraft
        v_prev = np.full(b, self.sector.v_max)  # and its merge speed (slowest of its plan)
        a_prev = np.full(b, np.inf)  # its acceleration, top speed and separation radius
        hi_prev = np.full(b, self.sector.v_max)
        r_prev = np.full(b, self.sector.inner_boundary)
        has_prev = np.zeros(b, dtype=bool)
        prev_exit = np.zeros(b, dtype=bool)
        prev_progress = np.zeros(b)
        prev_speed = np.zeros(b)
        grids = self.envelope_grid(st)
        other = ~self.own_vehicle(st)  # slots of a type other than the sector's own
        other_prev = np.zeros(b, dtype=bool)  # the previous slot flies another type
        order = self.sequence_order(st)
        rows = np.arange(b)
        for k in range(n):
            i = order[:, k]  # the k-th aircraft of each row's sequence

            def col(x, i=i):
                return x[rows, i]

            act, ex, d, v = col(active), col(on_exit), col(dist), col(speed)
            a, hi, r, grid = col(st["accel"]), col(st["v_high"]), col(st["sep"]), grids[rows, i]
            close_gap = self.min_gap + 0.5 * (r + r_prev)
            # for a vehicle type other than the sector's own (a mixed airspace), also the distance
            # it closes while slowing to its leader's speed (the sector's own vehicle keeps the
            # schedule the single-type tables were measured with)
            brake = (col(other) | other_prev) & np.isfinite(a)
            with np.errstate(invalid="ignore", divide="ignore"):
                close_gap = close_gap + np.where(brake, np.maximum(v - prev_speed, 0.0) ** 2 / (2 * a), 0.0)
            # past the merge: v_max, unless closing on a leader also past it
            t_exit = -d / np.maximum(v, 1e-9)
            closing = has_prev & prev_exit & (prev_progress - col(progress) < close_gap)
            want = np.where(closing, np.minimum(hi, prev_speed), hi)
            # before it: the required time, then the fastest grid speed not early for it
            dd = np.where(ex, 0.0, d)
            t_min, v_fast = self.latest(dd, v, hi, a, hi)
            # the pair closes at the slower acceleration, up to the lower top speed
            gap = self.spacing(v_prev, v_fast, np.minimum(a, a_prev), np.minimum(hi, hi_prev),
                               0.5 * (r + r_prev) + self.margin)  # fmt: skip
            t_req = np.maximum(t_min, np.where(has_prev, t_prev + gap, -np.inf))
            t_u, v_u = self.latest(dd[:, None], v[:, None], grid, a[:, None], hi[:, None])
            ok = t_u >= (t_req - 1e-6)[:, None]
            k = np.where(ok.any(axis=1), np.where(ok, np.arange(grid.shape[1]), -1).max(axis=1), 0)
            fastest = np.take_along_axis(grid, k[:, None], axis=1)[:, 0]
            v_merge = np.take_along_axis(v_u, k[:, None], axis=1)[:, 0]
            target[rows, i] = np.where(act, np.where(ex, want, fastest), col(target))
            t_prev = np.where(act, np.where(ex, t_exit, t_req), t_prev)
            v_prev = np.where(act, np.where(ex, v, v_merge), v_prev)
            a_prev = np.where(act, a, a_prev)
            hi_prev = np.where(act, hi, hi_prev)
            r_prev = np.where(act, r, r_prev)
            other_prev = np.where(act, col(other), other_prev)
            prev_exit = np.where(act, ex, prev_exit)
            prev_progress = np.where(act, col(progress), prev_progress)
            prev_speed = np.where(act, v, prev_speed)
            has_prev |= act
        # in trail on an entry route: no faster than the leader ahead on it, when close
        lead, gap = self.leader_on_route(st)
        lead_r = np.take_along_axis(st["sep"], np.maximum(lead, 0), axis=1)
        near = (lead >= 0) & (gap < _per_slot(self.min_gap) + 0.5 * (st["sep"] + lead_r))
        lead_c = np.take_along_axis(cleared, np.maximum(lead, 0), axis=1)
        target = np.where(near, np.minimum(target, lead_c), target)
        # and a leader no slower than what a follower on its route can slow to, when that one is
        # within push_gap (a C550 cannot slow below 65 m/s behind an eVTOL): the sector's own
        # vehicle flies down to v_min, so this never binds on single-type traffic
        lead0 = np.maximum(lead, 0)
        v_l = np.take_along_axis(st["speed"], lead0, axis=1)
        a_l = np.take_along_axis(st["accel"], lead0, axis=1)
        dv = np.maximum(st["v_low"] - v_l, 0.0)  # how much faster the follower stays at its slowest
        with np.errstate(divide="ignore", invalid="ignore"):
            catch = np.where(dv > 0, dv * dv / (2.0 * a_l) + _per_slot(self.push_time) * dv, 0.0)
        room = 0.5 * (st["sep"] + np.take_along_axis(st["sep"], lead0, axis=1)) + _per_slot(self.margin)
        push = (lead >= 0) & ((gap < _per_slot(self.push_gap)) | (gap < room + catch))
        r, i = np.nonzero(push)
        np.maximum.at(target, (r, lead[r, i]), st["v_low"][r, i])
        return target

    def sequence_order(self, st: dict[str, np.ndarray]) -> np.ndarray:
        """The merge sequence ``(B, N)``, slot indices in the order the schedule is built:
        ``sequence="arrival"`` the slots (arrival order: first come, first served);
        ``"deadline"`` the aircraft past the merge first (furthest first), then those before
        it by their latest possible time at the merge (slowing at once to the low end of their
        envelope: earliest deadline first), never ahead of the aircraft ahead of them on their
        route; free slots last."""
        b, n = st["active"].shape
        arrival = np.broadcast_to(np.arange(n), (b, n))
        if isinstance(self.sequence, str) and self.sequence == "arrival":
            return arrival
        active, on_exit, dist = st["active"], st["on_exit"], st["distance"]
        t_late, _ = self.latest(np.where(on_exit, 0.0, dist), st["speed"], st["v_low"], st["accel"], st["v_high"])
        key = np.where(on_exit, -1e6 - dist, t_late)  # past the merge: by distance past it (dist < 0 there)
        lead, _ = self.leader_on_route(st)
        has = lead >= 0
        for _ in range(n):  # behind the aircraft ahead on the route
            key = np.where(has, np.maximum(key, np.take_along_axis(key, np.maximum(lead, 0), axis=1) + 1e-3), key)
        key = np.where(active, key, np.inf)
        order = np.argsort(key, axis=1, kind="stable")
        if isinstance(self.sequence, np.ndarray):  # per episode (TimeBased.stacked)
            return np.where((self.sequence == "arrival")[:, None], arrival, order)
        return order

    @staticmethod
    def leader_on_route(st: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """Per slot ``(B, N)``: the nearest aircraft ahead of it on the same entry route (-1 for
        none, and for aircraft past the merge) and the along-route gap to it [m] (inf)."""
        active, on_exit, progress, angle = st["active"], st["on_exit"], st["progress"], st["angle"]
        entry = active & ~on_exit
        gap = progress[:, None, :] - progress[:, :, None]  # [b, i, j]: j ahead of i by
        same = np.abs(angle[:, None, :] - angle[:, :, None]) < 1e-6
        ahead = entry[:, :, None] & entry[:, None, :] & same & (gap > 0)
        gap = np.where(ahead, gap, np.inf)
        lead = np.where(ahead.any(axis=2), gap.argmin(axis=2), -1)
        return lead, gap.min(axis=2)

    def _act(self, st: dict[str, np.ndarray]) -> np.ndarray:
        # within each slot's envelope: a target below it (a C550 in trail behind a slower eVTOL)
        # would ask for a slow-down that changes nothing, every step, while others wait
        target = np.clip(self.targets(st), st["v_low"], st["v_high"])
        # slow-downs by urgency: an aircraft closing on its leader on the route first (by the
        # time to lose separation), then the soonest at the merge
        lead, gap = self.leader_on_route(st)
        lead_v = np.take_along_axis(st["speed"], np.maximum(lead, 0), axis=1)
        closing = (lead >= 0) & (st["speed"] > lead_v + 1e-9)
        with np.errstate(divide="ignore", invalid="ignore"):
            lead_r = np.take_along_axis(st["sep"], np.maximum(lead, 0), axis=1)
            t_los = np.where(closing, (gap - 0.5 * (st["sep"] + lead_r)) / (st["speed"] - lead_v), np.inf)
            tte = np.where(st["on_exit"], -1.0, st["distance"] / st["speed"])
        urgency = np.where(closing, np.minimum(t_los, tte) - 1e3, tte)
        if isinstance(self.defer, np.ndarray):  # per episode (TimeBased.stacked)
            now = _command(st, target, urgency=urgency)
            later = _command(st, target, urgency=urgency, defer_dt=self.sector.dt)
            return np.where(self.defer, later, now)
        return _command(st, target, urgency=urgency, defer_dt=self.sector.dt if self.defer else None)


class LocalFCFS(FCFS):
    """FCFS flown by every aircraft for itself: a decentralized rule on the ParallelEnv's observation.

    Each aircraft reads only its own observation in :class:`uam.MergeParallelEnv` (ownship and
    its ``k_intruders`` closest relevant intruders: along-track gap and speed) and commands itself
    every step (``kind = "decentralized"``, actions 0 slow / 1 hold / 2 speed up): it rebuilds
    the aircraft it sees as slots, orders them by position along the path (furthest past the
    merge first, then nearest to it: :data:`ORDERS`' ``"merge"``; it cannot know the arrival
    order), and flies toward :meth:`FCFS.targets`' speed for its own slot (the grid speed that
    reaches its merge slot ``headway`` behind the aircraft ahead of it; past the merge ``v_max``
    unless closing on its leader). An aircraft ahead that it does not see (an aircraft on the
    exit route beyond the outer boundary while it is beyond it too, or one beyond the
    ``k_intruders`` closest) does not take a slot. It reads the actual speed (the observation
    has no cleared speed), so it is a rule for the paper's instant speed changes; with K = N - 1
    (the default, 9, fits the paper's 10 aircraft) every aircraft on an entry route sees every
    other one on the entry routes.
    """

    kind = "decentralized"
    name = "FCFS (each aircraft, local view)"

    def __init__(
        self,
        sector: SectorParams | None = None,
        headway: float = 2.5,
        min_gap: float = 200.0,
        observation: str = "paper",
        order: str = "merge",
        k_intruders: int = 9,
    ):
        super().__init__(sector, headway, min_gap, "paper", order)
        check(observation == "paper", "LocalFCFS.observation", "'paper' (it reads the ParallelEnv's)", observation)
        ok = isinstance(k_intruders, (int, np.integer)) and not isinstance(k_intruders, bool) and k_intruders >= 1
        check(ok, "LocalFCFS.k_intruders", "an integer >= 1", k_intruders)
        self.k = int(k_intruders)
        self.env_kwargs = {"k_intruders": self.k}

    def local_state(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        """The rule's decoded state ``(M, K + 1)`` of local observations ``(M, 4 + 5K)``: the K
        intruder blocks as slots 0..K-1 (``active`` where present) and the ownship as slot K."""
        s, k = self.sector, self.k
        o = np.asarray(obs, dtype=float)
        check(o.ndim == 2 and o.shape[1] == 4 + 5 * k, "obs", f"shape (M, {4 + 5 * k}) (K = {k})", o.shape)
        L = s.route_length
        m = o.shape[0]
        own_exit = np.abs(o[:, 0] + 1.0) < 1e-6  # route angle 0: the exit route
        p_own = np.where(own_exit, L + o[:, 3] * L, L - (o[:, 2] + 1.0) / 2.0 * L)
        blocks = o[:, 4:].reshape(m, k, 5)
        present = blocks[..., 0] > 0.5
        progress = np.concatenate([p_own[:, None] + blocks[..., 2] * L, p_own[:, None]], axis=1)
        vn = np.concatenate([blocks[..., 3], o[:, 1:2]], axis=1)
        speed = self._on_grid((vn + 1.0) / 2.0 * (s.v_max - s.v_min) + s.v_min)
        active = np.concatenate([present, np.ones((m, 1), dtype=bool)], axis=1)
        on_exit = progress >= L
        shape = active.shape
        return {
            "active": active,
            "on_exit": on_exit,
            "distance": np.abs(L - progress),
            "progress": progress,
            "speed": speed,
            "cleared": speed,
            "v_low": np.full(shape, s.v_min),
            "v_high": np.full(shape, s.v_max),
            "accel": np.full(shape, np.inf if s.accel is None else float(s.accel)),
            "sep": np.full(shape, s.inner_boundary),
        }

    def ahead(self, obs: np.ndarray, st: dict[str, np.ndarray]) -> np.ndarray:
        """``(M, K)``: the intruders ahead of the ownship in merge order, an order every aircraft
        can agree on from what it sees: more progress along the path; on equal progress (within
        1 mm: two aircraft that arrived on the same step) the faster one; on equal progress and
        speed, a rule of the two route angles. The ownship knows its own angle ``psi`` and, from
        the distance between the two at equal distance ``r`` from the merge (``2 r sin(dpsi /
        2)``), the difference ``dpsi``, but not its sign. It goes first when ``floor((psi -
        psi_0) / dpsi)`` is even (``psi_0`` the sector's smallest entry angle): along the routes
        ``psi_0 + j dpsi`` that parity alternates, so of two routes ``dpsi`` apart exactly one
        goes first, whichever side the other is on."""
        s, k = self.sector, self.k
        p, v, act = st["progress"], st["speed"], st["active"][:, :k]
        dp = p[:, :k] - p[:, k:]
        dv = v[:, :k] - v[:, k:]
        tie_p = np.abs(dp) <= 1e-3
        tie = tie_p & (np.abs(dv) <= 1e-6) & ~st["on_exit"][:, k:]
        first = np.zeros_like(tie)
        if tie.any():
            o = np.asarray(obs, dtype=float)
            step = s.angle_grid_step
            j_own = np.round(((o[:, 0] + 1.0) * 180.0 - s.min_entry_angle) / step)  # own route on the grid
            r = np.maximum(st["distance"][:, k], 1e-9)
            d = o[:, 4:].reshape(o.shape[0], k, 5)[..., 1] * s.outer_boundary
            dpsi = np.rad2deg(2.0 * np.arcsin(np.clip(d / (2.0 * r[:, None]), 0.0, 1.0)))
            dj = np.maximum(np.round(dpsi / step), 1.0)  # the difference in grid steps
            first = (np.floor(j_own[:, None] / dj) % 2) == 1  # the intruder goes first when ours is odd
        return act & ((dp > 1e-3) | (tie_p & (dv > 1e-6)) | (tie & first))

    def tied(self, obs: np.ndarray) -> np.ndarray:
        """``(M,)``: the aircraft with an intruder at equal progress (within 1 mm), where :meth:`ahead`
        settles the order by speed or by the route-parity rule."""
        st = self.local_state(obs)
        dp = np.abs(st["progress"][:, : self.k] - st["progress"][:, self.k :])
        return ((dp <= 1e-3) & st["active"][:, : self.k]).any(axis=1)

    def own_target(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(target, speed)``, each ``(M,)``: the speed each aircraft flies toward, and its own."""
        st = self.local_state(obs)
        st["active"][:, : self.k] = self.ahead(obs, st)  # only those ahead take a slot before it
        key = np.where(st["active"], np.where(st["on_exit"], -st["distance"], st["distance"]), np.inf)
        perm = np.argsort(key, axis=1, kind="stable")  # the ownship last among equals: it is slot K
        srt = {name: np.take_along_axis(v, perm, axis=1) for name, v in st.items()}
        target = self.targets(srt)
        own = np.argmax(perm == self.k, axis=1)[:, None]
        return np.take_along_axis(target, own, axis=1)[:, 0], st["speed"][:, -1]

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(M,)`` in {0, 1, 2} for local observations ``(M, 4 + 5K)`` (or one ``(4 + 5K,)``)."""
        obs = np.atleast_2d(np.asarray(obs))
        if obs.shape[0] == 0:
            return np.zeros(0, dtype=np.int64)
        target, v = self.own_target(obs)
        return np.where(target > v + 1e-6, 2, np.where(target < v - 1e-6, 0, 1)).astype(np.int64)

    def act_one(self, obs: np.ndarray) -> int:
        return int(self.act(np.reshape(obs, (1, -1)))[0])


RULES = {
    "NoAction": NoAction,
    "FCFS": FCFS,
    "MVP": MVP,
    "FCFSBlockage": FCFSBlockage,
    "TimeBased": TimeBased,
    "LocalFCFS": LocalFCFS,
}
