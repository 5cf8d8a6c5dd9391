"""uam/MergeStream-v0 and the PettingZoo stream mode as third-party clients fly them.

Gymnasium's ``make`` (default wrappers, RecordEpisodeStatistics, TimeLimit, FlattenObservation,
rendering), ``make_vec`` (sync, async, the env's own vector env) with the vector episode
statistics, a CleanRL-style loop, Stable-Baselines3 (its env checker, ``make_vec_env``,
``Monitor``, ``set_options``, PPO and sb3-contrib's MaskablePPO), PettingZoo's AEC idiom over a
stream and the pool that bridges stream agents to SuperSuit; copies across wrappers and explicit
streams through wrapped envs. What tests/test_stream.py and tests/test_stream_parallel.py
already check (the bare env, check_env without rendering, make_vec against sync, api tests) is
not repeated. Every episode here is short (120-200 s).
"""

import copy
import pickle
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers import FlattenObservation, RecordEpisodeStatistics, TimeLimit
from gymnasium.wrappers.vector import RecordEpisodeStatistics as VectorRecordEpisodeStatistics

import uam
from uam.metrics import stream_metrics
from uam.params import StreamParams
from uam.stream import stream_records
from uam.stream_env import MergeStreamEnv, MergeStreamVectorEnv
from uam_baselines.controllers.rules import FCFS

ID = "uam/MergeStream-v0"
H = 120  # horizon [s] = steps (dt = 1 s)
KW = dict(horizon=float(H), demand=900.0)  # a 10-slot sector with traffic waiting: slots fill and free
_FCFS = FCFS(order="merge")
OPS_KEYS = {"aircraft", "losses", "hours", "throughput_per_hour", "mean_delay", "slot_occupancy"}


def _masked_random(rng, mask: np.ndarray) -> int:
    """A random valid action: a command half the time (when one is valid)."""
    valid = np.flatnonzero(mask)
    if rng.random() < 0.5 or valid.size == 1:
        return 0
    return int(rng.choice(valid[1:]))


def _reference_episodes(seed: int, n_episodes: int, policy=None, env_kwargs=KW):
    """Return, last obs, operations and reset obs of consecutive episodes of a bare MergeStreamEnv
    seeded once (later resets continue its generator, as autoreset does)."""
    env = MergeStreamEnv(**env_kwargs)
    out = []
    obs, _ = env.reset(seed=seed)
    for _ in range(n_episodes):
        first, ret, steps, end = obs, 0.0, 0, False
        while not end:
            obs, r, term, trunc, info = env.step(0 if policy is None else policy(obs))
            ret += r
            steps += 1
            end = term or trunc
        last = obs
        obs, _ = env.reset()
        out.append({"reset_obs": first, "return": ret, "length": steps, "last_obs": last, "ops": info["operations"]})
        out[-1]["next_obs"] = obs
    return out


# -- gymnasium.make and single-env wrappers ----------------------------------------------------


