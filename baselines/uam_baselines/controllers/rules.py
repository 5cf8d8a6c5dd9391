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

import numpy as np

from uam.centralized import OBSERVATIONS, decode_observation
from uam.core import changes_speed
from uam.params import SectorParams, check

__all__ = ["NoAction", "FCFS", "MVP", "FCFSBlockage", "RULES", "ORDERS"]

ORDERS = ("slot", "merge")
"""How a rule orders the slots: ``"slot"`` (slot = arrival order, the paper's episodes)
or ``"merge"`` (by position along the path, nearest the exit first: once slots are
recycled, as in the stream, slot order is no longer arrival order)."""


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

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        """Actions ``(B,)`` (int64) for observations ``(B, D)`` (or one ``(D,)``) of the rule's
        ``observation`` (``D = 3N`` or ``5N``); ``masks`` is unused. With ``"compliance"`` the
        decoded state also holds ``last`` and ``followed`` ``(B, N)``."""
        obs = np.atleast_2d(np.asarray(obs))
        n = obs.shape[1] // (3 if self.observation == "paper" else 5)
        st = _decode(obs[:, : 3 * n], self.sector)
        if self.observation == "compliance":
            st["last"] = obs[:, 3 * n : 4 * n]
            st["followed"] = obs[:, 4 * n :]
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


RULES = {"NoAction": NoAction, "FCFS": FCFS, "MVP": MVP, "FCFSBlockage": FCFSBlockage}
