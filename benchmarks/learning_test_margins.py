"""How far the short trainings of ``tests/test_learning_surveillance.py`` land from chance.

For each training seed, trains the three learning-test configurations (DQN on
the wildfire and on the flood, DRQN on the wildfire) with the tests' budget and
evaluates the greedy policy every ``--eval-every`` swarm steps, from the
untrained network (step 0) to the end, on two disjoint seed sets: the tests'
selection seeds and their held-out test seeds. Each evaluation is written as a
row of a CSV (fraction of the random -> heuristic gap closed on both sets), so
the tests' thresholds can be read off the measured distribution: untrained,
last snapshot, and the snapshot a selection on the selection seeds keeps
(:class:`algorithms.callbacks.BestSnapshotCallback`, as the tests do).

    python benchmarks/learning_test_margins.py --seeds 0-4 --out margins.csv

One training takes a few minutes on one core; the CSV grows as runs finish.
"""

from __future__ import annotations

import argparse
import csv
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import torch as th  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
import test_learning_surveillance as lt  # noqa: E402

from algorithms.callbacks import BestSnapshotCallback  # noqa: E402
from algorithms.drqn import DRQN  # noqa: E402
from algorithms.madqn import MultiAgentDQN  # noqa: E402

CASES = {
    "wildfire_dqn": ("wildfire", MultiAgentDQN),
    "flood_dqn": ("flood", MultiAgentDQN),
    "wildfire_drqn": ("wildfire", DRQN),
}


def measure(case: str, seed: int, scale: dict, writer, every: int) -> None:
    """Train one case with one seed; write the gap fractions of every snapshot (step 0 included)."""
    task, algo = CASES[case]
    env = lt.training_env(task, seed)
    kw = dict(trace_length=8) if algo is DRQN else {}
    model = algo(env, net="compact", seed=seed, device="cpu", **kw, **lt.BUDGET)
    greedy = lt.greedy_drqn if algo is DRQN else lt.greedy_dqn
    start = time.perf_counter()

    def fractions(m) -> float:
        steps = m.num_timesteps // lt.N_DRONES
        row = [case, seed, steps]
        for name, seeds in (("select", lt.SELECTION_SEEDS), ("test", lt.HELD_OUT_SEEDS)):
            rand, heur = scale[task][name]
            ours = lt.episode_metrics(task, greedy(m), seeds).mean()
            row.append(round(float((ours - rand) / (heur - rand)), 4))
        row.append(round(time.perf_counter() - start, 1))
        writer.writerow(row)
        print(*row, flush=True)
        return row[3]

    fractions(model)
    model.learn(callback=BestSnapshotCallback(fractions, every))
    env.close()


def _seeds(text: str) -> list[int]:
    lo, _, hi = text.partition("-")
    return list(range(int(lo), int(hi or lo) + 1))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", default="0-4", help="training seeds, e.g. 0-4")
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    parser.add_argument("--eval-every", type=int, default=5000, help="swarm steps between evaluations")
    parser.add_argument("--out", type=Path, default=Path("learning_test_margins.csv"))
    args = parser.parse_args()
    th.set_num_threads(1)

    scale = {}
    for task in ("wildfire", "flood"):
        scale[task] = {
            name: (
                lt.episode_metrics(task, lt.random_actor, seeds).mean(),
                lt.episode_metrics(task, lt.heuristic_actor, seeds).mean(),
            )
            for name, seeds in (("select", lt.SELECTION_SEEDS), ("test", lt.HELD_OUT_SEEDS))
        }
        print(task, {k: tuple(round(float(x), 1) for x in v) for k, v in scale[task].items()}, flush=True)

    new = not args.out.exists()
    with args.out.open("a", newline="") as fh:
        writer = csv.writer(fh)
        if new:
            writer.writerow(["case", "seed", "swarm_steps", "select_fraction", "test_fraction", "elapsed_s"])
        for seed in _seeds(args.seeds):
            for case in args.cases.split(","):
                measure(case, seed, scale, writer, args.eval_every)
                fh.flush()


if __name__ == "__main__":
    main()
