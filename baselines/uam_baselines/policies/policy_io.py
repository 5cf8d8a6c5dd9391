"""Policy files as data: load a policy ``.zip`` without running any code from it.

An SB3 ``.zip`` holds the network weights (``policy.pth``, ``policy.optimizer.pth``:
torch tensor files) and a ``data`` member in which SB3 stores classes, spaces and
schedules as cloudpickle blobs (``":serialized:"`` entries). SB3's ``load``
unpickles those blobs, so a policy file handed to ``PPO.load`` can run any code
it likes. Nothing here does that:

* the weights are read with ``torch.load(..., weights_only=True)``;
* the architecture, spaces and env options come from the policy's JSON card
  (``<name>.json`` beside the ``.zip``, else the run's ``card.json``), checked
  field by field;
* the policy object is built from the card (an SB3 ``ActorCriticPolicy`` or
  sb3-contrib ``MaskableActorCriticPolicy``) and the weights must match it key
  by key and shape by shape;
* from ``data`` only two plain integers are read with :func:`json.loads`, to
  resume a training run (:func:`load_model_for_resume`).

Every problem is a ``ValueError`` naming the file.

Cards written by the trainers carry a ``"policy"`` entry::

    "policy": {"net_arch": {"pi": [64, 64], "vf": [64, 64]}, "activation": "tanh",
               "ortho_init": true, "features_extractor": null}

(``"features_extractor": {"class": "IntruderAttention", "embed": 32, "heads": 2}``
for D2MAV-A). Older cards (the shipped ones) have no such entry; their
architecture is derived from ``recipe.net_arch`` and ``attention``.
"""

from __future__ import annotations

import importlib
import io
import json
import pickle
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

from uam.centralized import OBSERVATIONS, observation_size
from uam.parallel import MergeParallelEnv
from uam.step import SLOT_SIZES
from uam_baselines.policies.cards import policy_files

__all__ = [
    "POLICY_MEMBER",
    "OPTIMIZER_MEMBER",
    "DATA_MEMBER",
    "ACTIVATIONS",
    "FEATURES_EXTRACTORS",
    "PolicySpec",
    "LoadedPolicy",
    "policy_spec",
    "read_member",
    "read_tensors",
    "read_counters",
    "check_state_dict",
    "spaces_for",
    "extractor_class",
    "build_policy",
    "load_policy_file",
    "load_model_for_resume",
]

POLICY_MEMBER = "policy.pth"
OPTIMIZER_MEMBER = "policy.optimizer.pth"
DATA_MEMBER = "data"
MAX_MEMBER_BYTES = 512 * 2**20
"""Larger members are refused (the policies here are well under 1 MB)."""
MAX_LAYERS, MAX_WIDTH, MAX_COUNT = 16, 4096, 1000
"""Bounds on what a card may ask to build (a card is checked before any tensor is allocated)."""

ACTIVATIONS = {"tanh": "Tanh", "relu": "ReLU"}
"""Card name -> ``torch.nn`` class name."""

FEATURES_EXTRACTORS = {
    "IntruderAttention": ("uam_baselines.policies.extractors", "IntruderAttention"),
    "SlotAttention": ("uam_baselines.policies.slots", "SlotAttention"),
    "SlotEquivariant": ("uam_baselines.policies.slots", "SlotEquivariant"),
}
"""The features extractors a card may name (class name -> module, attribute); nothing else is imported."""

CENTRALIZED_ALGORITHMS = ("PPO", "MaskablePPO")
DECENTRALIZED_ALGORITHMS = ("PPO (shared parameters)", "PPO")
DEFAULT_ATTENTION = {"class": "IntruderAttention", "embed": 32, "heads": 2}


