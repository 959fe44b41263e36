"""Run folders that no failure can damage, checkpoints that resume bit for bit, model metadata."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import torch as th
from _budgets import RUN

from experiments import paths
from experiments.cli import main
from experiments.config import get_config
from experiments.lockstep import load_model
from experiments.runs import TrainedRun, parse_run
from experiments.train import RunFolderError, TrainingInterrupted, run_status, train

REPO = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny(preset: str = "cpu", experiment: str = "wildfire_dqn_independent", **changes):
    settings = dict(RUN)
    settings.update(changes)
    return get_config(experiment, preset).replace(**settings)


def same_weights(a: Path, b: Path) -> bool:
    ma, mb = load_model(a), load_model(b)
    return all(th.equal(x, y) for x, y in zip(ma.policy.state_dict().values(), mb.policy.state_dict().values()))


def table(path: Path) -> pd.DataFrame:
    return pd.read_csv(path).drop(columns="wall_time_s")


@pytest.mark.parametrize("experiment", ["wildfire_dqn_independent", "wildfire_drqn"])
def test_interrupted_and_resumed_run_equals_the_uninterrupted_one(tmp_path, experiment):
    cfg = tiny(experiment=experiment)
    whole = train(cfg, 1, tmp_path / "whole", progress=False, tensorboard=False)
    split = tmp_path / "split"
    # interrupted twice: once by the periodic checkpoint's schedule and a later signal, mid-episode
    with pytest.raises(TrainingInterrupted, match="interrupted at 140 swarm steps"):
        train(cfg, 1, split, progress=False, tensorboard=False, checkpoint_every=50, stop_at_swarm_steps=135)
    assert not split.exists() and run_status(split) == "interrupted"
    with pytest.raises(TrainingInterrupted, match="interrupted at 330"):
        train(cfg, 1, split, progress=False, tensorboard=False, resume=True, stop_at_swarm_steps=321)
    train(cfg, 1, split, progress=False, tensorboard=False, resume=True)
    assert run_status(split) == "finished" and not paths.partial_dir(split).exists()
    for name in (paths.TRAINING_LOG, paths.EVALUATIONS_CSV):
        pd.testing.assert_frame_equal(table(split / name), table(whole / name))
    assert len(table(whole / paths.EVALUATIONS_CSV)) == 3  # at 150, 300 and the end
    for name in (paths.MODEL_NAME, paths.BEST_MODEL_NAME):
        assert same_weights(split / name, whole / name)
    record = json.loads((split / "config.json").read_text())
    assert record["status"] == "finished" and record["resumed"] == [140, 330]


def test_model_files_record_what_they_are(tmp_path):
    cfg = tiny()
    run = train(cfg, 3, tmp_path / "run", progress=False, tensorboard=False)
    last, best = load_model(run / paths.MODEL_NAME).metadata, load_model(run / paths.BEST_MODEL_NAME).metadata
    for meta in (last, best):
        assert meta["task"] == "wildfire" and meta["n_drones"] == 2 and meta["experiment"] == cfg.name
        assert meta["preset"] == "cpu" and meta["reward_scheme"] == "independent" and meta["training_seed"] == 3
        assert meta["env_params"] == {"episode_steps": 60} and meta["changed_from_preset"]["total_swarm_steps"] == 400
    assert last["snapshot"] == "last" and last["swarm_steps"] == 400
    evaluations = pd.read_csv(run / paths.EVALUATIONS_CSV)
    assert best["snapshot"] == "best" and best["swarm_steps"] == int(
        evaluations.loc[evaluations.mean_metric.idxmax(), "swarm_steps"]
    )


def test_kept_snapshots_record_what_they_are_and_validate_by_themselves(tmp_path, capsys, rewrite_model_file):
    from experiments import storage

    results = tmp_path / "results"
    run = paths.run_dir("wildfire_dqn_independent", "cpu", 2, results)
    train(tiny(keep_snapshots=True), 2, run, progress=False, tensorboard=False)
    kept = sorted((run / "snapshots").iterdir())
    assert [p.name for p in kept] == ["swarm_steps_0000150.zip", "swarm_steps_0000300.zip", "swarm_steps_0000400.zip"]
    meta = load_model(kept[0]).metadata
    assert meta["snapshot"] == "swarm_steps_0000150" and meta["swarm_steps"] == 150 and meta["training_seed"] == 2
    assert load_model(run / paths.MODEL_NAME).metadata["snapshot"] == "last"  # saving a snapshot left it alone
    snap = TrainedRun("wildfire_dqn_independent", "cpu", 2, "swarm_steps_0000150")
    assert snap.model_file(results) == kept[0] and parse_run(snap.name) == snap

    # a snapshot written before snapshots recorded themselves: its run's record vouches for it
    rewrite_model_file(kept[0], tmp_path / "bare.zip", edit_header=lambda h: h.pop("metadata"))
    kept[0].write_bytes((tmp_path / "bare.zip").read_bytes())
    with pytest.raises(storage.ChangedResultError):
        load_model(kept[0])  # not the file the record holds
    assert main(["restamp", str(run)]) == 0
    assert load_model(kept[0]).metadata == meta
    assert load_model(kept[0], verify=False).metadata == {}  # unverified: nothing vouches for it
    out = tmp_path / "validated"
    common = ["--preset", "cpu", "--results", str(results), "--no-progress", "--n-seeds", "1"]
    assert main(["validate", "wildfire_dqn_independent", "--model", str(kept[0]), "--out", str(out), *common]) == 0
    record = json.loads((out / "config.json").read_text())
    assert record["policy"] == snap.name and record["model_metadata"]["swarm_steps"] == 150


def test_a_finished_run_is_never_overwritten_unless_asked(tmp_path):
    cfg = tiny(total_swarm_steps=200, eval_every=None)
    run = train(cfg, 0, tmp_path / "run", progress=False, tensorboard=False)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    with pytest.raises(RunFolderError, match="holds a finished run"):
        train(cfg, 0, run, progress=False, tensorboard=False)
    # an interrupted second attempt with overwrite leaves the finished run whole
    with pytest.raises(TrainingInterrupted):
        train(cfg, 0, run, progress=False, tensorboard=False, overwrite=True, stop_at_swarm_steps=100)
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before
    other = tmp_path / "other"
    with pytest.raises(TrainingInterrupted):
        train(cfg, 0, other, progress=False, tensorboard=False, stop_at_swarm_steps=100)
    with pytest.raises(RunFolderError, match="interrupted run with a checkpoint; pass --resume"):
        train(cfg, 0, other, progress=False, tensorboard=False)
    # resuming with other settings is refused before anything is written
    with pytest.raises(RunFolderError, match="other settings"):
        train(cfg.replace(batch_size=16), 0, other, progress=False, tensorboard=False, resume=True)
    train(cfg, 0, run, progress=False, tensorboard=False, overwrite=True, resume=True)
    assert run_status(run) == "finished" and not paths.partial_dir(run).exists()


def test_a_run_with_non_preset_settings_goes_to_scratch(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    cfg = tiny(total_swarm_steps=100, eval_every=None)
    run = train(cfg, 0, progress=False, tensorboard=False, results=results)
    assert run.parent.parent == results / "scratch" / "training"
    assert run.name == f"cpu{paths.variant_name(cfg.changes_from_preset())}_seed0"
    assert not (results / "training").exists()
    assert paths.run_dir(cfg.name, "cpu", 0, results) != run


@pytest.mark.parametrize(
    "option, value",
    [
        ("--net", "huge"),
        ("--precision", "fp8"),
        ("--device", "tpu"),
        ("--reward-scheme", "bogus"),
        ("--algorithm", "ppo"),
    ],
)
def test_bad_option_values_are_argparse_errors_and_nothing_is_written(tmp_path, capsys, option, value):
    results = tmp_path / "results"
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "wildfire_dqn_independent", "--preset", "cpu", option, value, "--results", str(results)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"argument {option}: " in err and ("invalid choice" in err or "device must be" in err)
    assert not results.exists()


def test_sigint_and_sigterm_save_a_checkpoint_and_exit_without_a_traceback(tmp_path):
    for sig in (signal.SIGINT, signal.SIGTERM):
        out = tmp_path / sig.name
        command = [
            sys.executable, "-m", "experiments", "train", "wildfire_dqn_independent", "--preset", "cpu",
            "--n-envs", "2", "--episode-steps", "60", "--total-swarm-steps", "200000", "--learning-starts", "100",
            "--eval-every", "none", "--batch-size", "16", "--buffer-size", "5000",
            "--out", str(out), "--no-progress", "--no-tensorboard",
        ]  # fmt: skip
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        proc = subprocess.Popen(command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        progress = paths.partial_dir(out) / paths.PROGRESS_NAME
        deadline = time.time() + 120
        while not progress.exists() and time.time() < deadline and proc.poll() is None:
            time.sleep(0.2)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 130, stderr
        assert "Traceback" not in stderr and f"{sig.name}: run interrupted at" in stderr
        work = paths.partial_dir(out)
        record = json.loads((work / "config.json").read_text())
        assert record["status"] == "interrupted" and record["signal"] == sig.name
        assert (work / paths.CHECKPOINT_NAME).is_file() and not out.exists()


@pytest.mark.parametrize(
    "policy, model, complaint",
    [
        ("wildfire_dqn_independent", "wildfire_drqn", "its algorithm is 'drqn', not 'dqn'"),
        ("flood_dqn", "wildfire_dqn_independent", "its task is 'wildfire', not 'flood'"),
        ("wildfire_dqn_team", "wildfire_dqn_independent", "its experiment is 'wildfire_dqn_independent'"),
    ],
)
def test_validate_refuses_a_model_file_of_another_experiment(tmp_path, capsys, policy, model, complaint):
    model_file = TrainedRun(model, "quick", 0, "last").model_file(REPO / "results")
    args = ["validate", policy, "--model", str(model_file), "--results", str(tmp_path), "--no-progress"]
    assert main(args) == 2
    assert complaint in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing validated, nothing written


def test_validate_refuses_another_training_seed_or_a_model_without_metadata(tmp_path, capsys, rewrite_model_file):
    results = tmp_path / "results"
    run = paths.run_dir("wildfire_dqn_independent", "cpu", 1, results)
    train(tiny(total_swarm_steps=100, eval_every=None), 1, run, progress=False, tensorboard=False)
    (run.parent / "cpu_seed2").mkdir()
    (run.parent / "cpu_seed2" / paths.MODEL_NAME).write_bytes((run / paths.MODEL_NAME).read_bytes())
    common = ["--preset", "cpu", "--results", str(results), "--no-progress", "--n-seeds", "1"]
    assert main(["validate", "wildfire_dqn_independent", "--train-seed", "2", *common]) == 2
    assert "its training_seed is 1, not 2" in capsys.readouterr().err

    bare = tmp_path / "bare.zip"
    rewrite_model_file(run / paths.MODEL_NAME, bare, edit_header=lambda h: h.pop("metadata"))
    assert main(["validate", "wildfire_dqn_independent", "--model", str(bare), *common]) == 2
    assert "does not record its task" in capsys.readouterr().err


def test_compare_refuses_episodes_of_other_lengths_or_seeds_naming_the_files(tmp_path, capsys):
    from experiments.runs import BaselineRun
    from experiments.validate import run_validation

    results = tmp_path / "results"
    for name, steps, seeds in (("random", 30, [10_000, 10_001]), ("heuristic", 20, [10_000, 10_001])):
        folder = paths.validation_dir("wildfire", name, results)
        run_validation(
            BaselineRun(name).make_policy(), "wildfire", folder, seeds, 2, {"episode_steps": steps}, progress=False
        )
    assert (
        main(["compare", "--preset", "quick", "--results", str(results), "--tables", "table_7_1", "--no-progress"]) == 2
    )
    err = capsys.readouterr().err
    assert "validation/wildfire/random/episodes.csv" in err and "validation/wildfire/heuristic/episodes.csv" in err
    assert "episode lengths differ ([30] vs [20])" in err
    folder = paths.validation_dir("wildfire", "heuristic", results)
    run_validation(
        BaselineRun("heuristic").make_policy(), "wildfire", folder, [10_000], 2, {"episode_steps": 30}, progress=False
    )
    assert (
        main(["compare", "--preset", "quick", "--results", str(results), "--tables", "table_7_1", "--no-progress"]) == 2
    )
    assert "seeds differ (2 vs 1 seeds)" in capsys.readouterr().err
    assert not paths.tables_dir(results).exists()


def test_a_command_that_changes_no_output_keeps_its_record(tmp_path):
    from experiments.runs import BaselineRun
    from experiments.validate import run_validation

    results = tmp_path / "results"
    folder = paths.validation_dir("wildfire", "heuristic", results)
    run_validation(
        BaselineRun("heuristic").make_policy(), "wildfire", folder, [10_000], 2, {"episode_steps": 20}, progress=False
    )
    run_validation(
        BaselineRun("random").make_policy(),
        "wildfire",
        paths.validation_dir("wildfire", "random", results),
        [10_000],
        2,
        {"episode_steps": 20},
        progress=False,
    )
    record = (folder / "config.json").read_bytes()
    assert (
        main(["compare", "--preset", "quick", "--results", str(results), "--no-progress", "--tables", "table_7_1"]) == 0
    )
    tables_record = (paths.tables_dir(results) / "quick" / "config.json").read_bytes()
    time.sleep(1.1)  # the records hold a time stamp to the second
    run_validation(
        BaselineRun("heuristic").make_policy(), "wildfire", folder, [10_000], 2, {"episode_steps": 20}, progress=False
    )
    assert (
        main(["compare", "--preset", "quick", "--results", str(results), "--no-progress", "--tables", "table_7_1"]) == 0
    )
    assert (folder / "config.json").read_bytes() == record
    assert (paths.tables_dir(results) / "quick" / "config.json").read_bytes() == tables_record
    # other episodes: a new record
    run_validation(
        BaselineRun("heuristic").make_policy(), "wildfire", folder, [10_000], 2, {"episode_steps": 21}, progress=False
    )
    assert (folder / "config.json").read_bytes() != record


def test_redrawing_some_figures_keeps_what_made_the_others(tmp_path):
    import json

    from experiments.provenance import figures_record, write_config

    old = {"command": "figures", "preset": "quick", "figures": ["a.png", "b.png"], "git_commit": "abc"}
    old.update(git_dirty=False, written="2026-01-01T00:00:00+00:00")
    (tmp_path / "config.json").write_text(json.dumps(old))  # a record from before "drawn"
    record = figures_record(tmp_path, "cpu", ["b.png", "c.png"])
    assert record["figures"] == ["b.png", "c.png"] and record["preset"] == "cpu"
    assert record["drawn"]["a.png"] == {"preset": "quick", "git_commit": "abc", "git_dirty": False,
                                        "written": "2026-01-01T00:00:00+00:00"}  # fmt: skip
    for name in ("b.png", "c.png"):
        assert record["drawn"][name]["preset"] == "cpu" and record["drawn"][name]["git_commit"] == record["git_commit"]
    write_config(tmp_path, record)
    again = figures_record(tmp_path, "quick", ["a.png"])  # the new record's map carries on
    assert sorted(again["drawn"]) == ["a.png", "b.png", "c.png"]
    assert again["drawn"]["a.png"]["preset"] == "quick" and again["drawn"]["b.png"]["preset"] == "cpu"
    assert figures_record(tmp_path / "new", "quick", ["a.png"])["drawn"].keys() == {"a.png"}
    mixed = figures_record(tmp_path, "quick", ["a.png", "s.png"], {"s.png": "cpu"})  # a figure over cpu seeds
    assert mixed["drawn"]["a.png"]["preset"] == "quick" and mixed["drawn"]["s.png"]["preset"] == "cpu"


@pytest.mark.parametrize(
    "experiment, algorithm, n_drones, camera",
    [
        ("wildfire_qmix", "qmix", 2, None),
        ("wildfire_drqn_cam100", "drqn", 2, 100.0),
        ("wildfire_dqn_n3", "dqn", 3, None),
    ],
)
def test_beyond_thesis_experiments_train_and_validate_through_the_sweep(
    tmp_path, experiment, algorithm, n_drones, camera
):
    from experiments.sweep import RunSpec, run_one

    overrides = {k: v for k, v in tiny(experiment=experiment).flat().items() if k not in ("name", "preset")}
    overrides = {k: v for k, v in overrides.items() if get_config(experiment, "cpu").flat()[k] != v}
    spec = RunSpec(experiment, 0, "cpu", tmp_path.as_posix(), overrides, None, (10_000,))
    outcome = run_one(spec, log=lambda line: None)
    assert set(outcome["validation"]) == {"best"}  # beyond the thesis: the selected snapshot only
    assert (spec.folder() / paths.BEST_MODEL_NAME).is_file()
    model = load_model(spec.folder() / paths.MODEL_NAME)
    assert model.metadata["algorithm"] == algorithm and model.metadata["n_drones"] == n_drones
    assert model.metadata["env_params"].get("camera_max_range_m") == camera
    assert model.observation_space["features"].shape == (1 + 4 * (n_drones - 1),)
    [record] = [
        json.loads(p.read_text()) for p in (tmp_path / "scratch").rglob("config.json") if "seed0_best" in p.parent.name
    ]
    assert record["policy_details"]["algorithm"] == algorithm and record["n_drones"] == n_drones
    assert record["env_params"].get("camera_max_range_m") == camera and record["coverage_range_m"] == 100.0
    episodes = pd.read_csv(next((tmp_path / "scratch").rglob("*seed0_best*/episodes.csv")))
    assert 0.0 <= episodes.coverage.iloc[0] <= 1.0 and len(episodes) == 1


# -- the run identity -------------------------------------------------------------------------
def test_every_committed_validation_folder_is_a_run_whose_name_is_the_folders():
    from experiments.runs import BaselineRun, BenchmarlRun, TrainedRun, parse_run, validated_runs

    root = REPO / "results" / "validation"
    folders = [p.parent for p in root.glob("*/*/episodes.csv")]
    assert len(folders) > 50
    for folder in folders:
        run = parse_run(folder.name)
        assert run is not None, f"{folder.name} is in no folder-name format of experiments.runs"
        assert run.name == folder.name
        if isinstance(run, (TrainedRun, BenchmarlRun)):
            assert run.task == folder.parent.name and run.episodes_csv(REPO / "results") == folder / "episodes.csv"
            assert run.model_file(REPO / "results").is_file(), f"{folder.name}: no model file"
        else:
            assert isinstance(run, BaselineRun)
            assert run.episodes_csv(folder.parent.name, REPO / "results") == folder / "episodes.csv"
    found = validated_runs("wildfire", REPO / "results")
    assert len(found) == len([f for f in folders if f.parent.name == "wildfire"])


def test_run_names_round_trip_and_bad_runs_are_refused():
    from experiments.runs import BaselineRun, TrainedRun, parse_run

    for run in (
        TrainedRun("wildfire_dqn_n5", "cpu", 4, "best"),
        TrainedRun("flood_dqn_team", "quick", 0, "last"),
        TrainedRun("wildfire_drqn32_cam100", "thesis", 12, "last"),
        BaselineRun("random", n_drones=1),
        BaselineRun("heuristic", camera_range_m=200),
        BaselineRun("heuristic", camera_range_m=500),  # the thesis's camera: no condition
    ):
        assert parse_run(run.name) == run
    assert BaselineRun("heuristic", camera_range_m=500).name == "heuristic"
    assert TrainedRun("wildfire_dqn_n5", "cpu", 4).config.n_drones == 5  # the condition is a config field
    assert TrainedRun("wildfire_drqn32_cam100", "cpu", 0).config.camera_range_m == 100.0
    assert parse_run("flood_dqn__cpu__seed3_swarm_steps_0375000") == TrainedRun(
        "flood_dqn", "cpu", 3, "swarm_steps_0375000"
    )
    for bad in ("heuristic__n3__cam100", "wildfire_dqn__cpu__seed1_middle", "wildfire_dqn__cpu__seedx_best", "",
                "flood_dqn__cpu__seed3_swarm_steps_375000"):  # fmt: skip
        assert parse_run(bad) is None
    with pytest.raises(ValueError, match="snapshot must be one of"):
        TrainedRun("wildfire_drqn", "cpu", 0, "middle")
    with pytest.raises(ValueError, match="training seed must be an integer >= 0"):
        TrainedRun("wildfire_drqn", "cpu", -1)
