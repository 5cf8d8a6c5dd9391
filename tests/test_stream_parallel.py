"""MergeParallelEnv in stream mode: one agent per aircraft of a stream, on uam.stream.StreamSim.

Agents join when their aircraft takes a slot and leave when it exits; the horizon truncates
every agent present; a loss of separation does not end the hour; observations and rewards
are the paper mode's (a paper scenario flown as a stream gives the same dicts, bit for bit);
the paper mode itself is unchanged; a shipped decentralized policy flies streams.
"""

import copy
import hashlib
import pickle
import warnings

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import uam
from uam.params import LocalRewardParams, StreamParams, TrafficParams
from uam.scenario import Scenario, sample_scenarios
from uam.stream_env import MergeStreamEnv

SHORT = dict(demand=900.0, horizon=300.0)  # a 10-slot sector over capacity: aircraft wait, join, leave


def stream_env(**kw):
    return uam.MergeParallelEnv(stream=True, **{**SHORT, **kw})


def hash_policy(obs: np.ndarray) -> int:
    """A deterministic action from one observation (about a third of each)."""
    h = int((np.round(obs.astype(float) * 1000).astype(np.int64) * np.arange(1, obs.size + 1)).sum())
    return h % 3


# -- the PettingZoo contract ------------------------------------------------------------------
def test_parallel_api_and_seed_tests():
    with warnings.catch_warnings():
        # expected: aircraft still waiting for a slot at the horizon never become agents, so
        # not every possible agent finishes
        warnings.filterwarnings("ignore", "No agents present but not all possible_agents")
        parallel_api_test(stream_env(), num_cycles=1000)
    parallel_seed_test(lambda: stream_env(horizon=120.0))


def test_aec_api_after_parallel_to_aec():
    from pettingzoo.test import api_test
    from pettingzoo.utils.conversions import parallel_to_aec

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", "No agents present but not all possible_agents")
        api_test(parallel_to_aec(stream_env(horizon=120.0)), num_cycles=1000)


def test_agents_join_when_admitted_and_leave_when_they_exit():
    env = stream_env(slots=6)
    sim = env.sim
    obs, infos = env.reset(seed=4)
    # names: "aircraft_<index in the stream scenario>", fixed possible_agents bounding any stream
    m = sim.scenarios[0].n_aircraft
    assert env.possible_agents[:m] == [f"aircraft_{k}" for k in range(m)]
    assert len(env.possible_agents) == 3 * 100  # routes x ceil(horizon / min_inter_arrival)
    assert env.observation_space("aircraft_299") is env.observation_space("aircraft_0")
    assert env.action_space("aircraft_299") is env.action_space("aircraft_0")
    rng = np.random.default_rng(0)
    seen, gone, waited = set(env.agents), set(), 0
    assert seen and set(obs) == seen == set(infos)
    while env.agents:
        before = list(env.agents)
        obs, rewards, term, trunc, infos = env.step({a: int(rng.integers(3)) for a in before})
        rec = env.records()
        new = set(obs) - set(before)
        assert set(before) <= set(obs)  # everyone who acted is reported
        for a in new:  # joined on the step it took a slot
            k = env.agent_index(a)
            assert rec["entered"][k] == sim.time[0] and a not in seen
            assert infos[a]["slot"] == env.agent_slot(a) and sim.owner[0, infos[a]["slot"]] == k
        for a, t in term.items():
            k = env.agent_index(a)
            assert t == bool(np.isfinite(rec["exited"][k]))  # terminated exactly when it exits
            if t:
                assert rec["exited"][k] == sim.time[0] and a not in env.agents and infos[a]["slot"] == -1
                assert obs[a][2] == 1.0 and obs[a][3] == 1.0  # seen at its exit point
                gone.add(a)
        seen |= new
        # agents are the slots' aircraft, in stream order; aircraft waiting for a slot are not agents
        owners = np.sort(sim.owner[0][sim.owner[0] >= 0])
        assert env.agents == ([] if sim.done[0] else [f"aircraft_{k}" for k in owners])
        waiting = np.flatnonzero(np.isnan(rec["entered"]) & (rec["scheduled"] <= sim.time[0]))
        waited += waiting.size
        assert not {f"aircraft_{k}" for k in waiting} & (seen | set(env.agents))
        assert not set(env.agents) & gone
    assert waited > 0 and len(gone) > 20
    rec = env.records()
    assert seen == {f"aircraft_{k}" for k in np.flatnonzero(np.isfinite(rec["entered"]))}
    assert gone == {f"aircraft_{k}" for k in np.flatnonzero(np.isfinite(rec["exited"]))}


