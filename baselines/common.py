"""What the centralized and decentralized trainers share: evaluation during
training, checkpoints, resuming, policy cards."""

from __future__ import annotations

import csv
import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from uam_baselines.evaluate import evaluate

from uam.metrics import summarize
from uam.params import check
from uam.scenario import Scenario

__all__ = [
    "TrainEvalCallback",
    "latest_checkpoint",
    "write_card",
    "read_card",
    "EVAL_COLUMNS",
    "set_torch_threads",
    "PPOConfig",
    "add_ppo_args",
    "ppo_args",
    "run_training",
]

EVAL_COLUMNS = [
    "timesteps",
    "wall_time",
    "success_rate",
    "mean_return",
    "mean_length",
    "mean_crossing_time",
    "invalid_share",
    "commands_per_aircraft",
]


def set_torch_threads(n: int = 1) -> None:
    """Small MLPs run fastest on one thread on this kind of machine."""
    import torch

    torch.set_num_threads(n)


class TrainEvalCallback(BaseCallback):
    """Every ``eval_freq`` steps: fly the current policy (deterministic) over
    fixed seeded scenarios, log the figures (TensorBoard/CSV through SB3's logger,
    and ``evaluations.csv``), keep the best model by mean return, and write a
    checkpoint every ``checkpoint_freq`` steps."""

    def __init__(
        self,
        make_controller: Callable[[Any], Any],
        scenarios: list[Scenario],
        out_dir: Path,
        eval_freq: int,
        checkpoint_freq: int,
        env_kwargs: dict | None = None,
        verbose: int = 0,
    ):
        super().__init__(verbose)
        self.make_controller = make_controller
        self.scenarios = scenarios
        self.out_dir = Path(out_dir)
        self.eval_freq = eval_freq
        self.checkpoint_freq = checkpoint_freq
        self.env_kwargs = env_kwargs or {}
        self.best_return = -np.inf
        self.first_99: int | None = None
        self._next_eval = 0
        self._next_ckpt = 0
        self._t0 = time.time()

    def _on_training_start(self) -> None:
        self.csv_path = self.out_dir / "evaluations.csv"
        if self.csv_path.exists():  # resumed run: continue the record
            with open(self.csv_path) as f:
                rows = list(csv.DictReader(f))
            rows = [r for r in rows if int(r["timesteps"]) <= self.num_timesteps]
            with open(self.csv_path, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=EVAL_COLUMNS)
                w.writeheader()
                w.writerows(rows)
            if rows:
                self.best_return = max(float(r["mean_return"]) for r in rows)
                hit = [int(r["timesteps"]) for r in rows if float(r["success_rate"]) >= 0.99]
                self.first_99 = hit[0] if hit else None
                self._t0 = time.time() - float(rows[-1]["wall_time"])
        else:
            with open(self.csv_path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=EVAL_COLUMNS).writeheader()
        self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        self._next_ckpt = (self.num_timesteps // self.checkpoint_freq + 1) * self.checkpoint_freq

    def _on_step(self) -> bool:
        if self.num_timesteps >= self._next_eval:
            self._next_eval += self.eval_freq
            self.run_eval()
        if self.num_timesteps >= self._next_ckpt:
            self._next_ckpt += self.checkpoint_freq
            self.save_checkpoint()
        return True

    def run_eval(self) -> dict:
        recs = evaluate(self.make_controller(self.model), self.scenarios, self.env_kwargs, batch=len(self.scenarios))
        s = summarize(recs)
        row = {
            "timesteps": self.num_timesteps,
            "wall_time": round(time.time() - self._t0, 2),
            "success_rate": s["success_rate"],
            "mean_return": s["mean_return"],
            "mean_length": s["mean_length"],
            "mean_crossing_time": s["mean_crossing_time"],
            "invalid_share": s["invalid_share"],
            "commands_per_aircraft": s["commands_per_aircraft"],
        }
        with open(self.csv_path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=EVAL_COLUMNS).writerow(row)
        for k in EVAL_COLUMNS[2:]:
            self.logger.record(f"eval/{k}", row[k])
        if s["success_rate"] >= 0.99 and self.first_99 is None:
            self.first_99 = self.num_timesteps
        if s["mean_return"] > self.best_return:
            self.best_return = s["mean_return"]
            self.model.save(self.out_dir / "best_model")
        return row

    def save_checkpoint(self) -> None:
        d = self.out_dir / "checkpoints"
        d.mkdir(parents=True, exist_ok=True)
        self.model.save(d / f"ckpt_{self.num_timesteps}_steps")


def latest_checkpoint(out_dir: Path) -> Path | None:
    d = Path(out_dir) / "checkpoints"
    if not d.is_dir():
        return None
    found = []
    for p in d.glob("ckpt_*_steps.zip"):
        m = re.match(r"ckpt_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return max(found)[1] if found else None


def write_card(path: Path, card: dict) -> None:
    Path(path).write_text(json.dumps(card, indent=2, default=_json_default) + "\n")


def read_card(path: Path) -> dict:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy card {p} not found (every shipped policy has one beside its .zip)")
    return json.loads(p.read_text())


def policy_card(path: str | Path, kind: str) -> tuple[Path, dict]:
    """The ``.zip`` of a policy and its card (``<name>.json`` beside it, else the
    run's ``card.json``), checked to be of ``kind``."""
    set_torch_threads(1)
    p = Path(path)
    zip_path = p if p.suffix == ".zip" else p.with_suffix(".zip")
    card_path = zip_path.with_suffix(".json")
    card = read_card(card_path) if card_path.exists() else read_card(zip_path.parent / "card.json")
    check(card.get("kind") == kind, f"policy card {card_path}", f"kind {kind!r}", card.get("kind"))
    return zip_path, card


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (tuple, set)):
        return list(o)
    if isinstance(o, Path):
        return str(o)
    return str(o)


@dataclass
class PPOConfig:
    """What every PPO recipe here shares (defaults: the paper's Table 1)."""

    total_timesteps: int = 3_000_000
    """Transitions collected over all envs."""
    seed: int = 0
    """Seeds the network, the PPO sampling and the training traffic."""
    n_aircraft: int = 10
    learning_rate: float = 3e-4
    n_steps: int = 2048
    """Rollout length per env."""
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
    """Transitions between evaluations."""
    eval_episodes: int = 100
    checkpoint_freq: int = 50_000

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
        for name in self.INT_FIELDS:
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 1, f"{n}.{name}", "an integer >= 1", v)
        check(0 < self.gamma <= 1, f"{n}.gamma", "in (0, 1]", self.gamma)
        check(0 <= self.gae_lambda <= 1, f"{n}.gae_lambda", "in [0, 1]", self.gae_lambda)
        check(self.learning_rate > 0, f"{n}.learning_rate", "> 0", self.learning_rate)
        check(self.clip_range > 0, f"{n}.clip_range", "> 0", self.clip_range)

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


