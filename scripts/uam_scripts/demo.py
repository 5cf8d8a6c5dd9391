"""Fly one episode and write it as an animated GIF (the picture of the paper's Figure 2).

uam-demo                                          # FCFS scheduler, seed 0, replay.gif
uam-demo --controller masked --seed 3             # the shipped masked PPO
uam-demo --controller d2mav-a --out d2mav-a.gif   # a decentralized policy: one agent per aircraft
uam-demo --controller runs/ppo/best_model.zip     # your own run (its card.json is found)
uam-demo --controller none --preset figure2 --out none.gif
uam-demo --stream --demand 900 --seconds 300      # continuous operations (uam/MergeStream-v0), FCFS in merge order
uam-demo --stream --controller stream --slots 20  # the size-free stream policy with 20 slots

Every value is checked, and the controller loaded, before the episode is flown;
a bad one exits with status 2 and one line naming the flag.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from uam.centralized import CentralizedMergeEnv
from uam.parallel import MergeParallelEnv
from uam.params import StreamParams
from uam.render import write_animation
from uam.scenario import sample_scenarios
from uam.stream import sample_stream
from uam.stream_env import MergeStreamEnv
from uam_baselines.cli import add_traffic_args, traffic_from_args
from uam_baselines.controllers.learned import controller_slots
from uam_baselines.controllers.registry import CONTROLLERS, STREAM, make_controller
from uam_baselines.flags import Parser, non_negative_int, positive_int
from uam_baselines.signals import cli_main

MAX_FPS = 100
"""GIF frame times are whole centiseconds; faster is not shown faster."""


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


def check_gif_path(p: Parser, value: str) -> Path:
    """Exit 2 unless ``value`` is a ``.gif`` path in an existing, writable folder."""
    out = Path(value)
    if out.suffix.lower() != ".gif":
        p.error(f"--out must be a .gif file; got {value!r}")
    if out.is_dir():
        p.error(f"--out must be a file; {out} is a folder")
    folder = out.parent
    if not folder.exists():
        p.error(f"--out must be in an existing folder; {folder} does not exist")
    if not folder.is_dir():
        p.error(f"--out must be in a folder; {folder} is not a folder")
    try:  # os.access is not enough (root, read-only mounts, /proc): try it
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".uam-demo-", suffix=".gif"):
            pass
    except OSError as e:
        p.error(f"--out must be in a writable folder; cannot write in {folder} ({e.strerror})")
    return out


def demo_env(ctl, traffic):
    """The env ``ctl`` flies, drawing frames: ``uam/Merge-v0`` for a centralized controller,
    :class:`uam.MergeParallelEnv` (a frame every second, idle ones included) for a
    decentralized one; with the options of the controller's card."""
    kw = dict(getattr(ctl, "env_kwargs", {}))
    if ctl.kind == "decentralized":
        return MergeParallelEnv(render_mode="rgb_array", traffic=traffic, skip_idle=False, **kw)
    return CentralizedMergeEnv(render_mode="rgb_array", traffic=traffic, **kw)


def fly(ctl, env, scenario) -> tuple[list[np.ndarray], int, int]:
    """One episode: (frames, commands, commands that changed nothing)."""
    obs, _ = env.reset(options={"scenario": scenario})
    frames = [env.render()]
    sim = env.sim
    if ctl.kind == "centralized":
        while not sim.terminated:
            action = int(np.asarray(ctl.act(obs[None], env.action_masks()[None])).reshape(-1)[0])
            obs, _, _, _, _ = env.step(action)
            frames.append(env.render())
        return frames, env.n_actions, env.n_invalid
    s = env.sector
    index = {a: i for i, a in enumerate(env.possible_agents)}
    n_commands = n_invalid = 0
    while not sim.terminated:
        names = [a for a in env.agents if sim.active[index[a]]]  # not yet arrived: nothing to decide
        acts = np.asarray(ctl.act(np.stack([obs[a] for a in names]))).reshape(-1) if names else []
        actions = {a: int(u) for a, u in zip(names, acts)}
        for a, u in actions.items():
            if u != 1:
                n_commands += 1
                v = sim.speed[index[a]]
                n_invalid += not (v > s.v_min if u == 0 else v < s.v_max)
        obs, _, _, _, _ = env.step(actions)
        frames.append(env.render())
    return frames, n_commands, n_invalid


