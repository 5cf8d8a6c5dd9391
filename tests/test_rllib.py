"""RLlib trains on both views: single-agent PPO on uam/Merge-v0 (vectorized envs in a remote env runner)
and shared-policy PPO on the per-aircraft view, where aircraft join mid-episode.

Needs the ``rllib`` extra (``ray[rllib]`` pins gymnasium 1.2.2, so ``.ci/run`` runs this file in a venv
of its own); skipped where RLlib or torch does not import.
"""

import math

import numpy as np
import pytest

pytest.importorskip("torch")
pytest.importorskip("ray.rllib")
ppo = pytest.importorskip("ray.rllib.algorithms.ppo")

import ray  # noqa: E402
from ray.rllib.core import DEFAULT_MODULE_ID  # noqa: E402
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig  # noqa: E402
from ray.rllib.utils.metrics import (  # noqa: E402
    ENV_RUNNER_RESULTS,
    EPISODE_RETURN_MEAN,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES_LIFETIME,
)
from ray.rllib.utils.pre_checks.env import check_multiagent_environments  # noqa: E402

from uam_baselines.integrations.rllib import (  # noqa: E402
    MERGE_ENV,
    MERGE_MULTI_AGENT_ENV,
    SHARED_POLICY,
    MergeMultiAgentEnv,
    register_envs,
    shared_policy_mapping,
)

ITERATIONS = 2
BATCH = 128  # env steps per iteration


@pytest.fixture(scope="module")
def ray_session():
    ray.init(num_cpus=2, include_dashboard=False)
    register_envs()
    yield
    ray.shutdown()


def small(config):
    return (
        config.training(train_batch_size_per_learner=BATCH, minibatch_size=64, num_epochs=1, lr=3e-4)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=[32]))
        .learners(num_learners=0)
        .debugging(seed=0)
        .fault_tolerance(restart_failed_env_runners=False)  # an env error fails the test at once
        .reporting(min_sample_timesteps_per_iteration=0)
    )


def train(config, module_id, remote_envs=None):
    """Two PPO iterations; each sampled env steps and updated ``module_id`` with finite losses.

    ``remote_envs``: the sub-env count each remote env runner must have.
    """
    algo = config.build_algo()
    try:
        results = [algo.train() for _ in range(ITERATIONS)]
        if remote_envs is not None:
            counts = algo.env_runner_group.foreach_env_runner(lambda r: r.num_envs, local_env_runner=False)
            assert counts == [remote_envs] * config.num_env_runners, counts
    finally:
        algo.stop()
    assert [r["training_iteration"] for r in results] == list(range(1, ITERATIONS + 1))
    for r in results:
        assert r[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED] > 0
        learner = r[LEARNER_RESULTS][module_id]
        for key in ("total_loss", "policy_loss", "vf_loss"):
            assert math.isfinite(float(learner[key])), (key, learner)
    last = results[-1]
    assert last[NUM_ENV_STEPS_SAMPLED_LIFETIME] >= ITERATIONS * BATCH
    assert last[ENV_RUNNER_RESULTS][NUM_EPISODES_LIFETIME] >= 1  # episodes end, so returns are reported
    assert math.isfinite(float(last[ENV_RUNNER_RESULTS][EPISODE_RETURN_MEAN]))
    return results


def test_adapter_knows_every_aircraft_and_ends_with_all():
    env = MergeMultiAgentEnv({"n_aircraft": 5})
    assert set(env.observation_spaces) == set(env.possible_agents) == {f"aircraft_{i}" for i in range(5)}
    check_multiagent_environments(env)
    rng = np.random.default_rng(0)
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        seen, done = set(obs), False
        while not done:
            assert set(obs) >= set(env.agents)
            for a, o in obs.items():
                assert env.get_observation_space(a).contains(o)
            obs, rew, term, trunc, _ = env.step({a: int(rng.integers(3)) for a in env.agents})
            assert set(rew) == set(obs) and set(term) == set(obs) | {"__all__"}
            seen |= set(obs)
            done = term["__all__"] or trunc["__all__"]
        assert env.agents == [] and all(term.values())
        assert len(seen) > 1  # aircraft arrived after the first one


def test_single_agent_ppo_with_vector_envs(ray_session):
    config = small(
        ppo.PPOConfig()
        .environment(MERGE_ENV, env_config={"n_aircraft": 4})
        .env_runners(num_env_runners=1, num_envs_per_env_runner=2, num_cpus_per_env_runner=1)
    )
    train(config, DEFAULT_MODULE_ID, remote_envs=2)


def test_shared_policy_ppo_on_parallel_env(ray_session):
    config = small(
        ppo.PPOConfig()
        .environment(MERGE_MULTI_AGENT_ENV, env_config={"n_aircraft": 4})
        .env_runners(num_env_runners=0)
        .multi_agent(policies={SHARED_POLICY}, policy_mapping_fn=shared_policy_mapping)
    )
    results = train(config, SHARED_POLICY)
    assert SHARED_POLICY in results[-1][LEARNER_RESULTS]
