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

A model acts on float64 Q-values in batches of a fixed number of drone rows
(:class:`~experiments.lockstep.ModelPolicy`), so a network call costs the same
for 2 episodes as for 25: a sampled check of a wildfire model costs about a
quarter of its full validation (about a minute of one core), the flood model
about 3 minutes.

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

import hashlib
import json
import math
import queue as queue_module
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from experiments import paths
from experiments.config import EXPERIMENTS, TASKS, VALIDATION_SEEDS, ExperimentConfig, get_config
from experiments.evidence import IncomparableError
from experiments.provenance import digests, figures_record, run_record, write_config
from experiments.runs import TrainedRun, parse_run

#: Sampled validation episodes per folder by default.
SAMPLE = 2
#: Wall time of the default (sampled) ``reproduce``: measured 19.8 min on 2 CPU cores shared with two
#: training runs (load average 4), using about 13 min of CPU time in all.
SAMPLED_TIME = "about 7 min on 2 idle CPU cores (13 min of CPU time; 20 min measured beside two training runs)"
#: Wall time of ``reproduce --all`` with 2 jobs: the 26 committed validations recorded 146 min of
#: one core each (a wildfire model 5-10 min, the flood model 14 min); it grows with the runs.
FULL_TIME = "about 75 min with 2 jobs (the 26 committed validations took 146 min of one core)"
#: The preset of the single runs (one training seed per method, its last network), tabulated after the headline.
SINGLE_RUN_PRESET = "quick"
#: Seconds between a long job's progress lines.
REPORT_EVERY_S = 60.0

#: Fields of a validation record that :func:`~experiments.validate.run_validation` writes itself.
_RECORD_KEYS = {
    "command",
    "policy",
    "policy_details",
    "task",
    "n_drones",
    "env_params",
    "seeds",
    "episodes",
    "metric_mean",
    "wall_time_s",
    "coverage",
    "coverage_range_m",
    "package_version",
    "git_commit",
    "git_dirty",
    "versions",
    "machine",
    "written",
}


def _print(*args: Any) -> None:
    print(*args, flush=True)


# -- the full validations of the preset's models and the baselines ------------------------------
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
    from experiments.lockstep import baseline, check_experiment_model, load_model
    from experiments.validate import run_validation, validate_model

    label = f"{job.task}/{job.policy}"
    folder = paths.validation_dir(job.task, job.policy, results)
    t0 = time.perf_counter()
    if job.model is not None:  # as the validate command flies it: checked, its own environment, its metadata
        assert job.experiment is not None and job.preset is not None
        cfg = get_config(job.experiment, job.preset)
        model = load_model(job.model, device)
        check_experiment_model(model, job.model, cfg)
        df = validate_model(
            model,
            job.model,
            job.policy,
            cfg,
            folder,
            seeds,
            {**cfg.env_params(), **env_params},
            progress=False,
            wrap=(lambda policy: _Reporting(policy, label, len(seeds))) if progress else None,
        )
    else:
        assert job.baseline is not None
        policy: Any = baseline(job.baseline)
        if progress:
            policy = _Reporting(policy, label, len(seeds))
        df = run_validation(policy, job.task, folder, seeds, job.n_drones, env_params, progress=False)
    return f"{label}: validated, mean metric {df.metric.mean():.1f} over {len(df)} episodes ({_duration(time.perf_counter() - t0)})"


# -- the committed validations ------------------------------------------------------------------
def validation_folders(results: str | Path = paths.RESULTS, tasks: Sequence[str] = TASKS) -> list[Path]:
    """Every validation folder of ``tasks`` under ``results/validation/`` (``episodes.csv`` and ``config.json``)."""
    found = []
    for task in tasks:
        root = Path(results) / "validation" / task
        if root.is_dir():
            found += sorted(
                f for f in root.iterdir() if (f / "config.json").is_file() and (f / paths.EPISODES_CSV).is_file()
            )
    return found


def _digest(text: str) -> bytes:
    return hashlib.sha256(text.encode()).digest()


def sample_seeds(folder_name: str, seeds: Iterable[int], k: int = SAMPLE) -> list[int]:
    """The ``k`` seeds of ``seeds`` whose ``FOLDER_NAME/SEED`` has the smallest SHA-256, in increasing order.

    The same for the same folder name whatever the machine; other folders get other seeds.
    """
    if k < 1:
        raise ValueError(f"sample at least one episode, got k={k}")
    seeds = [int(s) for s in seeds]
    return sorted(sorted(seeds, key=lambda s: _digest(f"{folder_name}/{s}"))[:k])


