"""Train Brittain-style decentralized shared-parameter PPO over the ParallelEnv.

uam-train-decentralized --variant d2ma --out runs/d2ma
uam-train-decentralized --variant d2mav-a --out runs/d2mava
uam-train-decentralized --variant d2ma --team-reward --out runs/d2ma_team
uam-train-decentralized --variant d2ma --out runs/d2ma --resume
"""

from __future__ import annotations

import argparse
import json

from baselines.decentralized import VARIANTS, DecentralizedConfig, train_decentralized


def parse_args(argv=None) -> argparse.Namespace:
    d = DecentralizedConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (models, logs, checkpoints, card)")
    p.add_argument("--variant", choices=sorted(VARIANTS), default=d.variant)
    p.add_argument("--steps", type=int, default=d.total_timesteps, help="aircraft-slot transitions")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--team-reward", action="store_true", help="the paper's team reward instead of the local one")
    p.add_argument("--n-aircraft", type=int, default=d.n_aircraft)
    p.add_argument("--k-intruders", type=int, default=None, help="override the variant's K")
    p.add_argument("--command-penalty", type=float, default=None, help="override the variant's penalty (<= 0)")
    p.add_argument("--n-envs", type=int, default=d.n_envs, help="SuperSuit copies of the aircraft pool")
    p.add_argument("--n-slots", type=int, default=d.n_slots)
    p.add_argument("--n-sectors", type=int, default=d.n_sectors)
    p.add_argument("--lr", type=float, default=d.learning_rate)
    p.add_argument("--n-steps", type=int, default=d.n_steps)
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--n-epochs", type=int, default=d.n_epochs)
    p.add_argument("--gamma", type=float, default=d.gamma)
    p.add_argument("--ent-coef", type=float, default=d.ent_coef)
    p.add_argument("--eval-freq", type=int, default=d.eval_freq)
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--checkpoint-freq", type=int, default=d.checkpoint_freq)
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> None:
    a = parse_args(argv)
    cfg = DecentralizedConfig(
        variant=a.variant,
        total_timesteps=a.steps,
        seed=a.seed,
        team_reward=a.team_reward,
        n_aircraft=a.n_aircraft,
        k_intruders=a.k_intruders,
        command_penalty=a.command_penalty,
        n_envs=a.n_envs,
        n_slots=a.n_slots,
        n_sectors=a.n_sectors,
        learning_rate=a.lr,
        n_steps=a.n_steps,
        batch_size=a.batch_size,
        n_epochs=a.n_epochs,
        gamma=a.gamma,
        ent_coef=a.ent_coef,
        eval_freq=a.eval_freq,
        eval_episodes=a.eval_episodes,
        checkpoint_freq=a.checkpoint_freq,
    )
    card = train_decentralized(cfg, a.out, resume=a.resume, progress_bar=not a.no_progress)
    print(
        json.dumps(
            {
                k: card[k]
                for k in (
                    "variant",
                    "timesteps",
                    "wall_time_s",
                    "steps_per_s",
                    "best_eval_mean_return",
                    "empty_slot_share",
                )
            }
        )
    )


if __name__ == "__main__":
    main()
