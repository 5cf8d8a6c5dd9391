"""The randomized traffic preset (lambda range, 2-6 routes, a perturbed entry speed, a blocked
aircraft) and the new TrafficParams fields: what they draw, that the paper's draws are unchanged,
and that bad values are refused."""

import hashlib
import json
import math
import re
from collections import Counter

import gymnasium
import numpy as np
import pytest

import uam
from uam.params import SectorParams, TrafficParams
from uam.scenario import TRAFFIC_PRESETS
from uam_baselines.cli import add_traffic_args, traffic_from_args
from uam_baselines.flags import Parser

N_SCEN = 3000


def _sigmas(k: int, n: int, p: float) -> float:
    """How many binomial standard deviations k is from n p."""
    return abs(k - n * p) / math.sqrt(n * p * (1 - p))


def _gaps(sc: uam.Scenario) -> np.ndarray:
    """The sampler's inter-arrival gaps, recovered per route (arrivals are cumulative sums per route)."""
    routes, times = np.array(sc.routes), np.array(sc.arrival_times)
    out = [np.diff(times[routes == r], prepend=0.0) for r in set(sc.routes)]
    return np.concatenate(out)


def _digest(scenarios) -> str:
    rows = [
        [list(s.entry_angles), list(s.routes), list(s.arrival_times), list(s.entry_speeds), s.blocked]
        for s in scenarios
    ]
    return hashlib.sha256(json.dumps(rows).encode()).hexdigest()


@pytest.fixture(scope="module")
def randomized():
    preset = uam.traffic_preset("randomized")
    return preset, uam.sample_scenarios(2026, N_SCEN, preset)


def test_the_preset(randomized):
    preset, _ = randomized
    assert preset.n_routes_choices == (2, 3, 4, 5, 6)
    assert preset.inter_arrival_range == (5.0, 25.0)
    assert preset.perturbed_entry_speeds == (30.0, 40.0, 60.0, 70.0, 80.0, 90.0)
    assert preset.perturbed_share == preset.blocked_share == 0.25
    assert (preset.n_aircraft, preset.entry_speed, preset.arrival_process) == (10, 50.0, "poisson")
    assert "randomized" in TRAFFIC_PRESETS


def test_route_counts_cover_2_to_6(randomized):
    _, scs = randomized
    counts = Counter(len(s.entry_angles) for s in scs)
    assert set(counts) == {2, 3, 4, 5, 6}
    for c in counts.values():
        assert _sigmas(c, N_SCEN, 0.2) < 4, counts
    for s in scs:  # every route of the episode is one of its entry routes, drawn from the sector's grid
        assert set(s.routes) <= set(s.entry_angles) <= set(SectorParams().entry_angles)


def test_lambda_is_drawn_per_episode_from_5_to_25(randomized):
    _, scs = randomized
    gaps = [_gaps(s) for s in scs]
    flat = np.concatenate(gaps)
    assert flat.size == 10 * N_SCEN
    assert (flat >= 3.0).all() and (flat == np.round(flat)).all()  # Poisson, at least min_inter_arrival
    means = np.array([g.mean() for g in gaps])  # each episode's mean gap estimates its lambda (sd ~ sqrt(lam / 10))
    # lambda ~ U(5, 25): the quantiles of the mean gaps follow 5 + 20 q
    for q in (0.1, 0.25, 0.5, 0.75, 0.9):
        assert abs(np.quantile(means, q) - (5 + 20 * q)) < 1.0, (q, np.quantile(means, q))
    assert means.min() < 6.0 and means.max() > 24.0
    # the fixed lambda = 20 of the training distribution looks nothing like it
    fixed = np.array([_gaps(s).mean() for s in uam.sample_scenarios(2026, 500)])
    assert np.quantile(fixed, 0.1) > 15.0 and np.quantile(fixed, 0.9) < 25.0
    # the last arrival: up to the slowest route's cumulative gaps, so it spreads with lambda too
    last = np.array([s.arrival_times[-1] for s in scs])
    lam_low = means < 8
    lam_high = means > 22
    assert np.median(last[lam_low]) < 0.5 * np.median(last[lam_high])