def test_every_agent_present_is_truncated_at_the_horizon():
    env = stream_env()
    env.reset(seed=2)
    while True:
        before = list(env.agents)
        obs, rewards, term, trunc, infos = env.step(dict.fromkeys(before, 1))
        if not env.agents:
            break
        assert not any(trunc.values())
    sim = env.sim
    assert sim.truncated[0] and not sim.terminated[0] and sim.time[0] == 300.0
    left = {a for a, t in term.items() if t}
    assert set(trunc) == set(before)  # nobody admitted on the last step is reported
    assert {a for a, t in trunc.items() if t} == set(before) - left and len(left) < len(before)
    assert all(infos[a]["in_sector"] for a in set(before) - left)
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step({})


# -- losses of separation ----------------------------------------------------------------------
def test_a_loss_of_separation_does_not_end_the_hour():
    lp = LocalRewardParams()
    env = stream_env(demand=1500.0)
    env.reset(seed=0)
    losses = 0
    while env.agents:
        obs, rewards, term, trunc, infos = env.step(dict.fromkeys(env.agents, 1))  # no control: losses
        hit = [a for a in infos if infos[a]["loss"]]
        losses += len(hit)
        for a in hit:
            assert rewards[a] == lp.collision and not term[a] and infos[a]["in_sector"]
        assert all(rewards[a] != lp.collision for a in infos if not infos[a]["loss"])
    assert env.sim.n_los[0] > 0 and 2 * env.sim.n_los[0] == losses  # each encounter: both aircraft once
    assert env.sim.truncated[0] and not env.sim.terminated[0]


def test_end_on_loss_ends_it_for_everyone():
    env = stream_env(demand=1500.0, end_on_loss=True)
    env.reset(seed=0)
    while env.agents:
        obs, rewards, term, trunc, infos = env.step(dict.fromkeys(env.agents, 1))
    assert env.sim.terminated[0] and env.sim.n_los[0] == 1 and env.sim.time[0] < 300
    assert all(term.values()) and not any(trunc.values())
    assert all(i["collision"] for i in infos.values())
    assert sum(i["loss"] for i in infos.values()) == 2
    assert all(not i["in_sector"] for i in infos.values() if i["loss"])


def test_team_reward_is_the_stream_reward():
    """Every agent gets uam.stream.stream_reward_terms, the reward of uam/MergeStream-v0 with the
    same (no) commands; the idle seconds the parallel env skips pay nothing there (the reset's
    admission step pays no reward, as in the paper mode)."""
    sp = StreamParams(demand=900.0, horizon=300.0)
    sc = uam.sample_stream(np.random.default_rng(5), sp)
    central = MergeStreamEnv(stream=sp)
    central.reset(options={"scenario": sc})
    by_time, done = {}, False
    while not done:
        _, r, term, trunc, _ = central.step(0)
        by_time[float(central.sim.time[0])] = r
        done = term or trunc
    env = uam.MergeParallelEnv(stream=sp, team_reward=True)
    env.reset(options={"scenario": sc})
    paid = {float(env.sim.time[0])}
    while env.agents:
        _, rewards, *_ = env.step(dict.fromkeys(env.agents, 1))
        t = float(env.sim.time[0])
        assert len(set(rewards.values())) == 1 and rewards[next(iter(rewards))] == pytest.approx(by_time[t], abs=1e-12)
        paid.add(t)
    assert min(by_time[t] for t in by_time) < -1.0  # a loss was charged
    assert all(by_time[t] == 0.0 for t in set(by_time) - paid)


# -- the paper's observations and rewards ----------------------------------------------------
def alternate(t: int, obs: np.ndarray) -> int:
    """Everyone speeds up on even steps, slows down on odd ones."""
    return 2 if t % 2 == 0 else 0


def by_observation(t: int, obs: np.ndarray) -> int:
    return hash_policy(obs)


def fly(env, scenario, policy):
    obs, infos = env.reset(options={"scenario": scenario})
    steps = [(obs, {}, {}, infos)]
    t = 0
    while env.agents:
        obs, rewards, term, _, infos = env.step({a: policy(t, obs[a]) for a in env.agents})
        steps.append((obs, rewards, term, infos))
        t += 1
    return steps


# aircraft 0 (alternating 60 / 50 m/s) exits at t = 69 s, slowing down on that step, and
# aircraft 2 takes its slot on that very step
REUSE = Scenario(
    entry_angles=(165.0, 195.0),
    routes=(165.0, 195.0, 165.0, 195.0),
    arrival_times=(3.0, 30.0, 69.0, 90.0),
    entry_speeds=(50.0, 50.0, 50.0, 50.0),
)


