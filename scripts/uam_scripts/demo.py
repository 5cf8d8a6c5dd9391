"""Fly one episode and write it as an animated GIF (the picture of the paper's Figure 2), or as a
replay page to play, scrub and inspect in a browser (--html: one self-contained file).

uam-demo                                          # FCFS scheduler, seed 0, replay.gif
uam-demo --html replay.html                       # the same episode as a page (no GIF then, unless --out)
uam-demo --controller masked --seed 3             # the shipped masked PPO
uam-demo --controller d2mav-a --out d2mav-a.gif   # a decentralized policy: one agent per aircraft
uam-demo --controller runs/ppo/best_model.zip     # your own run (its card.json is found)
uam-demo --controller none --preset figure2 --out none.gif
uam-demo --stream --demand 900 --seconds 300      # continuous operations (uam/MergeStream-v0), FCFS in merge order
uam-demo --stream --controller stream --slots 20  # the size-free stream policy with 20 slots
uam-demo --controller fcfs --seed 2023 --episode 17 --blocked --html ep17.html
                                                  # episode 17 of `uam-compare --blocked` (its seed and flags)

The condition flags are uam-compare's (--accel, --blocked, --entry-speed/--entry-aircraft and
the traffic flags), and scenario K of --seed S is drawn as uam-compare draws its episode K of
--seed S, so an episode of a comparison's table flies again here exactly (uam-compare
--replays K writes the pages of its failures itself). As there, the sector flown is the
condition's: without --accel every controller flies the paper's instant speed changes, a
policy trained with an acceleration limit too.

Every value is checked, and the controller loaded, before the episode is flown;
a bad one exits with status 2 and one line naming the flag.
"""

from __future__ import annotations

import argparse
import math
import shlex
import sys
from dataclasses import replace

import numpy as np

from uam.params import SectorParams, StreamParams
from uam.render import write_animation
from uam.stream import sample_stream
from uam.stream_env import MergeStreamEnv
from uam_baselines.cli import (
    add_condition_args,
    add_traffic_args,
    check_out_file,
    condition_from_args,
    traffic_from_args,
)
from uam_baselines.controllers.learned import controller_slots
from uam_baselines.controllers.registry import CONTROLLERS, STREAM, make_controller
from uam_baselines.evaluation.runner import Condition, scenarios_for
from uam_baselines.flags import Parser, non_negative_int, positive_int
from uam_baselines.report.replay import condition_notes, episode_env, fly, outcome_text, record, write_html
from uam_baselines.signals import cli_main

MAX_FPS = 100
"""GIF frame times are whole centiseconds; faster is not shown faster."""
DEFAULT_GIF = "replay.gif"


