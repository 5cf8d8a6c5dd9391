"""Vectorized clients of uam/Merge-v0: Gymnasium's make_vec (sync and async), a CleanRL-style loop, SB3.

Gymnasium batches an info key into an array of the type it has the first time it is seen, so an
info whose type changes from step to step (``commanded`` was ``None`` after action 0 and an int
otherwise) crashes the vector env. These tests fly random actions with autoreset long enough for
every env to finish several episodes, and check the batched infos keep one layout.
"""

import gymnasium
import numpy as np
import pytest
from gymnasium.wrappers import RecordEpisodeStatistics
from gymnasium.wrappers.vector import RecordEpisodeStatistics as VectorRecordEpisodeStatistics

import uam  # noqa: F401  (registers uam/Merge-v0)

N_ENVS = 4
STEPS = 2000
N = 10  # aircraft of the default env
STEP_KEYS = {"active", "reward_components", "commanded", "valid_action"}
TERMINAL_KEYS = {"success", "collision", "crossing_times", "n_commands", "n_actions", "n_invalid", "n_inactive"}


def _layout(info: dict, prefix: str = "") -> dict[str, tuple]:
    """Key -> (dtype, shape) of a batched info, nested dicts flattened."""
    out = {}
    for k, v in info.items():
        if isinstance(v, dict):
            out.update(_layout(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = (np.asarray(v).dtype, np.asarray(v).shape)
    return out


def _fly(envs, steps: int = STEPS, seed: int = 0) -> dict:
    """Random actions with autoreset; checks every batched info; returns counts."""
    rng = np.random.default_rng(seed)
    _, info = envs.reset(seed=seed)
    assert STEP_KEYS <= set(info)  # reset already has every per-step key
    layout = _layout(info)
    ended = successes = 0
    returns = []
    for _ in range(steps):
        actions = rng.integers(0, 2 * N + 1, size=envs.num_envs)
        actions[rng.random(envs.num_envs) < 0.5] = 0  # plenty of no-op steps (commanded = -1)
        _, reward, term, trunc, info = envs.step(actions)
        assert STEP_KEYS <= set(info)
        assert info["commanded"].dtype == np.int64 and info["valid_action"].dtype == np.bool_
        assert info["active"].shape == (envs.num_envs, N) and info["active"].dtype == np.bool_
        assert ((info["commanded"] >= -1) & (info["commanded"] < N)).all()
        for k in ("episode", "separation", "speed", "action"):
            assert info["reward_components"][k].dtype == np.float64
        for key, spec in _layout(info).items():  # a key keeps its dtype and shape once it appeared
            assert layout.setdefault(key, spec) == spec, (key, layout[key], spec)
        if term.any():
            assert TERMINAL_KEYS <= set(info)
            assert (info["_success"] == term).all()
            assert info["success"].dtype == np.bool_ and info["n_actions"].dtype == np.int64
            assert info["crossing_times"].dtype == np.float64 and info["n_commands"].dtype == np.int64
            ended += int(term.sum())
            successes += int(info["success"][term].sum())
            if "episode" in info:
                returns += info["episode"]["r"][info["_episode"]].tolist()
        assert not trunc.any()
    assert ended >= 2 * envs.num_envs  # every env finished episodes and was reset
    return {"ended": ended, "successes": successes, "returns": returns}


@pytest.mark.parametrize("mode", ["sync", "async"])
@pytest.mark.parametrize("stats", [False, True], ids=["plain", "episode_stats"])
def test_make_vec_random_steps_with_autoreset(mode, stats):
    envs = gymnasium.make_vec("uam/Merge-v0", num_envs=N_ENVS, vectorization_mode=mode)
    if stats:
        envs = VectorRecordEpisodeStatistics(envs)
    try:
        out = _fly(envs)
    except BaseException:
        envs.close(terminate=True)  # an async env with a failed step would wait for it forever on close()
        raise
    envs.close()
    if stats:
        assert len(out["returns"]) == out["ended"] and all(np.isfinite(out["returns"]))


def test_first_step_noop_then_command_batches():
    """The issue's exact case: action 0 in every env first, commands after."""
    envs = gymnasium.make_vec("uam/Merge-v0", num_envs=N_ENVS, vectorization_mode="sync")
    envs.reset(seed=1)
    _, _, _, _, info = envs.step(np.zeros(N_ENVS, dtype=np.int64))
    np.testing.assert_array_equal(info["commanded"], -1)
    _, _, _, _, info = envs.step(np.array([1, 2, 0, 3]))
    np.testing.assert_array_equal(info["commanded"], [0, 0, -1, 1])
    envs.close()


def test_cleanrl_style_sync_vector_env_reads_episode_stats():
    envs = gymnasium.vector.SyncVectorEnv(
        [lambda: RecordEpisodeStatistics(gymnasium.make("uam/Merge-v0")) for _ in range(N_ENVS)]
    )
    obs, _ = envs.reset(seed=7)
    rng = np.random.default_rng(7)
    running = np.zeros(N_ENVS)
    lengths = np.zeros(N_ENVS, dtype=int)
    episodes = []
    for _ in range(600):
        obs, reward, term, trunc, infos = envs.step(rng.integers(0, 2 * N + 1, size=N_ENVS))
        running += reward
        lengths += 1
        if "episode" in infos:  # CleanRL: for i in np.flatnonzero(infos["_episode"]) ...
            for i in np.flatnonzero(infos["_episode"]):
                r, n = float(infos["episode"]["r"][i]), int(infos["episode"]["l"][i])
                assert r == pytest.approx(running[i], abs=1e-4) and n == lengths[i]
                episodes.append((r, n))
        done = term | trunc
        running[done] = 0.0
        lengths[done] = -1  # the next step is the autoreset step, not counted by the wrapper
    envs.close()
    assert len(episodes) >= N_ENVS


def test_sb3_make_vec_env_steps():
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("uam/Merge-v0", n_envs=2, seed=0)
    obs = venv.reset()
    assert obs.shape == (2, 3 * N)
    rng = np.random.default_rng(0)
    episodes = 0
    for _ in range(400):
        obs, rew, done, infos = venv.step(rng.integers(0, 2 * N + 1, size=2))
        for d, info in zip(done, infos):
            assert STEP_KEYS <= set(info) and type(info["commanded"]) is int
            if d:
                episodes += 1
                assert "episode" in info and "terminal_observation" in info  # Monitor and VecEnv
                assert TERMINAL_KEYS <= set(info)
    venv.close()
    assert episodes >= 2