@pytest.mark.parametrize("k", [4, 9])
def test_a_paper_scenario_flown_as_a_stream_gives_the_paper_dicts(k):
    """Up to the paper's end (after a loss: up to the step before), observations, rewards and
    terminations are those of the paper mode, bit for bit, with slots recycled (also when an
    aircraft exits on the step its slot takes the next one) and intruders in arrival order."""
    # in scenarios 67 and 84 ties between equal distances decide intruder blocks while a later
    # aircraft flies in a lower slot (slot order there gives other observations)
    sampled = sample_scenarios(8, 85)
    cases = [(REUSE, 4, alternate)] + [(sampled[i], 10, by_observation) for i in (0, 1, 2, 67, 84)]
    for sc, n, policy in cases:
        paper = fly(uam.MergeParallelEnv(n_aircraft=n, k_intruders=k), sc, policy)
        env = uam.MergeParallelEnv(stream=True, slots=n, horizon=400.0, k_intruders=k)
        stream = fly(env, sc, policy)
        collided = paper[-1][1] and min(paper[-1][1].values()) == LocalRewardParams().collision
        upto = len(paper) - 1 if collided else len(paper)
        for (po, pr, pt, _), (so, sr, st, _) in zip(paper[:upto], stream[:upto]):
            assert po.keys() == so.keys() and pr == sr and pt == st
            assert all(np.array_equal(po[a], so[a]) for a in po)
        if sc is REUSE:
            assert not collided and len(stream) == len(paper)
            assert np.isfinite(env.records()["exited"]).all()
            exit0 = next(i for i, s in enumerate(stream) if s[2].get("aircraft_0"))
            assert env.records()["exited"][0] == 69.0
            # aircraft 2 joins on that step, in the slot aircraft 0 flew in
            assert stream[exit0][3]["aircraft_2"]["slot"] == stream[exit0 - 1][3]["aircraft_0"]["slot"]
            assert stream[exit0][3]["aircraft_0"]["slot"] == -1 and "aircraft_2" not in stream[exit0 - 1][0]


# the paper mode at the commit before stream mode (a1f7b80): two seeded episodes of each setting,
# observations, infos, rewards, terminations, truncations and state() hashed
PAPER_FINGERPRINTS = [
    ({}, "5bb3d0ae595b62a4"),
    ({"team_reward": True, "k_intruders": 9}, "19a0299a077214f7"),
    ({"skip_idle": False, "n_aircraft": 6}, "5bef3596c5049dea"),
]


def paper_fingerprint(**kw) -> str:
    env = uam.MergeParallelEnv(**kw)
    h = hashlib.sha256()
    for seed in (3, 11):
        obs, infos = env.reset(seed=seed)
        t = 0
        while env.agents:
            names = list(env.agents)
            for a in names:
                h.update(a.encode())
                h.update(np.round(obs[a].astype(float), 6).tobytes())
                h.update(repr(sorted(infos[a].items())).encode())
            obs, rew, term, trunc, infos = env.step({a: (t + int(a.split("_")[1])) % 3 for a in names})
            for a in sorted(rew):
                h.update(f"{a}{round(rew[a], 9)}{term[a]}{trunc[a]}".encode())
            h.update(np.round(env.state().astype(float), 6).tobytes())
            t += 1
    return h.hexdigest()[:16]


@pytest.mark.parametrize("kw,want", PAPER_FINGERPRINTS)
def test_paper_mode_is_unchanged(kw, want):
    assert paper_fingerprint(**kw) == want
    env = uam.MergeParallelEnv(**kw)
    assert env.stream is None and len(env.possible_agents) == kw.get("n_aircraft", 10)


# -- arguments, rendering, copies ------------------------------------------------------------
@pytest.mark.parametrize(
    "kw,field",
    [
        ({"stream": "yes"}, "stream"),
        ({"demand": 900.0}, "demand"),
        ({"stream": False, "slots": 4}, "slots"),
        ({"stream": True, "demand": -1.0}, "StreamParams.demand"),
        ({"stream": True, "slots": 0}, "StreamParams.slots"),
        ({"stream": True, "horizon": float("nan")}, "StreamParams.horizon"),
        ({"stream": True, "end_on_loss": 1}, "StreamParams.end_on_loss"),
        ({"stream": StreamParams(), "demand_range": (900.0, 300.0)}, "StreamParams.demand_range"),
        ({"stream": True, "n_aircraft": 5}, "n_aircraft"),
        ({"stream": True, "skip_idle": False}, "skip_idle"),
        ({"stream": True, "traffic": TrafficParams(inter_arrival_range=(5.0, 30.0))}, "inter_arrival_range"),
        ({"stream": True, "traffic": TrafficParams(min_inter_arrival=1.0)}, "min_inter_arrival"),
        ({"stream": True, "traffic": TrafficParams(inter_arrival_mean=10.0)}, "inter_arrival_mean"),
        ({"stream": True, "traffic": TrafficParams(entry_angles=(165.0, 200.0))}, "entry_angles"),
        ({"stream": True, "k_intruders": 0}, "k_intruders"),
    ],
)
def test_bad_arguments_name_the_field(kw, field):
    with pytest.raises(ValueError, match=field):
        uam.MergeParallelEnv(**kw)


