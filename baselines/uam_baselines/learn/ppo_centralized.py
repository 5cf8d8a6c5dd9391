"""The paper's centralized PPO controller (Santana 2023, section 3.2, Table 1)
and its invalid-action-masked variant (sb3-contrib MaskablePPO)."""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from uam.centralized import CentralizedMergeEnv, observation_size
from uam.params import SectorParams, check
from uam.scenario import sample_scenarios
from uam.vehicles import VEHICLE_PRESETS, with_vehicles
from uam_baselines.controllers.learned import SB3Centralized
from uam_baselines.flags import accel_value, config_field, json_object
from uam_baselines.learn.config import CONFIRM_SEED, EVAL_SEED, TARGET, PPOConfig
from uam_baselines.policies.cards import policy_card_entry, policy_files
from uam_baselines.policies.policy_io import extractor_class, policy_spec, read_tensors

__all__ = ["RECIPES", "CentralizedConfig", "train_centralized", "make_vec_env"]

RECIPES: dict[str, dict] = {
    "paper": {},
    "fast": dict(
        vec_env="batched",
        n_envs=64,
        n_steps=128,
        batch_size=4096,
        learning_rate=1e-3,
        n_epochs=10,
        total_timesteps=2_000_000,
        eval_freq=65_536,
        eval_episodes=1000,
        checkpoint_freq=262_144,
        stop_at_success=TARGET,
    ),
}
"""Named recipes (``--recipe``): ``paper`` = Table 1 (the defaults); ``fast`` = many parallel
episodes on the batched core, two minibatches of 4096 per rollout at a learning rate of 1e-3
(chosen over 1024-8192 and 3e-4-2e-3 on seeds 0-6; docs/performance.md), the paper's other
settings unchanged, ending at the first evaluation (1000 held-out scenarios) at >= 99 % success
that 1000 other held-out scenarios confirm."""


@dataclass
class CentralizedConfig(PPOConfig):
    """Recipe of the centralized PPO run (defaults: the paper's Table 1, 3M steps, 4 envs, N = 10)."""

    masked: bool = config_field(False, "sb3-contrib MaskablePPO with the env's action_masks() (no invalid actions)")
    n_envs: int = config_field(4, "parallel episodes collected per rollout step (4 in the paper)")
    vec_env: str = config_field(
        "dummy",
        "how the n_envs episodes run: 'dummy' = SB3 DummyVecEnv of single envs (the paper), "
        "'batched' = the batched core as one SB3 VecEnv (uam_baselines.learn.vec; same traffic per seed, much faster)",
        choices=("dummy", "batched"),
    )
    env_kwargs: dict = config_field(
        {},
        "extra keywords of uam/Merge-v0 as JSON, e.g. '{\"beta_u\": 0}' (not n_aircraft: use --n-aircraft)",
        type=json_object,
    )
    accel: float | None = config_field(
        None,
        "speed changes take time: the speed follows a command at most ACCEL m/s^2 (SectorParams.accel; "
        "written to the card's env_kwargs); 'inf' or omitted: the paper's instant change",
        type=accel_value,
    )
    vehicles: str | None = config_field(
        None,
        "a mixed airspace: the vehicle-type preset (uam.vehicles: 'paper' or 'bluesky') drawn over the training "
        "traffic and its evaluations; omitted: the paper's one vehicle",
        choices=VEHICLE_PRESETS,
    )
    init_from: str = config_field(
        "",
        "start from the weights of this centralized policy file (e.g. a uam-train-imitation run's "
        "best_model.zip): its card sets the network and the observation; the critic is trained from "
        "there as well",
    )

    INT_FIELDS = PPOConfig.INT_FIELDS + ("n_envs",)
    RECIPES = RECIPES

    def __post_init__(self) -> None:
        super().__post_init__()
        check(self.vec_env in ("dummy", "batched"), "CentralizedConfig.vec_env", "'dummy' or 'batched'", self.vec_env)
        if self.accel is not None:  # the env option the policy is trained and flown with
            SectorParams(accel=self.accel)
            self.env_kwargs = {**self.env_kwargs, "accel": self.accel}
        check(self.vehicles is None or self.vehicles in VEHICLE_PRESETS, "CentralizedConfig.vehicles",
              f"None or one of {list(VEHICLE_PRESETS)}", self.vehicles)  # fmt: skip
        if self.vehicles is not None and self.traffic.vehicles is None:
            self.traffic = with_vehicles(self.traffic, self.vehicles, SectorParams(accel=self.accel))
        check(
            isinstance(self.env_kwargs, dict) and "n_aircraft" not in self.env_kwargs,
            "CentralizedConfig.env_kwargs",
            "a dict of uam/Merge-v0 keywords other than n_aircraft (set by n_aircraft)",
            self.env_kwargs,
        )
        try:
            make_env(self).close()
        except ValueError as e:  # a bad keyword or value fails here, before any work
            raise ValueError(f"CentralizedConfig.env_kwargs: {e}") from None
        check(isinstance(self.init_from, str), "CentralizedConfig.init_from", "a path or ''", self.init_from)
        self.initial_policy()  # a bad file fails here, before any work

    def env_arguments(self) -> dict:
        """Keywords of :class:`uam.CentralizedMergeEnv` for this recipe."""
        return {"n_aircraft": self.n_aircraft, "traffic": self.traffic, **self.env_kwargs}

    def initial_policy(self):
        """``(spec, state_dict)`` of ``init_from`` (``None`` without it), checked against this recipe:
        a centralized policy for ``n_aircraft`` with the observation of ``env_kwargs``."""
        if not self.init_from:
            return None
        try:
            zip_path, card_path, card = policy_files(self.init_from, "centralized")
            spec = policy_spec(card, card_path)
            state = read_tensors(zip_path)
        except (ValueError, FileNotFoundError) as e:
            raise ValueError(f"CentralizedConfig.init_from: {e}") from None
        fe = (spec.features_extractor or {}).get("class")
        check(
            fe != "SlotEquivariant",
            "CentralizedConfig.init_from",
            "an MLP or SlotAttention policy (a size-free SlotPolicy is trained by uam-train-imitation --env stream, "
            "not fine-tuned here)",
            f"{self.init_from} (SlotEquivariant)",
        )
        check(
            spec.n_aircraft == self.n_aircraft,
            "CentralizedConfig.init_from",
            f"a policy for N = {self.n_aircraft} (--n-aircraft)",
            f"{self.init_from} (N = {spec.n_aircraft})",
        )
        mine = self.env_kwargs.get("observation", "paper")
        theirs = spec.env_kwargs.get("observation", "paper")
        check(
            mine == theirs,
            "CentralizedConfig.init_from",
            f"a policy with the observation of --env-kwargs ({mine!r})",
            f"{self.init_from} (observation {theirs!r})",
        )
        check(
            spec.masked == self.masked,
            "CentralizedConfig.init_from",
            f"a {'MaskablePPO' if self.masked else 'PPO'} policy (--masked {'on' if self.masked else 'off'})",
            f"{self.init_from} ({spec.algorithm})",
        )
        return spec, state