def sample_folders(folders: Sequence[Path]) -> list[Path]:
    """The folders of the default check (module docstring): all but the runs of multi-seed presets, and one of those.

    Of the folders ``EXP__PRESET__seedS_SNAPSHOT`` of each task, experiment and
    preset it keeps the one whose name has the smallest SHA-256.
    """
    kept, groups = [], {}
    for folder in folders:
        run = parse_run(folder.name)
        if not isinstance(run, TrainedRun):
            kept.append(folder)
        else:
            groups.setdefault((folder.parent.name, run.experiment, run.preset), []).append(folder)
    kept += [min(group, key=lambda f: _digest(f.name)) for group in groups.values()]
    return sorted(kept)


def label_of(folder: str | Path) -> str:
    """``TASK/POLICY`` of a validation folder."""
    folder = Path(folder)
    return f"{folder.parent.name}/{folder.name}"


def _model_file(recorded: str, results: Path | None) -> Path:
    """A model path as a record keeps it: absolute, or relative to the repository (or to ``results``' parent)."""
    path = Path(recorded)
    if path.is_absolute():
        return paths.require(path, "model file")
    candidates = ([results.parent / path] if results is not None else []) + [paths.REPOSITORY / path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate
    return paths.require(candidates[-1], "model file")


def policy_from_record(record: dict[str, Any], results: str | Path | None = None) -> Any:
    """The policy a validation's ``config.json`` describes: the model file it names, or the baseline."""
    from experiments.lockstep import HeuristicLockstep, ModelPolicy, RandomPolicy, load_model

    details = record.get("policy_details") or {}
    kind = details.get("kind")
    if kind == "model":
        model = _model_file(details["model"], Path(results) if results is not None else None)
        return ModelPolicy(
            load_model(model),
            record["policy"],
            chunk_rows=int(details.get("chunk_rows", 50)),
            source=paths.for_record(model),
        )
    if kind == "random":
        return RandomPolicy(int(details.get("seed", 0)))
    if kind == "heuristic":
        kwargs = {k: details[k] for k in ("orbit_radius_m", "gain", "search_bank_fraction") if k in details}
        camera = (record.get("env_params") or {}).get("camera_max_range_m")
        if camera is not None:  # a controller built for a reduced camera (experiments.beyond.baseline_policy)
            from surveillance_env.aircraft import AircraftParams

            kwargs["aircraft"] = AircraftParams(camera_max_range_m=float(camera))
        return HeuristicLockstep(**kwargs)
    raise ValueError(f"{record.get('policy')!r}: no policy of kind {kind!r} can be flown again")


def read_committed(folder: str | Path) -> tuple[dict[str, Any], Any]:
    """A validation folder's record and episodes."""
    from experiments.validate import read_episodes

    folder = Path(folder)
    record = json.loads((folder / "config.json").read_text())
    return record, read_episodes(folder / paths.EPISODES_CSV)


def fly_again(
    record: dict[str, Any],
    seeds: Sequence[int],
    results: str | Path | None = None,
    report: bool = False,
    label: str = "",
    policy: Any = None,
    steps: int | None = None,
) -> Any:
    """The rows of ``seeds`` as the policy, task and environment of ``record`` fly them now (one torch thread).

    ``policy`` (default :func:`policy_from_record`) is the policy to fly; ``report``: progress lines
    (``steps``: the episodes' length, for them).
    """
    import torch as th

    from experiments.validate import validate_policy

    th.set_num_threads(1)  # as validation runs (part of its fixed conditions)
    if policy is None:
        policy = policy_from_record(record, results)
    if report:
        policy = _Reporting(policy, label or record.get("policy", "?"), len(seeds), steps=steps)
    return validate_policy(
        policy,
        record["task"],
        seeds,
        record.get("n_drones", 2),
        record.get("env_params") or {},
        progress=False,
        coverage=record.get("coverage", False),
        coverage_range_m=record.get("coverage_range_m"),
    )


def _same(a: Any, b: Any) -> bool:
    try:
        fa, fb = float(a), float(b)
    except (TypeError, ValueError):
        return a == b
    return fa == fb or (math.isnan(fa) and math.isnan(fb))


def compare_rows(again: Any, stored: Any) -> tuple[list[int], list[str]]:
    """The seeds of ``again`` whose rows differ from ``stored``'s in any bit, and what differs first in each."""
    a, s = again.set_index("seed"), stored.set_index("seed")
    if list(a.columns) != list(s.columns):
        why = f"columns {list(a.columns)} now, {list(s.columns)} committed"
        return [int(x) for x in a.index], [why]
    differing, details = [], []
    for seed in a.index:
        if seed not in s.index:
            differing.append(int(seed))
            details.append(f"seed {seed}: not in the committed CSV")
            continue
        cols = [c for c in a.columns if not _same(a.at[seed, c], s.at[seed, c])]
        if cols:
            differing.append(int(seed))
            c = cols[0]
            details.append(
                f"seed {seed}: {c} {a.at[seed, c]!r} now, {s.at[seed, c]!r} committed ({len(cols)} column(s))"
            )
    return differing, details


@dataclass(frozen=True)
class Check:
    """The outcome of flying some episodes of a committed validation again (:func:`check_committed`)."""

    folder: str
    seeds: tuple[int, ...]
    differing: tuple[int, ...]
    details: tuple[str, ...] = ()
    wall_s: float = 0.0

    @property
    def ok(self) -> bool:
        return not self.differing

    @property
    def label(self) -> str:
        return label_of(self.folder)

    def line(self) -> str:
        n = len(self.seeds)
        if self.ok:
            return f"{self.label}: {n} sampled episode(s) equal the committed rows ({_duration(self.wall_s)})"
        return (
            f"{self.label}: {len(self.differing)} of {n} sampled episode(s) DIFFER from the committed rows "
            f"({'; '.join(self.details)}) ({_duration(self.wall_s)})"
        )


def check_committed(
    folder: str | Path,
    seeds: Sequence[int] | None = None,
    sample: int = SAMPLE,
    results: str | Path | None = None,
    report: bool = False,
) -> Check:
    """Fly episodes of a committed validation folder again and compare their rows bit for bit with its CSV.

    Parameters
    ----------
    folder : path
        ``results/validation/TASK/POLICY`` (``episodes.csv`` and ``config.json``).
    seeds : sequence of int, optional
        Which episodes (default: :func:`sample_seeds` of the folder's name, ``sample`` of them).
    sample : int
    results : path, optional
        The results folder, where a model path of the record is looked up first.
    report : bool
        Progress lines for long flights (:data:`REPORT_EVERY_S`).
    """
    folder = Path(folder)
    t0 = time.perf_counter()
    record, stored = read_committed(folder)
    if seeds is None:
        seeds = sample_seeds(folder.name, stored["seed"], sample)
    seeds = [int(s) for s in seeds]
    again = fly_again(record, seeds, results, report, label_of(folder), steps=_steps_of(stored))
    differing, details = compare_rows(again, stored)
    return Check(folder.as_posix(), tuple(seeds), tuple(differing), tuple(details), time.perf_counter() - t0)


def revalidate(folder: str | Path, results: str | Path | None = None, report: bool = True) -> Check:
    """Validate a committed folder again on all its seeds, write it (:func:`~experiments.validate.write_validation`).

    Its ``config.json`` is kept where the rows come out the same; returns which rows changed.
    """
    from experiments.validate import write_validation

    folder = Path(folder)
    t0 = time.perf_counter()
    record, stored = read_committed(folder)
    seeds = [int(s) for s in stored["seed"]]
    policy = policy_from_record(record, results)
    again = fly_again(record, seeds, results, report, label_of(folder), policy, _steps_of(stored))
    differing, details = compare_rows(again, stored)
    extra = {k: v for k, v in record.items() if k not in _RECORD_KEYS}
    if record.get("coverage"):
        extra.update(coverage=True, coverage_range_m=record.get("coverage_range_m"))
    write_validation(
        again,
        folder,
        policy,
        record["task"],
        record.get("n_drones", 2),
        record.get("env_params") or {},
        time.perf_counter() - t0,
        extra,
    )
    return Check(folder.as_posix(), tuple(seeds), tuple(differing), tuple(details), time.perf_counter() - t0)


def _steps_of(stored: Any) -> int | None:
    return int(stored["steps"].iloc[0]) if "steps" in stored and len(stored) else None


def _check_cost(folder: Path, k: int | None) -> float:
    """Seconds one job on ``folder`` takes, from its recorded wall time (a model's batches cost as 50 rows)."""
    try:
        record = json.loads((folder / "config.json").read_text())
        wall, episodes, n = float(record["wall_time_s"]), int(record["episodes"]), int(record.get("n_drones", 2))
    except (OSError, KeyError, ValueError, TypeError):
        return 60.0
    if k is None or k >= episodes:
        return wall
    if (record.get("policy_details") or {}).get("kind") == "model":
        chunk = int(record["policy_details"].get("chunk_rows", 50))
        return wall * math.ceil(k * n / chunk) / math.ceil(episodes * n / chunk)
    return wall * k / episodes


# -- progress lines from the workers ------------------------------------------------------------
_SINK: Callable[[str], None] | None = None


def _init_worker(q: Any) -> None:
    global _SINK
    _SINK = q.put


def _say(line: str) -> None:
    (_SINK or _print)(line)


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


class _Reporting:
    """A lockstep policy that says every :data:`REPORT_EVERY_S` how far its episodes are."""

    def __init__(
        self,
        policy: Any,
        label: str,
        episodes: int,
        every_s: float = REPORT_EVERY_S,
        first_s: float | None = None,
        steps: int | None = None,
    ) -> None:
        self.policy, self.label, self.episodes, self.every_s, self.total = policy, label, episodes, every_s, steps
        self.steps = 0
        self.t0 = time.perf_counter()
        # the first line sooner (half the interval), so that every job in flight shows up within the first minute
        self.last = self.t0 - every_s + (every_s / 2 if first_s is None else first_s)

    @property
    def name(self) -> str:
        return self.policy.name

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        self.policy.start(episode_seeds, n_drones)

    def act(self, observation: Any) -> Any:
        self.steps += 1
        now = time.perf_counter()
        if now - self.last >= self.every_s:
            self.last = now
            of = f"/{self.total} ({100 * self.steps / self.total:.0f} %)" if self.total else ""
            _say(
                f"  {self.label}: step {self.steps}{of} of the {self.episodes} episode(s) flying in lockstep, "
                f"{_duration(now - self.t0)}"
            )
        return self.policy.act(observation)

    def describe(self) -> dict[str, Any]:
        return self.policy.describe()

    def __getattr__(self, name: str) -> Any:
        if name == "policy":
            raise AttributeError(name)
        return getattr(self.policy, name)


# -- the jobs of the worker processes -----------------------------------------------------------
@dataclass(frozen=True)
class Outcome:
    """What a job reports: its line, the checks' differing episodes, the files it wrote, or its error."""

    kind: str  # "check", "validation", "figure" or "gif"
    label: str
    line: str
    check: Check | None = None
    written: tuple[str, ...] = ()
    error: str | None = None


def _check_job(folder: str, sample: int, results: str, report: bool) -> Outcome:
    check = check_committed(folder, sample=sample, results=results, report=report)
    return Outcome("check", check.label, check.line(), check)


def _revalidate_job(folder: str, results: str, report: bool) -> Outcome:
    check = revalidate(folder, results, report)
    n = len(check.seeds)
    if check.ok:
        line = f"{check.label}: {n} episodes validated again, equal to the committed rows ({_duration(check.wall_s)})"
    else:
        line = (
            f"{check.label}: {n} episodes validated again, {len(check.differing)} DIFFER from the committed rows "
            f"({'; '.join(check.details[:3])}); episodes.csv rewritten ({_duration(check.wall_s)})"
        )
    return Outcome("check", check.label, line, check)


def _validate_job(
    job: ValidationJob, results: str, seeds: list[int], env_params: dict[str, Any], report: bool, device: str
) -> Outcome:
    line = run_job(job, results, seeds, env_params, report, device)
    return Outcome("validation", f"{job.task}/{job.policy}", line)


def _figure_job(results: str, out: str, preset: str, name: str, env_params: dict[str, Any], report: bool) -> Outcome:
    from experiments import figures

    t0 = time.perf_counter()
    choose = figures._policy_for
    if report:  # the episode figures fly a model for minutes: say how far (this worker's module only)

        def reporting(*args: Any, **kwargs: Any) -> tuple[Any, str]:
            policy, who = choose(*args, **kwargs)
            return _Reporting(policy, f"figure {name}", 1), who

        figures._policy_for = reporting
    try:
        [path] = figures.make_figures(results, out, preset, names=[name], env_params=env_params, progress=False)
    finally:
        figures._policy_for = choose
    return Outcome(
        "figure",
        f"figure {name}",
        f"figure {name}: {path.as_posix()} ({_duration(time.perf_counter() - t0)})",
        written=(str(path),),
    )


def _gif_job(out: str, task: str, seed: int, env_params: dict[str, Any]) -> Outcome:
    t0 = time.perf_counter()
    [path] = episode_gifs(Path(out), [task], seed, env_params, progress=False)
    return Outcome(
        "gif",
        f"{task} GIF",
        f"{task} episode GIF: {path.as_posix()} ({_duration(time.perf_counter() - t0)})",
        written=(str(path),),
    )


def _guarded(fn: Callable[..., Outcome], kind: str, label: str, *args: Any) -> Outcome:
    try:
        return fn(*args)
    except Exception as err:  # reported as a failed job; the others go on
        why = f"{type(err).__name__}: {err}"
        return Outcome(kind, label, f"{label}: FAILED: {why}", error=why)


@dataclass(frozen=True)
class Job:
    kind: str
    label: str
    cost: float  # seconds, for the longest first
    fn: Callable[..., Outcome]
    args: tuple = field(default_factory=tuple)


def run_jobs(todo: Sequence[Job], jobs: int, log: Callable[[str], None] = _print) -> list[Outcome]:
    """Run ``todo`` (the longest first) in ``jobs`` spawned worker processes (in this one for ``jobs <= 1``).

    Logs ``[i/n] line`` as each job finishes and the workers' progress lines as they come.
    """
    global _SINK
    todo = sorted(todo, key=lambda j: -j.cost)
    n, outcomes = len(todo), []

    def finished(outcome: Outcome) -> None:
        outcomes.append(outcome)
        log(f"[{len(outcomes)}/{n}] {outcome.line}")

    if jobs <= 1 or n <= 1:
        before, _SINK = _SINK, log
        try:
            for job in todo:
                finished(_guarded(job.fn, job.kind, job.label, *job.args))
        finally:
            _SINK = before
        return outcomes

    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = mp.get_context("spawn")
    lines = ctx.Queue()

    def drain() -> None:
        while True:
            try:
                log(lines.get_nowait())
            except queue_module.Empty:
                return

    with ProcessPoolExecutor(
        max_workers=min(jobs, n), mp_context=ctx, initializer=_init_worker, initargs=(lines,)
    ) as pool:
        submitted = {pool.submit(_guarded, job.fn, job.kind, job.label, *job.args): job for job in todo}
        pending = set(submitted)
        while pending:
            done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            drain()
            for future in done:
                try:
                    finished(future.result())
                except Exception as err:  # the worker process died (killed, out of memory)
                    job = submitted[future]
                    why = f"{type(err).__name__}: {err}"
                    finished(Outcome(job.kind, job.label, f"{job.label}: FAILED: {why}", error=why))
    time.sleep(0.1)
    drain()
    return outcomes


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

    p = plan(preset, results, tasks, all_, every_folder, retrain)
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
    if untrained:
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
    for folder in p.revalidations:
        todo.append(
            Job(
                "check",
                label_of(folder),
                _check_cost(folder, None),
                _revalidate_job,
                (folder.as_posix(), res, progress),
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
    fig_cost = {"7.2": 70.0, "7.4": 180.0, "5.1": 5.0, "5.2": 5.0}
    for name in fig_names:
        todo.append(
            Job(
                "figure",
                f"figure {name}",
                fig_cost.get(name, 2.0),
                _figure_job,
                (res, figures_out.as_posix(), preset, name, env_params, progress),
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
        recorded = sum(_check_cost(f, None) for f in p.revalidations)
        log(
            f"validating every episode of the {len(p.revalidations)} committed validation folders again, "
            f"{max(jobs, 1)} at a time: their records say {recorded / 60:.0f} min of one core, so about "
            f"{recorded / 60 / max(min(jobs, len(p.revalidations)), 1):.0f} min"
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
    from experiments.seed_figures import SEED_FIGURES

    fig_files = [figures_out / figures.FIGURES[k] for k in fig_names]
    other_presets: dict[str, str] = {}  # the figures drawn from a multi-seed preset's runs
    # the headline first: the presets trained on several seeds; the quick preset's single runs last
    headline = [p for p in seed_presets if p != SINGLE_RUN_PRESET]
    for seed_preset in headline:
        other_presets.update({name: seed_preset for name in SEED_FIGURES.values()})
    if "cpu" in seed_presets:
        other_presets.update({name: "cpu" for name in BEYOND_FIGURES.values()})
    fig_files += [figures_out / name for name in other_presets]
    figures_before = digests(fig_files)
    outcomes = run_jobs(todo, jobs, log)
    failed = [o.line for o in outcomes if o.error]
    checks = [o.check for o in outcomes if o.check is not None]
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
    for seed_preset in [p for p in seed_presets if p != SINGLE_RUN_PRESET]:
        try:
            made += _tables(results, seed_preset, table_names, log)
            tables_dirs.append(f"{tables.tables_out(results, seed_preset).as_posix()}/ (over training seeds)")
        except IncomparableError as err:
            failed.append(f"tables over seeds ({seed_preset}): {err}")
            log(f"tables over seeds ({seed_preset}): error: {err}")
        written += _seed_figures(results, figures_out, seed_preset)
    if "cpu" in seed_presets:
        try:
            beyond_written = _beyond(results, figures_out, "cpu", log)
            made += [p for p in beyond_written if p.suffix == ".md"]
            written += [p for p in beyond_written if p.suffix == ".png"]
            tables_dirs.append(f"{(paths.tables_dir(results) / 'beyond').as_posix()}/ (beyond the thesis)")
        except IncomparableError as err:
            failed.append(f"beyond: {err}")
            log(f"beyond: error: {err}")
    if SINGLE_RUN_PRESET in seed_presets:
        try:
            made += _tables(results, SINGLE_RUN_PRESET, table_names, log)
            tables_dirs.append(f"{tables.tables_out(results, SINGLE_RUN_PRESET).as_posix()}/ (single runs)")
        except IncomparableError as err:
            failed.append(f"tables ({SINGLE_RUN_PRESET}): {err}")
            log(f"tables ({SINGLE_RUN_PRESET}): error: {err}")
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
    except ReportError as err:
        log(f"report: {err}")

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
    log(
        f"reproduced {len(made)} tables, {len(written)} figures and {len(animations)} episode GIFs in {_duration(wall)}"
    )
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
    before = digests(f for n in names for f in tables.table_files(n, out))
    made = tables.make_tables(results, preset, out, names=names)
    record = run_record("compare", preset=preset, results=paths.for_record(results), tables=[t.name for t in made])
    write_config(out, record, outputs_before=before)
    if preset == SINGLE_RUN_PRESET:
        log(f"tables of the {preset} preset's single runs (one training seed per method): {out.as_posix()}/")
        return made
    for table in made:
        for line in table.verdicts:
            log(f"{table.name} ({preset}, over seeds): {line}")
    return made


def _seed_figures(results: Path, figures_out: Path, preset: str) -> list[Path]:
    from experiments.seed_figures import make_seed_figures

    return make_seed_figures(results, figures_out, preset)


def _beyond(results: Path, figures_out: Path, preset: str, log: Callable[[str], None]) -> list[Path]:
    """``python -m experiments beyond``: the studies beyond the thesis (their findings logged)."""
    from experiments import beyond

    out = paths.tables_dir(results) / "beyond"
    studies = list(beyond.STUDIES)
    before = digests(f for study in studies for f in beyond.table_files(study, out))
    written: list[Path] = []
    for study in studies:
        table = beyond.build_study(study, preset, results, "best")
        written += beyond.write_study(table, out)
        written.append(beyond.FIGURES[study](table, figures_out / beyond.FIGURE_NAMES[study]))
        for line in table.findings:
            log(f"beyond, {study}: {line}")
    record = run_record(
        "beyond",
        preset=preset,
        snapshot="best",
        results=paths.for_record(results),
        studies=studies,
        figures=[paths.for_record(p) for p in written if p.suffix == ".png"],
    )
    write_config(out, record, outputs_before=before)
    return written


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
    "compare_rows",
    "episode_gifs",
    "fly_again",
    "label_of",
    "plan",
    "policy_from_record",
    "read_committed",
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
