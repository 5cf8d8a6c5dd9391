"""Fly a centralized controller through stream episodes, many at once (``uam/MergeStream-v0``).

:func:`fly_streams` runs a controller (a rule of :mod:`uam_baselines.controllers.rules`, a loaded
policy, anything with ``act(obs, masks)`` and ``env_kwargs``) on a list of stream
scenarios (:func:`uam.stream.sample_streams`) in batches on
:class:`uam.stream_env.MergeStreamVectorEnv`, and returns one record per episode:
:func:`uam.stream.stream_records` plus the episode's ``return`` under the ``"delay"``
objective. :func:`uam.metrics.stream_metrics` summarizes them.

A policy trained with N slots flies a stream of S = N slots; a size-free policy
(:class:`uam_baselines.policies.slots.SlotPolicy`) flies any S. Rules are flown with
``order="merge"`` (:func:`uam_baselines.controllers.registry.make_controller` with
``env="uam/MergeStream-v0"`` makes them so): once slots are recycled, slot order is no
longer arrival order, and a rule ordering the slots by arrival is refused with one line.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from uam.params import SectorParams, StreamParams, TrafficParams, check
from uam.scenario import Scenario
from uam.stream import stream_records
from uam.stream_env import MergeStreamVectorEnv
from uam_baselines.controllers.learned import controller_slots

__all__ = ["fly_streams"]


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
    check(
        getattr(controller, "order", "merge") == "merge",
        f"{type(controller).__name__}.order",
        "'merge' in a stream (slots are recycled, so slot order is not arrival order): "
        "make_controller(name, env='uam/MergeStream-v0') makes the rule for the stream",
        getattr(controller, "order", None),
    )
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
