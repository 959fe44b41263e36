"""The thesis's figures, regenerated as PNG files in ``thesis_figures/``.

==================================  ==============================================================
file                                content
==================================  ==============================================================
``fig_5_1_wildfire.png``            a wildfire's burning and fuel maps over one episode
``fig_5_2_flood.png``               eroded terrain relief and the dam-break flood's depth over time
``fig_5_3_observation.png``         how a drone's 30 x 40 image samples the map (polar points)
``fig_7_1_training.png``            training curves (21-episode running average), independent vs team
``fig_7_2_wildfire_episode.png``    trained drones over a validation wildfire (trajectories)
``fig_7_3_training_rewards.png``    unfiltered training rewards per episode, wildfire vs flood
``fig_7_4_flood_episode.png``       trained drones over a validation flood
==================================  ==============================================================

Figures 5.x need only the environments; 7.1 and 7.3 read the training logs
(``training_log.csv``) and 7.2 and 7.4 fly a trained model on the first
validation seed, greedy on float64 Q-values as validation flies it
(:class:`~experiments.lockstep.ModelPolicy`: the same episode on any CPU);
when a model or log is missing the figure says so (7.2 and 7.4 then fly the
hand-written controller).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments import paths
from experiments.config import VALIDATION_SEEDS
from experiments.lockstep import HeuristicLockstep, LockstepPolicy, ModelPolicy, load_model
from experiments.runs import TrainedRun

DPI = 130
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


RUNNING_WINDOW = 21  # episodes, as the thesis's Fig 7.1


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    _plt().close(fig)
    return path


def _map_axes(ax: Any, size_m: float, title: str | None = None) -> None:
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


def _wildfire_legend(ax: Any, **kwargs: Any) -> None:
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


def _policy_for(experiment: str, preset: str, results: Path, seed: int = 0) -> tuple[LockstepPolicy, str]:
    """The trained model of ``experiment`` (training seed ``seed``), or the hand-written controller; and who it is.

    The model is the run's selected snapshot (``best.zip``) where it kept one, as validation
    flies by default, else its last network; the description names experiment, preset, seed
    and snapshot.
    """
    best = TrainedRun(experiment, preset, seed, "best").model_file(results)
    snapshot = "best" if best.is_file() else "last"
    path = TrainedRun(experiment, preset, seed, snapshot).model_file(results)
    if path.is_file():
        model = load_model(path)
        policy = ModelPolicy(model, TrainedRun(experiment, preset, seed, snapshot).name)
        kind = "DRQN" if policy.recurrent else {"qmix": "QMIX"}.get((model.metadata or {}).get("algorithm"), "DQN")
        return policy, f"the trained {kind} {experiment} ({preset} preset, training seed {seed}, {snapshot} snapshot)"
    return HeuristicLockstep(), f"the hand-written controller (no trained model at {path.as_posix()})"


# -- Fig 5.1 ---------------------------------------------------------------------------------
def fig_wildfire_evolution(
    out: Path,
    seed: int = VALIDATION_SEEDS[0],
    times_s: Sequence[float] = (0, 100, 250, 500),
    env_params: dict[str, Any] | None = None,
) -> Path:
    """Fig 5.1: burning cells (top) and remaining fuel (bottom) at a few times of one wildfire."""
    from surveillance_env.rollout import rollout

    plt = _plt()
    env = _env("wildfire", 1, env_params)
    world = env.world
    dt = world.aircraft.params.dt_s
    steps = sorted({min(int(round(t / dt)), world.episode_steps) for t in times_s})
    keep = MapSnapshots(steps)
    rollout([env], _hold_bank, [seed], max_steps=max(steps), hooks=[keep])
    snaps = keep.maps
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
        _map_axes(
            ax,
            size,
            f"t = {step * dt:.0f} s ({step * dt + spin:.0f} s after ignition)\n{int(m['active'].sum())} cells burning",
        )
        ax = axes[1, j]
        im = ax.imshow(
            m["fuel"], origin="lower", extent=extent, cmap="YlGn", vmin=0, vmax=fuel_max, interpolation="nearest"
        )
        _map_axes(ax, size, f"fuel left, t = {step * dt:.0f} s")
    _wildfire_legend(axes[0, 0], loc="upper left")
    fig.colorbar(im, ax=axes[1, :].tolist(), shrink=0.85, label="fuel (cell updates of burning left)")
    fig.suptitle(
        f"Fig 5.1  Wildfire spread (seed {seed}; 10 m cells, one update every {world.update_every * dt:.1f} s)"
    )
    return _save(fig, out)


# -- Fig 5.2 ---------------------------------------------------------------------------------
def fig_flood_evolution(
    out: Path,
    seed: int = VALIDATION_SEEDS[0],
    times_s: Sequence[float] = (0, 200, 500, 1000),
    env_params: dict[str, Any] | None = None,
) -> Path:
    """Fig 5.2: the eroded terrain (relief, valleys) and the flood depth at a few times."""
    from surveillance_env.rollout import rollout

    plt = _plt()
    env = _env("flood", 1, env_params)
    world = env.world
    dt = world.aircraft.params.dt_s
    steps = sorted({min(int(round(t / dt)), world.episode_steps) for t in times_s})
    keep = MapSnapshots(steps)
    rollout([env], _hold_bank, [seed], max_steps=max(steps), hooks=[keep])
    depths = {step: m["depth"] for step, m in keep.maps.items()}
    elevation = np.asarray(world.elevation)
    size = world.size_m
    extent = (0, size, 0, size)
    threshold = _detection_threshold(world)
    fig, axes = plt.subplots(
        1, len(steps) + 1, figsize=(3.2 * (len(steps) + 1) + 1.2, 3.9), squeeze=False, constrained_layout=True
    )
    axes = axes[0]
    interior = elevation[1:-1, 1:-1]
    vmin, vmax = _interior_range(elevation)
    im = axes[0].imshow(
        elevation, origin="lower", extent=extent, cmap=land_cmap(), interpolation="bilinear", vmin=vmin, vmax=vmax
    )
    _contours(axes[0], elevation, size)
    _map_axes(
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
        _contours(ax, elevation, size)
        dim = ax.imshow(
            np.ma.masked_less_equal(d, threshold),
            origin="lower",
            extent=extent,
            cmap="Blues",
            norm=norm,
            interpolation="nearest",
        )
        _map_axes(ax, size, f"t = {step * dt:.0f} s: {int((d > threshold).sum())} cells flooded")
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
    return _save(fig, out)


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


def _interior_range(elevation: np.ndarray) -> tuple[float, float]:
    """Elevation range of the map's colours and contours: the interior's, up to its 99.5th percentile.

    On closed edges the uneroded boundary ring can stand far above the interior: a range
    that includes it leaves the interior one flat colour with no contour line.
    """
    interior = np.asarray(elevation)[1:-1, 1:-1]
    return float(interior.min()), float(np.percentile(interior, 99.5))


def _contours(ax: Any, elevation: np.ndarray, size_m: float, n: int = 8) -> None:
    """``n`` contour lines evenly spaced over :func:`_interior_range`."""
    rows, cols = elevation.shape
    x = (np.arange(cols) + 0.5) * size_m / cols
    y = (np.arange(rows) + 0.5) * size_m / rows
    lo, hi = _interior_range(elevation)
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

    plt = _plt()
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
    return _save(fig, out)


# -- Fig 7.1 and 7.3 -------------------------------------------------------------------------
def read_training_log(path: Path) -> pd.DataFrame | None:
    return pd.read_csv(path) if path.is_file() else None


def running_average(values: Sequence[float], window: int = RUNNING_WINDOW) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    return pd.Series(np.asarray(values, dtype=float)).rolling(window, min_periods=1).mean().to_numpy()


def _episode_axis_label(results: Path, preset: str, seed: int) -> str:
    log = read_training_log(
        TrainedRun("wildfire_dqn_independent", preset, seed).training_dir(results) / paths.TRAINING_LOG
    )
    if log is None or log.empty:
        return "training episode"
    per = log.swarm_steps.max() / len(log)
    return f"training episode (in order of ending; {per:.0f} steps of 0.1 s each)"


def _missing(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, fontsize=9, wrap=True, color="0.3")


def fig_training_curves(out: Path, results: Path, preset: str = "quick", seed: int = 0) -> Path:
    """Fig 7.1: episode metric during training, 21-episode running average, independent vs team reward."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.5, 4.6), constrained_layout=True)
    shown = 0
    for exp, label, colour in (
        ("wildfire_dqn_independent", "independent reward", "#1f77b4"),
        ("wildfire_dqn_team", "team reward (swarm mean)", "#d62728"),
    ):
        log = read_training_log(TrainedRun(exp, preset, seed).training_dir(results) / paths.TRAINING_LOG)
        if log is None or log.empty:
            continue
        ax.plot(log.episode, log.episode_metric, ".", ms=3, color=colour, alpha=0.3)
        ax.plot(
            log.episode,
            running_average(log.episode_metric),
            "-",
            lw=2,
            color=colour,
            label=f"{label} ({RUNNING_WINDOW}-episode running average)",
        )
        shown += 1
    if not shown:
        _missing(ax, f"no finished training episodes of the {preset} preset in {results.as_posix()}/training/")
    else:
        ax.legend(fontsize=8.5, loc="best")
    ax.set_xlabel(_episode_axis_label(results, preset, seed))
    ax.set_ylabel("episode metric (sum of r1+r2+r3+r4 over steps and drones)")
    ax.set_title(f"Fig 7.1  Wildfire DQN training, 2 drones ({preset} preset; dots: single episodes)", fontsize=10)
    ax.grid(alpha=0.3)
    return _save(fig, out)


