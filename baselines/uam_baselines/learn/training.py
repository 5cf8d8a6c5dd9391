"""The one PPO training loop the centralized and decentralized trainers share: evaluation during
training, checkpoints, resuming, the card (the run folder's files: :mod:`uam_baselines.learn.runs`,
which DAgger, :mod:`uam_baselines.learn.imitation`, shares too)."""

from __future__ import annotations

import signal
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import configure

from uam.metrics import summarize
from uam.scenario import Scenario
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.learn.config import EVAL_COLUMNS, PPOConfig
from uam_baselines.learn.runs import (
    EvaluationLog,
    SaveAndStop,
    checkpoint_path,
    checkpoints,
    evaluation_row,
    finish_run,
    save_atomic,
)
from uam_baselines.policies.cards import read_card, write_card
from uam_baselines.policies.policy_io import load_model_for_resume

__all__ = ["TrainEvalCallback", "set_torch_threads", "run_training"]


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
        confirm_scenarios: list[Scenario] | None = None,
    ):
        super().__init__(verbose)
        self.stop_at_success = stop_at_success
        self.confirm_scenarios = confirm_scenarios
        self.reached: bool = False
        """An evaluation reached ``stop_at_success``, confirmed on ``confirm_scenarios``: training ends."""
        self.confirmations: list[dict] = []
        """Each stop candidate: its step, and its success on the confirmation set."""
        self.make_controller = make_controller
        self.scenarios = scenarios
        self.out_dir = Path(out_dir)
        self.eval_freq = eval_freq
        self.checkpoint_freq = checkpoint_freq
        self.env_kwargs = env_kwargs or {}
        self.log = EvaluationLog(self.out_dir)
        self._next_eval = 0
        self._next_ckpt = 0
        self._t0 = time.time()
        self._eval_s = 0.0  # seconds spent evaluating (wall_time - train_time)
        self.stop_signal: int | None = None
        """Set by run_training's SIGINT/SIGTERM handler: stop at the next step."""

    @property
    def best_return(self) -> float:
        return self.log.best_return

    @property
    def first_99(self) -> int | None:
        return self.log.first_99

    def _on_training_start(self) -> None:
        # a resumed run continues its record up to the checkpoint's step
        rows = self.log.start(keep=lambda r: int(r["timesteps"]) <= self.num_timesteps)
        if rows:
            self._t0 = time.time() - float(rows[-1]["wall_time"])
            last = rows[-1].get("train_time")
            self._eval_s = float(rows[-1]["wall_time"]) - float(last) if last else 0.0
        self._next_eval = (self.num_timesteps // self.eval_freq + 1) * self.eval_freq
        self._next_ckpt = (self.num_timesteps // self.checkpoint_freq + 1) * self.checkpoint_freq

    def _on_step(self) -> bool:
        if self.stop_signal is not None:
            return False  # SB3 ends learn() cleanly; run_training saves and reports
        if self.num_timesteps >= self._next_eval:
            self._next_eval += self.eval_freq
            row = self.run_eval()
            if 0 < self.stop_at_success <= row["success_rate"] and self.confirmed():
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
        wall = time.time() - self._t0
        row = evaluation_row(self.num_timesteps, wall, wall - self._eval_s, s)
        for k in EVAL_COLUMNS[2:]:
            self.logger.record(f"eval/{k}", row[k])
        self.log.record(row, self.model)
        return row

    def confirmed(self) -> bool:
        """Does the policy that reached ``stop_at_success`` on the evaluation episodes reach it on
        the confirmation episodes too (the stop was chosen on the first set; the second says
        whether it holds elsewhere)? Without a confirmation set, yes."""
        if not self.confirm_scenarios:
            return True
        t = time.time()
        recs = evaluate(self.make_controller(self.model), self.confirm_scenarios, self.env_kwargs,
                        batch=len(self.confirm_scenarios))  # fmt: skip
        self._eval_s += time.time() - t
        rate = float(summarize(recs)["success_rate"])
        self.confirmations.append({"timesteps": int(self.num_timesteps), "success_rate": rate})
        return rate >= self.stop_at_success

    def save_checkpoint(self) -> Path:
        return save_atomic(self.model, checkpoint_path(self.out_dir, self.num_timesteps))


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
    confirm_scenarios: list[Scenario] | None = None,
) -> tuple[dict, Any]:
    """Create (or resume) a model, learn with evaluation and checkpoints, write the card.

    Writes ``final_model.zip``, ``best_model.zip``, ``card.json``, ``evaluations.csv``,
    ``progress.csv``, TensorBoard events and ``checkpoints/`` into ``out_dir``.

    ``resume=True`` continues from the newest checkpoint that loads (a truncated
    one is skipped), loading only data (weights, optimizer state, step count; see
    :func:`uam_baselines.policies.policy_io.load_model_for_resume`); without any checkpoint
    it raises ``FileNotFoundError`` and creates nothing. SIGINT or SIGTERM during
    learning stops at the next step, saves a checkpoint, ``final_model.zip`` and
    the card with ``"status": "interrupted"``, and returns normally (a second
    signal aborts at once). ``wall_time_s`` adds up over resumed segments.
    ``say`` (e.g. ``print``) is told where the files go. ``init_state``: the policy's
    starting weights (a state dict of the same network) for a fresh run.
    """
    set_torch_threads(1)
    out = Path(out_dir)
    kw = cfg.ppo_kwargs()
    kw["policy_kwargs"].update(policy_kwargs)
    model, ckpt = None, None
    if resume:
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
        confirm_scenarios=confirm_scenarios,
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
        with SaveAndStop(say, on_first=lambda signum: setattr(cb, "stop_signal", signum)):
            model.learn(total_timesteps=remaining, callback=cb, reset_num_timesteps=False, progress_bar=progress_bar)
    wall = time.time() - t0
    interrupted = cb.stop_signal is not None
    saved = finish_run(
        model,
        out,
        card,
        interrupted,
        timesteps=int(model.num_timesteps),
        wall_time_s=round(wall_before + wall, 1),
        steps_per_s=round((model.num_timesteps - start) / wall, 1) if wall > 0 else None,
        best_eval_mean_return=float(cb.best_return),
        first_step_eval_success_99=cb.first_99,
        resumed_from=str(ckpt) if ckpt is not None else None,
        interrupted_by=signal.Signals(cb.stop_signal).name if interrupted else None,
        stopped_at_success=cb.reached,
        stop_confirmations=cb.confirmations,
    )
    if interrupted and say:
        say(
            f"interrupted at step {model.num_timesteps:,}: saved {saved}, {out / 'final_model.zip'} and "
            f"{out / 'card.json'} (status 'interrupted'); continue with the same command and --resume"
        )
    return card, model
