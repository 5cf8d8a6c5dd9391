"""Invalid parameters and scenarios raise ValueError naming the field and the allowed values."""

import re

import gymnasium
import numpy as np
import pytest

import uam
from uam.params import LocalRewardParams, RewardParams, SectorParams, TrafficParams


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: SectorParams(v_min=100.0), "SectorParams.v_max"),
        (lambda: SectorParams(v_step=7.0), "SectorParams.v_step"),
        (lambda: SectorParams(v_step=0.0), "SectorParams.v_step"),
        (lambda: SectorParams(inner_boundary=2000.0), "SectorParams.outer_boundary"),
        (lambda: SectorParams(dt=-1.0), "SectorParams.dt"),
        (lambda: SectorParams(route_length=float("nan")), "SectorParams.route_length"),
        (lambda: TrafficParams(n_aircraft=0), "TrafficParams.n_aircraft"),
        (lambda: TrafficParams(n_aircraft=2.5), "TrafficParams.n_aircraft"),
        (lambda: TrafficParams(n_routes_choices=()), "TrafficParams.n_routes_choices"),
        (lambda: TrafficParams(inter_arrival_mean=0.0), "TrafficParams.inter_arrival_mean"),
        (lambda: TrafficParams(arrival_process="uniform"), "TrafficParams.arrival_process"),
        (lambda: TrafficParams(entry_angles=(165.0, 165.0)), "TrafficParams.entry_angles"),
        (lambda: RewardParams(terminal=-1.0), "RewardParams.terminal"),
        (lambda: LocalRewardParams(collision=1.0), "LocalRewardParams.collision"),
        (lambda: uam.traffic_preset("nowhere"), "preset"),
        (lambda: uam.scenario_preset("nowhere"), "preset"),
        (lambda: uam.CentralizedMergeEnv(n_aircraft=0), "n_aircraft"),
        (lambda: uam.CentralizedMergeEnv(warp_speed=3), "keyword arguments"),
        (lambda: uam.MergeParallelEnv(k_intruders=0), "k_intruders"),
        (lambda: uam.MergeParallelEnv(render_mode="ascii"), "render_mode"),
        (lambda: uam.Scenario((165.0,), (165.0, 165.0), (1.0,), (50.0, 50.0)), "Scenario.arrival_times"),
        (lambda: uam.Scenario((165.0,), (165.0,), (5.0, 1.0)[:1], (50.0,), blocked=(True, False)), "Scenario.blocked"),
        (lambda: uam.Scenario((165.0,), (165.0, 165.0), (5.0, 1.0), (50.0, 50.0)), "Scenario.arrival_times"),
        (lambda: uam.Scenario((165.0,), (195.0,), (1.0,), (50.0,)), "Scenario.routes[0]"),
        (lambda: uam.Scenario.placed([165.0], [1900.0], [50.0]), "distances[0]"),
        (
            lambda: uam.sample_scenario(np.random.default_rng(0), TrafficParams(n_routes_choices=(14,))),
            "TrafficParams.n_routes_choices",
        ),
        (
            lambda: uam.sample_scenario(np.random.default_rng(0), TrafficParams(min_inter_arrival=1.0)),
            "TrafficParams.min_inter_arrival",
        ),
    ],
)
def test_invalid_parameters(make, field):
    with pytest.raises(ValueError, match=rf"^{re.escape(field)} must be"):
        make()


def _env_with(scenario, n=1):
    env = uam.CentralizedMergeEnv(n_aircraft=n)
    env.reset(options={"scenario": scenario})
    return env