# -- files -------------------------------------------------------------------
def read_member(zip_path: str | Path, member: str) -> bytes:
    """The bytes of one member of a policy ``.zip``; ``ValueError`` naming the file if the
    archive is truncated or corrupt or lacks the member."""
    try:
        with zipfile.ZipFile(zip_path) as zf:
            infos = zf.infolist()
            if not infos or min(i.header_offset for i in infos) != 0:
                # a cut-off file can expose the directory of a zip stored inside it (policy.pth is one)
                raise ValueError(
                    f"policy {zip_path} is not a readable zip archive (truncated or corrupt? "
                    "its directory does not describe the file from its first byte)"
                )
            try:
                info = zf.getinfo(member)
            except KeyError:
                raise ValueError(
                    f"policy {zip_path} has no member {member!r} (has {sorted(zf.namelist())}); "
                    "a Stable-Baselines3 policy .zip holds data, policy.pth and policy.optimizer.pth"
                ) from None
            if info.file_size > MAX_MEMBER_BYTES:
                raise ValueError(f"policy {zip_path} member {member!r} is {info.file_size} bytes; refused")
            return zf.read(info)
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError, RuntimeError) as e:
        raise ValueError(
            f"policy {zip_path} is not a readable zip archive (truncated or corrupt? {type(e).__name__}: {e})"
        ) from None


def read_tensors(zip_path: str | Path, member: str = POLICY_MEMBER) -> Any:
    """A torch file inside a policy ``.zip``, loaded with ``weights_only=True`` (tensors and
    plain containers only: no code runs)."""
    import torch

    raw = read_member(zip_path, member)
    try:
        return torch.load(io.BytesIO(raw), map_location="cpu", weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, TypeError, AttributeError, KeyError) as e:
        msg = " ".join(str(e).split())[:300]
        raise ValueError(
            f"policy {zip_path} member {member!r} is not a plain tensor file "
            f"(refused by torch.load(weights_only=True): {type(e).__name__}: {msg})"
        ) from None


def read_counters(zip_path: str | Path) -> dict[str, int]:
    """``num_timesteps`` and ``_n_updates`` from the zip's ``data`` member, read with
    :func:`json.loads` as plain integers (no ``":serialized:"`` entry is decoded)."""
    raw = read_member(zip_path, DATA_MEMBER)
    try:
        data = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"policy {zip_path} member 'data' is not JSON ({type(e).__name__}: {e})") from None
    if not isinstance(data, dict):
        raise ValueError(f"policy {zip_path} member 'data' must be a JSON object; got {type(data).__name__}")
    out = {}
    for key in ("num_timesteps", "_n_updates"):
        v = data.get(key)
        if not (type(v) is int and v >= 0):
            raise ValueError(f"policy {zip_path} member 'data' field {key!r} must be an integer >= 0; got {v!r}")
        out[key] = v
    return out


# -- cards -> architecture -----------------------------------------------------
@dataclass(frozen=True)
class PolicySpec:
    """What a card says about the network: enough to rebuild it without the zip's pickles."""

    kind: str
    algorithm: str
    """``"PPO"`` or ``"MaskablePPO"`` (the policy class: ActorCriticPolicy / MaskableActorCriticPolicy)."""
    net_arch: dict[str, list[int]]
    activation: str
    ortho_init: bool
    features_extractor: dict | None
    n_aircraft: int | None
    k_intruders: int | None = None
    env_kwargs: dict = field(default_factory=dict)
    """Options of the env the policy was trained on (centralized: ``uam/Merge-v0`` keywords)."""

    @property
    def masked(self) -> bool:
        return self.algorithm == "MaskablePPO"

    def describe(self) -> str:
        fe = self.features_extractor["class"] if self.features_extractor else "none"
        return (
            f"{self.algorithm}, net_arch pi={self.net_arch['pi']} vf={self.net_arch['vf']}, "
            f"{self.activation}, features extractor {fe}"
        )


def _bad(card_path, name: str, allowed: str, value) -> ValueError:
    return ValueError(f"policy card {card_path} field {name!r} must be {allowed}; got {value!r}")


def _get(card: dict, dotted: str, card_path, required: bool = True, default=None):
    cur: Any = card
    for part in dotted.split("."):
        if not isinstance(cur, dict) or part not in cur:
            if required:
                raise ValueError(f"policy card {card_path} has no field {dotted!r} (needed to rebuild the policy)")
            return default
        cur = cur[part]
    return cur


