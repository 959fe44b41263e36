"""Benchmarks of the learning algorithms: update cost and onboard decision latency.

Run ``python benchmarks/bench_algorithms.py`` (``--help`` for options). It prints
Markdown tables and rewrites the section of ``results/benchmarks.md`` between
``<!-- algorithms:start -->`` and ``<!-- algorithms:end -->``; the rest of that
file belongs to other benchmarks and is kept as it is.

Measured:

- **update**: one gradient step of :class:`algorithms.MultiAgentDQN` (Double
  DQN targets, Huber loss, Adam) on a batch of transitions sampled from its
  replay buffer, for each network and precision; median of ``--reps`` after
  one warm-up step. A thesis run makes 30k of them.
- **decision latency**: one drone's observation -> action through
  :class:`algorithms.export.OnboardPolicy` (onnxruntime, one thread), and
  through ``MultiAgentDQN.predict`` (PyTorch, one thread) for comparison;
  median over ``--decisions`` calls.

Each benchmark is a function ``(args) -> Table`` listed in :data:`BENCHMARKS`;
other algorithms add theirs there.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import os
import pathlib
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from algorithms.export import OnboardPolicy, export_onnx  # noqa: E402
from algorithms.madqn import MultiAgentDQN  # noqa: E402
from algorithms.policies import NET_NAMES, PRECISIONS, count_parameters  # noqa: E402
from algorithms.testing.envs import CorridorSwarmVecEnv  # noqa: E402
from benchmarks._report import OtherProcesses, cpu_name, write_section  # noqa: E402

SECTION = "algorithms"  # markers <!-- algorithms:start --> / <!-- algorithms:end -->
THESIS_UPDATES = 30_000  # 3e6 swarm steps / train every 100


@dataclass
class Table:
    title: str
    headers: list[str]
    rows: list[list[str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def markdown(self) -> str:
        lines = [f"### {self.title}", "", "| " + " | ".join(self.headers) + " |", "|" + "---|" * len(self.headers)]
        lines += ["| " + " | ".join(row) + " |" for row in self.rows]
        if self.notes:
            lines += ["", *self.notes]
        return "\n".join(lines)


@contextlib.contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    old = th.get_num_threads()
    if n:
        th.set_num_threads(n)
    try:
        yield
    finally:
        th.set_num_threads(old)


def _sync(device: th.device) -> None:
    if device.type == "cuda":
        th.cuda.synchronize()


def median_update_seconds(model, batch: int, reps: int) -> float:
    """Median wall time of ``reps`` single updates on ``batch`` transitions, after one warm-up update."""
    model.train(gradient_steps=1, batch_size=batch)  # warm-up (allocations, kernels)
    times = []
    for _ in range(reps):
        _sync(model.device)
        start = time.perf_counter()
        model.train(gradient_steps=1, batch_size=batch)
        _sync(model.device)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def latency_table(
    title: str,
    args: argparse.Namespace,
    make_model: Callable[[str], MultiAgentDQN],
    torch_decider: Callable[[MultiAgentDQN, dict], Callable[[], object]],
    note: str,
) -> Table:
    """Per-decision latency of one drone's observation, ONNX Runtime against PyTorch, one thread.

    ``make_model(net)`` builds the model, ``torch_decider(model, obs)`` returns the PyTorch call to time;
    each call is timed ``args.decisions`` times after 20 warm-up calls (median, ms).
    """
    table = Table(title, ["net", "ONNX Runtime (ms)", "PyTorch predict (ms)"])
    rng = np.random.default_rng(1)
    with tempfile.TemporaryDirectory() as tmp, torch_threads(1):
        for net in args.nets:
            model = make_model(net)
            policy = OnboardPolicy(export_onnx(model, pathlib.Path(tmp) / f"{net}.onnx"), num_threads=1)
            image = (rng.random((1, 30, 40)) < 0.2).astype(np.uint8)
            features = rng.uniform(-1, 1, 5).astype(np.float32)
            obs = {"image": image[None], "features": features[None]}
            deciders = {
                "onnx": lambda p=policy, i=image, f=features: p.act(i, f),
                "torch": torch_decider(model, obs),
            }
            timings = {}
            for name, decide in deciders.items():
                for _ in range(20):
                    decide()
                samples = []
                for _ in range(args.decisions):
                    start = time.perf_counter()
                    decide()
                    samples.append(time.perf_counter() - start)
                timings[name] = 1e3 * statistics.median(samples)
            table.rows.append([net, f"{timings['onnx']:.3f}", f"{timings['torch']:.3f}"])
            print(f"  latency {net:8s}: onnx {timings['onnx']:.3f} ms, torch {timings['torch']:.3f} ms", flush=True)
    table.notes.append(
        f"Median of {args.decisions} calls after 20 warm-up calls{note}; the drone decides at 10 Hz (100 ms budget)."
    )
    return table


def finish(
    section: str, heading: str, script: str, machine: str, tables: list[Table], write: bool, extra: str = ""
) -> None:
    """Print the section's Markdown and, when ``write``, store it in results/benchmarks.md."""
    body = "\n\n".join(
        [
            f"## {heading}",
            f"`python benchmarks/{script}`, {datetime.date.today().isoformat()}; {machine}.{extra}",
            *(t.markdown() for t in tables),
        ]
    )
    print()
    print(body)
    if write:
        path = write_section(section, body)
        print(f"\nwrote the {section!r} section of {path.relative_to(ROOT)}")


