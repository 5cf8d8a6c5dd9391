"""The RLlib RLModule of the decentralized rival: the project's own decentralized policy network inside.

:class:`SB3PolicyModule` holds the very network a decentralized policy card describes (an SB3
``ActorCriticPolicy`` built by :func:`uam_baselines.policies.policy_io.build_policy`: MLP actor and
critic, optionally D2MAV-A's :class:`~uam_baselines.policies.extractors.IntruderAttention`), and
runs RLlib's PPO through it. Its weights *are* a policy file's ``policy.pth``, key for key, so
:mod:`uam_baselines.learn.ppo_rllib` exports a run into the project's format without any mapping,
and ``uam-compare``, ``uam-demo`` and ``uam-capacity`` fly the result as data.

Imports Ray at the top: only :mod:`uam_baselines.learn.ppo_rllib` imports it, inside its functions.
"""

from __future__ import annotations

from typing import Any

import torch
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.apis import ValueFunctionAPI
from ray.rllib.core.rl_module.torch import TorchRLModule

from uam_baselines.policies.policy_io import build_policy, policy_spec

__all__ = ["SB3PolicyModule", "NET"]

NET = "net"
"""The attribute holding the SB3 policy: RLlib's state dict of the module is ``net.<policy.pth key>``."""


class SB3PolicyModule(TorchRLModule, ValueFunctionAPI):
    """PPO RLModule over the network of a decentralized policy card.

    ``model_config["card"]``: the card fields :func:`~uam_baselines.policies.policy_io.policy_spec`
    reads (``kind``, ``algorithm``, ``k_intruders``, ``attention``, ``policy``); the spaces are
    RLlib's (the env's per-aircraft spaces). The action distribution is RLlib's default for
    ``Discrete(3)`` (categorical over the logits), as SB3's is.
    """

    def setup(self) -> None:
        spec = policy_spec(dict(self.model_config["card"]), "<SB3PolicyModule model_config>")
        setattr(self, NET, build_policy(spec, self.observation_space, self.action_space))
        self.net.set_training_mode(True)

    def _features(self, batch: dict[str, Any]) -> torch.Tensor:
        return self.net.extract_features(batch[Columns.OBS].float(), self.net.features_extractor)

    def _forward(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        features = self._features(batch)
        return {Columns.ACTION_DIST_INPUTS: self.net.action_net(self.net.mlp_extractor.forward_actor(features))}

    def _forward_train(self, batch: dict[str, Any], **kwargs) -> dict[str, Any]:
        features = self._features(batch)
        logits = self.net.action_net(self.net.mlp_extractor.forward_actor(features))
        return {Columns.ACTION_DIST_INPUTS: logits, Columns.EMBEDDINGS: features}

    def compute_values(self, batch: dict[str, Any], embeddings: Any = None) -> torch.Tensor:
        features = self._features(batch) if embeddings is None else embeddings
        return self.net.value_net(self.net.mlp_extractor.forward_critic(features)).squeeze(-1)
