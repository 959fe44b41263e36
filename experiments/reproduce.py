"""Regenerate every table and figure from ``results/``, checking the committed validations on the way.

:func:`reproduce` has three modes.

Sampled (the default)
    Flies again a stated sample of the committed validations
    (``results/validation/TASK/POLICY/episodes.csv``, each beside the
    ``config.json`` that says what flew them) and compares the new rows with the
    committed ones bit for bit (:func:`check_committed`). **The sample**: the
    folders of every single-run model (the ``quick`` preset's
    ``EXP__quick__seed0_last``) and of every baseline (``heuristic``, ``random``, and the
    baselines per condition such as ``heuristic__cam100``), and, of each
    experiment trained on several seeds (``EXP__PRESET__seedS_SNAPSHOT``), one
    seed's folder: the seed and snapshot whose folder name has the smallest
    SHA-256 (:func:`sample_folders`). In each folder it flies ``sample``
    validation episodes (default 2): those whose ``FOLDER_NAME/SEED`` has the
    smallest SHA-256 (:func:`sample_seeds`). Then it writes the tables and
    figures from the committed CSVs. Nothing committed changes when every
    sampled episode is equal: the CSVs are not written, and tables, figures and
    their ``config.json`` records are written only where a byte differs
    (:func:`~experiments.provenance.write_config` keeps a record whose outputs
    came out the same), so ``git status`` stays clean. Time:
    :data:`SAMPLED_TIME`.
    ``every_folder=True`` checks the same number of episodes of *every* folder.
Full (``all_=True``, ``reproduce --all``)
    Re-validates every episode of every committed validation folder, writing
    its ``episodes.csv`` (and a new ``config.json`` only where the rows
    changed), and says which folders changed. Time: :data:`FULL_TIME`.
Retrain (``retrain=True``)
    Trains every experiment from scratch with the preset (seed 0), validates
    what it trained and both baselines of each task in full, then writes the
    tables and figures (``quick``: the committed runs took 751-957 s of CPU time
    each, 47-53 min of wall time on 2 shared CPU cores, see their
    ``config.json``; ``thesis`` is a GPU job).

A model acts as on float64 Q-values (:class:`~experiments.lockstep.ModelPolicy`),
proving most actions from float32 arithmetic (:mod:`experiments.certify`), so
its network costs in proportion to the drone rows it flies and a sampled check
of 2 episodes about 2/100 of a full validation. A recurrent model still runs
float64 batches of a fixed number of rows, which cost the same for 2 episodes
as for 25 (a quarter of its full validation).

The checks, the validations, the episode figures and the episode GIFs are
independent jobs, run in ``jobs`` worker processes (spawned; the longest
first). Each prints one line as it finishes (``[i/n] TASK/POLICY: ...``), and
the long ones print how far they are at least once a minute, from the workers
too. Each job is deterministic, so the results do not depend on ``jobs``.
Without ``retrain`` the results folder and at least one trained model of the
preset must exist (:class:`~experiments.paths.MissingResultsError` otherwise).

Examples
--------
>>> sample_seeds("heuristic", range(10_000, 10_100), 2)
[10002, 10047]
>>> sample_seeds("heuristic", range(10_000, 10_100), 2) == sample_seeds("heuristic", range(10_000, 10_100), 2)
True
>>> sample_seeds("random", [10_000, 10_001], 5)
[10000, 10001]
"""

from __future__ import annotations

import importlib.util
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments import paths, storage
from experiments.committed import (
    SAMPLE,
    Check,
    _check_cost,
    check_committed,
    label_of,
    revalidate,
    revalidate_together,
    same_flights,
    sample_folders,
    sample_seeds,
    validation_folders,
)
from experiments.config import EXPERIMENTS, TASKS, VALIDATION_SEEDS, ExperimentConfig, get_config
from experiments.evidence import IncomparableError
from experiments.jobs import Job, Outcome, Reporting, duration, run_jobs
from experiments.provenance import digests, figures_record, write_config
from experiments.runs import BenchmarlRun, TrainedRun, parse_run, trained_runs
from experiments.validate import ValidationJob, run_job, task_available, validation_jobs

