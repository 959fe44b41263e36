"""Environment speed: swarm steps per second, cost per drone, reset times.

Run: ``python benchmarks/bench_env.py`` (about 3 minutes). Prints tables and
writes the ``env`` and ``env_drones`` sections of results/benchmarks.md
(``--part speed`` or ``--part drones`` for one of them). Steps/s count swarm
steps (one decision of every drone) including the cell updates, through the
PettingZoo ``step`` (dict API) and through ``step_swarm`` (the array path the
VecEnv adapter uses), one environment, one process; and per swarm of a
:func:`~surveillance_env.rollout.rollout` of 100 swarms in lockstep (what
validation flies: :class:`~surveillance_env.env.LockstepSwarms` steps them in
one compiled call between cell updates).

The cost per drone: ``step_swarm`` timed for N = 2, 5, 10, 50, 200 drones and
fitted as ``a + b N + c N (N - 1) / 2`` (a fixed cost per swarm step, a cost
per drone: its kinematics, camera and reward lookups, and a cost per pair of
drones: the relative features and the proximity term).
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numba  # noqa: E402
import numpy as np  # noqa: E402

from surveillance_env import SurveillanceEnv, _kernels  # noqa: E402

try:
    from benchmarks._report import OtherProcesses, git_commit, machine, write_section
except ImportError:  # run as a script from the benchmarks folder
    from _report import OtherProcesses, git_commit, machine, write_section  # type: ignore[no-redef]

#: Swarms of the lockstep column (a validation's 100 episodes).
LOCKSTEP_SWARMS = 100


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


def lockstep_steps_per_second(task: str, n: int, steps: int, swarms: int = LOCKSTEP_SWARMS, repeats: int = 2) -> float:
    """Swarm steps per second of a rollout of ``swarms`` swarms in lockstep (random actions made before), counted
    per swarm, from the end of the resets to the end of the episodes."""
    from surveillance_env.rollout import rollout

    class Replay:
        name = "random"

        def start(self, episode_seeds: object, n_drones: int) -> None:
            self.left = iter(np.random.default_rng(0).integers(0, 2, size=(steps, swarms * n)))

        def act(self, observation: object) -> np.ndarray:
            return next(self.left)

    marks: dict[str, float] = {}

    def mark(step: int, envs: object, last: bool) -> None:
        marks["start" if step == 0 else "end"] = time.perf_counter()

    envs = [SurveillanceEnv(task, n_drones=n, episode_steps=steps) for _ in range(swarms)]
    best = 0.0
    for r in range(repeats):
        rollout(envs, Replay(), list(range(r * swarms, (r + 1) * swarms)), hooks=[mark])
        best = max(best, steps * swarms / (marks["end"] - marks["start"]))
    return best


DRONE_COUNTS = (2, 5, 10, 50, 200)
TARGET_N50_US = 300.0  # the budget for one swarm step of 50 drones


def swarm_step_us(task: str, n: int, steps: int, repeats: int = 3, threaded: bool = False) -> tuple[float, float]:
    """Time of one ``step_swarm`` of N drones, us, its share of a cell update included.

    Every step is timed on its own (random actions). Returns (typical, fastest): the
    median plain step plus 1 / update_every of the median step with a cell update, and
    the same with the fastest steps. On a shared machine some steps lose their core (or
    share it with a busy hyperthread sibling): the median is what a run under that load
    gets, the fastest is close to the cost on a machine of one's own. ``threaded``: the
    world's default from ``PARALLEL_MIN_DRONES`` drones on (the faster of the one-thread
    and the threaded kernels, chosen by timing both now and then); else one thread.
    """
    env = SurveillanceEnv(task, n_drones=n, episode_steps=steps + 1)
    env.world.parallel = None if threaded else False
    every = env.world.update_every
    actions = np.random.default_rng(0).integers(0, 2, size=(steps, n))
    env.reset_swarm(seed=0)
    env.step_swarm(actions[0])  # load the compiled kernels
    plain, update = [], []
    clock = time.perf_counter
    for r in range(repeats):
        env.reset_swarm(seed=r)
        for t, a in enumerate(actions, start=1):
            t0 = clock()
            env.step_swarm(a)
            (update if t % every == 0 else plain).append(clock() - t0)

    def cost(stat) -> float:
        return float(stat(plain) * (every - 1) / every + stat(update) / every) * 1e6

    return cost(np.median), cost(np.min)


def fit_scaling(counts: list[int], us: list[float]) -> tuple[float, float, float]:
    """(a us, b us per drone, c us per pair) of ``a + b N + c N (N - 1) / 2``, least squares in relative error."""
    n = np.asarray(counts, dtype=float)
    t = np.asarray(us)
    design = np.column_stack([np.ones_like(n), n, n * (n - 1) / 2]) / t[:, None]
    coef, *_ = np.linalg.lstsq(design, np.ones_like(t), rcond=None)
    return float(coef[0]), float(coef[1]), float(coef[2])


def _fit_text(fit: tuple[float, float, float]) -> str:
    a, b, c = fit
    return f"{a:.0f} us + {b:.2f} us N + {c * 1e3:.0f} ns N(N-1)/2"


def per_drone_section(steps: int, commit: str) -> str:
    with OtherProcesses() as others:
        threads = numba.get_num_threads()
        big = [n for n in DRONE_COUNTS if n >= _kernels.PARALLEL_MIN_DRONES]
        rows, threaded = [], {}
        for task in ("wildfire", "flood"):
            typical, fastest = [], []
            for n in DRONE_COUNTS:
                k = steps if n <= 10 else (2000 if n <= 50 else 500)  # fewer steps for the large swarms
                med, low = swarm_step_us(task, n, k)
                typical.append(med)
                fastest.append(low)
                print(f"{task:8s} N={n:3d}: {med:8.1f} us per swarm step (median), {low:8.1f} (fastest)", flush=True)
                if n in big:
                    threaded[task, n] = swarm_step_us(task, n, k, threaded=True)
                    print(f"{task:8s} N={n:3d}, {threads} threads: {threaded[task, n][0]:8.1f} us (median)", flush=True)
            fits = fit_scaling(list(DRONE_COUNTS), typical), fit_scaling(list(DRONE_COUNTS), fastest)
            rows.append((task, typical, fastest, fits))
            print(f"{task:8s} ~ {_fit_text(fits[0])} (median); {_fit_text(fits[1])} (fastest)", flush=True)
    lines = [
        "## Environments: cost per drone (`benchmarks/bench_env.py --part drones`)",
        "",
        f"Commit `{commit}`, {machine()}, one environment in one process, OMP_NUM_THREADS=1; "
        f"{others.text()} (where they did, the medians are upper bounds).",
        "Microseconds per swarm step through `step_swarm` (the VecEnv path), random actions, every "
        "step timed on its own over 3 runs of 5000 steps (2000 for N = 50, 500 for N = 200): the "
        "median plain step plus 1/25 (wildfire) or 1/100 (flood) of the median step with a cell "
        "update, and in brackets the same with the fastest steps (those that had the core to "
        "themselves: close to the cost on an idle machine). One thread: the one-thread kernels; "
        f"{threads} threads: what a world of {_kernels.PARALLEL_MIN_DRONES} or more drones does by "
        f"default, the faster of the one-thread kernels and the kernels on {threads} of numba's threads "
        "(`NUMBA_NUM_THREADS`), which it times now and then (the same values bit for bit).",
        "",
        "| task | threads | " + " | ".join(f"N = {n}" for n in DRONE_COUNTS) + " |",
        "|---|---|" + "---|" * len(DRONE_COUNTS),
    ]
    for task, typical, fastest, _ in rows:
        cells = [f"{t:,.0f} ({f:,.0f}) us" for t, f in zip(typical, fastest)]
        lines.append(f"| {task} | 1 | " + " | ".join(cells) + " |")
        cells = [
            f"{threaded[task, n][0]:,.0f} ({threaded[task, n][1]:,.0f}) us" if n in big else "-" for n in DRONE_COUNTS
        ]
        lines.append(f"| {task} | {threads} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "| task | fit a + b N + c N(N-1)/2, medians | same, fastest steps | us per drone, N = 2 / 10 / 50 / 200 |",
        "|---|---|---|---|",
    ]
    for task, typical, _, fits in rows:
        per = " / ".join(f"{typical[DRONE_COUNTS.index(n)] / n:.1f}" for n in (2, 10, 50, 200))
        lines.append(f"| {task} | {_fit_text(fits[0])} | {_fit_text(fits[1])} | {per} |")
    n50 = DRONE_COUNTS.index(50)
    lines += [
        "",
        f"Target: one swarm step of 50 drones <= {TARGET_N50_US:.0f} us; measured with {threads} threads "
        + ", ".join(
            f"{task} {threaded[task, 50][0]:.0f} us median ({threaded[task, 50][1]:.0f} fastest)" for task, *_ in rows
        )
        + "; with one thread "
        + ", ".join(f"{task} {typical[n50]:.0f} us ({fastest[n50]:.0f})" for task, typical, fastest, _ in rows)
        + ". The fit is of the one-thread times. "
        "a is the fixed cost of a step (Python, the compiled call, the cell updates' share: the flood's "
        "solver is the larger); b the kinematics, the camera (1,200 map reads: a vectorised pass of "
        "cell indices, then the reads) and the reward lookups of one drone (r1: the least of 100 sums along its row of per-column distances); c one visit of an "
        "unordered pair, which computes both drones' features of each other (two `atan2`, one "
        "`sqrt`, one `exp`), bit for bit what one visit per ordered pair gave.",
    ]
    return "\n".join(lines)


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
    ap.add_argument(
        "--part",
        choices=("all", "speed", "drones"),
        default="all",
        help="speed: the steps/s and reset table; drones: the cost per drone",
    )
    args = ap.parse_args()
    commit = git_commit()  # before the first section is written: the tree is then no longer the commit's
    if args.part in ("all", "drones"):
        section = per_drone_section(args.steps, commit)
        if not args.no_write:
            print("wrote", write_section("env_drones", section))
    if args.part == "drones":
        return
    rows = []
    with OtherProcesses() as others:
        for task in ("wildfire", "flood"):
            steps = args.steps if task == "wildfire" else 2 * args.steps
            per_n = {}
            for n in (2, 5, 10):
                d = steps_per_second(task, n, steps, "dict")
                a = steps_per_second(task, n, steps, "array")
                lk = lockstep_steps_per_second(task, n, steps // 5)
                per_n[n] = (d, a, lk)
                rows.append((task, n, d, a, lk))
                print(
                    f"{task:8s} N={n:2d}: {d:9.0f} steps/s (PettingZoo dict API), {a:9.0f} steps/s (array path), "
                    f"{lk:9.0f} per swarm of {LOCKSTEP_SWARMS} in lockstep",
                    flush=True,
                )
            extra = [(1 / per_n[10][k] - 1 / per_n[2][k]) / 8 * 1e6 for k in range(3)]
            rows.append((task, "extra", *extra))
            print(f"{task:8s} cost per extra drone: {extra[0]:.1f} us/step (dict API)", flush=True)
        resets = {t: reset_seconds(t, 20 if t == "wildfire" else 10) for t in ("wildfire", "flood")}
    for t, s in resets.items():
        print(f"{t:8s} reset: {s * 1e3:.1f} ms (median)")
    lines = [
        "## Environments (`benchmarks/bench_env.py`)",
        "",
        f"Commit `{commit}`, {machine()}, one process, OMP_NUM_THREADS=1; {others.text()} "
        "(read the speeds as lower bounds where they did).",
        "Swarm steps per second including cell updates: one environment (best of 3 runs of "
        f"{args.steps} wildfire / {2 * args.steps} flood steps, random actions), and per swarm of a rollout of "
        f"{LOCKSTEP_SWARMS} swarms in lockstep (best of 2 runs of a fifth of those steps; the policy hands out "
        "random actions made before; the resets not timed).",
        "",
        "| task | drones | steps/s, PettingZoo `step` | steps/s, `step_swarm` (VecEnv path) "
        f"| steps/s per swarm, {LOCKSTEP_SWARMS} in lockstep (validation's path) |",
        "|---|---|---|---|---|",
    ]
    for task, n, d, a, lk in rows:
        if n == "extra":
            lines.append(f"| {task} | each extra drone | {d:.1f} us/step | {a:.1f} us/step | {lk:.1f} us/step |")
        else:
            lines.append(f"| {task} | {n} | {d:,.0f} | {a:,.0f} | {lk:,.0f} |")
    lines += [
        "",
        "| task | reset (median) |",
        "|---|---|",
        f"| wildfire (fuel map + 20 spin-up fire updates) | {resets['wildfire'] * 1e3:.1f} ms |",
        f"| flood (thesis terrain: noise + 100 erosion steps + flow set-up) | {resets['flood'] * 1e3:.1f} ms |",
        "",
        "Targets (10x the 2019 code's ~2,500 steps/s with 2 drones and ~0.2 ms per extra drone): "
        "wildfire >= 25,000 steps/s, flood >= 20,000 steps/s, flood reset <= 0.3 s, "
        "<= 20 us per extra drone.",
    ]
    if not args.no_write:
        print("wrote", write_section("env", "\n".join(lines)))


if __name__ == "__main__":
    main()