def test_perturbed_and_blocked_shares(randomized):
    preset, scs = randomized
    v0 = preset.entry_speed
    n_pert = n_blk = n_both = 0
    speeds = Counter()
    pert_index, blk_index = Counter(), Counter()
    for s in scs:
        odd = [i for i, v in enumerate(s.entry_speeds) if v != v0]
        assert len(odd) <= 1  # at most one perturbed aircraft
        blocked = np.flatnonzero(s.blocked_mask).tolist()
        assert len(blocked) <= 1  # at most one blocked aircraft
        assert (s.blocked is None) == (not blocked)  # no all-False mask for unblocked episodes
        if odd:
            n_pert += 1
            speeds[s.entry_speeds[odd[0]]] += 1
            pert_index[odd[0]] += 1
        if blocked:
            n_blk += 1
            blk_index[blocked[0]] += 1
        n_both += bool(odd) and bool(blocked)
    assert _sigmas(n_pert, N_SCEN, 0.25) < 4, n_pert
    assert _sigmas(n_blk, N_SCEN, 0.25) < 4, n_blk
    assert _sigmas(n_both, N_SCEN, 0.25 * 0.25) < 4, n_both  # independently
    # perturbed speeds only from the tuple (none equals the entry speed), each about as often
    assert set(speeds) == set(preset.perturbed_entry_speeds)
    for c in speeds.values():
        assert _sigmas(c, n_pert, 1 / 6) < 4, speeds
    # the perturbed / blocked aircraft is any of the N
    assert set(pert_index) == set(blk_index) == set(range(10))


def test_perturbed_aircraft_flies_at_its_entry_speed_and_the_blocked_one_ignores_commands():
    """A drawn scenario of the preset flies in the env as drawn."""
    scs = uam.sample_scenarios(5, 200, uam.traffic_preset("randomized"))
    sc = next(s for s in scs if s.blocked is not None and len(set(s.entry_speeds)) > 1)
    k = next(i for i, v in enumerate(sc.entry_speeds) if v != 50.0)
    j = int(np.flatnonzero(sc.blocked_mask)[0])
    env = gymnasium.make("uam/Merge-v0", traffic=uam.traffic_preset("randomized")).unwrapped
    env.reset(options={"scenario": sc})
    sim = env.sim
    seen = set()
    while not sim.terminated and len(seen) < 2:
        a = 0
        if sim.active[j] and "blocked" not in seen:
            a = 2 * j + 1 if sim.speed[j] > 30.0 else 2 * j + 2
            before = sim.speed[j]
        if sim.active[k] and "perturbed" not in seen:
            assert sim.speed[k] == sc.entry_speeds[k]  # arrived at its own speed
            seen.add("perturbed")
        env.step(a)
        if a:
            assert sim.speed[j] == before  # the blocked aircraft ignored the command
            seen.add("blocked")
    assert seen == {"perturbed", "blocked"}


def test_sampling_from_the_randomized_preset_in_the_envs():
    """The envs reset from the preset (their sampler gets the new fields)."""
    env = gymnasium.make("uam/Merge-v0", traffic=uam.traffic_preset("randomized")).unwrapped
    seen_blocked = seen_speed = 0
    for seed in range(40):
        env.reset(seed=seed)
        sc = env.sim.scenario
        seen_blocked += sc.blocked is not None
        seen_speed += len(set(sc.entry_speeds)) > 1
    assert seen_blocked >= 2 and seen_speed >= 2
    vec = gymnasium.make_vec("uam/Merge-v0", num_envs=40, traffic=uam.traffic_preset("randomized"))
    vec.reset(seed=0)
    assert any(s.blocked is not None for s in vec.sim.scenarios)
    assert len({len(s.entry_angles) for s in vec.sim.scenarios}) >= 3