#: Wall time of the default (sampled) ``reproduce``: measured 31 s (0.8 min of CPU time) on 2 idle cores of an AMD
#: EPYC (family 26, model 2; AVX-512) at 1da2e98; 57 s at 85a88b6, before the certificate's compiled tail; 1.1 min at
#: 0c430ea, 2.2 and 2.1 min at a1ac029 and 96651a6, before the swarms of a rollout stepped in one compiled call; 74
#: episodes of 37 folders.
SAMPLED_TIME = "about 30 s on 2 idle CPU cores (31 s measured at 1da2e98 on an AMD EPYC with AVX-512)"
#: Wall time of ``reproduce --all`` with 2 jobs: measured 23.4 min on 2 cores of an AMD EPYC (family 26, model 2;
#: AVX-512, BF16) at 1da2e98 (46.2 min of CPU time; 12,400 episodes of 124 folders in 120 flights, all equal, then
#: every table, figure and the report): the certificate's compiled tail, BenchMARL's fallback rows and the DRQN's
#: step in compiled float64 loops, the 4 pairs of snapshots that are one policy flown once. 30.5 min (60.2) at
#: 28cdafd and 31.0 min (61.6) at 85a88b6, with the vector kernels of the certificate and lookups and the cell
#: replay. Before them, on the same kind of machine: 40.9 min (80.6 min of CPU time) at 7c05660 and 41.9 min (82.7)
#: at 800a2f7; at 96651a6 72.4 min (141.6) on a machine of the same name that ran the validation benchmark's
#: certified wildfire model 1.5-2x slower than this one: the two do not measure the code alone.
FULL_TIME = (
    "about 23 min with 2 jobs (23.4 min measured for the 124 folders of 1da2e98 on 2 cores of an AMD EPYC with AVX-512)"
)
#: The preset of the headline results, trained on several seeds: its figures are drawn where it has runs.
HEADLINE_PRESET = "cpu"
#: The preset of the single runs (one training seed per method, its last network), tabulated after the headline.
SINGLE_RUN_PRESET = "quick"


def _print(*args: Any) -> None:
    print(*args, flush=True)


def _check_job(folder: str, sample: int, results: str, report: bool) -> Outcome:
    check = check_committed(folder, sample=sample, results=results, report=report)
    return Outcome("check", check.label, check.line(), (check,))


def _revalidate_job(folders: list[str], results: str, report: bool) -> Outcome:
    """The folders of one flight (:func:`~experiments.committed.same_flights`) validated again; their checks."""
    checks = tuple(revalidate_together(folders, results, report))
    lines = []
    for check in checks:
        n, flown = len(check.seeds), f", the same flight as {check.flown_with}" if check.flown_with else ""
        if check.ok:
            lines.append(f"{check.label}: {n} episodes validated again{flown}, equal to the committed rows")
        else:
            lines.append(
                f"{check.label}: {n} episodes validated again{flown}, {len(check.differing)} DIFFER from the committed "
                f"rows ({'; '.join(check.details[:3])}); episodes.csv rewritten"
            )
    line = "; ".join(lines) + f" ({duration(sum(c.wall_s for c in checks))})"
    return Outcome("check", checks[0].label, line, checks)


def _validate_job(
    job: ValidationJob, results: str, seeds: list[int], env_params: dict[str, Any], report: bool, device: str
) -> Outcome:
    line = run_job(job, results, seeds, env_params, report, device)
    return Outcome("validation", f"{job.task}/{job.policy}", line)


def _has_runs(preset: str, results: str | Path, tasks: Sequence[str]) -> bool:
    """Whether ``results`` holds a validated run of ``preset`` for one of ``tasks``."""
    return any(r.preset == preset for task in tasks for r in trained_runs(task, results))


def _figure_job(results: str, out: str, preset: str, name: str, env_params: dict[str, Any], report: bool) -> Outcome:
    from experiments import figures

    t0 = time.perf_counter()
    # the episode figures fly a model for minutes: say how far
    wrap = (lambda policy: Reporting(policy, f"figure {name}", 1)) if report else None
    [path] = figures.make_figures(results, out, preset, names=[name], env_params=env_params, progress=False, wrap=wrap)
    return Outcome(
        "figure",
        f"figure {name}",
        f"figure {name}: {path.as_posix()} ({duration(time.perf_counter() - t0)})",
        written=(str(path),),
    )


