"""The studies beyond the thesis as data: their conditions, methods (arms), comparisons and baselines.

``observability``
    Does memory help when the drones see less (thesis 8.2.1)? DRQN with
    traces of 8 and of 32 steps vs DQN, at camera ranges of 500, 200 and 100 m.
``swarm_size``
    How do the score per drone, the coverage and the proximity term r4 change
    with the swarm's size? Independent-reward DQN with 1, 3 and 5 drones vs the
    thesis's 2.
``qmix``
    Does centralized training help? QMIX vs DQN with team and with
    independent reward, at the thesis's conditions (2 drones, 500 m).
``benchmarl``
    How do the field's algorithms do on the task (thesis 8.2.2)? BenchMARL's
    MAPPO, IPPO, QMIX and VDN (:mod:`experiments.benchmarl_runs`) vs this
    package's DQN (independent reward), and BenchMARL's QMIX vs this
    package's, at the thesis's conditions; this package's DRQN is listed too.

An :class:`Arm` is a method at a condition (an experiment of
:mod:`experiments.config`, whose config holds the condition: camera range,
N); a :class:`Comparison` is two arms and the quantity compared. The
baselines are validated at every condition (:func:`validate_baselines`) into
the folders :class:`experiments.runs.BaselineRun` names. Their tables and
findings are :mod:`experiments.beyond`'s, their figures
:mod:`experiments.study_figures`'.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from experiments import paths
from experiments.config import BEYOND_CAMERA_RANGES_M, BEYOND_SWARM_SIZES, COVERAGE_RANGE_M, VALIDATION_SEEDS
from experiments.evidence import MIN_SEEDS, PAIR_KEYS, TEST_KEYS
from experiments.evidence import fmt_p as _p
from experiments.runs import THESIS_CAMERA_RANGE_M, THESIS_N_DRONES, BaselineRun
from experiments.validate import read_episodes

TASK = "wildfire"
STUDIES = ("observability", "swarm_size", "qmix", "benchmarl")

FIGURE_NAMES = {study: f"beyond_{study}.png" for study in STUDIES}
TABLE_ENDINGS = (".csv", "_seeds.csv", "_tests.csv", ".md")


def _and(items: list[str]) -> str:
    return ", ".join(items[:-1]) + " and " + items[-1] if len(items) > 1 else "".join(items)


TITLES = {
    "observability": "Memory when the drones see less (thesis 8.2.1): DQN vs DRQN at camera ranges of "
    + _and([f"{r}" for r in BEYOND_CAMERA_RANGES_M])
    + " m",
    "swarm_size": "Swarm size: independent-reward DQN with " + _and([f"{n}" for n in BEYOND_SWARM_SIZES]) + " drones",
    "qmix": "Centralized training: QMIX vs DQN with team and with independent reward (2 drones, 500 m)",
    "benchmarl": "The field's algorithms: BenchMARL's MAPPO, IPPO, QMIX and VDN vs ours (2 drones, 500 m)",
}

DQN = "DQN"
DRQN_8 = "DRQN (L = 8)"
DRQN_32 = "DRQN (L = 32)"
QMIX = "QMIX"
DQN_TEAM = "DQN (team reward)"
DQN_INDEPENDENT = "DQN (independent reward)"
#: BenchMARL's algorithms: method label -> algorithm (:data:`experiments.runs.BENCHMARL_ALGORITHMS`).
BENCHMARL_METHODS = {
    "BenchMARL MAPPO": "mappo",
    "BenchMARL IPPO": "ippo",
    "BenchMARL QMIX": "qmix",
    "BenchMARL VDN": "vdn",
}

#: The condition column of each study's tables (qmix has one condition, the thesis's).
CONDITION_COLUMN = {"observability": "camera_range_m", "swarm_size": "n_drones", "qmix": None, "benchmarl": None}

QUANTITIES = {
    "metric": "mean episode metric",
    "metric_per_drone": "mean episode metric per drone",
    "coverage": f"mean coverage within {COVERAGE_RANGE_M:g} m",
}

_COLOURS = {
    DQN: "#1f77b4",
    DRQN_8: "#2ca02c",
    DRQN_32: "#9467bd",
    QMIX: "#ff7f0e",
    DQN_TEAM: "#d62728",
    DQN_INDEPENDENT: "#1f77b4",
    "BenchMARL MAPPO": "#8c564b",
    "BenchMARL IPPO": "#e377c2",
    "BenchMARL QMIX": "#bcbd22",
    "BenchMARL VDN": "#17becf",
}


def _check_study(study: str) -> str:
    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}; choose one of {', '.join(STUDIES)}")
    return study


# -- the studies: conditions, methods, comparisons ----------------------------------------
@dataclass(frozen=True)
class Arm:
    """One method of a study at one of its conditions, and the experiment whose runs it reads."""

    study: str
    condition: int | None  # camera range (m), swarm size, or None (qmix: the thesis's conditions)
    method: str
    experiment: str

    @property
    def n_drones(self) -> int:
        return self.condition if self.study == "swarm_size" else THESIS_N_DRONES  # type: ignore[return-value]

    @property
    def camera_range_m(self) -> int:
        return self.condition if self.study == "observability" else THESIS_CAMERA_RANGE_M  # type: ignore[return-value]


@dataclass(frozen=True)
class Comparison:
    """A question of a study: is ``a`` better than ``b`` on ``quantity`` (a key of :data:`QUANTITIES`)?"""

    quantity: str
    a: Arm
    b: Arm


def conditions(study: str) -> tuple[int | None, ...]:
    """The camera ranges (m), the swarm sizes, or ``(None,)`` for qmix and benchmarl."""
    _check_study(study)
    if study == "observability":
        return BEYOND_CAMERA_RANGES_M
    if study == "swarm_size":
        return BEYOND_SWARM_SIZES
    return (None,)


def condition_settings(study: str, condition: int | None) -> tuple[int, int]:
    """``(n_drones, camera_range_m)`` of a study's condition."""
    arm = Arm(_check_study(study), condition, "", "")
    return arm.n_drones, arm.camera_range_m


