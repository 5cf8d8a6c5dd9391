"""Learners: the recipes' shared fields (:mod:`~uam_baselines.learn.config`), the one training
loop's evaluation log, checkpoints and card (:mod:`~uam_baselines.learn.training`), PPO
centralized (:mod:`~uam_baselines.learn.ppo_centralized`) and decentralized
(:mod:`~uam_baselines.learn.ppo_decentralized`), DAgger (:mod:`~uam_baselines.learn.imitation`),
the batched core as an SB3 VecEnv (:mod:`~uam_baselines.learn.vec`) and many seeds
(:mod:`~uam_baselines.learn.seeds`)."""
