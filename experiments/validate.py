"""Validation: a policy on the fixed validation seeds, many episodes in lockstep.

Every model and baseline of a task is flown on the same seeds under the same
conditions (the task's default environment, N drones, greedy actions,
epsilon 0). All episodes of a task have the same length, so the episodes are
stepped together (:func:`surveillance_env.rollout.rollout`): at every step one
policy call returns the actions of all drones of all episodes
(:mod:`experiments.lockstep`), which keeps 100 wildfire
episodes of 5000 steps with the compact network to a few minutes on one
CPU core.

Each episode gives one row: its seed, the episode metric (the sum over steps
and drones of the individual rewards, whatever reward the model was trained
with) and the sums of the four reward terms r1..r4 over steps and drones.
The same model on the same seeds gives the same rows bit for bit, whichever
seeds run together (tested), and on any x86-64 CPU as far as the policy
goes: a trained model acts greedily on **float64** Q-values
(:class:`~experiments.lockstep.ModelPolicy` runs a float64 copy of its
network on the CPU, in batches of a fixed size). In float32 the Q-values
differ in their last bits (~1e-7 relative) between CPUs, whose float32
kernels differ (AVX2, AVX-512, AVX-512-BF16 / AMX: oneDNN and MKL choose
other kernels); an argmax at a near-tie then flips and the episode diverges.
float64 kernels differ between CPUs too, but by ~1e-16 relative, so an
argmax could flip only where the two Q-values agree to ~1e-13, which does
not happen in practice (the closest pair in 100,000 decisions of each of
two committed models was 1.5e-9 apart, relatively). An exact tie gives
action 0. The float64 values are computed only for the rows that need them:
the compact network's actions are proven from float32 arithmetic with a
rigorous error bound wherever it allows (:mod:`experiments.certify`), the
same actions at a fraction of the cost.

Training is unaffected: it runs the network at the precision it is
configured with (fp32 or bf16).

With ``coverage=True`` each row also gets, after ``r4``, the episode's mean
camera coverage (:class:`surveillance_env.coverage.CoverageMeter`: the share
of the active cells inside some drone's camera footprint, averaged over the
steps 1..T that have an active cell; :data:`COVERAGE_COLUMNS`). It only
watches the episodes: every other column keeps its value bit for bit, and
without it the rows are exactly :data:`COLUMNS`, as in the committed CSVs.

Examples
--------
>>> from experiments.lockstep import HeuristicLockstep
>>> df = validate_policy(HeuristicLockstep(), "wildfire", seeds=[10_000, 10_001],
...                      env_params={"episode_steps": 20}, progress=False)
>>> list(df.columns)
['seed', 'metric', 'r1', 'r2', 'r3', 'r4', 'steps']
>>> bool(((df.metric - df[["r1", "r2", "r3", "r4"]].sum(axis=1)).abs() < 1e-9).all())
True
>>> list(validate_policy(HeuristicLockstep(), "wildfire", seeds=[10_000], env_params={"episode_steps": 20},
...                      progress=False, coverage=True).columns)
['seed', 'metric', 'r1', 'r2', 'r3', 'r4', 'coverage', 'steps']
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from experiments import paths, storage
from experiments.config import EXPERIMENTS, TASKS, VALIDATION_SEEDS, get_config
from experiments.lockstep import ValidatedPolicy
from experiments.options import seeds_text
from experiments.provenance import run_record, write_config
from experiments.runs import TrainedRun

COLUMNS = ["seed", "metric", "r1", "r2", "r3", "r4", "steps"]
#: The columns with ``coverage=True``: the episode's mean coverage after r4.
COVERAGE_COLUMNS = [*COLUMNS[:6], "coverage", *COLUMNS[6:]]
_CELLS: Any = None


def cell_replay() -> Any:
    """The :class:`~surveillance_env.world.CellReplay` every validation of this process records in and flies from.

    Every model flies the same held-out seeds: their cells' maps are made once per process
    (per task, parameters and seed), the episodes' numbers unchanged bit for bit.
    """
    global _CELLS
    if _CELLS is None:
        from surveillance_env.world import CellReplay

        _CELLS = CellReplay()
    return _CELLS


def validate_policy(
    policy: ValidatedPolicy,
    task: str,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    n_drones: int = 2,
    env_params: dict[str, Any] | None = None,
    episodes_per_batch: int | None = None,
    progress: bool = True,
    coverage: bool = False,
    coverage_range_m: float | None = None,
) -> pd.DataFrame:
    """Fly one episode per seed with ``policy``; one row per episode (:data:`COLUMNS`).

    Parameters
    ----------
    policy : ValidatedPolicy
        A lockstep policy (:mod:`experiments.lockstep`).
    task : {"wildfire", "flood"}
    seeds : sequence of int
        Episode seeds (default: the 100 validation seeds).
    n_drones : int
    env_params : dict, optional
        Extra :class:`~surveillance_env.SurveillanceEnv` parameters, the same for
        every policy compared (only tests shorten ``episode_steps``).
    episodes_per_batch : int, optional
        Episodes stepped together (default: all); fewer bound the memory. The
        results do not depend on it.
    progress : bool
        Show a tqdm bar over the steps.
    coverage : bool
        Add the column ``coverage`` (:data:`COVERAGE_COLUMNS`): per episode, the
        mean share of the active cells in view of the cameras over steps 1..T
        (:class:`~surveillance_env.coverage.CoverageMeter`). Costs about 2
        microseconds of CPU per step and episode (measured with 2 drones and 100
        episodes in lockstep); the other columns do not change.
    coverage_range_m : float, optional
        Footprint radius of the coverage (:func:`surveillance_env.coverage.coverage`'s
        ``range_m``; None: the camera's range).
    """
    from surveillance_env import SurveillanceEnv
    from surveillance_env._validation import require_bool
    from surveillance_env.coverage import CoverageMeter
    from surveillance_env.rollout import ProgressBar, rollout

    coverage = require_bool(coverage, "coverage")
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("no seeds to validate on")
    batch = len(seeds) if episodes_per_batch is None else int(episodes_per_batch)
    if batch < 1:
        raise ValueError(f"episodes_per_batch must be >= 1, got {episodes_per_batch}")
    params = dict(env_params or {})
    rows: list[dict[str, Any]] = []
    bar: ProgressBar | None = None
    try:
        for lo in range(0, len(seeds), batch):
            group = seeds[lo : lo + batch]
            envs = [SurveillanceEnv(task, n_drones=n_drones, reward_scheme="independent", **params) for _ in group]
            for env in envs:
                env.world.cell_replay = cell_replay()
            if bar is None and progress:
                bar = ProgressBar(
                    envs[0].world.episode_steps * len(seeds), f"validating {policy.name} on {task}", unit_scale=True
                )
            meter = CoverageMeter(coverage_range_m) if coverage else None
            hooks = [h for h in (bar, meter) if h is not None]
            result = rollout(envs, policy, group, hooks=hooks)
            covered = meter.values() if meter is not None else [None] * len(group)
            for seed, terms, metric, cov in zip(group, result.reward_terms, result.metrics, covered):
                row = {
                    "seed": seed,
                    "metric": float(metric),
                    **{f"r{k + 1}": float(terms[k]) for k in range(4)},
                    "steps": result.steps,
                }
                if cov is not None:
                    row["coverage"] = float(cov)
                rows.append(row)
            for env in envs:
                env.close()
    finally:
        if bar is not None:
            bar.close()
    return pd.DataFrame(rows, columns=COVERAGE_COLUMNS if coverage else COLUMNS)


def write_validation(
    df: pd.DataFrame,
    folder: str | Path,
    policy: ValidatedPolicy,
    task: str,
    n_drones: int,
    env_params: dict[str, Any],
    wall_time_s: float,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``episodes.csv`` and ``config.json`` into ``folder`` (atomically); returns the CSV path.

    The record holds the CSV's SHA-256 (:func:`experiments.storage.stamp`), which
    every reader checks (:func:`read_episodes`).
    """
    from experiments.provenance import digests

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    csv = folder / paths.EPISODES_CSV
    before = digests([csv])
    # repr-exact floats: a re-run must be comparable bit for bit with the file
    storage.write_csv(csv, df, float_format="%.17g")
    record = run_record(
        "validate",
        policy=policy.name,
        policy_details=policy.describe(),
        task=task,
        n_drones=n_drones,
        env_params=env_params,
        seeds=seeds_text([int(s) for s in df["seed"]]),
        episodes=len(df),
        metric_mean=float(df["metric"].mean()),
        wall_time_s=round(wall_time_s, 1),
        **(extra or {}),
    )
    write_config(folder, storage.stamp(record, folder, [paths.EPISODES_CSV]), outputs_before=before)
    return csv


#: Columns every validation CSV has; each must be a finite number in every row.
EPISODE_COLUMNS = ("seed", "metric", "r1", "r2", "r3", "r4")


def read_episodes(path: str | Path, verify: bool = True) -> pd.DataFrame:
    """A validation CSV as written by :func:`write_validation` (exact floats), checked before it is used.

    With ``verify`` (the default) the file must match the SHA-256 its folder's
    record holds, and its number of rows the record's ``episodes``.

    Raises
    ------
    experiments.storage.ChangedResultError
        The file differs from its digest (or the record has none).
    experiments.storage.UnreadableResultError
        A missing file or record, a column missing, a value that is not a finite number.
    """
    path = Path(path)
    if verify:
        storage.verify_file(path)
    try:
        df = pd.read_csv(path)  # pandas >= 3 parses floats round-trip exactly (tested)
    except (OSError, ValueError) as err:
        raise storage.UnreadableResultError(f"{storage.shown(path)} cannot be read as a CSV ({err})") from None
    missing = [c for c in EPISODE_COLUMNS if c not in df.columns]
    if missing:
        raise storage.UnreadableResultError(
            f"{storage.shown(path)} lacks the column(s) {', '.join(missing)} (header: {', '.join(map(str, df.columns))})"
        )
    for column in EPISODE_COLUMNS:
        values = pd.to_numeric(df[column], errors="coerce")
        bad = ~np.isfinite(values.to_numpy(dtype=float))
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise storage.UnreadableResultError(
                f"{storage.shown(path)}: {column} of row {row + 2} is {df[column].iloc[row]!r}, not a finite number"
            )
    if verify:
        episodes = storage.read_record(path.parent).get("episodes")
        if episodes is not None and int(episodes) != len(df):
            raise storage.UnreadableResultError(
                f"{storage.shown(path)} has {len(df)} rows where its record says {episodes} episodes"
            )
    return df


def run_validation(
    policy: ValidatedPolicy,
    task: str,
    folder: str | Path,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    n_drones: int = 2,
    env_params: dict[str, Any] | None = None,
    progress: bool = True,
    extra: dict[str, Any] | None = None,
    coverage: bool = False,
    coverage_range_m: float | None = None,
) -> pd.DataFrame:
    """:func:`validate_policy` then :func:`write_validation`, holding the folder's lock (:class:`~experiments.storage.RunLock`).

    With ``coverage=True`` the CSV has the ``coverage`` column and the run
    record says ``"coverage": true``; without it both are as before.
    """
    import torch as th

    th.set_num_threads(1)  # one thread always: fastest here (measured), and part of the fixed conditions
    with storage.RunLock(folder, "validation"):  # one writer: a second validation of this folder stops here
        t0 = time.perf_counter()
        df = validate_policy(
            policy,
            task,
            seeds,
            n_drones,
            env_params,
            progress=progress,
            coverage=coverage,
            coverage_range_m=coverage_range_m,
        )
        if coverage:
            extra = {**(extra or {}), "coverage": True, "coverage_range_m": coverage_range_m}
        write_validation(df, folder, policy, task, n_drones, env_params or {}, time.perf_counter() - t0, extra)
    return df


def validation_changes(
    seeds: Sequence[int], model_changes: dict[str, Any] | None = None, episode_steps: int | None = None
) -> dict[str, Any]:
    """What sets a validation apart from the standard one, for :func:`experiments.paths.validation_dir`.

    Other seeds than :data:`~experiments.config.VALIDATION_SEEDS`, another episode
    length, or a model trained with settings other than its preset's (``model_changes``,
    as the model records them) send the validation to ``results/scratch/``.
    """
    changes: dict[str, Any] = {}
    if list(seeds) != list(VALIDATION_SEEDS):
        changes["seeds"] = seeds_text(list(seeds))
    if episode_steps is not None:
        changes["episode_steps"] = episode_steps
    if model_changes:
        changes["model"] = paths.variant_name(model_changes)
    return changes


def validate_model(
    model: Any,
    model_file: str | Path,
    name: str,
    cfg: Any,
    folder: str | Path,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    env_params: dict[str, Any] | None = None,
    *,
    progress: bool = True,
    chunk_rows: int | None = None,
    coverage: bool = False,
    wrap: Callable[[Any], Any] | None = None,
) -> pd.DataFrame:
    """Validate a trained model of the experiment ``cfg`` (an ``ExperimentConfig``) and write its folder.

    The greedy policy on float64 Q-values (:class:`~experiments.lockstep.ModelPolicy`) flies
    the experiment's environment (``env_params``: default ``cfg.env_params()``); the record
    names the experiment, the preset and the model's metadata. ``coverage``: also each
    episode's mean coverage within :data:`~experiments.config.COVERAGE_RANGE_M`. What the
    ``validate`` command, the sweeps and ``reproduce --retrain`` all run. ``wrap``: a function
    of the policy that returns what flies instead (a wrapper that reports progress).
    """
    from experiments.config import COVERAGE_RANGE_M
    from experiments.lockstep import DEFAULT_CHUNK_ROWS, ModelPolicy

    rows = DEFAULT_CHUNK_ROWS if chunk_rows is None else chunk_rows
    policy: Any = ModelPolicy(model, name, chunk_rows=rows, source=paths.for_record(model_file))
    n_drones = policy.n_drones
    if wrap is not None:
        policy = wrap(policy)
    return run_validation(
        policy,
        cfg.task,
        folder,
        seeds,
        n_drones,
        cfg.env_params() if env_params is None else env_params,
        progress=progress,
        extra={"experiment": cfg.name, "preset": cfg.preset, "model_metadata": model.metadata},
        coverage=coverage,
        coverage_range_m=COVERAGE_RANGE_M if coverage else None,
    )


def validate_trained(
    run: Any,
    results: str | Path = paths.RESULTS,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    env_params: dict[str, Any] | None = None,
    *,
    folder: str | Path | None = None,
    model_file: str | Path | None = None,
    changes: dict[str, Any] | None = None,
    progress: bool = True,
    coverage: bool = False,
    wrap: Callable[[Any], Any] | None = None,
    device: str = "cpu",
    chunk_rows: int | None = None,
    check_identity: bool = True,
) -> pd.DataFrame:
    """Validate a trained run (:class:`~experiments.runs.TrainedRun`): the one path of every command.

    Loads ``run``'s model file (or ``model_file``), checks that it is the
    network of that experiment, preset, seed and snapshot (with
    ``check_identity=False``, a model file given by hand: only its
    experiment), and flies it in the experiment's environment
    (with ``env_params`` on top) into ``run``'s validation folder (``changes``
    from the standard validation send it under ``scratch/``; ``folder`` names
    another). What ``validate``, the sweeps and ``reproduce`` run.
    """
    from experiments.lockstep import check_experiment_model, load_model

    cfg = run.config
    own = check_identity
    model_file = Path(model_file) if model_file is not None else run.model_file(results)
    paths.require(model_file, "model file")
    model = load_model(model_file, device)
    check_experiment_model(
        model, model_file, cfg, training_seed=run.seed if own else None, snapshot=run.snapshot if own else None
    )
    out = Path(folder) if folder is not None else run.validation_dir(results, changes)
    return validate_model(
        model,
        model_file,
        run.name,
        cfg,
        out,
        seeds,
        {**cfg.env_params(), **(env_params or {})},
        progress=progress,
        chunk_rows=chunk_rows,
        coverage=coverage,
        wrap=wrap,
    )


def validate_baseline(
    run: Any,
    task: str,
    results: str | Path = paths.RESULTS,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    env_params: dict[str, Any] | None = None,
    *,
    folder: str | Path | None = None,
    changes: dict[str, Any] | None = None,
    random_seed: int = 0,
    progress: bool = True,
    coverage: bool = False,
    wrap: Callable[[Any], Any] | None = None,
    extra: dict[str, Any] | None = None,
) -> pd.DataFrame:
    """Validate a baseline (:class:`~experiments.runs.BaselineRun`) at its condition: the one path of every command.

    The policy is built for the condition (:meth:`~experiments.runs.BaselineRun.make_policy`)
    and flies N drones in the task's environment with the condition's camera
    (and ``env_params`` on top), into the run's validation folder (or ``folder``).
    """
    from experiments.config import COVERAGE_RANGE_M

    policy = run.make_policy(random_seed)
    if wrap is not None:
        policy = wrap(policy)
    out = Path(folder) if folder is not None else run.validation_dir(task, results, changes)
    return run_validation(
        policy,
        task,
        out,
        seeds,
        run.n_drones,
        {**run.env_params(), **(env_params or {})},
        progress=progress,
        extra=extra,
        coverage=coverage,
        coverage_range_m=COVERAGE_RANGE_M if coverage else None,
    )


# -- validations as jobs of a pool: the models a preset has trained, and the baselines ------------------------------
@dataclass(frozen=True)
class ValidationJob:
    """One validation: a trained model (``experiment``) or a baseline on ``task``."""

    task: str
    policy: str  # validation folder name
    experiment: str | None = None
    preset: str | None = None
    model: str | None = None  # path of the model file
    baseline: str | None = None
    n_drones: int = 2

    @property
    def cost(self) -> float:
        """Relative run time, for scheduling the longest first."""
        return (2.0 if self.task == "flood" else 1.0) * (1.5 if self.experiment else 1.0)


def task_available(task: str) -> bool:
    """Whether the environment of ``task`` can be built here (the flood world needs Landlab)."""
    from surveillance_env import SurveillanceEnv

    try:
        SurveillanceEnv(task, n_drones=1)
    except ImportError:
        return False
    return True


def validation_jobs(
    preset: str,
    results: str | Path = paths.RESULTS,
    experiments: Sequence[str] | None = None,
    tasks: Sequence[str] = TASKS,
) -> tuple[list[ValidationJob], list[str]]:
    """The validations to run: every trained model found, and both baselines of each task; and notes."""
    jobs, notes = [], []
    for name in experiments or EXPERIMENTS:
        cfg = get_config(name, preset)
        if cfg.task not in tasks:
            continue
        run = TrainedRun(name, preset, 0, "last")
        model = run.model_file(results)
        if not model.is_file():
            notes.append(f"no trained model for {name} ({preset}) at {model.as_posix()}: its rows are left out")
            continue
        jobs.append(ValidationJob(cfg.task, run.name, name, preset, model.as_posix(), n_drones=cfg.n_drones))
    for task in tasks:
        for b in paths.BASELINES:
            jobs.append(ValidationJob(task, b, baseline=b))
    return sorted(jobs, key=lambda j: -j.cost), notes


def run_job(
    job: ValidationJob,
    results: str,
    seeds: Sequence[int],
    env_params: dict[str, Any],
    progress: bool,
    device: str = "cpu",
) -> str:
    """Run one validation (in a worker process) and write its folder; returns a one-line summary."""
    from experiments.jobs import Reporting, duration
    from experiments.runs import BaselineRun, parse_run

    label = f"{job.task}/{job.policy}"
    folder = paths.validation_dir(job.task, job.policy, results)
    t0 = time.perf_counter()
    wrap = (lambda policy: Reporting(policy, label, len(seeds))) if progress else None
    if job.model is not None:  # as the validate command flies it: checked, its own environment, its metadata
        run = parse_run(job.policy)
        assert isinstance(run, TrainedRun)
        df = validate_trained(
            run,
            results,
            seeds,
            env_params,
            folder=folder,
            model_file=job.model,
            progress=False,
            wrap=wrap,
            device=device,
            check_identity=False,  # the model the job names; its record says which it is
        )
    else:
        assert job.baseline is not None
        base = BaselineRun(job.baseline, n_drones=job.n_drones)
        df = validate_baseline(base, job.task, results, seeds, env_params, folder=folder, progress=False, wrap=wrap)
    return f"{label}: validated, mean metric {df.metric.mean():.1f} over {len(df)} episodes ({duration(time.perf_counter() - t0)})"


__all__ = [
    "COLUMNS",
    "ValidationJob",
    "run_job",
    "task_available",
    "validation_jobs",
    "COVERAGE_COLUMNS",
    "read_episodes",
    "run_validation",
    "validate_baseline",
    "validate_model",
    "validate_trained",
    "validate_policy",
    "validation_changes",
    "write_validation",
]
