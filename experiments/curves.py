"""Curves and boxes for any list of runs: Figs 7.1 and 7.3 over training seeds, validation per seed.

One seed draws its curve; several draw their mean with a band.

``fig_training_curves`` (Fig 7.1)
    Left: each wildfire DQN experiment's training curve (episode metric,
    21-episode running average, against swarm steps), the mean over seeds
    with its 95 % Student-t band (:func:`~experiments.stats.mean_interval`).
    Right: the greedy evaluations on the held-out seeds that checkpoint
    selection used, mean and band the same way; a marker where each seed's
    best snapshot was.
``fig_training_rewards`` (Fig 7.3)
    The unfiltered training reward per drone (each round's finished
    episodes averaged, then mean and band over seeds), the wildfire's
    independent-reward DQN beside the flood's DQN.
``fig_validation``
    Every seed's 100 validation episodes (selected snapshot) as a box, per
    experiment, beside the random policy and the hand-written controller,
    with the thesis's validation mean where it gives one; the wildfire
    experiments on the left, the flood's on the right.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments import paths, plotting, storage
from experiments.plotting import RUNNING_WINDOW, missing, pyplot, save
from experiments.runs import TrainedRun, find_validations, training_seeds
from experiments.stats import mean_interval
from experiments.tables import TABLES
from experiments.validate import read_episodes

#: The thesis's validation means, by experiment (from the table specifications).
THESIS_MEANS = {
    row.experiment: row.thesis_mean for spec in TABLES.values() for row in spec.rows if row.thesis_mean is not None
}

WILDFIRE = tuple(
    (e, plotting.label(e), plotting.colour(e))
    for e in ("wildfire_dqn_independent", "wildfire_dqn_team", "wildfire_drqn")
)


def running_average(values: Any, window: int = RUNNING_WINDOW) -> np.ndarray:
    """Trailing mean over the last ``window`` values (fewer at the start)."""
    return pd.Series(np.asarray(values, dtype=float)).rolling(window, min_periods=1).mean().to_numpy()


def _training_runs(experiment: str, preset: str, results: Path) -> dict[int, Path]:
    """``{seed: run folder}`` of the finished runs of ``experiment`` under ``preset``."""
    return {
        seed: TrainedRun(experiment, preset, seed).training_dir(results)
        for seed in training_seeds(experiment, preset, results)
    }


def _band(ax: Any, curves: list[pd.Series], colour: str, label: str) -> pd.DataFrame:
    """Mean over the seeds' curves (aligned on their common x) and its 95 % Student-t band.

    Returns the drawn table (columns ``mean``, ``low``, ``high``, indexed by x); empty where
    the curves share no x. With one seed only the mean is drawn.
    """
    table = pd.concat(curves, axis=1).sort_index().dropna()
    if table.empty:
        return pd.DataFrame(columns=["mean", "low", "high"])
    mean, low, high = mean_interval(table.to_numpy())
    if table.shape[1] > 1:
        ax.fill_between(table.index, low, high, color=colour, alpha=0.18, lw=0)
    n = table.shape[1]
    ax.plot(table.index, mean, "-", color=colour, lw=2, label=f"{label} ({n} seed{'s' if n > 1 else ''})")
    return pd.DataFrame({"mean": mean, "low": low, "high": high}, index=table.index)


def fig_training_curves(out: Path, results: Path, preset: str = "cpu") -> Path:
    """Training curves and evaluation curves over seeds (module docstring)."""
    plt = pyplot()
    fig, (left, right) = plt.subplots(1, 2, figsize=(12.0, 4.6), constrained_layout=True)
    shown = 0
    for experiment, label, colour in WILDFIRE[:2]:  # noqa: F402 (the style's names, per experiment)
        runs = _training_runs(experiment, preset, results)
        curves, evals = [], []
        for folder in runs.values():
            log = pd.read_csv(storage.verify_file(folder / paths.TRAINING_LOG, required=False))
            per_round = log.groupby("swarm_steps").episode_metric.mean()  # the swarms of one round end together
            curves.append(
                pd.Series(running_average(per_round.to_numpy(), max(1, RUNNING_WINDOW // 8)), per_round.index)
            )
            ev = folder / paths.EVALUATIONS_CSV
            if ev.is_file():
                e = pd.read_csv(storage.verify_file(ev, required=False))
                evals.append(pd.Series(e.mean_metric.to_numpy(), e.swarm_steps.to_numpy()))
                best = e.loc[e.mean_metric.idxmax()]
                right.plot(best.swarm_steps, best.mean_metric, "*", color=colour, ms=9, alpha=0.8)
        if curves:
            _band(left, curves, colour, label)
            shown += 1
        if evals:
            _band(right, evals, colour, label)
    if not shown:
        missing(left, f"no finished {preset} runs in {Path(results).as_posix()}/training/")
    for ax in (left, right):
        ax.set_xlabel("swarm steps (0.1 s each)")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8.5, loc="lower right")
    left.set_ylabel("episode metric (training, epsilon-greedy)")
    left.set_title(f"training episodes, running average over ~{RUNNING_WINDOW} episodes", fontsize=10)
    right.set_ylabel("greedy mean metric on the 10 evaluation seeds")
    right.set_title("evaluations for checkpoint selection (stars: each seed's best)", fontsize=10)
    fig.suptitle(
        f"Fig 7.1  Wildfire DQN training over training seeds, 2 drones ({preset} preset; lines: mean over seeds, "
        "bands: its 95 % Student-t interval)"
    )
    return save(fig, out)


FLOOD = tuple((e, plotting.label(e), plotting.colour(e)) for e in ("flood_dqn", "flood_dqn_team"))

#: Fig 7.3's two experiments: (experiment, task, colour).
REWARD_RUNS = (("wildfire_dqn_independent", "wildfire", "#e65100"), ("flood_dqn", "flood", "#1565c0"))


def fig_training_rewards(out: Path, results: Path, preset: str = "cpu") -> Path:
    """Fig 7.3 over seeds: the unfiltered training reward per drone, wildfire vs flood (module docstring)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 4.4), constrained_layout=True)
    for ax, (experiment, task, colour) in zip(axes, REWARD_RUNS):
        curves = []
        for folder in _training_runs(experiment, preset, results).values():
            log = pd.read_csv(storage.verify_file(folder / paths.TRAINING_LOG, required=False))
            per_round = log.groupby("swarm_steps").mean_drone_return.mean()
            curves.append(pd.Series(per_round.to_numpy(), per_round.index))
        if not curves or _band(ax, curves, colour, f"{task}: {experiment}").empty:
            missing(ax, f"no finished {preset} run of {experiment} in {Path(results).as_posix()}/training/")
        else:  # under the axes: inside, any corner can hide a point of a noisy curve
            ax.legend(fontsize=8.5, loc="upper center", bbox_to_anchor=(0.5, -0.16), frameon=False)
        ax.set_xlabel("swarm steps (0.1 s each)")
        ax.set_ylabel("episode return per drone (training, unfiltered)")
        ax.set_title(f"{task} ({'5000' if task == 'wildfire' else '10000'}-step episodes)", fontsize=10)
        ax.grid(alpha=0.3)
    fig.suptitle(
        f"Fig 7.3  Training rewards, wildfire vs flood, over training seeds (DQN, independent reward, {preset} preset;"
        " mean over seeds of each round's episodes, band: its 95 % Student-t interval)",
        fontsize=10,
    )
    return save(fig, out)


