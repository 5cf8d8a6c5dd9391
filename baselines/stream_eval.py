"""Fly a centralized controller through stream episodes, many at once (``uam/MergeStream-v0``).

:func:`fly_streams` runs a controller (a rule of :mod:`uam_baselines.rules`, a loaded
policy, anything with ``act(obs, masks)`` and ``env_kwargs``) on a list of stream
scenarios (:func:`uam.stream.sample_streams`) in batches on
:class:`uam.stream_env.MergeStreamVectorEnv`, and returns one record per episode:
:func:`uam.stream.stream_records` plus the episode's ``return`` under the ``"delay"``
objective. :func:`uam.metrics.stream_metrics` summarizes them.

A policy trained with N slots flies a stream of S = N slots; a size-free policy
(:class:`uam_baselines.slots.SlotPolicy`) flies any S. Rules are flown with
``order="merge"`` (:func:`stream_rule`): once slots are recycled, slot order is no
longer arrival order.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uam.params import SectorParams, StreamParams, TrafficParams, check
from uam.scenario import Scenario
from uam.stream import stream_records
from uam.stream_env import MergeStreamVectorEnv

__all__ = ["fly_streams", "stream_rule", "controller_slots"]


def stream_rule(name: str, observation: str | None = None):
    """The rule ``name`` (``none``, ``fcfs``, ``mvp``, ``fcfs-blockage``) ordering the slots by
    position (``order="merge"``); FCFS-blockage reads the compliance observation."""
    from uam_baselines.rules import FCFS, MVP, FCFSBlockage, NoAction

    rules = {"none": NoAction, "fcfs": FCFS, "mvp": MVP, "fcfs-blockage": FCFSBlockage}
    check(name in rules, "rule", f"one of {sorted(rules)}", name)
    obs = observation or ("compliance" if name == "fcfs-blockage" else "paper")
    return rules[name](observation=obs, order="merge")


def controller_slots(controller) -> int | None:
    """The slot count a controller was built for (None: any, a rule or a size-free policy)."""
    model = getattr(controller, "model", None)
    if model is None:
        return None
    policy = getattr(model, "policy", None)
    if getattr(policy, "size_free", False):
        return None
    return (model.action_space.n - 1) // 2


def _act(controller, obs: np.ndarray, masks: np.ndarray) -> np.ndarray:
    return np.asarray(controller.act(obs, masks), dtype=np.int64).reshape(-1)


def fly_streams(
    controller,
    scenarios: list[Scenario],
    stream: StreamParams,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
    batch: int = 16,
    bar=None,
    env_kwargs: dict[str, Any] | None = None,
) -> list[dict]:
    """Records of ``controller`` flying every stream of ``scenarios`` (module docstring).

    ``stream`` gives the slots, horizon and ``end_on_loss``; ``env_kwargs`` (default the
    controller's ``env_kwargs``: its observation) the rest of the env. ``bar`` (a tqdm bar)
    is advanced by one per simulated second of each episode."""
    check(batch >= 1, "batch", "an integer >= 1", batch)
    kw = dict(getattr(controller, "env_kwargs", {}) if env_kwargs is None else env_kwargs)
    kw["objective"] = "delay"
    need = controller_slots(controller)
    check(
        need is None or need == stream.slots,
        "slots",
        f"{need} for this controller (a fixed-size policy flies as many slots as it was trained for)",
        stream.slots,
    )
    out: list[dict] = []
    for lo in range(0, len(scenarios), batch):
        chunk = scenarios[lo : lo + batch]
        venv = MergeStreamVectorEnv(
            len(chunk), sector=sector, traffic=traffic, stream=stream, **kw
        )  # checks every argument
        obs, _ = venv.reset(options={"scenarios": chunk})
        reset = getattr(controller, "reset", None)
        if callable(reset):
            reset()
        ret = np.zeros(len(chunk))
        sim = venv.sim
        while not sim.done.all():
            live = ~sim.done
            a = _act(controller, obs, venv.action_masks())
            *_, rewards, _, _, obs = venv.advance(np.where(live, a, 0))
            ret += rewards
            if bar is not None:
                bar.update(int(live.sum()))
        for r in range(len(chunk)):
            rec = stream_records(sim, r)
            rec["return"] = float(ret[r])
            out.append(rec)
    return out
