"""Tests of ``python -m experiments reproduce``: the sampled check of the committed validations, the modes, the CLI."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _budgets import TINY

from experiments import jobs, paths
from experiments import reproduce as rep
from experiments.cli import main
from experiments.committed import restamp as restamp_folders
from experiments.runs import TrainedRun
from experiments.storage import ChangedResultError
from experiments.validate import read_episodes

REPO = Path(__file__).resolve().parents[1]
COMMITTED = REPO / "results" / "validation"


def _tamper(csv: Path, seed: int, column: str = "metric", restamp: bool = True) -> None:
    """Move one value of the row of ``seed`` by one unit in the last place (written as the validation writes).

    ``restamp``: and write the folder's digest again, as a maintainer who changed it knowingly would (the
    change is then for the re-flown episodes to find); without it the digest no longer matches.
    """
    df = read_episodes(csv, verify=False)
    row = df.index[df.seed == seed][0]
    df.loc[row, column] = np.nextafter(df.loc[row, column], np.inf)
    df.to_csv(csv, index=False, float_format="%.17g")
    if restamp:
        assert restamp_folders(csv.parent) == [(csv.parent, True)]


def _bytes(*roots: Path) -> dict[str, str]:
    """SHA-256 of every file under ``roots``."""
    return {
        p.as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
        for root in roots
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


# -- the sample --------------------------------------------------------------------------------
def test_sample_seeds_are_k_of_the_folders_seeds_the_same_every_time_and_move_with_the_folder():
    seeds = list(range(10_000, 10_100))
    for k in (1, 2, 7):
        picked = rep.sample_seeds("wildfire_drqn__quick__seed0_last", seeds, k)
        assert len(picked) == len(set(picked)) == k and set(picked) <= set(seeds) and picked == sorted(picked)
        assert picked == rep.sample_seeds(
            "wildfire_drqn__quick__seed0_last", list(reversed(seeds)), k
        )  # order of the CSV
    assert rep.sample_seeds("wildfire_drqn__quick__seed0_last", seeds[:3], 5) == seeds[:3]
    names = [f"wildfire_dqn_team__cpu__seed{s}_best" for s in range(6)]
    assert len({tuple(rep.sample_seeds(n, seeds, 2)) for n in names}) > 1  # other folders, other episodes
    with pytest.raises(ValueError, match="at least one"):
        rep.sample_seeds("heuristic", seeds, 0)


def test_the_sample_keeps_single_runs_and_baselines_and_one_folder_per_multi_seed_experiment(tmp_path):
    root = tmp_path / "validation" / "wildfire"
    names = [
        "heuristic",
        "random__n3",
        "wildfire_drqn__quick__seed0_last",
        *(f"wildfire_dqn_independent__cpu__seed{s}_{snap}" for s in range(3) for snap in ("best", "last")),
        "wildfire_dqn_team__cpu__seed0_best",
        "wildfire_dqn_team__cpu__seed0_last",
    ]
    folders = [root / n for n in names]
    kept = rep.sample_folders(folders)
    assert kept == rep.sample_folders(list(reversed(folders)))
    kept_names = {f.name for f in kept}
    assert {"heuristic", "random__n3", "wildfire_drqn__quick__seed0_last"} <= kept_names and len(kept) == 5
    assert len([n for n in kept_names if n.startswith("wildfire_dqn_independent__cpu")]) == 1
    assert len([n for n in kept_names if n.startswith("wildfire_dqn_team__cpu")]) == 1


def _fake_validation(results: Path, task: str, policy: str, **record) -> Path:
    folder = paths.validation_dir(task, policy, results)
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"command": "validate", "policy": policy, "task": task, **record}))
    pd.DataFrame({"seed": [10_000, 10_001], "metric": [-1.0, -2.0]}).to_csv(folder / paths.EPISODES_CSV, index=False)
    return folder


def test_default_every_folder_all_and_retrain_choose_their_jobs(tmp_path):
    results = tmp_path / "results"
    for exp in ("wildfire_dqn_independent", "wildfire_drqn"):  # trained; the DRQN not validated yet
        model = TrainedRun(exp, "quick", 0, "last").model_file(results)
        model.parent.mkdir(parents=True)
        model.write_bytes(b"")
    validated = sorted(
        [
            _fake_validation(results, "wildfire", name)
            for name in (
                "heuristic",
                "random",
                "wildfire_dqn_independent__quick__seed0_last",
                "wildfire_dqn_independent__cpu__seed0_best",
                "wildfire_dqn_independent__cpu__seed0_last",
                "wildfire_dqn_independent__cpu__seed1_best",
                "wildfire_dqn_team__cpu__seed0_best",
            )
        ]
    )
    (results / "validation" / "wildfire" / "half_written").mkdir()  # no config.json: not a validation
    tasks = ["wildfire"]

    default = rep.plan("quick", results, tasks)
    assert default.committed == 7 and not default.revalidations and not default.validations
    assert default.unvalidated == ["wildfire/wildfire_drqn__quick__seed0_last"]  # noted: its rows are left out
    names = {f.name for f in default.checks}
    assert {
        "heuristic",
        "random",
        "wildfire_dqn_independent__quick__seed0_last",
        "wildfire_dqn_team__cpu__seed0_best",
    } <= names
    assert len(names) == 5 and len([n for n in names if n.startswith("wildfire_dqn_independent__cpu")]) == 1
    assert "in each of 5 of the 7 committed validation folders" in rep.sample_text(default, 2, False)

    every = rep.plan("quick", results, tasks, every_folder=True)
    assert every.checks == validated and not every.revalidations

    full = rep.plan("quick", results, tasks, all_=True)
    assert full.revalidations == validated and not full.checks and not full.validations
    assert full.unvalidated == ["wildfire/wildfire_drqn__quick__seed0_last"]

    retrain = rep.plan("quick", results, tasks, retrain=True)
    assert not retrain.checks and not retrain.revalidations
    assert sorted(j.policy for j in retrain.validations) == sorted(
        ["wildfire_dqn_independent__quick__seed0_last", "wildfire_drqn__quick__seed0_last", "heuristic", "random"]
    )


# -- the check ---------------------------------------------------------------------------------
def test_check_passes_on_a_committed_folder_and_finds_a_row_changed_in_its_last_bit(tmp_path):
    committed = COMMITTED / "wildfire" / "heuristic"
    if not committed.is_dir():
        pytest.skip("no committed wildfire heuristic validation")
    folder = tmp_path / "results" / "validation" / "wildfire" / "heuristic"
    shutil.copytree(committed, folder)
    seeds = rep.sample_seeds("heuristic", read_episodes(folder / paths.EPISODES_CSV).seed, 2)

    check = rep.check_committed(folder)
    assert check.ok and check.seeds == tuple(seeds) and "2 sampled episode(s) equal the committed rows" in check.line()

    other = next(s for s in range(10_000, 10_100) if s not in seeds)
    _tamper(folder / paths.EPISODES_CSV, other, restamp=False)  # outside the sample, but the digest differs
    with pytest.raises(ChangedResultError, match="episodes.csv has changed since its record was written"):
        rep.check_committed(folder)
    _tamper(folder / paths.EPISODES_CSV, other)  # stamped on purpose, outside the sample: not flown, not seen
    assert rep.check_committed(folder).ok
    _tamper(folder / paths.EPISODES_CSV, seeds[1], "r3")
    check = rep.check_committed(folder)
    assert check.differing == (seeds[1],) and "r3" in check.details[0] and "DIFFER" in check.line()
    assert rep.check_committed(folder, seeds=[other]).differing == (other,)  # other episodes when asked


# -- progress from the workers -----------------------------------------------------------------
def _emit(name: str) -> rep.Outcome:
    jobs.say(f"progress of {name}")
    return rep.Outcome("check", name, f"{name}: done")


def test_progress_lines_come_from_the_worker_processes_and_each_job_says_when_it_ends():
    todo = [rep.Job("check", name, cost, _emit, (name,)) for name, cost in (("short", 1.0), ("long", 9.0))]
    lines: list[str] = []
    outcomes = rep.run_jobs(todo, 2, lines.append)
    assert sorted(o.label for o in outcomes) == ["long", "short"]
    assert {"progress of short", "progress of long"} <= set(lines)
    finished = [line for line in lines if line.startswith("[")]
    assert [line[:5] for line in finished] == ["[1/2]", "[2/2]"]
    assert {line[6:] for line in finished} == {"long: done", "short: done"}


def test_a_long_flight_reports_how_far_it_is():
    from experiments.lockstep import HeuristicLockstep
    from experiments.validate import validate_policy

    lines: list[str] = []
    jobs._SINK, before = lines.append, jobs._SINK
    try:
        policy = jobs.Reporting(HeuristicLockstep(), "wildfire/heuristic", 2, every_s=0.0, steps=3)
        df = validate_policy(policy, "wildfire", [10_000, 10_001], env_params={"episode_steps": 3}, progress=False)
    finally:
        jobs._SINK = before
    assert len(df) == 2 and policy.describe()["kind"] == "heuristic"
    assert lines[0].strip().startswith("wildfire/heuristic: step 1/3 (33 %) of the 2 episode(s)") and len(lines) == 3


def test_a_failing_job_is_reported_not_raised():
    outcome = jobs.guarded(rep.check_committed, "check", "wildfire/gone", "/no/such/folder")
    assert outcome.error and "FAILED" in outcome.line


# -- the command line --------------------------------------------------------------------------
def test_the_help_states_the_sample_and_the_durations(capsys):
    from experiments.reproduce import FULL_TIME, SAMPLED_TIME

    with pytest.raises(SystemExit) as exc:
        main(["reproduce", "--help"])
    assert exc.value.code == 0
    text = " ".join(capsys.readouterr().out.split())
    for words in ("--all", "--sample", "--every-folder", "bit for bit", FULL_TIME, SAMPLED_TIME, "SHA-256"):
        assert " ".join(words.split()) in text
    with pytest.raises(SystemExit):
        main(["--help"])
    overview = " ".join(capsys.readouterr().out.split())
    assert SAMPLED_TIME in overview and FULL_TIME in overview  # the times come from one place


def test_the_readme_and_the_docs_quote_the_measured_times():
    from experiments.reproduce import FULL_TIME, SAMPLED_TIME

    def text(name: str) -> str:
        return " ".join((REPO / name).read_text().split())

    for name in ("README.md", "docs/getting-started.md"):
        assert SAMPLED_TIME in text(name), f"{name} does not quote SAMPLED_TIME: {SAMPLED_TIME!r}"
    for name in ("README.md", "docs/reproducing.md"):
        assert FULL_TIME in text(name), f"{name} does not quote FULL_TIME: {FULL_TIME!r}"


@pytest.mark.parametrize("argv", [["--bogus"], ["--retrain", "--all"], ["--sample", "0"], ["--sample", "two"]], ids=str)
def test_bad_options_are_argparse_errors(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["reproduce", *argv])
    assert exc.value.code == 2 and "error:" in capsys.readouterr().err


def test_reproduce_refuses_a_results_folder_without_models(tmp_path):
    results = tmp_path / "results"
    (results / "training").mkdir(parents=True)
    with pytest.raises(paths.MissingResultsError, match="no trained model of the quick preset"):
        rep.reproduce("quick", results=results, figures_out=tmp_path / "figs", progress=False, log=lambda *_: None)
    assert not paths.tables_dir(results).exists()  # no baseline-only tables


# -- the modes, end to end on tiny results folders --------------------------------------------
@pytest.mark.slow
def test_smoke_reproduce_with_retrain(tmp_path, capsys):
    results, figs = tmp_path / "results", tmp_path / "figs"
    common = ["--results", str(results), "--figures", str(figs), "--no-progress"]
    assert main(["reproduce", "--retrain", *TINY, "--n-seeds", "2", "--jobs", "1", *common]) == 0
    out = capsys.readouterr().out
    assert "tables of the quick preset's single runs (one training seed per method)" in out
    assert "T = " not in out  # no single-run test beside the verdicts over seeds
    tables = {p.name for p in (paths.tables_dir(results) / "quick").iterdir()}
    assert {"table_7_1.csv", "table_7_1.md", "table_drqn_vs_dqn.md", "config.json"} <= tables
    pngs = {p.name for p in figs.glob("*.png")}
    assert {"fig_5_1_wildfire.png", "fig_7_1_training.png", "fig_7_2_wildfire_episode.png"} <= pngs
    assert (figs / "episodes" / "wildfire_heuristic_3drones.gif").is_file()
    flood = rep.task_available("flood")
    tasks = ["wildfire", "flood"] if flood else ["wildfire"]
    folders = rep.validation_folders(results)
    assert len(folders) == len(rep.validation_jobs("quick", results, tasks=tasks)[0])  # every model, the baselines
    assert all(list(read_episodes(f / paths.EPISODES_CSV).seed) == [10_000, 10_001] for f in folders)
    # validated as the validate command does it: the record says which model flew
    record = json.loads(
        (
            paths.validation_dir("wildfire", "wildfire_dqn_independent__quick__seed0_last", results) / "config.json"
        ).read_text()
    )
    meta = record["model_metadata"]
    assert (meta["experiment"], meta["preset"], meta["training_seed"], meta["snapshot"]) == (
        "wildfire_dqn_independent",
        "quick",
        0,
        "last",
    )
    if flood:
        assert {"fig_5_2_flood.png", "fig_7_4_flood_episode.png"} <= pngs and "table_flood.md" in tables


def _tiny_results(results: Path) -> list[Path]:
    """A trained tiny model, its validation and the baselines' (2 seeds of 40 steps), and two seed runs of it."""
    run = paths.run_dir("wildfire_dqn_independent", "quick", 0, results)
    assert (
        main(["train", "wildfire_dqn_independent", *TINY, "--out", str(run), "--no-progress", "--no-tensorboard"]) == 0
    )
    val = ["--n-seeds", "2", "--episode-steps", "40", "--results", str(results), "--no-progress"]
    for policy, name in (
        ("wildfire_dqn_independent", "wildfire_dqn_independent__quick__seed0_last"),
        *((b, b) for b in paths.BASELINES),
    ):
        assert main(["validate", policy, *val, "--out", str(paths.validation_dir("wildfire", name, results))]) == 0
    quick = paths.validation_dir("wildfire", "wildfire_dqn_independent__quick__seed0_last", results)
    for seed in (0, 1):  # the same model standing in for two training seeds of a multi-seed preset
        shutil.copytree(quick, quick.with_name(TrainedRun("wildfire_dqn_independent", "cpu", seed, "best").name))
    return rep.validation_folders(results)


