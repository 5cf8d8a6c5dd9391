"""Decentralized shared-parameter PPO after Brittain & Wei (D2MA, D2MAV-A).

One network is shared by every aircraft; each aircraft picks slow / hold /
speed up every second from its own observation (:class:`uam.MergeParallelEnv`).

Training goes through the pipeline PettingZoo users know:
``AircraftPool -> supersuit.pettingzoo_env_to_vec_env_v1 ->
supersuit.concat_vec_envs_v1 -> SB3 PPO``. SuperSuit needs every agent present
at every step, while aircraft join and leave a sector; :class:`AircraftPool`
bridges that: it flies ``n_sectors`` independent sectors and exposes a fixed set
of ``n_slots`` agents ("slots"). An aircraft takes a free slot when it arrives
and frees it when it leaves, and the slot reports ``terminated`` on that step,
which SB3 reads as the end of that slot's episode (so returns never run from
one aircraft into the next). A sector whose episode ends is reset at once, so
the pool never ends as a whole and SuperSuit never resets it mid-rollout.
Pooling several sectors keeps the slots busy: transitions of empty slots are a
small share of the buffer (reported by :attr:`AircraftPool.stats`). Aircraft
that find no free slot hold their speed until one frees up (counted as
``overflow``); evaluation always flies every aircraft through the plain
ParallelEnv.

SuperSuit 3.11's ``ConcatVecEnv`` cannot be seeded through SB3
(``VecEnv.seed`` is missing); :class:`SeedableVecEnv` passes SB3's seed to
``ConcatVecEnv.reset(seed=...)``, which seeds copy ``i`` with ``seed + i``. The
RNG of each sector is created in ``reset``, never in ``__init__``, so the
cloudpickled copies differ.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pettingzoo import ParallelEnv

from uam.local import observation_size
from uam.parallel import MergeParallelEnv
from uam.params import LocalRewardParams, check
from uam.scenario import sample_scenarios
from uam_baselines.controllers.learned import SB3Decentralized
from uam_baselines.flags import config_field, like_field
from uam_baselines.learn.config import CONFIRM_SEED, EVAL_SEED, PPOConfig
from uam_baselines.policies.cards import policy_card_entry, write_card

__all__ = [
    "AircraftPool",
    "DecentralizedConfig",
    "ATTENTION",
    "TRAINERS",
    "decentralized_card",
    "make_pool_vec_env",
    "train_decentralized",
    "VARIANTS",
]


class AircraftPool(ParallelEnv):
    """A fixed set of slots over several independent sectors (see module docstring).

    It speaks the ParallelEnv API for SuperSuit, with vector-env semantics: a slot
    that reports ``terminated`` starts its next episode at once (like Gymnasium's
    autoreset), so ``agents`` always holds every slot. PettingZoo's
    ``parallel_api_test`` (which forbids revival) does not apply to it; it applies
    to :class:`uam.MergeParallelEnv`, which is what a PettingZoo user flies.

    Args:
        n_slots: agents exposed ("slot_0" ...).
        n_sectors: independent :class:`MergeParallelEnv` sectors flown together.
        **env_kwargs: passed to every sector.
    """

    metadata = {"name": "uam_aircraft_pool_v0", "render_modes": []}

    def __init__(self, n_slots: int = 16, n_sectors: int = 4, **env_kwargs: Any):
        check(isinstance(n_slots, int) and n_slots >= 1, "n_slots", "an integer >= 1", n_slots)
        check(isinstance(n_sectors, int) and n_sectors >= 1, "n_sectors", "an integer >= 1", n_sectors)
        self.n_slots, self.n_sectors = n_slots, n_sectors
        self.env_kwargs = env_kwargs
        self.sectors = [MergeParallelEnv(**env_kwargs) for _ in range(n_sectors)]
        self.possible_agents = [f"slot_{j}" for j in range(n_slots)]
        self.agents: list[str] = []
        self._space = self.sectors[0].observation_space(self.sectors[0].possible_agents[0])
        self._zeros = np.zeros(self._space.shape, dtype=np.float32)
        self.render_mode = None
        self.stats = {
            "slot_steps": 0,
            "empty_slot_steps": 0,
            "overflow_aircraft_steps": 0,
            "forced_continue": 0,
            "sector_episodes": 0,
            "sector_successes": 0,
        }

    def observation_space(self, agent):
        return self._space

    def action_space(self, agent):
        return self.sectors[0].action_space(self.sectors[0].possible_agents[0])

    # slot bookkeeping: occupant[j] = (sector, aircraft name) or None
    def _assign(self, obs_by_sector: list[dict]) -> set[int]:
        """Give free slots to aircraft without one, oldest first; returns the slots filled."""
        placed = {o for o in self.occupant if o is not None}
        filled = set()
        free = [j for j in range(self.n_slots) if self.occupant[j] is None]
        for k, env in enumerate(self.sectors):
            for a in env.agents:
                if (k, a) in placed:
                    continue
                if not free:
                    self.stats["overflow_aircraft_steps"] += 1
                    continue
                j = free.pop(0)
                self.occupant[j] = (k, a)
                filled.add(j)
        return filled

    def _obs(self, obs_by_sector: list[dict]) -> dict[str, np.ndarray]:
        out = {}
        for j, occ in enumerate(self.occupant):
            out[self.possible_agents[j]] = self._zeros if occ is None else obs_by_sector[occ[0]][occ[1]]
        return out

    def _reset_sector(self, k: int) -> dict:
        obs, _ = self.sectors[k].reset(seed=None if self._seeds is None else self._seeds[k])
        return obs

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            ss = np.random.SeedSequence(seed).spawn(self.n_sectors)
            self._seeds = [int(s.generate_state(1)[0]) for s in ss]
        else:
            self._seeds = None
        self.occupant: list[tuple[int, str] | None] = [None] * self.n_slots
        obs = [self._reset_sector(k) for k in range(self.n_sectors)]
        self._seeds = None  # later sector resets continue each sector's own stream
        self._assign(obs)
        self.agents = list(self.possible_agents)
        return self._obs(obs), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]):
        per_sector: list[dict] = [{} for _ in self.sectors]
        for j, occ in enumerate(self.occupant):
            if occ is not None:
                per_sector[occ[0]][occ[1]] = int(actions[self.possible_agents[j]])
        obs_by_sector, rew_by_sector, term_by_sector, trunc_by_sector = [], [], [], []
        for k, env in enumerate(self.sectors):
            acts = {a: per_sector[k].get(a, 1) for a in env.agents}  # overflow aircraft hold
            o, r, te, tr, _ = env.step(acts)
            rew_by_sector.append(r)
            term_by_sector.append(te)
            trunc_by_sector.append(tr)  # a stream sector truncates its aircraft at the horizon
            if not env.agents:  # sector episode over: fly the next one at once
                self.stats["sector_episodes"] += 1
                self.stats["sector_successes"] += int(np.asarray(env.sim.success).any())
                o = self._reset_sector(k)
            obs_by_sector.append(o)
        rewards, terms, truncs = {}, {}, {}
        for j, occ in enumerate(self.occupant):
            name = self.possible_agents[j]
            if occ is None:
                rewards[name], terms[name], truncs[name] = 0.0, False, False
                continue
            k, a = occ
            rewards[name] = float(rew_by_sector[k][a])
            terms[name] = bool(term_by_sector[k][a])
            truncs[name] = bool(trunc_by_sector[k].get(a, False))
            if terms[name] or truncs[name]:
                self.occupant[j] = None
        filled = self._assign(obs_by_sector)
        if all(terms[n] or truncs[n] for n in self.possible_agents) and filled:
            # every slot closing at once would make SuperSuit reset the pool; keep one open
            keep = self.possible_agents[min(filled)]
            terms[keep] = truncs[keep] = False
            self.stats["forced_continue"] += 1
        self.stats["slot_steps"] += self.n_slots
        self.stats["empty_slot_steps"] += sum(o is None for o in self.occupant)
        infos = {a: {} for a in self.possible_agents}
        return self._obs(obs_by_sector), rewards, terms, truncs, infos

    def state(self):  # pragma: no cover - not used by SuperSuit
        raise NotImplementedError("AircraftPool has no global state; use a sector's state()")


TRAINERS = ("sb3", "rllib")
"""Who trains a decentralized recipe: SB3 over SuperSuit (:func:`train_decentralized`) or RLlib
(:func:`uam_baselines.learn.ppo_rllib.train_decentralized_rllib`)."""

VARIANTS = {
    # name: (k_intruders, attention, command penalty)
    "d2ma": (4, False, 0.0),
    "d2mav-a": (None, True, -0.005),  # None: all N - 1 intruders
}


@dataclass
class DecentralizedConfig(PPOConfig):
    """Recipe of a decentralized shared-parameter PPO run."""

    variant: str = config_field(
        "d2ma", "d2ma: K closest intruders, MLP; d2mav-a: all intruders, attention", choices=sorted(VARIANTS)
    )
    total_timesteps: int = config_field(2_000_000, "aircraft-slot transitions over all envs", flag="--steps")
    team_reward: bool = config_field(
        False, "train on the paper's team reward (Eq. 26) instead of Brittain's local reward"
    )
    k_intruders: int | None = config_field(None, "override the variant's K (intruders each aircraft sees)", type=int)
    command_penalty: float | None = config_field(
        None, "override the variant's penalty per speed change (<= 0)", type=float
    )
    collision_penalty: float = config_field(
        -1.0, "local reward of an aircraft in a loss of separation (<= 0; Brittain's -1)"
    )
    n_envs: int = config_field(2, "SuperSuit copies of the aircraft pool (concat_vec_envs_v1)")
    n_slots: int = config_field(16, "agent slots per pool")
    n_sectors: int = config_field(4, "sectors flown together in one pool")
    n_steps: int = like_field(PPOConfig, "n_steps", 256)
    batch_size: int = like_field(PPOConfig, "batch_size", 512)
    eval_freq: int = like_field(PPOConfig, "eval_freq", 50_000)
    checkpoint_freq: int = config_field(
        100_000,
        "transitions between checkpoints (100,000 is ~1 min of training here); "
        "Ctrl-C also saves one, and --resume continues from the newest that loads",
    )

    trainer: str = config_field(
        "sb3",
        "sb3: SB3 PPO over SuperSuit's vectorized aircraft pools, here; rllib: RLlib PPO on Ray (the cluster "
        "at RAY_ADDRESS if set, else a Ray started here; pip install 'uam-merge[rllib]'), exported into the "
        "same policy format",
        choices=list(TRAINERS),
    )
    env_runners: int = config_field(
        1,
        "with --trainer rllib: RLlib env runners (one CPU each, each flying --n-sectors sectors; "
        "0: the driver samples)",
    )

    INT_FIELDS = PPOConfig.INT_FIELDS + ("n_envs", "n_slots", "n_sectors")

    def __post_init__(self) -> None:
        n = "DecentralizedConfig"
        check(self.variant in VARIANTS, f"{n}.variant", f"one of {sorted(VARIANTS)}", self.variant)
        super().__post_init__()
        check(
            self.k_intruders is None or (isinstance(self.k_intruders, int) and self.k_intruders >= 1),
            f"{n}.k_intruders",
            "None or an integer >= 1",
            self.k_intruders,
        )
        check(self.trainer in TRAINERS, f"{n}.trainer", f"one of {list(TRAINERS)}", self.trainer)
        check(
            isinstance(self.env_runners, int) and not isinstance(self.env_runners, bool) and self.env_runners >= 0,
            f"{n}.env_runners",
            "an integer >= 0",
            self.env_runners,
        )
        check(self.collision_penalty <= 0, f"{n}.collision_penalty", "a number <= 0", self.collision_penalty)
        check(
            self.command_penalty is None or self.command_penalty <= 0,
            f"{n}.command_penalty",
            "None or a number <= 0",
            self.command_penalty,
        )

    @property
    def k(self) -> int:
        k = self.k_intruders if self.k_intruders is not None else VARIANTS[self.variant][0]
        return self.n_aircraft - 1 if k is None else max(1, min(k, self.n_aircraft - 1))

    @property
    def attention(self) -> bool:
        return VARIANTS[self.variant][1]

    @property
    def penalty(self) -> float:
        return self.command_penalty if self.command_penalty is not None else VARIANTS[self.variant][2]

    @property
    def env_kwargs(self) -> dict:
        return {
            "k_intruders": self.k,
            "team_reward": self.team_reward,
            "local_reward": LocalRewardParams(collision=self.collision_penalty, command=self.penalty),
            "traffic": self.traffic,
        }


ATTENTION = {"embed": 32, "heads": 2}
"""D2MAV-A's attention over intruders (:class:`~uam_baselines.policies.extractors.IntruderAttention`)."""


