"""Faults that must neither lose nor silently change a result: two writers, kills, damaged files, a full disk.

Each test provokes one fault the way a user (or a machine) would and asserts that the results on disk
stay whole and the command says what happened in one line (:mod:`experiments.storage`).
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from _budgets import TINY
from _results import write_episodes

from experiments import paths, storage
from experiments.cli import main
from experiments.committed import restamp
from experiments.sweep import plan
from experiments.train import run_status
from experiments.validate import read_episodes

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "results" / "validation"
ENV = {**os.environ, "OMP_NUM_THREADS": "1"}


def train_args(out: Path, *extra: str) -> list[str]:
    return ["train", "wildfire_dqn_independent", "--preset", "cpu", "--out", str(out), *TINY,
            "--eval-every", "80", "--eval-episodes", "1", "--no-progress", "--no-tensorboard", *extra]  # fmt: skip


def one_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


def no_duplicated_rows(run: Path) -> None:
    for name, key in ((paths.TRAINING_LOG, ["swarm_steps", "env"]), (paths.EVALUATIONS_CSV, ["swarm_steps"])):
        df = pd.read_csv(run / name)
        key = [k for k in key if k in df.columns]
        assert len(df) and not df.duplicated(subset=key).any(), f"{name} has rows twice"


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state not in ("Z", "X")  # a zombie has ended


# -- two writers ---------------------------------------------------------------------------------
def test_a_second_writer_of_a_run_stops_at_once_naming_the_first_then_trains_once_it_is_gone(tmp_path, capsys):
    out = tmp_path / "run"
    with storage.RunLock(out, "training run"):
        started = time.monotonic()
        assert main(train_args(out)) == 1
        assert time.monotonic() - started < 30
    line = one_line(capsys.readouterr().err)
    assert f"is being written by PID {os.getpid()}" in line and "wait for it" in line
    assert not out.exists() and not paths.partial_dir(out).exists()
    assert main(train_args(out)) == 0
    assert run_status(out) == "finished" and not storage.lock_path(out).exists()
    no_duplicated_rows(out)


def test_two_identical_train_commands_at_once_leave_one_finished_run_with_every_row_once(tmp_path):
    out = tmp_path / "run"
    command = [sys.executable, "-m", "experiments", *train_args(out)]
    procs = [
        subprocess.Popen(command, cwd=REPO, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]
    results = [(p.wait(timeout=600), p.stderr.read()) for p in procs]
    codes = sorted(code for code, _ in results)
    # the loser either found the folder locked (1) or, started late, found it finished (2)
    assert codes in ([0, 1], [0, 2]), results
    loser = next(err for code, err in results if code != 0)
    assert "is being written by PID" in one_line(loser) or "holds a finished run" in one_line(loser)
    assert run_status(out) == "finished" and not paths.partial_dir(out).exists()
    no_duplicated_rows(out)


def test_a_lock_is_released_by_the_system_when_its_holder_is_killed(tmp_path):
    folder = tmp_path / "run"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nfrom experiments.storage import RunLock\n"
         "RunLock(sys.argv[1]).acquire(); print('held', flush=True); time.sleep(600)", str(folder)],
        cwd=REPO, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert holder.stdout.readline().strip() == "held"
    with pytest.raises(storage.RunLockedError, match=f"PID {holder.pid} on "):
        storage.RunLock(folder).acquire()
    holder.kill()
    holder.wait()
    with storage.RunLock(folder):  # kill -9 left the file, not the lock
        pass
    assert not storage.lock_path(folder).exists()


def test_a_locked_folders_hint_offers_a_resume_only_where_a_checkpoint_exists(tmp_path):
    with storage.RunLock(tmp_path / "train", "training run", resumable=True):
        with pytest.raises(storage.RunLockedError, match="its checkpoint lets the training run resume"):
            storage.RunLock(tmp_path / "train", "training run", resumable=True).acquire()
    with storage.RunLock(tmp_path / "benchmarl", "BenchMARL run"):
        with pytest.raises(storage.RunLockedError) as exc:
            storage.RunLock(tmp_path / "benchmarl", "BenchMARL run").acquire()
    assert "checkpoint" not in str(exc.value) and "the BenchMARL run then starts again" in str(exc.value)


@pytest.mark.slow
def test_a_sweep_killed_outright_takes_its_run_down_with_a_checkpoint_and_a_rerun_finishes_it(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    settings = {"n_envs": 2, "episode_steps": 40, "total_swarm_steps": 4000, "learning_starts": 60,
                "eval_every": 1000, "eval_episodes": 1, "batch_size": 16, "buffer_size": 2000}  # fmt: skip
    options = [f"--{k.replace('_', '-')}={v}" for k, v in settings.items()]
    command = [sys.executable, "-m", "experiments", "sweep", "wildfire_dqn_independent", "--seeds", "0",
               "--results", str(results), "--n-seeds", "1", "--episode-steps", "40", "--report-every", "1",
               *options]  # fmt: skip
    (spec,) = plan(["wildfire_dqn_independent"], [0], "cpu", results, overrides=settings)
    folder = spec.folder()
    sweep = subprocess.Popen(command, cwd=REPO, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    progress = paths.partial_dir(folder) / paths.PROGRESS_NAME
    deadline = time.time() + 420  # the child imports torch and SB3 first: minutes on loaded cores
    while not progress.exists() and time.time() < deadline and sweep.poll() is None:
        time.sleep(0.2)
    child = storage.RunLock(folder).holder()["pid"]
    sweep.kill()  # SIGKILL: the sweep cannot ask its run to stop
    sweep.wait()
    deadline = time.time() + 300
    while alive(child) and time.time() < deadline:
        time.sleep(0.2)
    assert not alive(child), "the run outlived its sweep"
    assert run_status(folder) == "interrupted"
    assert (paths.partial_dir(folder) / paths.CHECKPOINT_NAME).is_file()
    rerun = subprocess.run(command, cwd=REPO, env=ENV, capture_output=True, text=True, timeout=900)
    assert rerun.returncode == 0, rerun.stderr
    assert run_status(folder) == "finished"
    record = json.loads((folder / "config.json").read_text())
    assert record["resumed"] and record["swarm_steps"] == 4000
    no_duplicated_rows(folder)


@pytest.mark.slow
def test_a_ray_worker_killed_mid_run_is_started_again_and_resumes_from_its_checkpoint(tmp_path):
    """Ray retries a run whose worker died (RAY_RETRIES), and the retry resumes the run's checkpoint."""
    pytest.importorskip("ray")
    import threading

    from experiments.sweep import sweep

    settings = {"n_envs": 2, "episode_steps": 40, "total_swarm_steps": 6000, "learning_starts": 60,
                "eval_every": 1000, "eval_episodes": 1, "batch_size": 16, "buffer_size": 2000}  # fmt: skip
    (spec,) = plan(["wildfire_dqn_independent"], [0], "cpu", tmp_path, overrides=settings, checkpoint_every=1000,
                   validation_seeds=(20000,), snapshots=("last",))  # fmt: skip
    folder = spec.folder()
    lines: list[str] = []
    outcome: dict = {}

    def run() -> None:
        try:
            outcome["done"] = sweep([spec], jobs=1, backend="ray", log=lines.append)
        except Exception as err:  # noqa: BLE001 (the assertion below shows it)
            outcome["error"] = err

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    checkpoint = paths.partial_dir(folder) / paths.CHECKPOINT_NAME
    deadline = time.time() + 420  # Ray starts, then its worker imports torch and SB3
    while not checkpoint.is_file() and time.time() < deadline and thread.is_alive():
        time.sleep(0.2)
    assert checkpoint.is_file(), (outcome, lines)
    worker = storage.RunLock(folder).holder()["pid"]
    os.kill(worker, signal.SIGKILL)
    thread.join(timeout=900)
    assert not thread.is_alive() and "error" not in outcome, (outcome, lines)
    assert [r["seed"] for r in outcome["done"]] == [0]
    assert run_status(folder) == "finished"
    record = json.loads((folder / "config.json").read_text())
    assert record["resumed"] and record["swarm_steps"] >= 6000  # the run ends at a rollout boundary
    no_duplicated_rows(folder)


