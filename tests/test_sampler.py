"""The batched scenario sampler (uam.scenario.sample_batch, make_vec's default): the same
distribution as sample_scenario, tested by its statistics; loading a batch flies exactly as
loading its scenarios; the vector env is reproducible from a seed."""

from __future__ import annotations

import gymnasium
import numpy as np
import pytest

import uam
from uam.core import BatchSim
from uam.scenario import sample_batch, sample_scenario
from uam.vector import MergeVectorEnv

stats = pytest.importorskip("scipy.stats")

K = 6000  # scenarios per sampler in the statistical comparisons


def _sequential(traffic, k=K, seed=1):
    rng = np.random.default_rng(seed)
    return [sample_scenario(rng, traffic) for _ in range(k)]


def _batched(traffic, k=K, seed=2):
    b = sample_batch(np.random.default_rng(seed), k, traffic)
    return [b.scenario(i) for i in range(k)]


def _chi2_p(a, b) -> float:
    """p-value of a chi-square test that two count vectors over the same categories come from
    one distribution (categories with fewer than 10 counts in all are pooled)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    keep = (a + b) >= 10
    table = np.array([np.append(a[keep], a[~keep].sum()), np.append(b[keep], b[~keep].sum())])
    table = table[:, table.sum(axis=0) > 0]
    if table.shape[1] < 2:
        return 1.0
    return float(stats.chi2_contingency(table)[1])


def _ks_p(x, y) -> float:
    """p-value of the two-sample Kolmogorov-Smirnov test (discrete data make it conservative)."""
    return float(stats.ks_2samp(x, y).pvalue)


def _statistics(scenarios, traffic):
    grid = list(uam.SectorParams().entry_angles)
    n = traffic.n_aircraft
    counts = np.bincount([len(s.entry_angles) for s in scenarios], minlength=len(grid) + 1)
    angles = np.bincount([grid.index(a) for s in scenarios for a in s.entry_angles], minlength=len(grid))
    # aircraft on the episode's first route, by the number of routes (one figure per episode)
    share = np.zeros((len(grid) + 1, n + 1))
    for s in scenarios:
        share[len(s.entry_angles), s.routes.count(s.entry_angles[0])] += 1
    first = [s.arrival_times[0] for s in scenarios]
    last = [s.arrival_times[-1] for s in scenarios]
    gaps = []  # each episode's mean same-route gap (one figure per episode: they are independent)
    for s in scenarios:
        g = []
        for a in s.entry_angles:
            t = [tt for r, tt in zip(s.routes, s.arrival_times) if r == a]
            g += np.diff([0.0] + t).tolist()
        gaps.append(float(np.mean(g)))
    speeds = np.unique([v for s in scenarios for v in s.entry_speeds], return_counts=True)
    blocked = np.bincount([n if s.blocked is None else s.blocked.index(True) for s in scenarios], minlength=n + 1)
    return dict(counts=counts, angles=angles, share=share.ravel(), first=first, last=last, gaps=gaps,
                speeds=speeds, blocked=blocked)  # fmt: skip


@pytest.mark.parametrize("preset", ["training", "figure2", "randomized"])
def test_batched_sampler_has_the_papers_distribution(preset):
    traffic = uam.traffic_preset(preset)
    a, b = _statistics(_sequential(traffic), traffic), _statistics(_batched(traffic), traffic)
    for key in ("counts", "angles", "share", "blocked"):
        assert _chi2_p(a[key], b[key]) > 1e-3, key
    for key in ("first", "last", "gaps"):
        assert _ks_p(a[key], b[key]) > 1e-3, key
    assert a["speeds"][0].tolist() == b["speeds"][0].tolist()
    assert _chi2_p(a["speeds"][1], b["speeds"][1]) > 1e-3
    # and every drawn scenario is a valid one of this traffic
    for sc in _batched(traffic, 300, seed=5):
        sc.validate(uam.SectorParams())
        assert list(sc.arrival_times) == sorted(sc.arrival_times)
        for r in sc.entry_angles:
            t = [tt for rr, tt in zip(sc.routes, sc.arrival_times) if rr == r]
            assert np.all(np.diff([0.0] + t) >= traffic.min_inter_arrival)


def test_the_statistics_see_a_wrong_sampler():
    """The comparison can fail: always 2 routes, or a mean gap of 21 s instead of 20 s, is seen."""
    traffic = uam.traffic_preset("training")
    a = _statistics(_sequential(traffic), traffic)
    other = _statistics(_batched(uam.TrafficParams(n_routes_choices=(2,))), traffic)
    assert _chi2_p(a["counts"], other["counts"]) < 1e-6
    slower = _statistics(_batched(uam.TrafficParams(inter_arrival_mean=21.0)), traffic)
    assert _ks_p(a["gaps"], slower["gaps"]) < 1e-6


def test_mixed_types_are_drawn_with_their_shares_and_entry_speeds():
    from uam.vehicles import with_vehicles

    traffic = with_vehicles(uam.TrafficParams(), "bluesky")
    a = _sequential(traffic, 3000)
    b = _batched(traffic, 3000)
    names = sorted({t.name for t in traffic.vehicles})

    def count(sc):
        return np.array([sum(t.name == n for s in sc for t in s.vehicles) for n in names])

    assert _chi2_p(count(a), count(b)) > 1e-3
    for s in b[:200]:
        for t, v in zip(s.vehicles, s.entry_speeds):
            assert v == (t.entry_speed if t.entry_speed is not None else traffic.entry_speed)


@pytest.mark.parametrize("backend", ["numpy", "auto"])
def test_load_batch_flies_as_loading_its_scenarios(backend):
    traffic = uam.traffic_preset("randomized")
    batch = sample_batch(np.random.default_rng(3), 12, traffic)
    a = BatchSim(uam.SectorParams(accel=1.0), 10, 6, backend=backend)
    b = BatchSim(uam.SectorParams(accel=1.0), 10, 6, backend=backend)
    idx = np.array([4, 0, 7, 11, 2, 9])
    a.load_batch(np.arange(6), batch, idx)
    b.load(np.arange(6), [batch.scenario(i) for i in idx])
    rng = np.random.default_rng(0)
    for _ in range(150):
        d = rng.integers(-1, 2, size=(6, 10)) * (rng.random((6, 10)) < 0.2)
        a.step(d)
        b.step(d)
        assert np.array_equal(a.floats, b.floats, equal_nan=True)
        assert np.array_equal(a.flags, b.flags) and np.array_equal(a.ends, b.ends)
    assert [a.scenarios[r] for r in range(6)] == [batch.scenario(i) for i in idx]
    assert list(a.scenarios) == [batch.scenario(i) for i in idx]


def test_make_vec_batched_is_reproducible_from_its_seed():
    def run(seed):
        envs = gymnasium.make_vec("uam/Merge-v0", num_envs=8)
        assert envs.sampler == "batched"
        envs.action_space.seed(0)
        out = [envs.reset(seed=seed)[0]]
        for _ in range(300):
            out.append(envs.step(envs.action_space.sample())[0])
        return np.stack(out), [envs.sim.scenarios[r] for r in range(8)]

    o1, s1 = run(4)
    o2, s2 = run(4)
    o3, _ = run(5)
    np.testing.assert_array_equal(o1, o2)
    assert s1 == s2
    assert not np.array_equal(o1, o3)
    # the sub-envs fly different episodes
    assert len({(sc.routes, sc.arrival_times) for sc in s1}) == 8


def test_batched_sampler_refuses_per_env_seeds_and_bad_names():
    envs = MergeVectorEnv(num_envs=2)
    with pytest.raises(ValueError, match=r"seed.*sampler='per-env'"):
        envs.reset(seed=[1, 2])
    with pytest.raises(ValueError, match=r"sampler.*\['batched', 'per-env'\]"):
        MergeVectorEnv(num_envs=2, sampler="fast")
    with pytest.raises(ValueError, match="k"):
        sample_batch(np.random.default_rng(0), 0)


def test_sb3_trainers_keep_the_per_env_streams():
    pytest.importorskip("stable_baselines3")
    from uam_baselines.learn.vec import MergeSB3VecEnv

    assert MergeSB3VecEnv(2).venv.sampler == "per-env"


def test_batched_vector_env_pickles_and_copies_mid_run():
    import copy
    import pickle

    envs = gymnasium.make_vec("uam/Merge-v0", num_envs=4)
    envs.reset(seed=1)
    envs.action_space.seed(1)
    for _ in range(200):
        envs.step(envs.action_space.sample())
    twins = [pickle.loads(pickle.dumps(envs)), copy.deepcopy(envs)]
    a = np.zeros(4, dtype=np.int64)
    for _ in range(150):  # across autoresets: the copies draw the same next episodes
        want = envs.step(a)[0]
        for t in twins:
            np.testing.assert_array_equal(t.step(a)[0], want)
    assert [t.sim.scenarios[0] for t in twins] == [envs.sim.scenarios[0]] * 2
