"""The figures of the studies beyond the thesis: one per study, from its computed table.

``beyond_observability.png``, ``beyond_swarm_size.png``, ``beyond_qmix.png``,
``beyond_benchmarl.png``:
each method's per-seed values, IQM and 95 % interval per condition, beside the
baselines at that condition (:mod:`experiments.beyond` computes the tables).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from experiments.config import BEYOND_CAMERA_RANGES_M, BEYOND_SWARM_SIZES, COVERAGE_RANGE_M
from experiments.plotting import missing, pyplot, save
from experiments.studies import (
    _COLOURS,
    DQN_INDEPENDENT,
    arms,
)

if TYPE_CHECKING:
    from experiments.beyond import BeyondTable


# -- figures -------------------------------------------------------------------------------
def _yerr(rows: pd.DataFrame, prefix: str = "") -> np.ndarray:
    """Error bar lengths below and above the IQM from its interval (none where the interval is NaN)."""
    iqm = rows[prefix + "iqm"].to_numpy(dtype=float)
    low, high = rows[prefix + "iqm_low"].to_numpy(dtype=float), rows[prefix + "iqm_high"].to_numpy(dtype=float)
    return np.nan_to_num(np.vstack([iqm - low, high - iqm]), nan=0.0)


def _selected(table: BeyondTable) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The aggregates and per-seed rows of the table's snapshot."""
    return (
        table.aggregates[table.aggregates.snapshot == table.snapshot],
        table.seeds[table.seeds.snapshot == table.snapshot],
    )


def _methods(study: str) -> list[str]:
    return list(dict.fromkeys(arm.method for arm in arms(study)))


def _no_runs(ax: Any, table: BeyondTable) -> None:

    experiments = sorted({arm.experiment for arm in arms(table.study)})
    missing(ax, f"no runs yet\n(no validated {table.preset} runs of\n" + "\n".join(experiments) + ")")


def _seed_handle(ax: Any) -> None:
    ax.plot([], [], ".", color="0.35", ms=5, label="one training seed")


def _outside_legend(ax: Any) -> None:
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8, frameon=False)


def _baseline_line(ax: Any, baselines: pd.DataFrame, column: str, value: str, baseline: str) -> None:
    """The baseline at each condition (x: ``column``) where it was validated: dashed (heuristic) or dotted (random)."""
    rows = baselines[baselines.baseline == baseline].sort_values(column)
    rows = rows[np.isfinite(rows[value].to_numpy(dtype=float))]
    if rows.empty:
        return
    style = ("--", "0.15", "hand-written controller") if baseline == "heuristic" else (":", "0.5", "random policy")
    ax.plot(rows[column], rows[value], style[0], color=style[1], lw=1.4, marker="x", ms=5, label=style[2])


def fig_observability(table: BeyondTable, out: str | Path) -> Path:
    """Mean metric against camera range, per method: IQM with 95 % CI, the seeds as points, the baselines."""

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8.4, 4.6), constrained_layout=True)
    agg, seeds = _selected(table)
    # the ranges as evenly spaced categories, less seen to the right
    position = {r: k for k, r in enumerate(BEYOND_CAMERA_RANGES_M)}
    methods = _methods("observability")
    for k, method in enumerate(methods):
        offset = (k - (len(methods) - 1) / 2) * 0.16  # keeps the methods' bars apart
        a = agg[agg.method == method].sort_values("camera_range_m", ascending=False)
        if a.empty:
            continue
        s = seeds[seeds.method == method]
        colour = _COLOURS[method]
        x = a.camera_range_m.map(position) + offset
        ax.errorbar(
            x, a.iqm, yerr=_yerr(a), fmt="o-", color=colour, capsize=3, lw=1.6, label=f"{method} (IQM, 95 % CI)"
        )
        ax.plot(s.camera_range_m.map(position) + offset - 0.05, s.mean_metric, ".", color=colour, ms=4, alpha=0.6)
    if agg.empty:
        _no_runs(ax, table)
    else:
        _seed_handle(ax)
    placed = table.baselines.assign(camera_range_m=table.baselines.camera_range_m.map(position))
    for baseline in ("heuristic", "random"):
        _baseline_line(ax, placed, "camera_range_m", "mean_metric", baseline)
    ax.set_xticks(range(len(BEYOND_CAMERA_RANGES_M)), [f"{r}" for r in BEYOND_CAMERA_RANGES_M])
    ax.set_xlim(-0.5, len(BEYOND_CAMERA_RANGES_M) - 0.5)
    ax.set_xlabel("camera range (m)")
    ax.set_ylabel("mean episode metric over the validation seeds")
    ax.grid(alpha=0.3)
    _outside_legend(ax)
    ax.set_title(f"Memory when the drones see less ({table.preset} preset, {table.snapshot} snapshot)", fontsize=10)
    return save(fig, Path(out))


