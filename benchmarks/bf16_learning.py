"""Does bf16 autocast (+ channels-last) learn as well as fp32?

Run ``python benchmarks/bf16_learning.py`` (about 10 minutes on 2 CPU cores;
``--help`` for options). It prints Markdown tables and rewrites the section of
``results/benchmarks.md`` between ``<!-- bf16:start -->`` and ``<!-- bf16:end -->``.

``precision="bf16"`` runs the Q-network's convolutions and fully connected
layers under :func:`torch.autocast` with bfloat16 (8 bits of mantissa instead
of 23) and channels-last convolutions; weights, optimizer state, loss and TD
targets stay fp32 (:mod:`algorithms.policies`). On a CPU with bf16
instructions (AVX512-BF16 or AMX) an update gets faster (~1.7x for the compact
net at batch 128 on a 2-core AMD EPYC with AVX512-BF16); the question here is
whether the rounding costs learning. Both precisions train :class:`~algorithms.madqn.MultiAgentDQN`
(compact net) on the same task, seeds and budget, the one used by
``tests/test_learning_surveillance.py``: wildfire episodes of 300 steps,
4 swarms x 2 drones, 30k swarm steps, batches of 128 every 8 swarm steps.

Reported per run: the final greedy policy's mean episode metric (sum over
steps and drones of r1 + r2 + r3 + r4) on held-out seeds, next to a seeded
random and the heuristic policy on the same seeds; the learning curve (mean
metric of the epsilon-greedy training episodes, per stretch of the budget);
training wall time. Seeds of the same precision differ much more than a
precision effect would need to be seen: compare the means with the spread.
"""

from __future__ import annotations

import argparse
import datetime
import os
import pathlib
import sys
import time
from typing import Any

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch as th  # noqa: E402
from stable_baselines3.common.callbacks import BaseCallback  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from algorithms.madqn import MultiAgentDQN  # noqa: E402
from benchmarks._report import OtherProcesses, machine, publish  # noqa: E402
from experiments.lockstep import RandomPolicy  # noqa: E402
from surveillance_env import HeuristicPolicy, SurveillanceEnv, SwarmVecEnv  # noqa: E402
from surveillance_env.rollout import rollout  # noqa: E402

SECTION = "bf16"  # markers <!-- bf16:start --> / <!-- bf16:end -->
TASK = "wildfire"
N_DRONES = 2
N_ENVS = 4
EPISODE_STEPS = 300
PRECISIONS = ("fp32", "bf16")
HELD_OUT_SEEDS = tuple(range(900, 908))  # never a training episode (training seeds start at 0..)
#: The learning test's schedule (tests/test_learning_surveillance.py), in swarm steps.
BUDGET: dict[str, Any] = {  # = tests/_budgets.py LEARNING
    **dict(zip(("total_swarm_steps", "learning_starts", "train_every"), (30_000, 1000, 8))),
    **dict(zip(("target_update_every", "batch_size", "buffer_size"), (100, 128, 50_000))),
    **dict(exploration_fraction=0.5, exploration_final_eps=0.05, learning_rate=1e-3),
}


class EpisodeMetrics(BaseCallback):
    """Collects ``(swarm steps so far, episode metric)`` of every finished training episode."""

    def __init__(self) -> None:
        super().__init__()
        self.episodes: list[tuple[int, float]] = []

    def _on_step(self) -> bool:
        for k, info in enumerate(self.locals["infos"]):
            if "episode" in info and k % N_DRONES == 0:  # every drone of a swarm carries its metric
                self.episodes.append((self.model.swarm_steps, float(info["episode"]["metric"])))
        return True


def greedy_metrics(policy, seeds=HELD_OUT_SEEDS) -> np.ndarray:
    """Episode metric per seed of ``policy`` (lockstep, SB3 ``predict`` flown greedily, or a function), all seeds in lockstep."""
    envs = [SurveillanceEnv(TASK, n_drones=N_DRONES, episode_steps=EPISODE_STEPS) for _ in seeds]
    metrics = rollout(envs, policy, list(seeds)).metrics
    for env in envs:
        env.close()
    return metrics


def baselines() -> dict[str, float]:
    return {
        "random": float(greedy_metrics(RandomPolicy(seed=0)).mean()),
        "heuristic": float(greedy_metrics(HeuristicPolicy()).mean()),
    }


def train_once(seed: int, precision: str, budget: dict[str, Any]) -> dict[str, Any]:
    env = SwarmVecEnv(TASK, n_envs=N_ENVS, n_drones=N_DRONES, seed=seed, episode_steps=EPISODE_STEPS)
    model = MultiAgentDQN(env, net="compact", precision=precision, seed=seed, device="cpu", **budget)
    log = EpisodeMetrics()
    start = time.perf_counter()
    model.learn(callback=log)
    seconds = time.perf_counter() - start
    final = greedy_metrics(model).mean()
    env.close()
    return {"final": float(final), "episodes": log.episodes, "seconds": seconds, "updates": model._n_updates}


def curve(episodes: list[tuple[int, float]], total: int, n_bins: int) -> list[float]:
    """Mean metric of the training episodes that ended in each of ``n_bins`` equal stretches."""
    edges = np.linspace(0, total, n_bins + 1)
    steps = np.array([s for s, _ in episodes])
    metrics = np.array([m for _, m in episodes])
    out = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (steps > lo) & (steps <= hi)
        out.append(float(metrics[inside].mean()) if inside.any() else float("nan"))
    return out


