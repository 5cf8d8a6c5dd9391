"""Rule-based controllers acting through the paper's centralized action space.

Each reads the same observation the PPO agent gets (decoded with
:func:`uam.centralized.decode_observation`) and issues at most one command per
second (``Discrete(2N + 1)``).

* :class:`NoAction`: never commands (the paper's baseline, ~38 % success, 72 s).
* :class:`FCFS`: first-come-first-served merge scheduler. Aircraft get
  merge-point slots in arrival order, ``headway`` seconds apart and no earlier
  than they can reach the merge at ``v_max``; each gets the grid speed that
  reaches its slot; past the merge everybody goes ``v_max`` unless closing on
  the aircraft ahead. Each step the most urgent change is commanded:
  slow-downs first (soonest at the merge first), then speed-ups in merge order.
* :class:`MVP`: speed-only Modified Voltage Potential (Hoekstra; BlueSky's
  ``MVP`` resolver with heading changes switched off). Straight-line
  state-based conflict detection with look-ahead ``t_lookahead`` and protected
  radius ``r_protect``; each conflict pushes the two velocities apart along the
  line of closest approach; only the component along each aircraft's track (a
  speed change) is kept. Without conflicts aircraft recover towards ``v_max``.
  One command per step: the largest requested change.
"""

from __future__ import annotations

import numpy as np

from uam.centralized import decode_observation
from uam.params import SectorParams, check

__all__ = ["NoAction", "FCFS", "MVP", "RULES"]


def _encode(i: int, delta: int) -> int:
    return 2 * i + (2 if delta > 0 else 1)


class _Rule:
    kind = "centralized"
    name = "rule"

    def __init__(self, sector: SectorParams | None = None):
        self.sector = sector or SectorParams()

    def act(self, obs: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        obs = np.atleast_2d(obs)
        return np.array([self.act_one(o) for o in obs], dtype=np.int64)

    def act_one(self, obs: np.ndarray) -> int:  # pragma: no cover - abstract
        raise NotImplementedError


class NoAction(_Rule):
    """The paper's baseline: no speed advisories."""

    name = "NoAction"

    def act_one(self, obs: np.ndarray) -> int:
        return 0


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

    def targets(self, st: dict) -> tuple[np.ndarray, np.ndarray]:
        """Target speed per slot and the slots in merge order."""
        s = self.sector
        idx = np.flatnonzero(st["active"])
        target = st["speed"].copy()
        t_prev = -np.inf
        prev = None
        for i in idx:  # slots are in arrival order = merge order
            d, v = st["distance"][i], st["speed"][i]
            if st["on_exit"][i]:
                t_i = -d / max(v, 1e-9)
                want = s.v_max
                if prev is not None and st["on_exit"][prev]:
                    gap = st["progress"][prev] - st["progress"][i]
                    if gap < self.min_gap + s.inner_boundary:
                        want = min(want, st["speed"][prev])
                target[i] = want
            else:
                t_i = max(d / s.v_max, t_prev + self.headway)
                need = d / t_i if t_i > 0 else s.v_max
                ok = self.grid[self.grid <= need + 1e-9]
                target[i] = ok.max() if ok.size else s.v_min
            t_prev = t_i
            prev = i
        return target, idx

    def act_one(self, obs: np.ndarray) -> int:
        st = decode_observation(obs, self.sector)
        target, order = self.targets(st)
        down = [i for i in order if target[i] < st["speed"][i] - 1e-9]
        if down:
            tte = [st["distance"][i] / st["speed"][i] if not st["on_exit"][i] else -1.0 for i in down]
            return _encode(down[int(np.argmin(tte))], -1)
        for i in order:
            if target[i] > st["speed"][i] + 1e-9:
                return _encode(i, +1)
        return 0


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

    def act_one(self, obs: np.ndarray) -> int:
        s = self.sector
        st = decode_observation(obs, s)
        idx = np.flatnonzero(st["active"])
        if idx.size == 0:
            return 0
        # track direction: towards the merge on an entry route, +x on the exit
        t = np.deg2rad(st["angle"][idx])
        on_exit = st["on_exit"][idx]
        ux = np.where(on_exit, 1.0, -np.cos(t))
        uy = np.where(on_exit, 0.0, -np.sin(t))
        v = st["speed"][idx]
        px, py = st["x"][idx], st["y"][idx]
        vx, vy = v * ux, v * uy
        dv = np.zeros(idx.size)  # requested speed change along track [m/s]
        for a in range(idx.size):
            for b in range(a + 1, idx.size):
                rx, ry = px[b] - px[a], py[b] - py[a]
                wx, wy = vx[b] - vx[a], vy[b] - vy[a]
                w2 = wx * wx + wy * wy
                t_cpa = -(rx * wx + ry * wy) / w2 if w2 > 1e-9 else 0.0
                if t_cpa < 0 or t_cpa > self.t_lookahead:
                    continue
                cx, cy = rx + wx * t_cpa, ry + wy * t_cpa  # b relative to a at CPA
                d_cpa = np.hypot(cx, cy)
                if d_cpa >= self.r_protect:
                    continue
                if d_cpa < 1e-6:  # head-on along the line: push apart along the relative position
                    nx, ny = -rx, -ry
                    nrm = np.hypot(nx, ny) or 1.0
                else:
                    nx, ny = -cx, -cy
                    nrm = d_cpa
                nx, ny = nx / nrm, ny / nrm
                mag = (self.r_protect - d_cpa) / max(t_cpa, 1.0)
                # a moves along -CPA (away from b); b the opposite; keep the along-track part
                dv[a] += 0.5 * mag * (nx * ux[a] + ny * uy[a])
                dv[b] -= 0.5 * mag * (nx * ux[b] + ny * uy[b])
        conflicted = np.abs(dv) > 1e-9
        if conflicted.any():
            # honour the largest requested change that the envelope allows
            order = np.argsort(-np.abs(dv))
            for k in order:
                if not conflicted[k]:
                    break
                delta = 1 if dv[k] > 0 else -1
                vk = v[k]
                if (delta > 0 and vk < s.v_max) or (delta < 0 and vk > s.v_min):
                    return _encode(int(idx[k]), delta)
            return 0
        # no conflict: recover towards v_max, earliest arrival first
        for k in range(idx.size):
            if v[k] < s.v_max - 1e-9 and not self._would_conflict(k, px, py, vx, vy, ux, uy, v):
                return _encode(int(idx[k]), +1)
        return 0

    def _would_conflict(self, k, px, py, vx, vy, ux, uy, v) -> bool:
        """Would speeding ``k`` up by one step create a conflict within the look-ahead?"""
        nvx, nvy = vx.copy(), vy.copy()
        nv = v[k] + self.sector.v_step
        nvx[k], nvy[k] = nv * ux[k], nv * uy[k]
        for b in range(px.size):
            if b == k:
                continue
            rx, ry = px[b] - px[k], py[b] - py[k]
            wx, wy = nvx[b] - nvx[k], nvy[b] - nvy[k]
            w2 = wx * wx + wy * wy
            t_cpa = -(rx * wx + ry * wy) / w2 if w2 > 1e-9 else 0.0
            if 0 <= t_cpa <= self.t_lookahead and np.hypot(rx + wx * t_cpa, ry + wy * t_cpa) < self.r_protect:
                return True
        return False


RULES = {"NoAction": NoAction, "FCFS": FCFS, "MVP": MVP}
