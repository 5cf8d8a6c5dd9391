"""Train the paper's centralized PPO controller (or its masked variant).

uam-train-centralized --out runs/ppo --seed 0
uam-train-centralized --out runs/ppo_masked --masked
uam-train-centralized --out runs/fast --recipe fast --masked   # batched core: 99 % in minutes
uam-train-centralized --out runs/ppo --resume      # continue from the newest checkpoint
uam-train-centralized --out runs/ppo_fig2 --preset figure2 --inter-arrival-mean 10
uam-train-centralized --out runs/ppo5 --seeds 0 1 2 3 4                 # runs/ppo5/seed_<s>/, seeds.json
uam-train-centralized --out runs/ppo5 --seeds 0 1 2 3 4 --backend ray   # one Ray task per seed

Ctrl-C (or SIGTERM) saves a checkpoint, final_model.zip and card.json (status
"interrupted") and exits with status 130 (143); --resume continues the run
(with --seeds: every seed not done yet).
"""

from __future__ import annotations

from uam_baselines.cli import training_parser
from uam_baselines.learn.ppo_centralized import CentralizedConfig, train_centralized
from uam_baselines.learn.seeds import train_command
from uam_baselines.signals import cli_main

KEYS = ("status", "algorithm", "timesteps", "wall_time_s", "steps_per_s", "best_eval_mean_return")


@cli_main
def main(argv=None) -> None:
    p, a, cfg = training_parser(__doc__, CentralizedConfig, argv)
    train_command(train_centralized, a, cfg, KEYS)


if __name__ == "__main__":
    main()
