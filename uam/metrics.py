"""Episode metrics and the statistics used to report them (numpy only).

Per episode (:func:`episode_record`): success, collision, length [steps],
return, crossing times, commands and invalid commands, and where along the
route speed-ups and slow-downs were given. Over a set of episodes
(:func:`summarize`): success with a 95 % Wilson interval, mean crossing time
per aircraft (aircraft of successful episodes, as the paper), invalid share of
all commands (commands that changed nothing) and the share sent to aircraft
not in the sector (the paper's "invalid actions"), mean episode length,
commands per aircraft. Over training seeds (:func:`across_seeds`): mean,
min, max and the interquartile mean with a bootstrap interval.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from uam.core import MergeSim

__all__ = [
    "ActionLog",
    "episode_record",
    "summarize",
    "wilson_interval",
    "z_test_proportion",
    "mcnemar_test",
    "cv_curve",
    "normal_cdf",
    "interquartile_mean",
    "across_seeds",
    "poisson_interval",
    "stream_metrics",
]

BIN_WIDTH = 300.0
"""Width of the distance-travelled bins of the action distribution [m]."""


def normal_cdf(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def wilson_interval(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion (95 % by default)."""
    if n <= 0:
        return (math.nan, math.nan)
    p = successes / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, centre - half), min(1.0, centre + half))


def z_test_proportion(p: float, p0: float, n: int) -> tuple[float, float]:
    """One-sided Z-test for a proportion, H1: p < p0 (the paper's Eq. 29).

    Returns ``(Z, p_value)`` with ``Z = (p - p0) / sqrt(p0 (1 - p0) / n)``.
    """
    if not (0 < p0 < 1) or n <= 0:
        raise ValueError(f"p0 must be in (0, 1) and n >= 1; got p0={p0!r}, n={n!r}")
    z = (p - p0) / math.sqrt(p0 * (1 - p0) / n)
    return z, normal_cdf(z)


def mcnemar_test(a: Sequence[bool], b: Sequence[bool]) -> dict[str, float]:
    """Exact two-sided McNemar test on paired successes ``a`` and ``b``.

    Returns the discordant counts (``a_only``: a succeeded where b failed, and
    ``b_only``) and the exact binomial p-value.
    """
    a = np.asarray(a, dtype=bool)
    b = np.asarray(b, dtype=bool)
    if a.shape != b.shape:
        raise ValueError(f"a and b must be paired (same length); got {a.shape} and {b.shape}")
    n01 = int((a & ~b).sum())
    n10 = int((~a & b).sum())
    n = n01 + n10
    if n == 0:
        return {"a_only": 0, "b_only": 0, "p_value": 1.0}
    k = min(n01, n10)
    # binomial(n, 1/2) lower tail in log space (2**n overflows a float beyond n ~ 1000)
    logs = [math.lgamma(n + 1) - math.lgamma(i + 1) - math.lgamma(n - i + 1) - n * math.log(2.0) for i in range(k + 1)]
    top = max(logs)
    tail = math.exp(top) * sum(math.exp(x - top) for x in logs)
    return {"a_only": n01, "b_only": n10, "p_value": min(1.0, 2.0 * tail)}


