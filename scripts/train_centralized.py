"""Train the paper's centralized PPO controller (or its masked variant).

uam-train-centralized --out runs/ppo --seed 0
uam-train-centralized --out runs/ppo_masked --masked
uam-train-centralized --out runs/ppo --resume      # continue from the last checkpoint
"""

from __future__ import annotations

import argparse
import json

from uam_baselines.centralized import CentralizedConfig, train_centralized
from uam_baselines.common import add_ppo_args, ppo_args


def main(argv=None) -> None:
    d = CentralizedConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_ppo_args(p, d)
    p.add_argument("--masked", action="store_true", help="MaskablePPO with the env's action_masks()")
    p.add_argument("--n-envs", type=int, default=d.n_envs)
    p.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON, e.g. '{\"inter_arrival_mean\": 15}'")
    a = p.parse_args(argv)
    cfg = CentralizedConfig(**ppo_args(a), masked=a.masked, n_envs=a.n_envs, env_kwargs=a.env_kwargs)
    card = train_centralized(cfg, a.out, resume=a.resume, progress_bar=not a.no_progress)
    keys = (
        "algorithm",
        "timesteps",
        "wall_time_s",
        "steps_per_s",
        "best_eval_mean_return",
        "first_step_eval_success_99",
    )
    print(json.dumps({k: card[k] for k in keys}))


if __name__ == "__main__":
    main()
