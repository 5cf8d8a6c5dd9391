"""The per-aircraft view of the merging point (after Brittain & Wei's D2MA), batched.

Pure numpy functions of a :class:`~uam.core.BatchSim`'s state, over ``(B, N)``
and ``(B, N, N)`` arrays (no Python loop over episodes), so that one copy of
each rule serves both the PettingZoo env (:class:`uam.MergeParallelEnv`, its
``B = 1`` view ``sim.batch``) and lock-step evaluation of decentralized
controllers over many episodes (``uam_baselines.evaluation.evaluate``).

Every function takes ``members`` (bool ``(B, N)``): the aircraft the env reports
this step (the agents before the step and those that arrived, so an aircraft
that just left or collided is still one). Observations and rewards are computed
*among* the members: an aircraft outside them is nobody's intruder and gets
zeros, and so does a member that has not arrived yet (``WAITING``). ``rows``
(optional integer index array) restricts the computation to those batch rows
(outputs then have ``len(rows)`` rows).

With the ``fast`` extra (numba, :data:`uam._kernels.AVAILABLE`) and a sim on the
numba backend, compiled loops do the same arithmetic in the same order (distances
from the sim's ``pair_d``, the same ``hypot``), so both backends give bit-identical
observations and rewards (``tests/test_eval_decentralized.py`` checks).

Tie order: the K closest intruders are picked by a stable argsort of the
distances in the order the aircraft are given: slot order, which is arrival order
in the paper's episodes; in a stream (recycled slots) :class:`uam.MergeParallelEnv`
gives them in stream (arrival) order instead, so ties go the same way.

This module knows nothing of Gymnasium or PettingZoo.
"""

from __future__ import annotations

import math

import numpy as np

from uam import _kernels as K
from uam.core import ACTIVE, COLLIDED, LEFT, WAITING, BatchSim, reward_sum, team_reward_terms
from uam.params import LocalRewardParams, RewardParams, check
from uam.scenario import EXIT

__all__ = [
    "OWN_FEATURES",
    "INTRUDER_FEATURES",
    "agents",
    "reported",
    "observation_size",
    "relevance",
    "local_observations",
    "local_rewards",
    "team_rewards",
]

OWN_FEATURES = ("route_angle", "speed", "distance_to_merge", "progress")
INTRUDER_FEATURES = ("present", "distance", "along_track_gap", "speed", "same_segment")


def agents(sim: BatchSim, skip_idle: bool = True) -> np.ndarray:
    """``(B, N)``: the agents of :class:`uam.MergeParallelEnv` in each episode: the aircraft in
    the sector (``skip_idle``), or every aircraft not finished yet (``skip_idle=False``: those
    not arrived are agents with no say); nobody once the episode is over."""
    a = sim.active.copy() if skip_idle else sim.status <= ACTIVE
    a &= ~sim.terminated[:, None]
    return a


def reported(before: np.ndarray, sim: BatchSim) -> np.ndarray:
    """``(B, N)``: the aircraft a step of :class:`uam.MergeParallelEnv` reports (its five dicts'
    keys): the agents ``before`` the step and the aircraft that arrived in it, except one that
    arrives on the step the episode ends (it never acted)."""
    return before | (sim.arrived & ~sim.terminated[:, None])


def observation_size(k_intruders: int) -> int:
    """Length of one aircraft's observation: ``4 + 5 K``."""
    return len(OWN_FEATURES) + len(INTRUDER_FEATURES) * int(k_intruders)


def _take(sim: BatchSim, rows: np.ndarray | None):
    if rows is None:
        return lambda a: a
    rows = np.asarray(rows, dtype=np.int64)
    return lambda a: a[rows]