def fig_swarm_size(table: BeyondTable, out: str | Path) -> Path:
    """Metric per drone, coverage and proximity term r4 per drone against N.

    Each panel: the IQM over seeds with its 95 % CI, the seeds as points, the heuristic at each N.
    """

    plt = pyplot()
    fig, (left, right, close) = plt.subplots(1, 3, figsize=(15.5, 4.4), layout="constrained")
    agg, seeds = _selected(table)
    colour = _COLOURS[DQN_INDEPENDENT]
    agg = agg.sort_values("n_drones")
    panels = (
        (left, "per_drone_", "metric_per_drone"),
        (right, "coverage_", "mean_coverage"),
        (close, "r4_per_drone_", "r4_per_drone"),
    )
    for ax, prefix, value in panels:
        shown = agg[np.isfinite(agg[prefix + "iqm"].to_numpy(dtype=float))]
        if not shown.empty:
            ax.errorbar(
                shown.n_drones,
                shown[prefix + "iqm"],
                yerr=_yerr(shown, prefix),
                fmt="o-",
                color=colour,
                capsize=3,
                lw=1.6,
                label=f"{DQN_INDEPENDENT} (IQM, 95 % CI)",
            )
            ax.plot(seeds.n_drones - 0.1, seeds[value], ".", color=colour, ms=4, alpha=0.6)
            _seed_handle(ax)
        elif agg.empty:
            _no_runs(ax, table)
        else:
            missing(ax, "no runs with coverage yet")
        _baseline_line(ax, table.baselines, "n_drones", value, "heuristic")
        if prefix == "per_drone_":  # the random policy's coverage is not a scale anyone needs
            _baseline_line(ax, table.baselines, "n_drones", value, "random")
        ax.set_xticks(list(BEYOND_SWARM_SIZES))
        ax.set_xlim(min(BEYOND_SWARM_SIZES) - 0.5, max(BEYOND_SWARM_SIZES) + 0.5)
        ax.set_xlabel("drones in the swarm (N)")
        ax.grid(alpha=0.3)
    left.set_ylabel("mean episode metric per drone")
    left.set_title("metric per drone", fontsize=10)
    right.set_ylabel(f"mean share of burning cells within {COVERAGE_RANGE_M:g} m of a drone")
    right.set_title(f"coverage within {COVERAGE_RANGE_M:g} m", fontsize=10)
    close.set_ylabel("mean proximity term r4 per drone (episode sum)")
    close.set_title("proximity penalty r4 per drone", fontsize=10)
    legend: dict[str, Any] = {}
    for ax in (left, right, close):
        for handle, label in zip(*ax.get_legend_handles_labels()):
            legend.setdefault(label, handle)
    if legend:
        fig.legend(legend.values(), legend.keys(), loc="outside right upper", fontsize=8, frameon=False)
    fig.suptitle(f"Swarm size ({table.preset} preset, {table.snapshot} snapshot)")
    return save(fig, Path(out))


def fig_qmix(table: BeyondTable, out: str | Path) -> Path:
    """Per-seed validation means of QMIX, team and independent DQN with IQM and CI, the baselines as lines."""
    return _fig_methods(table, out, "Centralized training", (8.4, 4.6))