def arms(study: str) -> tuple[Arm, ...]:
    """Every method of ``study`` at every condition, in the order the tables list them."""
    _check_study(study)
    out: list[Arm] = []
    if study == "observability":
        for r in BEYOND_CAMERA_RANGES_M:
            thesis = r == THESIS_CAMERA_RANGE_M
            out.append(Arm(study, r, DQN, "wildfire_dqn_independent" if thesis else f"wildfire_dqn_cam{r}"))
            out.append(Arm(study, r, DRQN_8, "wildfire_drqn" if thesis else f"wildfire_drqn_cam{r}"))
            if not thesis:  # the thesis trained no DRQN with traces of 32
                out.append(Arm(study, r, DRQN_32, f"wildfire_drqn32_cam{r}"))
    elif study == "swarm_size":
        for n in BEYOND_SWARM_SIZES:
            experiment = "wildfire_dqn_independent" if n == THESIS_N_DRONES else f"wildfire_dqn_n{n}"
            out.append(Arm(study, n, DQN_INDEPENDENT, experiment))
    elif study == "benchmarl":
        out += [Arm(study, None, method, f"benchmarl_{algorithm}") for method, algorithm in BENCHMARL_METHODS.items()]
        out += [
            Arm(study, None, DQN_INDEPENDENT, "wildfire_dqn_independent"),
            Arm(study, None, DRQN_8, "wildfire_drqn"),
            Arm(study, None, QMIX, "wildfire_qmix"),
        ]
    else:
        out += [
            Arm(study, None, QMIX, "wildfire_qmix"),
            Arm(study, None, DQN_TEAM, "wildfire_dqn_team"),
            Arm(study, None, DQN_INDEPENDENT, "wildfire_dqn_independent"),
        ]
    return tuple(out)


