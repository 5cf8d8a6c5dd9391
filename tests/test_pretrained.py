"""The shipped policies load, fly, and reach their floors; mismatched envs fail clearly."""

import json
import re

import numpy as np
import pytest

import uam
from uam.metrics import summarize
from uam_baselines.controllers.learned import load_centralized, load_decentralized
from uam_baselines.controllers.registry import CONTROLLERS, PRETRAINED, make_controller
from uam_baselines.evaluation.evaluate import evaluate

SHIPPED = [v[2] for v in CONTROLLERS.values() if v[2]]


@pytest.mark.parametrize("stem", SHIPPED)
def test_card_beside_every_policy(stem):
    card = json.loads((PRETRAINED / f"{stem}.json").read_text())
    for key in ("kind", "algorithm", "recipe", "timesteps", "wall_time_s", "steps_per_s", "evaluation"):
        assert key in card, key
    if card["status"] == "interrupted":  # shipped from a stopped run (ship --interrupted): a checkpoint it reached
        m = re.fullmatch(r"checkpoints/ckpt_(\d+)_steps", card["shipped_model"])
        assert m and int(m[1]) <= card["timesteps"] < card["recipe"]["total_timesteps"], card["shipped_model"]
        assert "stopped" in card["note"] and "--interrupted" in card["made_with"]
    else:
        assert card["status"] == "done" and card["timesteps"] >= card["recipe"]["total_timesteps"]


@pytest.mark.parametrize("name", ["ppo", "masked"])
def test_centralized_policies_succeed(name):
    ctl = make_controller(name)
    s = summarize(evaluate(ctl, uam.sample_scenarios(4242, 300)))
    assert s["success_rate"] >= 0.97, s
    if name == "masked":
        assert s["invalid_share"] == 0.0


@pytest.mark.parametrize("name", ["d2ma", "d2mav-a", "d2mav-a-dagger"])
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


def test_the_taught_decentralized_policy_reaches_its_floor():
    """Measured: 99.35 % of the 6000 episodes of seed 2023 (its card); here 300 others."""
    s = summarize(evaluate(make_controller("d2mav-a-dagger"), uam.sample_scenarios(4242, 300)))
    assert s["success_rate"] >= 0.97 and s["mean_crossing_time"] < 42.5, s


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
    for load in (load_centralized, load_decentralized, make_controller):
        with pytest.raises(ValueError, match=rf"^policy {tmp_path / 'x.zip'} has no policy card: looked for"):
            load(str(tmp_path / "x.zip"))


def _sb3_reference(stem: str):
    """The shipped file loaded by SB3 itself (our own file, so its pickles may run): the reference."""
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import PPO

    from uam_baselines.policies.extractors import IntruderAttention

    card = json.loads((PRETRAINED / f"{stem}.json").read_text())
    algo = MaskablePPO if card["algorithm"] == "MaskablePPO" else PPO
    custom = None
    if card.get("attention"):  # pickled as baselines.decentralized.IntruderAttention, a pre-packaging name
        entry = card.get("policy") or {}
        arch = entry.get("net_arch") or {"pi": card["recipe"]["net_arch"], "vf": card["recipe"]["net_arch"]}
        fe = dict(entry.get("features_extractor") or {"embed": 32, "heads": 2})
        fe.pop("class", None)
        custom = {
            "policy_kwargs": dict(
                net_arch=dict(arch),
                activation_fn=torch.nn.ReLU if entry.get("activation") == "relu" else torch.nn.Tanh,
                ortho_init=True,
                features_extractor_class=IntruderAttention,
                features_extractor_kwargs=fe,
            )
        }
    fe = (card.get("policy") or {}).get("features_extractor")
    if fe and fe["class"] in ("SlotAttention", "SlotEquivariant"):
        # pickled as uam_baselines.slots.*, the name before the subpackages (uam_baselines.policies.slots)
        from uam_baselines.policies import slots

        fe = dict(fe)
        entry = card["policy"]
        custom = {
            "policy_kwargs": dict(
                net_arch=dict(entry["net_arch"]),
                activation_fn=torch.nn.ReLU if entry["activation"] == "relu" else torch.nn.Tanh,
                ortho_init=entry["ortho_init"],
                features_extractor_class=getattr(slots, fe.pop("class")),
                features_extractor_kwargs=fe,
            )
        }
        if entry["features_extractor"]["class"] == "SlotEquivariant":
            custom["policy_class"] = slots.SlotPolicy
    return algo.load(PRETRAINED / f"{stem}.zip", device="cpu", custom_objects=custom)


def _observations(ctl, n: int = 400):
    """Observations (and masks) met in flight, topped up with samples from the space."""
    rng = np.random.default_rng(7)
    obs, masks = [], []
    if ctl.kind == "centralized":
        env = uam.CentralizedMergeEnv(**ctl.env_kwargs)
        for seed in range(50):
            o, _ = env.reset(seed=seed)
            term = False
            while not term and len(obs) < n // 2:
                m = env.action_masks()
                obs.append(o)
                masks.append(m)
                o, _, term, _, _ = env.step(int(ctl.act(o[None], m[None])[0]))
        space = env.observation_space
    else:
        env = uam.MergeParallelEnv(**ctl.env_kwargs)
        for seed in range(50):
            o, _ = env.reset(seed=seed)
            while env.agents and len(obs) < n // 2:
                names = list(env.agents)
                x = np.stack([o[a] for a in names])
                obs.extend(x)
                o, *_ = env.step({a: int(u) for a, u in zip(names, ctl.act(x))})
        space = env.observation_space(env.possible_agents[0])
    lo, hi = np.maximum(space.low, -1), np.minimum(space.high, 1)
    extra = rng.uniform(lo, hi, (n - len(obs), space.shape[0])).astype(np.float32)
    obs = np.concatenate([np.stack(obs), extra])
    if ctl.kind == "centralized":
        extra_masks = rng.random((len(extra), masks[0].size)) < 0.6
        extra_masks[:, 0] = True
        masks = np.concatenate([np.stack(masks), extra_masks])
    return obs, (masks if ctl.kind == "centralized" else None)


@pytest.mark.parametrize("stem", [*SHIPPED, "ppo_3m"])
def test_loaded_as_data_acts_exactly_as_sb3_load(stem):
    ctl = make_controller(str(PRETRAINED / f"{stem}.zip"))
    ref = _sb3_reference(stem)
    for k, v in ref.policy.state_dict().items():
        assert np.array_equal(ctl.model.policy.state_dict()[k].numpy(), v.numpy()), k
    obs, masks = _observations(ctl)
    if ctl.kind == "centralized" and ctl.masked:
        want = ref.predict(obs, deterministic=True, action_masks=masks)[0]
        assert np.array_equal(ctl.act(obs, masks), want)
        want = ref.predict(obs, deterministic=True, action_masks=np.ones_like(masks))[0]
        assert np.array_equal(ctl.act(obs, np.ones_like(masks)), want)
    elif ctl.kind == "centralized":
        assert np.array_equal(ctl.act(obs, masks), ref.predict(obs, deterministic=True)[0])
    else:
        assert np.array_equal(ctl.act(obs), ref.predict(obs, deterministic=True)[0])
    assert len(obs) == 400