def fig_benchmarl(table: BeyondTable, out: str | Path) -> Path:
    """Left: per-seed validation means of BenchMARL's algorithms and ours, IQM and CI, the baselines as lines.
    Right: their greedy evaluations on the held-out seeds during training, the median over seeds and the range."""
    plt = pyplot()
    fig, (ax, curves) = plt.subplots(
        1, 2, figsize=(15.5, 5.0), constrained_layout=True, gridspec_kw={"width_ratios": [3, 2]}
    )
    _draw_methods(ax, table, "BenchMARL's algorithms and this package's")
    for method in _methods(table.study):
        c = table.curves[table.curves.method == method] if len(table.curves) else table.curves
        if not len(c):
            continue
        by_step = c.groupby("swarm_steps")["mean_metric"]
        steps = np.asarray(list(by_step.groups), dtype=float) / 1000
        colour = _COLOURS[method]
        curves.plot(
            steps, by_step.median().to_numpy(), "-o", ms=3, color=colour, label=f"{method} ({c.seed.nunique()})"
        )
        curves.fill_between(steps, by_step.min().to_numpy(), by_step.max().to_numpy(), color=colour, alpha=0.12)
    heuristic = table.baselines[table.baselines.baseline == "heuristic"]
    if len(heuristic):
        curves.axhline(float(heuristic.mean_metric.iloc[0]), ls="--", color="0.15", lw=1.2)
    if not len(table.curves):
        missing(curves, "no training curves yet")
    curves.set_xlabel("thousands of swarm steps of training")
    curves.set_ylabel("greedy evaluation (held-out seeds)")
    curves.grid(alpha=0.3)
    if curves.get_legend_handles_labels()[0]:
        curves.legend(fontsize=7, title="median over seeds (seeds)", title_fontsize=7, frameon=False)
    curves.set_title("During training: the median and the range over seeds", fontsize=10)
    return save(fig, Path(out))


def _fig_methods(table: BeyondTable, out: str | Path, title: str, size: tuple[float, float]) -> Path:
    """A study of one condition: each method's per-seed means, IQM and CI, the baselines as lines."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=size, constrained_layout=True)
    _draw_methods(ax, table, title)
    return save(fig, Path(out))


def _draw_methods(ax: Any, table: BeyondTable, title: str) -> None:
    agg, seeds = _selected(table)
    methods = _methods(table.study)
    for x, method in enumerate(methods):
        s = seeds[seeds.method == method].sort_values("seed")
        a = agg[agg.method == method]
        colour = _COLOURS[method]
        if len(s):
            spread = np.linspace(-0.12, 0.12, len(s)) if len(s) > 1 else np.zeros(1)
            ax.plot(x - 0.15 + spread, s.mean_metric, ".", color=colour, ms=6, alpha=0.7)
        if len(a):
            ax.errorbar(
                [x + 0.12],
                a.iqm,
                yerr=_yerr(a),
                fmt="D",
                color=colour,
                capsize=4,
                ms=7,
                label=f"{method} (IQM, 95 % CI)",
            )
    if agg.empty:
        _no_runs(ax, table)
    else:
        _seed_handle(ax)
    for baseline, style, colour, label in (
        ("heuristic", "--", "0.15", "hand-written controller"),
        ("random", ":", "0.5", "random policy"),
    ):
        rows = table.baselines[table.baselines.baseline == baseline]
        if len(rows):
            ax.axhline(float(rows.mean_metric.iloc[0]), ls=style, color=colour, lw=1.4, label=label)
    measured = set(agg.method)
    labels = [
        m.replace(" (", "\n(").replace("BenchMARL ", "BenchMARL\n") + ("" if m in measured else "\n(no runs yet)")
        for m in methods
    ]
    ax.set_xticks(range(len(methods)), labels, fontsize=8 if len(methods) > 4 else None)
    ax.set_xlim(-0.6, len(methods) - 0.4)
    ax.set_xlabel("method (2 drones, 500 m camera)")
    ax.set_ylabel("mean episode metric over the validation seeds")
    ax.grid(alpha=0.3, axis="y")
    _outside_legend(ax)
    ax.set_title(f"{title} ({table.preset} preset, {table.snapshot} snapshot)", fontsize=10)


FIGURES = {
    "observability": fig_observability,
    "swarm_size": fig_swarm_size,
    "qmix": fig_qmix,
    "benchmarl": fig_benchmarl,
}


__all__ = ["FIGURES", "fig_benchmarl", "fig_observability", "fig_qmix", "fig_swarm_size"]