# The default sampler draws exactly what it drew before these options (commit 750cf76): digests
# printed from a checkout of 750cf76 (git worktree, PYTHONPATH) and from this code, equal.
FROZEN = [
    ((0, 50, None), "19a8385be51cb2a26b59bce650843bba71444792cf4b4c1bfaa375f3c8bf82e5"),
    ((7, 50, "figure2"), "f18209bb7d1977157e29cddbb7250c801315ebd45e08b3a2790b8955a5caefdc"),
    ((3, 50, "exp6"), "5f1a58aebc73318891bf7b878ad72d8f76f05ed5b88a1bbeb65954dca5505794"),
]


def _traffic(name):
    if name is None:
        return None
    if name == "exp6":
        return TrafficParams(arrival_process="exponential", n_aircraft=6, n_routes_choices=(2, 3, 4))
    return uam.traffic_preset(name)


@pytest.mark.parametrize("call, digest", FROZEN, ids=["default", "figure2", "exponential"])
def test_the_papers_draws_are_unchanged(call, digest):
    seed, n, name = call
    assert _digest(uam.sample_scenarios(seed, n, _traffic(name))) == digest


def test_the_new_fields_at_their_defaults_draw_nothing_extra():
    want = uam.sample_scenarios(0, 50)
    first = want[0]
    assert first.routes == (180.0, 135.0, 195.0, 180.0, 195.0, 135.0, 180.0, 195.0, 135.0, 195.0)
    assert first.arrival_times == (17.0, 25.0, 26.0, 38.0, 48.0, 51.0, 60.0, 71.0, 74.0, 85.0)
    assert first.entry_speeds == (50.0,) * 10 and first.blocked is None
    explicit = TrafficParams(
        inter_arrival_range=None, perturbed_entry_speeds=None, perturbed_share=0.0, blocked_share=0.0
    )
    assert explicit == TrafficParams()
    assert uam.sample_scenarios(0, 50, explicit) == want
    # speeds given but share 0: still no extra random numbers
    assert uam.sample_scenarios(0, 50, TrafficParams(perturbed_entry_speeds=(60.0, 70.0))) == want
    # and a share > 0 does change the stream
    assert uam.sample_scenarios(0, 50, TrafficParams(blocked_share=0.5)) != want


def test_a_range_of_one_value_is_that_lambda():
    scs = uam.sample_scenarios(9, 400, TrafficParams(inter_arrival_range=(8.0, 8.0)))
    means = np.array([_gaps(s).mean() for s in scs])
    assert abs(means.mean() - 8.0) < 0.3  # Poisson(8) clipped at 3: mean ~ 8.03


def test_share_one_always_perturbs_and_blocks():
    t = TrafficParams(perturbed_entry_speeds=(70.0,), perturbed_share=1.0, blocked_share=1.0)
    for s in uam.sample_scenarios(1, 100, t):
        assert sorted(s.entry_speeds) == [50.0] * 9 + [70.0]
        assert s.blocked_mask.sum() == 1


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"inter_arrival_range": (0.0, 5.0)}, "inter_arrival_range"),
        ({"inter_arrival_range": (10.0, 5.0)}, "inter_arrival_range"),
        ({"inter_arrival_range": (5.0,)}, "inter_arrival_range"),
        ({"inter_arrival_range": (5.0, float("inf"))}, "inter_arrival_range"),
        ({"inter_arrival_range": "5-25"}, "inter_arrival_range"),
        ({"inter_arrival_range": (5.0, True)}, "inter_arrival_range"),
        ({"perturbed_entry_speeds": ()}, "perturbed_entry_speeds"),
        ({"perturbed_entry_speeds": (60.0, -1.0)}, "perturbed_entry_speeds"),
        ({"perturbed_entry_speeds": (float("nan"),)}, "perturbed_entry_speeds"),
        ({"perturbed_entry_speeds": 60.0}, "perturbed_entry_speeds"),
        ({"perturbed_share": 1.5, "perturbed_entry_speeds": (60.0,)}, "perturbed_share"),
        ({"perturbed_share": -0.1, "perturbed_entry_speeds": (60.0,)}, "perturbed_share"),
        ({"perturbed_share": 0.5}, "perturbed_share"),  # no speeds to perturb to
        ({"perturbed_share": True, "perturbed_entry_speeds": (60.0,)}, "perturbed_share"),
        ({"blocked_share": 2.0}, "blocked_share"),
        ({"blocked_share": -1.0}, "blocked_share"),
        ({"blocked_share": float("nan")}, "blocked_share"),
    ],
)
def test_bad_traffic_fields_name_the_field(kwargs, field):
    pattern = rf"^TrafficParams\.{re.escape(field)} must be"
    with pytest.raises(ValueError, match=pattern):
        TrafficParams(**kwargs)
    with pytest.raises(ValueError, match=pattern):
        gymnasium.make("uam/Merge-v0", **kwargs)