@pytest.mark.parametrize(
    "scenario, field, allowed",
    [
        (uam.Scenario((80.0,), (80.0,), (1.0,), (50.0,)), "Scenario.entry_angles", "grid"),
        (uam.Scenario((100.0,), (100.0,), (1.0,), (50.0,)), "Scenario.entry_angles", "grid"),
        (uam.Scenario((300.0,), (300.0,), (1.0,), (50.0,)), "Scenario.entry_angles", "grid"),
        (uam.Scenario((165.0,), (165.0,), (1.0,), (95.0,)), r"Scenario.entry_speeds\[0\]", r"\[30.0, 90.0\]"),
    ],
)
def test_invalid_scenarios_against_sector(scenario, field, allowed):
    with pytest.raises(ValueError, match=rf"^{field} must be .*{allowed}"):
        _env_with(scenario)


def test_scenario_size_must_match_env():
    with pytest.raises(ValueError, match=r"options\['scenario'\] must be a scenario of 10 aircraft"):
        uam.CentralizedMergeEnv().reset(options={"scenario": uam.scenario_preset("verification")})


def test_start_in_loss_of_separation():
    sc = uam.Scenario.placed([165.0, 195.0], [100.0, 100.0], [50.0, 50.0])
    with pytest.raises(ValueError, match="^Scenario must be aircraft that start more than"):
        _env_with(sc, 2)


@pytest.mark.parametrize("action", [-1, 21, 2.5, "3", None, True])
def test_centralized_action_outside_space(action):
    env = uam.CentralizedMergeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"^action must be an integer in \[0, 20\]"):
        env.step(action)


def test_parallel_bad_actions():
    env = uam.MergeParallelEnv()
    env.reset(seed=0)
    a = env.agents[0]
    with pytest.raises(ValueError, match=r"actions\['aircraft_0'\] must be 0 \(slow\), 1 \(hold\) or 2"):
        env.step({a: 3})
    with pytest.raises(ValueError, match=r"^actions must be keyed by agents in the sector now"):
        env.step({"aircraft_9": 1})


def test_gymnasium_make_rejects_unknown_kwarg():
    with pytest.raises(ValueError, match="keyword arguments must be among"):
        gymnasium.make("uam/Merge-v0", lambda_=3)


# -- numpy scalars in, plain Python numbers stored; bools out ------------------------------------------