def _gif_job(out: str, task: str, seed: int, env_params: dict[str, Any]) -> Outcome:
    t0 = time.perf_counter()
    from experiments.figures import episode_gifs

    [path] = episode_gifs(Path(out), [task], seed, env_params, progress=False)
    return Outcome(
        "gif",
        f"{task} GIF",
        f"{task} episode GIF: {path.as_posix()} ({duration(time.perf_counter() - t0)})",
        written=(str(path),),
    )


# -- what to run --------------------------------------------------------------------------------
@dataclass
class Plan:
    """The jobs of one :func:`reproduce` and what they cover."""

    checks: list[Path] = field(default_factory=list)  # sampled checks
    revalidations: list[Path] = field(default_factory=list)  # full, of committed folders
    validations: list[ValidationJob] = field(default_factory=list)  # full, of what was retrained, and baselines
    unvalidated: list[str] = field(default_factory=list)  # models and baselines of the preset without a validation
    committed: int = 0  # committed validation folders found
    notes: list[str] = field(default_factory=list)


def plan(
    preset: str = "quick",
    results: str | Path = paths.RESULTS,
    tasks: Sequence[str] = TASKS,
    all_: bool = False,
    every_folder: bool = False,
    retrain: bool = False,
) -> Plan:
    """Which folders :func:`reproduce` checks (sampled), validates again in full, or validates for the first time.

    Retrain: every model trained now and the baselines, in full. Otherwise the
    committed folders are checked (:func:`sample_folders` of them, or all with
    ``every_folder``) or, with ``all_``, validated again in full; a trained model
    or baseline of ``preset`` without a validation is noted (its table rows are
    left out), not validated.
    """
    jobs, notes = validation_jobs(preset, results, tasks=tasks)
    p = Plan(notes=notes)
    if retrain:
        p.validations = jobs
        return p
    for j in jobs:
        if not paths.validation_csv(j.task, j.policy, results).is_file():
            command = f"{j.experiment} --preset {j.preset}" if j.experiment else f"{j.baseline} --task {j.task}"
            p.unvalidated.append(f"{j.task}/{j.policy}")
            p.notes.append(
                f"{j.task}/{j.policy} has no validation: its rows are left out "
                f"(python -m experiments validate {command}, or reproduce --retrain)"
            )
    folders = validation_folders(results, tasks)
    p.committed = len(folders)
    benchmarl = [f for f in folders if isinstance(parse_run(f.name), BenchmarlRun)]
    if benchmarl and importlib.util.find_spec("benchmarl") is None:
        folders = [f for f in folders if f not in benchmarl]
        p.notes.append(
            f"the {len(benchmarl)} validation folders of BenchMARL runs are left out: flying them needs the "
            'benchmarl extra (pip install -c constraints.txt -e ".[benchmarl]")'
        )
    if all_:
        p.revalidations = folders
    else:
        p.checks = folders if every_folder else sample_folders(folders)
    return p


def sample_text(p: Plan, sample: int, every_folder: bool) -> str:
    """What the sampled check covers, in words."""
    which = (
        "every one"
        if every_folder
        else "every single-run model's and every baseline's folder, and of each experiment trained on several "
        "seeds one seed's (the folder, and in each folder the episodes, picked by a SHA-256 of its name)"
    )
    return (
        f"checking {sample} sampled episode(s) in each of {len(p.checks)} of the {p.committed} committed validation "
        f"folders ({which}) bit for bit against the committed rows; --every-folder checks every folder, "
        f"--all re-validates every episode ({FULL_TIME})"
    )