@pytest.mark.slow
def test_reproduce_checks_a_sample_or_everything_and_finds_a_row_changed_in_its_last_bit(tmp_path, capsys):
    results, figs = tmp_path / "results", tmp_path / "figs"
    folders = _tiny_results(results)
    assert len(folders) == 5
    common = ["--results", str(results), "--figures", str(figs), "--no-progress", "--episode-steps", "40"]
    capsys.readouterr()

    # default: the sample (one of the two seed runs), in 2 worker processes; nothing committed rewritten
    before = _bytes(results / "validation")
    assert main(["reproduce", "--jobs", "2", "--no-gifs", *common]) == 0
    out = capsys.readouterr().out
    assert "checking 2 sampled episode(s) in each of 4 of the 5 committed validation folders" in out
    assert "wildfire/wildfire_dqn_team__quick__seed0_last" not in out  # not trained: left out
    if rep.task_available("flood"):
        assert "flood/heuristic has no validation: its rows are left out" in out
    assert out.count("2 sampled episode(s) equal the committed rows") == 4
    assert "[1/" in out and "figure 7.2: " in out  # the figures are jobs too
    assert "all equal the committed rows bit for bit" in out
    for where in ("/quick", "/cpu", "/beyond"):  # the single runs, the tables over seeds, beyond the thesis
        assert f"{paths.tables_dir(results).as_posix()}{where}/ (" in out
    assert "not yet measured" in (paths.tables_dir(results) / "beyond" / "qmix.md").read_text()
    assert (figs / "fig_validation_seeds.png").is_file() and (figs / "beyond_qmix.png").is_file()
    drawn = json.loads((figs / "config.json").read_text())["drawn"]  # which preset made each figure
    assert drawn["fig_5_1_wildfire.png"]["preset"] == "quick"
    for name in (
        "fig_7_1_training.png",
        "fig_7_2_wildfire_episode.png",
        "fig_7_3_training_rewards.png",
        "fig_validation_seeds.png",
        "beyond_qmix.png",
    ):
        assert drawn[name]["preset"] == "cpu", name  # the headline preset has runs: its curves and boxes
    assert _bytes(results / "validation") == before
    outputs = [results / "validation", paths.tables_dir(results), figs / "config.json"]
    before = _bytes(*outputs[:2]) | {"figures": (figs / "config.json").read_text()}

    # --all: every episode of every folder again, the CSVs written as they were; tables, figures
    # and every record come out byte for byte the same (a clean git status)
    assert main(["reproduce", "--all", "--jobs", "1", "--no-gifs", *common]) == 0
    out = capsys.readouterr().out
    assert out.count("2 episodes validated again, equal to the committed rows") == 5
    assert _bytes(*outputs[:2]) | {"figures": (figs / "config.json").read_text()} == before

    # a row changed in its last bit: found, the tables still written, exit status 1 and no traceback
    folder = paths.validation_dir("wildfire", "wildfire_dqn_independent__quick__seed0_last", results)
    [seed] = rep.sample_seeds(folder.name, [10_000, 10_001], 1)
    _tamper(folder / paths.EPISODES_CSV, seed)
    (paths.tables_dir(results) / "quick" / "table_7_1.md").unlink()
    assert main(["reproduce", "--jobs", "1", "--sample", "1", "--no-gifs", *common]) == 1
    captured = capsys.readouterr()
    assert (paths.tables_dir(results) / "quick" / "table_7_1.md").is_file()
    assert f"DIFFERENT: wildfire/wildfire_dqn_independent__quick__seed0_last: seeds {seed}" in captured.out
    assert "Traceback" not in captured.err and "not reproduced bit for bit" in captured.err
    assert f"wildfire/wildfire_dqn_independent__quick__seed0_last: episodes of seeds {seed} differ" in captured.err