def test_numpy_scalars_are_accepted_and_stored_as_python_numbers():
    s = SectorParams(v_min=np.float64(30), v_max=np.int64(90), dt=np.float32(1))
    assert (s.v_min, s.v_max, s.dt) == (30.0, 90.0, 1.0)
    assert type(s.v_min) is float and type(s.v_max) is float and type(s.dt) is float
    t = TrafficParams(n_aircraft=np.int64(5), n_routes_choices=(np.int32(2),), entry_angles=[np.float32(165), 195])
    assert t.n_aircraft == 5 and type(t.n_aircraft) is int
    assert t.n_routes_choices == (2,) and type(t.n_routes_choices[0]) is int
    assert t.entry_angles == (165.0, 195.0) and all(type(a) is float for a in t.entry_angles)
    assert type(TrafficParams(entry_speed=50).entry_speed) is float  # ints in float fields become floats
    env = gymnasium.make("uam/Merge-v0", inter_arrival_mean=np.float32(15), beta_u=np.float64(-0.2))
    u = env.unwrapped
    assert u.traffic.inter_arrival_mean == 15.0 and type(u.traffic.inter_arrival_mean) is float
    assert type(u.reward_params.beta_u) is float
    env.reset(seed=0)
    c = uam.CentralizedMergeEnv(n_aircraft=np.int64(4))
    assert c.n_aircraft == 4 and type(c.n_aircraft) is int and c.action_space.n == 9
    p = uam.MergeParallelEnv(n_aircraft=np.int64(4), k_intruders=np.int8(2))
    assert type(p.n_aircraft) is int and type(p.k) is int and p.observation_space("aircraft_0").shape == (14,)
    assert uam.SectorParams().angle_of_route(np.int64(7)) == 165.0
    sc = uam.Scenario((np.float32(165.0),), (np.float64(165.0),), (np.int64(1),), (np.float32(50),))
    assert all(type(x) is float for x in sc.entry_angles + sc.routes + sc.arrival_times + sc.entry_speeds)


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: TrafficParams(n_aircraft=True), "TrafficParams.n_aircraft"),
        (lambda: TrafficParams(n_aircraft=np.bool_(True)), "TrafficParams.n_aircraft"),
        (lambda: TrafficParams(n_routes_choices=(True,)), "TrafficParams.n_routes_choices"),
        (lambda: TrafficParams(entry_angles=(True, 165.0)), "TrafficParams.entry_angles"),
        (lambda: TrafficParams(entry_speed=np.bool_(True)), "TrafficParams.entry_speed"),
        (lambda: SectorParams(dt=True), "SectorParams.dt"),
        (lambda: SectorParams(v_min=np.bool_(True)), "SectorParams.v_min"),
        (lambda: RewardParams(beta_u=True), "RewardParams.beta_u"),
        (lambda: LocalRewardParams(command=np.bool_(False)), "LocalRewardParams.command"),
        (lambda: uam.CentralizedMergeEnv(n_aircraft=True), "n_aircraft"),
        (lambda: uam.CentralizedMergeEnv(beta_s=True), "RewardParams.beta_s"),
        (lambda: uam.CentralizedMergeEnv(inter_arrival_mean=np.bool_(True)), "TrafficParams.inter_arrival_mean"),
        (lambda: uam.MergeParallelEnv(n_aircraft=True), "n_aircraft"),
        (lambda: uam.MergeParallelEnv(k_intruders=True), "k_intruders"),
        (lambda: uam.MergeParallelEnv(k_intruders=np.bool_(True)), "k_intruders"),
        (lambda: uam.MergeParallelEnv(k_intruders=2.0), "k_intruders"),
        (lambda: uam.MergeParallelEnv(team_reward="yes"), "team_reward"),
        (lambda: uam.MergeParallelEnv(skip_idle=1), "skip_idle"),
        (lambda: uam.MergeParallelEnv(sector={"dt": 1.0}), "sector"),
        (lambda: uam.SectorParams().angle_of_route(True), "route number"),
        (lambda: uam.sample_scenarios(0, True), "n"),
        (lambda: uam.Scenario((165.0,), (165.0,), (True,), (50.0,)), "Scenario.arrival_times"),
        (lambda: uam.Scenario((165.0,), (165.0,), (1.0,), (np.bool_(True),)), "Scenario.entry_speeds"),
        (lambda: uam.scenario_preset("verification").with_blocked(True), "index"),
        (lambda: gymnasium.make("uam/Merge-v0", min_inter_arrival=True), "TrafficParams.min_inter_arrival"),
    ],
)
def test_bools_are_not_numbers(make, field):
    with pytest.raises(ValueError, match=rf"^{re.escape(field)} must be"):
        make()


# -- entry speed, dt against the traffic --------------------------------------------------------------


@pytest.mark.parametrize(
    "make",
    [
        lambda: uam.CentralizedMergeEnv(entry_speed=95.0),
        lambda: uam.CentralizedMergeEnv(entry_speed=20.0),
        lambda: gymnasium.make("uam/Merge-v0", entry_speed=100),
        lambda: uam.MergeParallelEnv(traffic=TrafficParams(entry_speed=25.0)),
        lambda: uam.MergeParallelEnv(sector=SectorParams(v_max=60.0), traffic=TrafficParams(entry_speed=70.0)),
    ],
)
def test_entry_speed_outside_the_envelope_fails_at_construction(make):
    with pytest.raises(ValueError, match=r"^TrafficParams\.entry_speed must be in the speed envelope \[.*v_min"):
        make()


def test_entry_speed_off_the_grid_is_flown():
    """The core steps commands from the entry speed and clips them to the envelope: no grid needed."""
    env = uam.CentralizedMergeEnv(entry_speed=55.0, n_aircraft=2)
    env.reset(seed=0)
    while not env.sim.active[0]:
        env.step(0)
    assert env.sim.speed[0] == 55.0
    for _ in range(5):
        env.step(2)
    assert env.sim.speed[0] == 90.0  # 65, 75, 85, then clipped