def cv_curve(values: Sequence[float], step: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """Coefficient of variation sigma/mu of the first k values, every ``step`` (Part III ch. 3)."""
    v = np.asarray(values, dtype=float)
    v = v[~np.isnan(v)]
    ks = np.arange(step, v.size + 1, step)
    cv = np.array([np.std(v[:k]) / np.mean(v[:k]) if np.mean(v[:k]) != 0 else np.nan for k in ks])
    return ks, cv


def _iqm_weights(n: int) -> np.ndarray:
    """Weight of each of ``n`` sorted values in the interquartile mean (they sum to 1)."""
    edges = np.arange(n + 1) / n
    return np.clip(np.minimum(edges[1:], 0.75) - np.maximum(edges[:-1], 0.25), 0.0, None) / 0.5


def interquartile_mean(values: Sequence[float]) -> float:
    """Interquartile mean (IQM): the mean of the middle 50 % of ``values``.

    As in Agarwal et al. 2021, "Deep reinforcement learning at the edge of the
    statistical precipice": the mean of the empirical quantile function over
    [0.25, 0.75]. Each of the ``n`` sorted values holds 1/n of the mass; a value
    straddling a quartile counts with the fraction inside, so ``n`` need not be a
    multiple of 4: IQM([1, 2, 3, 4]) = (2 + 3) / 2 = 2.5, and five values weigh
    0, 0.3, 0.4, 0.3, 0 (IQM([1, 2, 3, 4, 10]) = 3.0). One value is its own IQM;
    no values give NaN.
    """
    v = np.sort(np.asarray(values, dtype=float).ravel())
    if v.size == 0:
        return math.nan
    return float(_iqm_weights(v.size) @ v)


def across_seeds(
    values: Sequence[float], resamples: int = 2000, confidence: float = 0.95, seed: int = 0
) -> dict[str, float]:
    """One figure over training seeds: ``n``, ``mean``, ``min``, ``max``, ``iqm``
    (:func:`interquartile_mean`) and its percentile-bootstrap interval
    ``iqm_ci_low``, ``iqm_ci_high``.

    The bootstrap resamples the seeds with replacement ``resamples`` times from
    ``numpy.random.default_rng(seed)`` (so it is reproducible) and takes the
    ``(1 - confidence) / 2`` and ``(1 + confidence) / 2`` quantiles of the
    resampled IQMs. NaN values (e.g. no crossing time where no episode
    succeeded) are left out and not counted in ``n``; with none left every
    figure is NaN.
    """
    if not (isinstance(resamples, int) and resamples >= 1):
        raise ValueError(f"resamples must be an integer >= 1; got {resamples!r}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1); got {confidence!r}")
    v = np.asarray(values, dtype=float).ravel()
    v = v[~np.isnan(v)]
    n = int(v.size)
    if n == 0:
        nan = math.nan
        return {"n": 0, "mean": nan, "min": nan, "max": nan, "iqm": nan, "iqm_ci_low": nan, "iqm_ci_high": nan}
    rng = np.random.default_rng(seed)
    boot = np.sort(v[rng.integers(0, n, size=(resamples, n))], axis=1) @ _iqm_weights(n)
    lo, hi = np.quantile(boot, [(1 - confidence) / 2, (1 + confidence) / 2])
    return {
        "n": n,
        "mean": float(v.mean()),
        "min": float(v.min()),
        "max": float(v.max()),
        "iqm": interquartile_mean(v),
        "iqm_ci_low": float(lo),
        "iqm_ci_high": float(hi),
    }


class ActionLog:
    """Counts of speed-ups and slow-downs by distance travelled along the path."""

    def __init__(self, crossing_distance: float):
        self.n_bins = int(math.ceil(crossing_distance / BIN_WIDTH))
        self.up = np.zeros(self.n_bins, dtype=np.int64)
        self.down = np.zeros(self.n_bins, dtype=np.int64)

    def add(self, progress: float, delta: int) -> None:
        b = min(int(progress // BIN_WIDTH), self.n_bins - 1)
        if delta > 0:
            self.up[b] += 1
        elif delta < 0:
            self.down[b] += 1


def episode_record(
    sim: MergeSim,
    episode: int,
    ret: float,
    n_actions: int,
    n_invalid: int,
    log: ActionLog,
    n_inactive: int = 0,
) -> dict:
    """One finished episode as a flat record."""
    ct = sim.crossing_times
    exited = ~np.isnan(ct)
    return {
        "episode": int(episode),
        "success": bool(sim.success),
        "collision": bool(sim.collision),
        "length": int(sim.steps),
        "return": float(ret),
        "mean_crossing_time": float(ct[exited].mean()) if exited.any() else math.nan,
        "crossing_times": ct.tolist(),
        "n_aircraft": int(sim.n),
        "n_actions": int(n_actions),
        "n_invalid": int(n_invalid),
        "n_inactive": int(n_inactive),
        "commands_per_aircraft": n_actions / sim.n,
        "speed_up_by_distance": log.up.tolist(),
        "slow_down_by_distance": log.down.tolist(),
    }


def summarize(records: Iterable[dict]) -> dict:
    """Aggregate episode records into the paper's section 5.1 figures."""
    recs = list(records)
    n = len(recs)
    if n == 0:
        raise ValueError("records must be a non-empty list of episode records; got none")
    succ = np.array([r["success"] for r in recs])
    k = int(succ.sum())
    lo, hi = wilson_interval(k, n)
    won = [np.asarray(r["crossing_times"], float) for r, s in zip(recs, succ) if s]
    ct = np.concatenate(won) if won else np.array([])
    n_act = sum(r["n_actions"] for r in recs)
    n_inv = sum(r["n_invalid"] for r in recs)
    n_ina = sum(r.get("n_inactive", 0) for r in recs)
    return {
        "episodes": n,
        "successes": k,
        "success_rate": k / n,
        "success_ci_low": lo,
        "success_ci_high": hi,
        "mean_crossing_time": float(ct.mean()) if ct.size else math.nan,
        "std_crossing_time": float(ct.std()) if ct.size else math.nan,
        "invalid_share": n_inv / n_act if n_act else 0.0,
        "inactive_share": n_ina / n_act if n_act else 0.0,
        "n_commands": int(n_act),
        "n_invalid": int(n_inv),
        "mean_length": float(np.mean([r["length"] for r in recs])),
        "mean_return": float(np.mean([r["return"] for r in recs])),
        "commands_per_aircraft": float(np.mean([r["commands_per_aircraft"] for r in recs])),
        # the return under every objective the records carry (uam_baselines.evaluation.evaluate: return_paper, ...)
        **{
            f"mean_{k}": float(np.mean([r[k] for r in recs]))
            for k in sorted(recs[0])
            if k.startswith("return_") and all(k in r for r in recs)
        },
    }


def poisson_interval(k: int, exposure: float = 1.0, level: float = 0.95) -> tuple[float, float]:
    """Exact (Garwood) interval for a Poisson rate: ``k`` events over ``exposure`` (95 % by default).

    The bounds solve ``P(X >= k; mu) = (1 - level) / 2`` and ``P(X <= k; mu) = (1 - level) / 2``
    by bisection on the Poisson distribution function (numpy only); the lower bound is 0
    for ``k = 0``.
    """
    if exposure <= 0:
        return (math.nan, math.nan)
    a = (1.0 - level) / 2.0
    i = np.arange(k + 1)
    log_fact = np.concatenate([[0.0], np.cumsum(np.log(np.arange(1, k + 1)))])  # log(j!) for j = 0..k

    def cdf(x: int, mu: float) -> float:  # P(X <= x), x <= k
        if mu <= 0:
            return 1.0
        return float(np.exp(i[: x + 1] * math.log(mu) - mu - log_fact[: x + 1]).sum())

    def solve(f, lo: float, hi: float) -> float:
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if f(mid):
                hi = mid
            else:
                lo = mid
        return 0.5 * (lo + hi)

    top = k + 10.0 * math.sqrt(k + 1.0) + 10.0
    upper = solve(lambda mu: cdf(k, mu) <= a, float(k), top)
    lower = 0.0 if k == 0 else solve(lambda mu: 1.0 - cdf(k - 1, mu) >= a, 0.0, float(k))
    return (lower / exposure, upper / exposure)


def stream_metrics(records, sector, stream=None) -> dict[str, float]:
    """The operational figures of one or more stream episodes (:func:`uam.stream.stream_records`),
    pooled over their aircraft and hours.

    * ``losses``: encounters within the inner boundary; ``los_per_flight_hour`` (per aircraft
      flight hour in the sector, with its 95 % exact Poisson interval ``los_ci_low`` /
      ``los_ci_high``) and ``los_per_sector_hour`` (per simulated hour);
    * ``arrivals_per_hour`` (aircraft scheduled to arrive before the end, per hour: the
      realized demand) and ``throughput_per_hour`` (aircraft out per hour);
    * ``mean_delay``, ``p95_delay`` [s]: over the aircraft that left, time from the scheduled
      arrival to the exit (the entry wait included) minus the unimpeded crossing at the
      entry speed (:func:`uam.stream.unimpeded_crossing`); negative when a controller flies
      an aircraft faster than its entry speed. ``mean_entry_wait`` [s], ``mean_crossing_time``;
    * ``commands_per_aircraft`` (over the aircraft that entered);
    * ``slot_occupancy`` (mean share of the slots taken), ``all_slots_full`` (share of the
      steps with every slot taken), ``mean_waiting`` (aircraft waiting, averaged over steps),
      ``waiting_at_end``, ``in_sector_at_end``;
    * ``hours``, ``flight_hours``, ``aircraft`` (entered), ``episodes``.
    """
    recs = [records] if isinstance(records, dict) else list(records)
    if not recs:
        raise ValueError("records must be one stream record or a non-empty list of them; got none")
    flight = waits = cross = 0.0
    d_all, n_in, n_out, n_sched, cmds, los, secs = [], 0, 0, 0, 0, 0, 0.0
    occ = full = wait_steps = steps = 0
    waiting_end = in_sector_end = 0
    for r in recs:
        t = r["time"]
        entered = np.isfinite(r["entered"])
        exited = np.isfinite(r["exited"])
        due = r["scheduled"] <= t + 1e-9
        flight += float(np.sum(np.where(exited, r["exited"], t)[entered] - r["entered"][entered]))
        unimpeded = sector.crossing_distance / r["entry_speed"][exited]
        d_all.append(r["exited"][exited] - r["scheduled"][exited] - unimpeded)
        waits += float(np.sum(r["entered"][entered] - r["scheduled"][entered]))
        cross += float(np.sum(r["exited"][exited] - r["entered"][exited]))
        n_in += int(entered.sum())
        n_out += int(exited.sum())
        n_sched += int(due.sum())
        cmds += int(r["commands"][entered].sum())
        los += int(r["n_los"])
        secs += t
        occ += r["occupancy_steps"] * 1.0 / max(r["slots"], 1)
        full += r["full_steps"]
        wait_steps += r["waiting_steps"]
        steps += r["steps"]
        waiting_end += int((due & ~entered).sum())
        in_sector_end += int((entered & ~exited).sum())
    d = np.concatenate(d_all) if d_all else np.zeros(0)
    hours = secs / 3600.0
    fh = flight / 3600.0
    lo, hi = poisson_interval(los, fh)
    return {
        "episodes": len(recs),
        "hours": hours,
        "flight_hours": fh,
        "aircraft": n_in,
        "losses": los,
        "los_per_flight_hour": los / fh if fh > 0 else math.nan,
        "los_ci_low": lo,
        "los_ci_high": hi,
        "los_per_sector_hour": los / hours if hours > 0 else math.nan,
        "arrivals_per_hour": n_sched / hours if hours > 0 else math.nan,
        "throughput_per_hour": n_out / hours if hours > 0 else math.nan,
        "mean_delay": float(d.mean()) if d.size else math.nan,
        "p95_delay": float(np.percentile(d, 95)) if d.size else math.nan,
        "mean_entry_wait": waits / n_in if n_in else math.nan,
        "mean_crossing_time": cross / n_out if n_out else math.nan,
        "commands_per_aircraft": cmds / n_in if n_in else math.nan,
        "slot_occupancy": occ / steps if steps else math.nan,
        "all_slots_full": full / steps if steps else math.nan,
        "mean_waiting": wait_steps / steps if steps else math.nan,
        "waiting_at_end": waiting_end,
        "in_sector_at_end": in_sector_end,
    }
