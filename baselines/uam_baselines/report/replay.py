"""Replays in the browser: one episode flown by a controller, recorded step by step, written as
one self-contained HTML page.

:func:`fly` flies a controller through one episode of the env it flies (:func:`episode_env`:
``uam/Merge-v0`` for a centralized controller, :class:`uam.MergeParallelEnv` for a
decentralized one, or a ``uam/MergeStream-v0`` stream) and calls an observer after the reset
and after every step; the GIF of ``uam-demo`` is one observer (``env.render()``), a
:class:`Recorder` another. A recorder reads what a picture shows from :func:`uam.render.scene`,
the function the GIF's renderer draws from, so the two show the same aircraft at the same
places. Per step it keeps the time, every aircraft shown (ID, position, speed, and the cleared
speed when speed changes take time; the blocked ones), the commands given in that step
(aircraft, up or down, whether it changed a cleared speed) and the pairs in a loss of
separation; in a stream, the aircraft waiting for a slot.

:func:`write_html` writes the page: the replay embedded as JSON, a player in plain JavaScript on
a canvas (no network, nothing fetched): the sector and its routes, every aircraft with its ID,
speed and a trail, commands marked at the aircraft and on a timeline, losses of separation
circled at the inner boundary (to scale); play/pause, a scrub slider and the playback speed.
The page's ``window.uamReplay`` is a small API: ``seek(t)`` (to time ``t`` [s]; with
``dt = 1`` s, step ``t``), ``step(k)``, ``time()``, ``frame()``, ``positions()`` (the aircraft
drawn now: ``id``, ``x``, ``y`` [m], ``speed``, ``cleared``, ``px``, ``py`` [CSS px], ``hit``,
``commanded``, ``blocked``), ``play()``, ``pause()``, ``setRate(r)``, ``setZoom(z)`` and ``data`` (the replay).

:func:`replay_episode` re-flies episode ``k`` of an evaluation :class:`Condition` (its seeded
scenario, as :func:`uam_baselines.evaluation.runner.scenarios_for` draws it) and writes its
page: how ``uam-compare --replays`` shows a table's failures.
"""

from __future__ import annotations

import json
import math
import re
import shlex
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from uam.centralized import CentralizedMergeEnv
from uam.core import changes_speed
from uam.parallel import MergeParallelEnv
from uam.params import TrafficParams
from uam.render import HALF_EXTENT, scene
from uam.scenario import Scenario
from uam.step import decode_action
from uam.stream_env import MergeStreamEnv
from uam_baselines.controllers.registry import make_controller
from uam_baselines.evaluation.runner import Condition, scenarios_for

__all__ = [
    "FORMAT",
    "Command",
    "Flight",
    "Recorder",
    "episode_env",
    "failure_replays",
    "fly",
    "outcome_text",
    "record",
    "replay_episode",
    "write_html",
]

FORMAT = "uam-replay/1"
"""The ``format`` of a replay's JSON (bumped when its fields change)."""

_SUCCESS, _FAILURE, _NEUTRAL = "#2ca02c", "#d62728", "#3c3c3c"


class Command(NamedTuple):
    """One command of a step."""

    column: int
    """The aircraft commanded (its column: arrival order; a stream's slot)."""
    delta: int
    """-1 slow down, +1 speed up."""
    valid: bool
    """It changed a speed (the aircraft was in the sector, not at the envelope's limit)."""


class Flight(NamedTuple):
    """What :func:`fly` returns."""

    n_commands: int
    n_invalid: int
    """Commands that changed nothing."""
    info: dict
    """The last step's info (a stream's ``info["operations"]``; empty for a decentralized env)."""


Observer = Callable[[Any, list[Command]], None]
"""Called as ``observe(env, commands)`` after the reset (no commands) and after every step."""


def episode_env(ctl, traffic: TrafficParams, render: bool = False, **options: Any):
    """The env ``ctl`` flies one episode in: ``uam/Merge-v0`` for a centralized controller,
    :class:`uam.MergeParallelEnv` (a step every second, idle ones included) for a decentralized
    one; with the options of the controller's card, then ``options`` (an evaluation
    condition's ``accel``, which a card's gives way to, as in the evaluator)."""
    kw = {**getattr(ctl, "env_kwargs", {}), **options}
    mode = "rgb_array" if render else None
    if ctl.kind == "decentralized":
        return MergeParallelEnv(render_mode=mode, traffic=traffic, skip_idle=False, **kw)
    return CentralizedMergeEnv(render_mode=mode, traffic=traffic, **kw)


