"""Teach a centralized policy a rule by DAgger on the batched core (uam_baselines.learn.imitation).

uam-train-imitation --out runs/dagger --preset randomized            # FCFS-blockage, compliance observation
uam-train-imitation --out runs/dagger --preset randomized --seeds 0 1 2
uam-train-imitation --out runs/dagger_fcfs --expert fcfs --observation paper
uam-train-imitation --out runs/dagger --resume        # continue from the newest round's checkpoint

The result is a MaskablePPO policy file with its card (RUN/best_model.zip): every
command that flies policies takes it, and uam-train-centralized --init-from fine-tunes it
with PPO. Ctrl-C (or SIGTERM) saves final_model.zip and card.json (status "interrupted")
and exits with status 130 (143).
"""

from __future__ import annotations

from uam_baselines.cli import training_parser
from uam_baselines.learn.imitation import ImitationConfig, train_imitation
from uam_baselines.learn.seeds import train_command
from uam_baselines.signals import cli_main

KEYS = ("status", "algorithm", "timesteps", "rounds_done", "wall_time_s", "best_eval_mean_return")


@cli_main
def main(argv=None) -> None:
    p, a, cfg = training_parser(__doc__, ImitationConfig, argv)
    train_command(train_imitation, a, cfg, KEYS)


if __name__ == "__main__":
    main()