def _is_int(v) -> bool:
    return type(v) is int


def _layers(card_path, name: str, v) -> list[int]:
    if not (isinstance(v, list) and len(v) <= MAX_LAYERS and all(_is_int(x) and 1 <= x <= MAX_WIDTH for x in v)):
        raise _bad(card_path, name, f"a list of at most {MAX_LAYERS} layer widths in 1..{MAX_WIDTH}", v)
    return list(v)


def _pos_int(card_path, name: str, v, hi: int = MAX_COUNT) -> int:
    if not (_is_int(v) and 1 <= v <= hi):
        raise _bad(card_path, name, f"an integer in 1..{hi}", v)
    return v


def _features_extractor(card_path, name: str, v) -> dict | None:
    if v is None:
        return None
    if not isinstance(v, dict) or v.get("class") not in FEATURES_EXTRACTORS:
        raise _bad(card_path, name, f"null or an object with 'class' one of {sorted(FEATURES_EXTRACTORS)}", v)
    if v["class"] == "IntruderAttention":
        embed = _pos_int(card_path, f"{name}.embed", v.get("embed"), MAX_WIDTH)
        heads = _pos_int(card_path, f"{name}.heads", v.get("heads"), 64)
        if embed % heads:
            raise _bad(card_path, f"{name}.embed", f"a multiple of heads ({heads})", embed)
        extra = sorted(set(v) - {"class", "embed", "heads", "layers"})
        if extra:
            raise _bad(card_path, name, "an object with keys class, embed, heads (and layers)", v)
        layers = v.get("layers", 0)
        if not (_is_int(layers) and 0 <= layers <= MAX_LAYERS):
            raise _bad(card_path, f"{name}.layers", f"an integer in 0..{MAX_LAYERS}", layers)
        out = {"class": "IntruderAttention", "embed": embed, "heads": heads}
        return {**out, "layers": layers} if layers else out
    if v["class"] == "SlotAttention":
        slots = _pos_int(card_path, f"{name}.slots", v.get("slots"))
        embed = _pos_int(card_path, f"{name}.embed", v.get("embed"), MAX_WIDTH)
        heads = _pos_int(card_path, f"{name}.heads", v.get("heads"), 64)
        layers = _pos_int(card_path, f"{name}.layers", v.get("layers"), MAX_LAYERS)
        if embed % heads:
            raise _bad(card_path, f"{name}.embed", f"a multiple of heads ({heads})", embed)
        extra = sorted(set(v) - {"class", "slots", "embed", "heads", "layers"})
        if extra:
            raise _bad(card_path, name, "an object with keys class, slots, embed, heads, layers", v)
        return {"class": "SlotAttention", "slots": slots, "embed": embed, "heads": heads, "layers": layers}
    if v["class"] == "SlotEquivariant":
        per = v.get("per_slot")
        if per not in SLOT_SIZES or type(per) is not int:
            raise _bad(card_path, f"{name}.per_slot", f"one of {list(SLOT_SIZES)} (uam.step.observation_blocks)", per)
        embed = _pos_int(card_path, f"{name}.embed", v.get("embed"), MAX_WIDTH)
        heads = _pos_int(card_path, f"{name}.heads", v.get("heads"), 64)
        layers = _pos_int(card_path, f"{name}.layers", v.get("layers"), MAX_LAYERS)
        if embed % heads:
            raise _bad(card_path, f"{name}.embed", f"a multiple of heads ({heads})", embed)
        extra = sorted(set(v) - {"class", "per_slot", "embed", "heads", "layers"})
        if extra:
            raise _bad(card_path, name, "an object with keys class, per_slot, embed, heads, layers", v)
        return {"class": "SlotEquivariant", "per_slot": per, "embed": embed, "heads": heads, "layers": layers}
    raise _bad(card_path, name, "a known features extractor", v)  # pragma: no cover