@pytest.mark.parametrize("speeds", [(30.0, 95.0), (20.0,), (100.0, 60.0)])
def test_perturbed_speeds_outside_the_envelope_are_refused_at_construction(speeds):
    kw = {"perturbed_entry_speeds": speeds, "perturbed_share": 0.5}
    TrafficParams(**kw)  # positive speeds are fine for the dataclass; the sector decides
    pattern = r"^TrafficParams\.perturbed_entry_speeds must be speeds in the envelope"
    for make in (
        lambda: uam.CentralizedMergeEnv(**kw),
        lambda: gymnasium.make("uam/Merge-v0", **kw),
        lambda: gymnasium.make_vec("uam/Merge-v0", num_envs=2, **kw),
        lambda: uam.MergeParallelEnv(traffic=TrafficParams(**kw)),
    ):
        with pytest.raises(ValueError, match=pattern):
            make()


def test_the_preset_needs_a_sector_that_fits_its_speeds():
    uam.CentralizedMergeEnv(traffic=uam.traffic_preset("randomized")).reset(seed=0)  # fits the paper's
    with pytest.raises(ValueError, match=r"^TrafficParams\.perturbed_entry_speeds must be"):
        uam.CentralizedMergeEnv(sector=SectorParams(v_max=80.0), traffic=uam.traffic_preset("randomized"))


def test_the_slowest_entry_speed_sets_the_minimum_gap():
    """Two aircraft must never appear inside each other's inner boundary: min_inter_arrival
    times the slowest possible entry speed, perturbed ones included, must exceed it."""
    rng = np.random.default_rng(0)
    uam.sample_scenario(rng, TrafficParams(min_inter_arrival=1.6))  # 1.6 s * 50 m/s = 80 m > 75 m
    slow = TrafficParams(min_inter_arrival=1.6, perturbed_entry_speeds=(40.0,), perturbed_share=0.1)
    with pytest.raises(
        ValueError,
        match=r"^TrafficParams\.min_inter_arrival must be > the largest separation / slowest entry speed "
        r"= 75 m / 40 m/s",
    ):
        uam.sample_scenario(rng, slow)  # 1.6 s * 40 m/s = 64 m


def _traffic_args(*argv):
    p = Parser("x")
    add_traffic_args(p)
    return traffic_from_args(p, p.parse_args(list(argv)))


def test_a_fixed_lambda_flag_replaces_the_presets_range():
    traffic, label = _traffic_args("--preset", "randomized")
    assert traffic == uam.traffic_preset("randomized") and traffic.inter_arrival_range == (5.0, 25.0)
    traffic, label = _traffic_args("--preset", "randomized", "--inter-arrival-mean", "10")
    assert traffic.inter_arrival_range is None and traffic.inter_arrival_mean == 10.0
    assert "lambda = 10 s" in label
    # the preset's other randomizations stay
    assert traffic.n_routes_choices == (2, 3, 4, 5, 6)
    assert traffic.perturbed_share == traffic.blocked_share == 0.25
    means = np.array([_gaps(s).mean() for s in uam.sample_scenarios(4, 400, traffic)])
    assert abs(np.quantile(means, 0.1) - 10.0) < 2.0 and abs(np.quantile(means, 0.9) - 10.0) < 2.0
    # --n-routes alone keeps the range
    traffic, _ = _traffic_args("--preset", "randomized", "--n-routes", "3")
    assert traffic.inter_arrival_range == (5.0, 25.0) and traffic.n_routes_choices == (3,)