def decentralized_card(cfg: DecentralizedConfig) -> dict:
    """The card fields of a decentralized policy that say what it sees and which network it is
    (what :mod:`uam_baselines.policies.policy_io` rebuilds it from), whichever trainer made it."""
    return {
        "kind": "decentralized",
        "algorithm": "PPO (shared parameters)",
        "variant": cfg.variant,
        "n_aircraft": cfg.n_aircraft,
        "k_intruders": cfg.k,
        "observation_shape": [observation_size(cfg.k)],
        "attention": cfg.attention,
        "command_penalty": cfg.penalty,
        "collision_penalty": cfg.collision_penalty,
        "team_reward": cfg.team_reward,
        "policy": policy_card_entry(
            cfg.net_arch, {"class": "IntruderAttention", **ATTENTION} if cfg.attention else None
        ),
    }


def make_pool_vec_env(cfg: DecentralizedConfig):
    """SB3's view (:class:`~uam_baselines.learn.seedable.SeedableVecEnv`) of SuperSuit's vectorized pools."""
    import supersuit as ss

    from uam_baselines.learn.seedable import SeedableVecEnv  # SB3: imported when a run starts, not for --help

    pool = AircraftPool(n_slots=cfg.n_slots, n_sectors=cfg.n_sectors, **cfg.env_kwargs)
    vec = ss.pettingzoo_env_to_vec_env_v1(pool)
    vec = ss.concat_vec_envs_v1(vec, cfg.n_envs, num_cpus=0, base_class="stable_baselines3")
    return SeedableVecEnv(vec)