def bf16_hardware() -> str:
    flags: set[str] = set()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
                break
    except OSError:
        return "CPU flags unknown"
    found = [f for f in ("amx_bf16", "avx512_bf16") if f in flags]
    return "CPU has " + ", ".join(found) if found else "no bf16 instructions on this CPU (emulated: slow)"


def _fmt(x: float) -> str:
    return f"{x:.1f}" if np.isfinite(x) else "-"  # "-": no training episode ended in that stretch


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--swarm-steps", type=int, default=BUDGET["total_swarm_steps"])
    parser.add_argument("--bins", type=int, default=5, help="stretches of the learning curve")
    parser.add_argument("--no-write", action="store_true", help="print only; leave results/benchmarks.md alone")
    args = parser.parse_args(argv)
    th.set_num_threads(1)
    budget = {**BUDGET, "total_swarm_steps": args.swarm_steps}

    ref = baselines()
    runs: dict[tuple[int, str], dict[str, Any]] = {}
    with OtherProcesses() as others:
        for seed in args.seeds:
            for precision in PRECISIONS:  # alternate, so that a change of machine load hits both alike
                run = runs[seed, precision] = train_once(seed, precision, budget)
                print(
                    f"  seed {seed} {precision}: final {run['final']:.1f}, {run['seconds']:.0f} s, "
                    f"{run['updates']} updates",
                    flush=True,
                )

    gap = ref["heuristic"] - ref["random"]
    same_as_test = " (the learning test's budget)" if budget == BUDGET else ""
    lines = [
        "## bf16 autocast vs fp32: learning",
        "",
        f"`python benchmarks/bf16_learning.py`, {datetime.date.today().isoformat()}; {machine()}; "
        f"{bf16_hardware()}; torch {th.__version__}, 1 thread; {others.text()}.",
        "",
        f"MultiAgentDQN, compact net, {TASK} episodes of {EPISODE_STEPS} steps, {N_ENVS} swarms x {N_DRONES} "
        f"drones, {args.swarm_steps:,} swarm steps, batch {budget['batch_size']} every {budget['train_every']} "
        f"swarm steps, target copy every {budget['target_update_every']}{same_as_test}. "
        f"Greedy metric: mean over the {len(HELD_OUT_SEEDS)} held-out seeds {HELD_OUT_SEEDS[0]}..{HELD_OUT_SEEDS[-1]}; "
        f"there the random policy scores {ref['random']:.1f} and the heuristic {ref['heuristic']:.1f}. "
        "*Gap closed*: (trained - random) / (heuristic - random).",
        "",
        "### Final greedy policy",
        "",
        "| seed | fp32 metric | bf16 metric | fp32 gap closed | bf16 gap closed | fp32 train (s) | bf16 train (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for seed in args.seeds:
        a, b = runs[seed, "fp32"], runs[seed, "bf16"]
        lines.append(
            f"| {seed} | {a['final']:.1f} | {b['final']:.1f} | {(a['final'] - ref['random']) / gap:.2f} | "
            f"{(b['final'] - ref['random']) / gap:.2f} | {a['seconds']:.0f} | {b['seconds']:.0f} |"
        )
    finals = {p: np.array([runs[s, p]["final"] for s in args.seeds]) for p in PRECISIONS}
    times = {p: np.array([runs[s, p]["seconds"] for s in args.seeds]) for p in PRECISIONS}
    spread = {p: finals[p].std(ddof=1) if finals[p].size > 1 else 0.0 for p in PRECISIONS}
    closed = {p: (finals[p].mean() - ref["random"]) / gap for p in PRECISIONS}
    lines.append(
        f"| mean (std) | {finals['fp32'].mean():.1f} ({spread['fp32']:.1f}) | "
        f"{finals['bf16'].mean():.1f} ({spread['bf16']:.1f}) | {closed['fp32']:.2f} | {closed['bf16']:.2f} | "
        f"{times['fp32'].mean():.0f} | {times['bf16'].mean():.0f} |"
    )
    bins = args.bins
    edges = np.linspace(0, args.swarm_steps, bins + 1).astype(int)
    curves = {(s, p): curve(runs[s, p]["episodes"], args.swarm_steps, bins) for s in args.seeds for p in PRECISIONS}
    lines += [
        "",
        "### Learning curve: mean metric of the training episodes (epsilon-greedy) ending in each stretch",
        "",
        "| swarm steps | " + " | ".join(f"fp32 s{s} | bf16 s{s}" for s in args.seeds) + " | fp32 mean | bf16 mean |",
        "|" + "---|" * (1 + 2 * len(args.seeds) + 2),
    ]
    for i in range(bins):
        cells = []
        for s in args.seeds:
            cells += [_fmt(curves[s, p][i]) for p in PRECISIONS]
        for p in PRECISIONS:
            values = [curves[s, p][i] for s in args.seeds if np.isfinite(curves[s, p][i])]
            cells.append(_fmt(float(np.mean(values)) if values else float("nan")))
        lines.append(f"| {edges[i]:,}-{edges[i + 1]:,} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "Epsilon falls from 1 to 0.05 over the first half, so the early stretches mostly measure exploration. "
        "Each run is deterministic given its seed and precision on one machine; fp32 and bf16 runs of one seed "
        "share the environments and the first random steps and part ways at the first update.",
    ]
    publish(SECTION, lines, not args.no_write)


if __name__ == "__main__":
    main()
