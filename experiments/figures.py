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
``fig_validation_seeds.png``        every training seed's validation episodes, beside the baselines
==================================  ==============================================================

Figures 5.x need only the environments; 7.1 and 7.3 read the training logs
(``training_log.csv``) of every training seed of the preset
(:mod:`experiments.curves`: a band over seeds), and 7.2 and 7.4 fly the
trained model of the median seed (:func:`policy_for`) on the first
validation seed, greedy on float64 Q-values as validation flies it
(:class:`~experiments.lockstep.ModelPolicy`: the same episode on any CPU);
when a model or log is missing the figure says so (7.2 and 7.4 then fly the
hand-written controller).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments import paths
from experiments.config import VALIDATION_SEEDS
from experiments.lockstep import HeuristicLockstep, LockstepPolicy, ModelPolicy, load_model
from experiments.maps import (
    BURNED,
    DRONE_COLOURS,
    FIRE,
    WATER,
    Episode,
    contours,
    fig_flood_evolution,
    fig_observation,
    fig_wildfire_evolution,
    fly_episode,
    interior_range,
    map_axes,
    wildfire_rgb,
)
from experiments.plotting import pyplot, save
from experiments.runs import TrainedRun, median_seed


def policy_for(experiment: str, preset: str, results: Path) -> tuple[LockstepPolicy, str]:
    """The trained model that flies an episode figure, or the hand-written controller; and who it is.

    Of the training seeds of ``experiment`` under ``preset``, the one whose
    validation (selected snapshot, else the last network) is the median of
    them (:func:`experiments.runs.median_seed`: a typical run, neither the best
    nor the worst); its selected snapshot (``best.zip``) where it kept one,
    as validation flies by default, else its last network. The description
    names experiment, preset, seed, snapshot and why that seed.
    """
    seed, why = median_seed(experiment, preset, results)
    best = TrainedRun(experiment, preset, seed, "best").model_file(results)
    snapshot = "best" if best.is_file() else "last"
    path = TrainedRun(experiment, preset, seed, snapshot).model_file(results)
    if path.is_file():
        model = load_model(path)
        policy = ModelPolicy(model, TrainedRun(experiment, preset, seed, snapshot).name)
        kind = "DRQN" if policy.recurrent else {"qmix": "QMIX"}.get((model.metadata or {}).get("algorithm"), "DQN")
        return policy, (
            f"the trained {kind} {experiment} ({preset} preset, training seed {seed}, {snapshot} snapshot; {why})"
        )
    return HeuristicLockstep(), f"the hand-written controller (no trained model at {path.as_posix()})"


# -- Fig 5.1 ---------------------------------------------------------------------------------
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
    wrap: Callable[[LockstepPolicy], LockstepPolicy] | None = None,
) -> Path:
    """Fig 7.2 / 7.4: one validation episode of the trained drones, trajectories over the map in time segments.

    ``wrap``, if given, wraps the policy that flies (``reproduce`` reports the flight's progress with it).
    """
    from matplotlib.lines import Line2D

    plt = pyplot()
    policy, who = policy_for(experiment, preset, results)
    if wrap is not None:
        policy = wrap(policy)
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
            vmin, vmax = interior_range(ep.elevation)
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
            contours(ax, ep.elevation, size)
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
        map_axes(ax, size, f"t = {lo * dt:.0f} to {hi * dt:.0f} s (map at {hi * dt:.0f} s)")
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
    return save(fig, out)


# -- all of them -----------------------------------------------------------------------------
FIGURES = {
    "5.1": "fig_5_1_wildfire.png",
    "5.2": "fig_5_2_flood.png",
    "5.3": "fig_5_3_observation.png",
    "7.1": "fig_7_1_training.png",
    "7.2": "fig_7_2_wildfire_episode.png",
    "7.3": "fig_7_3_training_rewards.png",
    "7.4": "fig_7_4_flood_episode.png",
    "validation": "fig_validation_seeds.png",
}


def make_figures(
    results: str | Path = paths.RESULTS,
    out: str | Path = paths.FIGURES,
    preset: str = "quick",
    names: Sequence[str] | None = None,
    env_params: dict[str, Any] | None = None,
    progress: bool = True,
    wrap: Callable[[LockstepPolicy], LockstepPolicy] | None = None,
) -> list[Path]:
    """Draw the figures ``names`` (keys of :data:`FIGURES`; default all) into ``out``.

    The curves and the validation boxes are drawn over the training seeds of
    ``preset`` (:mod:`experiments.curves`), the episodes flown by its median
    seed (:func:`policy_for`); ``wrap`` wraps the policy of the episode figures.
    """
    from experiments import curves

    results, out = Path(results), Path(out)
    names = list(names or FIGURES)
    unknown = sorted(set(names) - set(FIGURES))
    if unknown:
        raise ValueError(f"unknown figure(s) {unknown}; choose from {', '.join(FIGURES)}")
    if any(n.startswith("7.") or n == "validation" for n in names):  # they read the training runs
        paths.existing_results(results)
    makers = {
        "5.1": lambda p: fig_wildfire_evolution(p, env_params=env_params),
        "5.2": lambda p: fig_flood_evolution(p, env_params=env_params),
        "5.3": lambda p: fig_observation(p, env_params=env_params),
        "7.1": lambda p: curves.fig_training_curves(p, results, preset),
        "7.2": lambda p: fig_episode(
            p, results, "wildfire", "wildfire_dqn_independent", preset, env_params=env_params, number="7.2", wrap=wrap
        ),
        "7.3": lambda p: curves.fig_training_rewards(p, results, preset),
        "7.4": lambda p: fig_episode(
            p, results, "flood", "flood_dqn", preset, env_params=env_params, number="7.4", wrap=wrap
        ),
        "validation": lambda p: curves.fig_validation(p, results, preset),
    }
    written = []
    it: Any = names
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(names, desc="figures", unit="figure")
    for name in it:
        written.append(makers[name](out / FIGURES[name]))
    return written


def episode_gifs(
    out: Path,
    tasks: Sequence[str],
    seed: int,
    env_params: dict[str, Any],
    progress: bool,
    n_drones: int = 3,
    n_frames: int = 40,
) -> list[Path]:
    """One episode of the hand-written controller per task, as a GIF of ``n_frames`` frames."""
    from surveillance_env import HeuristicPolicy, SurveillanceEnv
    from surveillance_env.render import record_episode

    written = []
    for task in tasks:
        env = SurveillanceEnv(task, n_drones=n_drones, render_mode="rgb_array", **env_params)
        every = max(env.world.episode_steps // n_frames, 1)
        written.append(
            record_episode(
                env,
                HeuristicPolicy(),
                out / f"{task}_heuristic_{n_drones}drones.gif",
                seed=seed,
                frame_every=every,
                progress=progress,
            )
        )
    return written


__all__ = [
    "episode_gifs",
    "Episode",
    "FIGURES",
    "fig_episode",
    "fig_flood_evolution",
    "fig_observation",
    "policy_for",
    "fig_wildfire_evolution",
    "fly_episode",
    "make_figures",
    "wildfire_rgb",
]