def add_ppo_args(p, d: PPOConfig) -> None:
    """Command-line flags for the shared PPO recipe, defaults from ``d``."""
    p.add_argument("--out", required=True, help="output folder (models, logs, checkpoints, card)")
    p.add_argument("--steps", type=int, default=d.total_timesteps, help="total transitions")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--n-aircraft", type=int, default=d.n_aircraft)
    p.add_argument("--lr", type=float, default=d.learning_rate)
    p.add_argument("--n-steps", type=int, default=d.n_steps, help="rollout length per env")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--n-epochs", type=int, default=d.n_epochs)
    p.add_argument("--gamma", type=float, default=d.gamma)
    p.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
    p.add_argument("--clip", type=float, default=d.clip_range)
    p.add_argument("--vf-coef", type=float, default=d.vf_coef)
    p.add_argument("--ent-coef", type=float, default=d.ent_coef)
    p.add_argument("--eval-freq", type=int, default=d.eval_freq, help="transitions between evaluations")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--checkpoint-freq", type=int, default=d.checkpoint_freq)
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def ppo_args(a) -> dict[str, Any]:
    """The :class:`PPOConfig` fields from flags added by :func:`add_ppo_args`."""
    return dict(
        total_timesteps=a.steps,
        seed=a.seed,
        n_aircraft=a.n_aircraft,
        learning_rate=a.lr,
        n_steps=a.n_steps,
        batch_size=a.batch_size,
        n_epochs=a.n_epochs,
        gamma=a.gamma,
        gae_lambda=a.gae_lambda,
        clip_range=a.clip,
        vf_coef=a.vf_coef,
        ent_coef=a.ent_coef,
        eval_freq=a.eval_freq,
        eval_episodes=a.eval_episodes,
        checkpoint_freq=a.checkpoint_freq,
    )