def fig_training_rewards(out: Path, results: Path, preset: str = "quick", seed: int = 0) -> Path:
    """Fig 7.3: unfiltered per-episode training reward (mean drone return), wildfire vs flood."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(11.0, 4.2), constrained_layout=True)
    for ax, (exp, task, colour) in zip(
        axes, (("wildfire_dqn_independent", "wildfire", "#e65100"), ("flood_dqn", "flood", WATER))
    ):
        log = read_training_log(TrainedRun(exp, preset, seed).training_dir(results) / paths.TRAINING_LOG)
        if log is None or log.empty:
            _missing(ax, f"no finished training episode of {exp} ({preset}) logged")
        else:
            ax.plot(
                log.episode,
                log.mean_drone_return,
                "-",
                lw=0.8,
                color=colour,
                marker=".",
                ms=3,
                label=f"{task}: mean return of the drones",
            )
            # under the axes: inside, any corner can hide a point of a noisy curve
            ax.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
        ax.set_xlabel("training episode (in order of ending)")
        ax.set_ylabel("episode return per drone (unfiltered)")
        ax.set_title(f"{task} ({'5000' if task == 'wildfire' else '10000'}-step episodes)", fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle(f"Fig 7.3  Training rewards, wildfire vs flood (DQN, independent reward, {preset} preset)")
    return _save(fig, out)


# -- Fig 7.2 and 7.4 -------------------------------------------------------------------------
def _segments(steps: int, dt: float, cuts_s: Sequence[float]) -> list[tuple[int, int]]:
    edges = [0] + [min(int(round(c / dt)), steps) for c in cuts_s] + [steps]
    edges = sorted(set(edges))
    return list(zip(edges[:-1], edges[1:]))


def _trajectories(ax: Any, positions: np.ndarray, lo: int, hi: int) -> None:
    for i in range(positions.shape[1]):
        c = DRONE_COLOURS[i % len(DRONE_COLOURS)]
        p = positions[lo : hi + 1, i]
        ax.plot(p[:, 0], p[:, 1], "-", color=c, lw=0.9, alpha=0.9, label=f"drone {i + 1}")
        ax.plot(p[0, 0], p[0, 1], "o", color=c, ms=5, mec="w")
        ax.plot(p[-1, 0], p[-1, 1], marker="X", color=c, ms=7, mec="w", ls="none")


def fig_episode(
    out: Path,
    results: Path,
    task: str,
    experiment: str,
    preset: str = "quick",
    seed: int = VALIDATION_SEEDS[0],
    cuts_s: Sequence[float] | None = None,
    env_params: dict[str, Any] | None = None,
    number: str = "7.2",
) -> Path:
    """Fig 7.2 / 7.4: one validation episode of the trained drones, trajectories over the map in time segments."""
    from matplotlib.lines import Line2D

    plt = _plt()
    policy, who = _policy_for(experiment, preset, results)
    from surveillance_env import SurveillanceEnv

    probe = SurveillanceEnv(task, n_drones=2, **(env_params or {})).world
    dt, steps = probe.aircraft.params.dt_s, probe.episode_steps
    if cuts_s is None:
        cuts_s = (100.0, 250.0) if task == "wildfire" else (200.0, 500.0)
    segs = _segments(steps, dt, cuts_s)
    ep = fly_episode(policy, task, seed, [hi for _, hi in segs], env_params=env_params)
    segs = [(lo, min(hi, len(ep.positions) - 1)) for lo, hi in segs]
    size = ep.size_m
    extent = (0, size, 0, size)
    fig, axes = plt.subplots(1, len(segs), figsize=(4.1 * len(segs), 4.9), squeeze=False, layout="constrained")
    for ax, (lo, hi) in zip(axes[0], segs):
        m = ep.snapshots.get(hi) or next(iter(ep.snapshots.values()))
        if task == "wildfire":
            ax.imshow(
                wildfire_rgb(m["fuel"], m["initial_fuel"], m["active"]),
                origin="lower",
                extent=extent,
                interpolation="nearest",
            )
        else:
            assert ep.elevation is not None
            # grey relief, so that blue only means water
            vmin, vmax = _interior_range(ep.elevation)
            ax.imshow(
                ep.elevation,
                origin="lower",
                extent=extent,
                cmap="Greys",
                interpolation="bilinear",
                alpha=0.55,
                vmin=vmin,
                vmax=vmax,
            )
            _contours(ax, ep.elevation, size)
            flooded = np.ma.masked_where(~m["active"], np.ones(m["active"].shape))
            from matplotlib.colors import ListedColormap

            ax.imshow(
                flooded,
                origin="lower",
                extent=extent,
                cmap=ListedColormap([WATER]),
                alpha=0.85,
                interpolation="nearest",
            )
        _trajectories(ax, ep.positions, lo, hi)
        _map_axes(ax, size, f"t = {lo * dt:.0f} to {hi * dt:.0f} s (map at {hi * dt:.0f} s)")
    extra = [
        Line2D([], [], marker="o", color="0.4", ls="none", label="segment start"),
        Line2D([], [], marker="X", color="0.4", ls="none", label="segment end"),
    ]
    from matplotlib.patches import Patch

    handles, labels = axes[0, 0].get_legend_handles_labels()
    if task == "wildfire":
        extra += [
            Patch(color=FIRE, label="burning"),
            Patch(color=BURNED, label="burned out"),
            Patch(color=(0.2, 0.55, 0.2), label="unburned"),
        ]
    else:
        extra.append(Patch(color=WATER, alpha=0.85, label="flooded (depth above detection threshold)"))
        extra.append(Line2D([], [], color="k", lw=0.5, label="elevation contours (darker grey: higher)"))
    n = ep.positions.shape[1]
    fig.legend(
        handles[:n] + extra,
        labels[:n] + [h.get_label() for h in extra],
        fontsize=8.5,
        loc="outside lower center",
        ncol=len(extra) + n,
        frameon=False,
    )
    fig.suptitle(
        f"Fig {number}  {task.capitalize()} validation episode (episode seed {seed}), episode metric {ep.metric:.0f}\n"
        f"flown by {who}",
        fontsize=10.5,
    )
    return _save(fig, out)


# -- all of them -----------------------------------------------------------------------------
FIGURES = {
    "5.1": "fig_5_1_wildfire.png",
    "5.2": "fig_5_2_flood.png",
    "5.3": "fig_5_3_observation.png",
    "7.1": "fig_7_1_training.png",
    "7.2": "fig_7_2_wildfire_episode.png",
    "7.3": "fig_7_3_training_rewards.png",
    "7.4": "fig_7_4_flood_episode.png",
}


def make_figures(
    results: str | Path = paths.RESULTS,
    out: str | Path = paths.FIGURES,
    preset: str = "quick",
    names: Sequence[str] | None = None,
    env_params: dict[str, Any] | None = None,
    progress: bool = True,
) -> list[Path]:
    """Draw the figures ``names`` (keys of :data:`FIGURES`; default all) into ``out``."""
    results, out = Path(results), Path(out)
    names = list(names or FIGURES)
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}; choose from {', '.join(FIGURES)}")
    if any(n.startswith("7.") for n in names):  # they read the training runs
        paths.require(results, "results folder")
    makers = {
        "5.1": lambda p: fig_wildfire_evolution(p, env_params=env_params),
        "5.2": lambda p: fig_flood_evolution(p, env_params=env_params),
        "5.3": lambda p: fig_observation(p, env_params=env_params),
        "7.1": lambda p: fig_training_curves(p, results, preset),
        "7.2": lambda p: fig_episode(
            p, results, "wildfire", "wildfire_dqn_independent", preset, env_params=env_params, number="7.2"
        ),
        "7.3": lambda p: fig_training_rewards(p, results, preset),
        "7.4": lambda p: fig_episode(p, results, "flood", "flood_dqn", preset, env_params=env_params, number="7.4"),
    }
    written = []
    it: Any = names
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(names, desc="figures", unit="figure")
    for name in it:
        written.append(makers[name](out / FIGURES[name]))
    return written


__all__ = [
    "Episode",
    "FIGURES",
    "fig_episode",
    "fig_flood_evolution",
    "fig_observation",
    "fig_training_curves",
    "fig_training_rewards",
    "fig_wildfire_evolution",
    "fly_episode",
    "make_figures",
    "running_average",
    "wildfire_rgb",
]
