"""The paper's centralized PPO controller (Santana 2023, section 3.2, Table 1)
and its invalid-action-masked variant (sb3-contrib MaskablePPO)."""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from baselines.common import TrainEvalCallback, latest_checkpoint, read_card, set_torch_threads, write_card
from uam.centralized import CentralizedController
from uam.params import check
from uam.scenario import sample_scenarios

__all__ = ["CentralizedConfig", "train_centralized", "SB3Centralized", "load_centralized", "make_vec_env"]

EVAL_SEED = 1_000_003
"""Seed of the fixed scenarios evaluated during training (disjoint from test seeds)."""


@dataclass
class CentralizedConfig:
    """Recipe of the centralized PPO run (defaults: the paper's Table 1)."""

    total_timesteps: int = 3_000_000
    """Environment steps over all envs."""
    masked: bool = False
    """Use sb3-contrib MaskablePPO with the env's ``action_masks()``."""
    seed: int = 0
    """Seeds the network, the PPO sampling and the training traffic."""
    n_envs: int = 4
    """Environments collected sequentially (DummyVecEnv), as in the paper."""
    n_aircraft: int = 10
    learning_rate: float = 3e-4
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    vf_coef: float = 0.5
    ent_coef: float = 0.0
    net_arch: list[int] = field(default_factory=lambda: [64, 64])
    """Hidden layers of the separate actor and critic (tanh, orthogonal init)."""
    eval_freq: int = 10_000
    eval_episodes: int = 100
    checkpoint_freq: int = 50_000
    env_kwargs: dict = field(default_factory=dict)
    """Extra keyword arguments of ``uam/Merge-v0`` (e.g. ``{"inter_arrival_mean": 15}``)."""

    def __post_init__(self) -> None:
        for name in (
            "total_timesteps",
            "n_envs",
            "n_aircraft",
            "n_steps",
            "batch_size",
            "n_epochs",
            "eval_freq",
            "eval_episodes",
            "checkpoint_freq",
        ):
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 1, f"CentralizedConfig.{name}", "an integer >= 1", v)
        check(0 < self.gamma <= 1, "CentralizedConfig.gamma", "in (0, 1]", self.gamma)
        check(0 <= self.gae_lambda <= 1, "CentralizedConfig.gae_lambda", "in [0, 1]", self.gae_lambda)
        check(self.learning_rate > 0, "CentralizedConfig.learning_rate", "> 0", self.learning_rate)


def make_vec_env(cfg: CentralizedConfig):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    def factory():
        return Monitor(CentralizedController(n_aircraft=cfg.n_aircraft, **cfg.env_kwargs))

    vec = DummyVecEnv([factory for _ in range(cfg.n_envs)])
    vec.seed(cfg.seed)
    return vec


class SB3Centralized:
    """An SB3 (Maskable)PPO model as a controller for :func:`baselines.evaluate.evaluate`."""

    kind = "centralized"

    def __init__(self, model, masked: bool, name: str = "ppo"):
        self.model = model
        self.masked = masked
        self.name = name

    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        if self.masked:
            a, _ = self.model.predict(obs, deterministic=True, action_masks=masks)
        else:
            a, _ = self.model.predict(obs, deterministic=True)
        return a


def _algo(masked: bool):
    if masked:
        from sb3_contrib import MaskablePPO

        return MaskablePPO
    from stable_baselines3 import PPO

    return PPO