def run_training(
    cfg: PPOConfig,
    out_dir: str | Path,
    algo,
    vec,
    policy_kwargs: dict[str, Any],
    make_controller: Callable[[Any], Any],
    scenarios: list[Scenario],
    card: dict,
    resume: bool,
    progress_bar: bool,
    verbose: int = 0,
    env_kwargs: dict | None = None,
) -> tuple[dict, Any]:
    """Create (or resume) a model, learn with evaluation and checkpoints, write the card.

    Writes ``final_model.zip``, ``best_model.zip``, ``card.json``, ``evaluations.csv``,
    ``progress.csv``, TensorBoard events and ``checkpoints/`` into ``out_dir``.
    """
    from dataclasses import asdict

    from stable_baselines3.common.logger import configure

    set_torch_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = latest_checkpoint(out) if resume else None
    if resume and ckpt is None:
        raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'}")
    wall_before = 0.0
    if ckpt is not None:
        model = algo.load(ckpt, env=vec, device="cpu")
        if (out / "card.json").exists():
            wall_before = float(read_card(out / "card.json").get("wall_time_s", 0.0))
    else:
        kw = cfg.ppo_kwargs()
        kw["policy_kwargs"].update(policy_kwargs)
        model = algo("MlpPolicy", vec, verbose=verbose, **kw)
    if ckpt is not None and (out / "progress.csv").exists():
        # SB3's CSV logger starts a fresh file: keep the interrupted run's log beside it
        (out / "progress.csv").rename(out / f"progress_until_{model.num_timesteps}.csv")
    model.set_logger(configure(str(out), ["csv", "tensorboard"]))
    cb = TrainEvalCallback(
        make_controller,
        scenarios,
        out,
        eval_freq=cfg.eval_freq,
        checkpoint_freq=cfg.checkpoint_freq,
        env_kwargs=env_kwargs,
    )
    card = {**card, "recipe": asdict(cfg), "status": "training"}
    write_card(out / "card.json", {**card, "wall_time_s": wall_before})
    t0 = time.time()
    start = model.num_timesteps
    remaining = cfg.total_timesteps - model.num_timesteps
    if remaining > 0:
        model.learn(total_timesteps=remaining, callback=cb, reset_num_timesteps=False, progress_bar=progress_bar)
    wall = time.time() - t0
    model.save(out / "final_model")
    if not (out / "best_model.zip").exists():
        model.save(out / "best_model")
    card.update(
        status="done",
        timesteps=int(model.num_timesteps),
        wall_time_s=round(wall_before + wall, 1),
        steps_per_s=round((model.num_timesteps - start) / wall, 1) if wall > 0 else None,
        best_eval_mean_return=float(cb.best_return),
        first_step_eval_success_99=cb.first_99,
        resumed_from=str(ckpt) if ckpt is not None else None,
    )
    write_card(out / "card.json", card)
    return card, model
