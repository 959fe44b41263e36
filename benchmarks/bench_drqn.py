"""Benchmarks of the DRQN: update cost on batches of traces, and onboard decision latency.

Run ``python benchmarks/bench_drqn.py`` (``--help`` for options; a few minutes
on 2 CPU cores). It prints Markdown tables and rewrites the section of
``results/benchmarks.md`` between ``<!-- drqn:start -->`` and
``<!-- drqn:end -->``, keeping the rest of the file.

Measured:

- **update**: one gradient step of :class:`algorithms.drqn.DRQN` on a batch of
  ``batch // L`` traces of L steps (``--batch`` 2000 transitions as the
  thesis's DQN: 250 traces of 8, or 100 of 20), sampled from an episode
  buffer of real-shaped observations: online and target networks over the
  L + 1 observations of each trace from a zero state, Double DQN targets,
  masked Huber loss (second half of each trace), backward, clipping, Adam.
  Trace sampling is included; environment stepping is not. Median of
  ``--reps`` after one warm-up step.
- **decision latency**: one drone's observation and LSTM state -> action,
  through the exported ONNX graph (:class:`algorithms.export.OnboardPolicy`,
  onnxruntime, one thread) and through ``DRQN.predict`` (PyTorch, one thread).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from collections.abc import Callable

import numpy as np
import torch as th
from stable_baselines3.common.logger import configure

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from algorithms.drqn import DRQN  # noqa: E402
from algorithms.policies import count_parameters  # noqa: E402
from algorithms.testing.envs import CueMemorySwarmVecEnv  # noqa: E402
from benchmarks._report import OtherProcesses  # noqa: E402
from benchmarks.bench_algorithms import (  # noqa: E402
    THESIS_UPDATES,
    Table,
    _filled_model,
    _machine,
    finish,
    latency_table,
    median_update_seconds,
    torch_threads,
    update_arguments,
)

SECTION = "drqn"  # markers <!-- drqn:start --> / <!-- drqn:end -->


def filled_model(net: str, precision: str, trace_length: int, batch: int, device: str, n_drones: int = 2) -> DRQN:
    """A DRQN on the real observation shapes whose buffer holds episodes of random observations.

    Episodes of 500 steps (shorter than the real 5000, the same for sampling:
    every trace lies inside one) on 4 streams, ``4 * batch`` transitions in all.
    """
    n_envs = 2
    env = CueMemorySwarmVecEnv(n_envs=n_envs, n_drones=n_drones, episode_length=500, seed=0)
    model = DRQN(
        env,
        net=net,
        precision=precision,
        device=device,
        seed=0,
        trace_length=trace_length,
        buffer_size=4 * batch,
        batch_size=batch,
    )
    model.set_logger(configure(folder=None, format_strings=[]))  # train() records to it
    rng = np.random.default_rng(0)
    space = env.observation_space
    n = env.num_envs
    steps = np.zeros(n, dtype=np.int64)
    for _ in range(4 * batch // n):
        obs = {
            "image": (rng.random((n, *space["image"].shape)) < 0.2).astype(np.uint8),
            "features": rng.uniform(-1, 1, (n, *space["features"].shape)).astype(np.float32),
        }
        done = steps == 499
        infos = [{"TimeLimit.truncated": True} if d else {} for d in done]
        model.replay_buffer.add(obs, obs, rng.integers(0, 2, n), rng.normal(size=n), done, infos)
        steps = np.where(done, 0, steps + 1)
    return model


def bench_updates(args: argparse.Namespace) -> Table:
    table = Table(
        f"DRQN update, {args.batch} transitions per batch (device {args.device}, {th.get_num_threads()} torch threads)",
        [
            "net",
            "params (N=2)",
            "trace length L",
            "traces",
            "precision",
            "s / update",
            f"x {THESIS_UPDATES // 1000}k updates (h)",
        ],
    )

    def add_row(name: str, params: int, length: str, traces: str, precision: str, seconds: float) -> None:
        hours = seconds * THESIS_UPDATES / 3600
        table.rows.append([name, f"{params:,}", length, traces, precision, f"{seconds:.3f}", f"{hours:.1f}"])

    for net in args.nets:
        for precision in args.precisions:
            slow = net == "thesis" and precision == "fp32"
            reps = max(1, min(args.reps, args.slow_reps)) if slow else args.reps
            for trace_length in args.trace_lengths:
                model = filled_model(net, precision, trace_length, args.batch, args.device)
                seconds = median_update_seconds(model, args.batch, reps)
                add_row(
                    net,
                    count_parameters(model.q_net),
                    str(trace_length),
                    str(args.batch // trace_length),
                    precision,
                    seconds,
                )
                print(
                    f"  update {net:8s} L={trace_length:2d} {precision}: {seconds:.3f} s (median of {reps})", flush=True
                )
            if args.dqn_baseline:
                # The DQN on the same batch, timed in the same run (and under the same CPU load).
                dqn = _filled_model(net, precision, args.batch, args.device)
                seconds = median_update_seconds(dqn, args.batch, reps)
                add_row(
                    f"{net}, MultiAgentDQN",
                    count_parameters(dqn.q_net),
                    "-",
                    f"{args.batch} transitions",
                    precision,
                    seconds,
                )
                print(f"  update {net:8s} DQN  {precision}: {seconds:.3f} s (median of {reps})", flush=True)
    table.notes.append(
        "Each trace runs L + 1 observations through both networks (the last is the next observation of step L), "
        "so a batch of 2000 transitions costs 2250 (L = 8) or 2100 (L = 20) network evaluations with gradient "
        "and as many without (the DQN: 2000 with gradient and 4000 without, for s and the Double DQN targets on s'); "
        "the DRQN's loss covers the second half of each trace (1000 transitions). "
        "bf16: autocast on the CNN and FC layers, channels-last convolutions; the DRQN's LSTM and output layer in fp32."
    )
    return table


def bench_decision_latency(args: argparse.Namespace) -> Table:
    def make_model(net: str) -> DRQN:
        env = CueMemorySwarmVecEnv(n_envs=1, n_drones=2, seed=0)
        return DRQN(env, net=net, device="cpu", seed=0, buffer_size=1000, batch_size=64)

    def torch_decider(model: DRQN, obs: dict) -> Callable[[], None]:
        carried: list = [None]  # the LSTM state from the previous call, as onboard

        def decide() -> None:
            _, carried[0] = model.predict(obs, carried[0], deterministic=True)

        return decide

    return latency_table(
        "DRQN per-decision latency, one drone with its LSTM state, one CPU thread",
        args,
        make_model,
        torch_decider,
        ", the state carried from call to call",
    )


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = update_arguments(__doc__, "transitions per update: batch // L traces")
    parser.add_argument("--trace-lengths", nargs="+", type=int, default=[8, 20], help="L (thesis: 8 and 20)")
    parser.add_argument("--no-latency", action="store_true", help="skip the decision-latency table")
    parser.add_argument("--no-dqn-baseline", dest="dqn_baseline", action="store_false", help="skip the DQN rows")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    with torch_threads(args.threads), OtherProcesses() as others:
        machine = _machine()
        tables = [bench_updates(args)]
        if not args.no_latency:
            tables.append(bench_decision_latency(args))
    extra = (
        f" While it ran, {others.text()}; where that is more than a few tenths of a core, the times are upper bounds."
    )
    finish(SECTION, "DRQN", "bench_drqn.py", machine, tables, write=not args.no_write, extra=extra)


if __name__ == "__main__":
    main()
