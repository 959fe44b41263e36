"""The maps of the environments and the episodes flown over them: Figs 5.1-5.3, and what 7.2 and 7.4 draw on.

:func:`fly_episode` flies one validation episode with any lockstep policy and
keeps the drones' positions and the maps at chosen steps; the colours of fire,
water, land and drones are defined here once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments.config import VALIDATION_SEEDS
from experiments.lockstep import HeuristicLockstep, LockstepPolicy
from experiments.plotting import pyplot, save

# visible over green, grey, orange (fire) and blue (water)
# visible over green, grey, orange (fire) and blue (water)
DRONE_COLOURS = ("#00e5ff", "#e040fb", "#ffeb3b", "#ffffff", "#76ff03", "#ff9100")
FIRE = np.array([1.0, 0.27, 0.0])  # burning cells
BURNED = np.array([0.22, 0.22, 0.22])  # burned out
WATER = "#1565c0"
#: Land colours for elevation, low to high: greens, ochre, brown, near-white peaks. No blue
#: anywhere, so that on the flood figures only water is blue (matplotlib's "terrain" map
#: starts in blue, and its lowlands, most of the thesis's terrain, read as water).
LAND_COLOURS = ("#2f5d31", "#6b8f47", "#c2b280", "#8c6a4a", "#f2efe9")


def land_cmap() -> Any:
    """The elevation colour map of the flood figures (:data:`LAND_COLOURS`)."""
    from matplotlib.colors import LinearSegmentedColormap

    return LinearSegmentedColormap.from_list("land", LAND_COLOURS)


def map_axes(ax: Any, size_m: float, title: str | None = None) -> None:
    ax.set_xlim(0, size_m)
    ax.set_ylim(0, size_m)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    if title:
        ax.set_title(title, fontsize=10)


def wildfire_rgb(fuel: np.ndarray, initial_fuel: np.ndarray, burning: np.ndarray) -> np.ndarray:
    """An RGB picture (rows = y) of a wildfire: green by remaining fuel, grey burned out, orange burning."""
    frac = np.clip(fuel / np.maximum(initial_fuel, 1), 0.0, 1.0)[..., None]
    light, dark = np.array([0.85, 0.93, 0.78]), np.array([0.2, 0.55, 0.2])
    rgb = light + (dark - light) * frac
    rgb[fuel == 0] = BURNED
    rgb[burning] = FIRE
    return rgb


def wildfire_legend(ax: Any, **kwargs: Any) -> None:
    from matplotlib.patches import Patch

    handles = [
        Patch(color=FIRE, label="burning"),
        Patch(color=BURNED, label="burned out"),
        Patch(color=(0.2, 0.55, 0.2), label="unburned (darker: more fuel)"),
    ]
    ax.legend(handles=handles, fontsize=8, framealpha=0.9, **kwargs)


# -- flying an episode ------------------------------------------------------------------------
@dataclass
class Episode:
    """A flown episode: positions every step and map snapshots at chosen steps."""

    task: str
    seed: int
    policy: str
    positions: np.ndarray  # (T + 1, N, 2), m
    snapshots: dict[int, dict[str, np.ndarray]]  # step -> maps
    metric: float
    dt_s: float
    size_m: float
    elevation: np.ndarray | None = None


def _maps(world: Any) -> dict[str, np.ndarray]:
    out = {"active": world.active.copy()}
    for name in ("fuel", "initial_fuel", "depth"):
        if hasattr(world, name):
            out[name] = np.array(getattr(world, name), copy=True)
    return out


class MapSnapshots:
    """A rollout hook: the first environment's maps (:func:`_maps`) at the chosen steps."""

    def __init__(self, steps: Sequence[int]) -> None:
        self.steps = {int(s) for s in steps}
        self.maps: dict[int, dict[str, np.ndarray]] = {}

    def __call__(self, step: int, envs: Sequence[Any], last: bool) -> None:
        if step in self.steps:
            self.maps[step] = _maps(envs[0].world)


class Trajectories:
    """A rollout hook: every drone position of the first environment, every step."""

    def __init__(self, steps: int, n_drones: int) -> None:
        self.positions = np.full((steps + 1, n_drones, 2), np.nan)

    def __call__(self, step: int, envs: Sequence[Any], last: bool) -> None:
        self.positions[step] = envs[0].world.positions


def _hold_bank(observation: dict[str, np.ndarray]) -> np.ndarray:
    """Action 0 for every drone (Figs 5.1 and 5.2 show the maps only)."""
    return np.zeros(len(observation["image"]), dtype=np.int64)


def _env(task: str, n_drones: int, env_params: dict[str, Any] | None) -> Any:
    from surveillance_env import SurveillanceEnv

    return SurveillanceEnv(task, n_drones=n_drones, **(env_params or {}))


