"""Pictures of a swarm over its map: frames, a live window, and episode GIFs."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

_DRONE_COLOURS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#e377c2", "#8c564b")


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
        ax.imshow(depth, origin="lower", extent=extent, cmap="Blues", vmin=0, vmax=0.5, alpha=0.6, interpolation="nearest")
        active_colour = "#08306b"
    else:
        fuel = getattr(world, "fuel", None)
        if fuel is not None:
            ax.imshow(fuel, origin="lower", extent=extent, cmap="Greens", vmin=0, vmax=25, interpolation="nearest")
            burned = np.ma.masked_where(fuel > 0, np.ones_like(fuel))
            ax.imshow(burned, origin="lower", extent=extent, cmap=ListedColormap(["#3b3b3b"]), interpolation="nearest")
        active_colour = "#ff4500"
    active = np.ma.masked_where(~world.active, np.ones(world.active.shape))
    ax.imshow(active, origin="lower", extent=extent, cmap=ListedColormap([active_colour]), alpha=0.9, interpolation="nearest")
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
    what = "burning cells" if env.task == "wildfire" else "water deeper than the detection threshold"
    ax.set_title(f"{env.task}, t = {t:.0f} s, {world.n_drones} drones\n(dark: {what})", fontsize=10)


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


def record_episode(
    env,
    policy: Any,
    path: str | Path,
    seed: int | None = None,
    max_steps: int | None = None,
    frame_every: int = 25,
    fps: int = 10,
    progress: bool = True,
) -> Path:
    """Fly one episode with ``policy`` and write it as a GIF (or MP4 if ``path`` ends so).

    ``policy`` is anything with SB3's ``predict(obs, state, episode_start,
    deterministic)`` over a batch of the swarm's drones (a trained model, or
    :class:`~surveillance_env.heuristic.HeuristicPolicy`), or a callable
    ``obs_batch -> actions``. Returns the path written.
    """
    import imageio.v2 as imageio

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    act = _as_callable(policy)
    obs = env.reset_swarm(seed)
    steps = env.world.episode_steps if max_steps is None else min(max_steps, env.world.episode_steps)
    frames = [frame(env)]
    state = None
    episode_start = np.ones(env.n_drones, dtype=bool)
    it = range(steps)
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"recording {path.name}", unit="step", leave=False, mininterval=2.0)
    for t in it:
        actions, state = act({"image": obs.images, "features": obs.features}, state, episode_start)
        episode_start[:] = False
        obs, _, truncated = env.step_swarm(np.asarray(actions))
        if (t + 1) % frame_every == 0 or truncated:
            frames.append(frame(env))
        if truncated:
            break
    if path.suffix.lower() == ".mp4":
        imageio.mimsave(path, frames, fps=fps)
    else:
        imageio.mimsave(path, frames, duration=1.0 / fps, loop=0)
    return path


def _as_callable(policy: Any) -> Callable:
    if hasattr(policy, "predict"):
        def act(obs, state, episode_start):
            return policy.predict(obs, state=state, episode_start=episode_start, deterministic=True)
        return act
    if callable(policy):
        return lambda obs, state, episode_start: (policy(obs), None)
    raise TypeError("policy must have a predict() method or be callable")