@pytest.mark.parametrize(
    "make",
    [
        lambda: uam.CentralizedMergeEnv(dt=5.0),  # min_inter_arrival 3 s
        lambda: uam.CentralizedMergeEnv(min_inter_arrival=2.0, dt=2.5),
        lambda: uam.MergeParallelEnv(sector=SectorParams(dt=4.0)),
        lambda: gymnasium.make("uam/Merge-v0", dt=3.5),
    ],
)
def test_dt_longer_than_min_inter_arrival_is_refused(make):
    with pytest.raises(ValueError, match=r"^SectorParams\.dt must be <= TrafficParams\.min_inter_arrival"):
        make()


def test_dt_up_to_min_inter_arrival_flies():
    for kw in ({}, {"dt": 3.0}, {"dt": 2.0, "min_inter_arrival": 2.0}):
        env = uam.CentralizedMergeEnv(**kw)
        assert env.sector.dt <= env.traffic.min_inter_arrival
        env.reset(seed=0)
        while not env.step(0)[2]:
            pass
    assert uam.CentralizedMergeEnv().sector.dt == 1.0 and uam.TrafficParams().min_inter_arrival == 3.0


# -- actions: the same types for both envs --------------------------------------------------------------

GOOD_ACTIONS = [2, np.int64(2), np.int32(2), np.uint8(2), np.array(2), np.array(2, dtype=np.int8)]
BAD_ACTIONS = [
    True,
    False,
    np.bool_(True),
    np.array(True),
    2.0,
    np.float64(2.0),
    np.float32(1.0),
    np.array(2.0),
    1.5,
    float("inf"),
    float("-inf"),
    float("nan"),
    np.float64("nan"),
    "2",
    None,
    np.array([2]),
    [2],
    3,
    -1,
    2**70,
]


def _central():
    env = uam.CentralizedMergeEnv()
    env.reset(seed=0)
    while not env.sim.active.any():
        env.step(0)
    return env


def _parallel():
    env = uam.MergeParallelEnv()
    env.reset(seed=0)
    return env


@pytest.mark.parametrize("action", GOOD_ACTIONS, ids=repr)
def test_both_envs_accept_the_same_action_types(action):
    a, b = _central(), _central()
    ra, rb = a.step(action), b.step(2)
    np.testing.assert_array_equal(ra[0], rb[0])
    assert ra[1:4] == rb[1:4] and a.n_actions == 1
    p, q = _parallel(), _parallel()
    agent = p.agents[0]
    oa, rwa, *_ = p.step({agent: action})
    ob, rwb, *_ = q.step({agent: 2})
    np.testing.assert_array_equal(oa[agent], ob[agent])
    assert rwa == rwb


@pytest.mark.parametrize("action", BAD_ACTIONS, ids=repr)
def test_both_envs_reject_the_same_action_types(action):
    env = _central()
    bad = action if not (isinstance(action, int) and action == 3) else 21  # 3 is a fine centralized action
    with pytest.raises(ValueError, match=r"^action must be an integer in \[0, 20\] \(a Python int, a numpy integer"):
        env.step(bad)
    penv = _parallel()
    agent = penv.agents[0]
    with pytest.raises(ValueError, match=rf"^actions\['{agent}'\] must be 0 \(slow\), 1 \(hold\) or 2 \(speed up\)"):
        penv.step({agent: action})


@pytest.mark.parametrize("actions", [[1], 1, None, "aircraft_0", (("aircraft_0", 1),)], ids=repr)
def test_parallel_actions_must_be_a_dict(actions):
    env = _parallel()
    with pytest.raises(ValueError, match=r"^actions must be a dict"):
        env.step(actions)


