"""Beyond the thesis: three wildfire studies over training seeds, with baselines, tables and figures.

``observability``
    Does memory help when the drones see less (thesis 8.2.1)? DRQN with
    traces of 8 and of 32 steps vs DQN, at camera ranges of 500, 200 and 100 m.
``swarm_size``
    How do the score per drone, the coverage and the proximity term r4 change
    with the swarm's size?
    Independent-reward DQN with 1, 3 and 5 drones vs the thesis's 2.
``qmix``
    Does centralized training help? QMIX vs DQN with team and with
    independent reward, at the thesis's conditions (2 drones, 500 m).
``benchmarl``
    The field's algorithms (thesis 8.2.2): BenchMARL's MAPPO, IPPO, QMIX and
    VDN vs this package's DQN and QMIX, at the thesis's conditions.

Each trained run counts once: its model's mean over the validation episodes
(``results/validation/wildfire/EXP__PRESET__seedS_SNAPSHOT/episodes.csv``,
found with :func:`experiments.runs.find_validations`). The thesis's conditions
(500 m, 2 drones) reuse the thesis's experiments (``wildfire_dqn_independent``,
``wildfire_drqn``); the others are the ``wildfire_*_cam*`` and
``wildfire_dqn_n*`` experiments of :mod:`experiments.config`.

Baselines
---------
The random policy and the hand-written controller are validated at every
condition (:func:`validate_baselines`), in the folders that
:class:`experiments.runs.BaselineRun` names: ``heuristic`` and ``random`` at the thesis's
conditions, ``heuristic__cam100``, ``random__n5`` ... elsewhere. At a reduced
camera range the controller is built for that camera (it reads the image's
range rings). The swarm-size baselines record the coverage within
:data:`~experiments.config.COVERAGE_RANGE_M` as the sweep's validations do;
the thesis's folders, validated before coverage existed, have none.

Outputs
-------
Per study, into ``results/tables/beyond/``: ``<study>_seeds.csv`` (one row per
experiment, snapshot and training seed), ``<study>.csv`` (per condition,
method and snapshot: the seeds, the interquartile mean over seeds with its
95 % bootstrap interval, the mean, the worst and best seed, and the baselines
at that condition), ``<study>_tests.csv`` (the comparisons: Welch's test on the
pooled episodes as the thesis computed it, Welch's test on the per-seed means,
and the probability of improvement with its interval; statistics of
:mod:`experiments.stats`) and ``<study>.md`` (the tables, the baselines and one
finding per question). Figures into ``thesis_figures/``:
``beyond_observability.png``, ``beyond_swarm_size.png``, ``beyond_qmix.png``, ``beyond_benchmarl.png``.
Missing runs are reported (``no runs yet``), never an error; validations that
flew other episodes (seeds, lengths) or, at one condition, another swarm or
camera raise :class:`~experiments.evidence.IncomparableError` naming both files.
The same inputs give byte-identical CSV and Markdown files.

Wording rule of the findings
----------------------------
The one rule of every table (:func:`experiments.evidence.verdict`): "better"
is worded "memory helps", "centralized training helps", "each drone scores
higher ...", "worse" as "... hurts", "... lower"; ``not yet measured`` and
``no difference shown`` as they are.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments import paths, storage
from experiments.config import COVERAGE_RANGE_M
from experiments.evidence import RULE, IncomparableError, aggregate, check_comparable, compare
from experiments.evidence import fmt as _f
from experiments.evidence import fmt_ci as _ci
from experiments.evidence import fmt_p as _p
from experiments.provenance import digests, run_record, write_config
from experiments.runs import BaselineRun, find_validations
from experiments.studies import (  # noqa: F401 (the study specifications, re-exported)
    _COLOURS,
    CONDITION_COLUMN,
    DQN,
    DQN_INDEPENDENT,
    DQN_TEAM,
    FIGURE_NAMES,
    QMIX,
    QUANTITIES,
    STUDIES,
    TABLE_ENDINGS,
    TASK,
    TITLES,
    Arm,
    Comparison,
    _and,
    _check_study,
    _condition_text,
    aggregate_columns,
    arms,
    baseline_columns,
    comparison_columns,
    comparisons,
    condition_settings,
    conditions,
    finding,
    seed_columns,
    validate_baselines,
)
from experiments.validate import read_episodes


# -- the numbers -------------------------------------------------------------------------
def _seed_value(df: pd.DataFrame, quantity: str, n_drones: int) -> float:
    if quantity == "coverage":
        return float(df["coverage"].mean()) if "coverage" in df else math.nan
    if quantity == "r4_per_drone":  # the proximity term, summed over the drones in episodes.csv
        return float(df["r4"].mean()) / n_drones
    mean = float(df["metric"].mean())
    return mean / n_drones if quantity == "metric_per_drone" else mean


def _episode_values(df: pd.DataFrame, quantity: str, n_drones: int) -> np.ndarray:
    if quantity == "coverage":
        return df["coverage"].to_numpy(dtype=float) if "coverage" in df else np.array([])
    values = df["metric"].to_numpy(dtype=float)
    return values / n_drones if quantity == "metric_per_drone" else values


@dataclass
class BeyondTable:
    """A computed study: per-seed rows, aggregates, tests, baselines, findings and notes.

    ``snapshot`` is the one the findings and the figures use.
    """

    study: str
    title: str
    preset: str
    snapshot: str
    seeds: pd.DataFrame
    aggregates: pd.DataFrame
    tests: pd.DataFrame
    baselines: pd.DataFrame
    findings: list[str]
    notes: list[str]
    #: The greedy evaluations during training of each run (benchmarl: method, seed, swarm_steps, mean_metric).
    curves: pd.DataFrame = field(default_factory=pd.DataFrame)


Runs = dict[tuple[Arm, str], dict[int, pd.DataFrame]]


def _check_episodes(study: str, runs: Runs, run_csvs: dict, base: dict, base_csvs: dict) -> None:
    """The same seeds and episode lengths everywhere; within a condition also the same N and environment."""
    by_condition: dict[Any, tuple[dict[str, Path], dict[str, pd.DataFrame]]] = {}
    for (arm, snapshot), seeds in runs.items():
        csvs, frames = by_condition.setdefault(arm.condition, ({}, {}))
        for seed, df in seeds.items():
            csv = run_csvs[arm, snapshot][seed]
            csvs[csv.parent.name], frames[csv.parent.name] = csv, df
    for (condition, _), df in base.items():
        csvs, frames = by_condition.setdefault(condition, ({}, {}))
        csv = base_csvs[condition, _]
        csvs[csv.parent.name], frames[csv.parent.name] = csv, df
    first: tuple[Path, list[int], list[int]] | None = None
    for condition, (csvs, frames) in by_condition.items():
        for name, df in frames.items():
            seeds, lengths = [int(s) for s in df["seed"]], sorted({int(s) for s in df["steps"]})
            if first is None:
                first = (csvs[name], seeds, lengths)
            elif (seeds, lengths) != first[1:]:
                raise IncomparableError(
                    f"beyond/{study}: cannot compare {paths.for_record(first[0])} with {paths.for_record(csvs[name])}: "
                    f"their seeds or episode lengths differ ({len(first[1])} vs {len(seeds)} episodes, lengths "
                    f"{first[2]} vs {lengths}); validate both on the same episodes"
                )
        check_comparable(f"beyond/{study} ({_condition_text(study, condition) or 'thesis conditions'})", csvs, frames)


def build_study(
    study: str, preset: str = "cpu", results: str | Path = paths.RESULTS, snapshot: str = "best"
) -> BeyondTable:
    """Read every validated run and baseline of ``study`` and compute its tables and findings.

    Parameters
    ----------
    study : {"observability", "swarm_size", "qmix", "benchmarl"}
    preset : str
        Preset of the trained runs (``cpu``: several seeds per experiment).
    results : path
        Results folder (its ``validation/wildfire/``); missing runs are noted, not errors.
    snapshot : {"best", "last"}
        Snapshot of the findings (the tables show both).

    Raises
    ------
    IncomparableError
        When two validations of the study flew other episodes (seeds, lengths)
        or, at one condition, another swarm size or environment.
    """
    _check_study(study)
    if snapshot not in paths.SNAPSHOTS:
        raise ValueError(f"snapshot must be one of {paths.SNAPSHOTS}, got {snapshot!r}")
    cond = CONDITION_COLUMN[study]
    notes: list[str] = []
    runs: Runs = {}
    run_csvs: dict[tuple[Arm, str], dict[int, Path]] = {}
    for arm in arms(study):
        found = find_validations(TASK, arm.experiment, preset, results)
        if not found:
            where = _condition_text(study, arm.condition)
            notes.append(
                f"no runs yet: no validated {preset} runs of {arm.experiment} ({arm.method}{', ' + where if where else ''})"
            )
        for (snap, seed), csv in sorted(found.items(), key=lambda kv: (paths.SNAPSHOTS.index(kv[0][0]), kv[0][1])):
            runs.setdefault((arm, snap), {})[seed] = read_episodes(csv)
            run_csvs.setdefault((arm, snap), {})[seed] = csv
    base: dict[tuple[Any, str], pd.DataFrame] = {}
    base_csvs: dict[tuple[Any, str], Path] = {}
    for condition in conditions(study):
        n_drones, camera = condition_settings(study, condition)
        for baseline in paths.BASELINES:
            folder = BaselineRun(baseline, n_drones, camera).name
            csv = paths.validation_csv(TASK, folder, results)
            if csv.is_file():
                base[condition, baseline], base_csvs[condition, baseline] = read_episodes(csv), csv
            else:
                notes.append(
                    f"no validation of the {baseline} baseline yet ({folder}; python -m experiments beyond "
                    f"--validate-baselines --study {study})"
                )
    _check_episodes(study, runs, run_csvs, base, base_csvs)

    seed_rows = []
    no_coverage: dict[str, list[str]] = {}  # folder group -> seeds, for the note
    for (arm, snap), seeds in runs.items():
        for seed, df in seeds.items():
            row: dict[str, Any] = {cond: arm.condition} if cond else {}
            row.update(
                method=arm.method,
                experiment=arm.experiment,
                snapshot=snap,
                seed=seed,
                episodes=len(df),
                mean_metric=float(df["metric"].mean()),
                std_metric=float(df["metric"].std(ddof=1)) if len(df) > 1 else math.nan,
            )
            if study == "swarm_size":
                row.update(
                    metric_per_drone=_seed_value(df, "metric_per_drone", arm.n_drones),
                    mean_coverage=_seed_value(df, "coverage", arm.n_drones),
                    r4_per_drone=_seed_value(df, "r4_per_drone", arm.n_drones),
                )
                if "coverage" not in df:
                    no_coverage.setdefault(f"{arm.experiment} ({snap})", []).append(str(seed))
            seed_rows.append(row)
    if study == "swarm_size":
        for (condition, baseline), df in base.items():
            if "coverage" not in df:
                no_coverage.setdefault(base_csvs[condition, baseline].parent.name, [])
    if no_coverage:
        notes.append(
            "coverage is NaN ('-') where episodes.csv has no coverage column (validated before validations "
            "recorded it): "
            + "; ".join(f"{name} seeds {', '.join(seeds)}" if seeds else name for name, seeds in no_coverage.items())
        )

    def baseline_value(condition: Any, baseline: str, quantity: str) -> float:
        df = base.get((condition, baseline))
        return math.nan if df is None else _seed_value(df, quantity, condition_settings(study, condition)[0])

    aggregates = []
    for (arm, snap), seeds in runs.items():
        means = [_seed_value(df, "metric", arm.n_drones) for df in seeds.values()]
        row = {cond: arm.condition} if cond else {}
        row.update(method=arm.method, experiment=arm.experiment, snapshot=snap, seeds=len(means), **aggregate(means))
        row.update(
            heuristic=baseline_value(arm.condition, "heuristic", "metric"),
            random=baseline_value(arm.condition, "random", "metric"),
        )
        if study == "swarm_size":
            per_drone = aggregate([m / arm.n_drones for m in means], "per_drone_")
            covered = [_seed_value(df, "coverage", arm.n_drones) for df in seeds.values()]
            coverage = aggregate(covered, "coverage_")
            row.update({k: per_drone[k] for k in ("per_drone_iqm", "per_drone_iqm_low", "per_drone_iqm_high")})
            row["heuristic_per_drone"] = baseline_value(arm.condition, "heuristic", "metric_per_drone")
            row["coverage_seeds"] = int(np.isfinite(covered).sum())
            row.update({k: coverage[k] for k in ("coverage_iqm", "coverage_iqm_low", "coverage_iqm_high")})
            row["heuristic_coverage"] = baseline_value(arm.condition, "heuristic", "coverage")
            r4 = aggregate([_seed_value(df, "r4_per_drone", arm.n_drones) for df in seeds.values()], "r4_per_drone_")
            row.update({k: r4[k] for k in ("r4_per_drone_iqm", "r4_per_drone_iqm_low", "r4_per_drone_iqm_high")})
            row["heuristic_r4_per_drone"] = baseline_value(arm.condition, "heuristic", "r4_per_drone")
        aggregates.append(row)

    baselines = []
    for (condition, baseline), df in base.items():
        row = {cond: condition} if cond else {}
        row.update(
            baseline=baseline,
            folder=base_csvs[condition, baseline].parent.name,
            episodes=len(df),
            mean_metric=float(df["metric"].mean()),
        )
        if study == "swarm_size":
            row["metric_per_drone"] = row["mean_metric"] / condition
            row["mean_coverage"] = baseline_value(condition, baseline, "coverage")
            row["r4_per_drone"] = baseline_value(condition, baseline, "r4_per_drone")
        baselines.append(row)

    curves = _curves(study, preset, results, runs) if study == "benchmarl" else pd.DataFrame()
    if study == "benchmarl":
        notes += _budget_notes(runs, base, curves, snapshot)
    tests, findings = [], []
    for comparison in comparisons(study):
        for snap in paths.SNAPSHOTS:
            row = _test(study, comparison, snap, runs)
            if row["seeds_a"] and row["seeds_b"]:
                tests.append(row)
            if snap == snapshot:
                findings.append(finding(study, comparison, row))
    return BeyondTable(
        study,
        TITLES[study],
        preset,
        snapshot,
        pd.DataFrame(seed_rows, columns=seed_columns(study)),
        pd.DataFrame(aggregates, columns=aggregate_columns(study)),
        pd.DataFrame(tests, columns=comparison_columns(study)),
        pd.DataFrame(baselines, columns=baseline_columns(study)),
        findings,
        notes,
        curves,
    )


def _budget_notes(runs: Runs, base: dict, curves: pd.DataFrame, snapshot: str) -> list[str]:
    """A note for each BenchMARL algorithm none of whose seeds beats the controller at the DQN's budget: its curve."""
    if (None, "heuristic") not in base:
        return []
    controller = float(base[None, "heuristic"]["metric"].mean())
    notes = []
    for (arm, snap), by_seed in runs.items():
        if snap != snapshot or not arm.experiment.startswith("benchmarl_"):
            continue
        means = {seed: float(df["metric"].mean()) for seed, df in by_seed.items()}
        if max(means.values()) > controller:
            continue
        text = (
            f"{arm.method} does not reach the controller at this budget: its best seed validates at "
            f"{max(means.values()):.0f} against the controller's {controller:.0f} ({len(means)} seed(s))"
        )
        curve = curves[curves.method == arm.method]
        if len(curve):
            top = curve.loc[curve.mean_metric.idxmax()]
            text += (
                f"; its held-out evaluations peaked at {top.mean_metric:.0f} (seed {int(top.seed)}, "
                f"{int(top.swarm_steps):,} swarm steps), its curves are in the study's figure"
            )
        notes.append(text + ". A longer budget was not run.")
    return notes