def train_decentralized(
    cfg: DecentralizedConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress_bar: bool = True,
    verbose: int = 0,
    say=None,
) -> dict:
    """Train (see :func:`uam_baselines.learn.training.run_training` for the files written, resuming
    and interruption); returns the card (``status`` ``"done"`` or ``"interrupted"``)."""
    from stable_baselines3 import PPO

    from uam_baselines.learn.training import run_training  # SB3 and torch: imported when a run starts
    from uam_baselines.policies.extractors import IntruderAttention

    vec = make_pool_vec_env(cfg)
    extra: dict[str, Any] = {}
    if cfg.attention:
        extra = dict(features_extractor_class=IntruderAttention, features_extractor_kwargs=dict(ATTENTION))
    card = decentralized_card(cfg)
    scen = sample_scenarios(EVAL_SEED, cfg.eval_episodes, cfg.traffic)
    # a stop at stop_at_success is confirmed on as many other held-out episodes
    confirm = sample_scenarios(CONFIRM_SEED, cfg.eval_episodes, cfg.traffic) if cfg.stop_at_success else None
    card, _ = run_training(
        cfg,
        out_dir,
        PPO,
        vec,
        extra,
        lambda m: SB3Decentralized(m, cfg.k),
        scen,
        card,
        resume,
        progress_bar,
        verbose,
        say=say,
        confirm_scenarios=confirm,
    )
    stats = [pool.stats for pool in vec.pools()]
    slot_steps = sum(s["slot_steps"] for s in stats)
    card.update(
        empty_slot_share=(sum(s["empty_slot_steps"] for s in stats) / slot_steps) if slot_steps else None,
        overflow_aircraft_steps=sum(s["overflow_aircraft_steps"] for s in stats),
    )
    write_card(Path(out_dir) / "card.json", card)
    return card


def __getattr__(name: str):
    # PEP 562: SeedableVecEnv lives in uam_baselines.learn.seedable (it imports SB3, which a command's
    # --help and flag checks need not wait for); the old import path still works
    if name == "SeedableVecEnv":
        from uam_baselines.learn.seedable import SeedableVecEnv

        return SeedableVecEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
