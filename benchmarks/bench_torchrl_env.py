"""Collection cost of the TorchRL environment against SwarmVecEnv: swarm steps per second, side by side.

Run ``python benchmarks/bench_torchrl_env.py`` (about a minute idle; needs
``pip install -e ".[benchmarl]"``). It prints a Markdown table and rewrites the
section of ``results/benchmarks.md`` between ``<!-- torchrl_env:start -->``
and ``<!-- torchrl_env:end -->``.

For E swarms of N = 2 drones and random actions, each column counts swarm
steps (one decision of every drone of one swarm) per second of wall time:

- **SwarmVecEnv**: ``VecEnv.step`` of :class:`~surveillance_env.SwarmVecEnv`
  (the SB3 path of this package's own algorithms);
- **SwarmTorchEnv**: ``step_and_maybe_reset`` of
  :class:`~surveillance_env.torchrl_env.SwarmTorchEnv`, what TorchRL's
  collectors (hence BenchMARL) call once per step: the observation, reward
  and done tensordicts of all E swarms, and the carried-over root;
- **ratio**: SwarmVecEnv's rate over SwarmTorchEnv's (the cost of a swarm
  step in TorchRL, in SwarmVecEnv's);
- **global state**: both with the swarms' global states (``global_state=True``:
  QMIX, centralized critics) or both without (IPPO, independent learners);
- **PettingZooWrapper** (E = 1 only): TorchRL's generic wrapper of the
  PettingZoo environment, one swarm per call, for reference.

Episodes are longer than the measurement (resets are not timed); the best of
``--repeats`` is kept; both environments are measured in the same run.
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
import torch  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from benchmarks._report import OtherProcesses, git_commit, machine, publish  # noqa: E402
from surveillance_env import SurveillanceEnv, SwarmVecEnv  # noqa: E402
from surveillance_env.torchrl_env import GROUP, SwarmTorchEnv  # noqa: E402

SECTION = "torchrl_env"
N_DRONES = 2
LONG = 10**9  # episode steps: no reset inside a measurement


def vec_rate(task: str, n_envs: int, steps: int, repeats: int, state: bool) -> float:
    env = SwarmVecEnv(task, n_envs=n_envs, n_drones=N_DRONES, seed=0, episode_steps=LONG, global_state=state)
    env.reset()
    actions = np.random.default_rng(0).integers(0, 2, size=(steps, env.num_envs))
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        best = max(best, steps * n_envs / (time.perf_counter() - start))
    return best


def torch_rate(task: str, n_envs: int, steps: int, repeats: int, state: bool) -> float:
    env = SwarmTorchEnv(task, n_envs=n_envs, n_drones=N_DRONES, seed=0, episode_steps=LONG, global_state=state)
    td = env.reset()
    actions = torch.from_numpy(np.random.default_rng(0).integers(0, 2, size=(steps, n_envs, N_DRONES)))
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for a in actions:
            td.set((GROUP, "action"), a)
            _, td = env.step_and_maybe_reset(td)
        best = max(best, steps * n_envs / (time.perf_counter() - start))
    return best


def pettingzoo_rate(task: str, steps: int, repeats: int) -> float:
    from torchrl.envs import PettingZooWrapper

    env = PettingZooWrapper(SurveillanceEnv(task, n_drones=N_DRONES, episode_steps=LONG), use_mask=True)
    td = env.reset()
    best = 0.0
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(steps):
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        best = max(best, steps / (time.perf_counter() - start))
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=["wildfire", "flood"], choices=["wildfire", "flood"])
    parser.add_argument("--n-envs", type=int, nargs="+", default=[1, 4, 16], help="E values")
    parser.add_argument("--swarm-steps", type=int, default=4000, help="swarm steps per timed call")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per cell; the best is kept")
    parser.add_argument("--no-write", action="store_true", help="print only; leave results/benchmarks.md alone")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)

    rows = []
    with OtherProcesses() as other:
        for task in args.tasks:
            for n_envs in args.n_envs:
                steps = max(1, args.swarm_steps // n_envs)
                for state in (False, True):
                    vec = vec_rate(task, n_envs, steps, args.repeats, state)
                    tor = torch_rate(task, n_envs, steps, args.repeats, state)
                    pz = f"{pettingzoo_rate(task, min(steps, 500), args.repeats):,.0f}" if n_envs == 1 and state else ""
                    cells = [task, f"{n_envs} x {N_DRONES}", "yes" if state else "no", f"{vec:,.0f}", f"{tor:,.0f}"]
                    rows.append([*cells, f"{vec / tor:.2f}", pz])
                    print("  " + " | ".join(rows[-1]), flush=True)
    lines = [
        "## TorchRL environment (BenchMARL's collection)",
        "",
        f"`python benchmarks/bench_torchrl_env.py`, {datetime.date.today()}; {machine()}; commit {git_commit()}; "
        f"torch {torch.__version__}; {other.text()}.",
        "",
        "| task | E x N | global state | SwarmVecEnv (swarm steps/s) | SwarmTorchEnv (swarm steps/s) | ratio | "
        "PettingZooWrapper |",
        "|---|---|---|---:|---:|---:|---:|",
        *["| " + " | ".join(r) + " |" for r in rows],
        "",
        "Random actions, one torch thread, the best of "
        f"{args.repeats} timed calls of {args.swarm_steps} swarm steps; ratio: the cost of a swarm step in "
        "SwarmTorchEnv in units of SwarmVecEnv's (the goal for BenchMARL's collection: at most 2). TorchRL's step "
        "costs a fixed part per call (specs, the next-step tensordict), which E swarms share.",
    ]
    publish(SECTION, lines, write=not args.no_write)


if __name__ == "__main__":
    main()