def policy_spec(card: dict, card_path: str | Path) -> PolicySpec:
    """The network a card describes, every field checked (``ValueError`` naming the card)."""
    kind = card.get("kind")
    if kind not in ("centralized", "decentralized"):
        raise _bad(card_path, "kind", "'centralized' or 'decentralized'", kind)
    algo = card.get("algorithm")
    allowed = CENTRALIZED_ALGORITHMS if kind == "centralized" else DECENTRALIZED_ALGORITHMS
    if algo not in allowed:
        raise _bad(card_path, "algorithm", f"one of {list(allowed)} for a {kind} policy", algo)
    algorithm = "MaskablePPO" if algo == "MaskablePPO" else "PPO"
    n = card.get("n_aircraft")
    if n is not None or kind == "centralized":
        n = _pos_int(card_path, "n_aircraft", n)

    k = None
    attention = None
    if kind == "decentralized":
        k = _pos_int(card_path, "k_intruders", card.get("k_intruders"))
        attention = card.get("attention")
        if attention is not None and type(attention) is not bool:
            raise _bad(card_path, "attention", "true or false", attention)

    entry = card.get("policy")
    if entry is not None:
        if not isinstance(entry, dict):
            raise _bad(card_path, "policy", "an object (net_arch, activation, ortho_init, features_extractor)", entry)
        arch = _get(entry, "net_arch", card_path)
        if not (isinstance(arch, dict) and set(arch) == {"pi", "vf"}):
            raise _bad(card_path, "policy.net_arch", "an object with lists 'pi' and 'vf'", arch)
        net_arch = {h: _layers(card_path, f"policy.net_arch.{h}", arch[h]) for h in ("pi", "vf")}
        activation = entry.get("activation", "tanh")
        ortho = entry.get("ortho_init", True)
        if type(ortho) is not bool:
            raise _bad(card_path, "policy.ortho_init", "true or false", ortho)
        fe = _features_extractor(card_path, "policy.features_extractor", entry.get("features_extractor"))
    else:  # cards written before the "policy" entry: the shared recipe (tanh, orthogonal init)
        layers = _layers(card_path, "recipe.net_arch", _get(card, "recipe.net_arch", card_path))
        net_arch = {"pi": list(layers), "vf": list(layers)}
        activation, ortho = "tanh", True
        if kind == "decentralized" and attention is None:
            raise ValueError(f"policy card {card_path} has no field 'attention' (needed to rebuild the policy)")
        fe = dict(DEFAULT_ATTENTION) if attention else None
    if activation not in ACTIVATIONS:
        raise _bad(card_path, "policy.activation", f"one of {sorted(ACTIVATIONS)}", activation)
    if kind == "centralized" and fe is not None and fe["class"] not in ("SlotAttention", "SlotEquivariant"):
        raise _bad(
            card_path,
            "policy.features_extractor",
            "null, SlotAttention or SlotEquivariant for a centralized policy",
            fe,
        )
    if fe is not None and fe["class"] == "SlotEquivariant":
        if net_arch != {"pi": [], "vf": []}:
            raise _bad(card_path, "policy.net_arch", "empty pi and vf with SlotEquivariant (per-slot heads)", net_arch)
        if algorithm != "MaskablePPO":
            raise _bad(card_path, "algorithm", "'MaskablePPO' with SlotEquivariant", algo)
    if kind == "decentralized" and fe is not None and fe["class"] != "IntruderAttention":
        raise _bad(card_path, "policy.features_extractor", "null or IntruderAttention for a decentralized policy", fe)
    if fe is not None and fe["class"] == "SlotAttention" and fe["slots"] != n:
        raise _bad(card_path, "policy.features_extractor.slots", f"{n} (n_aircraft)", fe["slots"])
    if attention is not None and attention != (fe is not None):
        raise _bad(card_path, "attention", f"{fe is not None} (the card's features extractor is {fe})", attention)

    masked = _get(card, "recipe.masked", card_path, required=False)
    if masked is not None and masked != (algorithm == "MaskablePPO"):
        raise _bad(card_path, "recipe.masked", f"{algorithm == 'MaskablePPO'} for algorithm {algo!r}", masked)

    env_kwargs: dict = {}
    if kind == "centralized":
        ek = card.get("env_kwargs", _get(card, "recipe.env_kwargs", card_path, required=False, default={}))
        if not (isinstance(ek, dict) and all(isinstance(key, str) and key.isidentifier() for key in ek)):
            raise _bad(card_path, "recipe.env_kwargs", "an object of uam/Merge-v0 keyword arguments", ek)
        for key in ("render_mode", "n_aircraft", "sector", "traffic", "reward"):
            if key in ek:  # set by the card's other fields or by whoever flies the policy
                raise _bad(card_path, "recipe.env_kwargs", f"keyword arguments other than {key!r}", ek)
        env_kwargs = {key: tuple(v) if isinstance(v, list) else v for key, v in ek.items()}
        obs_kind = env_kwargs.get("observation", "paper")
        if obs_kind not in OBSERVATIONS:
            raise _bad(card_path, "recipe.env_kwargs.observation", f"one of {list(OBSERVATIONS)}", obs_kind)

    shape = card.get("observation_shape")
    if kind == "centralized":
        want = [observation_size(env_kwargs.get("observation", "paper"), n)]
    else:
        want = [4 + 5 * k]
    if shape is not None and shape != want:
        raise _bad(card_path, "observation_shape", f"{want} (from n_aircraft / k_intruders and the observation)", shape)
    if kind == "centralized":
        na = card.get("n_actions")
        if na is not None and na != 2 * n + 1:
            raise _bad(card_path, "n_actions", f"{2 * n + 1} (2 n_aircraft + 1)", na)
    return PolicySpec(kind, algorithm, net_arch, activation, ortho, fe, n, k, env_kwargs)


