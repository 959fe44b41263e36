"""Validation with certified float32 actions against the float64 path: seconds, ratio, fallback share, same bytes.

Run ``python benchmarks/bench_validation.py`` (``--help`` for options; with
the default 100 episodes about 10 minutes on 2 CPU cores, most of it the
float64 runs). For a committed wildfire model and a committed flood model it
validates the same episodes three times in one process, one thread each:
with :class:`experiments.lockstep.ModelPolicy`'s default (float32 with a
certified gap, :mod:`experiments.certify`, and float64 for the rest), with
every row through the float64 network (``certified=False``), and with the
default again; the certified time is the mean of its two runs, so that the
order favours neither path. Every kernel is compiled and loaded before the
first run, and the episodes' cells are recorded before it by flying the
hand-written controller once (:func:`experiments.validate.cell_replay`): every
timed run flies them from the replay, as every validation after a process's
first does. It writes the three ``episodes.csv`` files, compares their bytes,
and rewrites the ``validation`` section of ``results/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from benchmarks._report import OtherProcesses, git_commit, machine, publish  # noqa: E402

DEFAULT_MODELS = (
    "results/training/wildfire_dqn_independent/cpu_seed0/best.zip",
    "results/training/flood_dqn/cpu_seed0/best.zip",
)


def validate_both(path: pathlib.Path, episodes: int) -> dict:
    """Validate ``path``'s model certified, in float64, and certified again (the mean of the two counts)."""
    import torch as th

    from experiments import paths
    from experiments.lockstep import HeuristicLockstep, ModelPolicy, load_model
    from experiments.validate import VALIDATION_SEEDS, validate_policy, write_validation

    th.set_num_threads(1)
    model = load_model(path)
    task = model.metadata["task"]
    n = int(model.metadata.get("n_drones", 2))
    params = dict(model.metadata.get("env_params") or {})
    seeds = list(VALIDATION_SEEDS[:episodes])
    out: dict = {"model": path.relative_to(ROOT).as_posix() if path.is_relative_to(ROOT) else path.name}
    for certified in (True, False):  # compile and load every kernel first: no run pays for it
        warm_up = ModelPolicy(model, "warm-up", certified=certified)
        validate_policy(warm_up, task, seeds[:1], n, dict(params, episode_steps=20), progress=False)
    # the episodes' cells recorded once (the replay every validation keeps): every timed run flies them from it
    validate_policy(HeuristicLockstep(), task, seeds, n, params, progress=False)
    with tempfile.TemporaryDirectory() as scratch:
        files, seconds, other = {}, {"certified": [], "float64": []}, {}
        for k, label in enumerate(("certified", "float64", "certified")):
            policy = ModelPolicy(model, "bench", certified=label == "certified")
            with OtherProcesses() as others:
                t0 = time.perf_counter()
                df = validate_policy(policy, task, seeds, n, params, progress=False)
                seconds[label].append(time.perf_counter() - t0)
            other[f"{label} {k}"] = others.cores()
            folder = pathlib.Path(scratch) / f"{label}{k}"
            write_validation(df, folder, policy, task, n, params, seconds[label][-1])
            files[f"{label}{k}"] = (folder / paths.EPISODES_CSV).read_bytes()
            if policy.certificate is not None:
                cert = policy.certificate
                out["fallback"] = 1 - cert.rows_certified / cert.rows_seen
                out["rows"] = cert.rows_seen
        out["same bytes"] = len(set(files.values())) == 1
    out["float64"] = seconds["float64"][0]
    out["certified runs"] = seconds["certified"]
    out["certified"] = sum(seconds["certified"]) / 2
    busy = [c for c in other.values() if c is not None]
    out["other"] = (
        f"other processes used at most {max(busy):.2f} of {os.cpu_count()} cores on average during a run"
        if busy
        else "the CPU used by other processes could not be read"
    )
    out["task"] = task
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("models", nargs="*", type=pathlib.Path, default=[ROOT / m for m in DEFAULT_MODELS])
    parser.add_argument("--episodes", type=int, default=100, help="validation episodes per model (100: all)")
    parser.add_argument("--print", action="store_true", help="print the section without writing it")
    args = parser.parse_args(argv)
    if not 1 <= args.episodes <= 100:
        parser.error("--episodes must be between 1 and 100")
    results = [validate_both(path.resolve(), args.episodes) for path in args.models]
    lines = [
        "## Validation: certified float32 actions vs float64 (`benchmarks/bench_validation.py`)",
        "",
        f"Commit {git_commit()}, {machine()}, one thread; {args.episodes} validation episode(s) per model, "
        "in one process: certified, float64, certified again (the certified time is the mean of the two; "
        "every kernel compiled and loaded before, the episodes' cells recorded before in the cell replay).",
        "",
        "| model | task | float64 s | certified s (two runs) | speed-up | rows to float64 | same episodes.csv bytes |",
        "|---|---|---:|---:|---:|---:|---|",
    ]
    for r in results:
        runs = " and ".join(f"{s:.1f}" for s in r["certified runs"])
        lines.append(
            f"| `{r['model']}` | {r['task']} | {r['float64']:.1f} | {r['certified']:.1f} ({runs}) "
            f"| {r['float64'] / r['certified']:.2f}x | {r['fallback']:.2%} of {r['rows']:,} | {r['same bytes']} |"
        )
    lines += ["", "While they ran: " + "; ".join(f"{r['task']}: {r['other']}" for r in results) + "."]
    publish("validation", lines, not args.print)
    return 0 if all(r["same bytes"] for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