def _validation_panel(
    ax: Any, task: str, experiments: tuple[tuple[str, str, str], ...], results: Path, preset: str, snapshot: str
) -> list[str]:
    """One task's boxes: every seed of each experiment, then the random policy and the controller.

    Returns the boxes' labels (empty where no run of ``preset`` is validated).
    """
    data, labels, colours, position = [], [], [], 0
    ticks = []
    for experiment, label, colour in experiments:
        runs = {
            seed: csv
            for (snap, seed), csv in find_validations(task, experiment, preset, results).items()
            if snap == snapshot
        }
        if not runs:
            continue
        start = position
        for seed, csv in sorted(runs.items()):
            data.append(read_episodes(csv).metric.to_numpy())
            labels.append(f"s{seed}")
            colours.append(colour)
            position += 1
        ticks.append(((start + position - 1) / 2, label))
        if experiment in THESIS_MEANS:
            ax.hlines(THESIS_MEANS[experiment], start + 0.6, position + 0.4, colors=colour, linestyles="--", lw=1.2)
        position += 1
        data.append(np.array([]))
        labels.append("")
        colours.append("white")
    if not ticks:
        missing(ax, f"no validated {preset} runs in {Path(results).as_posix()}/validation/{task}/")
        return []
    for name, label, colour in (("random", "random", "0.5"), ("heuristic", "hand-written", "0.2")):
        csv = paths.validation_csv(task, name, results)
        if csv.is_file():
            data.append(read_episodes(csv).metric.to_numpy())
            labels.append(label)
            colours.append(colour)
            position += 1
    boxes = ax.boxplot(
        [d if d.size else [np.nan] for d in data],
        patch_artist=True,
        widths=0.7,
        showfliers=True,
        flierprops={"ms": 2},
    )
    for patch, colour in zip(boxes["boxes"], colours):
        patch.set_facecolor(colour)
        patch.set_alpha(0.55)
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=8)
    for x, label in ticks:
        ax.text(x + 1, 1.01, label, transform=ax.get_xaxis_transform(), ha="center", va="bottom", fontsize=9)
    ax.set_title(f"{task}, 2 drones", fontsize=10, pad=16)
    ax.grid(alpha=0.3, axis="y")
    return labels


def fig_validation(out: Path, results: Path, preset: str = "cpu", snapshot: str = "best") -> Path:
    """Validation episodes per training seed, per experiment, beside the baselines (module docstring)."""
    plt = pyplot()
    fig, (ax_w, ax_f) = plt.subplots(
        1, 2, figsize=(14.0, 4.8), constrained_layout=True, gridspec_kw={"width_ratios": [3, 1.3]}
    )
    _validation_panel(ax_w, "wildfire", WILDFIRE, Path(results), preset, snapshot)
    _validation_panel(ax_f, "flood", FLOOD, Path(results), preset, snapshot)
    ax_w.set_ylabel("episode metric (100 validation episodes per box)")
    fig.suptitle(
        f"Validation per training seed ({snapshot} snapshot, {preset} preset) beside the baselines; "
        "dashed: the thesis's validation mean",
        fontsize=10,
    )
    return save(fig, out)


__all__ = [
    "REWARD_RUNS",
    "fig_training_curves",
    "fig_training_rewards",
    "fig_validation",
    "running_average",
]
