"""Pictures of a swarm over its map: frames, a live window, and episode GIFs.

A frame shows the map (wildfire: fuel in green, burning cells orange, burned-out
cells dark grey; flood: terrain, water in blue, detected water dark blue), the
drones (triangles pointing along their heading) and their recent tracks, with a
legend of the colours under the map.

Rendering and recording an episode
----------------------------------
* One picture: ``SurveillanceEnv(..., render_mode="rgb_array").render()`` (or
  :func:`frame`) gives an (H, W, 3) uint8 array; ``render_mode="human"`` draws
  in a matplotlib window instead (:func:`show`).
* A whole episode: :func:`record_episode` flies it with any policy (a trained
  model, :class:`~surveillance_env.HeuristicPolicy`, a lockstep policy or a
  function ``observation -> actions``) and writes a GIF (MP4 if the path ends
  in ``.mp4``; that needs ``imageio-ffmpeg``)::

      from surveillance_env import HeuristicPolicy, SurveillanceEnv
      from surveillance_env.render import record_episode

      env = SurveillanceEnv("wildfire", n_drones=3)
      record_episode(env, HeuristicPolicy(), "wildfire.gif", seed=0, frame_every=50, fps=10)

* From the shell: ``python -m surveillance_env.demo`` (:mod:`surveillance_env.demo`)
  records the hand-written controller over a wildfire and a flood.
* Custom recordings: :func:`~surveillance_env.rollout.rollout` with a
  :class:`FrameRecorder` hook (and any others), then :func:`write_animation`.

GIF frame delays are written in milliseconds through Pillow, as GIF stores
them: ``fps=10`` gives 100 ms per frame (:func:`frame_delay_ms`).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from surveillance_env.rollout import ProgressBar, rollout

_DRONE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#e377c2", "#8c564b")
_BURNING = "#ff4500"
_BURNED = "#3b3b3b"
_DETECTED_WATER = "#08306b"
_FUEL_MAX_SHOWN = 25  # top of the fuel colour scale (fuel is 15..19 at the start)


def _draw(env, ax) -> None:
    """Draw the map, the active cells, the drones and their tracks on ``ax``."""
    from matplotlib.colors import ListedColormap

    world = env.world
    size = world.size_m
    extent = (0, size, 0, size)
    ax.clear()
    if hasattr(world, "elevation"):
        import matplotlib

        # land colours only (the low end of "gist_earth" is blue, which would read as water)
        land = ListedColormap(matplotlib.colormaps["gist_earth"](np.linspace(0.4, 0.95, 256)))
        ax.imshow(world.elevation, origin="lower", extent=extent, cmap=land, interpolation="nearest")
        # Landlab keeps a micro-film of water everywhere: draw only water that is really there
        depth = np.ma.masked_less(world.depth, 0.01)
        ax.imshow(
            depth, origin="lower", extent=extent, cmap="Blues", vmin=0, vmax=0.5, alpha=0.6, interpolation="nearest"
        )
        active_colour = _DETECTED_WATER
    else:
        fuel = getattr(world, "fuel", None)
        if fuel is not None:
            ax.imshow(
                fuel,
                origin="lower",
                extent=extent,
                cmap="Greens",
                vmin=0,
                vmax=_FUEL_MAX_SHOWN,
                interpolation="nearest",
            )
            burned = np.ma.masked_where(fuel > 0, np.ones_like(fuel))
            ax.imshow(burned, origin="lower", extent=extent, cmap=ListedColormap([_BURNED]), interpolation="nearest")
        active_colour = _BURNING
    active = np.ma.masked_where(~world.active, np.ones(world.active.shape))
    ax.imshow(
        active, origin="lower", extent=extent, cmap=ListedColormap([active_colour]), alpha=0.9, interpolation="nearest"
    )
    tracks = env.tracks()
    for i in range(world.n_drones):
        c = _DRONE_COLOURS[i % len(_DRONE_COLOURS)]
        ax.plot(tracks[:, i, 0], tracks[:, i, 1], "-", color=c, lw=1.0, alpha=0.8)
        x, y = world.positions[i]
        h = world.headings[i]
        ax.plot([x], [y], marker=(3, 0, np.degrees(h) - 90), ms=10, color=c, mec="k", ls="none")
    ax.set_xlim(0, size)
    ax.set_ylim(0, size)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    t = world.steps * world.aircraft.params.dt_s
    ax.set_title(f"{env.task}, t = {t:.0f} s, {world.n_drones} drones", fontsize=10)
    ax.legend(
        handles=_legend_handles(env),
        loc="upper center",
        bbox_to_anchor=(0.5, -0.13),
        ncol=2,
        fontsize=7.5,
        frameon=False,
        handlelength=1.4,
        columnspacing=1.2,
    )


def _legend_handles(env) -> list:
    """Colour patches of what a frame shows (the colours :func:`_draw` uses)."""
    import matplotlib
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    if env.task == "wildfire":
        fuel = matplotlib.colormaps["Greens"](17 / _FUEL_MAX_SHOWN)
        handles = [
            Patch(color=_BURNING, label="burning"),
            Patch(color=_BURNED, label="burned out (no fuel left)"),
            Patch(color=fuel, label="fuel left (darker: more)"),
        ]
    else:
        water = matplotlib.colormaps["Blues"](0.5)
        handles = [
            Patch(color=_DETECTED_WATER, alpha=0.9, label="water above the detection depth"),
            Patch(color=water, alpha=0.6, label="shallower water (> 1 cm)"),
            Patch(color=matplotlib.colormaps["gist_earth"](0.7), label="terrain (lighter: higher)"),
        ]
    handles.append(
        Line2D([], [], color="0.3", marker=(3, 0, -90), ms=7, mec="k", lw=1.0, label="drone (heading) and recent track")
    )
    return handles


def frame(env, dpi: int = 80, size_in: float = 5.0) -> np.ndarray:
    """One (H, W, 3) uint8 picture of ``env``'s current state."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(size_in, size_in), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    _draw(env, ax)
    fig.tight_layout()
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()


