"""The analysis engine's core: per-seed values -> aggregates -> tests -> one verdict rule.

Every table of the package (the thesis's tables over training seeds, the
quick preset's single runs, the studies beyond the thesis) goes through these
functions, and only these:

* :func:`aggregate`: the IQM over training seeds with its 95 % percentile
  bootstrap interval, the mean, the worst and the best seed (one seed is the
  n = 1 case: its value, an interval of width 0);
* :func:`compare`: the thesis's pooled Welch test on the episodes, Welch's
  test on the per-seed values (the training seed as the unit), the
  probability of improvement over seeds with its interval, and the verdict;
* :func:`verdict`: the one rule that words a comparison;
* :func:`check_comparable`: the guard that every compared validation flew
  the same episodes;
* the number formats of every table (:func:`fmt`, :func:`fmt_p`, :func:`fmt_ci`).

The statistics themselves are those of :mod:`experiments.stats` and
:func:`scipy.stats.ttest_ind` (``equal_var=False``).

Verdict rule
------------
A comparison A vs B is ``"not yet measured"`` while a side has fewer than
:data:`MIN_SEEDS` training seeds; A is ``"better"`` when the 95 % interval of
P(A > B) lies entirely above 0.5 **and** Welch's test on the per-seed values
gives p < :data:`ALPHA`, ``"worse"`` when the interval lies entirely below 0.5
and p < :data:`ALPHA`, and otherwise ``"no difference shown"``. Both are asked
for because with 2 or 3 seeds a side the percentile bootstrap of P(A > B)
collapses to [1, 1] as soon as every seed of A beats every seed of B, which
chance alone gives 1 time in 6 with 2 seeds a side and 1 in 20 with 3.

Examples
--------
>>> verdict(3, 3, 0.8, 1.0, 0.01), verdict(3, 3, 0.4, 1.0, 0.01), verdict(1, 3, 1.0, 1.0, 0.01)
('better', 'no difference shown', 'not yet measured')
>>> a, b = np.array([1.0, 2.0, 3.0, 4.0]), np.array([2.0, 4.0, 6.0])
>>> t, p, dof = welch_test(a, b)
>>> round(t, 4), round(p, 4), round(dof, 3)
(-1.1339, 0.3338, 3.235)
>>> aggregate([-1800.0])["iqm"], fmt(-1799.6), fmt_p(0.000012)
(-1800.0, '-1800', '1.2e-05')
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as scipy_stats

from experiments import paths, stats, storage

#: Training seeds a side below which a comparison is "not yet measured".
MIN_SEEDS = 2
#: Level of the per-seed Welch test in the verdict rule.
ALPHA = 0.05
#: What names one comparison in a table's tests: the two methods, their experiments, the snapshot, the seeds a side.
PAIR_KEYS = ("a", "b", "experiment_a", "experiment_b", "snapshot", "seeds_a", "seeds_b")
#: The columns of :func:`compare` after the seeds a side, in the order the tables show them.
TEST_KEYS = (
    "pooled_T",
    "pooled_p",
    "seed_T",
    "seed_p",
    "p_improvement",
    "p_improvement_low",
    "p_improvement_high",
    "verdict",
)
#: The columns of :func:`aggregate`, in the order the tables show them.
AGGREGATE_KEYS = ("iqm", "iqm_low", "iqm_high", "mean", "worst_seed", "best_seed")

RULE = (
    f"Wording rule: a comparison A vs B is *not yet measured* while a side has fewer than {MIN_SEEDS} training "
    'seeds; A is better ("helps", "higher", "more") when the 95 % interval of P(A > B) lies entirely above '
    f'0.5 and Welch\'s test on the per-seed means gives p < {ALPHA:g}, worse ("hurts", "lower", "less") when '
    f"the interval lies entirely below 0.5 and p < {ALPHA:g}, and otherwise *no difference shown*."
)


def welch_test(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float]:
    """Welch's t-test of mean(a) = mean(b): ``(T, two-sided p, Welch-Satterthwaite degrees of freedom)``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    res = scipy_stats.ttest_ind(a, b, equal_var=False)
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    dof = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1)) if va + vb > 0 else float("nan")
    return float(res.statistic), float(res.pvalue), float(dof)


def aggregate(values: Sequence[float], prefix: str = "") -> dict[str, float]:
    """IQM with its bootstrap interval, mean, worst and best over the finite per-seed values (NaNs for none).

    >>> aggregate([-1800.0])["iqm_low"], aggregate([])["mean"]
    (-1800.0, nan)
    """
    x = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if x.size == 0:
        return {f"{prefix}{k}": math.nan for k in AGGREGATE_KEYS}
    # one seed: its value, with an interval of width 0
    low, high = stats.bootstrap_ci(x) if x.size > 1 else (float(x[0]), float(x[0]))
    return {
        f"{prefix}iqm": stats.iqm(x),
        f"{prefix}iqm_low": low,
        f"{prefix}iqm_high": high,
        f"{prefix}mean": float(x.mean()),
        f"{prefix}worst_seed": float(x.min()),
        f"{prefix}best_seed": float(x.max()),
    }


