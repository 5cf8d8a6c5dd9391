"""Train Brittain-style decentralized shared-parameter PPO over the ParallelEnv.

uam-train-decentralized --variant d2ma --out runs/d2ma
uam-train-decentralized --variant d2mav-a --out runs/d2mava
uam-train-decentralized --variant d2ma --team-reward --out runs/d2ma_team
uam-train-decentralized --variant d2ma --out runs/d2ma --resume
uam-train-decentralized --variant d2ma --out runs/d2ma_l10 --inter-arrival-mean 10

Ctrl-C (or SIGTERM) saves a checkpoint, final_model.zip and card.json (status
"interrupted") and exits with status 130 (143); --resume continues the run.
"""

from __future__ import annotations

import json
import signal

from uam_baselines.cli import cli_main, training_parser
from uam_baselines.decentralized import DecentralizedConfig, train_decentralized


@cli_main
def main(argv=None) -> None:
    p, a, cfg = training_parser(__doc__, DecentralizedConfig, argv)
    card = train_decentralized(cfg, a.out, resume=a.resume, progress_bar=not a.no_progress, say=print)
    keys = ("status", "variant", "timesteps", "wall_time_s", "steps_per_s", "best_eval_mean_return", "empty_slot_share")
    print(json.dumps({k: card.get(k) for k in keys}))
    if card["status"] == "interrupted":
        raise SystemExit(128 + signal.Signals[card["interrupted_by"]])


if __name__ == "__main__":
    main()
