"""The decentralized rival trained by Ray RLlib: shared-parameter multi-agent PPO over the per-aircraft view.

``uam-train-decentralized --trainer rllib --env-runners K`` runs the recipe of
:class:`~uam_baselines.learn.ppo_decentralized.DecentralizedConfig` (the variant, K intruders,
local or team reward, the command penalty, the PPO fields) on RLlib's new API stack:

- the env is :class:`uam_baselines.integrations.rllib.MergeMultiAgentEnv` (aircraft join and leave
  as in :class:`uam.MergeParallelEnv`; no slot pool is needed), every aircraft mapped to the one
  shared module; each env runner flies ``n_sectors`` sectors (RLlib's vectorized multi-agent env);
- the module is :class:`uam_baselines.learn.rllib_module.SB3PolicyModule`: the network the policy
  card describes, so its weights are the project's ``policy.pth`` key for key;
- PPO as SB3 runs it: no KL term, no value clipping, gradient norm 0.5, minibatches of
  ``batch_size`` aircraft transitions, ``n_epochs`` epochs over a train batch of
  ``n_envs * n_sectors * n_steps`` sector steps (the sector steps of SB3's rollout);
- ``total_timesteps``, ``eval_freq`` and ``checkpoint_freq`` count aircraft transitions (RLlib's
  agent steps; SB3's steps also count the pools' empty slots).

Ray: the cluster at ``RAY_ADDRESS`` if set (every node needs this package installed), else a Ray
started here with one CPU per env runner; an already running ``ray.init`` is used as it is.

The run folder is the SB3 trainer's (:mod:`uam_baselines.learn.runs`): ``evaluations.csv`` (the
project's evaluator over the held-out ``EVAL_SEED`` episodes every ``eval_freq`` transitions),
``best_model.zip`` (best mean return), ``final_model.zip``, ``checkpoints/`` and ``card.json``
(``"trainer": "rllib"``, the env runners, steps, seed, RLlib's version). Every ``.zip`` is a
policy file as the loaders want it: ``policy.pth`` (the weights) and a JSON ``data`` member
(the step count), nothing pickled; ``uam-compare --controllers RUN/best_model.zip``, ``uam-demo``
and ``uam-capacity`` fly it like any other policy. Ctrl-C (SIGTERM) stops after the running
iteration and saves as the SB3 trainer does; resuming is not supported (RLlib's optimizer state is
not part of a policy file).

RLlib is imported inside the functions: this module loads without it.
"""

from __future__ import annotations

import importlib
import importlib.util
import io
import json
import os
import shutil
import signal
import time
import zipfile
from dataclasses import asdict
from pathlib import Path

from uam.metrics import summarize
from uam.params import check
from uam.scenario import sample_scenarios
from uam_baselines.controllers.learned import SB3Decentralized
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.learn.config import CONFIRM_SEED, EVAL_SEED
from uam_baselines.learn.ppo_decentralized import DecentralizedConfig, decentralized_card
from uam_baselines.learn.runs import (
    EvaluationLog,
    SaveAndStop,
    checkpoint_path,
    evaluation_row,
    finish_run,
    save_atomic,
)
from uam_baselines.policies.cards import read_card, write_card
from uam_baselines.policies.policy_io import DATA_MEMBER, POLICY_MEMBER, build_policy, policy_spec

__all__ = [
    "INSTALL_HINT",
    "rllib_missing",
    "PolicyExport",
    "rllib_config",
    "train_decentralized_rllib",
]

INSTALL_HINT = (
    "pip install torch==2.13.0, then pip install 'uam-merge[rllib]' (in a venv of its own: RLlib pins gymnasium)"
)
"""How to get the trainer's dependencies (docs/training.md, "RLlib")."""


RLLIB_STATE = "rllib_state"
"""The run folder's copy of RLlib's whole algorithm state (``Algorithm.save_to_path``: weights,
optimizer, counters), written beside every checkpoint and at the end; ``--resume`` restores it."""


