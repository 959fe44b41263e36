"""Collection throughput: swarm steps per second of ``MultiAgentDQN.learn()`` without updates.

Run ``python benchmarks/bench_collection.py`` (about 2 minutes idle; ``--help`` for
options). It prints a Markdown table and rewrites the section of
``results/benchmarks.md`` between ``<!-- collection:start -->`` and
``<!-- collection:end -->``.

For E swarms of N = 2 drones (one :class:`~surveillance_env.SwarmVecEnv` of
E * N sub-environments), each column counts swarm steps (one decision of every
drone of one swarm) per second of wall time:

- **env only**: ``VecEnv.step`` with random actions, the environments' own cost.
- **learn, random actions**: ``learn()`` with ``learning_starts`` beyond the
  budget, so the network is never run: env + replay-buffer writes + SB3's
  bookkeeping (callbacks, episode statistics, exploration schedule).
- **learn, <net> acting**: ``learn()`` with updates switched off and
  epsilon held at 0.1 (its value for the last 30 % of a thesis run), so the
  network picks nine actions in ten: the above + batched policy inference.

Gradient updates are left out on purpose (``benchmarks/bench_algorithms.py``
measures them): the table says what acting costs, the part of a run that
grows with the number of swarm steps rather than of updates. Each measurement
continues a ``learn()`` that already ran a few steps (first-call allocations
are not timed) on episodes longer than the measurement (nor are resets); the
best of ``--repeats`` is kept.
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch as th  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from algorithms.madqn import MultiAgentDQN  # noqa: E402
from benchmarks._report import OtherProcesses, machine, publish  # noqa: E402
from surveillance_env import SwarmVecEnv  # noqa: E402

SECTION = "collection"  # markers <!-- collection:start --> / <!-- collection:end -->
N_DRONES = 2
WARMUP_VEC_STEPS = 4  # VecEnv steps of the untimed first learn() call
ENV_ONLY_FACTOR = 5  # the env alone is fast: time it over more steps, for calls of similar length


def _env(task: str, n_envs: int) -> SwarmVecEnv:
    # Episodes longer than any measurement: steps are timed, resets (bench_env.py) are not.
    return SwarmVecEnv(task, n_envs=n_envs, n_drones=N_DRONES, seed=0, episode_steps=10**9)


def env_only(task: str, n_envs: int, swarm_steps: int, repeats: int) -> float:
    """Swarm steps/s of ``VecEnv.step`` with random actions."""
    env = _env(task, n_envs)
    rng = np.random.default_rng(0)
    vec_steps = max(1, ENV_ONLY_FACTOR * swarm_steps // n_envs)
    best = 0.0
    env.reset()
    for _ in range(repeats):
        actions = rng.integers(0, 2, size=(vec_steps, env.num_envs))
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        best = max(best, vec_steps * n_envs / (time.perf_counter() - start))
    env.close()
    return best


def learn_only(task: str, n_envs: int, swarm_steps: int, repeats: int, net: str | None) -> float:
    """Swarm steps/s of ``learn()`` without updates; ``net=None``: random actions only."""
    env = _env(task, n_envs)
    vec_steps = max(1, swarm_steps // n_envs)
    total = (WARMUP_VEC_STEPS + repeats * vec_steps) * n_envs  # swarm steps over all calls
    if net is None:
        # The network is never run before learning_starts (MultiAgentDQN._sample_action).
        options = dict(net="compact", learning_starts=total + 1)
    else:
        options = dict(net=net, learning_starts=0, exploration_initial_eps=0.1, exploration_final_eps=0.1)
    model = MultiAgentDQN(
        env,
        total_swarm_steps=total,
        train_every=n_envs,  # one rollout per VecEnv step, as in a run with updates
        target_update_every=1024,  # a multiple of every E here (the thesis: 1000)
        batch_size=32,
        buffer_size=max(1000, total * N_DRONES),
        seed=0,
        device="cpu",
        **options,
    )
    model.train = lambda gradient_steps, batch_size=100: None  # collection only
    per_call = vec_steps * env.num_envs  # SB3 timesteps: transitions
    model.learn(total_timesteps=WARMUP_VEC_STEPS * env.num_envs)
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        model.learn(total_timesteps=per_call, reset_num_timesteps=False)
        best = max(best, vec_steps * n_envs / (time.perf_counter() - start))
    env.close()
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="wildfire", choices=["wildfire", "flood"])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 4, 16], help="E values")
    parser.add_argument("--nets", nargs="+", default=["compact", "thesis"], choices=["compact", "thesis"])
    parser.add_argument("--swarm-steps", type=int, default=4000, help="swarm steps per timed learn() call")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per cell; the best is kept")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--no-write", action="store_true", help="print only; leave results/benchmarks.md alone")
    args = parser.parse_args(argv)
    th.set_num_threads(args.threads)

    with OtherProcesses() as others:
        headers = ["E x N", "env only", "learn, random actions"] + [f"learn, {net} net acting" for net in args.nets]
        rows = []
        for n_envs in args.n_envs:
            cells = [
                env_only(args.task, n_envs, args.swarm_steps, args.repeats),
                learn_only(args.task, n_envs, args.swarm_steps, args.repeats, None),
            ]
            cells += [learn_only(args.task, n_envs, args.swarm_steps, args.repeats, net) for net in args.nets]
            rows.append([f"{n_envs} x {N_DRONES}"] + [f"{c:,.0f}" for c in cells])
            print("  " + " | ".join(rows[-1]), flush=True)

    lines = [
        "## Collection throughput",
        "",
        f"`python benchmarks/bench_collection.py`, {datetime.date.today().isoformat()}; {machine()}; "
        f"torch {th.__version__}, {th.get_num_threads()} thread(s); {others.text()} "
        "(where they did, the rates are lower bounds).",
        "",
        f"### Swarm steps per second, {args.task}, N = {N_DRONES} drones, no gradient updates",
        "",
        "| " + " | ".join(headers) + " |",
        "|" + "---|" * len(headers),
    ]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    lines += [
        "",
        "A swarm step is one decision of every drone of one swarm (N transitions in the replay buffer). "
        "*env only*: `SwarmVecEnv.step` with random actions. *learn, random actions*: `MultiAgentDQN.learn()` "
        "before `learning_starts` (the network is not run): env + replay buffer + SB3 bookkeeping. "
        "*learn, net acting*: `learn()` with updates switched off and epsilon held at 0.1, one batched "
        f"forward pass of E x N rows per VecEnv step. Best of {args.repeats} calls of {args.swarm_steps:,} "
        f"swarm steps each ({ENV_ONLY_FACTOR * args.swarm_steps:,} for the env alone), after a warm-up call; "
        "episodes are made longer than the measurement, so environment resets are not timed. "
        "Updates: see the algorithms section.",
    ]
    publish(SECTION, lines, not args.no_write)


if __name__ == "__main__":
    main()
