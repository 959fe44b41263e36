"""The thesis's comparison tables, computed from the per-episode validation CSVs only.

Nothing here trains or flies anything: a table is a pure function of the
``episodes.csv`` files written by :mod:`experiments.validate`, so it can be
regenerated at any time (and checked by hand). Each table lists, per policy,
the mean and standard deviation (``ddof=1``) of the episode metric over the
validation episodes (higher, i.e. less negative, is better), the mean reward
terms r1..r4 per episode, and Welch's unequal-variance t-test
(:func:`scipy.stats.ttest_ind` with ``equal_var=False``) for the pairs the
thesis compares. The random policy and the hand-written controller are rows
of every table, so that "learned" has a scale.

=====================  ===========  ==============================================
table                  task         compares
=====================  ===========  ==============================================
``table_7_1``          wildfire     DQN with independent vs team reward (Table 7.1)
``table_drqn_vs_dqn``  wildfire     DRQN vs DQN (independent reward)
``table_flood``        flood        DQN vs the baselines
=====================  ===========  ==============================================

Examples
--------
>>> a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 6.0])
>>> t, p, dof = welch_test(a, b)
>>> round(t, 4), round(p, 4), round(dof, 3)
(-1.1339, 0.3338, 3.235)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from experiments import paths
from experiments.runs import TrainedRun
from experiments.validate import read_episodes

SUMMARY_COLUMNS = [
    "method",
    "policy",
    "preset",
    "episodes",
    "mean_metric",
    "std_metric",
    "sem_metric",
    "mean_r1",
    "mean_r2",
    "mean_r3",
    "mean_r4",
]
TEST_COLUMNS = ["a", "b", "mean_a", "mean_b", "difference", "T", "p", "dof", "n_a", "n_b"]


@dataclass(frozen=True)
class Row:
    """A row of a table: a label and the validation folder name (see :mod:`experiments.paths`)."""

    method: str
    experiment: str | None  # None for a baseline
    baseline: str | None = None

    def policy(self, preset: str) -> str:
        if self.experiment is None:
            assert self.baseline is not None
            return self.baseline
        return TrainedRun(self.experiment, preset, 0, "last").name


@dataclass(frozen=True)
class TableSpec:
    """A table: its file name, title, task, rows and the Welch tests between rows (by method)."""

    name: str
    title: str
    task: str
    rows: tuple[Row, ...]
    tests: tuple[tuple[str, str], ...]


def _baselines() -> tuple[Row, ...]:
    return (Row("random policy", None, "random"), Row("hand-written controller", None, "heuristic"))


DQN_INDEPENDENT = "DQN, independent reward"
DQN_TEAM = "DQN, team reward"
DRQN = "DRQN (traces of 8), independent reward"
FLOOD_DQN = "DQN, independent reward"

TABLES: dict[str, TableSpec] = {
    "table_7_1": TableSpec(
        "table_7_1",
        "Table 7.1: wildfire, 2 drones, DQN with independent vs team reward",
        "wildfire",
        (Row(DQN_INDEPENDENT, "wildfire_dqn_independent"), Row(DQN_TEAM, "wildfire_dqn_team"), *_baselines()),
        (
            (DQN_INDEPENDENT, DQN_TEAM),
            (DQN_INDEPENDENT, "hand-written controller"),
            (DQN_TEAM, "hand-written controller"),
        ),
    ),
    "table_drqn_vs_dqn": TableSpec(
        "table_drqn_vs_dqn",
        "DRQN vs DQN: wildfire, 2 drones, independent reward",
        "wildfire",
        (Row(DRQN, "wildfire_drqn"), Row(DQN_INDEPENDENT, "wildfire_dqn_independent"), *_baselines()),
        ((DRQN, DQN_INDEPENDENT), (DRQN, "hand-written controller")),
    ),
    "table_flood": TableSpec(
        "table_flood",
        "Flood: 2 drones, DQN with independent reward vs the baselines",
        "flood",
        (Row(FLOOD_DQN, "flood_dqn"), *_baselines()),
        ((FLOOD_DQN, "random policy"), (FLOOD_DQN, "hand-written controller")),
    ),
}


def welch_test(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Welch's t-test of mean(a) = mean(b): ``(T, two-sided p, Welch-Satterthwaite degrees of freedom)``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    res = stats.ttest_ind(a, b, equal_var=False)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if va + vb > 0 else float("nan")
    return float(res.statistic), float(res.pvalue), float(dof)


def summarize(method: str, policy: str, preset: str, episodes: pd.DataFrame) -> dict[str, object]:
    """One summary row of a policy's validation episodes."""
    m = episodes["metric"].to_numpy(dtype=float)
    n = len(m)
    std = float(m.std(ddof=1)) if n > 1 else float("nan")
    return {
        "method": method,
        "policy": policy,
        "preset": preset,
        "episodes": n,
        "mean_metric": float(m.mean()),
        "std_metric": std,
        "sem_metric": std / np.sqrt(n) if n > 1 else float("nan"),
        **{f"mean_r{k}": float(episodes[f"r{k}"].mean()) for k in range(1, 5)},
    }


