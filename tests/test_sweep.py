"""Sweeps: the grid of runs, trained then validated, skipping what is done and resuming what was interrupted."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path

import pandas as pd
import pytest
from _budgets import SWEEP_RUN as TINY

from experiments import paths
from experiments.options import parse_seeds
from experiments.runs import TrainedRun
from experiments.sweep import RunSpec, plan, progress_line, sweep
from experiments.train import TrainingInterrupted, run_status, train

REPO = Path(__file__).resolve().parents[1]

VALIDATION = (10_000, 10_001)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_plan(results: Path, experiments=("wildfire_dqn_independent",), seeds=(0, 1)) -> list[RunSpec]:
    return plan(experiments, seeds, "cpu", results, overrides=TINY, validation_seeds=VALIDATION)


def test_seed_ranges_and_bad_settings_fail_before_any_run(tmp_path):
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4] and parse_seeds("3,1-2") == [3, 1, 2]
    for bad in ("a-b", "4-2", "-1"):
        with pytest.raises(ValueError):
            parse_seeds(bad)
    with pytest.raises(ValueError, match=r"e\.g\. 10000-10099"):
        parse_seeds("10000:10100")  # one syntax for every command: a Python slice is refused with the equivalent
    with pytest.raises(TypeError, match="unknown experiment setting"):
        plan(["wildfire_dqn_independent"], [0], "cpu", tmp_path, overrides={"batchsize": 3})
    assert not any(tmp_path.iterdir())


def test_sweeps_validate_both_snapshots_of_the_thesis_experiments_and_the_selected_one_beyond(tmp_path):
    thesis, beyond = plan(["wildfire_drqn", "wildfire_dqn_cam100"], [0], "cpu", tmp_path)
    assert thesis.snapshots_to_validate() == beyond.snapshots_to_validate() == ("last",)  # nothing selected
    for spec in (thesis, beyond):
        spec.folder().mkdir(parents=True)
        (spec.folder() / paths.BEST_MODEL_NAME).write_bytes(b"")
    assert thesis.snapshots_to_validate() == ("best", "last") and beyond.snapshots_to_validate() == ("best",)
    chosen = RunSpec("wildfire_dqn_cam100", 0, "cpu", tmp_path.as_posix(), snapshots=("last", "best"))
    assert chosen.snapshots_to_validate() == ("best", "last")
    assert RunSpec.from_dict(json.loads(json.dumps(asdict(chosen)))) == chosen  # as a child process gets it
    with pytest.raises(ValueError, match="snapshots are some of best, last"):
        RunSpec("wildfire_qmix", 0, "cpu", tmp_path.as_posix(), snapshots=("final",))


def test_local_sweep_trains_validates_resumes_and_skips(tmp_path):
    results = tmp_path / "results"
    specs = tiny_plan(results)
    # seed 1 was interrupted mid-way before the sweep: the sweep resumes it from its checkpoint
    with pytest.raises(TrainingInterrupted):
        train(specs[1].config(), 1, specs[1].folder(), progress=False, stop_at_swarm_steps=90)
    assert run_status(specs[1].folder()) == "interrupted"
    lines: list[str] = []
    done = sweep(specs, jobs=2, backend="local", report_every=0.5, log=lines.append)
    assert sorted(r["seed"] for r in done) == [0, 1] and all(r["trained"] for r in done)
    for spec in specs:
        assert run_status(spec.folder()) == "finished"
        for snapshot in paths.SNAPSHOTS:
            name = TrainedRun(spec.experiment, "cpu", spec.seed, snapshot).name
            folder = paths.validation_dir("wildfire", name, results, {"seeds": "10000-10001", "model": "x"})
            (csv,) = folder.parent.glob(f"{name}-*/episodes.csv")  # scratch/, named by what differs
            assert list(pd.read_csv(csv).seed) == list(VALIDATION)
    record = json.loads((specs[1].folder() / "config.json").read_text())
    assert record["resumed"] == [90]
    # the resumed run equals the same run never interrupted
    reference = train(specs[1].config(), 1, tmp_path / "reference", progress=False)
    for name in (paths.TRAINING_LOG, paths.EVALUATIONS_CSV):
        a = pd.read_csv(specs[1].folder() / name).drop(columns="wall_time_s")
        b = pd.read_csv(reference / name).drop(columns="wall_time_s")
        pd.testing.assert_frame_equal(a, b)
    assert any("swarm steps" in line or "trained" in line for line in lines)  # progress lines while running
    # run again: nothing to train, nothing to validate
    stamps = {p: p.stat().st_mtime_ns for p in results.rglob("*") if p.is_file()}
    again: list[str] = []
    done = sweep(specs, jobs=2, backend="local", log=again.append)
    assert not any(r["trained"] for r in done) and "(2 trained already)" in again[0]
    assert not any("validating" in line for line in again)
    assert {p: p.stat().st_mtime_ns for p in results.rglob("*") if p.is_file()} == stamps


def test_ctrl_c_stops_a_sweep_and_every_run_keeps_a_checkpoint(tmp_path):
    results = tmp_path / "results"
    command = [
        sys.executable, "-m", "experiments", "sweep", "wildfire_dqn_independent", "--seeds", "0-1", "--jobs", "2",
        "--results", str(results), "--n-envs", "2", "--episode-steps", "40", "--total-swarm-steps", "500000",
        "--learning-starts", "60", "--eval-every", "none", "--batch-size", "16", "--buffer-size", "2000",
        "--report-every", "1",
    ]  # fmt: skip
    # started as a shell starts a background job (SIGINT ignored) by a parent that blocks it too: the
    # sweep and its runs must hear the Ctrl-C all the same (a test process may carry either state)
    ignoring = (
        "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_IGN); "
        "signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT]); os.execv(sys.executable, sys.argv[1:])"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", ignoring, *command],
        cwd=REPO,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    specs = plan(["wildfire_dqn_independent"], [0, 1], "cpu", results, overrides={
        "n_envs": 2, "episode_steps": 40, "total_swarm_steps": 500000, "learning_starts": 60, "eval_every": None,
        "batch_size": 16, "buffer_size": 2000})  # fmt: skip
    progress = [paths.partial_dir(spec.folder()) / paths.PROGRESS_NAME for spec in specs]
    deadline = time.time() + 420  # both workers import torch and SB3 first: minutes on loaded cores
    while not all(p.exists() for p in progress) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.2)
    assert "swarm steps" in progress_line(specs[0])
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 130 and "Traceback" not in stderr, stderr
    assert "run the same command to resume" in stderr
    for spec in specs:
        assert run_status(spec.folder()) == "interrupted"
        assert (paths.partial_dir(spec.folder()) / paths.CHECKPOINT_NAME).is_file()


def test_ray_backend_writes_the_same_folders_as_the_local_one(tmp_path):
    pytest.importorskip("ray")
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    sweep(tiny_plan(local), jobs=2, backend="local", log=lambda line: None)
    done = sweep(tiny_plan(on_ray), jobs=2, backend="ray", log=lambda line: None)
    assert sorted(r["seed"] for r in done) == [0, 1]
    files = sorted(
        p.relative_to(local).as_posix() for p in local.rglob("*") if p.is_file() and "tensorboard" not in p.parts
    )
    assert files == sorted(
        p.relative_to(on_ray).as_posix() for p in on_ray.rglob("*") if p.is_file() and "tensorboard" not in p.parts
    )
    for name in [f for f in files if f.endswith(".csv")]:
        a, b = pd.read_csv(local / name), pd.read_csv(on_ray / name)
        keep = [c for c in a.columns if c != "wall_time_s"]
        pd.testing.assert_frame_equal(a[keep], b[keep])  # same runs, bit for bit