def outcome_line(name: str, sim, n_commands: int, n_invalid: int, out: Path) -> str:
    """What happened, in one line (no mean over nobody: an episode may end before anyone crossed)."""
    ct = np.asarray(sim.crossing_times, dtype=float)
    done = ct[~np.isnan(ct)]
    crossed = f"{done.size}/{ct.size} aircraft crossed"
    if done.size:
        crossed += f", mean crossing time {float(done.mean()):.1f} s"
    outcome = "success" if sim.success else "collision"
    return (
        f"{name}: {outcome} after {sim.steps} s; {crossed}; {n_commands} commands ({n_invalid} invalid); "
        f"replay written to {out}"
    )


def _positive_float(s: str) -> float:

    try:
        v = float(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number > 0; got {s!r}") from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0; got {s!r}")
    return v


def _stream_demo(p: Parser, a, out: Path) -> None:
    """``--stream``: a centralized controller (rules in merge order) through ``a.seconds`` of a stream."""

    if a.controller not in CONTROLLERS and not a.controller.endswith(".zip"):
        p.error(f"--controller must be one of {sorted(CONTROLLERS)} or a policy .zip; got {a.controller!r}")
    traffic, _ = traffic_from_args(p, a)
    try:
        ctl = make_controller(a.controller, env=STREAM)
    except (ValueError, OSError) as e:
        p.error(f"--controller {a.controller}: {_one_line(e)}")
    if ctl.kind != "centralized":
        p.error(f"--stream flies centralized controllers and rules; {a.controller} is {ctl.kind}")
    need = controller_slots(ctl)
    if need is not None and need != a.slots:
        p.error(f"--slots must be {need} for {a.controller} (a fixed-size policy); got {a.slots}")
    try:
        stream = StreamParams(demand=a.demand, slots=a.slots, horizon=float(a.seconds))
        env = MergeStreamEnv(render_mode="rgb_array", traffic=traffic, stream=stream, **ctl.env_kwargs)
        scenario = sample_stream(np.random.default_rng([a.seed, 0]), stream, env.traffic, env.sector)
    except ValueError as e:
        p.error(f"cannot build the stream: {_one_line(e)}")
    obs, _ = env.reset(options={"scenario": scenario})
    frames = [env.render()]
    done = False
    while not done:
        action = int(np.asarray(ctl.act(obs[None], env.action_masks()[None])).reshape(-1)[0])
        obs, _, term, trunc, info = env.step(action)
        frames.append(env.render())
        done = term or trunc

    try:
        write_animation(frames, str(out), fps=a.fps)
    except OSError as e:
        p.error(f"--out {out}: {e.strerror or _one_line(e)}")
    m = info["operations"]
    print(
        f"{getattr(ctl, 'name', a.controller)}: {a.seconds} s of {a.demand:g} aircraft/h through {a.slots} slots; "
        f"{m['aircraft']} aircraft entered, {m['losses']} losses of separation, mean delay {m['mean_delay']:.1f} s, "
        f"{m['waiting_at_end']} waiting at the end; replay written to {out}"
    )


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
    add_traffic_args(p)
    p.add_argument("--out", default="replay.gif", help="GIF to write (in an existing folder)")
    p.add_argument("--fps", type=_fps, default=10, help=f"frames (simulated seconds) per second, 1..{MAX_FPS}")
    p.add_argument("--stream", action="store_true", help="fly continuous operations (uam/MergeStream-v0) instead")
    p.add_argument("--demand", type=_positive_float, default=600.0, help="with --stream: aircraft per hour")
    p.add_argument("--slots", type=positive_int, default=10, help="with --stream: observation slots S")
    p.add_argument("--seconds", type=positive_int, default=300, help="with --stream: simulated seconds to fly")
    a = p.parse_args(argv)
    out = check_gif_path(p, a.out)
    if a.stream:
        return _stream_demo(p, a, out)
    traffic, _ = traffic_from_args(p, a)
    try:
        ctl = make_controller(a.controller)
    except (ValueError, OSError) as e:
        p.error(f"--controller {a.controller}: {_one_line(e)}")
    n = getattr(ctl, "n_aircraft", None)
    if n is not None and n != traffic.n_aircraft:  # a centralized policy flies the N it was trained for
        traffic = replace(traffic, n_aircraft=n)
    try:  # the env the controller's card asks for is built (and checked) before the first step
        env = demo_env(ctl, traffic)
        scenario = sample_scenarios(a.seed, 1, traffic, env.sector)[0]
    except (ValueError, TypeError) as e:
        p.error(f"--controller {a.controller}: cannot build the env it flies: {_one_line(e)}")
    frames, n_commands, n_invalid = fly(ctl, env, scenario)

    try:
        write_animation(frames, str(out), fps=a.fps)
    except OSError as e:
        p.error(f"--out {out}: {e.strerror or _one_line(e)}")
    print(outcome_line(ctl.name, env.sim, n_commands, n_invalid, out))


if __name__ == "__main__":
    main()
