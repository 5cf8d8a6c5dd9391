"""Train the paper's centralized PPO controller (or its masked variant).

uam-train-centralized --out runs/ppo --seed 0
uam-train-centralized --out runs/ppo_masked --masked
uam-train-centralized --out runs/ppo --resume      # continue from the newest checkpoint
uam-train-centralized --out runs/ppo_fig2 --preset figure2 --inter-arrival-mean 10

Ctrl-C (or SIGTERM) saves a checkpoint, final_model.zip and card.json (status
"interrupted") and exits with status 130 (143); --resume continues the run.
"""

from __future__ import annotations

import json
import signal

from uam_baselines.centralized import CentralizedConfig, train_centralized
from uam_baselines.cli import cli_main, training_parser


@cli_main
def main(argv=None) -> None:
    p, a, cfg = training_parser(__doc__, CentralizedConfig, argv)
    card = train_centralized(cfg, a.out, resume=a.resume, progress_bar=not a.no_progress, say=print)
    keys = ("status", "algorithm", "timesteps", "wall_time_s", "steps_per_s", "best_eval_mean_return")
    print(json.dumps({k: card.get(k) for k in keys}))
    if card["status"] == "interrupted":
        raise SystemExit(128 + signal.Signals[card["interrupted_by"]])


if __name__ == "__main__":
    main()