# -- building and loading ------------------------------------------------------
def extractor_class(name: str):
    """The features extractor class a card names (only those of :data:`FEATURES_EXTRACTORS`)."""
    module, attr = FEATURES_EXTRACTORS[name]
    return getattr(importlib.import_module(module), attr)


def spaces_for(spec: PolicySpec):
    """Observation and action spaces of the env a policy flies (from the card, never the zip)."""
    if spec.kind == "centralized":
        n = spec.n_aircraft
        d = observation_size(spec.env_kwargs.get("observation", "paper"), n)
        return gymnasium.spaces.Box(-1.0, 1.0, (d,), dtype=np.float32), gymnasium.spaces.Discrete(2 * n + 1)
    env = MergeParallelEnv(k_intruders=spec.k_intruders)
    agent = env.possible_agents[0]
    return env.observation_space(agent), env.action_space(agent)


class _NoOptimizer:
    """The optimizer of a policy built to fly: none. SB3 builds one in every policy's ``_build``,
    and a ``torch.optim`` optimizer's first construction imports ``torch._dynamo`` (~2 s of a
    command that only flies the policy); weights are loaded, never trained, here."""

    def __init__(self, params, lr=None, **kwargs):
        self.param_groups: list = []

    def state_dict(self) -> dict:
        return {"state": {}, "param_groups": []}


def build_policy(spec: PolicySpec, observation_space=None, action_space=None):
    """A fresh SB3 policy of the architecture ``spec`` describes (CPU, evaluation mode).

    The initialisation draws from a forked torch RNG, so loading a policy does not
    move the caller's random stream."""
    import torch
    from torch import nn

    if observation_space is None or action_space is None:
        observation_space, action_space = spaces_for(spec)
    kw: dict[str, Any] = dict(
        net_arch={"pi": list(spec.net_arch["pi"]), "vf": list(spec.net_arch["vf"])},
        activation_fn=getattr(nn, ACTIVATIONS[spec.activation]),
        ortho_init=spec.ortho_init,
    )
    if spec.features_extractor:
        fe = dict(spec.features_extractor)
        kw["features_extractor_class"] = extractor_class(fe.pop("class"))
        kw["features_extractor_kwargs"] = fe
    if spec.features_extractor and spec.features_extractor["class"] == "SlotEquivariant":
        from uam_baselines.policies.slots import SlotPolicy as cls
    elif spec.masked:
        from sb3_contrib.common.maskable.policies import MaskableActorCriticPolicy as cls
    else:
        from stable_baselines3.common.policies import ActorCriticPolicy as cls

        kw["use_sde"] = False
    kw["optimizer_class"] = _NoOptimizer  # a flown policy is never stepped (resuming builds SB3's own model)
    with torch.random.fork_rng(devices=[]):
        policy = cls(observation_space, action_space, lambda _: 0.0, **kw)
    policy = policy.to("cpu")
    policy.set_training_mode(False)
    return policy


