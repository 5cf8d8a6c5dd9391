"""Train Brittain-style decentralized shared-parameter PPO over the ParallelEnv.

uam-train-decentralized --variant d2ma --out runs/d2ma
uam-train-decentralized --variant d2mav-a --out runs/d2mava
uam-train-decentralized --variant d2ma --team-reward --out runs/d2ma_team
uam-train-decentralized --variant d2ma --out runs/d2ma --resume
uam-train-decentralized --variant d2ma --out runs/d2ma_l10 --inter-arrival-mean 10
uam-train-decentralized --variant d2ma --out runs/d2ma5 --seeds 0 1 2 3 4 --backend ray
uam-train-decentralized --variant d2mav-a --trainer rllib --env-runners 2 --out runs/d2mava_rllib

--trainer rllib trains the same recipe with Ray RLlib (on the cluster at RAY_ADDRESS if set, else
on a Ray started here) and exports it into the same policy format
(uam_baselines.learn.ppo_rllib); it needs the rllib extra. Its --resume restores RLlib's own
state (weights, optimizer, counters: RUN/rllib_state/, saved with every checkpoint).

Ctrl-C (or SIGTERM) saves a checkpoint, final_model.zip and card.json (status
"interrupted") and exits with status 130 (143); --resume continues the run
(with --seeds: every seed not done yet).
"""

from __future__ import annotations

from pathlib import Path

from uam_baselines.cli import training_parser
from uam_baselines.learn.ppo_decentralized import DecentralizedConfig, train_decentralized
from uam_baselines.learn.ppo_rllib import INSTALL_HINT, RLLIB_STATE, rllib_missing, train_decentralized_rllib
from uam_baselines.learn.seeds import train_command
from uam_baselines.signals import cli_main

KEYS = ("status", "variant", "timesteps", "wall_time_s", "steps_per_s", "best_eval_mean_return", "empty_slot_share")
RLLIB_KEYS = ("status", "trainer", "variant", "timesteps", "env_steps", "wall_time_s", "steps_per_s")
RLLIB_KEYS += ("env_steps_per_s", "best_eval_mean_return")  # timesteps: aircraft transitions


@cli_main
def main(argv=None) -> None:
    p, a, cfg = training_parser(__doc__, DecentralizedConfig, argv)
    if cfg.trainer == "rllib":
        if a.resume and a.seeds is None and not (Path(a.out) / RLLIB_STATE).is_dir():
            p.error(f"--resume: no RLlib state under {Path(a.out) / RLLIB_STATE} (a --trainer rllib run saves it with "
                    "every checkpoint; a run of the SB3 trainer resumes without --trainer rllib)")  # fmt: skip
        if a.backend == "ray":
            p.error("--backend ray: not with --trainer rllib, which runs on Ray itself (set RAY_ADDRESS for a cluster)")
        missing = rllib_missing()
        if missing is not None:
            p.error(f"--trainer rllib needs {missing}, which does not import here: {INSTALL_HINT}")
        train_command(train_decentralized_rllib, a, cfg, RLLIB_KEYS)
        return
    train_command(train_decentralized, a, cfg, KEYS)


if __name__ == "__main__":
    main()
