"""A centralized encoder over the observation's N aircraft slots (self-attention).

The paper's MLP reads the 3N (or, with the ``"compliance"`` observation, 5N)
values as one vector, so a rule such as "do not overtake the aircraft just
ahead on the exit" must be learnt once for every pair of slots. Here every
slot is embedded with the same weights, together with its slot number (the
arrival order, which the schedulers use), and ``layers`` self-attention blocks
let each slot's embedding take in every other slot. The output is the N slot
embeddings and their mean, flattened, so that the policy's linear head reads
slot i's speed-up and slow-down logits from slot i's embedding.
"""

from __future__ import annotations

import gymnasium
import torch
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from uam.params import check

__all__ = ["SlotAttention"]


class SlotAttention(BaseFeaturesExtractor):
    """Self-attention over the N slots of a centralized observation (module docstring).

    Args:
        observation_space: ``Box`` of ``3N`` (paper) or ``5N`` (compliance) values.
        slots: N.
        embed: width of a slot embedding (a multiple of ``heads``).
        heads: attention heads.
        layers: self-attention blocks (each with a feed-forward of width ``2 embed``).
    """

    def __init__(
        self, observation_space: gymnasium.spaces.Box, slots: int, embed: int = 64, heads: int = 4, layers: int = 2
    ):
        d = int(observation_space.shape[0])
        check(d in (3 * slots, 5 * slots), "observation_space", f"3 N or 5 N values for N = {slots} slots", d)
        check(embed % heads == 0, "SlotAttention.embed", f"a multiple of heads ({heads})", embed)
        super().__init__(observation_space, features_dim=(slots + 1) * embed)
        self.slots = slots
        self.per_slot = d // slots
        self.embed_in = nn.Linear(self.per_slot + slots, embed)
        block = nn.TransformerEncoderLayer(embed, heads, dim_feedforward=2 * embed, dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(block, layers, enable_nested_tensor=False)
        self.register_buffer("position", torch.eye(slots), persistent=False)

    def slot_features(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, N, F + N)``: each slot's values (Eq. 20's three, then ``last`` and ``followed``)
        and its one-hot slot number."""
        b, n = obs.shape[0], self.slots
        x = obs[:, : 3 * n].reshape(b, n, 3)
        if self.per_slot == 5:
            x = torch.cat([x, obs[:, 3 * n : 4 * n, None], obs[:, 4 * n :, None]], dim=-1)
        return torch.cat([x, self.position.expand(b, n, n)], dim=-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.encoder(self.embed_in(self.slot_features(obs)))
        return torch.cat([h.flatten(1), h.mean(dim=1)], dim=1)
