"""Train Brittain-style decentralized shared-parameter PPO over the ParallelEnv.

uam-train-decentralized --variant d2ma --out runs/d2ma
uam-train-decentralized --variant d2mav-a --out runs/d2mava
uam-train-decentralized --variant d2ma --team-reward --out runs/d2ma_team
uam-train-decentralized --variant d2ma --out runs/d2ma --resume
"""

from __future__ import annotations

import argparse
import json

from uam_baselines.common import add_ppo_args, ppo_args
from uam_baselines.decentralized import VARIANTS, DecentralizedConfig, train_decentralized


def main(argv=None) -> None:
    d = DecentralizedConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_ppo_args(p, d)
    p.add_argument("--variant", choices=sorted(VARIANTS), default=d.variant)
    p.add_argument("--team-reward", action="store_true", help="the paper's team reward instead of the local one")
    p.add_argument("--k-intruders", type=int, default=None, help="override the variant's K")
    p.add_argument("--command-penalty", type=float, default=None, help="override the variant's penalty (<= 0)")
    p.add_argument("--n-envs", type=int, default=d.n_envs, help="SuperSuit copies of the aircraft pool")
    p.add_argument("--n-slots", type=int, default=d.n_slots)
    p.add_argument("--n-sectors", type=int, default=d.n_sectors)
    a = p.parse_args(argv)
    cfg = DecentralizedConfig(
        **ppo_args(a),
        variant=a.variant,
        team_reward=a.team_reward,
        k_intruders=a.k_intruders,
        command_penalty=a.command_penalty,
        n_envs=a.n_envs,
        n_slots=a.n_slots,
        n_sectors=a.n_sectors,
    )
    card = train_decentralized(cfg, a.out, resume=a.resume, progress_bar=not a.no_progress)
    keys = ("variant", "timesteps", "wall_time_s", "steps_per_s", "best_eval_mean_return", "empty_slot_share")
    print(json.dumps({k: card[k] for k in keys}))


if __name__ == "__main__":
    main()
