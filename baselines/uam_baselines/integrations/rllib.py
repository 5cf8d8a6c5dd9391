"""Ray RLlib (new API stack) adapters for the merging-point envs.

Install beside the project (optional extra ``rllib``; torch first, see the README)::

    pip install torch==2.13.0
    pip install "uam-merge[rllib]"

``ray[rllib]==2.61.*`` pins ``gymnasium==1.2.2``, so this extra downgrades
gymnasium; ``uam`` itself runs on any gymnasium >= 1.0.

What is here:

- :class:`MergeMultiAgentEnv`: RLlib ``MultiAgentEnv`` over
  :class:`uam.MergeParallelEnv`. Its ``observation_spaces``/``action_spaces``
  dicts cover every aircraft of ``possible_agents``, so aircraft that join the
  sector mid-episode have spaces. (RLlib's stock ``ParallelPettingZooEnv`` takes
  its spaces from the agents present at reset and fails with
  ``KeyError: 'aircraft_2'`` when a later aircraft arrives.) ``agents`` follows
  the aircraft in the sector; ``"__all__"`` is set once the sector is empty.
- :func:`register_envs`: registers two names with ``ray.tune.register_env`` so
  that remote env runners can build the envs (the creators import ``uam``, so
  the gymnasium id exists in every worker process):
  ``"uam/Merge-v0"`` (the paper's single-agent env, ``gymnasium.make`` with the
  ``env_config`` as keywords) and ``"uam/MergeMultiAgent-v0"``
  (:class:`MergeMultiAgentEnv`, ``env_config`` = ``MergeParallelEnv`` keywords).
- :func:`shared_policy_mapping`: maps every aircraft to the one ``"shared"``
  policy (parameter sharing, as in the decentralized baseline).

Single-agent PPO on the paper's env, two gymnasium-vectorized envs per runner::

    from ray.rllib.algorithms.ppo import PPOConfig
    from uam_baselines.integrations.rllib import register_envs

    register_envs()
    config = (
        PPOConfig()
        .environment("uam/Merge-v0", env_config={"n_aircraft": 10})
        .env_runners(num_env_runners=1, num_envs_per_env_runner=2)
    )
    algo = config.build_algo()
    algo.train()

Shared-policy PPO over the per-aircraft view::

    from uam_baselines.integrations.rllib import SHARED_POLICY, shared_policy_mapping

    config = (
        PPOConfig()
        .environment("uam/MergeMultiAgent-v0", env_config={"n_aircraft": 10})
        .multi_agent(policies={SHARED_POLICY}, policy_mapping_fn=shared_policy_mapping)
    )

Without :func:`register_envs`, the bare id ``"uam/Merge-v0"`` works only in the
driver's own env runner (``num_env_runners=0``): remote runners fail with
``NamespaceNotFound: Namespace uam not found``, since they never imported ``uam``.
Gymnasium's module prefix ``"uam:uam/Merge-v0"`` makes them import it, and passing
the class, ``.environment(MergeMultiAgentEnv, env_config=...)``, needs no
registration either.
"""

from __future__ import annotations

from typing import Any

import gymnasium
from ray.rllib.env.multi_agent_env import MultiAgentEnv

import uam  # noqa: F401  (registers the gymnasium ids)
from uam.parallel import MergeParallelEnv  # importing uam registers the gymnasium id "uam/Merge-v0"

__all__ = [
    "MERGE_ENV",
    "MERGE_MULTI_AGENT_ENV",
    "SHARED_POLICY",
    "MergeMultiAgentEnv",
    "merge_env_creator",
    "register_envs",
    "shared_policy_mapping",
]

MERGE_ENV = "uam/Merge-v0"
MERGE_MULTI_AGENT_ENV = "uam/MergeMultiAgent-v0"
SHARED_POLICY = "shared"


class MergeMultiAgentEnv(MultiAgentEnv):
    """RLlib ``MultiAgentEnv`` over :class:`uam.MergeParallelEnv` (one agent per aircraft).

    ``config`` holds ``MergeParallelEnv`` keywords (RLlib passes its ``env_config``);
    or pass a ready ``env``.
    """

    def __init__(self, config: dict[str, Any] | None = None, env: MergeParallelEnv | None = None):
        super().__init__()
        self.par_env = env if env is not None else MergeParallelEnv(**dict(config or {}))
        self.possible_agents = list(self.par_env.possible_agents)
        self.agents = []
        self.observation_spaces = {a: self.par_env.observation_space(a) for a in self.possible_agents}
        self.action_spaces = {a: self.par_env.action_space(a) for a in self.possible_agents}
        # old-API-stack attributes
        self.observation_space = gymnasium.spaces.Dict(self.observation_spaces)
        self.action_space = gymnasium.spaces.Dict(self.action_spaces)
        self.render_mode = self.par_env.render_mode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, infos = self.par_env.reset(seed=seed, options=options)
        self.agents = list(self.par_env.agents)
        return obs, infos

    def step(self, action_dict: dict[str, Any]):
        obs, rewards, terminateds, truncateds, infos = self.par_env.step(action_dict)
        self.agents = list(self.par_env.agents)
        over = not self.agents
        truncateds["__all__"] = over and any(truncateds.values())
        terminateds["__all__"] = over and not truncateds["__all__"]
        return obs, rewards, terminateds, truncateds, infos

    def state(self):
        """The paper's global observation (Eq. 20)."""
        return self.par_env.state()

    def render(self):
        return self.par_env.render()

    def close(self):
        self.par_env.close()


def merge_env_creator(config: dict[str, Any] | None = None) -> gymnasium.Env:
    """``gymnasium.make("uam/Merge-v0", **config)``, importing ``uam`` first (for env runners)."""

    return gymnasium.make(MERGE_ENV, **dict(config or {}))


def register_envs() -> tuple[str, str]:
    """Register ``"uam/Merge-v0"`` and ``"uam/MergeMultiAgent-v0"`` with Ray Tune; returns both names.

    Call it in the driver before building the algorithm (before or after ``ray.init``).
    """
    from ray.tune.registry import register_env

    register_env(MERGE_ENV, merge_env_creator)
    register_env(MERGE_MULTI_AGENT_ENV, MergeMultiAgentEnv)
    return MERGE_ENV, MERGE_MULTI_AGENT_ENV


def shared_policy_mapping(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    """Every aircraft flies the one ``"shared"`` policy."""
    return SHARED_POLICY