def fly_episode(
    policy: LockstepPolicy,
    task: str,
    seed: int,
    snapshot_steps: Sequence[int] = (),
    n_drones: int = 2,
    env_params: dict[str, Any] | None = None,
) -> Episode:
    """Fly one greedy episode of ``policy``, keeping every position and the maps at ``snapshot_steps``."""
    from surveillance_env.rollout import rollout

    env = _env(task, n_drones, env_params)
    world = env.world
    track = Trajectories(world.episode_steps, env.n_drones)
    snaps = MapSnapshots(snapshot_steps)
    result = rollout([env], policy, [seed], hooks=[track, snaps])
    elevation = np.array(world.elevation, copy=True) if hasattr(world, "elevation") else None
    return Episode(
        task,
        seed,
        policy.name,
        track.positions[: result.steps + 1],
        snaps.maps,
        float(result.metrics[0]),
        world.aircraft.params.dt_s,
        world.size_m,
        elevation,
    )


def _maps_at(
    task: str, seed: int, times_s: Sequence[float], env_params: dict[str, Any] | None
) -> tuple[Any, list[int], dict[int, dict[str, np.ndarray]]]:
    """One drone holding its bank over ``task``'s world of ``seed``: (world, steps, maps at those steps)."""
    from surveillance_env.rollout import rollout

    env = _env(task, 1, env_params)
    world = env.world
    dt = world.aircraft.params.dt_s
    steps = sorted({min(int(round(t / dt)), world.episode_steps) for t in times_s})
    keep = MapSnapshots(steps)
    rollout([env], _hold_bank, [seed], max_steps=max(steps), hooks=[keep])
    return world, steps, keep.maps


def fig_wildfire_evolution(
    out: Path,
    seed: int = VALIDATION_SEEDS[0],
    times_s: Sequence[float] = (0, 100, 250, 500),
    env_params: dict[str, Any] | None = None,
) -> Path:
    """Fig 5.1: burning cells (top) and remaining fuel (bottom) at a few times of one wildfire."""
    plt = pyplot()
    world, steps, snaps = _maps_at("wildfire", seed, times_s, env_params)
    dt = world.aircraft.params.dt_s
    fig, axes = plt.subplots(
        2, len(steps), figsize=(3.1 * len(steps) + 1.0, 6.6), squeeze=False, constrained_layout=True
    )
    size = world.size_m
    extent = (0, size, 0, size)
    spin = world.params.spinup_updates * world.update_every * dt
    fuel_max = world.params.fuel_max
    im = None
    for j, step in enumerate(steps):
        m = snaps[step]
        ax = axes[0, j]
        ax.imshow(
            wildfire_rgb(m["fuel"], m["initial_fuel"], m["active"]),
            origin="lower",
            extent=extent,
            interpolation="nearest",
        )
        map_axes(
            ax,
            size,
            f"t = {step * dt:.0f} s ({step * dt + spin:.0f} s after ignition)\n{int(m['active'].sum())} cells burning",
        )
        ax = axes[1, j]
        im = ax.imshow(
            m["fuel"], origin="lower", extent=extent, cmap="YlGn", vmin=0, vmax=fuel_max, interpolation="nearest"
        )
        map_axes(ax, size, f"fuel left, t = {step * dt:.0f} s")
    wildfire_legend(axes[0, 0], loc="upper left")
    fig.colorbar(im, ax=axes[1, :].tolist(), shrink=0.85, label="fuel (cell updates of burning left)")
    fig.suptitle(
        f"Fig 5.1  Wildfire spread (seed {seed}; 10 m cells, one update every {world.update_every * dt:.1f} s)"
    )
    return save(fig, out)