# -- the whole ----------------------------------------------------------------------------------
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
    log: Any = _print,
    model_device: str = "cpu",
    gifs: bool = True,
    all_: bool = False,
    sample: int = SAMPLE,
    every_folder: bool = False,
) -> dict[str, Any]:
    """Check or re-run the validations, tabulate, draw; returns a summary (module docstring).

    Parameters
    ----------
    preset : {"quick", "thesis"}
        Preset of the main tables and figures (and of ``retrain``).
    retrain : bool
        Train every experiment from scratch first (seed 0), then validate it in full.
    results, figures_out : path
    seeds : sequence of int
        Validation seeds of what ``retrain`` validates (default the 100 of
        :data:`~experiments.config.VALIDATION_SEEDS`); the first is the GIFs'. The checks and ``all_``
        fly the seeds of each committed folder.
    jobs : int
        Worker processes.
    overrides : dict, optional
        Experiment settings changed for every retrained experiment (tests shrink the budget).
    env_params : dict, optional
        Environment parameters for the new validations and the figures (tests shorten ``episode_steps``);
        the checks fly each folder's recorded ones.
    progress : bool
        Progress lines of long jobs (and the bars of training).
    log : callable
        Where the messages and Welch tests go (default ``print``).
    model_device : str
        Torch device for loading the models validated in full (the Q-values are float64 on the CPU anyway).
    gifs : bool
        Also fly the hand-written controller over one episode of each task and write it as a
        GIF into ``figures_out/episodes/`` (validation seed 0 of the list, 3 drones).
    all_ : bool
        Re-validate every episode of every committed validation folder (``reproduce --all``).
    sample : int
        Episodes per folder of the sampled check.
    every_folder : bool
        Check ``sample`` episodes of every committed folder, not of the stated sample of folders.

    Returns
    -------
    dict
        ``trained``, ``outcomes`` (one per job), ``checks``, ``differing`` (the checks that found a
        difference), ``failed`` (jobs and steps that raised), ``tables``, ``figures``, ``gifs``,
        ``tables_dirs``, ``wall_time_s``.
    """
    from experiments import figures, tables

    if retrain and all_:
        raise ValueError("retrain validates what it trains in full; --all re-validates committed results: choose one")
    if sample < 1:
        raise ValueError(f"sample at least one episode per folder, got {sample}")
    t_start = time.perf_counter()
    results, figures_out = Path(results), Path(figures_out)
    if not retrain:
        paths.existing_results(results)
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

    p = plan(preset, results, tasks, all_, every_folder, retrain)
    headline = sorted({r.preset for t in tasks for r in trained_runs(t, results)} - {SINGLE_RUN_PRESET})
    log(
        "reproducing the results from "
        + paths.for_record(results)
        + "/: "
        + ("training every experiment first, then " if retrain else "")
        + "checking the committed validations bit for bit, then the tables over training seeds"
        + (f" ({', '.join(headline)} preset)" if headline else "")
        + ", the studies beyond the thesis, the quick preset's single runs, the figures and the report"
    )
    if not any(job.model for job in validation_jobs(preset, results, tasks=tasks)[0]):
        raise paths.MissingResultsError(
            f"no trained model of the {preset} preset under {paths.require(results / 'training', 'training folder').as_posix()} "
            f"({'; '.join(p.notes)}): train them first (--retrain) or give the results folder with --results"
        )
    untrained = [
        n
        for n in EXPERIMENTS
        if get_config(n, preset).task in tasks and not TrainedRun(n, preset, 0, "last").model_file(results).is_file()
    ]
    if untrained and retrain:
        log(f"no trained model of the {preset} preset for {', '.join(untrained)}: their rows are left out")
    for note in p.notes:
        if "has no validation" in note:
            log(note)
    env_params = dict(env_params or {})
    seeds = [int(s) for s in seeds]
    res = results.as_posix()

    # jobs: checks / validations, the figures that fly episodes, the GIFs
    todo: list[Job] = []
    for folder in p.checks:
        todo.append(
            Job(
                "check",
                label_of(folder),
                _check_cost(folder, sample),
                _check_job,
                (folder.as_posix(), sample, res, progress),
            )
        )
    for group in same_flights(p.revalidations, results):  # the snapshots that fly the same episodes, flown once
        todo.append(
            Job(
                "check",
                label_of(group[0]),
                _check_cost(group[0], None),
                _revalidate_job,
                ([folder.as_posix() for folder in group], res, progress),
            )
        )
    for job in p.validations:
        cost = (60.0 if job.model else 4.0) * len(seeds) * (2.0 if job.task == "flood" else 1.0)
        todo.append(
            Job(
                "validation",
                f"{job.task}/{job.policy}",
                cost,
                _validate_job,
                (job, res, seeds, env_params, progress, model_device),
            )
        )
    fig_names = [k for k, f in figures.FIGURES.items() if "flood" in tasks or "flood" not in f]
    # the curves, boxes and episodes of the headline preset where it has runs (else this preset's)
    fig_preset = HEADLINE_PRESET if not retrain and _has_runs(HEADLINE_PRESET, res, tasks) else preset
    fig_cost = {"7.2": 70.0, "7.4": 180.0, "5.1": 5.0, "5.2": 5.0}
    for name in fig_names:
        todo.append(
            Job(
                "figure",
                f"figure {name}",
                fig_cost.get(name, 2.0),
                _figure_job,
                (res, figures_out.as_posix(), fig_preset if name[0] in "7v" else preset, name, env_params, progress),
            )
        )
    if gifs:
        for task in tasks:
            todo.append(
                Job(
                    "gif",
                    f"{task} GIF",
                    15.0 * (2 if task == "flood" else 1),
                    _gif_job,
                    ((figures_out / "episodes").as_posix(), task, seeds[0], env_params),
                )
            )

    if p.checks:
        log(sample_text(p, sample, every_folder) + f"; expected time of the whole: {SAMPLED_TIME}")
    if p.revalidations:
        log(
            f"validating every episode of the {len(p.revalidations)} committed validation folders again, "
            f"{max(jobs, 1)} at a time; the whole of reproduce --all: {FULL_TIME}"
        )
    if p.validations:
        log(f"validating {len(p.validations)} models and baselines in full on {len(seeds)} seeds")
    log(
        f"{len(todo)} jobs (checks or validations, figures, GIFs) in {max(jobs, 1)} worker process(es), the longest first"
    )

    seed_presets = sorted(
        {r.preset for f in validation_folders(results, tasks) if isinstance(r := parse_run(f.name), TrainedRun)}
    )
    from experiments.beyond import FIGURE_NAMES as BEYOND_FIGURES

    fig_files = [figures_out / figures.FIGURES[k] for k in fig_names]
    # the preset that made each figure, where it is not this one
    other_presets: dict[str, str] = {
        figures.FIGURES[k]: fig_preset for k in fig_names if k[0] in "7v" and fig_preset != preset
    }
    if "cpu" in seed_presets:
        other_presets.update({name: "cpu" for name in BEYOND_FIGURES.values()})
    fig_files += [figures_out / name for name in other_presets if figures_out / name not in fig_files]
    figures_before = digests(fig_files)
    outcomes = run_jobs(todo, jobs, log)
    failed = [o.line for o in outcomes if o.error]
    checks = [c for o in outcomes if o.check is not None for c in o.check]
    differing = [c for c in checks if not c.ok]
    order = [f.name for f in fig_files]
    written = sorted(
        (Path(w) for o in outcomes if o.kind == "figure" for w in o.written), key=lambda f: order.index(f.name)
    )
    animations = [Path(w) for o in outcomes if o.kind == "gif" for w in o.written]

    # the tables, from the (committed or new) CSVs: the presets of the runs validated now
    made, tables_dirs = [], []
    table_names = [n for n, spec in tables.TABLES.items() if spec.task in tasks]
    seed_presets = sorted(
        {r.preset for f in validation_folders(results, tasks) if isinstance(r := parse_run(f.name), TrainedRun)}
    )

    def tabulate(what: str, make: Callable[[], list], where: str) -> None:
        try:
            made.extend(make())
            tables_dirs.append(where)
        except (IncomparableError, storage.ResultError) as err:  # nothing of it written
            failed.append(f"{what}: {err}")
            log(f"{what}: error: {err}")

    for seed_preset in [p for p in seed_presets if p != SINGLE_RUN_PRESET]:
        tabulate(
            f"tables over seeds ({seed_preset})",
            lambda p=seed_preset: _tables(results, p, table_names, log),
            f"{tables.tables_out(results, seed_preset).as_posix()}/ (over training seeds)",
        )
    if "cpu" in seed_presets:
        beyond_written: list[Path] = []

        def beyond_tables() -> list[Path]:
            beyond_written.extend(_beyond(results, figures_out, "cpu", log))
            return [p for p in beyond_written if p.suffix == ".md"]

        tabulate("beyond", beyond_tables, f"{(paths.tables_dir(results) / 'beyond').as_posix()}/ (beyond the thesis)")
        written += [p for p in beyond_written if p.suffix == ".png"]
    if SINGLE_RUN_PRESET in seed_presets:
        tabulate(
            f"tables ({SINGLE_RUN_PRESET})",
            lambda: _tables(results, SINGLE_RUN_PRESET, table_names, log),
            f"{tables.tables_out(results, SINGLE_RUN_PRESET).as_posix()}/ (single runs)",
        )
    write_config(
        figures_out,
        figures_record(figures_out, preset, [f.name for f in written if f.name in order], other_presets),
        outputs_before=figures_before,
    )

    # the report: results/REPORT.md, and the README's block when these are the repository's results
    from experiments.report import README, ReportError, write_report

    try:
        readme = README if Path(results).resolve() == paths.RESULTS.resolve() else None
        for path in write_report(results, readme):
            log(f"wrote {Path(path).as_posix()}")
    except (ReportError, storage.ResultError) as err:  # a changed table: the report is left as it was
        failed.append(f"report: {err}")
        log(f"report: error: {err}")

    wall = time.perf_counter() - t_start
    for path in [*written, *animations]:
        log(f"wrote {Path(path).as_posix()}")
    log("tables in " + ", ".join(tables_dirs) if tables_dirs else "no tables written")
    log(f"figures in {figures_out.as_posix()}/")
    if checks:
        episodes = sum(len(c.seeds) for c in checks)
        verb = "validated again" if all_ else "sampled"
        log(
            f"{episodes} {verb} episodes of {len(checks)} committed validation folders: "
            + (
                "all equal the committed rows bit for bit"
                if not differing
                else f"{sum(len(c.differing) for c in differing)} DIFFER, in {len(differing)} folder(s)"
            )
        )
    for c in differing:
        log(f"DIFFERENT: {c.label}: seeds {', '.join(map(str, c.differing))}: {'; '.join(c.details[:3])}")
    for line in failed:
        log(f"FAILED: {line}")
    log(f"reproduced {len(made)} tables, {len(written)} figures and {len(animations)} episode GIFs in {duration(wall)}")
    return {
        "trained": trained,
        "validations": [o.line for o in outcomes if o.kind in ("check", "validation")],
        "outcomes": outcomes,
        "checks": checks,
        "differing": differing,
        "failed": failed,
        "tables": made,
        "figures": written,
        "gifs": animations,
        "tables_dirs": tables_dirs,
        "wall_time_s": wall,
    }