@pytest.mark.slow
def test_reproduce_of_a_multi_seed_preset_writes_its_tables_over_seeds_not_the_single_run_tables(tmp_path, capsys):
    """``reproduce --preset cpu`` once wrote ``results/tables/`` with rows for single-run folders that do not exist.

    Each preset's tables now come from the validation folders of its runs, into ``results/tables/PRESET/``.
    """
    results, figs = tmp_path / "results", tmp_path / "figs"
    _tiny_results(results)
    quick = TrainedRun("wildfire_dqn_independent", "quick", 0).training_dir(results)
    shutil.copytree(quick, TrainedRun("wildfire_dqn_independent", "cpu", 0).training_dir(results))
    common = ["--results", str(results), "--figures", str(figs), "--no-progress", "--episode-steps", "40"]
    capsys.readouterr()
    assert main(["reproduce", "--preset", "cpu", "--jobs", "1", "--no-gifs", *common]) == 0
    out = capsys.readouterr().out
    # the headline (over seeds) first, the single runs after it
    assert out.index("tables/cpu/ (over training seeds)") < out.index("tables/quick/ (single runs)")
    assert not (paths.tables_dir(results) / "table_7_1.md").exists()  # every table belongs to its preset
    quick = (paths.tables_dir(results) / "quick" / "table_7_1.md").read_text()
    assert "| DQN, independent reward | last | 1 |" in quick  # the one quick run, as it is
    over_seeds = (paths.tables_dir(results) / "cpu" / "table_7_1.md").read_text()
    assert "DQN, independent reward" in over_seeds


