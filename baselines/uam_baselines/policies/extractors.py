"""The decentralized policies' features extractor: D2MAV-A's attention over intruders.

A card names it (``"features_extractor": {"class": "IntruderAttention", ...}``) and
:mod:`uam_baselines.policies.policy_io` builds it; :mod:`uam_baselines.learn.ppo_decentralized`
trains it. (The centralized encoders are in :mod:`uam_baselines.policies.slots`.)
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from uam.parallel import INTRUDER_FEATURES, OWN_FEATURES
from uam.params import check

__all__ = ["IntruderAttention", "N_OWN", "N_INT"]

N_OWN = len(OWN_FEATURES)
"""Ownship features of the local observation."""
N_INT = len(INTRUDER_FEATURES)
"""Features per intruder."""


class IntruderAttention(BaseFeaturesExtractor):
    """D2MAV-A encoder: ownship embedding attends over a padded, masked set of intruders.

    The observation is ``[own (4), intruder_1 (5), ..., intruder_K (5)]`` with
    ``present`` (first intruder feature) as the mask. A learned "nobody" token is
    always attendable, so an aircraft alone in its view is well defined. ``layers`` > 0 adds
    that many self-attention blocks among the intruder tokens (and the "nobody" token) before
    the ownship's query; 0 (the default, D2MAV-A's) has none.
    """

    def __init__(self, observation_space: gymnasium.spaces.Box, embed: int = 32, heads: int = 2, layers: int = 0):
        super().__init__(observation_space, features_dim=2 * embed)
        d = observation_space.shape[0]
        check((d - N_OWN) % N_INT == 0, "observation_space", "4 + 5 K values", d)
        check(isinstance(layers, int) and layers >= 0, "IntruderAttention.layers", "an integer >= 0", layers)
        self.k = (d - N_OWN) // N_INT
        self.own = nn.Sequential(nn.Linear(N_OWN, embed), nn.Tanh())
        self.intr = nn.Sequential(nn.Linear(N_OWN + N_INT, embed), nn.Tanh())
        self.null = nn.Parameter(torch.zeros(1, 1, embed))
        self.attn = nn.MultiheadAttention(embed, heads, batch_first=True)
        # optional self-attention blocks among the intruders (each sees the others: who is ahead of
        # whom), before the ownship attends over them; 0 is D2MAV-A's single attention
        self.blocks = nn.ModuleList(
            nn.TransformerEncoderLayer(embed, heads, dim_feedforward=2 * embed, dropout=0.0, batch_first=True)
            for _ in range(layers)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        b = obs.shape[0]
        own = obs[:, :N_OWN]
        intr = obs[:, N_OWN:].reshape(b, self.k, N_INT)
        q = self.own(own)
        kv = self.intr(torch.cat([own.unsqueeze(1).expand(b, self.k, N_OWN), intr], dim=-1))
        kv = torch.cat([self.null.expand(b, 1, -1), kv], dim=1)
        pad = torch.cat([torch.zeros(b, 1, dtype=torch.bool, device=obs.device), intr[..., 0] < 0.5], dim=1)
        for block in self.blocks:
            kv = block(kv, src_key_padding_mask=pad)
        ctx, _ = self.attn(q.unsqueeze(1), kv, kv, key_padding_mask=pad, need_weights=False)
        return torch.cat([q, ctx.squeeze(1)], dim=-1)