def test_make_stacks_the_default_wrappers_and_action_masks_match_the_step():
    """OrderEnforcing(PassiveEnvChecker(MergeStreamEnv)); the env's masks, reached through the
    stack, say which commands the step then accepts (info['valid_action']); a free slot's two
    commands are masked; every observation of a dense episode is in the observation space and no
    wrapper warns."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env = gymnasium.make(ID, **KW)
        assert isinstance(env, gymnasium.wrappers.OrderEnforcing)
        assert isinstance(env.env, gymnasium.wrappers.PassiveEnvChecker)
        assert type(env.unwrapped) is MergeStreamEnv and env.spec.id == ID and env.spec.kwargs == KW
        assert env.spec.max_episode_steps is None  # the env truncates itself at the horizon
        rng = np.random.default_rng(0)
        obs, info = env.reset(seed=3)
        checked = {True: 0, False: 0}
        end, steps = False, 0
        while not end:
            assert obs.dtype == np.float32 and env.observation_space.contains(obs)
            mask = env.unwrapped.action_masks()
            np.testing.assert_array_equal(mask, env.get_wrapper_attr("action_masks")())
            assert mask.shape == (env.action_space.n,) == (21,) and mask.dtype == np.bool_ and mask[0]
            free = ~info["active"]
            assert not mask[1:][np.repeat(free, 2)].any()  # commands to free slots are masked
            # every fifth step a masked-out command (when there is one), else a valid random action
            bad = np.flatnonzero(~mask)
            a = int(rng.choice(bad)) if steps % 5 == 0 and bad.size else _masked_random(rng, mask)
            obs, r, term, end, info = env.step(a)
            if a > 0:
                assert info["valid_action"] == bool(mask[a]) and info["commanded"] == (a - 1) // 2
                checked[bool(mask[a])] += 1
            assert not term and np.isfinite(r)
            steps += 1
    assert steps == H and checked[True] > 20 and checked[False] > 10
    assert OPS_KEYS <= set(info["operations"])


def test_record_episode_statistics_at_the_horizon():
    env = RecordEpisodeStatistics(gymnasium.make(ID, **KW))
    ref = _reference_episodes(5, 2, policy=_FCFS.act_one)
    obs, _ = env.reset(seed=5)
    for k in range(2):
        np.testing.assert_array_equal(obs, ref[k]["reset_obs"])
        ret, end = 0.0, False
        while not end:
            obs, r, term, trunc, info = env.step(_FCFS.act_one(obs))
            ret += r
            end = term or trunc
            assert ("episode" in info) == end
        assert not term and trunc
        assert info["episode"]["l"] == H == ref[k]["length"]
        assert info["episode"]["r"] == pytest.approx(ret, abs=1e-9) == ref[k]["return"]
        assert info["operations"] == ref[k]["ops"] and info["operations"]["hours"] == pytest.approx(H / 3600)
        obs, _ = env.reset()
    assert ref[0]["return"] != ref[1]["return"]  # two different streams


def test_time_limit_shorter_than_the_horizon_truncates_and_the_env_resets_cleanly():
    for env in (gymnasium.make(ID, max_episode_steps=50, **KW), TimeLimit(gymnasium.make(ID, **KW), 50)):
        assert isinstance(env, TimeLimit)
        for episode in range(2):
            env.reset(seed=1 if episode == 0 else None)
            for k in range(1, 51):
                _, _, term, trunc, info = env.step(0)
                assert not term and trunc == (k == 50)
            sim = env.unwrapped.sim
            assert sim.time[0] == 50.0 and not sim.done[0]  # the stream itself goes on ...
            assert "operations" not in info  # ... so it has not reported its episode
            ops = env.unwrapped.operations()  # but a client can ask for the hour so far
            assert ops["hours"] == pytest.approx(50 / 3600) and ops["aircraft"] > 0
        env.reset()
        assert env.unwrapped.sim.time[0] == 0.0
    # a limit longer than the horizon: the env truncates first, with its operations
    env = gymnasium.make(ID, max_episode_steps=500, **KW)
    env.reset(seed=0)
    for k in range(1, H + 1):
        _, _, term, trunc, info = env.step(0)
        assert trunc == (k == H)
    assert info["operations"]["hours"] == pytest.approx(H / 3600)


def test_flatten_observation_is_the_identity_on_the_stream_box():
    kw = dict(KW, observation="compliance", slots=4)
    env = FlattenObservation(gymnasium.make(ID, **kw))
    bare = MergeStreamEnv(**kw)
    assert env.observation_space == bare.observation_space == gymnasium.spaces.Box(-1, 1, (20,), np.float32)
    o1, _ = env.reset(seed=2)
    o2, _ = bare.reset(seed=2)
    rng = np.random.default_rng(1)
    for _ in range(H):
        np.testing.assert_array_equal(o1, o2)
        assert o1.dtype == np.float32 and o1.shape == (20,)
        a = _masked_random(rng, bare.action_masks())
        o1, r1, *_ = env.step(a)
        o2, r2, *_ = bare.step(a)
        assert r1 == r2
    assert (o1[15:] != 0).any()  # the compliance features were exercised


# -- gymnasium.make_vec -----------------------------------------------------------------------


@pytest.mark.parametrize("autoreset", ["NextStep", "SameStep"])
@pytest.mark.parametrize("mode", ["sync", "async", "vector_entry_point"])
def test_make_vec_episode_statistics_at_truncation(mode, autoreset):
    """Two episodes per sub-env through the vector RecordEpisodeStatistics: length = horizon / dt,
    the return and the operations those of the single env seeded seed + i (the second episode
    continues its generator)."""
    if mode == "vector_entry_point":
        kw = dict(autoreset_mode=autoreset)
    else:
        kw = dict(vector_kwargs={"autoreset_mode": AutoresetMode(autoreset)})
    envs = VectorRecordEpisodeStatistics(gymnasium.make_vec(ID, num_envs=2, vectorization_mode=mode, **KW, **kw))
    ref = [_reference_episodes(11 + i, 2) for i in range(2)]
    try:
        assert envs.metadata["autoreset_mode"] == AutoresetMode(autoreset)
        assert envs.single_observation_space.shape == (30,) and envs.single_action_space.n == 21
        obs, _ = envs.reset(seed=11)
        np.testing.assert_array_equal(obs, [ref[0][0]["reset_obs"], ref[1][0]["reset_obs"]])
        ends = []
        for k in range(1, 2 * H + 3):
            obs, r, term, trunc, info = envs.step(np.zeros(2, dtype=np.int64))
            assert not term.any()
            if trunc.any():
                assert trunc.all() and info["_episode"].all()
                e = len(ends)
                np.testing.assert_array_equal(info["episode"]["l"], [H, H])
                np.testing.assert_allclose(info["episode"]["r"], [ref[i][e]["return"] for i in range(2)], atol=1e-9)
                ops = info["operations"] if autoreset == "NextStep" else info["final_info"]["operations"]
                assert ops["_aircraft"].all() and ops["aircraft"].dtype == np.int64
                np.testing.assert_array_equal(ops["aircraft"], [ref[i][e]["ops"]["aircraft"] for i in range(2)])
                np.testing.assert_allclose(ops["hours"], H / 3600)
                if autoreset == "SameStep":  # the last obs aside, the new episode's first obs returned
                    for i in range(2):
                        np.testing.assert_array_equal(info["final_obs"][i], ref[i][e]["last_obs"])
                        np.testing.assert_array_equal(obs[i], ref[i][e]["next_obs"])
                ends.append(k)
            else:
                assert "episode" not in info and "operations" not in info
        # NextStep: the step after the end is the reset step (no reward), not counted in the length
        assert ends == ([H, 2 * H + 1] if autoreset == "NextStep" else [H, 2 * H])
    except BaseException:
        envs.close(terminate=True)  # an async env with a failed step would wait for it forever
        raise
    envs.close()


def test_async_vector_env_infos_equal_sync_across_episode_ends():
    """The async worker's batched infos (an int and a float operations key, masks, nested reward
    components) equal the sync env's, key by key, at a random masked policy."""
    sync = gymnasium.make_vec(ID, num_envs=2, vectorization_mode="sync", **KW)
    asyn = gymnasium.make_vec(ID, num_envs=2, vectorization_mode="async", **KW)
    try:
        o1, _ = sync.reset(seed=4)
        o2, _ = asyn.reset(seed=4)
        np.testing.assert_array_equal(o1, o2)
        rng = np.random.default_rng(4)
        ends = 0
        for _ in range(H + 5):
            masks = np.stack(sync.call("action_masks"))
            np.testing.assert_array_equal(masks, np.stack(asyn.call("action_masks")))
            a = np.array([_masked_random(rng, m) for m in masks])
            r1, r2 = sync.step(a), asyn.step(a)
            for x, y in zip(r1[:4], r2[:4]):
                assert x.dtype == y.dtype
                np.testing.assert_array_equal(x, y)
            i1, i2 = r1[4], r2[4]
            assert set(i1) == set(i2)
            for k in i1:
                if isinstance(i1[k], dict):
                    assert set(i1[k]) == set(i2[k])
                    for j in i1[k]:
                        assert i1[k][j].dtype == i2[k][j].dtype
                        np.testing.assert_array_equal(i1[k][j], i2[k][j])
                else:
                    assert i1[k].dtype == i2[k].dtype
                    np.testing.assert_array_equal(i1[k], i2[k], err_msg=k)
            ends += int(r1[3].sum())
        assert ends == 2
    except BaseException:
        asyn.close(terminate=True)
        raise
    asyn.close()
    sync.close()