# -- results changed or damaged ------------------------------------------------------------------
@pytest.fixture
def validations(tmp_path) -> Path:
    """A copy of the committed validation folders (CSVs and records), and the tables of the cpu preset from them."""
    if not (COMMITTED / "wildfire").is_dir():
        pytest.skip("no committed validations")
    results = tmp_path / "results"
    shutil.copytree(COMMITTED, results / "validation")
    assert main(["compare", "--preset", "cpu", "--results", str(results)]) == 0
    return results


def _tables(results: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((results / "tables").rglob("*")) if p.is_file()}


def _edit_first_metric(csv: Path, value: str) -> None:
    lines = csv.read_text().splitlines()
    cells = lines[1].split(",")
    cells[1] = value
    lines[1] = ",".join(cells)
    csv.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("value", ["+500", "nan"])
def test_a_changed_number_in_a_validation_csv_is_refused_and_no_table_is_rewritten(validations, capsys, value):
    csv = validations / "validation" / "wildfire" / "wildfire_dqn_independent__cpu__seed0_best" / paths.EPISODES_CSV
    before = _tables(validations)
    first = float(read_episodes(csv).metric.iloc[0])
    _edit_first_metric(csv, repr(first + 500) if value == "+500" else "nan")
    capsys.readouterr()
    assert main(["compare", "--preset", "cpu", "--results", str(validations)]) == 1
    line = one_line(capsys.readouterr().err)
    assert "wildfire_dqn_independent__cpu__seed0_best/episodes.csv has changed since its record was written" in line
    assert "restamp" in line
    assert _tables(validations) == before
    assert main(["report", "--results", str(validations), "--no-readme"]) == 0  # the report reads the tables only