def relevance(sim: BatchSim, members: np.ndarray, rows: np.ndarray | None = None):
    """Distances ``d``, relevance ``rel`` and same-segment flags ``same``, each ``(B, N, N)``.

    ``rel[b, i, j]``: aircraft j is a relevant intruder of aircraft i (both
    members, i != j, and: on the same route segment; or both on entry routes,
    which converge; or one on the exit route and one on an entry route, both
    within the outer boundary of the merge point).
    """
    s = sim.sector
    take = _take(sim, rows)
    L = s.route_length
    x, y = take(sim.x), take(sim.y)
    d = np.hypot(x[:, :, None] - x[:, None, :], y[:, :, None] - y[:, None, :])
    p = take(sim.progress)
    on_exit = p >= L
    seg = np.where(on_exit, EXIT, take(sim.route_angle))
    same = seg[:, :, None] == seg[:, None, :]
    both_entry = ~on_exit[:, :, None] & ~on_exit[:, None, :]
    near = np.abs(L - p) < s.outer_boundary
    mixed = (on_exit[:, :, None] != on_exit[:, None, :]) & near[:, :, None] & near[:, None, :]
    rel = same | both_entry | mixed
    m = np.asarray(members, dtype=bool)
    rel &= m[:, :, None] & m[:, None, :]
    n = sim.n
    rel[:, np.arange(n), np.arange(n)] = False
    return d, rel, same


def _rows(sim: BatchSim, rows: np.ndarray | None) -> np.ndarray:
    return np.arange(sim.batch_size) if rows is None else np.asarray(rows, dtype=np.int64).reshape(-1)


def _compiled(sim: BatchSim, backend: str | None) -> bool:
    check(backend in (None, "numba", "numpy"), "backend", "None (the sim's), 'numba' or 'numpy'", backend)
    check(
        backend != "numba" or K.AVAILABLE,
        "backend",
        "None or 'numpy' (numba is not installed: pip install 'uam-merge[fast]')",
        backend,
    )
    return (backend or sim.backend) == "numba"


_PAIR_INDEX: dict[int, np.ndarray] = {}


def _pair_index(sim: BatchSim) -> np.ndarray:
    """(N, N): the column of ``sim.pair_d`` holding the distance of aircraft i and j."""
    idx = _PAIR_INDEX.get(sim.n)
    if idx is None:
        idx = np.zeros((sim.n, sim.n), dtype=np.int64)
        p = np.arange(sim.pair_i.size)
        idx[sim.pair_i, sim.pair_j] = p
        idx[sim.pair_j, sim.pair_i] = p
        _PAIR_INDEX[sim.n] = idx
    return idx


def local_observations(
    sim: BatchSim,
    members: np.ndarray,
    k_intruders: int,
    rows: np.ndarray | None = None,
    owners: np.ndarray | None = None,
    out: np.ndarray | None = None,
    backend: str | None = None,
) -> np.ndarray:
    """Observations ``(B, N, 4 + 5K)``, float32, of every aircraft slot (see
    :class:`uam.MergeParallelEnv`, "Observation Space"): ownship features and the
    K closest relevant intruders among ``members``; zeros for a slot that is not a
    member or has not arrived. ``members`` covers the selected ``rows``.

    ``owners`` (bool, like ``members``): compute only these slots' observations
    (the others are zeros; intruders are still all members). ``backend``: None
    (the sim's), ``"numba"`` or ``"numpy"``.
    """
    s, k = sim.sector, int(k_intruders)
    mem = np.asarray(members, dtype=bool)
    nb, n = mem.shape
    shape = (nb, n, observation_size(k))
    if out is None:
        out = np.zeros(shape, dtype=np.float32)
    else:
        out[...] = 0.0
    own_mask = mem if owners is None else mem & np.asarray(owners, dtype=bool)
    if not own_mask.any():
        return out
    if _compiled(sim, backend):
        prm = np.array([s.route_length, s.v_min, s.v_max, s.outer_boundary])
        _observe(_rows(sim, rows), np.ascontiguousarray(own_mask), np.ascontiguousarray(mem), sim.status,
                 sim.progress, sim.speed, sim.route_angle, sim.pair_d, _pair_index(sim), prm, k, out)  # fmt: skip
        return out
    take = _take(sim, rows)
    status = take(sim.status)
    mem = mem & (status != WAITING)  # one not yet arrived observes zeros and is nobody's intruder
    own_mask = own_mask & mem
    L = s.route_length
    p = take(sim.progress)
    vn = (take(sim.speed) - s.v_min) / (s.v_max - s.v_min) * 2.0 - 1.0
    own = out[..., :4]
    own[..., 0] = np.where(p >= L, EXIT, take(sim.route_angle)) / 180.0 - 1.0
    own[..., 1] = vn
    own[..., 2] = np.minimum(np.abs(L - p), L) / L * 2.0 - 1.0  # an aircraft that just left: L
    own[..., 3] = np.clip((p - L) / L, -1.0, 1.0)
    own[~own_mask] = 0.0
    kk = min(k, n - 1)
    if kk <= 0:
        return out
    d, rel, same = relevance(sim, mem, rows)
    rel &= own_mask[:, :, None]
    dm = np.where(rel, d, np.inf)
    order = np.argsort(dm, axis=2, kind="stable")[:, :, :kk]
    dsel = np.take_along_axis(dm, order, axis=2)
    present = np.isfinite(dsel)
    bi = np.arange(nb)[:, None, None]
    block = out[..., 4 : 4 + 5 * kk].reshape(nb, n, kk, 5)
    block[..., 0] = present
    block[..., 1] = np.where(present, dsel / s.outer_boundary, 0.0)
    block[..., 2] = np.where(present, np.clip((p[bi, order] - p[:, :, None]) / L, -2, 2), 0.0)
    block[..., 3] = np.where(present, vn[bi, order], 0.0)
    block[..., 4] = np.where(present, np.take_along_axis(same, order, axis=2), 0.0)
    return out


