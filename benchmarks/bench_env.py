"""Environment speed: swarm steps per second, cost per extra drone, reset times.

Run: ``python benchmarks/bench_env.py`` (about 2 minutes). Prints a table and
writes the ``env`` section of results/benchmarks.md. Steps/s count swarm
steps (one decision of every drone) including the cell updates, through the
PettingZoo ``step`` (dict API) and through ``step_swarm`` (the array path the
VecEnv adapter uses), one environment, one process.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from surveillance_env import SurveillanceEnv  # noqa: E402

try:
    from benchmarks._report import git_commit, machine, write_section
except ImportError:  # run as a script from the benchmarks folder
    from _report import git_commit, machine, write_section  # type: ignore[no-redef]


def steps_per_second(task: str, n: int, steps: int, api: str, repeats: int = 3) -> float:
    env = SurveillanceEnv(task, n_drones=n)
    rng = np.random.default_rng(0)
    actions = rng.integers(0, 2, size=(steps, n))
    agents = env.possible_agents
    best = 0.0
    for r in range(repeats):
        env.reset(seed=r)
        if api == "dict":
            dicts = [dict(zip(agents, a.tolist())) for a in actions]
            t0 = time.perf_counter()
            for d in dicts:
                env.step(d)
        else:
            t0 = time.perf_counter()
            for a in actions:
                env.step_swarm(a)
        best = max(best, steps / (time.perf_counter() - t0))
    return best


def reset_seconds(task: str, repeats: int) -> float:
    env = SurveillanceEnv(task, n_drones=2)
    env.reset(seed=0)
    times = []
    for s in range(repeats):
        t0 = time.perf_counter()
        env.reset(seed=s + 1)
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=5000, help="swarm steps per timing (a wildfire episode)")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args()
    load_start = os.getloadavg()[0]
    rows = []
    for task in ("wildfire", "flood"):
        steps = args.steps if task == "wildfire" else 2 * args.steps
        per_n = {}
        for n in (2, 5, 10):
            d = steps_per_second(task, n, steps, "dict")
            a = steps_per_second(task, n, steps, "array")
            per_n[n] = (d, a)
            rows.append((task, n, d, a))
            print(f"{task:8s} N={n:2d}: {d:9.0f} steps/s (PettingZoo dict API), {a:9.0f} steps/s (array path)", flush=True)
        extra_us = (1 / per_n[10][0] - 1 / per_n[2][0]) / 8 * 1e6
        rows.append((task, "extra", extra_us, (1 / per_n[10][1] - 1 / per_n[2][1]) / 8 * 1e6))
        print(f"{task:8s} cost per extra drone: {extra_us:.1f} us/step (dict API)", flush=True)
    resets = {t: reset_seconds(t, 20 if t == "wildfire" else 10) for t in ("wildfire", "flood")}
    for t, s in resets.items():
        print(f"{t:8s} reset: {s * 1e3:.1f} ms (median)")
    lines = [
        "## Environments (`benchmarks/bench_env.py`)",
        "",
        f"Commit `{git_commit()}`, {machine()}, one environment in one process, OMP_NUM_THREADS=1; "
        f"load average {load_start:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
        "(above 0 means other jobs shared the cores: read the speeds as lower bounds).",
        "Swarm steps per second including cell updates (best of 3 runs of "
        f"{args.steps} wildfire / {2 * args.steps} flood steps, random actions).",
        "",
        "| task | drones | steps/s, PettingZoo `step` | steps/s, `step_swarm` (VecEnv path) |",
        "|---|---|---|---|",
    ]
    for task, n, d, a in rows:
        if n == "extra":
            lines.append(f"| {task} | each extra drone | {d:.1f} us/step | {a:.1f} us/step |")
        else:
            lines.append(f"| {task} | {n} | {d:,.0f} | {a:,.0f} |")
    lines += [
        "",
        "| task | reset (median) |",
        "|---|---|",
        f"| wildfire (fuel map + 20 spin-up fire updates) | {resets['wildfire'] * 1e3:.1f} ms |",
        f"| flood (terrain + 50 years of erosion + flow set-up) | {resets['flood'] * 1e3:.1f} ms |",
        "",
        "Targets (10x the 2019 code's ~2,500 steps/s with 2 drones and ~0.2 ms per extra drone): "
        "wildfire >= 25,000 steps/s, flood >= 20,000 steps/s, flood reset <= 0.3 s, "
        "<= 20 us per extra drone.",
    ]
    if not args.no_write:
        print("wrote", write_section("env", "\n".join(lines)))


if __name__ == "__main__":
    main()