def test_a_garbled_csv_stamped_knowingly_is_still_refused_naming_the_file_and_what_is_wrong(tmp_path):
    folder = tmp_path / "validation" / "wildfire" / "heuristic"
    df = pd.DataFrame({"seed": [10_000, 10_001], "metric": [-1.0, -2.0], "r1": 0.0, "r2": 0.0, "r3": 0.0, "r4": 0.0})
    write_episodes(folder, df)
    csv = folder / paths.EPISODES_CSV
    assert len(read_episodes(csv)) == 2
    text = csv.read_text()
    csv.write_text(text.replace("metric", "metrik", 1))
    with pytest.raises(storage.ChangedResultError, match="heuristic/episodes.csv has changed"):
        read_episodes(csv)
    # nor can it be stamped: what it holds is not a validation
    with pytest.raises(storage.UnreadableResultError, match=r"heuristic/episodes.csv lacks the column\(s\) metric"):
        restamp(folder)
    csv.write_text(text.replace("-2", "junk"))
    with pytest.raises(storage.UnreadableResultError, match=r"episodes.csv: metric of row 3 is 'junk'"):
        restamp(folder)
    csv.write_text(text)
    (folder / "config.json").write_text('{"command": "valid')
    with pytest.raises(storage.UnreadableResultError, match="config.json is not valid JSON"):
        read_episodes(csv)


