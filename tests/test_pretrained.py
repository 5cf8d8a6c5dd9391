"""The shipped policies load, fly, and reach their floors; mismatched envs fail clearly."""

import json

import numpy as np
import pytest
from uam_baselines.centralized import load_centralized
from uam_baselines.decentralized import load_decentralized
from uam_baselines.evaluate import evaluate
from uam_baselines.zoo import CONTROLLERS, PRETRAINED, make_controller

import uam
from uam.metrics import summarize

SHIPPED = [v[2] for v in CONTROLLERS.values() if v[2]]


@pytest.mark.parametrize("stem", SHIPPED)
def test_card_beside_every_policy(stem):
    card = json.loads((PRETRAINED / f"{stem}.json").read_text())
    for key in ("kind", "algorithm", "recipe", "timesteps", "wall_time_s", "steps_per_s", "evaluation"):
        assert key in card, key
    assert card["status"] == "done" and card["timesteps"] >= card["recipe"]["total_timesteps"]


@pytest.mark.parametrize("name", ["ppo", "masked"])
def test_centralized_policies_succeed(name):
    ctl = make_controller(name)
    s = summarize(evaluate(ctl, uam.sample_scenarios(4242, 300)))
    assert s["success_rate"] >= 0.97, s
    if name == "masked":
        assert s["invalid_share"] == 0.0


@pytest.mark.parametrize("name", ["d2ma", "d2mav-a"])
def test_decentralized_policies_fly_through_pettingzoo(name):
    ctl = make_controller(name)
    env = uam.MergeParallelEnv(**ctl.env_kwargs)
    obs, _ = env.reset(seed=3)
    steps = 0
    while env.agents:
        names = list(env.agents)
        acts = ctl.act(np.stack([obs[a] for a in names]))
        obs, rew, term, trunc, info = env.step({a: int(u) for a, u in zip(names, acts)})
        steps += 1
    assert env.sim.terminated and steps > 50


def test_loading_into_another_aircraft_count_fails_clearly():
    with pytest.raises(
        ValueError, match=r"^policy ppo_masked.zip must be a policy for N = 5 aircraft .* got 'a policy for N = 10"
    ):
        load_centralized(PRETRAINED / "ppo_masked.zip", n_aircraft=5)


def test_flying_a_policy_on_another_aircraft_count_fails_clearly():
    ctl = make_controller("ppo")
    with pytest.raises(ValueError, match=r"^scenarios must be scenarios of 10 aircraft .* got '5 aircraft'"):
        evaluate(ctl, uam.sample_scenarios(1, 2, uam.TrafficParams(n_aircraft=5)))


def test_missing_card_fails_clearly(tmp_path):
    import shutil

    shutil.copy(PRETRAINED / "ppo.zip", tmp_path / "x.zip")
    with pytest.raises(FileNotFoundError, match="policy card"):
        load_centralized(tmp_path / "x.zip")
    with pytest.raises(FileNotFoundError, match="policy card"):
        load_decentralized(tmp_path / "x.zip")