def train_centralized(
    cfg: CentralizedConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress_bar: bool = True,
    verbose: int = 0,
) -> dict:
    """Train; writes ``final_model.zip``, ``best_model.zip``, ``card.json``,
    ``evaluations.csv``, ``progress.csv``, TensorBoard events and checkpoints
    into ``out_dir``. Returns the card."""
    import torch
    from stable_baselines3.common.logger import configure

    set_torch_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    algo = _algo(cfg.masked)
    vec = make_vec_env(cfg)
    ckpt = latest_checkpoint(out) if resume else None
    if resume and ckpt is None:
        raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'}")
    if ckpt is not None:
        model = algo.load(ckpt, env=vec, device="cpu")
        prior = read_card(out / "card.json") if (out / "card.json").exists() else {}
        wall_before = float(prior.get("wall_time_s", 0.0))
    else:
        model = algo(
            "MlpPolicy",
            vec,
            learning_rate=cfg.learning_rate,
            n_steps=cfg.n_steps,
            batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs,
            gamma=cfg.gamma,
            gae_lambda=cfg.gae_lambda,
            clip_range=cfg.clip_range,
            vf_coef=cfg.vf_coef,
            ent_coef=cfg.ent_coef,
            policy_kwargs=dict(
                net_arch=dict(pi=list(cfg.net_arch), vf=list(cfg.net_arch)),
                activation_fn=torch.nn.Tanh,
                ortho_init=True,
            ),
            seed=cfg.seed,
            device="cpu",
            verbose=verbose,
        )
        wall_before = 0.0
    model.set_logger(configure(str(out), ["csv", "tensorboard"]))
    scen = sample_scenarios(EVAL_SEED, cfg.eval_episodes, model.get_env().envs[0].unwrapped.traffic)
    cb = TrainEvalCallback(
        lambda m: SB3Centralized(m, cfg.masked),
        scen,
        out,
        eval_freq=cfg.eval_freq,
        checkpoint_freq=cfg.checkpoint_freq,
        env_kwargs=cfg.env_kwargs,
    )
    card = {
        "kind": "centralized",
        "algorithm": "MaskablePPO" if cfg.masked else "PPO",
        "env_id": "uam/Merge-v0",
        "n_aircraft": cfg.n_aircraft,
        "observation_shape": [3 * cfg.n_aircraft],
        "n_actions": 2 * cfg.n_aircraft + 1,
        "recipe": asdict(cfg),
        "status": "training",
    }
    write_card(out / "card.json", {**card, "wall_time_s": wall_before})
    t0 = time.time()
    start_steps = model.num_timesteps
    remaining = cfg.total_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(
            total_timesteps=remaining,
            callback=cb,
            reset_num_timesteps=False,
            progress_bar=progress_bar,
        )
    wall = time.time() - t0
    model.save(out / "final_model")
    if not (out / "best_model.zip").exists():
        model.save(out / "best_model")
    steps_done = model.num_timesteps - start_steps
    card.update(
        status="done",
        timesteps=int(model.num_timesteps),
        wall_time_s=round(wall_before + wall, 1),
        steps_per_s=round(steps_done / wall, 1) if wall > 0 else None,
        best_eval_mean_return=float(cb.best_return),
        first_step_eval_success_99=cb.first_99,
        resumed_from=str(ckpt) if ckpt is not None else None,
    )
    write_card(out / "card.json", card)
    return card


def load_centralized(path: str | Path, n_aircraft: int | None = None) -> SB3Centralized:
    """Load a shipped or trained centralized policy (``.zip`` with ``.json`` card beside it).

    Raises ``ValueError`` if the policy was trained for another aircraft count
    or observation layout than ``n_aircraft`` (default: the card's).
    """
    set_torch_threads(1)
    p = Path(path)
    zip_path = p if p.suffix == ".zip" else p.with_suffix(".zip")
    card_path = zip_path.with_suffix(".json")
    card = read_card(card_path) if card_path.exists() else read_card(zip_path.parent / "card.json")
    check(card.get("kind") == "centralized", f"policy card {card_path}", "kind 'centralized'", card.get("kind"))
    masked = card["algorithm"] == "MaskablePPO"
    model = _algo(masked).load(zip_path, device="cpu")
    n = n_aircraft if n_aircraft is not None else card["n_aircraft"]
    want = (3 * n,)
    got = tuple(model.observation_space.shape)
    check(
        got == want and model.action_space.n == 2 * n + 1,
        f"policy {zip_path.name}",
        f"trained for N = {n} aircraft (observation {want}, {2 * n + 1} actions)",
        f"observation {got}, {model.action_space.n} actions (N = {got[0] // 3})",
    )
    return SB3Centralized(model, masked, name=zip_path.stem)