@pytest.mark.slow
def test_two_snapshots_of_the_same_weights_are_flown_once_and_both_checked(tmp_path):
    import torch

    from experiments.committed import label_of, policy_fingerprint, revalidate_together, same_flights
    from experiments.lockstep import ModelPolicy, load_model

    results = tmp_path / "results"
    _tiny_results(results)
    last = paths.validation_dir("wildfire", "wildfire_dqn_independent__quick__seed0_last", results)
    best = last.with_name(TrainedRun("wildfire_dqn_independent", "quick", 0, "best").name)
    shutil.copytree(last, best)  # the best snapshot was the last one: the same model file, the same episodes
    folders = rep.validation_folders(results)
    groups = same_flights(folders, results)
    assert sorted(map(sorted, groups)) == sorted(
        [sorted([best, last])] + [[f] for f in folders if f not in (best, last)]
    )
    # (the cpu "seeds" hold the same model too, but are two runs: each is flown on its own)
    [group] = [g for g in groups if len(g) == 2]
    before = _bytes(results / "validation")
    checks = revalidate_together(group, results, report=False)
    assert [c.ok for c in checks] == [True, True] and [len(c.seeds) for c in checks] == [2, 2]
    assert checks[0].flown_with == "" and checks[1].flown_with == label_of(group[0])
    assert _bytes(results / "validation") == before  # both written as they were
    # a row of the second changed in its last bit: no longer the same committed rows, so flown apart; flown
    # together anyway, the shared flight finds it in that folder only
    _tamper(group[1] / paths.EPISODES_CSV, 10_001)
    assert sorted(same_flights([best, last], results)) == [[best], [last]]
    assert [c.differing for c in revalidate_together(group, results, report=False)] == [(), (10_001,)]

    # the weights decide: the same model gives one fingerprint, one changed weight another
    model = load_model(TrainedRun("wildfire_dqn_independent", "quick", 0).training_dir(results) / "model.zip")
    fingerprint = policy_fingerprint(ModelPolicy(model))
    assert policy_fingerprint(ModelPolicy(model, "another name")) == fingerprint
    with torch.no_grad():
        next(model.q_net.parameters()).view(-1)[0] += 1e-6
    assert policy_fingerprint(ModelPolicy(model)) != fingerprint
