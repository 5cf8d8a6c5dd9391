"""Objectives (RewardParams.objective): the paper's Eq. 26 unchanged by default, and "delay",
a cost per aircraft-second in the sector, in the single env, the vector env and evaluate()."""

import re

import gymnasium
import numpy as np
import pytest

import uam
from uam import _kernels
from uam.core import REWARD_TERMS
from uam.params import OBJECTIVES, RewardParams
from uam_baselines.controllers.rules import FCFS, NoAction
from uam_baselines.evaluation.evaluate import evaluate

DT = uam.SectorParams().dt
P_CMD = (0.0, 0.02, 0.05, 0.3)  # per episode / sub-env: no command ... many (successes and collisions)
_FCFS = FCFS()


def _masked_action(rng, mask, p_cmd, obs=None):
    """A random valid command with probability p_cmd, else FCFS's action on ``obs`` (the no-op without)."""
    if rng.random() < p_cmd:
        return int(rng.choice(np.flatnonzero(mask)))
    return 0 if obs is None else _FCFS.act_one(obs)


def _separation(sim, beta):
    """Eq. 22-23 from the pairs of active aircraft: mean of beta (outer - d) over them (d < outer counts)."""
    d = sim.pair_d
    if d.size == 0:
        return 0.0
    return beta * float(np.maximum(uam.SectorParams().outer_boundary - d, 0.0).mean())


def _charged_seconds(sim):
    """Aircraft-seconds from each arrival to its exit, or to the episode's end (for those still flying)."""
    entered = ~np.isnan(sim.entered_at)
    end = np.where(np.isnan(sim.exited_at), sim.time, np.minimum(sim.exited_at, sim.time))
    return float((end - sim.entered_at)[entered].sum())


def test_the_default_objective_is_the_papers():
    rp = RewardParams()
    assert rp.objective == "paper"
    assert rp.terms == REWARD_TERMS == ("episode", "separation", "speed", "action") == OBJECTIVES["paper"]
    assert RewardParams(objective="delay").terms == ("episode", "separation", "delay", "action")
    assert set(OBJECTIVES) == {"paper", "delay"}
    # the default env, an explicit paper objective and an explicit RewardParams fly the same rewards
    envs = [
        gymnasium.make("uam/Merge-v0"),
        gymnasium.make("uam/Merge-v0", objective="paper"),
        uam.CentralizedMergeEnv(reward=RewardParams(objective="paper")),
    ]
    assert all(e.unwrapped.reward_params == rp for e in envs)
    rng = np.random.default_rng(1)
    for ep in range(4):
        for e in envs:
            e.reset(seed=40 + ep)
        while True:
            a = _masked_action(rng, envs[0].unwrapped.action_masks(), P_CMD[ep])
            out = [e.step(a) for e in envs]
            assert out[0][1] == out[1][1] == out[2][1]
            assert dict(out[0][4]["reward_components"]) == dict(out[1][4]["reward_components"])
            assert dict(out[0][4]["reward_components"]) == dict(out[2][4]["reward_components"])
            if out[0][2]:
                break


