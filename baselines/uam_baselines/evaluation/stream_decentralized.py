"""Fly a decentralized policy (D2MA, D2MAV-A, any shared-parameter policy) through streams.

Continuous operations (:mod:`uam.stream`): every aircraft of a stream scenario
(:func:`uam.sample_streams`) is an agent of :class:`uam.MergeParallelEnv` in stream mode
from the step it takes a slot to the step it exits, and picks slow / hold / speed up from
its own observation, as on the paper's episodes (:func:`uam_baselines.evaluation.evaluate.evaluate`).
``batch`` streams fly in lock-step, and the policy is asked once per step for every agent
present in all of them (one forward pass). The result is one
:func:`uam.stream.stream_records` per scenario, which :func:`uam.metrics.stream_metrics`
summarizes (the decentralized counterpart of :func:`uam_baselines.evaluation.stream_centralized.fly_streams`,
which flies centralized controllers on ``uam/MergeStream-v0``)::

    from uam_baselines.evaluation.stream_decentralized import fly_streams_decentralized
    from uam.metrics import stream_metrics

    stream = uam.StreamParams(demand=900)
    scenarios = uam.sample_streams(2023, 3, stream)
    records = fly_streams_decentralized("d2mav-a", scenarios, stream)
    print(stream_metrics(records, uam.SectorParams(), stream))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uam.parallel import MergeParallelEnv
from uam.params import SectorParams, StreamParams, TrafficParams, check
from uam.scenario import Scenario
from uam_baselines.controllers.registry import make_controller
from uam_baselines.progress import progress_bar

__all__ = ["fly_streams_decentralized", "DEFAULT_BATCH"]

DEFAULT_BATCH = 8


def _controller(controller: Any):
    """A controller object as is; a registry name or a policy ``.zip`` loaded
    (:mod:`uam_baselines.controllers.registry`)."""
    if isinstance(controller, (str, Path)):
        controller = make_controller(str(controller))
    kind = getattr(controller, "kind", None)
    check(
        kind == "decentralized" and callable(getattr(controller, "act", None)),
        "controller",
        "a decentralized controller (kind 'decentralized', act(obs (M, D)) -> actions (M,)), "
        "a registry name such as 'd2mav-a' or a decentralized policy .zip",
        getattr(controller, "name", controller),
    )
    return controller


def fly_streams_decentralized(
    controller: Any,
    scenarios: Sequence[Scenario],
    stream: StreamParams | None = None,
    traffic: TrafficParams | None = None,
    sector: SectorParams | None = None,
    env_kwargs: dict[str, Any] | None = None,
    batch: int = DEFAULT_BATCH,
    progress: bool = False,
    desc: str | None = None,
    callback: Callable[[int, int], None] | None = None,
) -> list[dict]:
    """Fly ``controller`` through every stream of ``scenarios``; returns their
    :func:`uam.stream.stream_records`, in scenario order, each with ``return`` (the sum of
    every agent's reward over the stream, as the env pays them: local rewards by default).

    Args:
        controller: a decentralized controller (``kind == "decentralized"``, ``act(obs)``
            with one row per agent, ``env_kwargs`` such as ``{"k_intruders": 9}`` for the
            observation it was trained on), a registry name (``"d2ma"``, ``"d2mav-a"``) or
            the path of a decentralized policy ``.zip``.
        scenarios: stream scenarios (:func:`uam.sample_streams`; any :class:`uam.Scenario`
            whose aircraft enter at their entry points).
        stream: the stream's :class:`uam.StreamParams` (``horizon``, ``slots``,
            ``end_on_loss``; the scenarios already fix the traffic, so ``demand`` is not
            used); default ``StreamParams()``.
        traffic: the traffic the scenarios were drawn with (its route count bounds the
            aircraft of a stream; default: the paper's).
        sector: the sector (default: the paper's).
        env_kwargs: more arguments of :class:`uam.MergeParallelEnv` (``local_reward``,
            ``team_reward``, ``k_intruders``, ...); they override the controller's.
        batch: streams flown in lock-step (one forward pass for all their agents).
        progress: show a tqdm bar (one tick per stream); ``desc`` is its label.
        callback: called as ``callback(done, total)`` after each finished stream.
    """
    controller = _controller(controller)
    check(
        isinstance(batch, (int, np.integer)) and not isinstance(batch, bool) and batch >= 1,
        "batch",
        "an integer >= 1",
        batch,
    )
    check(stream is None or isinstance(stream, StreamParams), "stream", "None or a uam.StreamParams", stream)
    scenarios = list(scenarios)
    check(
        all(isinstance(s, Scenario) for s in scenarios),
        "scenarios",
        "a list of uam.Scenario (uam.sample_streams)",
        sorted({type(s).__name__ for s in scenarios}),
    )
    if not scenarios:
        return []
    kw = {**getattr(controller, "env_kwargs", {}), **(env_kwargs or {})}
    for name in ("stream", "traffic", "sector"):
        check(name not in kw, "env_kwargs", f"without {name!r} (pass {name}= itself)", kw.get(name))
    total = len(scenarios)
    envs = [
        MergeParallelEnv(stream=stream or True, traffic=traffic, sector=sector, **kw)
        for _ in range(min(int(batch), total))
    ]  # checks every argument
    records: list[dict | None] = [None] * total
    flying = [-1] * len(envs)  # the scenario each env flies, -1 once the list is used up
    obs: list[dict] = [{} for _ in envs]
    ret = [0.0] * len(envs)
    nxt = done = 0
    bar = progress_bar(total, desc, progress, unit="stream")

    def finish(e: int) -> None:
        nonlocal done
        records[flying[e]] = {**envs[e].records(), "return": ret[e]}
        done += 1
        if bar is not None:
            bar.update(1)
        if callback is not None:
            callback(done, total)

    def start(e: int) -> None:
        """The next scenario into env ``e`` (a stream over at reset is recorded at once)."""
        nonlocal nxt
        while nxt < total:
            flying[e] = nxt
            nxt += 1
            ret[e] = 0.0
            obs[e], _ = envs[e].reset(options={"scenario": scenarios[flying[e]]})
            if envs[e].agents:
                return
            finish(e)
        flying[e] = -1

    try:
        for e in range(len(envs)):
            start(e)
        while True:
            live = [e for e in range(len(envs)) if flying[e] >= 0]
            if not live:
                break
            names = [list(envs[e].agents) for e in live]
            x = np.stack([obs[e][a] for e, agents in zip(live, names) for a in agents])
            actions = np.asarray(controller.act(x)).reshape(-1).tolist()
            i = 0
            for e, agents in zip(live, names):
                obs[e], rewards, *_ = envs[e].step(dict(zip(agents, actions[i : i + len(agents)])))
                ret[e] += sum(rewards.values())
                i += len(agents)
                if not envs[e].agents:  # the horizon (or, with end_on_loss, a loss) ended it
                    finish(e)
                    start(e)
    finally:
        if bar is not None:
            bar.close()
        for env in envs:
            env.close()
    return records  # type: ignore[return-value]