def local_rewards(
    sim: BatchSim,
    members: np.ndarray,
    commanded: np.ndarray,
    params: LocalRewardParams,
    rows: np.ndarray | None = None,
    backend: str | None = None,
) -> np.ndarray:
    """Brittain-style per-aircraft rewards ``(B, N)`` after a step (see
    :class:`uam.MergeParallelEnv`, "Rewards"); 0 for a slot that is not a member.

    ``commanded`` (bool ``(B, N)``): the aircraft whose command this step asked
    for a speed change. The conflict shaping looks at the closest relevant
    intruder among the members still flying.
    """
    s, rp = sim.sector, params
    mem = np.asarray(members, dtype=bool)
    r = np.zeros(mem.shape)
    if not mem.any():
        return r
    cmd = np.asarray(commanded, dtype=bool)
    if _compiled(sim, backend):
        prm = np.array([s.route_length, s.v_min, s.v_max, s.outer_boundary, s.inner_boundary])
        lp = np.array([rp.collision, rp.conflict, rp.speed, rp.command])
        _reward(_rows(sim, rows), np.ascontiguousarray(mem), np.ascontiguousarray(cmd), sim.status, sim.progress,
                sim.speed, sim.route_angle, sim.pair_d, _pair_index(sim), prm, lp, r)  # fmt: skip
        return r
    take = _take(sim, rows)
    status = take(sim.status)
    flying = (status == ACTIVE) & mem
    v = (take(sim.speed) - s.v_min) / (s.v_max - s.v_min)
    r += np.where(flying | ((status == LEFT) & mem), rp.speed * v, 0.0)
    r += np.where(cmd & mem, rp.command, 0.0)
    r[(status == COLLIDED) & mem] = rp.collision
    if np.count_nonzero(flying.sum(axis=1) > 1):
        d, rel, _ = relevance(sim, flying, rows)
        dm = np.where(rel, d, np.inf).min(axis=2)
        w = 1.0 - (dm - s.inner_boundary) / (s.outer_boundary - s.inner_boundary)
        shaping = np.where(dm < s.outer_boundary, rp.conflict * np.clip(w, 0.0, 1.0), 0.0)
        r[flying] += shaping[flying]
    return r


def team_rewards(
    sim: BatchSim,
    members: np.ndarray,
    commanded: np.ndarray,
    params: RewardParams,
) -> np.ndarray:
    """The paper's team reward (Eq. 26) for every member ``(B, N)``: the episode's
    reward (the sum of :func:`uam.core.team_reward_terms`' columns) for each member
    that has arrived, 0 otherwise. ``commanded`` (bool ``(B,)``): the episode's step
    carried a speed-change command. Over the whole batch (the terms need it)."""
    t = team_reward_terms(sim, np.asarray(commanded, dtype=bool), params)
    team = reward_sum(t)
    got = np.asarray(members, dtype=bool) & (sim.status != WAITING)
    return np.where(got, team[:, None], 0.0)


# -- compiled loops (same arithmetic, same order as the numpy code above) ------
if K.AVAILABLE:
    import numba

    _jit = numba.njit(cache=True, nogil=True)
else:  # pragma: no cover - without the fast extra

    def _jit(f):
        return f