def fly(ctl, env, scenario: Scenario, observe: Observer | None = None) -> Flight:
    """One episode of ``scenario`` with ``ctl`` in ``env`` (:func:`episode_env`, or a
    :class:`uam.MergeStreamEnv` for a centralized controller), calling ``observe``.

    A command counts as the evaluator counts it (:mod:`uam_baselines.evaluation.evaluate`):
    every action but "no command" (hold, for an aircraft), and among them those that change
    nothing."""
    obs, info = env.reset(options={"scenario": scenario})
    if observe is not None:
        observe(env, [])
    n_commands = n_invalid = 0
    if ctl.kind == "centralized":
        done = False
        while not done:
            action = int(np.asarray(ctl.act(obs[None], env.action_masks()[None])).reshape(-1)[0])
            obs, _, terminated, truncated, info = env.step(action)
            i, delta = decode_action(action)
            cmds = [] if i is None else [Command(i, delta, bool(info["valid_action"]))]
            n_commands += len(cmds)
            n_invalid += sum(not c.valid for c in cmds)
            if observe is not None:
                observe(env, cmds)
            done = terminated or truncated
        return Flight(n_commands, n_invalid, info)
    sim, s = env.sim, env.sector
    index = {a: i for i, a in enumerate(env.possible_agents)}
    while not sim.terminated:
        names = [a for a in env.agents if sim.active[index[a]]]  # not yet arrived: nothing to decide
        acts = np.asarray(ctl.act(np.stack([obs[a] for a in names]))).reshape(-1) if names else []
        actions = {a: int(u) for a, u in zip(names, acts)}
        cmds = [
            Command(index[a], u - 1, bool(changes_speed(True, sim.speed[index[a]], u - 1, s)))
            for a, u in actions.items()
            if u != 1
        ]
        n_commands += len(cmds)
        n_invalid += sum(not c.valid for c in cmds)
        obs, _, _, _, _ = env.step(actions)
        if observe is not None:
            observe(env, cmds)
    return Flight(n_commands, n_invalid, {})


def _drawn(env):
    """The one-episode view an env draws (a stream's slots as a :class:`uam.MergeSim`)."""
    return env.row_view() if isinstance(env, MergeStreamEnv) else env.sim


def _ids(env) -> np.ndarray:
    """Each column's aircraft ID: aircraft ``i`` is ``i + 1`` (arrival order, the paper's IDs);
    in a stream a slot's aircraft by its place in the stream's schedule (from 1; 0: free)."""
    if isinstance(env, MergeStreamEnv):
        return env.sim.owner[0] + 1
    return np.arange(env.sim.n) + 1


def _round(a: np.ndarray, nd: int = 2) -> list[float]:
    return (np.round(np.asarray(a, dtype=float), nd) + 0.0).tolist()  # + 0.0: no -0.0