def _fps(s: str) -> int:

    try:
        v = int(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in 1..{MAX_FPS}; got {s!r}") from None
    if not 1 <= v <= MAX_FPS:
        raise argparse.ArgumentTypeError(f"must be an integer in 1..{MAX_FPS}; got {v}")
    return v


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def _positive_float(s: str) -> float:

    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {s!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0; got {s!r}")
    return v


class _Outputs:
    """The files asked for, checked before anything flies: the GIF (``--out``; the default
    when ``--html`` is not given) and the replay page (``--html``)."""

    def __init__(self, p: Parser, a: argparse.Namespace, argv: list[str]):
        self.p, self.fps = p, a.fps
        want_gif = a.out is not None or a.html is None
        self.gif = check_out_file(p, a.out or DEFAULT_GIF, "--out", ".gif") if want_gif else None
        self.html = None if a.html is None else check_out_file(p, a.html, "--html", ".html")
        self.frames: list[np.ndarray] = []
        self.made_with = "made with: uam-demo " + shlex.join(argv)

    def _frame(self, env, commands) -> None:
        self.frames.append(env.render())

    def fly(self, ctl, env, scenario, title: str, notes: list[str]):
        """Fly the episode, drawing the GIF's frames and recording the replay as asked:
        ``(replay or None, flight)``."""
        observe = self._frame if self.gif is not None else None
        if self.html is None:
            return None, fly(ctl, env, scenario, observe)
        return record(ctl, env, scenario, observe, title=title, notes=[*notes, self.made_with])

    def write(self, replay: dict | None) -> str:
        """Write the files; returns their names."""
        done = []
        if self.gif is not None:
            try:
                write_animation(self.frames, str(self.gif), fps=self.fps)
            except OSError as e:
                self.p.error(f"--out {self.gif}: {e.strerror or _one_line(e)}")
            done.append(str(self.gif))
        if self.html is not None:
            try:
                write_html(replay, self.html)
            except OSError as e:
                self.p.error(f"--html {self.html}: {e.strerror or _one_line(e)}")
            done.append(str(self.html))
        return " and ".join(done)


def _stream_demo(p: Parser, a, outputs: _Outputs) -> None:
    """``--stream``: a centralized controller (rules in merge order) through ``a.seconds`` of a stream."""

    if a.controller not in CONTROLLERS and not a.controller.endswith(".zip"):
        p.error(f"--controller must be one of {sorted(CONTROLLERS)} or a policy .zip; got {a.controller!r}")
    if a.blocked is not None or a.entry_speed is not None:
        p.error(
            "--blocked and --entry-speed perturb the paper's episodes, not --stream "
            "(there --blocked-share blocks aircraft at random)"
        )
    traffic, label = traffic_from_args(p, a)
    _, label = condition_from_args(p, a, traffic, label)  # --accel, as uam-compare and uam-capacity take it
    try:
        ctl = make_controller(a.controller, env=STREAM, sector=SectorParams(accel=a.accel))
    except (ValueError, OSError) as e:
        p.error(f"--controller {a.controller}: {_one_line(e)}")
    if ctl.kind != "centralized":
        p.error(f"--stream flies centralized controllers and rules; {a.controller} is {ctl.kind}")
    need = controller_slots(ctl)
    if need is not None and need != a.slots:
        p.error(f"--slots must be {need} for {a.controller} (a fixed-size policy); got {a.slots}")
    try:
        stream = StreamParams(demand=a.demand, slots=a.slots, horizon=float(a.seconds))
        mode = "rgb_array" if outputs.gif is not None else None
        kw = {**ctl.env_kwargs, "accel": a.accel}  # the condition's sector, as in uam-capacity
        env = MergeStreamEnv(render_mode=mode, traffic=traffic, stream=stream, **kw)
        scenario = sample_stream(np.random.default_rng([a.seed, a.episode]), stream, env.traffic, env.sector)
    except ValueError as e:
        p.error(f"cannot build the stream: {_one_line(e)}")
    name = getattr(ctl, "name", a.controller)
    notes = [f"stream {a.episode} of seed {a.seed} (drawn from default_rng([{a.seed}, {a.episode}]))", label]
    title = f"{name}: {a.demand:g} aircraft/h through {a.slots} slots"
    replay, flight = outputs.fly(ctl, env, scenario, title, notes)
    print(f"{outcome_text(name, env, flight)}; replay written to {outputs.write(replay)}")


@cli_main
def main(argv=None) -> None:
    p = Parser(__doc__, prog="uam-demo")
    p.add_argument(
        "--controller",
        default="fcfs",
        help=f"one of {sorted(CONTROLLERS)}, or a policy .zip (shipped, or a run's best_model.zip / "
        "final_model.zip / checkpoints/ckpt_<N>_steps.zip)",
    )
    p.add_argument("--seed", type=non_negative_int, default=0, help="scenario seed (>= 0)")
    p.add_argument(
        "--episode",
        type=non_negative_int,
        default=0,
        metavar="K",
        help="fly scenario K of --seed, drawn from default_rng([seed, K]): episode K of uam-compare --seed SEED "
        "(with --stream: stream K)",
    )
    add_traffic_args(p)
    add_condition_args(p)
    p.add_argument(
        "--out", default=None, help=f"GIF to write, in an existing folder (default: {DEFAULT_GIF}, unless --html)"
    )
    p.add_argument(
        "--html",
        default=None,
        metavar="FILE",
        help="replay page to write (.html, in an existing folder): one self-contained file to open in a browser, "
        "with the routes, every aircraft's ID, speed and trail, the commands and the losses of separation",
    )
    p.add_argument("--fps", type=_fps, default=10, help=f"GIF frames (simulated seconds) per second, 1..{MAX_FPS}")
    p.add_argument("--stream", action="store_true", help="fly continuous operations (uam/MergeStream-v0) instead")
    p.add_argument("--demand", type=_positive_float, default=600.0, help="with --stream: aircraft per hour")
    p.add_argument("--slots", type=positive_int, default=10, help="with --stream: observation slots S")
    p.add_argument("--seconds", type=positive_int, default=300, help="with --stream: simulated seconds to fly")
    argv = list(sys.argv[1:] if argv is None else argv)
    a = p.parse_args(argv)
    outputs = _Outputs(p, a, argv)
    if a.stream:
        return _stream_demo(p, a, outputs)
    traffic, label = traffic_from_args(p, a)
    try:
        ctl = make_controller(a.controller, sector=SectorParams(accel=a.accel))
    except (ValueError, OSError) as e:
        p.error(f"--controller {a.controller}: {_one_line(e)}")
    n = getattr(ctl, "n_aircraft", None)
    if n is not None and n != traffic.n_aircraft:  # a centralized policy flies the N it was trained for
        traffic = replace(traffic, n_aircraft=n)
    perturb, label = condition_from_args(p, a, traffic, label)
    cond = Condition(traffic=traffic, seed=a.seed, episodes=a.episode + 1, label=label, **perturb)
    try:  # the env the controller's card asks for is built (and checked) before the first step
        env = episode_env(ctl, traffic, render=outputs.gif is not None, **cond.env_kwargs)
        (scenario,) = scenarios_for(cond, a.episode, a.episode + 1)
    except (ValueError, TypeError) as e:
        p.error(f"--controller {a.controller}: cannot build the env it flies: {_one_line(e)}")
    title = f"{ctl.name}: seed {a.seed}, episode {a.episode}"
    replay, flight = outputs.fly(ctl, env, scenario, title, condition_notes(cond, a.episode))
    print(f"{outcome_text(ctl.name, env, flight)}; replay written to {outputs.write(replay)}")


if __name__ == "__main__":
    main()
