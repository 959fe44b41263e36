"""Sweeps: the grid of (experiment, training seed) runs, trained then validated, resumable.

``python -m experiments sweep EXP... --seeds 0-4 --preset cpu --jobs 2`` plans
one run per experiment and seed, then works through them, ``--jobs`` at a
time. Each run (:func:`run_one`) is a whole unit of work:

1. train, unless its folder already holds a finished run: an interrupted
   run resumes from its checkpoint (:func:`experiments.train.train` with
   ``resume=True``), a new one starts, and a checkpoint is saved every
   ``checkpoint_every`` swarm steps;
2. validate its snapshots on the validation seeds, into
   ``results/validation/TASK/EXP__PRESET__seedS_SNAPSHOT/``, unless that
   folder already holds the validation of the same model file: by default
   (:func:`experiments.config.validated_snapshots`) the ``best`` snapshot
   and the ``last`` network for the thesis's experiments, the ``best`` one
   only for the studies beyond it (``--snapshots`` chooses); a run without
   a selected snapshot validates its last network.

So a sweep can be stopped at any moment (Ctrl-C: every run saves a
checkpoint) and the same command picks up where it stopped; a finished
sweep run again does nothing. While it works it prints a line per running
run every ``report_every`` seconds (swarm steps, updates, best evaluation,
ETA), read from the ``progress.json`` each run keeps.

Backends
--------
``local``
    Each run is a job of the one job pool (:func:`experiments.jobs.run_jobs`,
    isolated: a child process of its own that a Ctrl-C asks once to stop and
    that dies with the sweep), ``--jobs`` of them at a time, one CPU core each.
``ray``
    Each run is a Ray task (``pip install -e ".[cluster]"``) that declares
    the CPUs (and GPU) it needs: on a local Ray started for the sweep, or on
    an existing cluster with ``--address`` (e.g. ``ray://head:10001`` or
    ``auto``). The tasks write the same folders as the local backend, so on
    a cluster the results folder must be on storage that every node and the
    machine running the sweep share. At most ``--jobs`` runs are in flight.

Settings changed on top of the preset (``--total-swarm-steps 2000``) apply
to every run of the sweep and, as for ``train``, send them under
``results/scratch/``.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from experiments import paths, storage
from experiments.config import VALIDATION_SEEDS, get_config
from experiments.runs import TrainedRun

BACKENDS = ("local", "ray")
#: Times Ray starts a run's task again after its worker died.
RAY_RETRIES = 2


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep and how to carry it out (plain values: it crosses process and Ray boundaries)."""

    experiment: str
    seed: int
    preset: str
    results: str
    overrides: dict[str, Any] = field(default_factory=dict)
    checkpoint_every: int | None = 50_000
    validation_seeds: tuple[int, ...] = VALIDATION_SEEDS
    device: str | None = None  # None: the preset's
    snapshots: tuple[str, ...] | None = None  # None: the experiment's (validated_snapshots)

    def __post_init__(self) -> None:
        if self.snapshots is not None:
            bad = [s for s in self.snapshots if s not in paths.SNAPSHOTS]
            if bad or not self.snapshots:
                raise ValueError(f"snapshots are some of {', '.join(paths.SNAPSHOTS)}; got {list(self.snapshots)}")

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> RunSpec:
        """The spec of :func:`dataclasses.asdict`'s ``data`` (after a JSON round trip: tuples come back as lists)."""
        snapshots = data.get("snapshots")
        return cls(
            **{
                **data,
                "validation_seeds": tuple(data["validation_seeds"]),
                "snapshots": None if snapshots is None else tuple(snapshots),
            }
        )

    def snapshots_to_validate(self) -> tuple[str, ...]:
        """The snapshots of this run to validate, of those it has (module docstring, step 2)."""
        from experiments.config import validated_snapshots

        wanted = set(self.snapshots or validated_snapshots(self.experiment))
        if "best" in wanted and not (self.folder() / paths.BEST_MODEL_NAME).is_file():
            wanted = (wanted - {"best"}) | {"last"}  # no snapshot was selected: the last network is the run's model
        return tuple(s for s in paths.SNAPSHOTS if s in wanted)

    @property
    def label(self) -> str:
        return f"{self.experiment} seed {self.seed}"

    def config(self) -> Any:
        cfg = get_config(self.experiment, self.preset)
        changes = dict(self.overrides)
        if self.device is not None and self.device != cfg.device:
            changes["device"] = self.device
        return cfg.replace(**changes) if changes else cfg

    def folder(self) -> Path:
        cfg = self.config()
        return paths.run_dir(cfg.name, cfg.preset, self.seed, self.results, cfg.changes_from_preset())