def rllib_missing() -> str | None:
    """What is missing for ``--trainer rllib`` (``None``: RLlib, torch and SB3 all import).

    RLlib is imported to find out: Ray's own extra ships the ``ray.rllib`` package without
    RLlib's dependencies, so a package that is there may still not import."""
    for module in ("ray", "torch", "stable_baselines3"):
        if importlib.util.find_spec(module) is None:
            return module
    try:
        importlib.import_module("ray.rllib.algorithms.ppo")
    except ImportError as e:
        return f"ray[rllib] (importing RLlib fails: {type(e).__name__}: {e})"
    return None


class PolicyExport:
    """The shared module's weights as a policy file: what :mod:`uam_baselines.learn.runs` saves
    (``save(file)``, ``num_timesteps``). The zip holds ``data`` (JSON: the step count and the
    number of PPO iterations) and ``policy.pth`` (``torch.save`` of a plain state dict)."""

    def __init__(self, state: dict, num_timesteps: int, iterations: int):
        self.state = state
        self.num_timesteps = int(num_timesteps)
        self.iterations = int(iterations)

    def save(self, f) -> None:
        import torch

        weights = io.BytesIO()
        torch.save(self.state, weights)
        data = {"num_timesteps": self.num_timesteps, "_n_updates": self.iterations, "trainer": "rllib"}
        with zipfile.ZipFile(f, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(DATA_MEMBER, json.dumps(data))
            zf.writestr(POLICY_MEMBER, weights.getvalue())


def rllib_config(cfg: DecentralizedConfig, card: dict):
    """RLlib's ``PPOConfig`` of the recipe ``cfg`` (module docstring); ``card``: the policy card
    fields the module is built from (:func:`~uam_baselines.learn.ppo_decentralized.decentralized_card`)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from uam_baselines.integrations.rllib import SHARED_POLICY, MergeMultiAgentEnv, shared_policy_mapping
    from uam_baselines.learn.rllib_module import SB3PolicyModule

    module = RLModuleSpec(module_class=SB3PolicyModule, model_config={"card": card})
    return (
        PPOConfig()
        .environment(MergeMultiAgentEnv, env_config=cfg.env_kwargs)
        .multi_agent(policies={SHARED_POLICY}, policy_mapping_fn=shared_policy_mapping)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED_POLICY: module}))
        .env_runners(
            num_env_runners=cfg.env_runners,
            num_envs_per_env_runner=cfg.n_sectors,
            num_cpus_per_env_runner=1,
            rollout_fragment_length="auto",
        )
        .learners(num_learners=0)
        .training(
            lr=cfg.learning_rate,
            gamma=cfg.gamma,
            lambda_=cfg.gae_lambda,
            clip_param=cfg.clip_range,
            vf_loss_coeff=cfg.vf_coef,
            entropy_coeff=cfg.ent_coef,
            train_batch_size_per_learner=cfg.n_envs * cfg.n_sectors * cfg.n_steps,
            minibatch_size=cfg.batch_size,
            num_epochs=cfg.n_epochs,
            use_kl_loss=False,
            vf_clip_param=1e9,  # SB3 does not clip the value loss
            grad_clip=0.5,
            grad_clip_by="global_norm",
        )
        .debugging(seed=cfg.seed)
        .reporting(min_sample_timesteps_per_iteration=0)
    )


def _ray_init(env_runners: int) -> bool:
    """Start or join Ray unless it runs; returns whether this call started it (and so shuts it down)."""
    import ray

    if ray.is_initialized():
        return False
    if os.environ.get("RAY_ADDRESS"):
        ray.init(logging_level="ERROR")  # ray.init joins the cluster RAY_ADDRESS names
    else:
        ray.init(num_cpus=max(1, env_runners), include_dashboard=False, logging_level="ERROR")
    return True


def train_decentralized_rllib(
    cfg: DecentralizedConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress_bar: bool = True,
    verbose: int = 0,
    say=None,
) -> dict:
    """Train the recipe ``cfg`` with RLlib into ``out_dir`` (module docstring); returns the card
    (``status`` ``"done"`` or ``"interrupted"``). ``progress_bar``: a line per evaluation."""
    missing = rllib_missing()
    if missing is not None:
        raise ImportError(f"the RLlib trainer needs {missing}: {INSTALL_HINT}")
    import ray
    import torch
    from ray.rllib.utils.metrics import (
        ENV_RUNNER_RESULTS,
        NUM_ENV_STEPS_SAMPLED_LIFETIME,
        NUM_MODULE_STEPS_SAMPLED_LIFETIME,
    )

    from uam_baselines.integrations.rllib import SHARED_POLICY
    from uam_baselines.learn.rllib_module import NET

    torch.set_num_threads(1)
    out = Path(out_dir)
    state_dir = out / RLLIB_STATE
    old: dict = {}
    if resume:  # RLlib's own state (weights, optimizer, counters) is saved beside every checkpoint
        saved = read_card(out / "card.json") if (out / "card.json").exists() else {}
        ok = state_dir.is_dir() and isinstance(saved.get("rllib_state"), dict)
        check(ok, "resume", f"a --trainer rllib run folder with its RLlib state ({state_dir})", str(out))
        old = saved
    out.mkdir(parents=True, exist_ok=True)
    card = decentralized_card(cfg)
    spec = policy_spec(card, out / "card.json")
    started = _ray_init(cfg.env_runners)
    card.update(
        trainer="rllib",
        rllib={
            "ray_version": ray.__version__,
            "env_runners": cfg.env_runners,
            "envs_per_env_runner": cfg.n_sectors,
            "train_batch_size_per_learner": cfg.n_envs * cfg.n_sectors * cfg.n_steps,
            "minibatch_size": cfg.batch_size,
            "num_epochs": cfg.n_epochs,
            "ray_cluster": bool(os.environ.get("RAY_ADDRESS")),
            "timesteps_count": "aircraft transitions (RLlib agent steps)",
        },
        recipe=asdict(cfg),
        status="training",
    )
    base = old.get("rllib_state", {}) if resume else {}
    wall_before = float(old.get("wall_time_s") or 0.0)
    if resume:
        card["resumed_from"] = {k: base[k] for k in ("timesteps", "iteration")}
        if old.get("recipe") and json.loads(json.dumps(old["recipe"])) != json.loads(json.dumps(card["recipe"])):
            card["earlier_recipes"] = [
                *old.get("earlier_recipes", []),
                {**old["recipe"], "timesteps": base["timesteps"]},
            ]
    else:
        write_card(out / "card.json", {**card, "timesteps": 0, "wall_time_s": 0.0})
    if say:
        say(
            f"training with RLlib ({cfg.env_runners} env runners) into {out}/ to {cfg.total_timesteps:,} aircraft "
            f"transitions: card.json, evaluations.csv every {cfg.eval_freq:,}, best_model.zip, checkpoints/ every "
            f"{cfg.checkpoint_freq:,}, final_model.zip; Ctrl-C saves and stops"
        )
    scenarios = sample_scenarios(EVAL_SEED, cfg.eval_episodes, cfg.traffic)
    confirm = sample_scenarios(CONFIRM_SEED, cfg.eval_episodes, cfg.traffic) if cfg.stop_at_success else None
    log = EvaluationLog(out)
    # a resumed run keeps its record up to the state it continues from
    log.start(keep=(lambda r: int(r["timesteps"]) <= int(base["timesteps"])) if resume else None)
    prefix = NET + "."

    def export(algo, steps: int, iteration: int) -> PolicyExport:
        weights = algo.learner_group.get_weights([SHARED_POLICY])[SHARED_POLICY]
        state = {k[len(prefix) :]: torch.as_tensor(v).clone() for k, v in weights.items() if k.startswith(prefix)}
        return PolicyExport(state, steps, iteration)

    def success_on(policy: PolicyExport, scen) -> dict:
        net = build_policy(spec)
        net.load_state_dict(policy.state, strict=True)
        recs = evaluate(SB3Decentralized(net, cfg.k), scen, batch=len(scen))
        return summarize(recs)

    stop: list[int] = []
    confirmations: list[dict] = []
    reached = False
    algo = None
    t0 = time.time()
    eval_s = 0.0
    steps = int(base.get("timesteps", 0))
    env_steps = int(base.get("env_steps", 0))
    iteration = int(base.get("iteration", 0))
    next_eval = (steps // cfg.eval_freq + 1) * cfg.eval_freq
    next_ckpt = (steps // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq
    policy = None
    offset: tuple[int, int] | None = None  # what RLlib's lifetime counters lack after a restore

    def save_state(algo) -> None:
        """RLlib's whole state (what --resume restores), then the card that names its step."""
        tmp = out / (RLLIB_STATE + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        algo.save_to_path(str(tmp.resolve()))
        shutil.rmtree(state_dir, ignore_errors=True)
        tmp.rename(state_dir)
        card["rllib_state"] = {"timesteps": steps, "env_steps": env_steps, "iteration": iteration}
        write_card(
            out / "card.json", {**card, "timesteps": steps, "wall_time_s": round(wall_before + time.time() - t0, 1)}
        )

    try:
        with SaveAndStop(say, on_first=stop.append):  # a signal while the env runners start stops here too
            algo = rllib_config(cfg, card).build_algo()
            if resume:
                algo.restore_from_path(str(state_dir.resolve()))
            t0 = time.time()
            while steps < cfg.total_timesteps and not stop:
                result = algo.train()
                iteration += 1
                # every aircraft flies the shared module: its steps are the aircraft transitions
                life = int(result[ENV_RUNNER_RESULTS][NUM_MODULE_STEPS_SAMPLED_LIFETIME][SHARED_POLICY])
                life_env = int(result[NUM_ENV_STEPS_SAMPLED_LIFETIME])
                if offset is None:  # restored counters continue past the saved step; fresh ones start at 0
                    offset = (0, 0) if life > steps else (steps, env_steps)
                steps, env_steps = offset[0] + life, offset[1] + life_env
                if steps >= next_eval or steps >= cfg.total_timesteps:
                    next_eval = (steps // cfg.eval_freq + 1) * cfg.eval_freq
                    policy = export(algo, steps, iteration)
                    t = time.time()
                    s = success_on(policy, scenarios)
                    eval_s += time.time() - t
                    wall = time.time() - t0
                    row = evaluation_row(steps, wall, wall - eval_s, s)
                    log.record(row, policy)
                    if progress_bar and say:
                        returns = result.get(ENV_RUNNER_RESULTS, {}).get("episode_return_mean")
                        say(
                            f"{steps:,} transitions ({env_steps:,} sector steps, {wall:.0f} s): evaluation success "
                            f"{row['success_rate']:.1%}, mean return {row['mean_return']:.3f}; "
                            f"training episode return {returns}"
                        )
                    if 0 < cfg.stop_at_success <= row["success_rate"]:
                        t = time.time()
                        rate = float(success_on(policy, confirm)["success_rate"]) if confirm else 1.0
                        eval_s += time.time() - t
                        confirmations.append({"timesteps": steps, "success_rate": rate})
                        if rate >= cfg.stop_at_success:
                            reached = True
                            break
                if steps >= next_ckpt:
                    next_ckpt = (steps // cfg.checkpoint_freq + 1) * cfg.checkpoint_freq
                    save_atomic(policy if policy and policy.num_timesteps == steps else export(algo, steps, iteration),
                                checkpoint_path(out, steps))  # fmt: skip
                    save_state(algo)
        if policy is None or policy.num_timesteps != steps:
            policy = export(algo, steps, iteration)
        if algo is not None and iteration > int(base.get("iteration", 0)):
            save_state(algo)  # the end, or Ctrl-C: what --resume continues from
    finally:
        if algo is not None:
            algo.stop()
        if started:
            ray.shutdown()
    wall = wall_before + time.time() - t0
    interrupted = bool(stop)
    finish_run(
        policy,
        out,
        card,
        interrupted,
        timesteps=steps,
        env_steps=env_steps,
        iterations=iteration,
        wall_time_s=round(wall, 1),
        steps_per_s=round(steps / wall, 1) if wall > 0 else None,
        env_steps_per_s=round(env_steps / wall, 1) if wall > 0 else None,
        train_steps_per_s=round(steps / (wall - eval_s), 1) if wall > eval_s else None,
        best_eval_mean_return=float(log.best_return),
        first_step_eval_success_99=log.first_99,
        interrupted_by=signal.Signals(stop[0]).name if interrupted else None,
        stopped_at_success=reached,
        stop_confirmations=confirmations,
    )
    if interrupted and say:
        say(f"interrupted at {steps:,} transitions: saved {out / 'final_model.zip'} and {out / 'card.json'}")
    return card
