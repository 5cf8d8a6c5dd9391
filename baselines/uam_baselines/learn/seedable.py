"""SB3's view of SuperSuit's ``ConcatVecEnv`` that can be seeded (the decentralized trainer's vector env).

Kept apart from :mod:`uam_baselines.learn.ppo_decentralized` because it imports SB3 at import
time; that module re-exports it (``ppo_decentralized.SeedableVecEnv``).
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper

__all__ = ["SeedableVecEnv"]


class SeedableVecEnv(VecEnvWrapper):
    """SB3 view of SuperSuit's ``ConcatVecEnv`` that can be seeded.

    ``seed(s)`` (called by SB3 when a model is created with ``seed=s``) makes the
    next ``reset`` call ``ConcatVecEnv.reset(seed=s)``, which seeds copy ``i``
    with ``s + i``.
    """

    def __init__(self, concat_vec_env):
        self.concat = concat_vec_env
        super().__init__(concat_vec_env.venv if hasattr(concat_vec_env, "venv") else concat_vec_env)
        self._seed: int | None = None

    def seed(self, seed: int | None = None):
        self._seed = seed
        return [None if seed is None else seed + i for i in range(self.num_envs)]

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._seed = seed
        obs, self.reset_infos = self.venv.reset(seed=self._seed, options=options)
        self._seed = None
        return obs

    def step_async(self, actions):
        self.venv.step_async(actions)

    def step_wait(self):
        obs, rew, term, trunc, infos = self.venv.step_wait()
        return obs, rew, np.asarray(term, dtype=bool) | np.asarray(trunc, dtype=bool), infos

    def get_attr(self, attr_name, indices=None):
        if attr_name == "render_mode":
            return [None] * self.num_envs
        raise AttributeError(f"{attr_name} is not available through SuperSuit's ConcatVecEnv")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False] * self.num_envs

    def close(self):
        self.venv.close()

    def pools(self) -> list:
        """The :class:`AircraftPool` of each copy (SuperSuit's ``ConcatVecEnv`` holds one
        ``MarkovVectorEnv`` per copy, each over its pool): their ``stats`` go into the card."""
        return [e.par_env for e in self.venv.vec_envs]
