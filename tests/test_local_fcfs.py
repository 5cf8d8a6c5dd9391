"""The decentralized FCFS rule (each aircraft on its own view) and the decentralized DAgger run."""

import csv
import json

import numpy as np
import pytest
from inprocess import run_main

import uam
from uam.metrics import summarize
from uam.scenario import Scenario
from uam_baselines.controllers.registry import make_controller
from uam_baselines.controllers.rules import FCFS, LocalFCFS
from uam_baselines.evaluation.evaluate import evaluate


def views(scenario, steps=0, k=9, actions=None):
    """The ParallelEnv's observations after ``steps`` steps of ``actions`` (default: LocalFCFS's)."""
    env = uam.MergeParallelEnv(n_aircraft=len(scenario.routes), k_intruders=k)
    obs, _ = env.reset(options={"scenario": scenario})
    rule = LocalFCFS(k_intruders=k)
    for _ in range(steps):
        acts = actions or dict(zip(env.agents, rule.act(np.stack([obs[a] for a in env.agents])).tolist()))
        obs, *_ = env.step(acts)
    return env, obs


def test_alone_it_flies_fcfs_own_target_vmax():
    sc = Scenario((180.0,), (180.0,), (0.0,), (50.0,))
    env, obs = views(sc)
    target, v = LocalFCFS().own_target(obs["aircraft_0"][None])
    assert target[0] == 90.0 and v[0] == 50.0
    assert LocalFCFS().act_one(obs["aircraft_0"]) == 2


def test_targets_equal_centralized_fcfs_in_merge_order_without_ties():
    """Away from ties each aircraft computes the slot FCFS (merge order) gives it from the global state."""
    rule, cen = LocalFCFS(), FCFS(order="merge")
    compared = 0
    for sc in uam.sample_scenarios(11, 12):
        env = uam.MergeParallelEnv(k_intruders=9)
        obs, _ = env.reset(options={"scenario": sc})
        for _ in range(40):
            if not env.agents:
                break
            ags = list(env.agents)
            mine, _ = rule.own_target(np.stack([obs[a] for a in ags]))
            st = cen.decode(env.state()[None])
            key = np.where(st["active"], np.where(st["on_exit"], -st["distance"], st["distance"]), np.inf)
            if np.unique(key[np.isfinite(key)]).size < np.isfinite(key).sum():
                obs, *_ = env.step(dict(zip(ags, rule.act(np.stack([obs[a] for a in ags])).tolist())))
                continue  # a tie: the local order settles it by another rule (below)
            perm = np.argsort(key, axis=1, kind="stable")
            t = cen.targets({k: np.take_along_axis(v, perm, axis=1) for k, v in st.items()})
            full = np.empty_like(t)
            np.put_along_axis(full, perm, t, axis=1)
            for j, a in enumerate(ags):
                i = int(a.split("_")[1])
                # an aircraft far past the merge is out of an entry aircraft's view; it cannot hold a slot
                if not st["on_exit"][0, i] and st["distance"][0, i] > 400:
                    assert mine[j] == full[0, i], (a, mine[j], full[0, i])
                    compared += 1
            obs, *_ = env.step(dict(zip(ags, rule.act(np.stack([obs[a] for a in ags])).tolist())))
    assert compared > 200


@pytest.mark.parametrize("angles", [(165.0, 105.0), (150.0, 210.0), (195.0, 225.0), (90.0, 270.0), (180.0, 195.0)])
def test_a_tie_on_arrival_is_settled_one_way(angles):
    """Two aircraft arriving on the same step at the same speed: exactly one of them yields,
    whichever side the other is on (the parity rule of LocalFCFS.ahead)."""
    sc = Scenario(tuple(sorted(angles)), angles, (0.0, 0.0), (60.0, 60.0))
    env, obs = views(sc)
    rule = LocalFCFS()
    ahead = []
    for a in ("aircraft_0", "aircraft_1"):
        o = obs[a][None]
        st = rule.local_state(o)
        ahead.append(bool(rule.ahead(o, st)[0, 0]))  # the one intruder is ahead of me
    assert sorted(ahead) == [False, True]
    # and the two then fly apart: the episode succeeds
    recs = evaluate(rule, [sc])
    assert recs[0]["success"]


def test_it_reaches_its_floor_on_fixed_seeds():
    """Measured: 100 % of 1000 episodes of seed 7 (41.26 s); here 300 of seed 13."""
    s = summarize(evaluate(make_controller("fcfs-local"), uam.sample_scenarios(13, 300)))
    assert s["success_rate"] >= 0.995
    assert s["mean_crossing_time"] < 42.0


def test_bad_arguments_name_the_field():
    with pytest.raises(ValueError, match="LocalFCFS.k_intruders"):
        LocalFCFS(k_intruders=0)
    with pytest.raises(ValueError, match="LocalFCFS.observation"):
        LocalFCFS(observation="compliance")
    with pytest.raises(ValueError, match="obs"):
        LocalFCFS(k_intruders=4).act(np.zeros((2, 49), dtype=np.float32))