def comparisons(study: str) -> tuple[Comparison, ...]:
    """The questions of ``study`` (module docstring), in the order the findings list them."""
    by = {(a.condition, a.method): a for a in arms(study)}
    out: list[Comparison] = []
    if study == "observability":
        for r in BEYOND_CAMERA_RANGES_M:
            for method in (DRQN_8, DRQN_32):
                if (r, method) in by:
                    out.append(Comparison("metric", by[r, method], by[r, DQN]))
    elif study == "swarm_size":
        reference = by[THESIS_N_DRONES, DQN_INDEPENDENT]
        for n in BEYOND_SWARM_SIZES:
            if n != THESIS_N_DRONES:
                for quantity in ("metric_per_drone", "coverage"):
                    out.append(Comparison(quantity, by[n, DQN_INDEPENDENT], reference))
    elif study == "benchmarl":
        for method in BENCHMARL_METHODS:
            out.append(Comparison("metric", by[None, method], by[None, DQN_INDEPENDENT]))
        out.append(Comparison("metric", by[None, "BenchMARL QMIX"], by[None, QMIX]))
    else:
        for other in (DQN_TEAM, DQN_INDEPENDENT):
            out.append(Comparison("metric", by[None, QMIX], by[None, other]))
    return tuple(out)


def _condition_text(study: str, condition: int | None) -> str:
    if study == "observability":
        return f"{condition} m"
    if study == "swarm_size":
        return f"N = {condition}"
    return ""


# -- baselines ---------------------------------------------------------------------------
def validate_baselines(
    study: str,
    results: str | Path = paths.RESULTS,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    progress: bool = True,
    env_params: dict[str, Any] | None = None,
) -> list[Path]:
    """Validate the random policy and the hand-written controller at every condition of ``study`` not done yet.

    A folder that already holds an ``episodes.csv`` of exactly ``seeds`` is
    left as it is. Camera conditions fly ``{"camera_max_range_m": r}`` with a
    controller built for that camera; swarm-size conditions fly N drones and
    record the coverage within :data:`~experiments.config.COVERAGE_RANGE_M`.

    Parameters
    ----------
    study : {"observability", "swarm_size", "qmix"}
    results : path
        Results folder; the validations go to ``validation/wildfire/<baseline_folder>/``.
    seeds : sequence of int
        Episode seeds. Others than :data:`~experiments.config.VALIDATION_SEEDS`
        go under ``scratch/`` (:func:`experiments.paths.validation_dir`), as
        ``python -m experiments validate`` puts them.
    progress : bool
        Progress bars.
    env_params : dict, optional
        More environment parameters (tests shorten ``episode_steps``); the
        validations then go under ``scratch/`` too.

    Returns
    -------
    list of Path
        The ``episodes.csv`` files written (none when everything was there).
    """
    from experiments.options import seeds_text
    from experiments.validate import validate_baseline

    _check_study(study)
    seeds = [int(s) for s in seeds]
    extra_params = dict(env_params or {})
    changes: dict[str, Any] = {}
    if tuple(seeds) != VALIDATION_SEEDS:
        changes["seeds"] = seeds_text(seeds)
    changes.update(extra_params)
    coverage = study == "swarm_size"
    written = []
    for condition in conditions(study):
        n_drones, camera = condition_settings(study, condition)
        for baseline in paths.BASELINES:
            folder = BaselineRun(baseline, n_drones, camera).validation_dir(TASK, Path(results), changes)
            csv = folder / paths.EPISODES_CSV
            if csv.is_file():
                have = [int(s) for s in read_episodes(csv)["seed"]]
                if have == seeds:
                    continue
                raise ValueError(
                    f"{paths.for_record(csv)} holds the episodes of other seeds ({len(have)} seeds; {len(seeds)} "
                    "asked for); move it away to validate again"
                )
            validate_baseline(
                BaselineRun(baseline, n_drones, camera),
                TASK,
                results,
                seeds,
                extra_params,
                folder=folder,
                progress=progress,
                coverage=coverage,
                extra={"beyond_study": study},
            )
            written.append(csv)
    return written


# -- the columns of a study's tables ------------------------------------------------------
def seed_columns(study: str) -> list[str]:
    cond = CONDITION_COLUMN[_check_study(study)]
    columns = [*([cond] if cond else []), "method", "experiment", "snapshot", "seed", "episodes"]
    columns += ["mean_metric", "std_metric"]
    if study == "swarm_size":
        columns += ["metric_per_drone", "mean_coverage", "r4_per_drone"]
    return columns