# -- Fig 5.2 ---------------------------------------------------------------------------------
def fig_flood_evolution(
    out: Path,
    seed: int = VALIDATION_SEEDS[0],
    times_s: Sequence[float] = (0, 200, 500, 1000),
    env_params: dict[str, Any] | None = None,
) -> Path:
    """Fig 5.2: the eroded terrain (relief, valleys) and the flood depth at a few times."""
    plt = pyplot()
    world, steps, maps = _maps_at("flood", seed, times_s, env_params)
    dt = world.aircraft.params.dt_s
    depths = {step: m["depth"] for step, m in maps.items()}
    elevation = np.asarray(world.elevation)
    size = world.size_m
    extent = (0, size, 0, size)
    threshold = _detection_threshold(world)
    fig, axes = plt.subplots(
        1, len(steps) + 1, figsize=(3.2 * (len(steps) + 1) + 1.2, 3.9), squeeze=False, constrained_layout=True
    )
    axes = axes[0]
    interior = elevation[1:-1, 1:-1]
    vmin, vmax = interior_range(elevation)
    im = axes[0].imshow(
        elevation, origin="lower", extent=extent, cmap=land_cmap(), interpolation="bilinear", vmin=vmin, vmax=vmax
    )
    contours(axes[0], elevation, size)
    map_axes(
        axes[0], size, f"terrain, relief {elevation.max() - elevation.min():.0f} m (interior {np.ptp(interior):.0f} m)"
    )
    fig.colorbar(im, ax=axes[0], location="bottom", shrink=0.8, label="ground elevation (m)")
    from matplotlib.colors import LogNorm
    from matplotlib.patches import Rectangle

    # the scale follows the spreading water; the dam's 5 m at t = 0 saturates it
    later = [d for step, d in depths.items() if step > 0] or list(depths.values())
    deepest = max(float(np.percentile(d[d > threshold], 99)) if (d > threshold).any() else threshold for d in later)
    norm = LogNorm(vmin=threshold, vmax=max(deepest, 2 * threshold))
    x0, x1, y0, y1 = _zoom_box([d > threshold for d in depths.values()], size)
    axes[0].add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="k", lw=1.2, ls="--"))
    axes[0].text(x0, y1 + 12, "zoom of the next panels", fontsize=7.5, va="bottom")
    dim = None
    for ax, step in zip(axes[1:], steps):
        d = depths[step]
        ax.imshow(
            elevation,
            origin="lower",
            extent=extent,
            cmap="Greys",
            alpha=0.5,
            interpolation="bilinear",
            vmin=vmin,
            vmax=vmax,
        )
        contours(ax, elevation, size)
        dim = ax.imshow(
            np.ma.masked_less_equal(d, threshold),
            origin="lower",
            extent=extent,
            cmap="Blues",
            norm=norm,
            interpolation="nearest",
        )
        map_axes(ax, size, f"t = {step * dt:.0f} s: {int((d > threshold).sum())} cells flooded")
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_ylabel("")
    fig.colorbar(
        dim,
        ax=axes[1:].tolist(),
        location="bottom",
        shrink=0.5,
        label=f"water depth (m, log scale; shown where deeper than the detection depth {threshold:g} m)",
    )
    terrain = world.terrain.params.kind
    fig.suptitle(
        f"Fig 5.2  Dam-break flood on the {terrain} terrain (seed {seed}, "
        f"{'closed' if world.terrain.params.closed_edges else 'open'} edges)"
    )
    return save(fig, out)


def _zoom_box(
    masks: Sequence[np.ndarray], size_m: float, pad_m: float = 80.0, min_side_m: float = 300.0
) -> tuple[float, float, float, float]:
    """A square (x0, x1, y0, y1) around every True cell of ``masks``, padded, inside the map."""
    union = np.logical_or.reduce([np.asarray(m) for m in masks])
    if not union.any():
        return 0.0, size_m, 0.0, size_m
    cell = size_m / union.shape[0]
    rows, cols = np.nonzero(union)
    cx, cy = (cols.min() + cols.max() + 1) * cell / 2, (rows.min() + rows.max() + 1) * cell / 2
    half = min(size_m, max(min_side_m, (max(np.ptp(cols), np.ptp(rows)) + 1) * cell + 2 * pad_m)) / 2
    cx, cy = np.clip(cx, half, size_m - half), np.clip(cy, half, size_m - half)
    return cx - half, cx + half, cy - half, cy + half


def _detection_threshold(world: Any) -> float:
    params = getattr(world, "params", None)
    for name in ("detection_depth_m", "detect_depth_m", "depth_threshold_m", "threshold_m"):
        if hasattr(params, name):
            return float(getattr(params, name))
    return 0.05  # SPEC section 5


def interior_range(elevation: np.ndarray) -> tuple[float, float]:
    """Elevation range of the map's colours and contours: the interior's, up to its 99.5th percentile.

    On closed edges the uneroded boundary ring can stand far above the interior: a range
    that includes it leaves the interior one flat colour with no contour line.
    """
    interior = np.asarray(elevation)[1:-1, 1:-1]
    return float(interior.min()), float(np.percentile(interior, 99.5))


def contours(ax: Any, elevation: np.ndarray, size_m: float, n: int = 8) -> None:
    """``n`` contour lines evenly spaced over :func:`interior_range`."""
    rows, cols = elevation.shape
    x = (np.arange(cols) + 0.5) * size_m / cols
    y = (np.arange(rows) + 0.5) * size_m / rows
    lo, hi = interior_range(elevation)
    if hi <= lo:  # a flat interior: no line to draw
        return
    levels = np.linspace(lo, hi, n + 2)[1:-1]
    ax.contour(x, y, elevation, levels=levels, colors="k", linewidths=0.4, alpha=0.6)


