"""One job pool: jobs run in worker processes, the longest first, with their progress lines.

``reproduce`` hands it its checks, validations, figures and GIFs, and a sweep
its training runs (each a :class:`Job` returning an :class:`Outcome`); a job
that raises is reported as failed and the others go on. Inside a worker,
:func:`say` sends a progress line to the parent, which prints it as it
comes; :class:`Reporting` wraps a lockstep policy so that a long flight says
how far it is.

Two ways of running a job, one scheduler (:func:`run_jobs`):

pooled (the default)
    ``jobs`` spawned worker processes take the jobs in turn.
isolated (``isolated=True``, the sweep's training runs)
    Each job is a child process of its own (``python -m experiments.jobs``),
    in a process session of its own, so that a Ctrl-C at the terminal reaches
    the parent only, which then asks each running job once (SIGINT) to stop:
    a run saves its checkpoint. On Linux a child also gets SIGHUP when the
    parent dies outright (``PR_SET_PDEATHSIG``), which a run takes as the same
    request. A job that stops on request raises :class:`Interrupted`; the
    pool then raises :class:`JobsInterrupted` once every job has stopped.
"""

from __future__ import annotations

import os
import pickle
import queue as queue_module
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: Seconds between a long job's progress lines.
REPORT_EVERY_S = 60.0


def _print(*args: Any) -> None:
    print(*args, flush=True)


# -- progress lines from the workers ------------------------------------------------------------
_SINK: Callable[[str], None] | None = None


def _init_worker(q: Any) -> None:
    global _SINK
    _SINK = q.put


def say(line: str) -> None:
    (_SINK or _print)(line)


def duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


class Reporting:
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
            say(
                f"  {self.label}: step {self.steps}{of} of the {self.episodes} episode(s) flying in lockstep, "
                f"{duration(now - self.t0)}"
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

    kind: str  # "check", "validation", "figure", "gif" or "run"
    label: str
    line: str
    check: Any = None  # the checks of committed folders (a tuple of experiments.committed.Check)
    written: tuple[str, ...] = ()
    error: str | None = None
    value: Any = None  # what the job returns besides (a sweep run: its result)


class Interrupted(Exception):
    """Raised by an isolated job that stopped on request (SIGINT, SIGTERM, SIGHUP) after saving its state."""


class JobsInterrupted(Exception):
    """The pool was stopped by a signal; every isolated job then running was asked to stop and has stopped."""


def guarded(fn: Callable[..., Outcome], kind: str, label: str, *args: Any) -> Outcome:
    try:
        return fn(*args)
    except Interrupted:
        raise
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


def run_jobs(
    todo: Sequence[Job],
    jobs: int,
    log: Callable[[str], None] = _print,
    isolated: bool = False,
    report: Callable[[Job], str] | None = None,
    report_every: float = REPORT_EVERY_S,
) -> list[Outcome]:
    """Run ``todo`` (the longest first; equal costs keep their order) ``jobs`` at a time; returns the outcomes.

    Logs ``[i/n] line`` as each job finishes and the workers' progress lines as
    they come. Pooled (module docstring), ``jobs <= 1`` runs the jobs in this
    process. ``isolated`` runs each job in a child process of its own, and
    logs ``report(job)`` for each running job every ``report_every`` seconds.

    Raises
    ------
    JobsInterrupted
        Isolated only: on SIGINT (or a job's :class:`Interrupted`), once the
        running jobs, each asked once to stop, have stopped.
    """
    todo = sorted(todo, key=lambda j: -j.cost)
    n, outcomes = len(todo), []

    def finished(outcome: Outcome) -> None:
        outcomes.append(outcome)
        log(f"[{len(outcomes)}/{n}] {outcome.line}")

    if isolated:
        _run_isolated(todo, max(jobs, 1), log, finished, report, report_every)
    elif jobs <= 1 or n <= 1:
        _run_here(todo, log, finished)
    else:
        _run_pooled(todo, jobs, log, finished)
    return outcomes


def _run_here(todo: Sequence[Job], log: Callable[[str], None], finished: Callable[[Outcome], None]) -> None:
    global _SINK
    before, _SINK = _SINK, log
    try:
        for job in todo:
            finished(guarded(job.fn, job.kind, job.label, *job.args))
    finally:
        _SINK = before


def _failed(job: Job, why: str) -> Outcome:
    return Outcome(job.kind, job.label, f"{job.label}: FAILED: {why}", error=why)


def _run_pooled(
    todo: Sequence[Job], jobs: int, log: Callable[[str], None], finished: Callable[[Outcome], None]
) -> None:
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
        max_workers=min(jobs, len(todo)), mp_context=ctx, initializer=_init_worker, initargs=(lines,)
    ) as pool:
        submitted = {pool.submit(guarded, job.fn, job.kind, job.label, *job.args): job for job in todo}
        pending = set(submitted)
        while pending:
            done, pending = wait(pending, timeout=1.0, return_when=FIRST_COMPLETED)
            drain()
            for future in done:
                try:
                    finished(future.result())
                except Exception as err:  # the worker process died (killed, out of memory)
                    finished(_failed(submitted[future], f"{type(err).__name__}: {err}"))
    time.sleep(0.1)
    drain()


