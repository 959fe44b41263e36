"""The thesis's tables over training seeds: a row per seed, aggregates with bootstrap intervals, verdicts.

For a preset trained on several seeds (``cpu``; runs of
``python -m experiments sweep``), each method of a table is a set of training
runs, and each run gives one number: its model's mean episode metric over
the 100 validation seeds (``results/validation/TASK/EXP__PRESET__seedS_SNAPSHOT/``).
A table then shows, per method and snapshot (``best``: selected on the
held-out evaluation seeds, the default; ``last``: the network at the end of
training, what the thesis validated):

- one row per seed (``<table>_seeds.csv``);
- the interquartile mean over seeds with its 95 % bootstrap interval, the
  mean, the worst seed, and the thesis's number where it gives one
  (``<table>.csv``);
- for each pair the thesis compares: its Welch test on the pooled episodes
  (what the thesis computed, on one model per method), Welch's test on the
  per-seed means, and the probability of improvement with its interval
  (``<table>_tests.csv``); and a line saying whether the thesis's
  conclusion is reproduced (``<table>.md``).

The statistics are those of :mod:`experiments.stats`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from experiments import paths, stats
from experiments.runs import find_validations
from experiments.tables import TABLES, IncomparableError, check_comparable, welch_test
from experiments.validate import read_episodes

#: Validation means of the thesis (Table 7.1) by experiment.
THESIS_MEANS = {"wildfire_dqn_independent": -1837.0, "wildfire_dqn_team": -1868.0}

#: The thesis's Welch tests and conclusions, by table and pair of experiments.
THESIS_TESTS = {
    ("table_7_1", "wildfire_dqn_independent", "wildfire_dqn_team"): (1.07, 0.28, "no difference"),
    ("table_drqn_vs_dqn", "wildfire_drqn", "wildfire_dqn_independent"): (1.17, 0.24, "no difference"),
}

#: The bars of the CPU preset: every seed's selected model at least this, and the IQM at least this.
BARS = {
    "wildfire_dqn_independent": (-2100.0, -2020.0),
    "wildfire_dqn_team": (-2100.0, -2055.0),
    "wildfire_drqn": (-2100.0, None),
}

#: Training seeds per wildfire experiment that the results aim for.
PLANNED_SEEDS = 5

SEED_COLUMNS = ["method", "experiment", "snapshot", "seed", "episodes", "mean_metric", "std_metric"]
AGGREGATE_COLUMNS = [
    "method",
    "experiment",
    "snapshot",
    "seeds",
    "iqm",
    "iqm_low",
    "iqm_high",
    "mean",
    "worst_seed",
    "best_seed",
    "thesis",
]
TEST_COLUMNS = [
    "a",
    "b",
    "experiment_a",
    "experiment_b",
    "snapshot",
    "seeds_a",
    "seeds_b",
    "pooled_T",
    "pooled_p",
    "seed_T",
    "seed_p",
    "p_improvement",
    "p_improvement_low",
    "p_improvement_high",
    "thesis_T",
    "thesis_p",
]


@dataclass
class SeedTable:
    """A computed seed-level table."""

    name: str
    title: str
    preset: str
    seeds: pd.DataFrame
    aggregates: pd.DataFrame
    tests: pd.DataFrame
    baselines: pd.DataFrame
    verdicts: list[str]
    notes: list[str]


def build_seed_table(name: str, preset: str, results: str | Path = paths.RESULTS) -> SeedTable:
    """The seed-level version of table ``name`` (a key of :data:`experiments.tables.TABLES`)."""
    spec = TABLES[name]
    seed_rows, notes = [], []
    per_seed: dict[tuple[str, str], dict[int, np.ndarray]] = {}
    csvs: dict[str, Path] = {}
    frames: dict[str, pd.DataFrame] = {}
    for row in spec.rows:
        if row.experiment is None:
            continue
        runs = find_validations(spec.task, row.experiment, preset, results)
        if not runs:
            notes.append(f"no validated {preset} runs of {row.experiment}")
        for (snapshot, seed), csv in sorted(runs.items()):
            df = read_episodes(csv)
            key = f"{row.experiment}/{snapshot}/{seed}"
            csvs[key], frames[key] = csv, df
            per_seed.setdefault((row.experiment, snapshot), {})[seed] = df["metric"].to_numpy(dtype=float)
            seed_rows.append(
                {
                    "method": row.method,
                    "experiment": row.experiment,
                    "snapshot": snapshot,
                    "seed": seed,
                    "episodes": len(df),
                    "mean_metric": float(df.metric.mean()),
                    "std_metric": float(df.metric.std(ddof=1)) if len(df) > 1 else float("nan"),
                }
            )
    baselines = []
    for row in spec.rows:
        if row.baseline is None:
            continue
        csv = paths.validation_csv(spec.task, row.baseline, results)
        if csv.is_file():
            df = read_episodes(csv)
            csvs[row.baseline], frames[row.baseline] = csv, df
            baselines.append({"method": row.method, "episodes": len(df), "mean_metric": float(df.metric.mean())})
    check_comparable(name, csvs, frames)

    methods = {row.experiment: row.method for row in spec.rows if row.experiment}
    aggregates = []
    for (experiment, snapshot), seeds in sorted(per_seed.items()):
        means = np.array([seeds[s].mean() for s in sorted(seeds)])
        low, high = stats.bootstrap_ci(means)
        aggregates.append(
            {
                "method": methods[experiment],
                "experiment": experiment,
                "snapshot": snapshot,
                "seeds": len(means),
                "iqm": stats.iqm(means),
                "iqm_low": low,
                "iqm_high": high,
                "mean": float(means.mean()),
                "worst_seed": float(means.min()),
                "best_seed": float(means.max()),
                "thesis": THESIS_MEANS.get(experiment, float("nan")),
            }
        )
    tests = []
    by_method = {row.method: row.experiment for row in spec.rows}
    # the table's tests between two trained methods (those against a baseline are in the baseline rows)
    pairs = [(by_method[a], by_method[b]) for a, b in spec.tests if by_method.get(a) and by_method.get(b)]
    for a, b in pairs:
        for snapshot in paths.SNAPSHOTS:
            sa, sb = per_seed.get((a, snapshot)), per_seed.get((b, snapshot))
            if not sa or not sb:
                continue
            ma = np.array([sa[s].mean() for s in sorted(sa)])
            mb = np.array([sb[s].mean() for s in sorted(sb)])
            pooled_t, pooled_p, _ = welch_test(np.concatenate(list(sa.values())), np.concatenate(list(sb.values())))
            seed_t, seed_p = stats.seed_welch(ma, mb)
            low, high = stats.probability_of_improvement_ci(ma, mb)
            thesis = THESIS_TESTS.get((name, a, b), (float("nan"), float("nan"), ""))
            tests.append(
                {
                    "a": methods[a],
                    "b": methods[b],
                    "experiment_a": a,
                    "experiment_b": b,
                    "snapshot": snapshot,
                    "seeds_a": len(ma),
                    "seeds_b": len(mb),
                    "pooled_T": pooled_t,
                    "pooled_p": pooled_p,
                    "seed_T": seed_t,
                    "seed_p": seed_p,
                    "p_improvement": stats.probability_of_improvement(ma, mb),
                    "p_improvement_low": low,
                    "p_improvement_high": high,
                    "thesis_T": thesis[0],
                    "thesis_p": thesis[1],
                }
            )
    result = SeedTable(
        name,
        spec.title,
        preset,
        pd.DataFrame(seed_rows, columns=SEED_COLUMNS),
        pd.DataFrame(aggregates, columns=AGGREGATE_COLUMNS),
        pd.DataFrame(tests, columns=TEST_COLUMNS),
        pd.DataFrame(baselines, columns=["method", "episodes", "mean_metric"]),
        [],
        notes,
    )
    result.verdicts = verdicts(result)
    return result


def verdicts(table: SeedTable) -> list[str]:
    """Whether the thesis's conclusions hold (selected snapshots), and whether the preset's bars are met."""
    lines = []
    best = table.tests[table.tests.snapshot == "best"]
    for _, t in best.iterrows():
        thesis = THESIS_TESTS.get((table.name, t.experiment_a, t.experiment_b))
        if thesis is None:
            continue
        if t.seeds_a < 2 or t.seeds_b < 2:
            lines.append(
                f"Thesis: {thesis[2]} between {t.a} and {t.b} (T = {thesis[0]}, p = {thesis[1]}). "
                f"Not decided here yet: {t.seeds_a} and {t.seeds_b} training seed(s); a test over seeds needs at "
                f"least 2 a side ({PLANNED_SEEDS} planned)."
            )
            continue
        differ = t.seed_p < 0.05
        lines.append(
            f"Thesis: {thesis[2]} between {t.a} and {t.b} (T = {thesis[0]}, p = {thesis[1]}). "
            f"Here, over {t.seeds_a} and {t.seeds_b} training seeds: Welch on per-seed means T = {t.seed_T:.2f}, "
            f"p = {t.seed_p:.2g}; P({t.a} > {t.b}) = {t.p_improvement:.2f} "
            f"[{t.p_improvement_low:.2f}, {t.p_improvement_high:.2f}]. "
            + ("Reproduced: no significant difference." if not differ else "Not reproduced: the seeds differ.")
        )
    heuristic = table.baselines.set_index("method").mean_metric.get("hand-written controller")
    for _, a in table.aggregates[table.aggregates.snapshot == "best"].iterrows():
        bar = BARS.get(a.experiment)
        if bar is not None:
            seed_bar, iqm_bar = bar
            parts = [
                f"every seed >= {seed_bar:.0f}: {'met' if a.worst_seed >= seed_bar else 'not met'} (worst {a.worst_seed:.0f})"
            ]
            if iqm_bar is not None:
                parts.append(f"IQM >= {iqm_bar:.0f}: {'met' if a.iqm >= iqm_bar else 'not met'} ({a.iqm:.0f})")
            seeds = f"{a.seeds} of {PLANNED_SEEDS} planned seeds" if a.seeds < PLANNED_SEEDS else f"{a.seeds} seeds"
            lines.append(f"Bars for {a.method} ({seeds}, selected snapshots): " + "; ".join(parts) + ".")
        if table.name == "table_flood" and heuristic is not None:
            worst = a.worst_seed
            lines.append(
                f"{a.method} vs the hand-written controller ({heuristic:.0f}): "
                + ("every seed beats it." if worst > heuristic else f"not every seed beats it (worst {worst:.0f}).")
            )
    return lines


def _f(x: float, digits: int = 0) -> str:
    return "-" if x is None or (isinstance(x, float) and np.isnan(x)) else f"{x:.{digits}f}"


def to_markdown(table: SeedTable) -> str:
    """Title, aggregates with intervals and the thesis column, per-seed means, tests, verdicts."""
    lines = [f"## {table.title} (over training seeds)", ""]
    lines.append(
        f"Preset **{table.preset}**. Each training seed's model is validated on the 100 validation seeds; its "
        "number is its mean episode metric (higher is better). IQM: interquartile mean over seeds, with a 95 % "
        "percentile-bootstrap interval. `best`: the snapshot selected on the 10 held-out evaluation seeds (a "
        "deviation from the thesis); `last`: the final network, as the thesis validated."
    )
    lines += [
        "",
        "| method | snapshot | seeds | IQM [95 % CI] | mean | worst seed | best seed | thesis |",
        "|---|---|---:|---:|---:|---:|---:|---:|",
    ]
    for _, a in table.aggregates.iterrows():
        lines.append(
            f"| {a.method} | {a.snapshot} | {a.seeds} | {_f(a.iqm)} [{_f(a.iqm_low)}, {_f(a.iqm_high)}] | "
            f"{_f(a['mean'])} | {_f(a.worst_seed)} | {_f(a.best_seed)} | {_f(a.thesis)} |"
        )
    for _, b in table.baselines.iterrows():
        lines.append(f"| {b.method} | - | - | {_f(b.mean_metric)} ({b.episodes} episodes) | | | | |")
    if len(table.seeds):
        lines += [
            "",
            "Per-seed means:",
            "",
            "| method | snapshot | " + " | ".join(f"seed {s}" for s in sorted(table.seeds.seed.unique())) + " |",
        ]
        lines.append("|---|---|" + "---:|" * table.seeds.seed.nunique())
        for (method, snapshot), group in table.seeds.groupby(["method", "snapshot"], sort=False):
            by_seed = dict(zip(group.seed, group.mean_metric))
            lines.append(
                f"| {method} | {snapshot} | "
                + " | ".join(_f(by_seed.get(s, float("nan"))) for s in sorted(table.seeds.seed.unique()))
                + " |"
            )
    if len(table.tests):
        lines += [
            "",
            "| A | B | snapshot | pooled Welch T (p) | per-seed Welch T (p) | P(A > B) [95 % CI] | thesis T (p) |",
            "|---|---|---|---:|---:|---:|---:|",
        ]
        for _, t in table.tests.iterrows():
            lines.append(
                f"| {t.a} | {t.b} | {t.snapshot} | {t.pooled_T:.2f} ({t.pooled_p:.2g}) | {t.seed_T:.2f} ({t.seed_p:.2g}) | "
                f"{t.p_improvement:.2f} [{t.p_improvement_low:.2f}, {t.p_improvement_high:.2f}] | "
                + ("-" if np.isnan(t.thesis_T) else f"{t.thesis_T} ({t.thesis_p})")
                + " |"
            )
    if table.verdicts:
        lines += ["", *[f"- {v}" for v in table.verdicts]]
    if table.notes:
        lines += ["", *[f"- {n}" for n in table.notes]]
    return "\n".join(lines) + "\n"


def write_seed_table(table: SeedTable, out: str | Path) -> list[Path]:
    """``<name>.csv`` (aggregates), ``<name>_seeds.csv``, ``<name>_tests.csv`` and ``<name>.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = [
        out / f"{table.name}.csv",
        out / f"{table.name}_seeds.csv",
        out / f"{table.name}_tests.csv",
        out / f"{table.name}.md",
    ]
    table.aggregates.to_csv(written[0], index=False, float_format="%.6g")
    table.seeds.to_csv(written[1], index=False, float_format="%.6g")
    table.tests.to_csv(written[2], index=False, float_format="%.6g")
    written[3].write_text(to_markdown(table))
    return written


def make_seed_tables(
    results: str | Path = paths.RESULTS,
    preset: str = "cpu",
    out: str | Path | None = None,
    names: Sequence[str] | None = None,
) -> list[SeedTable]:
    """Every seed-level table (or ``names``) of ``preset``, written into ``out`` (default ``results/tables/PRESET/``)."""
    out = Path(out) if out is not None else paths.tables_dir(results) / preset
    made = []
    for name in names or TABLES:
        table = build_seed_table(name, preset, results)
        write_seed_table(table, out)
        made.append(table)
    return made


__all__ = [
    "BARS",
    "IncomparableError",
    "SeedTable",
    "THESIS_MEANS",
    "THESIS_TESTS",
    "build_seed_table",
    "make_seed_tables",
    "to_markdown",
    "verdicts",
    "write_seed_table",
]