# -- Fig 5.3 ---------------------------------------------------------------------------------
def fig_observation(
    out: Path, seed: int = VALIDATION_SEEDS[0], warmup_s: float = 120.0, env_params: dict[str, Any] | None = None
) -> Path:
    """Fig 5.3: the polar sample points of one drone's camera over the map, and the image they make.

    The map panel shows the whole map and every sample point, also those beyond
    the map's edge (they read the nearest edge cell); the legend sits under it.
    """
    from matplotlib.patches import Rectangle

    from surveillance_env.rollout import rollout

    plt = pyplot()
    env = _env("wildfire", 1, env_params)
    world = env.world
    warmup = min(int(warmup_s / world.aircraft.params.dt_s), world.episode_steps - 1)
    result = rollout([env], HeuristicLockstep(), [seed], max_steps=warmup)
    ac = world.aircraft
    pos, heading = world.positions[0].copy(), float(world.headings[0])
    points = ac.sample_points(pos, heading)  # (rings, azimuths, 2)
    image = result.observation["image"][0, 0].astype(bool)
    size = world.size_m
    fig, (ax, axi) = plt.subplots(
        1, 2, figsize=(12.0, 6.4), gridspec_kw={"width_ratios": [1.0, 1.15]}, constrained_layout=True
    )
    ax.imshow(
        wildfire_rgb(world.fuel, world.initial_fuel, world.active),
        origin="lower",
        extent=(0, size, 0, size),
        interpolation="nearest",
    )
    ax.add_patch(Rectangle((0, 0), size, size, fill=False, ec="k", lw=1.0))
    flat, hit = points.reshape(-1, 2), image.reshape(-1)
    ax.scatter(flat[~hit, 0], flat[~hit, 1], s=2, c="#202020", alpha=0.7, label="sample reads 0")
    ax.scatter(
        flat[hit, 0], flat[hit, 1], s=6, c="#ffd600", edgecolors="k", linewidths=0.2, label="sample reads 1 (fire)"
    )
    ax.plot(points[:, 0, 0], points[:, 0, 1], "-", color="#00bcd4", lw=1.6, label="column 0 (straight ahead)")
    ax.plot(
        points[-1, :, 0].tolist() + [points[-1, 0, 0]],
        points[-1, :, 1].tolist() + [points[-1, 0, 1]],
        "--",
        color="#00bcd4",
        lw=0.8,
        label=f"outer ring, {ac.ranges_m[-1]:.0f} m",
    )
    arrow = 60.0  # m, drawn length of the heading arrow
    ax.annotate(
        "",
        xy=(pos[0] + arrow * math.cos(heading), pos[1] + arrow * math.sin(heading)),
        xytext=tuple(pos),
        arrowprops=dict(arrowstyle="-|>", color="#e040fb", lw=2.2, mutation_scale=16),
    )
    ax.plot([pos[0]], [pos[1]], "o", ms=7, color="#e040fb", mec="w", ls="none", label="drone, arrow: heading")
    margin = 0.03 * size
    lo = np.minimum(flat.min(axis=0), 0.0) - margin
    hi = np.maximum(flat.max(axis=0), size) + margin
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{ac.params.camera_n_ranges} range rings x {ac.params.camera_n_azimuths} azimuths over the map "
        f"(black frame: the map's edge)",
        fontsize=10,
    )
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.1), ncol=3, frameon=False)
    n_az = ac.params.camera_n_azimuths
    axi.imshow(
        image,
        origin="lower",
        cmap="Greys",
        vmin=0,
        vmax=1,
        aspect="auto",
        interpolation="nearest",
        extent=(-0.5, n_az - 0.5, -0.5, len(ac.ranges_m) - 0.5),
    )
    xt = np.arange(0, n_az, 5)
    axi.set_xticks(xt, [f"{360 * j / n_az:.0f}" for j in xt])
    yt = np.r_[np.arange(0, len(ac.ranges_m) - 2, 4), len(ac.ranges_m) - 1]
    axi.set_yticks(yt, [f"{k + 1}: {ac.ranges_m[k]:.0f}" for k in yt])
    axi.set_xlabel("azimuth from heading, counter-clockwise (deg) = image column")
    axi.set_ylabel("range ring: ground range (m) = image row")
    axi.set_title(f"the observation image ({image.shape[0]} x {image.shape[1]}, black = fire)", fontsize=10)
    fig.suptitle(
        f"Fig 5.3  Sampling a drone's observation image from the map (wildfire seed {seed}, t = {world.steps * ac.params.dt_s:.0f} s)"
    )
    return save(fig, out)


# -- Fig 7.2 and 7.4 -------------------------------------------------------------------------


__all__ = [
    "Episode",
    "fig_flood_evolution",
    "fig_observation",
    "fig_wildfire_evolution",
    "fly_episode",
    "land_cmap",
    "wildfire_rgb",
]
