"""What the centralized and decentralized trainers share: evaluation during
training, checkpoints, resuming, policy cards."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import signal
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from uam_baselines import paper
from uam_baselines.cli import SignalScope
from uam_baselines.evaluate import evaluate

from uam.metrics import summarize
from uam.params import TrafficParams, check
from uam.scenario import Scenario

__all__ = [
    "TrainEvalCallback",
    "write_card",
    "read_card",
    "EVAL_COLUMNS",
    "set_torch_threads",
    "PPOConfig",
    "checkpoints",
    "save_atomic",
    "run_training",
]

TARGET = paper.value("ppo_success_rate")
"""The paper's success rate (99 %): the card's ``first_step_eval_success_99`` is the first evaluation at it."""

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
        stop_at_success: float = 0.0,
    ):
        super().__init__(verbose)
        self.stop_at_success = stop_at_success
        self.reached: bool = False
        """An evaluation reached ``stop_at_success``: training ends."""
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
        self._eval_s = 0.0  # seconds spent evaluating (wall_time - train_time)
        self.stop_signal: int | None = None
        """Set by run_training's SIGINT/SIGTERM handler: stop at the next step."""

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
                hit = [int(r["timesteps"]) for r in rows if float(r["success_rate"]) >= TARGET]
                self.first_99 = hit[0] if hit else None
                self._t0 = time.time() - float(rows[-1]["wall_time"])
                last = rows[-1].get("train_time")
                self._eval_s = float(rows[-1]["wall_time"]) - float(last) if last else 0.0
        else:
            with open(self.csv_path, "w", newline="") as f:
                csv.DictWriter(f, fieldnames=EVAL_COLUMNS).writeheader()
        self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        self._next_ckpt = (self.num_timesteps // self.checkpoint_freq + 1) * self.checkpoint_freq

    def _on_step(self) -> bool:
        if self.stop_signal is not None:
            return False  # SB3 ends learn() cleanly; run_training saves and reports
        if self.num_timesteps >= self._next_eval:
            self._next_eval += self.eval_freq
            row = self.run_eval()
            if 0 < self.stop_at_success <= row["success_rate"]:
                self.reached = True
                return False
        if self.num_timesteps >= self._next_ckpt:
            self._next_ckpt += self.checkpoint_freq
            self.save_checkpoint()
        return True

    def run_eval(self) -> dict:
        t = time.time()
        recs = evaluate(self.make_controller(self.model), self.scenarios, self.env_kwargs, batch=len(self.scenarios))
        s = summarize(recs)
        self._eval_s += time.time() - t
        row = {
            "timesteps": self.num_timesteps,
            "wall_time": round(time.time() - self._t0, 2),
            "train_time": round(time.time() - self._t0 - self._eval_s, 2),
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
        if s["success_rate"] >= TARGET and self.first_99 is None:
            self.first_99 = self.num_timesteps
        if s["mean_return"] > self.best_return:
            self.best_return = s["mean_return"]
            save_atomic(self.model, self.out_dir / "best_model.zip")
        return row

    def save_checkpoint(self) -> Path:
        return save_atomic(self.model, self.out_dir / "checkpoints" / f"ckpt_{self.num_timesteps}_steps.zip")


def save_atomic(model, path: Path) -> Path:
    """``model.save`` into a temporary file beside ``path``, then rename: a reader
    (or a crash) never sees a half-written zip."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        model.save(f)
    os.replace(tmp, path)
    return path


def checkpoints(out_dir: Path) -> list[Path]:
    """The run's checkpoints, newest first."""
    d = Path(out_dir) / "checkpoints"
    if not d.is_dir():
        return []
    found = []
    for p in d.glob("ckpt_*_steps.zip"):
        m = re.fullmatch(r"ckpt_(\d+)_steps\.zip", p.name)
        if m:
            found.append((int(m.group(1)), p))
    return [p for _, p in sorted(found, reverse=True)]


def _strict(o):
    """JSON has no NaN or infinity: write them as null."""
    if isinstance(o, float) and not math.isfinite(o):
        return None
    if isinstance(o, dict):
        return {k: _strict(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_strict(v) for v in o]
    return o


def write_card(path: Path, card: dict) -> None:
    """Write a card as strict JSON (non-finite numbers become null), atomically."""
    path = Path(path)
    text = json.dumps(_strict(json.loads(json.dumps(card, default=_json_default))), indent=2, allow_nan=False)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)


def read_card(path: Path) -> dict:
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"policy card {p} not found (every shipped policy has one beside its .zip)")
    return json.loads(p.read_text())


# moved to policy_io (policy files are loaded as data there); re-exported for old imports
from uam_baselines.policy_io import policy_card  # noqa: E402, F401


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


def _opt(default, help: str, **meta):
    """A config field that is also a command-line flag (see :func:`uam_baselines.cli.add_config_args`)."""
    if isinstance(default, (list, dict)):
        return field(default_factory=lambda: type(default)(default), metadata={"help": help, **meta})
    return field(default=default, metadata={"help": help, **meta})


def _like(base: type, name: str, default):
    """The field ``name`` of config ``base`` (its help and flag) with another default."""
    return _opt(default, **base.__dataclass_fields__[name].metadata)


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

    total_timesteps: int = _opt(3_000_000, "total transitions collected over all envs", flag="--steps")
    seed: int = _opt(0, "seeds the network, the PPO sampling and the training traffic (>= 0)")
    n_aircraft: int = _opt(10, "aircraft per episode (N)")
    learning_rate: float = _opt(3e-4, "Adam learning rate", flag="--lr")
    n_steps: int = _opt(2048, "rollout length per env")
    batch_size: int = _opt(64, "minibatch size")
    n_epochs: int = _opt(10, "epochs per rollout")
    gamma: float = _opt(0.99, "discount factor, in (0, 1]")
    gae_lambda: float = _opt(0.95, "GAE lambda, in [0, 1]")
    clip_range: float = _opt(0.2, "PPO clip range (> 0)", flag="--clip")
    vf_coef: float = _opt(0.5, "value-loss weight")
    ent_coef: float = _opt(0.0, "entropy bonus weight")
    net_arch: list[int] = _opt([64, 64], "hidden layers of the separate actor and critic (tanh, orthogonal init)")
    eval_freq: int = _opt(10_000, "transitions between evaluations (the best model is kept by mean return)")
    eval_episodes: int = _opt(100, "fixed seeded episodes per evaluation")
    checkpoint_freq: int = _opt(
        50_000,
        "transitions between checkpoints (50,000 is ~25 s of training here); "
        "Ctrl-C also saves one, and --resume continues from the newest that loads",
    )
    stop_at_success: float = _opt(
        0.0,
        "end training at the first evaluation with at least this success rate (0 = train all --steps)",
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
    say: Callable[[str], None] | None = None,
    init_state: dict | None = None,
) -> tuple[dict, Any]:
    """Create (or resume) a model, learn with evaluation and checkpoints, write the card.

    Writes ``final_model.zip``, ``best_model.zip``, ``card.json``, ``evaluations.csv``,
    ``progress.csv``, TensorBoard events and ``checkpoints/`` into ``out_dir``.

    ``resume=True`` continues from the newest checkpoint that loads (a truncated
    one is skipped), loading only data (weights, optimizer state, step count; see
    :func:`uam_baselines.policy_io.load_model_for_resume`); without any checkpoint
    it raises ``FileNotFoundError`` and creates nothing. SIGINT or SIGTERM during
    learning stops at the next step, saves a checkpoint, ``final_model.zip`` and
    the card with ``"status": "interrupted"``, and returns normally (a second
    signal aborts at once). ``wall_time_s`` adds up over resumed segments.
    ``say`` (e.g. ``print``) is told where the files go. ``init_state``: the policy's
    starting weights (a state dict of the same network) for a fresh run.
    """
    from dataclasses import asdict

    from stable_baselines3.common.logger import configure

    set_torch_threads(1)
    out = Path(out_dir)
    kw = cfg.ppo_kwargs()
    kw["policy_kwargs"].update(policy_kwargs)
    model, ckpt = None, None
    if resume:
        from uam_baselines.policy_io import load_model_for_resume

        found = checkpoints(out)
        if not found:
            raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'}")
        old = read_card(out / "card.json") if (out / "card.json").exists() else {}
        for ckpt in found:
            try:
                model = load_model_for_resume(algo, ckpt, old, vec, kw)
                break
            except ValueError as e:
                if say:
                    say(f"skipping checkpoint {ckpt}: {e}")
        if model is None:
            raise FileNotFoundError(f"--resume: no checkpoint under {out / 'checkpoints'} loads")
        wall_before = float(old.get("wall_time_s") or 0.0)
    else:
        out.mkdir(parents=True, exist_ok=True)
        model = algo("MlpPolicy", vec, verbose=verbose, **kw)
        if init_state is not None:
            model.policy.load_state_dict(init_state)
        wall_before = 0.0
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
        stop_at_success=cfg.stop_at_success,
    )
    card = {**card, "recipe": asdict(cfg), "status": "training"}
    write_card(out / "card.json", {**card, "timesteps": int(model.num_timesteps), "wall_time_s": wall_before})
    if say:
        say(
            f"training into {out}/ from step {model.num_timesteps:,} to {cfg.total_timesteps:,}"
            + (f" (resumed from {ckpt.name})" if ckpt is not None else "")
            + f": card.json, evaluations.csv every {cfg.eval_freq:,} steps, best_model.zip, "
            f"checkpoints/ every {cfg.checkpoint_freq:,} steps, final_model.zip; Ctrl-C saves and stops"
        )
    t0 = time.time()
    start = model.num_timesteps
    remaining = cfg.total_timesteps - model.num_timesteps
    if remaining > 0:
        with _stop_on_signals(cb, say):
            model.learn(total_timesteps=remaining, callback=cb, reset_num_timesteps=False, progress_bar=progress_bar)
    wall = time.time() - t0
    interrupted = cb.stop_signal is not None
    saved = cb.save_checkpoint() if interrupted else None
    save_atomic(model, out / "final_model.zip")
    if not (out / "best_model.zip").exists():
        save_atomic(model, out / "best_model.zip")
    card.update(
        status="interrupted" if interrupted else "done",
        timesteps=int(model.num_timesteps),
        wall_time_s=round(wall_before + wall, 1),
        steps_per_s=round((model.num_timesteps - start) / wall, 1) if wall > 0 else None,
        best_eval_mean_return=float(cb.best_return),
        first_step_eval_success_99=cb.first_99,
        resumed_from=str(ckpt) if ckpt is not None else None,
        interrupted_by=signal.Signals(cb.stop_signal).name if interrupted else None,
        stopped_at_success=cb.reached,
    )
    write_card(out / "card.json", card)
    if interrupted and say:
        say(
            f"interrupted at step {model.num_timesteps:,}: saved {saved}, {out / 'final_model.zip'} and "
            f"{out / 'card.json'} (status 'interrupted'); continue with the same command and --resume"
        )
    return card, model


class _stop_on_signals(SignalScope):
    """While learning, SIGINT/SIGTERM ask the callback to stop at the next step;
    a second signal raises KeyboardInterrupt at once."""

    def __init__(self, cb: TrainEvalCallback, say: Callable[[str], None] | None):
        super().__init__()
        self.cb, self.say = cb, say

    def first(self, signum: int) -> None:
        self.cb.stop_signal = signum
        if self.say:
            self.say(f"\n{signal.Signals(signum).name}: saving at the next step (again to abort without saving)")