def make_env(cfg: CentralizedConfig) -> CentralizedMergeEnv:
    return CentralizedMergeEnv(**cfg.env_arguments())


def make_vec_env(cfg: CentralizedConfig):
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from uam_baselines.learn.vec import MergeSB3VecEnv  # SB3 (the train extra): a recipe is checked without it

    if cfg.vec_env == "batched":
        vec = VecMonitor(MergeSB3VecEnv(cfg.n_envs, **cfg.env_arguments()))
        vec.seed(cfg.seed)
        return vec

    def factory():
        return Monitor(make_env(cfg))

    vec = DummyVecEnv([factory for _ in range(cfg.n_envs)])
    vec.seed(cfg.seed)
    return vec


def _algo(masked: bool):
    if masked:
        from sb3_contrib import MaskablePPO

        return MaskablePPO
    from stable_baselines3 import PPO

    return PPO


def train_centralized(
    cfg: CentralizedConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress_bar: bool = True,
    verbose: int = 0,
    say=None,
) -> dict:
    """Train (see :func:`uam_baselines.learn.training.run_training` for the files written, resuming
    and interruption); returns the card (``status`` ``"done"`` or ``"interrupted"``)."""
    from uam_baselines.learn.training import run_training  # SB3 (the train extra), imported when training starts

    vec = make_vec_env(cfg)
    init = cfg.initial_policy()
    net_arch, activation, extra = {"pi": list(cfg.net_arch), "vf": list(cfg.net_arch)}, "tanh", {}
    if init is not None:
        import torch

        spec, state = init
        net_arch, activation = spec.net_arch, spec.activation
        cfg = replace(cfg, net_arch=list(net_arch["pi"]) or list(net_arch["vf"]))  # the network flown
        extra = {
            "net_arch": dict(pi=list(net_arch["pi"]), vf=list(net_arch["vf"])),
            "activation_fn": torch.nn.ReLU if activation == "relu" else torch.nn.Tanh,
        }
        if spec.features_extractor:
            fe = dict(spec.features_extractor)
            extra.update(features_extractor_class=extractor_class(fe.pop("class")), features_extractor_kwargs=fe)
    card = {
        "kind": "centralized",
        "algorithm": "MaskablePPO" if cfg.masked else "PPO",
        "env_id": "uam/Merge-v0",
        "n_aircraft": cfg.n_aircraft,
        "observation_shape": [observation_size(cfg.env_kwargs.get("observation", "paper"), cfg.n_aircraft)],
        "n_actions": 2 * cfg.n_aircraft + 1,
        # what a loader rebuilds the network from (uam_baselines.policies.policy_io)
        "policy": policy_card_entry(net_arch, init[0].features_extractor if init else None, activation),
    }
    scen = sample_scenarios(EVAL_SEED, cfg.eval_episodes, make_env(cfg).traffic)
    # a stop at stop_at_success is confirmed on as many other held-out episodes
    confirm = sample_scenarios(CONFIRM_SEED, cfg.eval_episodes, make_env(cfg).traffic) if cfg.stop_at_success else None
    card, _ = run_training(
        cfg,
        out_dir,
        _algo(cfg.masked),
        vec,
        extra,
        lambda m: SB3Centralized(m, cfg.masked),
        scen,
        card,
        resume,
        progress_bar,
        verbose,
        env_kwargs=cfg.env_kwargs,
        say=say,
        confirm_scenarios=confirm,
        init_state=None if init is None else init[1],
    )
    return card
