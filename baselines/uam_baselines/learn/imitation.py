"""A centralized policy taught by a rule: DAgger (Ross, Gordon & Bagnell 2011) on the batched core.

Each round flies ``n_envs`` episodes for ``steps_per_round`` steps. On every step the
expert (a rule of :mod:`uam_baselines.controllers.rules`) says what it would do; the action flown is
the expert's with probability ``expert_share ** round`` (round 0 = the expert only),
else the policy's own. Every visited state is kept with the expert's action (the
aggregated data set, at most ``max_samples``, oldest dropped first), and the policy is
fitted to it by masked cross-entropy. So the policy learns what to do in the states
*it* reaches, not only in the expert's.

The policy is a sb3-contrib ``MaskablePPO`` model (its actor; the critic is left as
initialised), saved as any trained policy is, with a card, so every loader and
``uam-train-centralized --init-from`` (PPO fine-tuning) read it. It flies the env of
``env_kwargs`` in its card: by default the ``"compliance"`` observation (with which a
memoryless network can see a blocked aircraft) and the ``"delay"`` objective (the
returns logged in ``evaluations.csv``).

Files in the run folder: ``card.json``, ``evaluations.csv`` (one row per round: the
columns of the PPO trainers plus ``accuracy``, the share of the round's new states
where the policy already chose the expert's action, and ``expert_share``),
``best_model.zip`` (highest mean return), ``final_model.zip``, ``checkpoints/``
(every round). Ctrl-C stops after the current step, saves and marks the card
``"interrupted"``; ``resume`` continues from the newest checkpoint with the aggregated
data set of the rounds done (``dataset.npz``, saved after every round beside its
checkpoint; a folder without it, or with one of another round, starts a fresh data set
and says so).
"""

from __future__ import annotations

import json
import signal
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from uam.centralized import OBSERVATIONS, CentralizedMergeEnv, observation_size
from uam.core import BatchSim
from uam.local import observation_size as local_observation_size
from uam.metrics import stream_metrics, summarize
from uam.parallel import MergeParallelEnv
from uam.params import OBJECTIVES, SectorParams, StreamParams, TrafficParams, check, merge_arguments
from uam.scenario import sample_scenarios
from uam.step import CentralizedStep, observation_blocks
from uam.stream import sample_streams
from uam.stream_env import MergeStreamEnv, MergeStreamVectorEnv, stream_arguments
from uam.vector import MergeVectorEnv
from uam.vehicles import VEHICLE_PRESETS, with_vehicles
from uam_baselines.controllers.learned import SB3Centralized, SB3Decentralized
from uam_baselines.controllers.registry import MERGE, STREAM, make_rule
from uam_baselines.evaluation.evaluate import evaluate
from uam_baselines.evaluation.stream_centralized import fly_streams
from uam_baselines.flags import accel_value, config_field
from uam_baselines.learn.config import EVAL_COLUMNS, EVAL_SEED, check_counts
from uam_baselines.learn.runs import (
    EvaluationLog,
    SaveAndStop,
    checkpoint_path,
    checkpoints,
    evaluation_row,
    finish_run,
    save_atomic,
)
from uam_baselines.policies.cards import policy_card_entry, policy_files, read_card, write_card
from uam_baselines.policies.policy_io import extractor_class, read_tensors

__all__ = ["ImitationConfig", "train_imitation", "EXPERTS", "IMITATION_COLUMNS"]

EXPERTS = (
    "fcfs", "fcfs-blockage", "mvp", "tbs", "fcfs-cleared", "mvp-cleared", "tbs-edf", "tbs-defer", "tbs-lookahead",
    "tbs-defer-dagger-lookahead", "fcfs-local",
)  # fmt: skip
"""The controllers a policy can imitate (names of :data:`uam_baselines.controllers.registry.CONTROLLERS`): the
rules, and ``tbs-defer-dagger-lookahead`` (the shipped ``tbs-defer-dagger`` first in the look-ahead's portfolio)."""
DECENTRALIZED_EXPERTS = ("fcfs-local",)
"""The rules that command each aircraft from its own view: the experts of ``env="parallel"``."""

IMITATION_COLUMNS = EVAL_COLUMNS + ["accuracy", "expert_share", "samples"]
HARD_COLUMNS = ["hard_lost", "hard_saved"]
"""The extra columns of a run with ``hard_episodes``: the fresh episodes the policy lost that round,
and those of them the expert won (whose states were labelled)."""
STREAM_COLUMNS = ["los_per_flight_hour", "mean_delay", "throughput_per_hour"]
"""The extra columns of a stream run's ``evaluations.csv`` (:func:`uam.metrics.stream_metrics`)."""
ENCODERS = ("attention", "mlp", "equivariant")
ENVS = ("merge", "stream", "parallel")


