"""A training run's folder, the same for every trainer (PPO and DAgger): checkpoints, atomic
saves, ``evaluations.csv`` with the best model and the first step at the paper's success
rate, a clean stop on Ctrl-C, and the end of a run (final model, card).

No torch or SB3 at import: a model is anything with SB3's ``save``.
"""

from __future__ import annotations

import csv
import os
import re
import signal
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uam_baselines.learn.config import EVAL_COLUMNS, TARGET
from uam_baselines.policies.cards import RUN_CARD, write_card
from uam_baselines.signals import SignalScope

__all__ = [
    "save_atomic",
    "checkpoint_path",
    "checkpoints",
    "evaluation_row",
    "EvaluationLog",
    "SaveAndStop",
    "finish_run",
]


def save_atomic(model, path: Path) -> Path:
    """``model.save`` (an SB3 model, or anything that saves itself to an open file: DAgger's data
    set) into a temporary file beside ``path``, then rename: a reader (or a crash) never sees a
    half-written file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        model.save(f)
    os.replace(tmp, path)
    return path


def checkpoint_path(out_dir: Path, timesteps: int) -> Path:
    """The run's checkpoint at ``timesteps``: ``checkpoints/ckpt_<timesteps>_steps.zip``."""
    return Path(out_dir) / "checkpoints" / f"ckpt_{timesteps}_steps.zip"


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


def evaluation_row(timesteps: int, wall_time: float, train_time: float, summary: dict) -> dict:
    """One evaluation's row of :data:`uam_baselines.learn.config.EVAL_COLUMNS` (times rounded to
    0.01 s) from a summary of :func:`uam.metrics.summarize`'s figures."""
    return {
        "timesteps": timesteps,
        "wall_time": round(wall_time, 2),
        "train_time": round(train_time, 2),
        "success_rate": summary["success_rate"],
        "mean_return": summary["mean_return"],
        "mean_length": summary["mean_length"],
        "mean_crossing_time": summary["mean_crossing_time"],
        "invalid_share": summary["invalid_share"],
        "commands_per_aircraft": summary["commands_per_aircraft"],
    }


class EvaluationLog:
    """``evaluations.csv`` of a run, the best model by mean return (``best_model.zip``) and the
    first evaluation at the paper's success rate (:data:`uam_baselines.learn.config.TARGET`)."""

    def __init__(self, out_dir: Path, columns: Sequence[str] = EVAL_COLUMNS):
        self.out_dir = Path(out_dir)
        self.path = self.out_dir / "evaluations.csv"
        self.columns = list(columns)
        self.best_return = -np.inf
        self.first_99: int | None = None

    def start(self, keep: Callable[[dict], bool] | None = None) -> list[dict]:
        """Begin the file: the rows already there that ``keep`` accepts stay (a resumed run
        continues its record; ``None``: none stay), and the best return and first step at the
        target are taken from them. Returns the rows kept."""
        rows: list[dict] = []
        if keep is not None and self.path.exists():
            with open(self.path) as f:
                rows = [r for r in csv.DictReader(f) if keep(r)]
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=self.columns)
            w.writeheader()
            w.writerows(rows)
        self.best_return = max((float(r["mean_return"]) for r in rows), default=-np.inf)
        self.first_99 = next((int(r["timesteps"]) for r in rows if float(r["success_rate"]) >= TARGET), None)
        return rows

    def record(self, row: dict, model) -> None:
        """Append ``row``; note its step if it is the first at the target; save ``model`` as
        ``best_model.zip`` if its mean return is the best so far."""
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, fieldnames=self.columns).writerow(row)
        if row["success_rate"] >= TARGET and self.first_99 is None:
            self.first_99 = int(row["timesteps"])
        if row["mean_return"] > self.best_return:
            self.best_return = row["mean_return"]
            save_atomic(model, self.out_dir / "best_model.zip")


class SaveAndStop(SignalScope):
    """While training: the first SIGINT/SIGTERM asks the trainer to save and stop at the next step
    (``on_first(signum)``, and ``say`` is told); a second raises KeyboardInterrupt at once."""

    def __init__(self, say: Callable[[str], None] | None = None, on_first: Callable[[int], None] | None = None):
        super().__init__()
        self.say, self.on_first = say, on_first

    def first(self, signum: int) -> None:
        if self.on_first is not None:
            self.on_first(signum)
        if self.say:
            self.say(f"\n{signal.Signals(signum).name}: saving at the next step (again to abort without saving)")


def finish_run(model, out_dir: Path, card: dict, interrupted: bool, **fields: Any) -> Path | None:
    """The end of a run: a checkpoint if it was interrupted, ``final_model.zip``, ``best_model.zip``
    if no evaluation saved one, and the card with ``status`` (``"done"`` or ``"interrupted"``)
    and ``fields``. Returns the checkpoint saved, if any."""
    out = Path(out_dir)
    saved = save_atomic(model, checkpoint_path(out, model.num_timesteps)) if interrupted else None
    save_atomic(model, out / "final_model.zip")
    if not (out / "best_model.zip").exists():
        save_atomic(model, out / "best_model.zip")
    card.update(status="interrupted" if interrupted else "done", **fields)
    write_card(out / RUN_CARD, card)
    return saved