def show(env, fig=None):
    """Draw ``env`` in a matplotlib window (human mode); returns the figure to reuse."""
    import matplotlib.pyplot as plt

    if fig is None:
        fig = plt.figure(figsize=(6, 6))
        fig.add_subplot(1, 1, 1)
    _draw(env, fig.axes[0])
    fig.canvas.draw_idle()
    plt.pause(1e-3)
    return fig


def frame_delay_ms(fps: float) -> int:
    """The GIF frame delay for ``fps``: 1000 / fps ms, rounded to GIF's unit of 10 ms (at least 10)."""
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps!r}")
    return 10 * max(1, round(100 / fps))


def write_animation(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10) -> Path:
    """Write (H, W, 3) uint8 ``frames`` as a looping GIF, or as MP4 when ``path`` ends in ``.mp4``.

    The GIF goes through Pillow, whose ``duration`` is in milliseconds
    (:func:`frame_delay_ms`); MP4 needs the ``imageio-ffmpeg`` package.
    Returns the path written.
    """
    if not frames:
        raise ValueError("no frames to write")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".mp4":
        import imageio.v2 as imageio

        imageio.mimsave(path, list(frames), fps=fps)
        return path
    from PIL import Image

    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(path, format="GIF", save_all=True, append_images=images[1:], duration=frame_delay_ms(fps), loop=0)
    return path


class FrameRecorder:
    """A :func:`~surveillance_env.rollout.rollout` hook that keeps frames of one environment.

    A frame (:func:`frame`) after the reset, every ``every`` steps, and after the
    rollout's last step; they pile up in ``frames``.
    """

    def __init__(self, every: int = 25, env_index: int = 0, dpi: int = 80, size_in: float = 5.0) -> None:
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        self.every = int(every)
        self.env_index = int(env_index)
        self.dpi = dpi
        self.size_in = size_in
        self.frames: list[np.ndarray] = []

    def __call__(self, step: int, envs: Sequence[Any], last: bool) -> None:
        if step % self.every == 0 or last:
            self.frames.append(frame(envs[self.env_index], dpi=self.dpi, size_in=self.size_in))


def record_episode(
    env,
    policy: Any,
    path: str | Path,
    seed: int | None = None,
    max_steps: int | None = None,
    frame_every: int = 25,
    fps: float = 10,
    progress: bool = True,
) -> Path:
    """Fly one episode of ``env`` with ``policy`` and write it as a GIF (or MP4 if ``path`` ends so).

    Parameters
    ----------
    env : SurveillanceEnv
        Reset with ``seed``; left at the episode's last step (for a last :func:`frame`).
    policy
        A lockstep policy (``start``/``act``), anything with SB3's ``predict``
        (a trained model, :class:`~surveillance_env.HeuristicPolicy`; flown greedily)
        or a function ``observation -> actions`` over the swarm's drones
        (:func:`~surveillance_env.rollout.as_lockstep`).
    path : path
        Where the animation goes (folders are made).
    seed : int, optional
        Episode seed.
    max_steps : int, optional
        Stop early (default: the whole episode).
    frame_every : int
        Steps between frames (10 steps are 1 s of flight); the last step is always a frame.
    fps : float
        Frames per second of the animation.
    progress : bool
        Show a tqdm bar.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    recorder = FrameRecorder(frame_every)
    hooks: list[Any] = [recorder]
    bar = None
    if progress:
        total = env.world.episode_steps if max_steps is None else min(max_steps, env.world.episode_steps)
        bar = ProgressBar(total, f"recording {path.name}", leave=False, mininterval=2.0)
        hooks.append(bar)
    try:
        rollout([env], policy, [seed], max_steps=max_steps, hooks=hooks)
    finally:
        if bar is not None:
            bar.close()
    return write_animation(recorder.frames, path, fps)


__all__ = ["FrameRecorder", "frame", "frame_delay_ms", "record_episode", "show", "write_animation"]