def plan(
    experiments: Sequence[str],
    seeds: Sequence[int],
    preset: str,
    results: str | Path = paths.RESULTS,
    **options: Any,
) -> list[RunSpec]:
    """The sweep's runs, experiment-major; every config is built here, so a bad setting fails before any run."""
    specs = [
        RunSpec(experiment, int(seed), preset, Path(results).as_posix(), **options)
        for experiment in experiments
        for seed in seeds
    ]
    for spec in specs:
        spec.config()  # raises on an unknown experiment or a bad setting
    return specs


# -- one run: train (or resume, or skip), then validate ------------------------------------
def _validated_already(folder: Path, model_file: Path, seeds: tuple[int, ...]) -> bool:
    """Whether ``folder`` holds the validation of this very model file on these seeds."""
    from experiments.lockstep import load_model
    from experiments.options import seeds_text

    if not ((folder / storage.CONFIG_NAME).is_file() and (folder / paths.EPISODES_CSV).is_file()):
        return False
    record = storage.read_record(folder)
    return (
        record.get("seeds") == seeds_text(list(seeds))
        and record.get("model_metadata") == load_model(model_file).metadata
        and record.get("policy_details", {}).get("model") == paths.for_record(model_file)
    )


def validate_run(spec: RunSpec, log: Callable[[str], None] = print) -> dict[str, float]:
    """Validate the run's snapshots (:meth:`RunSpec.snapshots_to_validate`); returns their mean metrics.

    Wildfire validations also record the episodes' coverage (the swarm-size study).
    """
    from experiments.validate import read_episodes, validate_trained, validation_changes

    cfg, folder = spec.config(), spec.folder()
    changes = validation_changes(spec.validation_seeds, cfg.changes_from_preset())
    means = {}
    for snapshot in spec.snapshots_to_validate():
        model_file = folder / (paths.BEST_MODEL_NAME if snapshot == "best" else paths.MODEL_NAME)
        if not model_file.is_file():
            continue
        run = TrainedRun(cfg.name, cfg.preset, spec.seed, snapshot)
        out = run.validation_dir(spec.results, changes)
        if _validated_already(out, model_file, tuple(spec.validation_seeds)):
            means[snapshot] = float(read_episodes(out / paths.EPISODES_CSV).metric.mean())
            continue
        log(f"{spec.label}: validating the {snapshot} snapshot on {len(spec.validation_seeds)} seeds")
        df = validate_trained(
            run,
            spec.results,
            spec.validation_seeds,
            folder=out,
            model_file=model_file,  # a run with changed settings has its folder under scratch/
            progress=False,
            coverage=cfg.task == "wildfire",
        )
        means[snapshot] = float(df.metric.mean())
    return means


def run_one(spec: RunSpec, log: Callable[[str], None] = print) -> dict[str, Any]:
    """Train (resume, or skip if finished) and validate one run; returns what happened."""
    from experiments.train import run_status, train

    folder = spec.folder()
    before = run_status(folder)
    if before != "finished":
        log(f"{spec.label}: {'resuming' if before == 'interrupted' else 'training'} -> {folder.as_posix()}/")
        train(
            spec.config(),
            spec.seed,
            folder,
            progress=False,
            checkpoint_every=spec.checkpoint_every,
            resume=True,
        )
    means = validate_run(spec, log)
    return {"experiment": spec.experiment, "seed": spec.seed, "trained": before != "finished", "validation": means}