@pytest.mark.parametrize("options", [[1], "scenario", 3, (("scenario", None),)], ids=repr)
def test_reset_options_must_be_a_dict(options):
    for env in (uam.CentralizedMergeEnv(), uam.MergeParallelEnv()):
        with pytest.raises(ValueError, match=r"^options must be None or a dict"):
            env.reset(seed=0, options=options)
        env.reset(seed=0, options={"unrelated": 1})  # other keys are ignored (PettingZoo's api_test passes some)


# -- a rejected step changes nothing ------------------------------------------------------------------


def _snapshot(env):
    sim = env.sim
    out = {
        "time": sim.time,
        "steps": sim.steps,
        "speed": sim.speed.copy(),
        "progress": sim.progress.copy(),
        "status": sim.status.copy(),
        "n_commands": sim.n_commands.copy(),
        "agents": list(getattr(env, "agents", [])),
    }
    if isinstance(env, uam.CentralizedMergeEnv):
        out.update(n_actions=env.n_actions, n_invalid=env.n_invalid, n_inactive=env.n_inactive)
        out["rng"] = env.np_random.bit_generator.state
    else:
        out["commanded"] = np.asarray(env.commanded).copy()
        out["rng"] = env._rng.bit_generator.state
    return out


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        if isinstance(a[k], np.ndarray):
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)
        else:
            assert a[k] == b[k], k


def test_rejected_centralized_step_changes_nothing():
    env, twin = _central(), _central()
    for e in (env, twin):
        for a in (2, 1, 0, 7, 4):  # some commands, an invalid one (slot 3 not in the sector)
            e.step(a)
    before = _snapshot(env)
    for bad in (np.bool_(True), 2.5, float("inf"), float("nan"), 21, -1, "1", None):
        with pytest.raises(ValueError):
            env.step(bad)
        _same(before, _snapshot(env))
    a, b = env.step(2), twin.step(2)  # and the episode goes on as if nothing happened
    np.testing.assert_array_equal(a[0], b[0])
    assert a[1:4] == b[1:4] and env.n_actions == twin.n_actions


def test_step_after_the_end_changes_no_counter():
    env = uam.CentralizedMergeEnv()
    env.reset(seed=0)
    while not env.step(2)[2]:
        pass
    before = _snapshot(env)
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(2)
    _same(before, _snapshot(env))
    penv = uam.MergeParallelEnv()
    penv.reset(seed=0)
    while penv.agents:
        penv.step({a: 1 for a in penv.agents})
    before = _snapshot(penv)
    with pytest.raises(RuntimeError, match="after the episode ended"):
        penv.step({})
    _same(before, _snapshot(penv))


@pytest.mark.parametrize("skip_idle", [True, False])
def test_rejected_parallel_step_changes_nothing(skip_idle):
    env = uam.MergeParallelEnv(skip_idle=skip_idle)
    env.reset(seed=4)
    while len([a for a in env.agents if env.sim.status[env._index[a]] == 1]) < 2:
        env.step({a: 2 for a in env.agents})
    env.step({a: 0 for a in env.agents})  # commanded is set
    before = _snapshot(env)
    first, second = env.agents[0], env.agents[1]
    bad_dicts = [
        {first: 2, second: 3},  # a good action, then a bad one: still nothing happens
        {first: 2, second: np.bool_(True)},
        {first: 0, second: float("nan")},
        {first: 2, "aircraft_99": 1},
        {first: 2, 7: 1},
        [1, 2],
    ]
    for bad in bad_dicts:
        with pytest.raises(ValueError):
            env.step(bad)
        _same(before, _snapshot(env))


def test_rejected_reset_options_change_nothing():
    env = uam.CentralizedMergeEnv()
    env.reset(seed=0)
    env.step(0)
    before = _snapshot(env)
    with pytest.raises(ValueError):
        env.reset(seed=5, options=["scenario"])
    _same(before, _snapshot(env))