def _filled_model(net: str, precision: str, batch: int, device: str, n_drones: int = 2) -> MultiAgentDQN:
    """A model on the real observation shapes with ``2 * batch`` random transitions in its buffer."""
    env = CorridorSwarmVecEnv(n_envs=4, n_drones=n_drones, seed=0)
    model = MultiAgentDQN(
        env, net=net, precision=precision, device=device, seed=0, buffer_size=2 * batch, batch_size=batch
    )
    model.set_logger(configure(folder=None, format_strings=[]))  # train() records to it
    rng = np.random.default_rng(0)
    space = env.observation_space
    n = env.num_envs

    def obs() -> dict[str, np.ndarray]:
        return {
            "image": (rng.random((n, *space["image"].shape)) < 0.2).astype(np.uint8),
            "features": rng.uniform(-1, 1, (n, *space["features"].shape)).astype(np.float32),
        }

    for _ in range(2 * batch // n):
        model.replay_buffer.add(obs(), obs(), rng.integers(0, 2, n), rng.normal(size=n), np.zeros(n), [{}] * n)
    return model


def bench_dqn_updates(args: argparse.Namespace) -> Table:
    table = Table(
        f"MultiAgentDQN update, batch {args.batch} (device {args.device}, {th.get_num_threads()} torch threads)",
        ["net", "params (N=2)", "precision", "s / update", f"x {THESIS_UPDATES // 1000}k updates (h)"],
    )
    for net in args.nets:
        for precision in args.precisions:
            model = _filled_model(net, precision, args.batch, args.device)
            reps = (
                args.reps if not (net == "thesis" and precision == "fp32") else max(1, min(args.reps, args.slow_reps))
            )
            seconds = median_update_seconds(model, args.batch, reps)
            table.rows.append(
                [
                    net,
                    f"{count_parameters(model.q_net):,}",
                    precision,
                    f"{seconds:.3f}",
                    f"{seconds * THESIS_UPDATES / 3600:.1f}",
                ]
            )
            print(f"  update {net:8s} {precision}: {seconds:.3f} s (median of {reps})", flush=True)
    table.notes.append(
        "One update = Double DQN targets (online and target forward on s'), forward and backward on s, "
        "gradient clipping, Adam; replay sampling included. Environment stepping not included."
    )
    return table


def bench_decision_latency(args: argparse.Namespace) -> Table:
    return latency_table(
        "Per-decision latency, one drone, one CPU thread",
        args,
        lambda net: _filled_model(net, "fp32", 64, "cpu"),
        lambda model, obs: lambda: model.predict(obs, deterministic=True),
        "",
    )


#: Benchmarks run in order; each returns one table of the section.
BENCHMARKS: list[Callable[[argparse.Namespace], Table]] = [bench_dqn_updates, bench_decision_latency]


def _machine() -> str:
    """The CPU (:func:`benchmarks._report.cpu_name`), its cores and torch's version."""
    return f"{cpu_name()}, {os.cpu_count()} cores; torch {th.__version__}"


def update_arguments(doc: str, batch_help: str) -> argparse.ArgumentParser:
    """The options the update and latency benchmarks share (nets, precisions, batch, repetitions, threads)."""
    parser = argparse.ArgumentParser(
        description=doc.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    parser.add_argument("--nets", nargs="+", default=list(NET_NAMES), choices=NET_NAMES)
    parser.add_argument("--precisions", nargs="+", default=list(PRECISIONS), choices=PRECISIONS)
    parser.add_argument("--batch", type=int, default=2000, help=batch_help)
    parser.add_argument("--reps", type=int, default=5, help="timed updates per case")
    parser.add_argument("--slow-reps", type=int, default=2, help="timed updates for thesis/fp32 (~10 s each on 2 CPUs)")
    parser.add_argument("--decisions", type=int, default=300, help="timed decisions per net")
    parser.add_argument("--threads", type=int, default=None, help="torch threads for the updates (default: torch's)")
    parser.add_argument("--device", default="cpu", help="torch device for the updates")
    parser.add_argument("--no-write", action="store_true", help="print only")
    return parser


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    return update_arguments(__doc__, "transitions per update (thesis: 2000)").parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    with torch_threads(args.threads), OtherProcesses() as others:
        machine = _machine()
        tables = [bench(args) for bench in BENCHMARKS]
    extra = (
        f" While it ran, {others.text()}; where that is more than a few tenths of a core, the times are upper bounds."
    )
    finish(SECTION, "Algorithms", "bench_algorithms.py", machine, tables, write=not args.no_write, extra=extra)


if __name__ == "__main__":
    main()
