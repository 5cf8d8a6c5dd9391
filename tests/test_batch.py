"""The batched core: B episodes at once give bit for bit what B single envs give."""

import gymnasium
import numpy as np
import pytest

import uam
from uam import _kernels
from uam.core import BatchSim, global_observation, team_reward_terms
from uam.vector import MergeVectorEnv


def assert_same(a, b, path="info"):
    """Recursive exact equality of (batched) infos: keys, dtypes and values (NaN == NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), (path, sorted(a), sorted(b))
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (path, a.dtype, b.dtype, a.shape, b.shape)
    if a.dtype == object:
        for x, y in zip(a.ravel(), b.ravel()):
            assert_same(x, y, path) if x is not None or y is not None else None
    else:
        np.testing.assert_array_equal(a, b, err_msg=path)


def _random_actions(rng, masks, p_cmd=0.4):
    """Random commands (valid and invalid ones), no-op with probability 1 - p_cmd."""
    b, k = masks.shape
    a = rng.integers(0, k, size=b)
    return np.where(rng.random(b) < p_cmd, a, 0)


def _scenarios():
    base = uam.sample_scenarios(5, 3)
    return [
        base[0],
        base[1].with_blocked(2),
        base[2].with_entry_speed(4, 80.0),
        uam.Scenario.placed(routes=(165.0, 195.0, 0.0), distances=(900.0, 400.0, 300.0), speeds=(50.0, 90.0, 30.0)),
    ]


@pytest.mark.parametrize("mode", ["NextStep", "SameStep"])
def test_vector_env_equals_sync_vector_of_single_envs(mode):
    """make_vec's batched env against Gymnasium's SyncVectorEnv of single envs: every
    observation, reward, termination and info, across many autoresets."""
    b = 6
    fast = gymnasium.make_vec("uam/Merge-v0", num_envs=b, vectorization_mode="vector_entry_point", sampler="per-env")
    if mode == "SameStep":
        fast = MergeVectorEnv(num_envs=b, autoreset_mode=mode, sampler="per-env")
    assert isinstance(fast, MergeVectorEnv)
    ref = gymnasium.vector.SyncVectorEnv(
        [lambda: gymnasium.make("uam/Merge-v0").unwrapped for _ in range(b)], autoreset_mode=mode
    )
    o1, i1 = fast.reset(seed=11)
    o2, i2 = ref.reset(seed=11)
    np.testing.assert_array_equal(o1, o2)
    assert_same(i1, i2)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(1500):
        masks = fast.action_masks()
        np.testing.assert_array_equal(masks, np.stack(ref.call("action_masks")))
        a = _random_actions(rng, masks)
        r1 = fast.step(a)
        r2 = ref.step(a)
        for x, y, name in zip(r1[:4], r2[:4], ("obs", "reward", "terminated", "truncated")):
            assert x.dtype == y.dtype, name
            np.testing.assert_array_equal(x, y, err_msg=name)
        assert_same(r1[4], r2[4])
        ends += int(r1[2].sum())
    assert ends >= 20  # many autoresets were compared


def test_sub_env_i_is_the_single_env_seeded_s_plus_i():
    b, s = 4, 100
    vec = MergeVectorEnv(num_envs=b, sampler="per-env")
    obs, _ = vec.reset(seed=s)
    for i in range(b):
        single = uam.CentralizedMergeEnv()
        o, _ = single.reset(seed=s + i)
        np.testing.assert_array_equal(obs[i], o)
        assert vec.sim.scenarios[i] == single.sim.scenario
    # later episodes do not depend on num_envs: sub-env 0 of a 1-env and a 4-env vector
    one = MergeVectorEnv(num_envs=1, sampler="per-env")
    one.reset(seed=s)
    seen = [[], []]
    for env, k in ((one, 0), (vec, 1)):
        while len(seen[k]) < 4:
            _, _, term, _, _ = env.step(np.zeros(env.num_envs, dtype=np.int64))
            if term[0]:
                env.step(np.zeros(env.num_envs, dtype=np.int64))  # NextStep: the reset happens here
                seen[k].append(env.sim.scenarios[0])
    assert seen[0] == seen[1]


@pytest.mark.parametrize("k", range(4))
def test_explicit_scenarios_blocked_placed_entry_speed(k):
    """Options scenarios (sampled, blocked aircraft, changed entry speed, placed) fly identically."""
    sc = _scenarios()[k]
    n = sc.n_aircraft
    vec = MergeVectorEnv(num_envs=3, n_aircraft=n)
    singles = [uam.CentralizedMergeEnv(n_aircraft=n) for _ in range(3)]
    obs, _ = vec.reset(seed=0, options={"scenario": sc})
    for e in singles:
        e.reset(seed=0, options={"scenario": sc})
    rng = np.random.default_rng(k)
    live = np.ones(3, dtype=bool)
    while live.any():
        a = _random_actions(rng, vec.action_masks(), p_cmd=0.6)
        o, r, term, _, info = vec.step(a)
        for i, e in enumerate(singles):
            if not live[i]:
                continue
            o1, r1, t1, _, info1 = e.step(int(a[i]))
            np.testing.assert_array_equal(o[i], o1)
            assert r[i] == r1 and term[i] == t1
            assert info["commanded"][i] == info1["commanded"]
            if t1:
                live[i] = False
                np.testing.assert_array_equal(info["crossing_times"][i], info1["crossing_times"])
                assert info["n_invalid"][i] == info1["n_invalid"]


@pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba (the fast extra) is not installed")
def test_numba_and_numpy_backends_are_bit_identical():
    """The compiled loops and the numpy code: every state array, observation and reward term."""
    b, n = 48, 10
    sims = [BatchSim(uam.SectorParams(), n, b, backend=k) for k in ("numba", "numpy")]
    rp = uam.RewardParams()
    rng = np.random.default_rng(3)
    gen = np.random.default_rng(4)
    traffic = uam.TrafficParams(inter_arrival_mean=8.0)
    for step in range(1200):
        for sim in sims[:1]:
            done = np.flatnonzero(sim.terminated)
        if done.size:
            scen = [uam.sample_scenario(gen, traffic, uam.SectorParams()) for _ in done]
            if step % 3 == 0 and scen:
                scen[0] = scen[0].with_blocked(int(rng.integers(n)))
            for sim in sims:
                sim.load(done, scen)
        deltas = rng.integers(-1, 2, size=(b, n)) * (rng.random((b, n)) < 0.1)
        rows = rng.random(b) < 0.9
        cmd = rng.random(b) < 0.5
        out = []
        for sim in sims:
            sim.step(deltas, rows=rows)
            out.append((global_observation(sim), team_reward_terms(sim, cmd, rp)))
        np.testing.assert_array_equal(out[0][0], out[1][0])
        np.testing.assert_array_equal(out[0][1], out[1][1])
        for name in BatchSim.ROW_ARRAYS + ("time", "steps", "terminated", "success", "collision", "pair_d"):
            np.testing.assert_array_equal(getattr(sims[0], name), getattr(sims[1], name), err_msg=name)


def test_bad_actions_and_options_name_the_field():
    vec = MergeVectorEnv(num_envs=2)
    with pytest.raises(RuntimeError, match="before reset"):
        vec.step(np.zeros(2, dtype=np.int64))
    vec.reset(seed=0)
    for bad in (np.array([0, 21]), np.array([0.0, 1.0]), np.array([True, False]), [0], "a"):
        with pytest.raises(ValueError, match=r"actions must be an integer array of shape \(2,\)"):
            vec.step(bad)
    with pytest.raises(ValueError, match="num_envs"):
        MergeVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="autoreset_mode"):
        MergeVectorEnv(num_envs=2, autoreset_mode="Later")
    with pytest.raises(ValueError, match="inter_arrival_mean"):
        MergeVectorEnv(num_envs=2, inter_arrival_mean=-1)
    with pytest.raises(ValueError, match="reset_mask"):
        vec.reset(options={"reset_mask": np.zeros(2, dtype=bool)})
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2, 3])


def test_reset_mask_resets_only_those():
    vec = MergeVectorEnv(num_envs=3, sampler="per-env")
    vec.reset(seed=0)
    for _ in range(30):
        vec.step(np.zeros(3, dtype=np.int64))
    t = vec.sim.time.copy()
    _, info = vec.reset(seed=5, options={"reset_mask": np.array([False, True, False])})
    assert vec.sim.time[1] == 0 and vec.sim.time[0] == t[0] and vec.sim.time[2] == t[2]
    assert info["_commanded"].tolist() == [False, True, False]
    single = uam.CentralizedMergeEnv()
    single.reset(seed=6)  # sub-env 1 of seed 5
    assert vec.sim.scenarios[1] == single.sim.scenario


def test_unbatch_info_gives_the_single_env_info():
    from uam.vector import unbatch_info

    vec = MergeVectorEnv(num_envs=2, sampler="per-env")
    single = uam.CentralizedMergeEnv()
    vec.reset(seed=3)
    single.reset(seed=3)
    while True:
        _, _, term, _, info = vec.step(np.zeros(2, dtype=np.int64))
        _, _, t1, _, info1 = single.step(0)
        got = unbatch_info(info, 0)
        assert set(got) == set(info1)
        assert_same(got, info1)
        if t1:
            assert term[0]
            break


def test_sb3_vecenv_over_the_core_matches_dummyvecenv_of_single_envs():
    """SB3's conventions: same-step reset, terminal_observation, seed(s) = single envs s + i."""
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.vec_env import DummyVecEnv

    from uam_baselines.learn.vec import MergeSB3VecEnv

    b = 4
    fast = MergeSB3VecEnv(b)
    ref = DummyVecEnv([lambda: uam.CentralizedMergeEnv() for _ in range(b)])
    fast.seed(9)
    ref.seed(9)
    np.testing.assert_array_equal(fast.reset(), ref.reset())
    rng = np.random.default_rng(1)
    ends = 0
    for _ in range(700):
        masks = np.stack(fast.env_method("action_masks"))
        np.testing.assert_array_equal(masks, np.stack(ref.env_method("action_masks")))
        a = _random_actions(rng, masks)
        o1, r1, d1, i1 = fast.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        for k in np.flatnonzero(d1):
            ends += 1
            np.testing.assert_array_equal(i1[k]["terminal_observation"], i2[k]["terminal_observation"])
            assert i1[k]["success"] == i2[k]["success"] and i1[k]["n_invalid"] == i2[k]["n_invalid"]
    assert ends >= 10


def test_ppo_and_maskable_ppo_learn_on_the_sb3_vecenv():
    pytest.importorskip("sb3_contrib")
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from uam_baselines.learn.vec import MergeSB3VecEnv

    for algo in (PPO, MaskablePPO):
        vec = VecMonitor(MergeSB3VecEnv(8, n_aircraft=2))
        model = algo("MlpPolicy", vec, n_steps=64, batch_size=128, n_epochs=1, seed=0, device="cpu")
        model.learn(2048)
        assert model.num_timesteps == 2048
        # episodes ended and were reported through the VecEnv's dones (VecMonitor's episode records)
        assert len(model.ep_info_buffer) > 0 and all(e["l"] > 0 for e in model.ep_info_buffer)
