"""Train Brittain-style decentralized shared-parameter PPO over the ParallelEnv.

uam-train-decentralized --variant d2ma --out runs/d2ma
uam-train-decentralized --variant d2mav-a --out runs/d2mava
uam-train-decentralized --variant d2ma --team-reward --out runs/d2ma_team
uam-train-decentralized --variant d2ma --out runs/d2ma --resume
uam-train-decentralized --variant d2ma --out runs/d2ma_l10 --inter-arrival-mean 10
uam-train-decentralized --variant d2ma --out runs/d2ma5 --seeds 0 1 2 3 4 --backend ray

Ctrl-C (or SIGTERM) saves a checkpoint, final_model.zip and card.json (status
"interrupted") and exits with status 130 (143); --resume continues the run
(with --seeds: every seed not done yet).
"""

from __future__ import annotations

from uam_baselines.cli import training_parser
from uam_baselines.learn.ppo_decentralized import DecentralizedConfig, train_decentralized
from uam_baselines.learn.seeds import train_command
from uam_baselines.signals import cli_main

KEYS = ("status", "variant", "timesteps", "wall_time_s", "steps_per_s", "best_eval_mean_return", "empty_slot_share")


@cli_main
def main(argv=None) -> None:
    p, a, cfg = training_parser(__doc__, DecentralizedConfig, argv)
    train_command(train_decentralized, a, cfg, KEYS)


if __name__ == "__main__":
    main()