def _curves(study: str, preset: str, results: str | Path, runs: Runs) -> pd.DataFrame:
    """Every validated run's greedy evaluations on the held-out seeds during training (its ``evaluations.csv``)."""
    rows = []
    for arm in arms(study):
        seeds = sorted({seed for (a, _), by_seed in runs.items() if a == arm for seed in by_seed})
        for seed in seeds:
            csv = paths.run_dir(arm.experiment, preset, seed, results) / paths.EVALUATIONS_CSV
            if csv.is_file():
                ev = pd.read_csv(storage.verify_file(csv))
                rows += [
                    {"method": arm.method, "seed": seed, "swarm_steps": int(k), "mean_metric": float(v)}
                    for k, v in zip(ev["swarm_steps"], ev["mean_metric"])
                ]
    return pd.DataFrame(rows, columns=["method", "seed", "swarm_steps", "mean_metric"])


def _test(study: str, c: Comparison, snapshot: str, runs: Runs) -> dict[str, Any]:
    """One row of ``<study>_tests.csv``: seeds, IQMs, pooled and per-seed Welch, P(A > B) and the verdict."""

    def side(arm: Arm) -> tuple[np.ndarray, np.ndarray]:
        seeds = runs.get((arm, snapshot), {})
        values, pooled = [], []
        for df in seeds.values():
            value = _seed_value(df, c.quantity, arm.n_drones)
            if np.isfinite(value):  # coverage: only the seeds validated with it
                values.append(value)
                pooled.append(_episode_values(df, c.quantity, arm.n_drones))
        return np.array(values), (np.concatenate(pooled) if pooled else np.array([]))

    (va, pa), (vb, pb) = side(c.a), side(c.b)
    row: dict[str, Any] = {}
    if study == "observability":
        row["camera_range_m"] = c.a.condition
    elif study == "swarm_size":
        row.update(n_drones_a=c.a.condition, n_drones_b=c.b.condition)
    row.update(
        quantity=c.quantity,
        a=c.a.method,
        b=c.b.method,
        experiment_a=c.a.experiment,
        experiment_b=c.b.experiment,
        snapshot=snapshot,
        seeds_a=len(va),
        seeds_b=len(vb),
        iqm_a=aggregate(va)["iqm"],
        iqm_b=aggregate(vb)["iqm"],
    )
    tested = compare(va, vb, pa, pb)
    row.update({k: v for k, v in tested.items() if k not in ("seeds_a", "seeds_b")})
    return row