@dataclass
class TableResult:
    """A computed table: the summary rows, the Welch tests, and what was missing."""

    spec: TableSpec
    preset: str
    summary: pd.DataFrame
    tests: pd.DataFrame
    notes: list[str] = field(default_factory=list)


def build_table(spec: TableSpec, episodes: dict[str, pd.DataFrame], preset: str) -> TableResult:
    """Compute ``spec`` from per-policy episode tables (keys: validation folder names).

    Policies whose episodes are missing are left out with a note; so are the
    tests that need them. Tests pair episodes by nothing: Welch's test treats
    the two samples as independent (the seeds are the same, but the thesis
    test is the unpaired one).
    """
    rows, notes, by_method = [], [], {}
    for row in spec.rows:
        policy = row.policy(preset)
        df = episodes.get(policy)
        if df is None:
            notes.append(f"no validation episodes for {row.method} ({policy})")
            continue
        by_method[row.method] = df
        rows.append(summarize(row.method, policy, preset if row.experiment else "-", df))
    tests = []
    for a, b in spec.tests:
        if a not in by_method or b not in by_method:
            notes.append(f"Welch test {a} vs {b} left out: missing episodes")
            continue
        xa, xb = by_method[a]["metric"], by_method[b]["metric"]
        if len(xa) < 2 or len(xb) < 2:
            notes.append(f"Welch test {a} vs {b} left out: fewer than 2 episodes")
            continue
        t, p, dof = welch_test(xa, xb)
        tests.append(
            {
                "a": a,
                "b": b,
                "mean_a": float(xa.mean()),
                "mean_b": float(xb.mean()),
                "difference": float(xa.mean() - xb.mean()),
                "T": t,
                "p": p,
                "dof": dof,
                "n_a": len(xa),
                "n_b": len(xb),
            }
        )
    return TableResult(
        spec, preset, pd.DataFrame(rows, columns=SUMMARY_COLUMNS), pd.DataFrame(tests, columns=TEST_COLUMNS), notes
    )


class IncomparableError(ValueError):
    """Validation episodes that cannot be compared: other seeds, episode lengths, swarm sizes or environments."""


def check_comparable(spec_name: str, csvs: dict[str, Path], episodes: dict[str, pd.DataFrame]) -> None:
    """Raise :class:`IncomparableError`, naming both files, unless every policy flew the same episodes.

    Same means: the same seeds in the same order, the same episode length
    (the ``steps`` column), and, from each folder's ``config.json``, the same
    swarm size and environment parameters.
    """
    import json

    def conditions(policy: str) -> dict[str, object]:
        df, config = episodes[policy], csvs[policy].parent / "config.json"
        record = json.loads(config.read_text()) if config.is_file() else {}
        return {
            "seeds": [int(x) for x in df["seed"]],
            "episode lengths": sorted({int(x) for x in df["steps"]}),
            "swarm sizes": record.get("n_drones"),
            "environment parameters": record.get("env_params"),
        }

    policies = list(episodes)
    if not policies:
        return
    first = conditions(policies[0])
    for other in policies[1:]:
        theirs = conditions(other)
        for what, value in first.items():
            if theirs[what] != value:
                shown = (
                    f"{len(value)} vs {len(theirs[what])} seeds"  # type: ignore[arg-type]
                    if what == "seeds" and len(value) != len(theirs[what])  # type: ignore[arg-type]
                    else f"{value} vs {theirs[what]}"
                )
                raise IncomparableError(
                    f"{spec_name}: cannot compare {paths.for_record(csvs[policies[0]])} with "
                    f"{paths.for_record(csvs[other])}: their {what} differ ({shown}); validate both under the "
                    "same conditions"
                )


