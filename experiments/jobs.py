"""One job pool: jobs run in spawned worker processes, the longest first, with their progress lines.

``reproduce`` hands it its checks, validations, figures and GIFs (each a
:class:`Job` returning an :class:`Outcome`); a job that raises is reported as
failed and the others go on. Inside a worker, :func:`say` sends a progress
line to the parent, which prints it as it comes; :class:`Reporting` wraps a
lockstep policy so that a long flight says how far it is.
"""

from __future__ import annotations

import queue as queue_module
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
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

    kind: str  # "check", "validation", "figure" or "gif"
    label: str
    line: str
    check: Any = None  # a check of a committed folder (experiments.committed.Check)
    written: tuple[str, ...] = ()
    error: str | None = None


def guarded(fn: Callable[..., Outcome], kind: str, label: str, *args: Any) -> Outcome:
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
                finished(guarded(job.fn, job.kind, job.label, *job.args))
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
        submitted = {pool.submit(guarded, job.fn, job.kind, job.label, *job.args): job for job in todo}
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


__all__ = ["REPORT_EVERY_S", "Job", "Outcome", "Reporting", "duration", "guarded", "run_jobs", "say"]