def test_bad_calls():
    with pytest.raises(TypeError, match="unexpected keyword argument 'demmand'"):
        uam.MergeParallelEnv(stream=True, demmand=900.0)
    env = stream_env(horizon=30.0)
    with pytest.raises(RuntimeError, match="before reset"):
        env.step({})
    long = uam.sample_stream(np.random.default_rng(0), StreamParams(horizon=600.0))
    with pytest.raises(ValueError, match=r"options\['scenario'\].*at most 30 aircraft"):
        env.reset(options={"scenario": long})
    with pytest.raises(ValueError, match=r"options\['scenario'\].*stream scenario"):
        env.reset(options={"scenario": uam.scenario_preset("verification")})
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions"):
        env.step({"aircraft_299": 1})  # a possible agent, not in the sector
    with pytest.raises(ValueError, match="actions"):
        env.step({env.agents[0]: 1.0})
    with pytest.raises(RuntimeError, match="paper's mode"):
        env.local_observations(np.array([0]))


def test_render_state_and_copies():
    pytest.importorskip("PIL")
    env = stream_env(render_mode="rgb_array")
    obs, _ = env.reset(seed=1)
    for _ in range(40):
        obs, *_ = env.step({a: hash_policy(obs[a]) for a in env.agents})
    assert env.render().shape == (640, 640, 3)
    assert env.state().shape == (30,) and env.state_space.shape == (30,)
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    acts = dict.fromkeys(env.agents, 2)
    want = env.step(acts)
    for twin in twins:
        got = twin.step(acts)
        assert got[1:] == want[1:] and all(np.array_equal(got[0][a], want[0][a]) for a in want[0])
        assert twin.render().shape == (640, 640, 3)


# -- a shipped decentralized policy in the stream -----------------------------------------------
def test_a_shipped_decentralized_policy_flies_streams():
    pytest.importorskip("torch")
    from uam.metrics import stream_metrics
    from uam_baselines.evaluation.stream_decentralized import fly_streams_decentralized

    sp = StreamParams(demand=900.0, horizon=300.0)
    scenarios = uam.sample_streams(7, 2, sp)
    calls = []
    records = fly_streams_decentralized("d2mav-a", scenarios, sp, batch=2, callback=lambda d, t: calls.append((d, t)))
    assert len(records) == 2 and sorted(calls) == [(1, 2), (2, 2)]
    for sc, r in zip(scenarios, records):
        assert r["scheduled"].size == sc.n_aircraft and r["truncated"] and r["time"] == 300.0
        due = r["scheduled"] <= r["time"]
        entered, exited = np.isfinite(r["entered"]), np.isfinite(r["exited"])
        waiting, in_sector = due & ~entered, entered & ~exited
        assert due.sum() == exited.sum() + in_sector.sum() + waiting.sum()
        assert in_sector.sum() <= sp.slots and exited.sum() > 20 and not (exited & ~entered).any()
        assert r["losses"].sum() == 2 * r["n_los"]
        assert r["commands"][entered].sum() > 0  # the policy flies them
    m = stream_metrics(records, uam.SectorParams(), sp)
    assert m["aircraft"] == sum(np.isfinite(r["entered"]).sum() for r in records) and m["episodes"] == 2
    # one stream at a time flies the same
    again = fly_streams_decentralized("d2mav-a", scenarios[1:], sp, batch=1)
    assert all(np.array_equal(again[0][k], records[1][k], equal_nan=True) for k in ("entered", "exited", "commands"))
    assert again[0]["return"] == records[1]["return"] and np.isfinite(records[0]["return"])


def test_stream_mode_is_its_own_class_and_the_paper_mode_has_no_stream_branch():
    import inspect

    from uam.parallel import MergeStreamParallelEnv

    env = uam.MergeParallelEnv(stream=True, horizon=120)
    assert type(env) is MergeStreamParallelEnv and isinstance(env, uam.MergeParallelEnv)
    assert type(uam.MergeParallelEnv()) is uam.MergeParallelEnv
    assert type(uam.MergeParallelEnv(stream=False)) is uam.MergeParallelEnv
    assert type(pickle.loads(pickle.dumps(env))) is MergeStreamParallelEnv
    assert "self.stream is" not in inspect.getsource(uam.MergeParallelEnv)
