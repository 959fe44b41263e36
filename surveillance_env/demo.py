"""Fly the hand-written controller over a wildfire and a flood and save the pictures.

``python -m surveillance_env.demo [--out DIR] [--drones N] [--seed S]`` writes, per task,
an episode GIF and a PNG of its last frame, prints their paths and the episode metric.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")


def main(argv: list[str] | None = None) -> list[Path]:
    ap = argparse.ArgumentParser(prog="python -m surveillance_env.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="demo", help="output folder (default: demo/)")
    ap.add_argument("--drones", type=int, default=3, help="swarm size N (default 3)")
    ap.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    ap.add_argument("--tasks", nargs="+", default=["wildfire", "flood"], choices=["wildfire", "flood"])
    args = ap.parse_args(argv)

    import imageio.v2 as imageio

    from surveillance_env import HeuristicPolicy, SurveillanceEnv
    from surveillance_env.render import frame, record_episode

    out = Path(args.out)
    written = []
    for task in args.tasks:
        env = SurveillanceEnv(task, n_drones=args.drones, render_mode="rgb_array")
        every = env.world.episode_steps // 100
        gif = record_episode(env, HeuristicPolicy(), out / f"{task}_heuristic.gif", seed=args.seed, frame_every=every)
        png = out / f"{task}_heuristic_last_frame.png"
        imageio.imwrite(png, frame(env, dpi=100))
        written += [gif, png]
        print(f"{task}: {args.drones} drones, hand-written controller, seed {args.seed}")
        print(f"  episode GIF : {gif}")
        print(f"  last frame  : {png}")
    return written


if __name__ == "__main__":
    main()