@pytest.mark.parametrize("objective", list(OBJECTIVES))
def test_single_env_terms_are_the_objectives_and_sum_to_the_reward(objective):
    env = gymnasium.make("uam/Merge-v0", objective=objective)
    u = env.unwrapped
    rp = RewardParams(objective=objective)
    assert u.reward_params == rp
    terms = rp.terms
    rng = np.random.default_rng(7)
    ends = {"success": 0, "collision": 0}
    for ep in range(12):
        p_cmd = P_CMD[ep % len(P_CMD)]
        obs, info = env.reset(seed=300 + ep)
        assert tuple(info["reward_components"]) == terms
        assert all(v == 0.0 for v in info["reward_components"].values())
        total = dict.fromkeys(terms, 0.0)
        while True:
            a = _masked_action(rng, u.action_masks(), p_cmd, obs if ep % 2 else None)  # FCFS on odd episodes
            obs, r, term, _, info = env.step(a)
            c = info["reward_components"]
            assert tuple(c) == terms  # the names, in the order of the columns
            assert r == sum(c.values())  # exactly: the reward is their sum left to right
            for k in terms:
                total[k] += c[k]
            sim = u.sim
            if term:
                # the terminal step holds only the episode term
                assert c["separation"] == c[terms[2]] == c["action"] == 0.0
                if objective == "paper":
                    assert c["episode"] == (rp.terminal if sim.success else -rp.terminal)
                else:
                    assert c["episode"] == (rp.terminal if sim.success else -rp.loss_penalty)
                break
            assert c["episode"] == 0.0
            assert c["action"] == (rp.beta_u if a else 0.0)
            n_active = int(info["active"].sum())
            if objective == "paper":
                mean_v = float(sim.speed[sim.active].mean()) if n_active else 0.0
                assert c["speed"] == pytest.approx(rp.beta_v * mean_v, abs=1e-12)
                assert c["separation"] == pytest.approx(_separation(sim, rp.beta_s), abs=1e-12)
            else:
                assert c["delay"] == rp.beta_t * DT * n_active
                assert c["separation"] == 0.0  # beta_sd = 0 by default
        ends["success" if info["success"] else "collision"] += 1
        if objective == "delay":
            # every episode: beta_t times the aircraft-seconds from each arrival to its exit or the end
            assert total["delay"] == pytest.approx(rp.beta_t * _charged_seconds(u.sim), abs=1e-9)
            if info["success"]:
                # a successful episode: exactly beta_t times the summed crossing times (no step more or less)
                ct = info["crossing_times"]
                assert not np.isnan(ct).any()
                assert abs(total["delay"] - rp.beta_t * ct.sum()) <= 1e-9, (total["delay"], ct.sum())
    assert ends["success"] >= 2 and ends["collision"] >= 2, ends


def test_delay_separation_weight_and_the_papers_terms_agree_step_by_step():
    """With beta_sd = beta_s the delay objective's separation and action terms are the paper's."""
    paper = uam.CentralizedMergeEnv()
    delay = uam.CentralizedMergeEnv(objective="delay", beta_sd=-0.005, beta_t=-0.5, loss_penalty=3.0)
    rng = np.random.default_rng(5)
    seen_sep = False
    for ep in range(3):
        paper.reset(seed=ep)
        delay.reset(seed=ep)
        while True:
            a = _masked_action(rng, paper.action_masks(), 0.05)
            _, r1, t1, _, i1 = paper.step(a)
            _, r2, t2, _, i2 = delay.step(a)
            c1, c2 = i1["reward_components"], i2["reward_components"]
            assert t1 == t2 and c1["separation"] == c2["separation"] and c1["action"] == c2["action"]
            seen_sep |= c1["separation"] < 0
            if t1:
                assert c2["episode"] == (10.0 if i2["success"] else -3.0)
                break
            assert c2["delay"] == -0.5 * DT * int(i2["active"].sum())
    assert seen_sep


def test_aircraft_placed_at_reset_are_charged_from_the_first_step():
    """The delay term is charged after each step for the aircraft then in the sector. An aircraft
    that arrives during the episode is charged exactly its crossing time; one placed in the
    sector at reset (t = 0, no reward) one step less: sum = beta_t (sum of crossings - dt * placed)."""
    sc = uam.scenario_preset("verification")
    env = uam.CentralizedMergeEnv(n_aircraft=sc.n_aircraft, objective="delay")
    _, info = env.reset(options={"scenario": sc})
    placed = int(info["active"].sum())
    assert placed == sc.n_aircraft == 3
    total = 0.0
    while True:
        _, _, term, _, info = env.step(0)
        total += info["reward_components"]["delay"]
        if term:
            break
    assert info["success"]
    ct = info["crossing_times"]
    assert total == pytest.approx(-0.02 * (ct.sum() - DT * placed), abs=1e-12)
    assert total != pytest.approx(-0.02 * ct.sum(), abs=1e-6)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("objective", list(OBJECTIVES))
