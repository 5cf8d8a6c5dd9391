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
        (lambda: uam.CentralizedController(n_aircraft=0), "n_aircraft"),
        (lambda: uam.CentralizedController(warp_speed=3), "keyword arguments"),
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
    env = uam.CentralizedController(n_aircraft=n)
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
        uam.CentralizedController().reset(options={"scenario": uam.scenario_preset("verification")})


def test_start_in_loss_of_separation():
    sc = uam.Scenario.placed([165.0, 195.0], [100.0, 100.0], [50.0, 50.0])
    with pytest.raises(ValueError, match="^Scenario must be aircraft that start more than"):
        _env_with(sc, 2)


@pytest.mark.parametrize("action", [-1, 21, 2.5, "3", None, True])
def test_centralized_action_outside_space(action):
    env = uam.CentralizedController()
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