class Recorder:
    """An observer of :func:`fly` that keeps one frame per call (module docstring); then
    :meth:`replay` is the replay :func:`write_html` writes."""

    def __init__(self) -> None:
        self.frames: list[dict] = []
        self.env = None
        self._before: np.ndarray | None = None  # the IDs of the columns before the step

    def __call__(self, env, commands: list[Command]) -> None:
        self.env = env
        sim, s = _drawn(env), env.sector
        ids = _ids(env)
        before = ids if self._before is None else self._before  # a slot may change hands in the step
        sc = scene(sim)
        frame: dict[str, Any] = {
            "t": round(float(sim.time), 6),
            "id": ids[sc.index].tolist(),
            "x": _round(sc.x),
            "y": _round(sc.y),
            "v": _round(sc.speed),
            "n": int(sc.flying.sum()),  # in the sector (the paper's aircraft in a collision are not)
        }
        if s.accel is not None or sim.scenario.vehicles is not None:  # speeds that take time to change
            frame["c"] = _round(sc.cleared)
        blocked = sim.blocked[sc.index]
        if blocked.any():  # ignores every command (the paper's communication loss)
            frame["b"] = ids[sc.index[blocked]].tolist()
        if isinstance(env, MergeStreamEnv):
            frame["w"] = int(env.sim.n_waiting[0])  # due, waiting at the entry points for a slot
        frame["cmd"] = [
            {"id": int(before[c.column]) or None, "col": int(c.column), "d": int(c.delta), "ok": bool(c.valid)}
            for c in commands
        ]
        hit = np.flatnonzero(sc.hit)
        los = []
        for a, i in enumerate(hit):
            for j in hit[a + 1 :]:
                d = math.hypot(sc.x[i] - sc.x[j], sc.y[i] - sc.y[j])
                # the pair's separation: the mean of the two radii (inner_boundary for the paper's vehicle)
                if d <= 0.5 * (sim.sep_radius[sc.index[i]] + sim.sep_radius[sc.index[j]]):
                    los.append([int(ids[sc.index[i]]), int(ids[sc.index[j]]), round(d, 2)])
        frame["los"] = los
        self.frames.append(frame)
        self._before = ids.copy()

    def replay(self, flight: Flight, name: str, title: str | None = None, notes: list[str] | None = None) -> dict:
        """The replay of the flight just recorded (JSON-ready), ``name`` its controller's name."""
        env = self.env
        if env is None:
            raise RuntimeError("Recorder.replay before anything was recorded (give the recorder to fly)")
        s, sim = env.sector, _drawn(env)
        stream = isinstance(env, MergeStreamEnv)
        if stream:
            label, color = "END OF THE STREAM", _FAILURE if flight.info["operations"]["losses"] else _SUCCESS
        elif sim.success:
            label, color = "SUCCESS", _SUCCESS
        else:
            label, color = ("COLLISION", _FAILURE) if sim.collision else ("flying", _NEUTRAL)
        decentralized = isinstance(env, MergeParallelEnv)
        env_name = "uam/MergeStream-v0" if stream else ("MergeParallelEnv" if decentralized else "uam/Merge-v0")
        text = outcome_text(name, env, flight)
        return {
            "format": FORMAT,
            "title": title or f"{name} in {env_name}",
            "subtitle": f"{name} ({'decentralized' if decentralized else 'centralized'}) in {env_name}",
            "controller": name,
            "env": env_name,
            "slots": int(env.slots) if stream else None,
            "notes": list(notes or []),
            "outcome": {"text": text, "label": label, "color": color, **_outcome_fields(env, flight)},
            "sector": {
                "route_length": s.route_length,
                "inner_boundary": s.inner_boundary,
                "outer_boundary": s.outer_boundary,
                "v_min": s.v_min,
                "v_max": s.v_max,
                "dt": s.dt,
                "accel": s.accel,
                "half_extent": HALF_EXTENT,
                "exit_route": s.route_number(0),
            },
            "routes": [{"angle": float(a), "number": s.route_number(a)} for a in sim.scenario.entry_angles],
            # each aircraft's vehicle type by ID, in a mixed airspace (Scenario.vehicles)
            "types": None
            if sim.scenario.vehicles is None
            else {str(k + 1): t.name for k, t in enumerate(sim.scenario.vehicles)},
            # and its separation radius [m] (a pair's separation is the mean of the two)
            "radii": None
            if sim.scenario.vehicles is None
            else {str(k + 1): round(t.separation(s), 2) for k, t in enumerate(sim.scenario.vehicles)},
            "frames": self.frames,
        }


