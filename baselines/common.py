"""What the centralized and decentralized trainers share: evaluation during
training, checkpoints, resuming, policy cards."""

from __future__ import annotations

import csv
import json
import os
import re
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from baselines.evaluate import evaluate
from uam.metrics import summarize
from uam.scenario import Scenario

__all__ = [
    "TrainEvalCallback",
    "latest_checkpoint",
    "write_card",
    "read_card",
    "EVAL_COLUMNS",
    "set_torch_threads",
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


def cpu_count() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