@_jit
def _relevant(pi, pj, ai, aj, L, outer):
    """Is aircraft j (progress ``pj``, route angle ``aj``) a relevant intruder of i?"""
    ei, ej = pi >= L, pj >= L
    si = EXIT if ei else ai
    sj = EXIT if ej else aj
    if si == sj:
        return True, True
    if not ei and not ej:
        return True, False
    mixed = ei != ej and abs(L - pi) < outer and abs(L - pj) < outer
    return mixed, False


@_jit
def _observe(rows, owners, members, status, progress, speed, angle, pair_d, pidx, prm, k, out):
    """Observations of the ``owners`` among ``members`` into ``out`` (R, N, 4 + 5K), zeroed."""
    L, v_min, v_max, outer = prm[0], prm[1], prm[2], prm[3]
    nr, n = members.shape
    bd = np.empty(max(k, 1))
    bj = np.empty(max(k, 1), dtype=np.int64)
    for r in range(nr):
        b = rows[r]
        for i in range(n):
            if not (owners[r, i] and members[r, i]) or status[b, i] == WAITING:
                continue
            p = progress[b, i]
            vn = (speed[b, i] - v_min) / (v_max - v_min) * 2.0 - 1.0
            out[r, i, 0] = np.float32((EXIT if p >= L else angle[b, i]) / 180.0 - 1.0)
            out[r, i, 1] = np.float32(vn)
            out[r, i, 2] = np.float32(min(abs(L - p), L) / L * 2.0 - 1.0)
            out[r, i, 3] = np.float32(min(max((p - L) / L, -1.0), 1.0))
            c = 0  # the k closest relevant intruders, by distance, ties in slot order
            for j in range(n):
                if j == i or not members[r, j] or status[b, j] == WAITING:
                    continue
                rel, _ = _relevant(p, progress[b, j], angle[b, i], angle[b, j], L, outer)
                if not rel:
                    continue
                d = pair_d[b, pidx[i, j]]
                if c == k and not d < bd[k - 1]:
                    continue
                pos = c if c < k else k - 1
                while pos > 0 and bd[pos - 1] > d:
                    if pos < k:
                        bd[pos] = bd[pos - 1]
                        bj[pos] = bj[pos - 1]
                    pos -= 1
                bd[pos] = d
                bj[pos] = j
                if c < k:
                    c += 1
            for q in range(c):
                j = bj[q]
                pj = progress[b, j]
                _, same = _relevant(p, pj, angle[b, i], angle[b, j], L, outer)
                o = 4 + 5 * q
                out[r, i, o] = np.float32(1.0)
                out[r, i, o + 1] = np.float32(bd[q] / outer)
                out[r, i, o + 2] = np.float32(min(max((pj - p) / L, -2.0), 2.0))
                out[r, i, o + 3] = np.float32((speed[b, j] - v_min) / (v_max - v_min) * 2.0 - 1.0)
                out[r, i, o + 4] = np.float32(1.0 if same else 0.0)


@_jit
def _reward(rows, members, commanded, status, progress, speed, angle, pair_d, pidx, prm, lp, out):
    """Local rewards of the ``members`` into ``out`` (R, N)."""
    L, v_min, v_max, outer, inner = prm[0], prm[1], prm[2], prm[3], prm[4]
    w_collision, w_conflict, w_speed, w_command = lp[0], lp[1], lp[2], lp[3]
    nr, n = members.shape
    for r in range(nr):
        b = rows[r]
        for i in range(n):
            out[r, i] = 0.0
            if not members[r, i]:
                continue
            st = status[b, i]
            v = (speed[b, i] - v_min) / (v_max - v_min)
            x = 0.0 + (w_speed * v if st == ACTIVE or st == LEFT else 0.0)
            x = x + (w_command if commanded[r, i] else 0.0)
            if st == COLLIDED:
                x = w_collision
            if st == ACTIVE:
                dm = math.inf
                p = progress[b, i]
                for j in range(n):
                    if j == i or not members[r, j] or status[b, j] != ACTIVE:
                        continue
                    rel, _ = _relevant(p, progress[b, j], angle[b, i], angle[b, j], L, outer)
                    if rel:
                        dm = min(dm, pair_d[b, pidx[i, j]])
                w = 1.0 - (dm - inner) / (outer - inner)
                x = x + (w_conflict * min(max(w, 0.0), 1.0) if dm < outer else 0.0)
            out[r, i] = x