def test_vector_env_terms_sum_to_the_reward(objective, backend):
    if backend == "numba" and not _kernels.AVAILABLE:
        pytest.skip("numba (the fast extra) is not installed")
    b = 4
    envs = gymnasium.make_vec("uam/Merge-v0", num_envs=b, objective=objective, backend=backend)
    assert envs.sim.backend == backend
    rp = RewardParams(objective=objective)
    terms = rp.terms
    obs, info = envs.reset(seed=21)
    assert {k for k in info["reward_components"] if not k.startswith("_")} == set(terms)
    rng = np.random.default_rng(3)
    total = np.zeros((b, 4))
    ended = np.zeros(b, dtype=bool)  # NextStep: the next step of these sub-envs is their reset
    ends = {"success": 0, "collision": 0}
    for _ in range(700):
        masks = envs.action_masks()
        # sub-envs 1 and 2 fly FCFS with a few random commands (successes), 0 none, 3 many (collisions)
        a = np.array([_masked_action(rng, masks[i], P_CMD[i], obs[i] if i in (1, 2) else None) for i in range(b)])
        obs, rew, term, trunc, info = envs.step(a)
        c = info["reward_components"]
        assert [k for k in c if not k.startswith("_")] == list(terms)
        cols = np.stack([c[k] for k in terms], axis=1)
        np.testing.assert_array_equal(rew, cols[:, 0] + cols[:, 1] + cols[:, 2] + cols[:, 3])
        assert not trunc.any()
        # reset steps pay nothing and start the sums afresh
        assert (cols[ended] == 0.0).all() and not term[ended].any()
        total[ended] = 0.0
        total += cols
        if objective == "delay":
            live = ~term
            np.testing.assert_array_equal(c["delay"][live], rp.beta_t * DT * info["active"][live].sum(axis=1))
        for i in np.flatnonzero(term):
            ok = bool(info["success"][i])
            ends["success" if ok else "collision"] += 1
            want = (rp.terminal if ok else -(rp.loss_penalty if objective == "delay" else rp.terminal), 0.0, 0.0, 0.0)
            assert tuple(cols[i]) == want
            if objective == "delay" and ok:
                ct = info["crossing_times"][i]
                assert abs(total[i, 2] - rp.beta_t * ct.sum()) <= 1e-9, (total[i, 2], ct.sum())
        ended = term.copy()
    assert ends["success"] >= 3 and ends["collision"] >= 3, ends


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba (the fast extra) is not installed")
def test_delay_rewards_are_the_same_on_both_backends():
    envs = [
        gymnasium.make_vec("uam/Merge-v0", num_envs=8, objective="delay", beta_sd=-0.003, backend=k)
        for k in ("numba", "numpy")
    ]
    for e in envs:
        e.reset(seed=5)
    rng = np.random.default_rng(0)
    for _ in range(300):
        masks = envs[0].action_masks()
        a = np.array([_masked_action(rng, m, 0.1) for m in masks])
        (o1, r1, t1, _, i1), (o2, r2, t2, _, i2) = (e.step(a) for e in envs)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(t1, t2)
        for k in RewardParams(objective="delay").terms:
            np.testing.assert_array_equal(i1["reward_components"][k], i2["reward_components"][k])


@pytest.fixture(scope="module")
def eval_scenarios():
    """Normal traffic (FCFS succeeds) and blocked traffic (collisions)."""
    base = uam.sample_scenarios(77, 40)
    return base[:20] + [s.with_blocked(k % s.n_aircraft) for k, s in enumerate(base[20:])]