def aggregate_columns(study: str) -> list[str]:
    cond = CONDITION_COLUMN[_check_study(study)]
    columns = [*([cond] if cond else []), "method", "experiment", "snapshot", "seeds"]
    columns += ["iqm", "iqm_low", "iqm_high", "mean", "worst_seed", "best_seed", "heuristic", "random"]
    if study == "swarm_size":
        columns += ["per_drone_iqm", "per_drone_iqm_low", "per_drone_iqm_high", "heuristic_per_drone"]
        columns += ["coverage_seeds", "coverage_iqm", "coverage_iqm_low", "coverage_iqm_high", "heuristic_coverage"]
        columns += ["r4_per_drone_iqm", "r4_per_drone_iqm_low", "r4_per_drone_iqm_high", "heuristic_r4_per_drone"]
    return columns


def comparison_columns(study: str) -> list[str]:
    _check_study(study)
    cond = {"observability": ["camera_range_m"], "swarm_size": ["n_drones_a", "n_drones_b"]}.get(study, [])
    return [*cond, "quantity", *PAIR_KEYS, "iqm_a", "iqm_b", *TEST_KEYS]


def baseline_columns(study: str) -> list[str]:
    cond = CONDITION_COLUMN[_check_study(study)]
    columns = [*([cond] if cond else []), "baseline", "folder", "episodes", "mean_metric"]
    if study == "swarm_size":
        columns += ["metric_per_drone", "mean_coverage", "r4_per_drone"]
    return columns


# -- the wording of a finding -----------------------------------------------------------------
def _phrase(study: str, c: Comparison, word: str) -> str:
    if word == "no difference shown":
        return word
    better = word == "better"
    if study == "observability":
        return "memory helps" if better else "memory hurts"
    if study == "qmix":
        return "centralized training helps" if better else "centralized training hurts"
    if study == "benchmarl":
        return f"{c.a.method} does {'better' if better else 'worse'}"
    a, b = (f"{n} drone{'' if n == 1 else 's'}" for n in (c.a.condition, c.b.condition))
    if c.quantity == "coverage":
        keep = "keeps" if c.a.condition == 1 else "keep"
        return f"{a} {keep} {'more' if better else 'less'} of the fire in view than {b}"
    return f"each drone scores {'higher' if better else 'lower'} with {a} than with {b}"


def _number(x: float, quantity: str) -> str:
    if not np.isfinite(x):
        return "-"
    return f"{x:.3f}" if quantity == "coverage" else f"{x:.0f}"


def finding(study: str, c: Comparison, row: dict[str, Any]) -> str:
    """The sentence of one comparison from its test row (wording rule: module docstring)."""
    if study == "swarm_size":
        label_a, label_b = f"N = {c.a.condition}", f"N = {c.b.condition}"
        prefix = f"{c.a.method}, {QUANTITIES[c.quantity]}, {label_a} vs {label_b}"
    else:
        label_a, label_b = c.a.method, c.b.method
        where = _condition_text(study, c.a.condition)
        prefix = (f"At {where}, " if where else "") + f"{label_a} vs {label_b}"
    if row["verdict"] == "not yet measured":
        return (
            f"{prefix}: not yet measured ({row['seeds_a']} seed(s) of {label_a}, {row['seeds_b']} of {label_b}; "
            f"at least {MIN_SEEDS} a side needed)."
        )
    q = c.quantity
    return (
        f"{prefix}: IQM {_number(row['iqm_a'], q)} vs {_number(row['iqm_b'], q)}, "
        f"P({label_a} > {label_b}) = {row['p_improvement']:.2f} "
        f"[{row['p_improvement_low']:.2f}, {row['p_improvement_high']:.2f}], per-seed Welch p = {_p(row['seed_p'])}, "
        f"over {row['seeds_a']} and {row['seeds_b']} seeds: {_phrase(study, c, row['verdict'])}."
    )