def check_state_dict(module, state: Any, zip_path, what: str) -> None:
    """``state`` must hold exactly ``module``'s tensors (keys, shapes, dtypes), all finite."""
    import torch

    if not (isinstance(state, dict) and all(isinstance(k, str) for k in state)):
        raise ValueError(f"policy {zip_path} member {POLICY_MEMBER!r} must be a state dict; got {type(state).__name__}")
    want = module.state_dict()
    problems = []
    missing = [k for k in want if k not in state]
    unexpected = [k for k in state if k not in want]
    if missing:
        problems.append(f"missing {_few(missing)}")
    if unexpected:
        problems.append(f"unexpected {_few(unexpected)}")
    wrong = []
    for k, ref in want.items():
        v = state.get(k)
        if v is None:
            continue
        if not isinstance(v, torch.Tensor):
            wrong.append(f"{k} is a {type(v).__name__}, not a tensor")
        elif tuple(v.shape) != tuple(ref.shape):
            wrong.append(f"{k} has shape {tuple(v.shape)}, expected {tuple(ref.shape)}")
        elif v.dtype != ref.dtype:
            wrong.append(f"{k} has dtype {v.dtype}, expected {ref.dtype}")
        elif v.is_floating_point() and not bool(torch.isfinite(v).all()):
            wrong.append(f"{k} holds NaN or inf")
    if wrong:
        problems.append(_few(wrong))
    if problems:
        raise ValueError(f"policy {zip_path} does not match {what}: " + "; ".join(problems))


def _few(items: list[str], n: int = 4) -> str:
    shown = ", ".join(items[:n])
    return shown + (f" and {len(items) - n} more" if len(items) > n else "")


class LoadedPolicy:
    """An SB3 policy built from a card, weights loaded as data: what a controller uses of an
    SB3 model (``policy``, ``observation_space``, ``action_space``, ``predict``)."""

    def __init__(self, policy, spec: PolicySpec, path: Path, card: dict):
        self.policy = policy
        self.spec = spec
        self.path = Path(path)
        self.card = card
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space

    def predict(self, observation, state=None, episode_start=None, deterministic: bool = False, **kwargs):
        return self.policy.predict(observation, state, episode_start, deterministic, **kwargs)

    def __repr__(self) -> str:
        return f"LoadedPolicy({str(self.path)!r}, {self.spec.describe()})"


def load_policy_file(path: str | Path, kind: str | None = None) -> LoadedPolicy:
    """Load a policy ``.zip`` as data (see the module docstring): card -> architecture ->
    policy object; weights from ``policy.pth`` with ``weights_only=True``."""
    import torch

    torch.set_num_threads(1)  # small MLPs run fastest on one thread
    zip_path, card_path, card = policy_files(path, kind)
    spec = policy_spec(card, card_path)
    policy = build_policy(spec)
    state = read_tensors(zip_path, POLICY_MEMBER)
    obs = tuple(policy.observation_space.shape)
    n_act = policy.action_space.n
    what = f"the policy its card {card_path} describes ({spec.describe()}, observation {obs}, {n_act} actions)"
    check_state_dict(policy, state, zip_path, what)
    policy.load_state_dict(state, strict=True)
    policy.set_training_mode(False)
    return LoadedPolicy(policy, spec, zip_path, card)