@pytest.mark.parametrize("backend", ["auto", "numpy"])
@pytest.mark.parametrize("rule", [FCFS, NoAction])
def test_evaluate_records_the_return_under_every_objective(eval_scenarios, monkeypatch, backend, rule):
    if backend == "numpy":
        monkeypatch.setattr(_kernels, "AVAILABLE", False)  # BatchSim(backend="auto") falls back to numpy
    paper = evaluate(rule(), eval_scenarios, batch=16)
    delay = evaluate(rule(), eval_scenarios, {"objective": "delay"}, batch=16)
    assert len(paper) == len(delay) == len(eval_scenarios)
    beta_u, beta_t = RewardParams().beta_u, RewardParams().beta_t
    outcomes = set()
    for p, d in zip(paper, delay):
        assert {"return_paper", "return_delay"} <= p.keys()
        assert p["return_paper"] == p["return"]  # the paper's env: its return is the paper objective's
        assert d["return_delay"] == d["return"]
        assert p["return_delay"] == d["return"]  # the same flight under the delay objective
        assert d["return_paper"] == p["return"]
        assert (p["success"], p["length"], p["n_actions"]) == (d["success"], d["length"], d["n_actions"])
        outcomes.add(p["success"])
        if p["success"]:
            # delay objective, beta_sd = 0: +L, beta_t per aircraft-second, beta_u per command step
            # (a command on the terminal step is not charged: that step pays only +L)
            base = 10.0 + beta_t * sum(p["crossing_times"])
            charged = (p["return_delay"] - base) / beta_u
            assert any(abs(charged - k) < 1e-6 for k in (p["n_actions"], p["n_actions"] - 1)), (charged, p)
        else:
            assert p["return_delay"] < -50.0 + 1e-9  # the loss penalty, plus costs
    assert outcomes == {True, False}


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba (the fast extra) is not installed")
def test_evaluate_objective_returns_agree_across_backends(eval_scenarios, monkeypatch):
    fast = evaluate(FCFS(), eval_scenarios, {"objective": "delay"})
    monkeypatch.setattr(_kernels, "AVAILABLE", False)
    slow = evaluate(FCFS(), eval_scenarios, {"objective": "delay"})
    for f, s in zip(fast, slow):
        for k in ("return", "return_paper", "return_delay"):
            assert f[k] == pytest.approx(s[k], abs=1e-12), k


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"objective": "x"}, "RewardParams.objective"),
        ({"objective": 3}, "RewardParams.objective"),
        ({"beta_t": 0.1}, "RewardParams.beta_t"),
        ({"beta_t": float("nan")}, "RewardParams.beta_t"),
        ({"loss_penalty": -1.0}, "RewardParams.loss_penalty"),
        ({"beta_sd": 1.0}, "RewardParams.beta_sd"),
    ],
)
def test_bad_objective_values_name_the_field(kwargs, field):
    pattern = rf"^{re.escape(field)} must be"
    with pytest.raises(ValueError, match=pattern):
        RewardParams(**kwargs)
    with pytest.raises(ValueError, match=pattern):
        gymnasium.make("uam/Merge-v0", **kwargs)
    with pytest.raises(ValueError, match=pattern):
        gymnasium.make_vec("uam/Merge-v0", num_envs=2, **kwargs)


def test_bad_objective_message_lists_the_objectives():
    with pytest.raises(ValueError) as e:
        RewardParams(objective="speed")
    assert "'delay'" in str(e.value) and "'paper'" in str(e.value) and "'speed'" in str(e.value)


def test_team_reward_names_the_terms_of_its_objective():
    sim = uam.MergeSim()
    sim.reset(uam.sample_scenarios(0, 1)[0])
    for _ in range(20):
        sim.step()
    rp = RewardParams(objective="delay")
    c = uam.team_reward(sim, False, rp)
    assert tuple(c) == rp.terms  # ("episode", "separation", "delay", "action"); got "speed" for the delay term