# -- progress lines -------------------------------------------------------------------------
def _count(n: int) -> str:
    return f"{n / 1000:.0f}k" if n >= 10_000 else str(n)


def _minutes(seconds: float | None) -> str:
    return "?" if seconds is None else f"{seconds / 60:.0f} min"


def progress_line(spec: RunSpec) -> str:
    """One line on where a run stands, from its folder (finished, or its partial folder's progress.json)."""
    from experiments.train import run_status

    folder = spec.folder()
    status = run_status(folder)
    if status == "finished":
        record = storage.read_record(folder)
        return f"{spec.label}: trained ({record.get('swarm_steps')} swarm steps, {_minutes(record.get('wall_time_s'))})"
    progress = paths.partial_dir(folder) / paths.PROGRESS_NAME
    try:
        p = json.loads(progress.read_text())
    except (OSError, ValueError):
        return f"{spec.label}: {status or 'starting'}"
    best = "-" if p.get("best_eval") is None else f"{p['best_eval']:.0f}"
    return (
        f"{spec.label}: {_count(p['swarm_steps'])}/{_count(p['total_swarm_steps'])} swarm steps, "
        f"{p['updates']} updates, best evaluation {best}, ETA {_minutes(p.get('eta_s'))}"
    )


# -- backends ----------------------------------------------------------------------------------
class SweepInterrupted(Exception):
    """The sweep was stopped by a signal; the interrupted runs hold checkpoints."""


def _run_local(specs: list[RunSpec], jobs: int, report_every: float, log: Callable[[str], None]) -> list[dict]:
    """The runs on the one job pool (:func:`experiments.jobs.run_jobs`), each a child process of its own."""
    from experiments.jobs import Job, JobsInterrupted, run_jobs

    by_label = {spec.label: spec for spec in specs}
    todo = [Job("run", spec.label, 0.0, _run_job, (asdict(spec),)) for spec in specs]  # equal costs: plan order
    try:
        outcomes = run_jobs(
            todo,
            jobs,
            log,
            isolated=True,
            report=lambda job: progress_line(by_label[job.label]),
            report_every=report_every,
        )
    except JobsInterrupted:
        raise SweepInterrupted from None
    failed = [o.label for o in outcomes if o.error]
    if failed:
        raise RuntimeError(f"{len(failed)} run(s) failed: {', '.join(failed)}; run the sweep again to resume them")
    return [o.value for o in outcomes]


def _run_job(spec_dict: dict[str, Any]) -> Any:
    """One run as a job of the pool (in its own process): its outcome line, and its result as the value."""
    from experiments.jobs import Interrupted, Outcome, say
    from experiments.train import TrainingInterrupted

    spec = RunSpec.from_dict(spec_dict)
    try:
        result = run_one(spec, log=say)
    except storage.RunLockedError as err:  # another process writes it: the lock names it
        return Outcome("run", spec.label, f"{spec.label}: skipped: {err}", error="locked")
    except storage.ResultError as err:
        return Outcome("run", spec.label, f"{spec.label}: error: {err}", error=str(err))
    except TrainingInterrupted as err:  # its checkpoint is saved
        raise Interrupted(str(err)) from None
    except KeyboardInterrupt:
        raise Interrupted("validation interrupted: it is redone when the sweep runs again") from None
    line = f"{spec.label}: done, validation {_means(result['validation'])}"
    return Outcome("run", spec.label, line, value=result)


def _means(means: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:.1f}" for k, v in means.items()) or "none"