def verdict(seeds_a: int, seeds_b: int, p_low: float, p_high: float, seed_p: float) -> str:
    """``"better"``, ``"worse"``, ``"no difference shown"`` or ``"not yet measured"`` (the module's rule)."""
    if seeds_a < MIN_SEEDS or seeds_b < MIN_SEEDS:
        return "not yet measured"
    significant = bool(np.isfinite(seed_p) and seed_p < ALPHA)
    if significant and p_low > 0.5:
        return "better"
    if significant and p_high < 0.5:
        return "worse"
    return "no difference shown"


def compare(
    seeds_a: Sequence[float],
    seeds_b: Sequence[float],
    episodes_a: Sequence[float] = (),
    episodes_b: Sequence[float] = (),
) -> dict[str, Any]:
    """A vs B from their per-seed values (and the pooled episodes, for the thesis's test).

    Returns the seeds a side, the pooled Welch test on the episodes (NaN with
    fewer than 2 a side), Welch's test on the per-seed values, P(A > B) over
    seeds with its 95 % interval, and the :func:`verdict`.
    """
    va, vb = np.asarray(seeds_a, dtype=float), np.asarray(seeds_b, dtype=float)
    pa, pb = np.asarray(episodes_a, dtype=float), np.asarray(episodes_b, dtype=float)
    pooled_t = pooled_p = math.nan
    if pa.size >= 2 and pb.size >= 2:
        pooled_t, pooled_p, _ = welch_test(pa, pb)
    seed_t, seed_p = stats.seed_welch(va, vb)
    poi = stats.probability_of_improvement(va, vb) if va.size and vb.size else math.nan
    low, high = stats.probability_of_improvement_ci(va, vb)
    return {
        "seeds_a": int(va.size),
        "seeds_b": int(vb.size),
        "pooled_T": pooled_t,
        "pooled_p": pooled_p,
        "seed_T": seed_t,
        "seed_p": seed_p,
        "p_improvement": poi,
        "p_improvement_low": low,
        "p_improvement_high": high,
        "verdict": verdict(int(va.size), int(vb.size), low, high, seed_p),
    }


class IncomparableError(ValueError):
    """Validation episodes that cannot be compared: other seeds, episode lengths, swarm sizes or environments."""


def check_comparable(name: str, csvs: dict[Any, Path], episodes: dict[Any, pd.DataFrame]) -> None:
    """Raise :class:`IncomparableError`, naming both files, unless every validation flew the same episodes.

    Same means: the same seeds in the same order, the same episode length
    (the ``steps`` column), and, from each folder's ``config.json``, the same
    swarm size and environment parameters.
    """

    def conditions(key: Any) -> dict[str, object]:
        df, record = episodes[key], storage.read_record(csvs[key].parent)
        return {
            "seeds": [int(x) for x in df["seed"]],
            "episode lengths": sorted({int(x) for x in df["steps"]}),
            "swarm sizes": record.get("n_drones"),
            "environment parameters": record.get("env_params"),
        }

    keys = list(episodes)
    if not keys:
        return
    first = conditions(keys[0])
    for other in keys[1:]:
        theirs = conditions(other)
        for what, value in first.items():
            if theirs[what] != value:
                shown = (
                    f"{len(value)} vs {len(theirs[what])} seeds"  # type: ignore[arg-type]
                    if what == "seeds" and len(value) != len(theirs[what])  # type: ignore[arg-type]
                    else f"{value} vs {theirs[what]}"
                )
                raise IncomparableError(
                    f"{name}: cannot compare {paths.for_record(csvs[keys[0]])} with "
                    f"{paths.for_record(csvs[other])}: their {what} differ ({shown}); validate both under the "
                    "same conditions"
                )


# -- number formats of every table ----------------------------------------------------------
def fmt(x: Any, digits: int = 0) -> str:
    """A number with ``digits`` decimals, ``-`` for None, NaN or infinity."""
    if x is None or (isinstance(x, (float, np.floating)) and not np.isfinite(x)):
        return "-"
    return f"{x:.{digits}f}"


def fmt_p(p: float) -> str:
    """A p-value with two significant digits, ``-`` for NaN."""
    return "-" if p is None or not np.isfinite(p) else f"{p:.2g}"


def fmt_ci(row: Any, prefix: str = "", digits: int = 0) -> str:
    """``IQM [low, high]`` of an :func:`aggregate` row (``prefix`` as given to it)."""
    return (
        f"{fmt(row[prefix + 'iqm'], digits)} [{fmt(row[prefix + 'iqm_low'], digits)}, "
        f"{fmt(row[prefix + 'iqm_high'], digits)}]"
    )


def fmt_test(t: float, p: float) -> str:
    """``T (p)`` of a Welch test, ``-`` when it was not computed."""
    return "-" if t is None or not np.isfinite(t) else f"{t:.2f} ({fmt_p(p)})"


__all__ = [
    "ALPHA",
    "MIN_SEEDS",
    "PAIR_KEYS",
    "RULE",
    "TEST_KEYS",
    "IncomparableError",
    "aggregate",
    "check_comparable",
    "compare",
    "fmt",
    "fmt_ci",
    "fmt_p",
    "fmt_test",
    "verdict",
    "welch_test",
]