@dataclass
class ImitationConfig:
    """Recipe of a DAgger run (see the module docstring)."""

    total_timesteps: int = config_field(
        3_000_000,
        "environment steps collected over all rounds (rounds = this / (n_envs * steps_per_round))",
        flag="--steps",
    )
    seed: int = config_field(0, "seeds the network, the minibatches, the mixing and the training traffic (>= 0)")
    n_aircraft: int = config_field(10, "aircraft per episode (N)")
    expert: str = config_field("fcfs-blockage", "the rule imitated", choices=EXPERTS)
    observation: str = config_field(
        "compliance", "the policy's observation (uam/Merge-v0 observation=)", choices=OBSERVATIONS
    )
    objective: str = config_field("delay", "the reward of the env, logged as mean_return", choices=tuple(OBJECTIVES))
    n_envs: int = config_field(256, "episodes flown at once on the batched core")
    steps_per_round: int = config_field(512, "steps per episode slot per round")
    expert_share: float = config_field(
        0.5, "round k flies the expert's action with probability expert_share**k, in [0, 1)"
    )
    n_epochs: int = config_field(2, "passes over the aggregated data set per round")
    batch_size: int = config_field(4096, "minibatch size")
    learning_rate: float = config_field(1e-3, "Adam learning rate", flag="--lr")
    learning_rate_final: float | None = config_field(
        None,
        "the learning rate at the end of the run, reached geometrically from --lr over the steps (the later "
        "rounds fine-tune what the earlier ones learned); omitted: --lr throughout",
        flag="--lr-final",
        type=float,
    )
    blocked_weight: float = config_field(
        4.0,
        "loss weight of the states in which an aircraft has been seen ignoring a command (compliance "
        "observation; they are few and the plan around that aircraft is the hard part), >= 1",
    )
    command_weight: float = config_field(
        1.0, "with --env parallel: loss weight of the decisions where the expert commands a speed change, >= 1"
    )
    tie_weight: float = config_field(
        1.0,
        "with --env parallel: loss weight of the decisions of an aircraft tied in progress with an intruder (two "
        "that arrived on the same step: the expert's order rule there is the hard part), >= 1",
    )
    noise: float = config_field(
        0.0,
        "noise injection (DART, Laskey et al. 2017): each step flies, with this probability, a valid action drawn "
        "uniformly instead of the one chosen (its label stays the expert's), so the data set holds the states "
        "after a mistake, where the recovery is the hard part; in [0, 1), not with --env parallel",
    )
    disagree_weight: float = config_field(
        1.0,
        "loss weight of the states where the policy's own greedy action, as the state is collected, differs from "
        "the expert's (the states it still gets wrong, such as a late slow-down it misses), >= 1; not with --env "
        "parallel",
    )
    hard_episodes: int = config_field(
        0,
        "each round, after its steps, the policy flies this many fresh episodes of the training traffic alone "
        "(greedy, no noise), and the expert the ones it loses; of those the expert wins, the policy's states of the "
        "last --hard-window s go into the data set with the expert's labels, weighing --hard-weight: the rare "
        "states a policy that flies well seldom reaches and fails in; 0: none; not with --env stream or parallel",
    )
    hard_weight: float = config_field(1.0, "loss weight of the states of the episodes --hard-episodes finds lost, >= 1")
    hard_window: float = config_field(
        30.0, "the seconds before the end of a lost episode whose states --hard-episodes labels, > 0"
    )
    max_samples: int = config_field(4_000_000, "size of the aggregated data set (oldest states dropped first)")
    net_arch: list[int] = config_field([256, 256, 256], "hidden layers of the actor (and the critic; orthogonal init)")
    activation: str = config_field("relu", "activation of the hidden layers", choices=("tanh", "relu"))
    encoder: str = config_field(
        "attention",
        "'attention': self-attention over the aircraft slots (uam_baselines.policies.slots.SlotAttention), the actor "
        "a linear head on the slot embeddings and the critic --net-arch on them; 'mlp': --net-arch for both; "
        "'equivariant': attention over the occupied slots with one pair of logits per slot "
        "(uam_baselines.policies.slots.SlotPolicy), the same network for any number of slots",
        choices=ENCODERS,
    )
    embed: int = config_field(64, "slot embedding width (attention)")
    heads: int = config_field(4, "attention heads (attention; divides --embed)")
    layers: int = config_field(
        2, "self-attention blocks (attention; >= 1, or >= 0 with --env parallel: 0 is D2MAV-A's single attention)"
    )
    max_updates: int = config_field(
        400, "at most this many minibatches per round (0: n_epochs passes over the data set)"
    )
    eval_episodes: int = config_field(1000, "held-out seeded episodes evaluated after every round (paper's episodes)")
    env: str = config_field(
        "merge",
        "'merge': the paper's episodes (uam/Merge-v0); 'stream': continuous operations (uam/MergeStream-v0) "
        "with --slots slots and a demand drawn per episode in [--demand-min, --demand-max]; 'parallel': the "
        "paper's episodes in the ParallelEnv (uam.MergeParallelEnv), a decentralized policy shared by every "
        "aircraft on its own view of all N - 1 intruders (--encoder attention: D2MAV-A's network), taught by a "
        "decentralized rule (--expert fcfs-local); a round flies --n-envs whole episodes and --steps counts "
        "aircraft decisions",
        choices=ENVS,
    )
    slots: int = config_field(10, "observation slots S in the stream (the policy's N)")
    demand_min: float = config_field(60.0, "lowest demand of a training stream [aircraft per hour]")
    demand_max: float = config_field(1800.0, "highest demand of a training stream [aircraft per hour]")
    horizon: float = config_field(3600.0, "length of a training stream [s]")
    eval_horizon: float = config_field(1800.0, "length of an evaluation stream [s]")
    eval_streams: int = config_field(
        16, "held-out seeded streams evaluated after every round (stream; demand as in training)"
    )
    accel: float | None = config_field(
        None,
        "speed changes take time: the speed follows a command at most ACCEL m/s^2 (SectorParams.accel) in "
        "training, in the evaluations and in the card's env; 'inf' or omitted: the paper's instant change",
        type=accel_value,
    )
    vehicles: str | None = config_field(
        None,
        "a mixed airspace: the vehicle-type preset (uam.vehicles: 'paper' or 'bluesky') drawn over the training "
        "traffic and its evaluations; omitted: the paper's one vehicle",
        choices=VEHICLE_PRESETS,
    )
    expert_policy: str = config_field(
        "",
        "with --expert tbs-lookahead: this centralized policy file first in the look-ahead's portfolio, its command "
        "flown unless its predicted future loses separation or a rule's gets the aircraft out sooner (what "
        "tbs-defer-dagger-lookahead is for tbs-defer-dagger): the learned look-ahead of any policy, as the expert",
    )
    init_from: str = config_field(
        "",
        "start from the weights of this centralized policy file (a uam-train-imitation run's best_model.zip or a "
        "shipped policy) with the network, the observation and N of this recipe; the rounds then teach it --expert",
    )
    traffic: TrafficParams = field(default_factory=TrafficParams)
    """The training distribution (the commands' traffic flags); its ``n_aircraft`` is ``n_aircraft``."""

    INT_FIELDS = (
        "total_timesteps",
        "n_aircraft",
        "n_envs",
        "steps_per_round",
        "n_epochs",
        "batch_size",
        "max_samples",
        "eval_episodes",
        "embed",
        "heads",
        "slots",
        "eval_streams",
    )

    def __post_init__(self) -> None:
        n = "ImitationConfig"
        check_counts(self)
        check(self.expert in EXPERTS, f"{n}.expert", f"one of {list(EXPERTS)}", self.expert)
        SectorParams(accel=self.accel)  # refused here, naming SectorParams.accel
        check(self.observation in OBSERVATIONS, f"{n}.observation", f"one of {list(OBSERVATIONS)}", self.observation)
        check(self.objective in OBJECTIVES, f"{n}.objective", f"one of {sorted(OBJECTIVES)}", self.objective)
        check(0 <= self.expert_share < 1, f"{n}.expert_share", "in [0, 1)", self.expert_share)
        check(self.learning_rate > 0, f"{n}.learning_rate", "> 0", self.learning_rate)
        check(self.learning_rate_final is None or 0 < self.learning_rate_final < float("inf"),
              f"{n}.learning_rate_final", "None or a finite number > 0", self.learning_rate_final)  # fmt: skip
        check(self.blocked_weight >= 1, f"{n}.blocked_weight", ">= 1", self.blocked_weight)
        check(self.command_weight >= 1, f"{n}.command_weight", ">= 1", self.command_weight)
        check(self.tie_weight >= 1, f"{n}.tie_weight", ">= 1", self.tie_weight)
        check(0 <= self.noise < 1, f"{n}.noise", "in [0, 1)", self.noise)
        check(1 <= self.disagree_weight < float("inf"), f"{n}.disagree_weight", "a finite number >= 1",
              self.disagree_weight)  # fmt: skip
        check(isinstance(self.hard_episodes, int) and not isinstance(self.hard_episodes, bool)
              and self.hard_episodes >= 0, f"{n}.hard_episodes", "an integer >= 0", self.hard_episodes)  # fmt: skip
        check(1 <= self.hard_weight < float("inf"), f"{n}.hard_weight", "a finite number >= 1", self.hard_weight)
        check(0 < self.hard_window < float("inf"), f"{n}.hard_window", "a finite number > 0 [s]", self.hard_window)
        check(not self.expert_policy or self.expert == "tbs-lookahead", f"{n}.expert_policy",
              "'' unless expert is 'tbs-lookahead' (a look-ahead's portfolio)", self.expert_policy)  # fmt: skip
        if self.expert_policy:  # a file that does not load fails here, naming the field and the file
            try:
                make_expert(self.expert, self.observation, first=self.expert_policy)
            except ValueError as e:
                check(False, f"{n}.expert_policy", f"a centralized policy file that loads ({e})", self.expert_policy)
        check(self.hard_episodes == 0 or self.env == "merge", f"{n}.hard_episodes", "0 with env 'stream' or "
              "'parallel' (it flies the paper's episodes)", self.hard_episodes)  # fmt: skip
        check(
            len(self.net_arch) > 0 and all(isinstance(h, int) and h >= 1 for h in self.net_arch),
            f"{n}.net_arch",
            "one or more integers >= 1",
            self.net_arch,
        )
        check(self.activation in ("tanh", "relu"), f"{n}.activation", "'tanh' or 'relu'", self.activation)
        check(self.encoder in ENCODERS, f"{n}.encoder", f"one of {list(ENCODERS)}", self.encoder)
        check(self.env in ENVS, f"{n}.env", f"one of {list(ENVS)}", self.env)
        parallel = self.env == "parallel"
        low = 0 if parallel else 1
        ok = isinstance(self.layers, int) and not isinstance(self.layers, bool) and self.layers >= low
        check(ok, f"{n}.layers", f"an integer >= {low}" + (" with env 'parallel'" if parallel else ""), self.layers)
        if parallel or self.expert in DECENTRALIZED_EXPERTS:
            check(
                parallel == (self.expert in DECENTRALIZED_EXPERTS),
                f"{n}.expert",
                f"one of {list(DECENTRALIZED_EXPERTS)} with env 'parallel' (a decentralized rule), else a centralized "
                f"rule ({[e for e in EXPERTS if e not in DECENTRALIZED_EXPERTS]})",
                f"{self.expert!r} with env {self.env!r}",
            )
            check(self.encoder != "equivariant", f"{n}.encoder", "'attention' or 'mlp' with env 'parallel'",
                  self.encoder)  # fmt: skip
            check(self.vehicles is None, f"{n}.vehicles", "None with env 'parallel' (one vehicle type)",
                  self.vehicles)  # fmt: skip
            check(self.noise == 0, f"{n}.noise", "0 with env 'parallel'", self.noise)
            check(self.disagree_weight == 1, f"{n}.disagree_weight", "1 with env 'parallel'", self.disagree_weight)
        check(
            0 < self.demand_max < float("inf"),
            f"{n}.demand_max",
            "a finite number > 0 [aircraft per hour]",
            self.demand_max,
        )
        check(0 < self.demand_min <= self.demand_max, f"{n}.demand_min", f"in (0, demand_max = {self.demand_max}]",
              self.demand_min)  # fmt: skip
        check(self.horizon > 0, f"{n}.horizon", "> 0 s", self.horizon)
        check(self.eval_horizon > 0, f"{n}.eval_horizon", "> 0 s", self.eval_horizon)
        check(self.embed % self.heads == 0, f"{n}.embed", f"a multiple of heads ({self.heads})", self.embed)
        check(
            isinstance(self.max_updates, int) and not isinstance(self.max_updates, bool) and self.max_updates >= 0,
            f"{n}.max_updates",
            "an integer >= 0",
            self.max_updates,
        )
        check(isinstance(self.traffic, TrafficParams), f"{n}.traffic", "a uam.TrafficParams", self.traffic)
        check(self.vehicles is None or self.vehicles in VEHICLE_PRESETS, f"{n}.vehicles",
              f"None or one of {list(VEHICLE_PRESETS)}", self.vehicles)  # fmt: skip
        if self.vehicles is not None and self.traffic.vehicles is None:
            self.traffic = with_vehicles(self.traffic, self.vehicles, SectorParams(accel=self.accel))
        if self.env == "stream":
            self.n_aircraft = self.slots  # the policy's N is the slot count
            stream_arguments(**self.env_arguments())  # the traffic must fit the sector and the stream
            self.initial_weights()
            return
        if self.traffic.n_aircraft != self.n_aircraft:
            self.traffic = replace(self.traffic, n_aircraft=self.n_aircraft)
        if parallel:
            check(self.n_aircraft >= 2, f"{n}.n_aircraft", ">= 2 with env 'parallel' (an aircraft needs intruders)",
                  self.n_aircraft)  # fmt: skip
            MergeParallelEnv(**self.env_arguments()).close()  # the traffic must fit the sector
            self.initial_weights()
            return
        CentralizedMergeEnv(**self.env_arguments()).close()  # the traffic must fit the sector
        self.initial_weights()  # a bad file fails here, before any work

    def initial_weights(self) -> dict | None:
        """The state dict of ``init_from`` (``None`` without it), its card checked against this
        recipe: a centralized policy with the same network (:meth:`policy_entry`), observation and N."""
        n = "ImitationConfig.init_from"
        check(isinstance(self.init_from, str), n, "a path to a policy .zip or ''", self.init_from)
        if not self.init_from:
            return None
        check(self.env != "parallel", n, "'' with env 'parallel' (it starts centralized policies)", self.init_from)
        try:
            zip_path, card_path, card = policy_files(self.init_from, "centralized")
            state = read_tensors(zip_path)
        except (ValueError, FileNotFoundError) as e:
            raise ValueError(f"{n}: {e}") from None
        theirs = json.loads(json.dumps(card.get("policy")))
        mine = json.loads(json.dumps(self.policy_entry()))
        check(theirs == mine, n, f"a policy with this recipe's network {mine} (--encoder, --embed, --heads, --layers, "
              "--net-arch, --activation)", f"{self.init_from} ({theirs})")  # fmt: skip
        obs = dict(card.get("env_kwargs") or {}).get("observation", "paper")
        check(obs == self.observation, n, f"a policy reading --observation {self.observation!r}",
              f"{self.init_from} (observation {obs!r})")  # fmt: skip
        check(card.get("n_aircraft") == self.n_aircraft, n, f"a policy for N = {self.n_aircraft}",
              f"{self.init_from} (N = {card.get('n_aircraft')})")  # fmt: skip
        return state

    @property
    def k(self) -> int:
        """The intruders a decentralized policy sees (``env="parallel"``): all N - 1."""
        return self.n_aircraft - 1

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """The options of the env the policy flies (written to its card): ``uam/Merge-v0``'s, or
        with ``env="parallel"`` the ParallelEnv's."""
        dyn = {} if self.accel is None else {"accel": self.accel}
        if self.env == "parallel":
            return {"k_intruders": self.k, **dyn}
        return {"observation": self.observation, "objective": self.objective, **dyn}

    def env_arguments(self) -> dict[str, Any]:
        if self.env == "stream":
            return {"traffic": self.traffic, "stream": self.stream_params(self.horizon), **self.env_kwargs}
        return {"n_aircraft": self.n_aircraft, "traffic": self.traffic, **self.env_kwargs}

    def stream_params(self, horizon: float) -> StreamParams:
        """The training (or, with ``eval_horizon``, the evaluation) streams."""
        return StreamParams(slots=self.slots, demand_range=(self.demand_min, self.demand_max), horizon=horizon)

    def policy_entry(self) -> dict[str, Any]:
        """The card's ``"policy"`` entry (what a loader rebuilds the network from)."""
        if self.env == "parallel":
            fe = {"class": "IntruderAttention", "embed": self.embed, "heads": self.heads}
            fe.update({"layers": self.layers} if self.layers else {})  # 0: D2MAV-A's card, key and all
            return policy_card_entry(self.net_arch, fe if self.encoder == "attention" else None, self.activation)
        if self.encoder == "equivariant":
            per = 3 + len(observation_blocks(self.observation))
            fe = {"class": "SlotEquivariant", "per_slot": per, "embed": self.embed, "heads": self.heads}
            fe["layers"] = self.layers
            return policy_card_entry([], fe, self.activation)
        if self.encoder == "attention":
            fe = {"class": "SlotAttention", "slots": self.n_aircraft, "embed": self.embed}
            fe.update(heads=self.heads, layers=self.layers)
            return policy_card_entry({"pi": [], "vf": self.net_arch}, fe, self.activation)
        return policy_card_entry(self.net_arch, None, self.activation)

    @property
    def rounds(self) -> int | None:
        """Rounds of the run (None with ``env="parallel"``: rounds of whole episodes until ``--steps``
        aircraft decisions)."""
        if self.env == "parallel":
            return None
        return max(1, -(-self.total_timesteps // (self.n_envs * self.steps_per_round)))


def _stream_evaluation(controller, scenarios, stream: StreamParams, traffic: TrafficParams) -> dict:
    """A round's evaluation in the stream, in the columns of the paper's: ``success_rate`` is the
    share of streams without a loss of separation, ``mean_return`` the delay objective's return,
    ``mean_crossing_time`` the mean delay's crossing time; plus :data:`STREAM_COLUMNS`."""
    recs = fly_streams(controller, scenarios, stream, traffic, batch=len(scenarios))
    m = stream_metrics(recs, SectorParams())
    return {
        "success_rate": float(np.mean([r["n_los"] == 0 for r in recs])),
        "mean_return": float(np.mean([r["return"] for r in recs])),
        "mean_length": float(np.mean([r["steps"] for r in recs])),
        "mean_crossing_time": m["mean_crossing_time"],
        "invalid_share": float("nan"),
        "commands_per_aircraft": m["commands_per_aircraft"],
        **{k: m[k] for k in STREAM_COLUMNS},
    }


def make_expert(name: str, observation: str, env: str = MERGE, sector: SectorParams | None = None,
                first: str | None = None):  # fmt: skip
    """The rule ``name`` (one of :data:`EXPERTS`) reading ``observation``, made for ``env``
    (:func:`uam_baselines.controllers.registry.make_rule`: in the stream it orders the slots by
    position) and ``sector`` (its dynamics, which the time-based scheduler plans with); ``first``:
    a policy file put first in the look-ahead's portfolio (``--expert-policy``)."""
    check(name in EXPERTS, "expert", f"one of {list(EXPERTS)}", name)
    return make_rule(name, env, observation, sector=sector, first=first)


class _AgentSpaces(gymnasium.Env):
    """One aircraft's spaces in :class:`uam.MergeParallelEnv` as a Gymnasium env: what SB3 builds a
    decentralized policy for (it is never flown; the DAgger rounds fly the ParallelEnv's rules)."""

    def __init__(self, **env_arguments: Any):
        env = MergeParallelEnv(**env_arguments)
        agent = env.possible_agents[0]
        self.observation_space, self.action_space = env.observation_space(agent), env.action_space(agent)
        env.close()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(self.observation_space.shape, dtype=np.float32), {}

    def step(self, action):
        return np.zeros(self.observation_space.shape, dtype=np.float32), 0.0, True, False, {}


def _new_model(cfg: ImitationConfig):
    """The policy to fit: sb3-contrib ``MaskablePPO`` for the centralized envs; for ``env="parallel"``
    SB3 ``PPO`` with the shared per-aircraft network (the decentralized trainer's model class, so
    ``uam-train-decentralized --resume`` can fine-tune it). The network is the card's entry."""
    import torch
    from sb3_contrib import MaskablePPO
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    from uam_baselines.policies import slots  # torch: imported when a network is built, not to check flags

    envs = {"stream": MergeStreamEnv, "parallel": _AgentSpaces}
    spaces = DummyVecEnv([lambda: envs.get(cfg.env, CentralizedMergeEnv)(**cfg.env_arguments())])
    entry = cfg.policy_entry()
    act = torch.nn.ReLU if cfg.activation == "relu" else torch.nn.Tanh
    kw: dict[str, Any] = dict(net_arch=dict(entry["net_arch"]), activation_fn=act, ortho_init=True)
    policy_class = "MlpPolicy"
    if entry["features_extractor"]:
        fe = dict(entry["features_extractor"])
        name = fe.pop("class")
        kw.update(features_extractor_class=extractor_class(name), features_extractor_kwargs=fe)
        if name == "SlotEquivariant":
            policy_class = slots.SlotPolicy
    algo = PPO if cfg.env == "parallel" else MaskablePPO
    return algo(policy_class, spaces, policy_kwargs=kw, seed=cfg.seed, device="cpu")


DATASET = "dataset.npz"
"""The aggregated data set in a run folder, after the last round done (what ``resume`` continues with)."""


class _Dataset:
    """The aggregated data set: states (what the policy sees), masks, the expert's actions and
    loss weights, at most ``cap`` rows (the oldest overwritten first), grown as needed."""

    def __init__(self, cap: int, dim: int, n_act: int):
        self.cap = cap
        self.obs = np.zeros((0, dim), dtype=np.float32)
        self.mask = np.zeros((0, n_act), dtype=bool)
        self.act = np.zeros(0, dtype=np.int64)
        self.w = np.zeros(0, dtype=np.float32)
        self.size = self.ptr = 0
        self.rounds = 0
        """The rounds whose states the data set holds (the stamp :meth:`save` writes)."""

    def add(self, obs: np.ndarray, masks: np.ndarray, actions: np.ndarray, weights: np.ndarray) -> None:
        b, cap = obs.shape[0], self.cap
        if self.size < cap and self.obs.shape[0] < min(cap, self.size + b):
            grow = min(cap, max(2 * self.obs.shape[0], self.size + b))
            dim, n_act = self.obs.shape[1], self.mask.shape[1]
            self.obs = np.resize(self.obs, (grow, dim)) if self.obs.size else np.zeros((grow, dim), np.float32)
            self.mask = np.resize(self.mask, (grow, n_act)) if self.mask.size else np.zeros((grow, n_act), bool)
            self.act = np.resize(self.act, grow) if self.act.size else np.zeros(grow, np.int64)
            self.w = np.resize(self.w, grow) if self.w.size else np.zeros(grow, np.float32)
        idx = (self.ptr + np.arange(b)) % cap
        self.obs[idx], self.mask[idx], self.act[idx], self.w[idx] = obs, masks, actions, weights
        self.ptr = (self.ptr + b) % cap
        self.size = min(cap, self.size + b)

    def save(self, f) -> None:
        """Write the data set, stamped with ``rounds`` (the rounds done), to the open file ``f``
        (:func:`~uam_baselines.learn.runs.save_atomic` writes it beside the round's checkpoint)."""
        n = self.size
        np.savez(f, obs=self.obs[:n], mask=self.mask[:n], act=self.act[:n], w=self.w[:n], ptr=self.ptr,
                 rounds=self.rounds)  # fmt: skip

    def load(self, path: Path, rounds: int) -> str | None:
        """Read the data set saved after round ``rounds``; returns why not if it does not fit (None: loaded)."""
        if not path.exists():
            return f"no {path.name}"
        with np.load(path) as z:
            n = z["act"].shape[0]
            if int(z["rounds"]) != rounds:
                return f"{path.name} is of round {int(z['rounds'])}, the checkpoint of round {rounds}"
            if z["obs"].shape[1:] != self.obs.shape[1:] or z["mask"].shape[1:] != self.mask.shape[1:] or n > self.cap:
                return f"{path.name} holds states of another shape or more than --max-samples"
            self.obs, self.mask, self.act, self.w = z["obs"], z["mask"], z["act"], z["w"]
            self.ptr, self.size, self.rounds = int(z["ptr"]) % self.cap, n, rounds
        return None


def _card(cfg: ImitationConfig, dim: int, n_act: int, expert_obs: str) -> dict[str, Any]:
    """The run's card before training (the loaders read ``policy`` and ``env_kwargs``)."""
    stream = cfg.env == "stream"
    if cfg.env == "parallel":
        return {
            "kind": "decentralized",
            "algorithm": "PPO (shared parameters)",
            "trainer": "imitation (DAgger)",
            "variant": "d2mav-a" if cfg.encoder == "attention" else "mlp",
            "n_aircraft": cfg.n_aircraft,
            "k_intruders": cfg.k,
            "observation_shape": [dim],
            "attention": cfg.encoder == "attention",
            "policy": cfg.policy_entry(),
            "env_kwargs": cfg.env_kwargs,
            "expert": cfg.expert,
            "recipe": asdict(cfg),
            "status": "training",
        }
    return {
        "kind": "centralized",
        "algorithm": "MaskablePPO",
        "trainer": "imitation (DAgger)",
        "env_id": STREAM if stream else MERGE,
        "n_aircraft": cfg.n_aircraft,
        "observation_shape": [dim],
        "n_actions": n_act,
        "policy": cfg.policy_entry(),
        "env_kwargs": cfg.env_kwargs,
        "expert_observation": expert_obs,
        **(
            {"stream": {"slots": cfg.slots, "demand_range": [cfg.demand_min, cfg.demand_max], "horizon": cfg.horizon}}
            if stream
            else {}
        ),  # fmt: skip
        "recipe": {**asdict(cfg), "masked": True},
        "status": "training",
    }


def _fit(policy, opt, data: _Dataset, cfg: ImitationConfig, rng: np.random.Generator, stop=None) -> int:
    """Fit the actor to the aggregated data set by weighted, masked cross-entropy; returns the
    minibatches done (fewer once ``stop`` has caught a signal: a Ctrl-C stops after this update)."""
    import torch

    policy.set_training_mode(True)
    n_batches = max(1, cfg.n_epochs * data.size // cfg.batch_size)
    if cfg.max_updates:
        n_batches = min(n_batches, cfg.max_updates)
    done = 0
    masked = cfg.env != "parallel"  # a decentralized policy has no masks: every action is allowed
    for _ in range(n_batches):
        if stop is not None and stop.signum is not None:
            break
        done += 1
        j = rng.integers(data.size, size=cfg.batch_size)
        o = torch.as_tensor(data.obs[j])
        dist = policy.get_distribution(o, action_masks=data.mask[j]) if masked else policy.get_distribution(o)
        w = torch.as_tensor(data.w[j])
        loss = -(w * dist.log_prob(torch.as_tensor(data.act[j]))).sum() / w.sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    policy.set_training_mode(False)
    return done


def _loss_weights(o: np.ndarray, expert_obs: str, cfg: ImitationConfig) -> np.ndarray:
    """Loss weight per state (of the env's observation): ``blocked_weight`` where a ``followed``
    feature is -1."""
    if expert_obs != "compliance":
        return np.ones(o.shape[0], dtype=np.float32)
    seen = (o[:, 4 * cfg.n_aircraft :] < -0.5).any(axis=1)
    return np.where(seen, cfg.blocked_weight, 1.0).astype(np.float32)


def _random_valid(masks: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """One action per row drawn uniformly among the row's valid ones (``masks`` ``(B, A)``; the
    no-op is always valid)."""
    m = np.asarray(masks, dtype=bool)
    u = rng.random(m.shape) * m  # the largest of uniform draws over the valid entries is uniform among them
    return u.argmax(axis=1)


def _greedy(policy, o: np.ndarray, m: np.ndarray | None) -> np.ndarray:
    """The policy's most probable actions under the masks (``None``: a policy without masks)."""
    import torch

    with torch.no_grad():
        t = torch.as_tensor(o)
        dist = policy.get_distribution(t) if m is None else policy.get_distribution(t, action_masks=m)
        return dist.distribution.probs.argmax(dim=1).numpy()


class _Stopped(Exception):
    """A signal caught in the middle of a decentralized round."""


class _Mixer:
    """The controller a decentralized DAgger round flies (``kind = "decentralized"``): for every
    aircraft asked, the expert's action goes into the data set, and the action flown is the
    expert's with probability ``share`` (drawn per aircraft and step), else the policy's."""

    kind = "decentralized"

    def __init__(self, policy, expert, data: _Dataset, rng: np.random.Generator, env_kwargs: dict, stop,
                 command_weight: float = 1.0, tie_weight: float = 1.0):  # fmt: skip
        self.policy, self.expert, self.data, self.rng, self.stop = policy, expert, data, rng, stop
        self.command_weight, self.tie_weight = float(command_weight), float(tie_weight)
        self.env_kwargs = dict(env_kwargs)
        self.share, self.steps, self.agree, self.bar = 1.0, 0, 0, None
        self._ones = np.ones((0, 3), dtype=bool)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.stop.signum is not None:
            raise _Stopped
        m = obs.shape[0]
        a_e = self.expert.act(obs)
        if self._ones.shape[0] < m:
            self._ones = np.ones((m, 3), dtype=bool)
        w = np.where(a_e != 1, self.command_weight, 1.0)
        if self.tie_weight != 1.0:
            w = w * np.where(self.expert.tied(obs), self.tie_weight, 1.0)
        self.data.add(obs, self._ones[:m], a_e, w.astype(np.float32))
        a = a_e
        if self.share < 1:
            a_l = _greedy(self.policy, obs, None)
            self.agree += int((a_l == a_e).sum())
            a = np.where(self.rng.random(m) < self.share, a_e, a_l)
        self.steps += m
        if self.bar is not None:
            self.bar.update(m)
        return a


class _Checked:
    """A centralized controller that raises :class:`_Stopped` once ``stop`` has caught a signal
    (a Ctrl-C in the middle of a long flight), else acts as ``inner``."""

    kind = "centralized"

    def __init__(self, inner, stop):
        self.inner, self.stop = inner, stop
        self.env_kwargs = getattr(inner, "env_kwargs", {})

    def act(self, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
        if self.stop is not None and self.stop.signum is not None:
            raise _Stopped
        return self.inner.act(obs, masks)


def _lost(ctl, scenarios, env_kwargs: dict, stop) -> list[tuple[int, int]]:
    """``(index, steps flown)`` of the scenarios ``ctl`` loses, flown in chunks of 1000."""
    out = []
    for i in range(0, len(scenarios), 1000):
        chunk = scenarios[i : i + 1000]
        recs = evaluate(_Checked(ctl, stop), chunk, env_kwargs, batch=len(chunk), episode_offset=i)
        out += [(r["episode"], int(r["length"])) for r in recs if not r["success"]]
    return out


def _hard_states(model, new_expert, cfg: ImitationConfig, k: int, dim: int, expert_obs: str, data: _Dataset,
                 stop=None) -> tuple[int, int]:  # fmt: skip
    """Round ``k``'s hard states (``cfg.hard_episodes``; raises :class:`_Stopped` on a signal).

    The policy alone (greedy) flies ``cfg.hard_episodes`` fresh episodes of the training traffic
    (round ``k``'s own seed); the expert flies the ones it loses, and those the expert wins are
    flown again by the policy, the expert asked on every step; the policy's states of the last
    ``cfg.hard_window`` s before the end of its first flight go into ``data`` with the expert's
    labels, weighing ``cfg.hard_weight``. ``new_expert()`` makes the expert (a fresh one for each
    flight: a rule with a memory starts it clean). Returns the episodes the policy lost and those
    of them the expert won."""
    scen = sample_scenarios(_round_seed(cfg.seed, k + (1 << 20)), cfg.hard_episodes, cfg.traffic)
    lost = _lost(SB3Centralized(model, True, env_kwargs=cfg.env_kwargs), scen, cfg.env_kwargs, stop)
    if not lost:
        return 0, 0
    theirs = {**cfg.env_kwargs, "observation": expert_obs}
    failed = {j for j, _ in _lost(new_expert(), [scen[i] for i, _ in lost], theirs, stop)}
    saved = [(scen[i], end) for j, (i, end) in enumerate(lost) if j not in failed]
    if not saved:
        return len(lost), 0
    expert = new_expert()
    p = merge_arguments(n_aircraft=cfg.n_aircraft, **{n: v for n, v in theirs.items() if n != "observation"})
    sim = BatchSim(p["sector"], cfg.n_aircraft, len(saved))
    step = CentralizedStep(sim, p["reward"], expert_obs)
    rows = np.arange(len(saved))
    sim.load(rows, [sc for sc, _ in saved])
    step.clear(rows)
    first = np.array([end for _, end in saved]) - round(cfg.hard_window / p["sector"].dt)
    obs, t = step.observe(), 0
    while not sim.terminated.all():
        if stop is not None and stop.signum is not None:
            raise _Stopped
        live = ~sim.terminated
        masks = step.masks()
        a = np.zeros(len(saved), dtype=np.int64)
        a[live] = _greedy(model.policy, np.asarray(obs[live, :dim], dtype=np.float32), masks[live])
        # the expert is asked on every step of every flight (a rule with a memory sees the whole
        # episode); the states of the last hard_window s are kept
        rows = np.flatnonzero(live)
        labels = np.asarray(expert.act(obs[rows], masks[rows]), dtype=np.int64).reshape(-1)
        near = t >= first[rows]
        if near.any():
            keep = rows[near]
            data.add(np.asarray(obs[keep, :dim], dtype=np.float32), masks[keep], labels[near],
                     np.full(keep.size, cfg.hard_weight, dtype=np.float32))  # fmt: skip
        step(a, rows=live)
        obs, t = step.observe(), t + 1
    return len(lost), len(saved)


def _round_seed(seed: int, k: int) -> int:
    """The seed of round ``k``'s training episodes (``env="parallel"``), apart from the held-out ones."""
    return int(np.random.SeedSequence([seed, k, 29]).generate_state(1)[0])


def _evaluation(ctl, scenarios, cfg: ImitationConfig) -> dict:
    """A round's evaluation on the held-out scenarios (or streams): :func:`uam.metrics.summarize`'s
    figures (or :func:`_stream_evaluation`'s)."""
    if cfg.env == "stream":
        return _stream_evaluation(ctl, scenarios, cfg.stream_params(cfg.eval_horizon), cfg.traffic)
    s = summarize(evaluate(ctl, scenarios, cfg.env_kwargs, batch=len(scenarios)))
    if cfg.env == "parallel":  # the objective's return, as the centralized runs log it (not the local reward's)
        s["mean_return"] = s[f"mean_return_{cfg.objective}"]
    return s


def train_imitation(
    cfg: ImitationConfig,
    out_dir: str | Path,
    resume: bool = False,
    progress_bar: bool = True,
    verbose: int = 0,
    say=None,
) -> dict:
    """Run DAgger (module docstring); returns the card (``status`` ``"done"`` or ``"interrupted"``).

    The run folder is kept as the PPO trainers keep theirs (:mod:`uam_baselines.learn.runs`):
    the same ``evaluations.csv`` columns (plus :data:`IMITATION_COLUMNS`' own), best model,
    checkpoints, Ctrl-C and card."""
    import torch

    from uam_baselines.learn.training import set_torch_threads  # SB3 (the train extra)

    set_torch_threads(1)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    model = _new_model(cfg)
    policy = model.policy
    initial = cfg.initial_weights()
    if initial is not None:
        policy.load_state_dict(initial)
    start_round, wall_before = 0, 0.0
    old: dict = {}
    if resume:
        found = checkpoints(out)
        check(bool(found), "resume", f"a run folder with checkpoints under {out / 'checkpoints'}", str(out))
        policy.load_state_dict(read_tensors(found[0]))
        old = read_card(out / "card.json") if (out / "card.json").exists() else {}
        start_round = int(old.get("rounds_done") or 0)
        wall_before = float(old.get("wall_time_s") or 0.0)
    opt = torch.optim.Adam(policy.parameters(), lr=cfg.learning_rate)
    # FCFS-blockage reads the compliance features; a policy on the paper's observation learns from
    # it all the same (a privileged expert): the env keeps them, the policy gets the first 3N values
    expert_obs = "compliance" if cfg.expert == "fcfs-blockage" else cfg.observation
    stream = cfg.env == "stream"
    parallel = cfg.env == "parallel"

    def new_expert():
        return make_expert(cfg.expert, "paper" if parallel else expert_obs, STREAM if stream else MERGE,
                           SectorParams(accel=cfg.accel), cfg.expert_policy or None)  # fmt: skip

    expert = new_expert()
    env_kwargs = cfg.env_kwargs
    if parallel:  # the rounds fly the ParallelEnv's episodes through the evaluator (uam.local's rules)
        expert_obs = "local"
        venv = None
        dim, n_act = local_observation_size(cfg.k), 3
    else:
        if stream:
            venv = MergeStreamVectorEnv(num_envs=cfg.n_envs, **{**cfg.env_arguments(), "observation": expert_obs})
        else:  # episodes per sub-env, as when the shipped policies were trained
            kw = {**cfg.env_arguments(), "observation": expert_obs}
            venv = MergeVectorEnv(num_envs=cfg.n_envs, sampler="per-env", **kw)
        dim = observation_size(cfg.observation, cfg.n_aircraft)
        n_act = venv.single_action_space.n
    data = _Dataset(cfg.max_samples, dim, n_act)
    if resume:
        why = data.load(out / DATASET, start_round)
        if say:
            say(f"resumed with the data set of the {start_round} rounds done ({data.size:,} states)" if why is None
                else f"resumed with a fresh data set: {why}")  # fmt: skip
    rng = np.random.default_rng([cfg.seed, 17])
    if stream:
        scen = sample_streams(EVAL_SEED, cfg.eval_streams, cfg.stream_params(cfg.eval_horizon), cfg.traffic)
    else:
        scen = sample_scenarios(EVAL_SEED, cfg.eval_episodes, cfg.traffic)
    card = _card(cfg, dim, n_act, expert_obs)
    if resume and old.get("recipe") and json.loads(json.dumps(old["recipe"])) != json.loads(json.dumps(card["recipe"])):
        # a resumed run with other flags: keep what the earlier segments were trained with
        card["earlier_recipes"] = [*old.get("earlier_recipes", []), {**old["recipe"], "rounds_done": start_round}]
    log = EvaluationLog(
        out, IMITATION_COLUMNS + (STREAM_COLUMNS if stream else []) + (HARD_COLUMNS if cfg.hard_episodes else [])
    )
    rows = log.start(keep=(lambda r: True) if resume else None)
    if resume and rows and old.get("recipe", {}).get("traffic") != json.loads(json.dumps(asdict(cfg.traffic))):
        # another traffic: the held-out scenarios change, so earlier returns do not compare
        log.best_return = -np.inf
        if say:
            say("resumed with another traffic distribution: the best model is chosen among the new rounds")
    write_card(out / "card.json", card)
    if say:
        what = (
            f"rounds of {cfg.n_envs} episodes until {cfg.total_timesteps:,} aircraft decisions"
            if parallel
            else f"{cfg.rounds} rounds of {cfg.n_envs} x {cfg.steps_per_round} steps"
        )
        say(
            f"imitating {cfg.expert} into {out}/ for {what}: card.json, evaluations.csv every round, "
            "best_model.zip, checkpoints/, final_model.zip; Ctrl-C saves and stops"
        )
    if parallel:
        steps = int(old.get("timesteps") or 0) if resume else 0
        total = cfg.total_timesteps
    else:
        steps = start_round * cfg.n_envs * cfg.steps_per_round
        total = cfg.rounds * cfg.n_envs * cfg.steps_per_round
    bar = None
    if progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=total, unit="step", desc="DAgger")
        bar.update(steps)
    if not parallel:
        obs, _ = venv.reset(seed=[cfg.seed * 100_003 + i for i in range(cfg.n_envs)])
    t0 = time.time()
    eval_s = 0.0
    done_rounds = start_round
    stop = SaveAndStop(say)
    mixer = (
        _Mixer(policy, expert, data, rng, env_kwargs, stop, cfg.command_weight, cfg.tie_weight) if parallel else None
    )
    if mixer is not None:
        mixer.bar = bar

    with stop:
        for k in range(start_round, 1 << 62 if parallel else cfg.rounds):
            if parallel and steps >= cfg.total_timesteps:
                break
            share = cfg.expert_share**k
            agree = 0
            if parallel:  # a round of whole episodes of the training traffic, flown through the ParallelEnv's rules
                mixer.share, mixer.steps, mixer.agree = share, 0, 0
                try:
                    evaluate(mixer, sample_scenarios(_round_seed(cfg.seed, k), cfg.n_envs, cfg.traffic),
                             env_kwargs, batch=cfg.n_envs)  # fmt: skip
                except _Stopped:
                    break
                steps += mixer.steps
                agree = mixer.agree
            for _ in range(0 if parallel else cfg.steps_per_round):
                if stop.signum is not None:
                    break
                masks = venv.action_masks()
                a_e = expert.act(obs, masks)
                mine = obs[:, :dim]  # what the policy sees
                a = a_e
                w = _loss_weights(obs, expert_obs, cfg)
                if share < 1 or cfg.disagree_weight != 1:
                    a_l = _greedy(policy, mine, masks)
                    w = w * np.where(a_l != a_e, np.float32(cfg.disagree_weight), np.float32(1))
                if share < 1:
                    agree += int((a_l == a_e).sum())
                    a = np.where(rng.random(cfg.n_envs) < share, a_e, a_l)
                if cfg.noise > 0:  # drawn only then: a recipe without noise keeps its random stream
                    a = np.where(rng.random(cfg.n_envs) < cfg.noise, _random_valid(masks, rng), a)
                data.add(mine, masks, a_e, w)
                obs, _, _, _ = venv.step_arrays(a.astype(np.int64))
                steps += cfg.n_envs
                if bar is not None:
                    bar.update(cfg.n_envs)
            if stop.signum is not None:
                break
            if cfg.learning_rate_final is not None:  # geometric from --lr to --lr-final over the steps
                frac = min(1.0, steps / cfg.total_timesteps)
                for g in opt.param_groups:
                    g["lr"] = cfg.learning_rate * (cfg.learning_rate_final / cfg.learning_rate) ** frac
            hard = saved = None
            if cfg.hard_episodes:  # the policy's own lost episodes, before the fit
                if say:
                    say(f"round {k}: the policy alone flies {cfg.hard_episodes} fresh episodes")
                try:
                    hard, saved = _hard_states(model, new_expert, cfg, k, dim, expert_obs, data, stop)
                except _Stopped:
                    break
                if say:
                    say(f"round {k}: the policy alone lost {hard} of {cfg.hard_episodes} fresh episodes, the expert "
                        f"won {saved} of them; their states are in the data set ({data.size:,} states)")  # fmt: skip
            _fit(policy, opt, data, cfg, rng, stop)
            if stop.signum is not None:  # the round's evaluation (minutes in the stream) is skipped
                break
            done_rounds = k + 1
            te = time.time()
            ctl = SB3Decentralized(model, cfg.k) if parallel else SB3Centralized(model, True, env_kwargs=env_kwargs)
            s = _evaluation(ctl, scen, cfg)
            eval_s += time.time() - te
            wall = wall_before + time.time() - t0
            asked = mixer.steps if parallel else cfg.n_envs * cfg.steps_per_round
            row = {
                **evaluation_row(steps, wall, wall - eval_s, s),
                "accuracy": agree / max(asked, 1) if share < 1 else float("nan"),
                "expert_share": share,
                "samples": data.size,
                **{k: s[k] for k in (STREAM_COLUMNS if stream else [])},
                **({"hard_lost": hard, "hard_saved": saved} if cfg.hard_episodes else {}),
            }
            if say and verbose:
                say(f"round {k}: {row}")
            model.num_timesteps = steps
            save_atomic(model, checkpoint_path(out, steps))
            data.rounds = done_rounds
            save_atomic(data, out / DATASET)
            log.record(row, model)
            write_card(out / "card.json", {**card, "timesteps": steps, "rounds_done": done_rounds})
    if bar is not None:
        bar.close()
    interrupted = stop.signum is not None
    model.num_timesteps = steps
    wall = time.time() - t0
    finish_run(
        model,
        out,
        card,
        interrupted,
        timesteps=int(steps),
        rounds_done=done_rounds,
        wall_time_s=round(wall_before + wall, 1),
        steps_per_s=round(steps / max(wall_before + wall, 1e-9), 1),
        best_eval_mean_return=float(log.best_return),
        first_step_eval_success_99=log.first_99,
        interrupted_by=signal.Signals(stop.signum).name if interrupted else None,
        stopped_at_success=False,
    )
    if interrupted and say:
        say(
            f"interrupted at step {steps:,}: saved {out / 'final_model.zip'} and {out / 'card.json'} "
            "(status 'interrupted'); continue with the same command and --resume"
        )
    return card