def _run_ray(
    specs: list[RunSpec],
    jobs: int,
    report_every: float,
    log: Callable[[str], None],
    address: str | None,
    gpus_per_run: float,
) -> list[dict]:
    """Ray tasks, at most ``jobs`` in flight, each declaring 1 CPU (and ``gpus_per_run`` GPUs)."""
    try:
        import ray
    except ImportError:
        raise RuntimeError('the ray backend needs Ray: pip install -e ".[cluster]"') from None
    started_here = not ray.is_initialized()
    if started_here:
        ray.init(address=address, include_dashboard=False, log_to_driver=False)
    # a task whose worker dies (killed, out of memory, node lost) is started again, and resumes from the
    # run's last checkpoint (run_one resumes); RAY_RETRIES times, then the sweep names the run
    remote = ray.remote(num_cpus=1, num_gpus=gpus_per_run, max_retries=RAY_RETRIES)(_ray_task)
    pending, in_flight, done, failed = list(specs), {}, [], []
    last_report = time.monotonic()
    try:
        while pending or in_flight:
            while pending and len(in_flight) < jobs:
                spec = pending.pop(0)
                in_flight[remote.remote(asdict(spec))] = spec
            ready, _ = ray.wait(list(in_flight), num_returns=1, timeout=min(report_every, 1.0))
            for ref in ready:
                spec = in_flight.pop(ref)
                try:
                    result = ray.get(ref)
                except Exception as err:  # the task raised, or its worker died RAY_RETRIES + 1 times
                    failed.append(spec.label)
                    log(f"{spec.label}: failed ({type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''})")
                    continue
                done.append(result)
                log(f"{spec.label}: done, validation {_means(result['validation'])}")
            if in_flight and time.monotonic() - last_report >= report_every:
                last_report = time.monotonic()
                for spec in in_flight.values():
                    log(progress_line(spec))
    except KeyboardInterrupt:
        for ref in in_flight:
            ray.cancel(ref)  # KeyboardInterrupt in the task: the run fails; rerun the sweep to redo it
        raise SweepInterrupted from None
    finally:
        if started_here:
            ray.shutdown()
    if failed:
        raise RuntimeError(f"{len(failed)} run(s) failed: {', '.join(failed)}; run the sweep again to resume them")
    return done


def _ray_task(spec_dict: dict[str, Any]) -> dict[str, Any]:
    os.environ["OMP_NUM_THREADS"] = "1"  # Landlab's threads, for the flood
    spec = RunSpec.from_dict(spec_dict)
    return run_one(spec, log=lambda line: None)


def sweep(
    specs: list[RunSpec],
    jobs: int = 1,
    backend: str = "local",
    address: str | None = None,
    report_every: float = 60.0,
    log: Callable[[str], None] = print,
    gpus_per_run: float = 0.0,
) -> list[dict]:
    """Carry out ``specs`` (module docstring); returns one result per run, in the order they finished.

    Raises
    ------
    SweepInterrupted
        After SIGINT: the runs in progress saved checkpoints; run the sweep again to resume.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if jobs < 1:
        raise ValueError(f"jobs must be >= 1, got {jobs}")
    from experiments.train import run_status

    finished = sum(run_status(spec.folder()) == "finished" for spec in specs)
    log(f"sweep: {len(specs)} runs ({finished} trained already), {jobs} at a time on the {backend} backend")
    main = threading.current_thread() is threading.main_thread()
    previous = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    if main:
        signal.signal(signal.SIGTERM, _terminate)  # SIGTERM stops the sweep as Ctrl-C does
        # Ctrl-C stops the sweep even where it was started with SIGINT ignored or blocked (a process
        # started in the background by a shell, or by one that blocks it), which its runs would inherit
        if previous[signal.SIGINT] in (signal.SIG_IGN, signal.SIG_DFL, None):
            signal.signal(signal.SIGINT, signal.default_int_handler)
        mask = signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT, signal.SIGTERM])
    try:
        if backend == "ray":
            return _run_ray(specs, jobs, report_every, log, address, gpus_per_run)
        return _run_local(specs, jobs, report_every, log)
    finally:
        if main:
            for sig, handler in previous.items():
                signal.signal(sig, handler if handler is not None else signal.SIG_DFL)
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)


def _terminate(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


__all__ = [
    "BACKENDS",
    "RunSpec",
    "SweepInterrupted",
    "plan",
    "progress_line",
    "run_one",
    "sweep",
    "validate_run",
]