def _tables(results: Path, preset: str, names: list[str], log: Callable[[str], None]) -> list:
    """``python -m experiments compare --preset PRESET``: its tables, and its verdicts logged.

    The single runs of the quick preset are logged as such, in one line: their comparisons over
    seeds are not yet measured, and their pooled tests are in their tables, not beside the
    headline verdicts.
    """
    from experiments import tables

    out = tables.tables_out(results, preset)
    made = tables.make_tables(results, preset, out, names=names)
    if preset == SINGLE_RUN_PRESET:
        log(f"tables of the {preset} preset's single runs (one training seed per method): {out.as_posix()}/")
        return made
    for table in made:
        for line in table.verdicts:
            log(f"{table.name} ({preset}, over seeds): {line}")
    return made


def _beyond(results: Path, figures_out: Path, preset: str, log: Callable[[str], None]) -> list[Path]:
    """``python -m experiments beyond``: the studies beyond the thesis (their findings logged)."""
    from experiments import beyond

    out = paths.tables_dir(results) / "beyond"
    return beyond.make_beyond(results, out, figures_out, preset, beyond.STUDIES, "best", log=log)


__all__ = [
    "FULL_TIME",
    "SAMPLE",
    "SAMPLED_TIME",
    "Check",
    "Job",
    "Outcome",
    "Plan",
    "ValidationJob",
    "check_committed",
    "label_of",
    "plan",
    "reproduce",
    "revalidate",
    "run_jobs",
    "run_job",
    "sample_folders",
    "sample_seeds",
    "sample_text",
    "task_available",
    "validation_folders",
    "validation_jobs",
]
