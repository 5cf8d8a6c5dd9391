"""An SB3 ``VecEnv`` over the batched core, so that PPO and MaskablePPO train on it directly.

:class:`MergeSB3VecEnv` is :class:`uam.vector.MergeVectorEnv` (B episodes as
arrays) behind Stable-Baselines3's ``VecEnv`` interface, instead of a
``DummyVecEnv`` of B single envs. SB3's conventions: reset at episode end in
the same step, the last observation in ``infos[i]["terminal_observation"]``;
``seed(s)`` seeds sub-env i with ``s + i`` (as ``DummyVecEnv`` does, and so as
``B`` single ``uam/Merge-v0`` envs reset with those seeds);
``env_method("action_masks")`` for sb3-contrib's MaskablePPO. ``infos[i]`` is
``{}`` except on a sub-env's last step, where it holds the single env's
terminal info (``success``, ``crossing_times``, ``n_invalid``, ...).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from uam.vector import MergeVectorEnv

__all__ = ["MergeSB3VecEnv"]


class MergeSB3VecEnv(VecEnv):
    """``num_envs`` episodes of ``uam/Merge-v0`` on the batched core, as an SB3 VecEnv.

    Keywords are :class:`uam.vector.MergeVectorEnv`'s (``n_aircraft``,
    ``traffic``, field overrides, ``backend``...). Its episodes are drawn per sub-env
    (``sampler="per-env"``): SB3's per-env seeds, and the recipes give the shipped policies.
    """

    def __init__(self, num_envs: int, **env_kwargs: Any):
        self.venv = MergeVectorEnv(num_envs=num_envs, **{"sampler": "per-env", **env_kwargs})
        super().__init__(num_envs, self.venv.single_observation_space, self.venv.single_action_space)
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        seeds = None if all(s is None for s in self._seeds) else list(self._seeds)
        opts = [o for o in self._options if o]
        obs, _ = self.venv.reset(seed=seeds, options=opts[0] if opts else None)
        self._reset_seeds()
        self._reset_options()
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self):
        obs, rewards, dones, final = self.venv.step_arrays(self._actions)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for k, i in enumerate(final["rows"].tolist()):
            infos[i] = {
                "success": bool(final["success"][k]),
                "collision": bool(final["collision"][k]),
                "crossing_times": final["crossing_times"][k],
                "n_commands": final["n_commands"][k],
                "n_actions": int(final["n_actions"][k]),
                "n_invalid": int(final["n_invalid"][k]),
                "n_inactive": int(final["n_inactive"][k]),
                "terminal_observation": final["obs"][k],
                "TimeLimit.truncated": False,  # episodes always end (every aircraft flies >= v_min)
            }
        return obs, rewards.astype(np.float32), dones, infos

    def action_masks(self) -> np.ndarray:
        return self.venv.action_masks()

    def close(self) -> None:
        self.venv.close()

    # -- the per-sub-env interface SB3 and sb3-contrib call -------------------
    def _indices(self, indices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, int):
            return [indices]
        return list(indices)

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        if attr_name == "action_masks":
            return [self.action_masks] * len(self._indices(indices))
        value = getattr(self.venv, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        raise AttributeError(f"MergeSB3VecEnv: sub-envs share one batched state; cannot set {attr_name!r} per env")

    def env_method(self, method_name: str, *method_args, indices=None, **method_kwargs) -> list[Any]:
        idx = self._indices(indices)
        if method_name == "action_masks":
            masks = self.venv.action_masks()
            return [masks[i] for i in idx]
        raise AttributeError(
            f"MergeSB3VecEnv.env_method: {method_name!r} is not offered per sub-env (only 'action_masks')"
        )

    def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def get_images(self):
        raise NotImplementedError("MergeSB3VecEnv does not render; render a single uam/Merge-v0 env")