def test_imitation_config_pairs_the_env_and_the_expert():
    from uam_baselines.learn.imitation import ImitationConfig

    with pytest.raises(ValueError, match="ImitationConfig.expert"):
        ImitationConfig(env="parallel", expert="fcfs")
    with pytest.raises(ValueError, match="ImitationConfig.expert"):
        ImitationConfig(expert="fcfs-local")
    with pytest.raises(ValueError, match="ImitationConfig.encoder"):
        ImitationConfig(env="parallel", expert="fcfs-local", encoder="equivariant")


TINY = ["--env", "parallel", "--expert", "fcfs-local", "--steps", "2500", "--n-envs", "4", "--eval-episodes",
        "10", "--batch-size", "256", "--max-updates", "20", "--net-arch", "32", "--embed", "16", "--heads", "2",
        "--layers", "1", "--seed", "4", "--lr-final", "1e-4", "--no-progress"]  # fmt: skip


@pytest.mark.xdist_group("ppo_run")
def test_a_decentralized_dagger_run_writes_a_policy_every_command_flies(tmp_path):
    pytest.importorskip("stable_baselines3")
    out = tmp_path / "run"
    r = run_main("train_imitation", "--out", str(out), *TINY)
    assert r.returncode == 0, r.stderr[-3000:]
    card = json.loads((out / "card.json").read_text())
    assert card["kind"] == "decentralized" and card["k_intruders"] == 9 and card["attention"] is True
    assert card["policy"]["features_extractor"] == {"class": "IntruderAttention", "embed": 16, "heads": 2, "layers": 1}
    assert card["status"] == "done" and card["timesteps"] >= 2500
    assert card["recipe"]["learning_rate_final"] == 1e-4
    with open(out / "evaluations.csv") as f:
        rows = list(csv.DictReader(f))
    assert float(rows[0]["expert_share"]) == 1.0 and len(rows) == card["rounds_done"] >= 2
    assert int(rows[-1]["samples"]) == card["timesteps"]  # every aircraft decision is a sample
    ctl = make_controller(str(out / "best_model.zip"))
    assert ctl.kind == "decentralized"
    recs = evaluate(ctl, uam.sample_scenarios(5, 6))
    assert len(recs) == 6
    # the same run again: the same weights (seeded rounds, network and minibatches)
    from uam_baselines.policies.policy_io import read_tensors

    again = tmp_path / "again"
    assert run_main("train_imitation", "--out", str(again), *TINY).returncode == 0
    w1, w2 = read_tensors(out / "final_model.zip"), read_tensors(again / "final_model.zip")
    assert w1.keys() == w2.keys() and all((w1[k] == w2[k]).all() for k in w1)


def test_a_card_with_bad_attention_layers_is_refused_naming_the_field():
    from uam_baselines.policies.policy_io import policy_spec

    card = json.loads((__import__("pathlib").Path(uam.__file__).parent.parent / "baselines" / "uam_baselines"
                       / "pretrained" / "d2mav_a.json").read_text())  # fmt: skip
    assert policy_spec(card, "d2mav_a.json").features_extractor == {"class": "IntruderAttention", "embed": 32,
                                                                      "heads": 2}  # fmt: skip
    for bad in (-1, 1.5, True, 99):
        fe = {"class": "IntruderAttention", "embed": 32, "heads": 2, "layers": bad}
        card["policy"] = {"net_arch": {"pi": [64], "vf": [64]}, "activation": "tanh", "ortho_init": True,
                          "features_extractor": fe}  # fmt: skip
        with pytest.raises(ValueError, match="policy.features_extractor.layers"):
            policy_spec(card, "x.json")


def test_the_mixer_weights_commands_and_ties():
    from uam_baselines.learn.imitation import _Dataset, _Mixer

    class NoStop:
        signum = None

    sc = Scenario((165.0, 105.0), (165.0, 105.0, 165.0), (0.0, 0.0, 30.0), (60.0, 60.0, 50.0))
    env, obs = views(sc)
    o = np.stack([obs[a] for a in env.agents])  # the two tied arrivals
    data = _Dataset(100, o.shape[1], 3)
    mix = _Mixer(None, LocalFCFS(), data, np.random.default_rng(0), {"k_intruders": 9}, NoStop(), 3.0, 10.0)
    a = mix.act(o)  # share 1: the expert's actions, flown and stored
    assert (a == LocalFCFS().act(o)).all() and data.size == 2 and mix.steps == 2
    want = np.where(a != 1, 3.0, 1.0) * 10.0  # both tied; a command weighs 3
    assert np.array_equal(data.w[:2], want.astype(np.float32))
    lone = views(Scenario((180.0,), (180.0,), (0.0,), (90.0,)))[1]["aircraft_0"][None]  # holds v_max, alone
    mix.act(lone)
    assert data.w[2] == 1.0


def test_a_decentralized_policy_file_flies_uam_capacity(tmp_path):
    """uam-capacity --policy with a decentralized policy's .zip: its env options are tried on the
    stream's ParallelEnv, not on uam/MergeStream-v0 (which refused k_intruders, exit 2)."""
    from uam_baselines.controllers.registry import PRETRAINED

    r = run_main("capacity", "--controllers", "fcfs-local", "--policy", str(PRETRAINED / "d2ma.zip"), "--demands",
                 "300", "--hours", "1", "--horizon", "600", "--workers", "1", "--out", str(tmp_path / "cap"),
                 "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    assert "d2ma" in (tmp_path / "cap" / "capacity.md").read_text()
