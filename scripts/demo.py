"""Fly one episode and write it as an animated GIF (the picture of the paper's Figure 2).

uam-demo                                   # FCFS scheduler, seed 0, replay.gif
uam-demo --controller masked --seed 3      # the shipped masked PPO
uam-demo --controller none --preset figure2 --out none.gif
"""

from __future__ import annotations

import argparse

import numpy as np
from uam_baselines.zoo import CONTROLLERS, make_controller

from uam.centralized import CentralizedController
from uam.render import write_animation
from uam.scenario import TRAFFIC_PRESETS, sample_scenarios, traffic_preset


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--controller", default="fcfs", help=f"one of {sorted(CONTROLLERS)} or a policy .zip")
    p.add_argument("--seed", type=int, default=0, help="scenario seed")
    p.add_argument("--preset", default="training", choices=sorted(TRAFFIC_PRESETS))
    p.add_argument("--out", default="replay.gif", help="GIF to write")
    p.add_argument("--fps", type=int, default=10)
    a = p.parse_args(argv)
    ctl = make_controller(a.controller)
    if ctl.kind != "centralized":
        raise SystemExit(f"--controller must be a centralized controller for the demo; got {a.controller!r}")
    scenario = sample_scenarios(a.seed, 1, traffic_preset(a.preset))[0]
    env = CentralizedController(render_mode="rgb_array", traffic=traffic_preset(a.preset))
    obs, _ = env.reset(options={"scenario": scenario})
    frames = [env.render()]
    while True:
        action = int(ctl.act(obs[None], env.action_masks()[None])[0])
        obs, reward, term, _, info = env.step(action)
        frames.append(env.render())
        if term:
            break
    write_animation(frames, a.out, fps=a.fps)
    ct = info["crossing_times"]
    done = ct[~np.isnan(ct)]
    outcome = "success" if info["success"] else "collision"
    print(
        f"{ctl.name}: {outcome} after {env.sim.steps} s; {done.size}/{env.n_aircraft} aircraft crossed, "
        f"mean crossing time {done.mean():.1f} s; {info['n_actions']} commands "
        f"({info['n_invalid']} invalid); replay written to {a.out}"
    )


if __name__ == "__main__":
    main()
