"""What every recipe shares: the PPO fields (the paper's Table 1), the checks of counts and
seeds, the held-out evaluation seed, and the columns of ``evaluations.csv``.

The fields are :func:`uam_baselines.flags.config_field`s, so each is also a flag of the
trainers' command line (:func:`uam_baselines.cli.training_parser`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

from uam.params import TrafficParams, check
from uam_baselines.evaluation import paper
from uam_baselines.flags import config_field

__all__ = ["TARGET", "EVAL_SEED", "CONFIRM_SEED", "EVAL_COLUMNS", "check_counts", "PPOConfig"]

TARGET = paper.value("ppo_success_rate")
"""The paper's success rate (99 %): the card's ``first_step_eval_success_99`` is the first evaluation at it."""

EVAL_SEED = 1_000_003
"""Seed of the fixed held-out scenarios (or streams) evaluated during training, by every trainer
(disjoint from the test seeds)."""

CONFIRM_SEED = 2_000_003
"""Seed of the second held-out set a stop at ``stop_at_success`` is confirmed on (the evaluation
that triggers the stop was chosen on ``EVAL_SEED``'s episodes, so its own figure is biased up;
disjoint from both and from the test seeds)."""

EVAL_COLUMNS = [
    "timesteps",
    "wall_time",
    "success_rate",
    "mean_return",
    "mean_length",
    "mean_crossing_time",
    "invalid_share",
    "commands_per_aircraft",
    "train_time",
]
"""Columns of ``evaluations.csv``; ``wall_time`` counts from the start [s], ``train_time`` the same
without the evaluations' own time."""


def check_counts(cfg) -> None:
    """A recipe's ``INT_FIELDS`` are integers >= 1 and its ``seed`` an integer >= 0 (``ValueError``
    naming ``<Config>.<field>``; bools are refused)."""
    n = type(cfg).__name__
    for name in cfg.INT_FIELDS:
        v = getattr(cfg, name)
        check(isinstance(v, int) and not isinstance(v, bool) and v >= 1, f"{n}.{name}", "an integer >= 1", v)
    check(
        isinstance(cfg.seed, int) and not isinstance(cfg.seed, bool) and cfg.seed >= 0,
        f"{n}.seed",
        "an integer >= 0",
        cfg.seed,
    )


@dataclass
class PPOConfig:
    """What every PPO recipe here shares (defaults: the paper's Table 1)."""

    total_timesteps: int = config_field(3_000_000, "total transitions collected over all envs", flag="--steps")
    seed: int = config_field(0, "seeds the network, the PPO sampling and the training traffic (>= 0)")
    n_aircraft: int = config_field(10, "aircraft per episode (N)")
    learning_rate: float = config_field(3e-4, "Adam learning rate", flag="--lr")
    n_steps: int = config_field(2048, "rollout length per env")
    batch_size: int = config_field(64, "minibatch size")
    n_epochs: int = config_field(10, "epochs per rollout")
    gamma: float = config_field(0.99, "discount factor, in (0, 1]")
    gae_lambda: float = config_field(0.95, "GAE lambda, in [0, 1]")
    clip_range: float = config_field(0.2, "PPO clip range (> 0)", flag="--clip")
    vf_coef: float = config_field(0.5, "value-loss weight")
    ent_coef: float = config_field(0.0, "entropy bonus weight")
    net_arch: list[int] = config_field(
        [64, 64], "hidden layers of the separate actor and critic (tanh, orthogonal init)"
    )
    eval_freq: int = config_field(10_000, "transitions between evaluations (the best model is kept by mean return)")
    eval_episodes: int = config_field(100, "fixed seeded episodes per evaluation")
    checkpoint_freq: int = config_field(
        50_000,
        "transitions between checkpoints (50,000 is ~25 s of training here); "
        "Ctrl-C also saves one, and --resume continues from the newest that loads",
    )
    stop_at_success: float = config_field(
        0.0,
        "end training at the first evaluation with at least this success rate, confirmed on as many other "
        "held-out episodes (CONFIRM_SEED; 0 = train all --steps)",
    )
    traffic: TrafficParams = field(default_factory=TrafficParams)
    """The training distribution (the commands' traffic flags); its ``n_aircraft`` is ``n_aircraft``."""

    INT_FIELDS = (
        "total_timesteps",
        "n_aircraft",
        "n_steps",
        "batch_size",
        "n_epochs",
        "eval_freq",
        "eval_episodes",
        "checkpoint_freq",
    )

    def __post_init__(self) -> None:
        n = type(self).__name__
        check_counts(self)
        check(0 < self.gamma <= 1, f"{n}.gamma", "in (0, 1]", self.gamma)
        check(0 <= self.gae_lambda <= 1, f"{n}.gae_lambda", "in [0, 1]", self.gae_lambda)
        check(self.learning_rate > 0, f"{n}.learning_rate", "> 0", self.learning_rate)
        check(self.clip_range > 0, f"{n}.clip_range", "> 0", self.clip_range)
        check(self.vf_coef >= 0, f"{n}.vf_coef", ">= 0", self.vf_coef)
        check(self.ent_coef >= 0, f"{n}.ent_coef", ">= 0", self.ent_coef)
        check(0 <= self.stop_at_success <= 1, f"{n}.stop_at_success", "in [0, 1] (0 = off)", self.stop_at_success)
        check(
            len(self.net_arch) > 0 and all(isinstance(h, int) and h >= 1 for h in self.net_arch),
            f"{n}.net_arch",
            "one or more integers >= 1",
            self.net_arch,
        )
        check(isinstance(self.traffic, TrafficParams), f"{n}.traffic", "a uam.TrafficParams", self.traffic)
        if self.traffic.n_aircraft != self.n_aircraft:
            self.traffic = replace(self.traffic, n_aircraft=self.n_aircraft)

    def ppo_kwargs(self) -> dict[str, Any]:
        import torch

        return dict(
            learning_rate=self.learning_rate,
            n_steps=self.n_steps,
            batch_size=self.batch_size,
            n_epochs=self.n_epochs,
            gamma=self.gamma,
            gae_lambda=self.gae_lambda,
            clip_range=self.clip_range,
            vf_coef=self.vf_coef,
            ent_coef=self.ent_coef,
            seed=self.seed,
            device="cpu",
            policy_kwargs=dict(
                net_arch=dict(pi=list(self.net_arch), vf=list(self.net_arch)),
                activation_fn=torch.nn.Tanh,
                ortho_init=True,
            ),
        )