# -- Markdown and CSV ----------------------------------------------------------------------
def _row(cells: Sequence[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _head(cells: Sequence[str], left: int) -> list[str]:
    """A header and its rule: the first ``left`` columns left-aligned, the others right-aligned."""
    return [_row(cells), "|" + "---|" * left + "---:|" * (len(cells) - left)]


_AGGREGATE_HEAD = "method|snapshot|seeds|IQM [95 % CI]|mean|worst seed|best seed|heuristic|random".split("|")
_SWARM_HEAD = (
    "method|snapshot|seeds|IQM per drone [95 % CI]|IQM [95 % CI]|worst seed|coverage IQM [95 % CI]|"
    "heuristic per drone|heuristic coverage|r4 per drone IQM [95 % CI]|heuristic r4 per drone"
).split("|")
_TEST_HEAD = "quantity|A|B|snapshot|seeds|pooled Welch T (p)|per-seed Welch T (p)|P(A > B) [95 % CI]|verdict".split("|")


def _md_aggregates(table: BeyondTable) -> list[str]:
    study, cond = table.study, CONDITION_COLUMN[table.study]
    swarm = study == "swarm_size"
    head = (["condition"] if cond else []) + (_SWARM_HEAD if swarm else _AGGREGATE_HEAD)
    lines = _head(head, 3 if cond else 2)
    measured = {(r["method"], r[cond] if cond else None) for _, r in table.aggregates.iterrows()}
    for arm in arms(study):
        where = [_condition_text(study, arm.condition)] if cond else []
        if (arm.method, arm.condition) not in measured:
            lines.append(_row(where + [arm.method, "-", "0", "no runs yet"] + [""] * (len(head) - len(where) - 4)))
            continue
        group = table.aggregates[table.aggregates.method == arm.method]
        for _, a in (group[group[cond] == arm.condition] if cond else group).iterrows():
            cells = [a.method, a.snapshot, str(a.seeds)]
            if swarm:
                cells += [_ci(a, "per_drone_"), _ci(a), _f(a.worst_seed), _ci(a, "coverage_", 3)]
                cells += [_f(a.heuristic_per_drone), _f(a.heuristic_coverage, 3)]
                cells += [_ci(a, "r4_per_drone_", 1), _f(a.heuristic_r4_per_drone, 1)]
            else:
                cells += [_ci(a), _f(a["mean"]), _f(a.worst_seed), _f(a.best_seed), _f(a.heuristic), _f(a.random)]
            lines.append(_row(where + cells))
    return lines


def _md_baselines(table: BeyondTable) -> list[str]:
    study, cond = table.study, CONDITION_COLUMN[table.study]
    swarm = study == "swarm_size"
    head = (["condition"] if cond else []) + ["baseline", "folder", "episodes", "mean metric"]
    extra = ["per drone", "coverage", "r4 per drone"] if swarm else []
    lines = _head(head + extra, len(head) - 2)
    have = {(r["baseline"], r[cond] if cond else None): r for _, r in table.baselines.iterrows()}
    for condition in conditions(study):
        where = [_condition_text(study, condition)] if cond else []
        for baseline in paths.BASELINES:
            b = have.get((baseline, condition))
            if b is None:
                folder = BaselineRun(baseline, *condition_settings(study, condition)).name
                lines.append(_row(where + [baseline, folder, "-", "no validation yet"] + [""] * len(extra)))
                continue
            cells = [baseline, b.folder, str(b.episodes), _f(b.mean_metric)]
            if swarm:
                cells += [_f(b.metric_per_drone), _f(b.mean_coverage, 3), _f(b.r4_per_drone, 1)]
            lines.append(_row(where + cells))
    return lines


def _md_seeds(table: BeyondTable) -> list[str]:
    study, cond = table.study, CONDITION_COLUMN[table.study]
    seeds = sorted(table.seeds.seed.unique())
    value = "metric_per_drone" if study == "swarm_size" else "mean_metric"
    keys = [*([cond] if cond else []), "method", "snapshot"]
    lines = _head((["condition"] if cond else []) + ["method", "snapshot"] + [f"seed {s}" for s in seeds], len(keys))
    for key, group in table.seeds.groupby(keys, sort=False):
        where = [_condition_text(study, key[0])] if cond else []
        by_seed = dict(zip(group.seed, group[value]))
        lines.append(_row(where + list(key[-2:]) + [_f(by_seed.get(s, math.nan)) for s in seeds]))
    return lines


def _md_tests(table: BeyondTable) -> list[str]:
    study = table.study
    cond = CONDITION_COLUMN[study]
    lines = _head((["condition"] if cond else []) + _TEST_HEAD, 5 if cond else 4)
    lines[1] = lines[1][: -len("---:|")] + "---|"  # the verdict, left-aligned
    for _, t in table.tests.iterrows():
        if study == "observability":
            where, a, b = [f"{t.camera_range_m} m"], t.a, t.b
        elif study == "swarm_size":
            where, a, b = [f"N = {t.n_drones_a} vs {t.n_drones_b}"], f"N = {t.n_drones_a}", f"N = {t.n_drones_b}"
        else:
            where, a, b = [], t.a, t.b
        poi = f"{_f(t.p_improvement, 2)} [{_f(t.p_improvement_low, 2)}, {_f(t.p_improvement_high, 2)}]"
        welch = [f"{_f(t.pooled_T, 2)} ({_p(t.pooled_p)})", f"{_f(t.seed_T, 2)} ({_p(t.seed_p)})"]
        seeds = f"{t.seeds_a} / {t.seeds_b}"
        lines.append(_row(where + [QUANTITIES[t.quantity], a, b, t.snapshot, seeds, *welch, poi, t.verdict]))
    return lines


def to_markdown(table: BeyondTable) -> str:
    """The study as Markdown: how to read it, aggregates (with missing arms), baselines, seeds, tests, findings."""
    swarm = table.study == "swarm_size"
    coverage = (
        f", divided by N for the metric per drone; coverage: the mean share of the burning cells within "
        f"{COVERAGE_RANGE_M:g} m of some drone; r4 per drone: the proximity term (the penalty for flying close "
        "to another drone) summed over an episode's drones, averaged over the episodes and divided by N"
    )
    lines = [f"## {table.title} (over training seeds)", ""]
    lines.append(
        f"Preset **{table.preset}**, wildfire. Each training seed's model is validated on the same validation "
        "seeds; its number is its mean episode metric (higher is better)"
        + (coverage if swarm else "")
        + ". IQM: interquartile mean over seeds with a 95 % percentile-bootstrap interval. `best`: the snapshot "
        "selected on the held-out evaluation seeds; `last`: the final network. Findings use the "
        f"`{table.snapshot}` snapshots."
    )
    if table.study == "benchmarl":
        lines += [
            "",
            "BenchMARL's algorithms train at the DQN's budget in swarm steps, with its held-out evaluations "
            "selecting the `best` snapshot and, for QMIX and VDN, its replay settings "
            "(`experiments.benchmarl_runs`); MAPPO and IPPO learn from the independent reward, QMIX and VDN "
            "from the team reward. Every policy flies the same validation episodes, its actions computed in "
            "float64.",
        ]
    lines += ["", RULE, "", *_md_aggregates(table), "", "Baselines at each condition:", "", *_md_baselines(table)]
    if len(table.seeds):
        lines += ["", "Per-seed means" + (" per drone" if swarm else "") + ":", "", *_md_seeds(table)]
    if len(table.tests):
        lines += ["", "Tests:", "", *_md_tests(table)]
    lines += ["", f"Findings ({table.snapshot} snapshots):", "", *[f"- {f}" for f in table.findings]]
    if table.notes:
        lines += ["", "Notes:", "", *[f"- {n}" for n in table.notes]]
    return "\n".join(lines) + "\n"


def table_files(study: str, out: str | Path) -> list[Path]:
    """The four table files of ``study`` in ``out`` (aggregates, seeds, tests, Markdown)."""
    return [Path(out) / f"{_check_study(study)}{ending}" for ending in TABLE_ENDINGS]


def write_study(table: BeyondTable, out: str | Path) -> list[Path]:
    """``<study>.csv``, ``<study>_seeds.csv``, ``<study>_tests.csv`` and ``<study>.md`` into ``out``."""
    from experiments.tables import write_files

    return write_files(table_files(table.study, out), table, to_markdown(table))


from experiments.study_figures import FIGURES  # noqa: E402


def make_beyond(
    results: str | Path = paths.RESULTS,
    tables_out: str | Path | None = None,
    figures_out: str | Path | None = None,
    preset: str = "cpu",
    studies: Sequence[str] = STUDIES,
    snapshot: str = "best",
    log: Callable[[str], None] | None = None,
) -> list[Path]:
    """Tables and figures of ``studies``; returns the paths written (per study: 4 table files, 1 figure).

    Every study is built (every CSV read and checked) before any file is written.
    The tables folder's record holds the digests of the table files (as
    :func:`experiments.tables.make_tables` does).

    Parameters
    ----------
    results : path
        Results folder to read (it must exist; its runs may be missing).
    tables_out : path, optional
        Default ``results/tables/beyond/``.
    figures_out : path, optional
        Default the repository's ``thesis_figures/``.
    preset : str
    studies : sequence of str
        Some of :data:`STUDIES`.
    snapshot : {"best", "last"}
        Snapshot of the findings and figures.
    log : callable, optional
        Called with each study's findings, a line each (``beyond, STUDY: ...``).
    """
    paths.existing_results(results)
    studies = [_check_study(s) for s in dict.fromkeys(studies)]
    tables_out = Path(tables_out) if tables_out is not None else paths.tables_dir(results) / "beyond"
    figures_out = Path(figures_out) if figures_out is not None else paths.FIGURES
    written: list[Path] = []
    built = {study: build_study(study, preset, results, snapshot) for study in studies}  # all read before any write
    tables = [f for study in studies for f in table_files(study, tables_out)]
    before = digests(tables)  # the figures are left out: PNG bytes may differ between runs of the same inputs
    for study, table in built.items():
        written += write_study(table, tables_out)
        for line in table.findings if log is not None else []:
            log(f"beyond, {study}: {line}")
        written.append(FIGURES[study](table, figures_out / FIGURE_NAMES[study]))
    record = run_record(
        "beyond",
        preset=preset,
        snapshot=snapshot,
        results=paths.for_record(results),
        studies=studies,
        figures=[paths.for_record(p) for p in written if p.suffix == ".png"],
    )
    write_config(tables_out, record, outputs_before=before, vouches=[f.name for f in tables])
    return written


__all__ = [
    "Arm",
    "BeyondTable",
    "Comparison",
    "FIGURE_NAMES",
    "QUANTITIES",
    "STUDIES",
    "aggregate_columns",
    "arms",
    "baseline_columns",
    "build_study",
    "comparison_columns",
    "comparisons",
    "condition_settings",
    "conditions",
    "finding",
    "make_beyond",
    "seed_columns",
    "table_files",
    "to_markdown",
    "validate_baselines",
    "write_study",
]