# -- resuming a training run ---------------------------------------------------
def _check_optimizer_state(optimizer, state: Any, zip_path) -> None:
    import torch

    def bad(why: str) -> ValueError:
        return ValueError(f"policy {zip_path} member {OPTIMIZER_MEMBER!r} does not fit the model's optimizer: {why}")

    ok = isinstance(state, dict) and isinstance(state.get("state"), dict)
    if not (ok and isinstance(state.get("param_groups"), list)):
        raise bad("not an optimizer state dict (state, param_groups)")
    ours = optimizer.state_dict()["param_groups"]
    theirs = state["param_groups"]
    if len(theirs) != len(ours) or any(
        not isinstance(g, dict) or not isinstance(g.get("params"), list) or len(g["params"]) != len(o["params"])
        for g, o in zip(theirs, ours)
    ):
        raise bad("parameter groups differ")
    params = [p for group in optimizer.param_groups for p in group["params"]]
    ids = [i for g in theirs for i in g["params"]]
    shapes = dict(zip(ids, (tuple(p.shape) for p in params)))
    for pid, st in state["state"].items():
        if pid not in shapes or not isinstance(st, dict):
            raise bad(f"state for unknown parameter {pid!r}")
        for key, v in st.items():
            if isinstance(v, torch.Tensor) and v.dim() > 0 and tuple(v.shape) != shapes[pid]:
                raise bad(f"{key} of parameter {pid} has shape {tuple(v.shape)}, expected {shapes[pid]}")


def load_model_for_resume(algo_cls, zip_path, card: dict, env, ppo_kwargs: dict):
    """A model to continue a training run from a checkpoint, loading only data.

    Creates ``algo_cls("MlpPolicy", env, **ppo_kwargs)`` (the recipe decides the
    architecture), then loads the weights (``policy.pth``) and the optimizer state
    (``policy.optimizer.pth``) with ``torch.load(weights_only=True)``, and
    ``num_timesteps`` / ``_n_updates`` from the zip's ``data`` read with
    :func:`json.loads` (nothing in it is unpickled). ``card`` is the run's card
    (at least ``kind`` and ``algorithm``), checked against ``algo_cls``.

    Raises ``ValueError`` naming the file if the checkpoint is truncated, lacks a
    member, or does not fit the model (keys, shapes, optimizer groups, counters).
    """
    zip_path = Path(zip_path)
    if not zip_path.is_file():
        raise ValueError(f"checkpoint {zip_path} does not exist (looked for a policy .zip file)")
    if not isinstance(card, dict):
        raise ValueError(f"checkpoint {zip_path}: the run's card must be a dict; got {type(card).__name__}")
    algo = card.get("algorithm")
    name = getattr(algo_cls, "__name__", str(algo_cls))
    if algo is not None and ("MaskablePPO" if algo == "MaskablePPO" else "PPO") != name:
        raise ValueError(f"checkpoint {zip_path}: the run's card says algorithm {algo!r}, but resuming with {name}")
    # read everything before building the model: a broken checkpoint fails fast
    state = read_tensors(zip_path, POLICY_MEMBER)
    opt_state = read_tensors(zip_path, OPTIMIZER_MEMBER)
    counters = read_counters(zip_path)
    model = algo_cls("MlpPolicy", env, **ppo_kwargs)
    check_state_dict(model.policy, state, zip_path, "the model the run's recipe builds")
    _check_optimizer_state(model.policy.optimizer, opt_state, zip_path)
    model.policy.load_state_dict(state, strict=True)
    try:
        model.policy.optimizer.load_state_dict(opt_state)
    except (ValueError, KeyError, TypeError, RuntimeError) as e:
        why = f"member {OPTIMIZER_MEMBER!r} does not fit the model's optimizer: {e}"
        raise ValueError(f"policy {zip_path} {why}") from None
    model.num_timesteps = counters["num_timesteps"]
    model._n_updates = counters["_n_updates"]
    return model