def test_a_changed_model_file_is_refused_before_it_is_loaded(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(train_args(out)) == 0
    model = out / paths.MODEL_NAME
    original = model.read_bytes()
    data = bytearray(original)
    data[len(data) // 2] ^= 0xFF
    model.write_bytes(bytes(data))
    from experiments.lockstep import load_model

    with pytest.raises(storage.ChangedResultError, match="model.zip has changed since its record was written"):
        load_model(model)
    capsys.readouterr()
    val = ["validate", "wildfire_dqn_independent", "--model", str(model), "--n-seeds", "1", "--episode-steps", "20",
           "--out", str(tmp_path / "val"), "--no-progress"]  # fmt: skip
    assert main(val) == 1
    assert "model.zip has changed" in one_line(capsys.readouterr().err)
    model.write_bytes(original)
    assert load_model(model).metadata["experiment"] == "wildfire_dqn_independent"


# -- damaged checkpoints and records -------------------------------------------------------------
@pytest.mark.parametrize("damage", ["truncate", "flip", "empty", "record"])
def test_a_damaged_interrupted_run_gives_one_line_with_the_way_out(tmp_path, capsys, damage):
    out = tmp_path / "run"
    from experiments.cli import build_parser
    from experiments.options import config_from_args
    from experiments.train import TrainingInterrupted, train

    cfg = config_from_args(build_parser().parse_args(train_args(out)))
    with pytest.raises(TrainingInterrupted):
        train(cfg, 0, out, progress=False, tensorboard=False, stop_at_swarm_steps=120)
    work = paths.partial_dir(out)
    checkpoint = work / paths.CHECKPOINT_NAME
    data = checkpoint.read_bytes()
    if damage == "truncate":
        checkpoint.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        checkpoint.write_bytes(data[:100] + bytes(b ^ 0xFF for b in data[100:200]) + data[200:])
    elif damage == "empty":
        checkpoint.write_bytes(b"")
    else:
        (work / "config.json").write_text("{garbled")
    capsys.readouterr()
    assert main(train_args(out, "--resume")) == 1
    line = one_line(capsys.readouterr().err)
    if damage == "record":
        assert "config.json is not valid JSON" in line
    else:
        assert "checkpoint" in line and "--overwrite starts it again" in line
    assert main(train_args(out, "--overwrite")) == 0  # the way out works
    assert run_status(out) == "finished"


# -- a full disk, a read-only folder --------------------------------------------------------------
def test_a_full_disk_keeps_the_old_file_and_says_so_in_one_line(tmp_path, monkeypatch, capsys):
    target = tmp_path / "episodes.csv"
    target.write_text("old\n")

    def full(fd, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", lambda fd: full(fd, b""))
    with pytest.raises(storage.WriteError, match="episodes.csv: no space left on the device: free some space"):
        storage.write_text(target, "new\n")
    assert target.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["episodes.csv"]
    # torch reports a full disk as a RuntimeError of its zip writer: named as what it is
    monkeypatch.setattr(storage, "_disk_full", lambda folder: True)

    def torch_save(tmp):
        raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 64 vs 0")

    with pytest.raises(storage.WriteError, match="model.zip: no space left on the device"):
        storage.save_with(torch_save, tmp_path / "model.zip")


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_results_folder_gives_one_line(tmp_path, capsys):
    results = tmp_path / "results"
    results.mkdir()
    results.chmod(0o555)
    try:
        assert main(["validate", "heuristic", "--results", str(results), "--n-seeds", "1", "--episode-steps", "5",
                     "--no-progress"]) == 1  # fmt: skip
    finally:
        results.chmod(0o755)
    assert "permission denied: give a writable results folder" in one_line(capsys.readouterr().err)


def test_a_read_only_file_system_gives_one_line(tmp_path, monkeypatch, capsys):
    results = tmp_path / "results"
    results.mkdir()
    real_open = os.open

    def read_only(path, flags, *args):
        if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), str(path))
        return real_open(path, flags, *args)

    monkeypatch.setattr(os, "open", read_only)
    assert main(["validate", "heuristic", "--results", str(results), "--n-seeds", "1", "--episode-steps", "5",
                 "--no-progress"]) == 1  # fmt: skip
    assert "the file system is read-only: give a writable results folder" in one_line(capsys.readouterr().err)


def test_a_write_interrupted_before_its_rename_leaves_the_old_file_whole(tmp_path, monkeypatch):
    target = tmp_path / "config.json"
    storage.write_text(target, '{"a": 1}\n')

    def crash(src, dst):
        raise KeyboardInterrupt  # as a kill between the write and the rename

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(KeyboardInterrupt):
        storage.write_text(target, '{"a": 2}\n')
    assert json.loads(target.read_text()) == {"a": 1}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["config.json"]


def test_the_one_line_errors_of_bad_arguments(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    for args, expected in (
        (["train", "wildfire_dqn_independent", "--seed", "-1"], "expected a number >= 0"),
        (["sweep", "wildfire_dqn_independent", "--jobs", "0"], "expected a number >= 1"),
        (["train", "wildfire_dqn_independent", "--results", str(tmp_path / "file")], "is a file, not a folder"),
        (["train", "wildfire_dqn_independent", "--results", str(tmp_path / "none")], "does not exist"),
        (["validate", "heuristic", "--seeds", "10000:10100"], "e.g. 10000-10099"),
    ):
        try:
            code = main(args)
        except SystemExit as exit_:  # argparse's usage errors
            code = exit_.code
        assert code == 2, args
        assert expected in capsys.readouterr().err.splitlines()[-1], args
    assert not (tmp_path / "none").exists()


def test_a_sweep_child_gets_sighup_when_its_parent_is_killed(tmp_path):
    """PR_SET_PDEATHSIG: a run whose sweep died gets the SIGHUP that makes it checkpoint and stop."""
    if not sys.platform.startswith("linux"):
        pytest.skip("Linux only")
    marker = tmp_path / "child"
    child = (
        "import signal, sys, time\n"
        "signal.signal(signal.SIGHUP, lambda *a: (open(sys.argv[1], 'w').write('SIGHUP'), sys.exit(0)))\n"
        "open(sys.argv[1], 'w').write('ready')\n"
        "time.sleep(120)"
    )
    parent = (
        "import subprocess, sys, time\n"
        "from experiments.jobs import death_signal\n"
        "subprocess.Popen([sys.executable, '-c', sys.argv[1], sys.argv[2]], preexec_fn=death_signal())\n"
        "time.sleep(120)"
    )
    proc = subprocess.Popen([sys.executable, "-c", parent, child, str(marker)], cwd=REPO)
    deadline = time.time() + 120
    while not (marker.is_file() and marker.read_text() == "ready") and time.time() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 30
    while marker.read_text() != "SIGHUP" and time.time() < deadline:
        time.sleep(0.1)
    assert marker.read_text() == "SIGHUP"


@pytest.mark.slow
def test_a_flood_run_interrupted_and_resumed_equals_the_uninterrupted_one(tmp_path):
    from experiments.cli import build_parser
    from experiments.options import config_from_args
    from experiments.train import TrainingInterrupted, train

    args = ["train", "flood_dqn", "--preset", "cpu", *TINY, "--eval-every", "80", "--eval-episodes", "1"]
    cfg = config_from_args(build_parser().parse_args(args))
    reference = train(cfg, 1, tmp_path / "reference", progress=False, tensorboard=False)
    out = tmp_path / "resumed"
    with pytest.raises(TrainingInterrupted):
        train(cfg, 1, out, progress=False, tensorboard=False, stop_at_swarm_steps=100)
    train(cfg, 1, out, progress=False, tensorboard=False, resume=True)
    for name in (paths.TRAINING_LOG, paths.EVALUATIONS_CSV):
        a = pd.read_csv(out / name).drop(columns="wall_time_s")
        b = pd.read_csv(reference / name).drop(columns="wall_time_s")
        pd.testing.assert_frame_equal(a, b)
    assert json.loads((out / "config.json").read_text())["resumed"] == [112]  # the rollout boundary after 100
    from experiments.lockstep import load_model

    for name in (paths.MODEL_NAME, paths.BEST_MODEL_NAME):  # the same networks, to the bit
        a, b = (load_model(run / name).policy.state_dict() for run in (out, reference))
        assert a.keys() == b.keys() and all(a[k].equal(b[k]) for k in a)