def load_episodes(spec: TableSpec, preset: str, results: str | Path = paths.RESULTS) -> dict[str, pd.DataFrame]:
    """The episode CSVs that ``spec`` needs, from ``results/validation/<task>/`` (missing ones absent).

    Raises :class:`IncomparableError` if they were not flown under the same conditions.
    """
    out, csvs = {}, {}
    for row in spec.rows:
        policy = row.policy(preset)
        csv = paths.validation_csv(spec.task, policy, results)
        if csv.is_file():
            out[policy], csvs[policy] = read_episodes(csv), csv
    check_comparable(spec.name, csvs, out)
    return out


def _fmt(x: object, digits: int = 1) -> str:
    if isinstance(x, (float, np.floating)):
        if np.isnan(x):
            return "-"
        return f"{x:.{digits}f}"
    return str(x)


def _fmt_p(p: float) -> str:
    if np.isnan(p):
        return "-"
    return f"{p:.3g}" if p >= 1e-4 else f"{p:.2e}"


def to_markdown(result: TableResult) -> str:
    """The table as Markdown: title, preset, summary, Welch tests, notes."""
    s, t = result.summary, result.tests
    lines = [f"## {result.spec.title}", ""]
    lines.append(
        f"Preset of the trained models: **{result.preset}** (see `experiments/config.py`). "
        "Episode metric: sum over the episode's steps and drones of the individual rewards r1+r2+r3+r4 "
        "(higher is better), on the validation seeds; std with ddof=1."
    )
    lines += [
        "",
        "| method | preset | episodes | mean metric | std | mean r1 | mean r2 | mean r3 | mean r4 |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for _, r in s.iterrows():
        lines.append(
            f"| {r.method} | {r.preset} | {r.episodes} | {_fmt(r.mean_metric)} | {_fmt(r.std_metric)} | "
            + " | ".join(_fmt(r[f"mean_r{k}"]) for k in range(1, 5))
            + " |"
        )
    if len(t):
        lines += [
            "",
            "Welch's t-test (unequal variances, two-sided):",
            "",
            "| A | B | mean A - mean B | T | p | dof |",
            "|---|---|---:|---:|---:|---:|",
        ]
        for _, r in t.iterrows():
            lines.append(
                f"| {r.a} | {r.b} | {_fmt(r.difference)} | {_fmt(r['T'], 3)} | {_fmt_p(r.p)} | {_fmt(r.dof)} |"
            )
    if result.notes:
        lines += ["", *[f"- {n}" for n in result.notes]]
    return "\n".join(lines) + "\n"


def write_table(result: TableResult, out: str | Path) -> list[Path]:
    """``<name>.csv`` (summary), ``<name>_welch.csv`` (tests) and ``<name>.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    name = result.spec.name
    written = [out / f"{name}.csv", out / f"{name}_welch.csv", out / f"{name}.md"]
    result.summary.to_csv(written[0], index=False, float_format="%.6g")
    result.tests.to_csv(written[1], index=False, float_format="%.6g")
    written[2].write_text(to_markdown(result))
    return written


def welch_summary(result: TableResult) -> str:
    """One line per Welch test, for the console."""
    lines = []
    for _, r in result.tests.iterrows():
        lines.append(
            f"{result.spec.name}: {r.a} ({r.mean_a:.1f}) vs {r.b} ({r.mean_b:.1f}): T = {r['T']:.3f}, p = {_fmt_p(r.p)}"
        )
    return "\n".join(lines)


def make_tables(
    results: str | Path = paths.RESULTS,
    preset: str = "quick",
    out: str | Path | None = None,
    names: Sequence[str] | None = None,
) -> list[TableResult]:
    """Compute and write every table (or ``names``) from ``results``; returns them.

    Raises :class:`~experiments.paths.MissingResultsError` when ``results`` has
    no ``validation/`` folder (a table of nothing would look like a result).
    """
    paths.require(Path(paths.require(results, "results folder")) / "validation", "validation folder")
    out = paths.tables_dir(results) if out is None else Path(out)
    made = []
    for name in names or TABLES:
        spec = TABLES[name]
        result = build_table(spec, load_episodes(spec, preset, results), preset)
        write_table(result, out)
        made.append(result)
    return made


__all__ = [
    "IncomparableError",
    "Row",
    "TABLES",
    "TableResult",
    "TableSpec",
    "build_table",
    "check_comparable",
    "load_episodes",
    "make_tables",
    "summarize",
    "to_markdown",
    "welch_summary",
    "welch_test",
    "write_table",
]
