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
import numpy as np
import torch
from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn

from uam.params import check
from uam.step import SLOT_SIZES

__all__ = ["SlotAttention", "SlotEquivariant", "SlotPolicy"]


PER_SLOT = SLOT_SIZES
"""Values per slot of the centralized observations (:data:`uam.step.OBSERVATIONS`)."""


def per_slot_values(obs: torch.Tensor, n: int, per_slot: int) -> torch.Tensor:
    """``(B, N, per_slot)``: each slot's Eq. 20 values, then its value of each block that follows
    them (:func:`uam.step.observation_blocks`: cleared speed, last command, followed)."""
    x = obs[:, : 3 * n].reshape(obs.shape[0], n, 3)
    if per_slot == 3:
        return x
    blocks = [obs[:, (3 + j) * n : (4 + j) * n, None] for j in range(per_slot - 3)]
    return torch.cat([x, *blocks], dim=-1)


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
        check(
            d in tuple(k * slots for k in PER_SLOT),
            "observation_space",
            f"3 N to 6 N values for N = {slots} slots (uam.step.observation_size)",
            d,
        )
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
        return torch.cat([per_slot_values(obs, n, self.per_slot), self.position.expand(b, n, n)], dim=-1)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = self.encoder(self.embed_in(self.slot_features(obs)))
        return torch.cat([h.flatten(1), h.mean(dim=1)], dim=1)


class SlotEquivariant(BaseFeaturesExtractor):
    """Self-attention over the aircraft in the sector, the same for any number of slots S.

    Every occupied slot is embedded with the same weights from its own values only (no
    slot number), and a learnt controller token is added; ``layers`` self-attention
    blocks run over the token and the occupied slots (free slots, whose values are all
    zero, are masked out of the attention). The output is the S slot embeddings and the
    token's, flattened ``(B, (S + 1) E)``: :class:`SlotPolicy` reads one pair of logits
    per slot and the no-op logit and the value from the token. No weight depends on S,
    and permuting the slots permutes the output the same way.

    S is read from the width of the observation it is given (``3 S``, or ``5 S`` with
    ``per_slot=5``, the compliance observation), not from ``observation_space``, so the
    same network flies any S.
    """

    def __init__(
        self,
        observation_space: gymnasium.spaces.Box,
        per_slot: int = 3,
        embed: int = 64,
        heads: int = 4,
        layers: int = 2,
    ):
        d = int(observation_space.shape[0])
        check(
            per_slot in PER_SLOT,
            "SlotEquivariant.per_slot",
            "3 (paper observation), 4 (cleared), 5 (compliance) or 6 (cleared+compliance)",
            per_slot,
        )
        check(d % per_slot == 0, "observation_space", f"a multiple of per_slot = {per_slot} values", d)
        check(embed % heads == 0, "SlotEquivariant.embed", f"a multiple of heads ({heads})", embed)
        super().__init__(observation_space, features_dim=(d // per_slot + 1) * embed)
        self.per_slot = per_slot
        self.embed = embed
        self.embed_in = nn.Linear(per_slot, embed)
        self.token = nn.Parameter(torch.zeros(1, 1, embed))
        block = nn.TransformerEncoderLayer(embed, heads, dim_feedforward=2 * embed, dropout=0.0, batch_first=True)
        self.encoder = nn.TransformerEncoder(block, layers, enable_nested_tensor=False)

    def slot_values(self, obs: torch.Tensor) -> torch.Tensor:
        """``(B, S, per_slot)``: Eq. 20's three values of each slot (then ``last``, ``followed``)."""
        return per_slot_values(obs, obs.shape[1] // self.per_slot, self.per_slot)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.slot_values(obs)
        b, s, _ = x.shape
        free = (x == 0).all(dim=-1)  # (B, S): a free slot's values are all zero
        h = torch.cat([self.token.expand(b, 1, self.embed), self.embed_in(x)], dim=1)
        pad = torch.cat([torch.zeros(b, 1, dtype=torch.bool, device=obs.device), free], dim=1)
        h = self.encoder(h, src_key_padding_mask=pad)
        h = torch.where(pad[..., None], torch.zeros_like(h), h)  # free slots: a fixed embedding
        return torch.cat([h[:, 1:].flatten(1), h[:, 0]], dim=1)


class _PerSlotLogits(nn.Module):
    """``(B, (S + 1) E) -> (B, 2S + 1)``: the no-op logit from the token, slot i's slow-down and
    speed-up logits (actions ``2i + 1``, ``2i + 2``) from slot i's embedding."""

    def __init__(self, embed: int):
        super().__init__()
        self.embed = embed
        self.slot = nn.Linear(embed, 2)
        self.noop = nn.Linear(embed, 1)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        b = latent.shape[0]
        h = latent.reshape(b, -1, self.embed)
        per = self.slot(h[:, :-1]).flatten(1)  # (B, 2S): slow0, up0, slow1, up1, ...
        return torch.cat([self.noop(h[:, -1]), per], dim=1)


class _TokenValue(nn.Module):
    """The critic: a linear read-out of the controller token."""

    def __init__(self, embed: int):
        super().__init__()
        self.embed = embed
        self.out = nn.Linear(embed, 1)

    def forward(self, latent: torch.Tensor) -> torch.Tensor:
        return self.out(latent[:, -self.embed :])


class SlotPolicy(MaskableActorCriticPolicy):
    """sb3-contrib's maskable actor-critic with :class:`SlotEquivariant` and per-slot heads:
    one network for any number of slots (``net_arch`` must be empty: the heads read the
    extractor's embeddings directly). :meth:`act` flies observations of any S."""

    size_free = True

    def _build(self, lr_schedule) -> None:
        super()._build(lr_schedule)
        check(
            isinstance(self.features_extractor, SlotEquivariant),
            "SlotPolicy.features_extractor_class",
            "SlotEquivariant",
            type(self.features_extractor).__name__,
        )
        e = self.features_extractor.embed
        self.action_net = _PerSlotLogits(e)
        self.value_net = _TokenValue(e)
        if self.ortho_init:
            for m, gain in ((self.action_net, 0.01), (self.value_net, 1.0)):
                m.apply(lambda mod, g=gain: self.init_weights(mod, gain=g))
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_action_dist_from_latent(self, latent_pi):
        logits = self.action_net(latent_pi)
        self.action_dist.action_dim = logits.shape[1]  # 2S + 1 for the S of this observation
        return self.action_dist.proba_distribution(action_logits=logits)

    def act(self, obs, masks=None):
        """Greedy actions ``(B,)`` for observations ``(B, 3S)`` of any S (masks ``(B, 2S + 1)``)."""
        with torch.no_grad():
            o = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            dist = self.get_distribution(o, action_masks=masks)
            return dist.distribution.probs.argmax(dim=1).numpy()