def test_cleanrl_style_loop_reads_operations_at_episode_ends():
    """CleanRL's loop (NextStep autoreset): ``next_done = terminations | truncations``; the step
    after an end is the reset step, where the action is ignored (commanded = -1, no reward);
    ``infos['operations']`` at the ends are those of the episodes the actions flew."""
    n = 3
    envs = gymnasium.vector.SyncVectorEnv([lambda: RecordEpisodeStatistics(gymnasium.make(ID, **KW)) for _ in range(n)])
    next_obs, _ = envs.reset(seed=20)
    next_done = np.zeros(n, dtype=bool)
    rng = np.random.default_rng(20)
    actions_of = [[[]] for _ in range(n)]  # per env, per episode, the actions that flew it
    episodes, operations = [], []
    for step in range(2 * H + 4):
        masks = np.stack(envs.call("action_masks"))
        action = np.array([_masked_random(rng, m) for m in masks])
        action[next_done] = 1 + 2 * rng.integers(0, 10, size=int(next_done.sum()))  # ignored by the reset step
        was_done = next_done
        next_obs, reward, terminations, truncations, infos = envs.step(action)
        next_done = np.logical_or(terminations, truncations)
        assert not terminations.any()
        for i in range(n):
            if was_done[i]:
                assert reward[i] == 0 and infos["commanded"][i] == -1 and not next_done[i]
                assert envs.envs[i].unwrapped.sim.time[0] == 0.0
                actions_of[i].append([])
            else:
                actions_of[i][-1].append(int(action[i]))
        if "episode" in infos:
            for i in np.flatnonzero(infos["_episode"]):
                episodes.append((step, i, float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i])))
        if "operations" in infos:
            np.testing.assert_array_equal(infos["_operations"], next_done)
            for i in np.flatnonzero(infos["_operations"]):
                operations.append((i, {k: infos["operations"][k][i].item() for k in OPS_KEYS}))
    assert [(s, i, l) for s, i, _, l in episodes] == [(H - 1, i, H) for i in range(n)] + [
        (2 * H, i, H) for i in range(n)
    ]
    # replay each sub-env's actions through a bare env with the same seeds: same returns and operations
    for i in range(n):
        env = MergeStreamEnv(**KW)
        env.reset(seed=20 + i)
        for e in range(2):
            ret = 0.0
            for a in actions_of[i][e]:
                _, r, *_ = env.step(a)
                ret += r
            assert env.sim.done[0] and len(actions_of[i][e]) == H
            want = {
                k: v
                for k, v in stream_metrics(stream_records(env.sim, 0), env.sector, env.stream).items()
                if k in OPS_KEYS
            }
            assert [o for j, o in operations if j == i][e] == pytest.approx(want)
            assert [r for _, j, r, _ in episodes if j == i][e] == pytest.approx(ret, abs=1e-9)
            env.reset()
    assert sum(o["aircraft"] for _, o in operations) > 6 * 10
    envs.close()