# -- isolated jobs: a child process each -------------------------------------------------------
#: Exit status of an isolated job that stopped on request (:class:`Interrupted`).
INTERRUPTED_EXIT = 130


def death_signal() -> Callable[[], None] | None:
    """A ``preexec_fn`` that asks Linux to send the child SIGHUP when its parent dies (None elsewhere).

    Resolved here, in the parent: between fork and exec the child only calls it (no import, no lock).
    """
    if not sys.platform.startswith("linux"):
        return None
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return None
    return lambda: prctl(1, int(signal.SIGHUP))  # 1: PR_SET_PDEATHSIG


def _forward(proc: subprocess.Popen, log: Callable[[str], None]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.strip():
            log(line.rstrip("\n"))


def _run_isolated(
    todo: Sequence[Job],
    jobs: int,
    log: Callable[[str], None],
    finished: Callable[[Outcome], None],
    report: Callable[[Job], str] | None,
    report_every: float,
) -> None:
    pending = list(todo)
    running: dict[int, tuple[Job, subprocess.Popen, Path, threading.Thread]] = {}
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    die_with_parent = death_signal()
    last_report = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="jobs-") as tmp:
        try:
            while pending or running:
                while pending and len(running) < jobs:
                    key, job = len(todo) - len(pending), pending.pop(0)
                    job_file, out_file = Path(tmp) / f"{key}.job", Path(tmp) / f"{key}.outcome"
                    job_file.write_bytes(pickle.dumps(job))
                    proc = subprocess.Popen(
                        [sys.executable, "-m", "experiments.jobs", str(job_file), str(out_file)],
                        env=env,
                        stdout=subprocess.PIPE,
                        text=True,
                        start_new_session=True,  # a Ctrl-C at the terminal reaches this process only
                        preexec_fn=die_with_parent,  # a parent killed outright takes its jobs with it
                    )
                    reader = threading.Thread(target=_forward, args=(proc, log), daemon=True)
                    reader.start()
                    running[key] = (job, proc, out_file, reader)
                time.sleep(0.2)
                for key, (job, proc, out_file, reader) in list(running.items()):
                    if proc.poll() is None:
                        continue
                    reader.join(timeout=5)  # its last lines first
                    del running[key]
                    if proc.returncode == INTERRUPTED_EXIT:
                        raise JobsInterrupted
                    if out_file.is_file():
                        finished(pickle.loads(out_file.read_bytes()))
                    else:
                        finished(_failed(job, f"its process ended with exit code {proc.returncode}"))
                if report and running and time.monotonic() - last_report >= report_every:
                    last_report = time.monotonic()
                    for job, *_ in running.values():
                        log(report(job))
        except (KeyboardInterrupt, JobsInterrupted):
            for _, proc, *_ in running.values():
                if proc.poll() is None:
                    proc.send_signal(signal.SIGINT)  # once: a second signal would stop a run before its checkpoint
            for _, proc, *_ in running.values():
                proc.wait()
            raise JobsInterrupted from None


def _child_main(argv: list[str]) -> int:
    """``python -m experiments.jobs JOB-FILE OUTCOME-FILE``: one isolated job; its outcome pickled to the file."""
    job = pickle.loads(Path(argv[0]).read_bytes())
    try:
        outcome = guarded(job.fn, job.kind, job.label, *job.args)
    except (Interrupted, KeyboardInterrupt) as err:
        print(f"{job.label}: {err or 'interrupted'}", file=sys.stderr, flush=True)
        return INTERRUPTED_EXIT
    Path(argv[1]).write_bytes(pickle.dumps(outcome))
    return 0


__all__ = [
    "INTERRUPTED_EXIT",
    "REPORT_EVERY_S",
    "Interrupted",
    "Job",
    "JobsInterrupted",
    "Outcome",
    "Reporting",
    "death_signal",
    "duration",
    "guarded",
    "run_jobs",
    "say",
]

if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from experiments.jobs import _child_main as child_main  # the module's own classes, not __main__'s copies

    sys.exit(child_main(sys.argv[1:]))