def _json_number(x) -> int | float | None:
    """A number as JSON has it (NaN and infinities: null)."""
    if isinstance(x, (bool, np.bool_)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    return float(x) if math.isfinite(float(x)) else None


def _outcome_fields(env, flight: Flight) -> dict[str, Any]:
    if isinstance(env, MergeStreamEnv):
        return {k: _json_number(v) for k, v in flight.info["operations"].items()}
    sim = env.sim
    ct = np.asarray(sim.crossing_times, dtype=float)
    done = ct[~np.isnan(ct)]
    return {
        "success": bool(sim.success),
        "collision": bool(sim.collision),
        "length": int(sim.steps),
        "crossed": int(done.size),
        "aircraft": int(ct.size),
        "mean_crossing_time": float(done.mean()) if done.size else None,
        "commands": flight.n_commands,
        "invalid": flight.n_invalid,
    }


def outcome_text(name: str, env, flight: Flight) -> str:
    """What happened, in one line (no mean over nobody: an episode may end before anyone crossed)."""
    if isinstance(env, MergeStreamEnv):
        m = flight.info["operations"]
        return (
            f"{name}: {env.stream.horizon:g} s of {env.stream.demand:g} aircraft/h through {env.slots} slots; "
            f"{m['aircraft']} aircraft entered, {m['losses']} losses of separation, "
            f"mean delay {m['mean_delay']:.1f} s, {m['waiting_at_end']} waiting at the end"
        )
    sim = env.sim
    ct = np.asarray(sim.crossing_times, dtype=float)
    done = ct[~np.isnan(ct)]
    crossed = f"{done.size}/{ct.size} aircraft crossed"
    if done.size:
        crossed += f", mean crossing time {float(done.mean()):.1f} s"
    outcome = "success" if sim.success else "collision"
    return (
        f"{name}: {outcome} after {sim.steps} s; {crossed}; {flight.n_commands} commands ({flight.n_invalid} invalid)"
    )


def record(
    ctl,
    env,
    scenario: Scenario,
    observe: Observer | None = None,
    name: str | None = None,
    title: str | None = None,
    notes: list[str] | None = None,
) -> tuple[dict, Flight]:
    """Fly ``scenario`` (:func:`fly`) recording it; returns the replay and the flight.
    ``observe`` is called too (e.g. the GIF's frames); ``name`` is the controller's (default
    its ``name``)."""
    rec = Recorder()

    def both(env, commands: list[Command]) -> None:
        rec(env, commands)
        if observe is not None:
            observe(env, commands)

    flight = fly(ctl, env, scenario, both)
    return rec.replay(flight, name or getattr(ctl, "name", str(ctl)), title, notes), flight


def _page() -> str:
    return resources.files("uam_baselines.report").joinpath("replay.html").read_text(encoding="utf-8")


def write_html(replay: dict, path: str | Path) -> Path:
    """Write ``replay`` (:meth:`Recorder.replay`) as one self-contained HTML page; returns the path."""
    data = json.dumps(replay, separators=(",", ":"), allow_nan=False)
    # inside <script>: no "</script>" or "<!--" can end it early
    data = data.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")
    page = _page().replace("__UAM_REPLAY_DATA__", data)
    out = Path(path)
    out.write_text(page, encoding="utf-8")
    return out


def condition_notes(cond: Condition, episode: int) -> list[str]:
    """What a replay of episode ``episode`` of ``cond`` says about where it comes from."""
    notes = [f"scenario {episode} of seed {cond.seed} (drawn from default_rng([{cond.seed}, {episode}]))"]
    if cond.label:
        notes.append(f"condition: {cond.label}")
    return notes


def replay_episode(
    controller: str,
    cond: Condition,
    episode: int,
    path: str | Path,
    name: str | None = None,
    notes: Sequence[str] = (),
) -> dict:
    """Re-fly episode ``episode`` of ``cond`` with ``controller`` (a registry name or a policy
    .zip, made for the condition's sector as the evaluator makes it) and write its page to
    ``path``; returns the replay."""
    ctl = make_controller(controller, sector=cond.sector)
    name = name or getattr(ctl, "name", controller)
    env = episode_env(ctl, cond.traffic, **cond.env_kwargs)
    (sc,) = scenarios_for(cond, episode, episode + 1)
    notes = [*condition_notes(cond, episode), *notes]
    replay, _ = record(ctl, env, sc, name=name, title=f"{name}: episode {episode}", notes=notes)
    replay["scenario"] = {"seed": cond.seed, "episode": int(episode), "condition": cond.label}
    write_html(replay, path)
    return replay


def _slug(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "-", name).strip("-.") or "controller"


def failure_replays(
    records: dict[str, list[dict]],
    cond: Condition,
    out_dir: str | Path,
    k: int,
    name: Callable[[str], str] = str,
    demo_flags: Sequence[str] | None = None,
) -> dict[str, list[dict]]:
    """The pages of each controller's first ``k`` failures (in episode order) among its
    evaluation ``records`` of ``cond``, written to ``out_dir/replays/``: each episode is flown
    again from its seeded scenario (:func:`replay_episode`) and checked against its record.

    Returns ``{controller: [{"episode", "file" (relative to out_dir), "matches"}]}``;
    ``matches`` is False (and the page says so) if the flight again did not end as the
    record did, which would be a bug. ``demo_flags``, the condition's flags of ``uam-demo``
    (:func:`uam_baselines.cli.condition_flags`), put the command that flies it again on
    every page."""
    folder = Path(out_dir) / "replays"
    out: dict[str, list[dict]] = {}
    taken: set[str] = set()
    for c, recs in records.items():
        stem = _slug(name(c))
        while stem in taken:
            stem += "_"
        taken.add(stem)
        out[c] = []
        for r in [r for r in recs if not r["success"]][:k]:
            folder.mkdir(parents=True, exist_ok=True)
            ep = int(r["episode"])
            path = folder / f"{stem}_episode_{ep}.html"
            notes = []
            if demo_flags is not None:
                again = ["uam-demo", "--controller", c, "--seed", str(cond.seed), "--episode", str(ep), *demo_flags]
                notes.append(f"fly it again: {shlex.join([*again, '--html', path.name])}")
            replay = replay_episode(c, cond, ep, path, name=name(c), notes=notes)
            o = replay["outcome"]
            matches = o["length"] == r["length"] and o["success"] == bool(r["success"])
            if not matches:  # the page says so too
                replay["notes"].append(
                    f"NOT the table's episode: this flight ended after {o['length']} s, "
                    f"the table's record after {r['length']} s"
                )
                write_html(replay, path)
            out[c].append({"episode": ep, "file": f"replays/{path.name}", "matches": matches})
    return out