# -- Stable-Baselines3 and sb3-contrib ---------------------------------------------------------


@pytest.fixture
def one_torch_thread():
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)  # the capacity sweeps share the cores
    yield
    torch.set_num_threads(before)


def test_sb3_env_checker_has_nothing_to_say():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(MergeStreamEnv(horizon=200.0), warn=True)
        check_env(MergeStreamEnv(horizon=200.0, observation="compliance", slots=3), warn=True)
    assert [str(w.message) for w in caught] == []


def test_sb3_make_vec_env_monitor_and_dummy_vec_env_at_the_horizon():
    """SB3 reads the end of a stream as a time-limit truncation: ``TimeLimit.truncated`` and
    ``terminal_observation`` in the infos, Monitor's episode length = horizon; the returned obs is
    the next stream's first."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.monitor import Monitor

    venv = make_vec_env(ID, n_envs=2, seed=0, env_kwargs=dict(horizon=200.0))
    ref = [_reference_episodes(i, 2, policy=_FCFS.act_one, env_kwargs=dict(horizon=200.0)) for i in range(2)]
    assert all(isinstance(e, Monitor) for e in venv.envs)
    obs = venv.reset()
    np.testing.assert_array_equal(obs, [ref[0][0]["reset_obs"], ref[1][0]["reset_obs"]])
    for k in range(1, 201):
        obs, rew, done, infos = venv.step(_FCFS.act(obs))
        assert done.all() == (k == 200) and done.any() == (k == 200)
    for i, info in enumerate(infos):
        assert info["TimeLimit.truncated"] is True
        np.testing.assert_array_equal(info["terminal_observation"], ref[i][0]["last_obs"])
        np.testing.assert_array_equal(obs[i], ref[i][1]["reset_obs"])
        assert info["episode"]["l"] == 200 and info["episode"]["r"] == pytest.approx(ref[i][0]["return"], abs=1e-6)
        assert info["operations"] == ref[i][0]["ops"]
        assert venv.envs[i].get_episode_lengths() == [200]
    # masks through the VecEnv as sb3-contrib reads them
    masks = np.stack(venv.env_method("action_masks"))
    assert masks.shape == (2, 21) and venv.has_attr("action_masks")
    np.testing.assert_array_equal(masks, [e.unwrapped.action_masks() for e in venv.envs])
    venv.close()


def test_sb3_set_options_flies_an_explicit_stream_in_every_sub_env():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_util import make_vec_env

    sc = uam.sample_stream(np.random.default_rng(0), StreamParams(horizon=200.0))
    venv = make_vec_env(ID, n_envs=2, seed=3, env_kwargs=dict(horizon=200.0))
    venv.set_options({"scenario": sc})
    obs = venv.reset()
    np.testing.assert_array_equal(obs[0], obs[1])
    assert all(e.unwrapped.sim.scenarios[0] == sc for e in venv.envs)
    bare = MergeStreamEnv(horizon=200.0)
    want, _ = bare.reset(options={"scenario": sc})
    np.testing.assert_array_equal(obs[0], want)
    venv.close()


class _CountCommands(gymnasium.Wrapper):
    """Counts the steps, commands and commands the env refused (info['valid_action'] False)."""

    counts = {"steps": 0, "commands": 0, "invalid": 0}

    def step(self, action):
        out = super().step(action)
        c = _CountCommands.counts
        c["steps"] += 1
        c["commands"] += int(action) > 0
        c["invalid"] += not out[4]["valid_action"]
        return out


def test_maskable_ppo_never_commands_a_masked_action(one_torch_thread):
    """sb3-contrib finds the env's ``action_masks`` through the wrappers (``get_action_masks``:
    ``env_method`` on a VecEnv) or an ``ActionMasker``; the policy then commands only valid
    actions, and each sub-env's Monitor logs one 200 s episode."""
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO
    from sb3_contrib.common.maskable.utils import get_action_masks, is_masking_supported
    from sb3_contrib.common.wrappers import ActionMasker
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env(ID, n_envs=2, seed=0, env_kwargs=dict(horizon=200.0), wrapper_class=_CountCommands)
    assert is_masking_supported(venv)
    venv.reset()
    np.testing.assert_array_equal(get_action_masks(venv), [e.unwrapped.action_masks() for e in venv.envs])
    _CountCommands.counts.update(steps=0, commands=0, invalid=0)
    model = MaskablePPO("MlpPolicy", venv, n_steps=128, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(512)
    c = dict(_CountCommands.counts)
    assert model.num_timesteps == c["steps"] == 512
    assert c["commands"] > 100 and c["invalid"] == 0
    assert [ep["l"] for ep in model.ep_info_buffer] == [200, 200]
    # a single env with an ActionMasker (the wrapper sb3-contrib documents)
    env = ActionMasker(_CountCommands(gymnasium.make(ID, horizon=200.0)), lambda e: e.unwrapped.action_masks())
    _CountCommands.counts.update(steps=0, commands=0, invalid=0)
    MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=1, seed=1, device="cpu").learn(128)
    c = dict(_CountCommands.counts)
    assert c["steps"] == 128 and c["commands"] > 30 and c["invalid"] == 0


