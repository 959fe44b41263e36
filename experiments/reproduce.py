"""Regenerate every table and figure from the trained networks in ``results/``.

:func:`reproduce` re-runs the validation of every trained model it finds
(``results/training/<experiment>/<preset>_seed0/model.zip``) and of the two
baselines on the 100 validation seeds, then writes the tables
(:mod:`experiments.tables`), prints their Welch tests and draws the figures
(:mod:`experiments.figures`). With ``retrain=True`` it first trains every
experiment from scratch with the preset (``quick``: the committed runs took
751-957 s of CPU time each, 47-53 min of wall time on 2 shared CPU cores, see
their ``config.json``; ``thesis`` is a GPU job). Without ``retrain`` the results
folder and at least one trained model must exist
(:class:`~experiments.paths.MissingResultsError` otherwise).

The validations are independent, so they run in ``jobs`` worker processes
(longest first); each is deterministic, so the result does not depend on
``jobs``. Measured on 2 shared CPU cores with compact networks, 20 seeds:
160 s in all, of which flood episodes take the most (the flood DQN 89 s,
its baselines 30-40 s each, a wildfire DQN 15-27 s); for 100 seeds that is
about 8-10 minutes with ``jobs=2``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments import paths
from experiments.config import EXPERIMENTS, TASKS, VALIDATION_SEEDS, ExperimentConfig, get_config
from experiments.provenance import digests, run_record, write_config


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
        model = paths.model_path(name, preset, 0, results)
        if not model.is_file():
            notes.append(f"no trained model for {name} ({preset}) at {model.as_posix()}: its rows are left out")
            continue
        jobs.append(
            ValidationJob(
                cfg.task, paths.policy_name(name, preset), name, preset, model.as_posix(), n_drones=cfg.n_drones
            )
        )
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
    from experiments.lockstep import ModelPolicy, baseline, load_model
    from experiments.validate import run_validation

    if job.model is not None:
        policy = ModelPolicy(load_model(job.model, device), job.policy, source=paths.for_record(job.model))
        extra = {"experiment": job.experiment, "preset": job.preset}
    else:
        assert job.baseline is not None
        policy = baseline(job.baseline)
        extra = {}
    t0 = time.perf_counter()
    df = run_validation(
        policy,
        job.task,
        paths.validation_dir(job.task, job.policy, results),
        seeds,
        job.n_drones,
        env_params,
        progress=progress,
        extra=extra,
    )
    return f"{job.task}/{job.policy}: mean metric {df.metric.mean():.1f} over {len(df)} episodes ({time.perf_counter() - t0:.0f} s)"


def reproduce(
    preset: str = "quick",
    retrain: bool = False,
    results: str | Path = paths.RESULTS,
    figures_out: str | Path = paths.FIGURES,
    seeds: Sequence[int] = VALIDATION_SEEDS,
    jobs: int = 2,
    overrides: dict[str, Any] | None = None,
    env_params: dict[str, Any] | None = None,
    progress: bool = True,
    log: Any = print,
    model_device: str = "cpu",
    gifs: bool = True,
) -> dict[str, Any]:
    """Retrain (optionally), validate, tabulate, draw; returns a summary (module docstring).

    Parameters
    ----------
    preset : {"quick", "thesis"}
    retrain : bool
        Train every experiment from scratch first (seed 0).
    results, figures_out : path
    seeds : sequence of int
        Validation seeds (default the 100 of :data:`~experiments.config.VALIDATION_SEEDS`).
    jobs : int
        Worker processes for the validations.
    overrides : dict, optional
        Experiment settings changed for every retrained experiment (tests shrink the budget).
    env_params : dict, optional
        Environment parameters for validation and figures (tests shorten ``episode_steps``).
    progress : bool
        Progress bars (with ``jobs=1``; workers run without).
    log : callable
        Where the messages and Welch tests go (default ``print``).
    model_device : str
        Torch device for validating the models (the thesis net wants a GPU).
    gifs : bool
        Also fly the hand-written controller over one episode of each task and write it as a
        GIF into ``figures_out/episodes/`` (validation seed 0 of the list, 3 drones).
    """
    from experiments import figures, tables

    t_start = time.perf_counter()
    results = Path(results)
    if not retrain:
        paths.require(results, "results folder")
    tasks = [t for t in TASKS if task_available(t)]
    for t in TASKS:
        if t not in tasks:
            log(f"the {t} environment is not available here: its experiments, tables and figures are skipped")
    trained: list[str] = []
    if retrain:
        from experiments.train import train

        for name in EXPERIMENTS:
            cfg: ExperimentConfig = get_config(name, preset)
            if cfg.task not in tasks:
                continue
            if overrides:  # the settings this experiment has (e.g. DRQN's only for the DRQN)
                cfg = cfg.replace(**{k: v for k, v in overrides.items() if k in cfg.setting_names()})
            log(f"training {name} ({cfg.label}) ...")
            train(cfg, 0, paths.run_dir(name, preset, 0, results), progress=progress)
            trained.append(name)

    todo, notes = validation_jobs(preset, results, tasks=tasks)
    if not any(job.model for job in todo):
        raise paths.MissingResultsError(
            f"no trained model of the {preset} preset under {paths.require(results / 'training', 'training folder').as_posix()} "
            f"({'; '.join(notes)}): train them first (--retrain) or give the results folder with --results"
        )
    for n in notes:
        log(n)
    env_params = dict(env_params or {})
    seeds = [int(s) for s in seeds]
    args = [(job, results.as_posix(), seeds, env_params, progress and jobs <= 1, model_device) for job in todo]
    if jobs <= 1:
        lines = [run_job(*a) for a in args]
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = [pool.submit(run_job, *a) for a in args]
            lines = []
            for f in futures:
                lines.append(f.result())
                log(lines[-1])
    if jobs <= 1:
        for line in lines:
            log(line)

    table_names = [n for n, spec in tables.TABLES.items() if spec.task in tasks]
    table_files = [
        paths.tables_dir(results) / f"{n}{ext}" for n in table_names for ext in (".csv", "_welch.csv", ".md")
    ]
    before = digests(table_files)
    made = tables.make_tables(results, preset, names=table_names)
    write_config(
        paths.tables_dir(results),
        run_record("compare", preset=preset, tables=table_names, seeds=len(seeds)),
        outputs_before=before,
    )
    for result in made:
        summary = tables.welch_summary(result)
        if summary:
            log(summary)
        for n in result.notes:
            log(f"{result.spec.name}: {n}")

    fig_names = [k for k, f in figures.FIGURES.items() if "flood" in tasks or "flood" not in f]
    before = digests(Path(figures_out) / figures.FIGURES[k] for k in fig_names)
    written = figures.make_figures(
        results, figures_out, preset, names=fig_names, env_params=env_params, progress=progress
    )
    write_config(
        figures_out, run_record("figures", preset=preset, figures=[p.name for p in written]), outputs_before=before
    )
    animations = episode_gifs(Path(figures_out) / "episodes", tasks, seeds[0], env_params, progress) if gifs else []
    wall = time.perf_counter() - t_start
    for p in [*written, *animations]:
        log(f"wrote {Path(p).as_posix()}")
    log(f"reproduced {len(made)} tables, {len(written)} figures and {len(animations)} episode GIFs in {wall:.0f} s")
    return {
        "trained": trained,
        "validations": lines,
        "tables": made,
        "figures": written,
        "gifs": animations,
        "wall_time_s": wall,
    }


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


__all__ = ["ValidationJob", "reproduce", "run_job", "task_available", "validation_jobs"]
