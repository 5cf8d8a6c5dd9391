"""Train the paper's centralized PPO controller (or its masked variant).

uam-train-centralized --out runs/ppo --seed 0
uam-train-centralized --out runs/ppo_masked --masked
uam-train-centralized --out runs/ppo --resume      # continue from the last checkpoint
"""

from __future__ import annotations

import argparse
import json

from baselines.centralized import CentralizedConfig, train_centralized


def parse_args(argv=None) -> argparse.Namespace:
    d = CentralizedConfig()
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (models, logs, checkpoints, card)")
    p.add_argument("--masked", action="store_true", help="MaskablePPO with the env's action_masks()")
    p.add_argument("--steps", type=int, default=d.total_timesteps, help="total environment steps")
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--n-envs", type=int, default=d.n_envs)
    p.add_argument("--n-aircraft", type=int, default=d.n_aircraft)
    p.add_argument("--lr", type=float, default=d.learning_rate)
    p.add_argument("--n-steps", type=int, default=d.n_steps, help="rollout length per env")
    p.add_argument("--batch-size", type=int, default=d.batch_size)
    p.add_argument("--n-epochs", type=int, default=d.n_epochs)
    p.add_argument("--gamma", type=float, default=d.gamma)
    p.add_argument("--gae-lambda", type=float, default=d.gae_lambda)
    p.add_argument("--clip", type=float, default=d.clip_range)
    p.add_argument("--vf-coef", type=float, default=d.vf_coef)
    p.add_argument("--ent-coef", type=float, default=d.ent_coef)
    p.add_argument("--eval-freq", type=int, default=d.eval_freq, help="steps between evaluations")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes)
    p.add_argument("--checkpoint-freq", type=int, default=d.checkpoint_freq)
    p.add_argument("--env-kwargs", type=json.loads, default={}, help="JSON, e.g. '{\"inter_arrival_mean\": 15}'")
    p.add_argument("--resume", action="store_true", help="continue from the last checkpoint in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def main(argv=None) -> None:
    a = parse_args(argv)
    cfg = CentralizedConfig(
        total_timesteps=a.steps,
        masked=a.masked,
        seed=a.seed,
        n_envs=a.n_envs,
        n_aircraft=a.n_aircraft,
        learning_rate=a.lr,
        n_steps=a.n_steps,
        batch_size=a.batch_size,
        n_epochs=a.n_epochs,
        gamma=a.gamma,
        gae_lambda=a.gae_lambda,
        clip_range=a.clip,
        vf_coef=a.vf_coef,
        ent_coef=a.ent_coef,
        eval_freq=a.eval_freq,
        eval_episodes=a.eval_episodes,
        checkpoint_freq=a.checkpoint_freq,
        env_kwargs=a.env_kwargs,
    )
    card = train_centralized(cfg, a.out, resume=a.resume, progress_bar=not a.no_progress)
    print(
        json.dumps(
            {
                k: card[k]
                for k in (
                    "algorithm",
                    "timesteps",
                    "wall_time_s",
                    "steps_per_s",
                    "best_eval_mean_return",
                    "first_step_eval_success_99",
                )
            }
        )
    )


if __name__ == "__main__":
    main()