def test_ppo_learns_through_monitor_and_commands_freely(one_torch_thread):
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO

    env = _CountCommands(gymnasium.make(ID, horizon=200.0))
    _CountCommands.counts.update(steps=0, commands=0, invalid=0)
    model = PPO("MlpPolicy", env, n_steps=256, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(256)
    c = dict(_CountCommands.counts)
    assert model.num_timesteps == c["steps"] == 256
    assert c["invalid"] > 0  # an unmasked policy commands free slots too (the count above can fail)
    assert [ep["l"] for ep in model.ep_info_buffer] == [200]
    assert model.predict(env.reset(seed=0)[0], deterministic=True)[0] in range(21)


# -- PettingZoo stream mode --------------------------------------------------------------------


def _stream_parallel(**kw):
    return uam.MergeParallelEnv(stream=True, **{**KW, **kw})


def _policy(obs: np.ndarray) -> int:
    """Deterministic from the observation: speed up when slower than mid-range, else slow down
    when an intruder is close, else hold (all three actions occur)."""
    if obs[1] < 0:
        return 2
    return 0 if obs[4] > 0 and obs[5] < 0.3 else 1


def test_aec_agent_iter_over_a_full_stream_matches_the_parallel_env():
    """PettingZoo's AEC idiom (``for agent in env.agent_iter(): ... env.last() ...``) through
    ``parallel_to_aec`` over a whole short stream: it ends with no agents, each agent's last
    ``last()`` is terminated (it exited) or truncated (the horizon), and the summed rewards and
    last flags are the parallel env's, flown with the same policy."""
    from pettingzoo.utils.conversions import parallel_to_aec

    env = parallel_to_aec(_stream_parallel())
    env.reset(seed=3)
    total, last, turns = {}, {}, 0
    for agent in env.agent_iter():
        obs, rew, term, trunc, info = env.last()
        assert agent not in last or not any(last[agent])  # never asked again after its end
        total[agent] = total.get(agent, 0.0) + rew
        last[agent] = (term, trunc)
        env.step(None if term or trunc else _policy(obs))
        turns += 1
    assert env.agents == [] and turns > len(total)
    assert all(term != trunc for term, trunc in last.values())
    par = _stream_parallel()
    obs, _ = par.reset(seed=3)
    ptotal, plast = dict.fromkeys(par.agents, 0.0), {}
    while par.agents:
        obs_before = obs
        acting = list(par.agents)
        obs, rew, term, trunc, infos = par.step({a: _policy(obs_before[a]) for a in acting})
        assert set(rew) >= set(acting)
        for a in rew:
            assert a not in plast or not any(plast[a])  # nobody is reported after its end
            ptotal[a] = ptotal.get(a, 0.0) + rew[a]
            plast[a] = (term[a], trunc[a])
    assert set(ptotal) == set(total) and len(total) > 15
    assert plast == last
    assert all(total[a] == pytest.approx(ptotal[a], abs=1e-9) for a in total)
    n_term = sum(t for t, _ in last.values())
    n_trunc = sum(t for _, t in last.values())
    rec = par.records()
    assert n_term == int(np.isfinite(rec["exited"]).sum()) > 0
    flying = np.isfinite(rec["entered"]) & ~np.isfinite(rec["exited"])
    assert n_trunc == int((flying & (rec["entered"] < rec["time"])).sum()) > 0  # admitted on the last step: never acted


def test_supersuit_cannot_vectorize_stream_agents_directly():
    """SuperSuit's vector env wants every possible agent at every step; stream agents join and
    leave, so it refuses them (the pool below is the bridge)."""
    ss = pytest.importorskip("supersuit")
    vec = ss.pettingzoo_env_to_vec_env_v1(_stream_parallel())
    assert vec.num_envs == 3 * 40  # routes x ceil(horizon / min_inter_arrival): the possible agents
    with pytest.raises(AssertionError, match="agent death"):
        vec.reset(seed=0)


def test_aircraft_pool_flies_stream_sectors_across_the_horizon():
    """The project's bridge to SuperSuit (agents that join and leave -> fixed slots), with stream
    sectors: at a sector's horizon the slots of its aircraft are freed and report truncated (not
    terminated: SB3 bootstraps them), the sector starts its next stream, and SuperSuit's vector
    env flies the pool through it."""
    ss = pytest.importorskip("supersuit")
    from uam_baselines.learn.ppo_decentralized import AircraftPool

    kw = dict(stream=True, demand=900.0, horizon=60.0, slots=5)
    pool = AircraftPool(n_slots=12, n_sectors=2, **kw)
    pool.reset(seed=0)
    seen_trunc = 0
    for _ in range(130):
        before = {j: occ for j, occ in enumerate(pool.occupant) if occ is not None}
        clocks = [float(sector.sim.time[0]) for sector in pool.sectors]
        _, rewards, terms, truncs, _ = pool.step(dict.fromkeys(pool.agents, 1))
        ended = {s for s, sector in enumerate(pool.sectors) if float(sector.sim.time[0]) < clocks[s]}  # reset
        assert pool.agents == pool.possible_agents
        for j, (s, _name) in before.items():
            name = pool.possible_agents[j]
            if truncs[name]:
                seen_trunc += 1
                assert not terms[name] and s in ended  # only the aircraft of a sector that ended
        for occ in pool.occupant:  # every occupant is an agent of its sector's current stream
            assert occ is None or occ[1] in pool.sectors[occ[0]].agents
    assert pool.stats["sector_episodes"] >= 4 and seen_trunc > 0
    vec = ss.pettingzoo_env_to_vec_env_v1(AircraftPool(n_slots=12, n_sectors=2, **kw))
    vec.reset(seed=0)
    for _ in range(130):
        obs, *_ = vec.step(np.ones(vec.num_envs, dtype=np.int64))
    assert obs.shape == (12, 24)


# -- copies and explicit streams through wrappers -----------------------------------------------


def _wrapped(flatten: bool = True, **kw):
    env = gymnasium.make(ID, max_episode_steps=10 * H, **{**KW, **kw})
    return RecordEpisodeStatistics(FlattenObservation(env) if flatten else env)


def test_wrapped_env_pickles_and_deep_copies_mid_episode():
    """Mid-episode copies of RecordEpisodeStatistics(TimeLimit(OrderEnforcing(PassiveEnvChecker(env))))
    fly on identically, carry the wrapper's counters and the env's generator (the next stream).
    Gymnasium's FlattenObservation holds a lambda: it deep-copies but does not pickle."""
    env = _wrapped(flatten=False, observation="compliance")
    obs, _ = env.reset(seed=6)
    for _ in range(H // 2):
        obs, *_ = env.step(_FCFS.act_one(obs[:30]))
    twins = [copy.deepcopy(env), pickle.loads(pickle.dumps(env))]
    twins.append(copy.deepcopy(FlattenObservation(pickle.loads(pickle.dumps(env)))))
    assert all(t.unwrapped.sim is not env.unwrapped.sim for t in twins)
    assert twins[1].unwrapped.sim is twins[1].unwrapped.step_fn.sim
    end = False
    while not end:
        a = _FCFS.act_one(obs[:30])
        out = env.step(a)
        for t in twins:
            got = t.step(a)
            np.testing.assert_array_equal(got[0], out[0])
            assert got[1:4] == out[1:4] and got[4].keys() == out[4].keys()
        obs, end = out[0], out[2] or out[3]
    assert out[3] and out[4]["episode"]["l"] == H and "operations" in out[4]
    next_obs, _ = env.reset()
    for t in twins:  # the copies carried the wrapper's counters and the env's generator
        assert list(t.get_wrapper_attr("length_queue")) == [H]
        assert list(t.get_wrapper_attr("return_queue")) == pytest.approx(list(env.return_queue), abs=1e-12)
        np.testing.assert_array_equal(t.reset()[0], next_obs)  # the next stream too


def test_vector_env_with_statistics_deep_copies_across_an_autoreset():
    envs = VectorRecordEpisodeStatistics(gymnasium.make_vec(ID, num_envs=2, vectorization_mode="sync", **KW))
    obs, _ = envs.reset(seed=8)
    for _ in range(H - 10):
        obs, *_ = envs.step(_FCFS.act(obs))
    twin = copy.deepcopy(envs)
    for _ in range(30):
        a = _FCFS.act(obs)
        want, got = envs.step(a), twin.step(a)
        for x, y in zip(want[:4], got[:4]):
            np.testing.assert_array_equal(x, y)
        if "episode" in want[4]:
            np.testing.assert_array_equal(want[4]["episode"]["r"], got[4]["episode"]["r"])
            np.testing.assert_array_equal(want[4]["episode"]["l"], [H, H])
        obs = want[0]
    assert len(twin.length_queue) == 2


def test_an_explicit_stream_through_wrapped_and_vector_envs():
    sc = uam.sample_stream(np.random.default_rng(0), StreamParams(horizon=200.0))
    bare = MergeStreamEnv(horizon=200.0)
    want_obs, _ = bare.reset(options={"scenario": sc})
    obs, rewards, end = want_obs, [], False
    while not end:
        obs, r, _, end, info = bare.step(_FCFS.act_one(obs))
        rewards.append(r)
    want_ops = info["operations"]
    assert len(rewards) == 200 and want_ops["aircraft"] > 20
    for seed in (None, 5, 9):  # the scenario wins over the seed
        env = _wrapped(horizon=200.0)
        obs, _ = env.reset(seed=seed, options={"scenario": sc})
        np.testing.assert_array_equal(obs, want_obs)
        assert env.unwrapped.sim.scenarios[0] == sc
        got, end = [], False
        while not end:
            obs, r, term, end, info = env.step(_FCFS.act_one(obs))
            got.append(r)
        assert got == rewards and info["operations"] == want_ops and info["episode"]["l"] == 200
    # every sub-env of a vector env, through options (Gymnasium passes them on to each)
    for mode in ("sync", "vector_entry_point"):
        vec = gymnasium.make_vec(ID, num_envs=2, vectorization_mode=mode, horizon=200.0)
        obs, _ = vec.reset(seed=1, options={"scenario": sc})
        np.testing.assert_array_equal(obs, [want_obs, want_obs])
        for _ in range(199):
            obs, r, _, trunc, _ = vec.step(_FCFS.act(obs))
        _, r, _, trunc, info = vec.step(_FCFS.act(obs))
        assert trunc.all()
        np.testing.assert_array_equal(info["operations"]["aircraft"], [want_ops["aircraft"]] * 2)
        np.testing.assert_allclose(info["operations"]["mean_delay"], want_ops["mean_delay"])
        vec.close()
    assert isinstance(gymnasium.make_vec(ID, num_envs=2).unwrapped, MergeStreamVectorEnv)


# -- rendering through make --------------------------------------------------------------------


def test_rgb_array_through_make_and_wrappers():
    pytest.importorskip("PIL")
    from gymnasium.utils.env_checker import check_env

    env = RecordEpisodeStatistics(gymnasium.make(ID, render_mode="rgb_array", **KW))
    assert env.render_mode == "rgb_array" and env.metadata["render_fps"] == 10
    env.reset(seed=0)
    f0 = env.render()
    assert f0.dtype == np.uint8 and f0.shape == (640, 640, 3) and f0.std() > 0
    for _ in range(30):
        env.step(0)
    f1 = env.render()
    assert f1.shape == f0.shape and (f1 != f0).any()  # the aircraft moved
    np.testing.assert_array_equal(copy.deepcopy(env).render(), f1)
    env.close()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        warnings.filterwarnings("ignore", ".*Not able to test alternative render modes")  # no spec on a bare env
        check_env(MergeStreamEnv(render_mode="rgb_array", horizon=60.0))  # with its render check
    plain = gymnasium.make(ID, **KW)
    plain.reset(seed=0)
    with pytest.warns(UserWarning, match="without a render_mode"):
        assert plain.render() is None
