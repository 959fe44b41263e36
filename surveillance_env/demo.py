"""Fly the hand-written controller over a wildfire and a flood and save the pictures.

``python -m surveillance_env.demo [--out DIR] [--drones N] [--seed S] [--tasks ...] [--fps F] [--episode-steps T]``
flies, per task, one whole episode of :class:`~surveillance_env.HeuristicPolicy`
(100 frames of it), writes an episode GIF and a PNG of its last frame, and prints
their paths and the episode metric (the sum over steps and drones of the
individual rewards r1 + r2 + r3 + r4, as validation reports it). The wildfire
takes about a minute on one core, the flood a few (Landlab).

The recording is :func:`surveillance_env.render.record_episode` taken apart, so
that the metric comes out too::

    recorder = FrameRecorder(every)                     # a rollout hook: one frame every `every` steps
    result = rollout([env], HeuristicPolicy(), [seed], hooks=[recorder])
    write_animation(recorder.frames, "wildfire.gif", fps=10)
    result.metrics[0]                                   # the episode metric
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")

FRAMES_PER_EPISODE = 100


def main(argv: list[str] | None = None) -> list[Path]:
    ap = argparse.ArgumentParser(prog="python -m surveillance_env.demo", description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="demo", help="output folder (default: demo/)")
    ap.add_argument("--drones", type=int, default=3, help="swarm size N (default 3)")
    ap.add_argument("--seed", type=int, default=0, help="episode seed (default 0)")
    ap.add_argument("--tasks", nargs="+", default=["wildfire", "flood"], choices=["wildfire", "flood"])
    ap.add_argument("--fps", type=float, default=10, help="frames per second of the GIFs (default 10)")
    ap.add_argument("--episode-steps", type=int, help="shorten the episodes (default: the task's, 5000 or 10000)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = ap.parse_args(argv)

    import imageio.v2 as imageio

    from surveillance_env import HeuristicPolicy, SurveillanceEnv
    from surveillance_env.render import FrameRecorder, frame, write_animation
    from surveillance_env.rollout import ProgressBar, rollout

    out = Path(args.out)
    written = []
    for task in args.tasks:
        params = {} if args.episode_steps is None else {"episode_steps": args.episode_steps}
        env = SurveillanceEnv(task, n_drones=args.drones, **params)
        steps = env.world.episode_steps
        recorder = FrameRecorder(max(steps // FRAMES_PER_EPISODE, 1))
        hooks: list = [recorder]
        if not args.no_progress:
            hooks.append(ProgressBar(steps, f"flying the {task}", leave=False, mininterval=2.0))
        result = rollout([env], HeuristicPolicy(), [args.seed], hooks=hooks)
        for hook in hooks[1:]:
            hook.close()
        gif = write_animation(recorder.frames, out / f"{task}_heuristic.gif", fps=args.fps)
        png = out / f"{task}_heuristic_last_frame.png"
        imageio.imwrite(png, frame(env, dpi=100))
        written += [gif, png]
        t = result.steps * env.world.aircraft.params.dt_s
        print(f"{task}: {args.drones} drones, hand-written controller, seed {args.seed}, {t:.0f} s flown")
        print(
            f"  episode metric: {result.metrics[0]:.1f} (r1..r4: {', '.join(f'{x:.1f}' for x in result.reward_terms[0])})"
        )
        print(f"  episode GIF   : {gif} ({len(recorder.frames)} frames at {args.fps:g} fps)")
        print(f"  last frame    : {png}")
    return written


if __name__ == "__main__":
    main()
