"""The studies beyond the thesis: baselines per condition, seed-level tables, findings, figures, command line."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _budgets import RUN
from _results import write_episodes

from experiments import beyond, paths, stats, studies
from experiments.cli import main
from experiments.evidence import IncomparableError, verdict, welch_test
from experiments.runs import BaselineRun, TrainedRun, parse_run

SEEDS = list(range(10_000, 10_010))  # ten validation episodes per synthetic run
#: Episode offsets around a run's mean: they sum to zero, so the run's mean is exactly the one asked for.
SPREAD = np.linspace(-45.0, 45.0, len(SEEDS))


def episodes(mean: float, coverage: float | None = None, r4: float = -4.0) -> pd.DataFrame:
    """Ten episodes of mean metric ``mean`` (r4 constant, r1 the rest) and, optionally, a coverage column."""
    metric = mean + SPREAD
    df = pd.DataFrame({"seed": SEEDS, "metric": metric, "r1": metric + 30.0 - r4, "r2": -20.0, "r3": -10.0, "r4": r4})
    if coverage is not None:
        df["coverage"] = coverage + SPREAD / 1000.0
    df["steps"] = 50
    return df


def write_run(results: Path, experiment: str, seed: int, mean: float, snapshot: str = "best", **kw) -> Path:
    folder = paths.validation_dir("wildfire", TrainedRun(experiment, "cpu", seed, snapshot).name, results)
    return write_episodes(folder, episodes(mean, **kw))


def write_baseline(results: Path, name: str, mean: float, **kw) -> Path:
    return write_episodes(paths.validation_dir("wildfire", name, results), episodes(mean, **kw))


def synthetic_results(root: Path) -> Path:
    """Synthetic validations of a few runs of each study, and some of their baselines, under ``root``."""
    # observability at 100 m: DRQN (L = 8) clearly better than DQN on 3 seeds each; DRQN (L = 32) on one seed
    for seed, (drqn, dqn) in enumerate([(-2000.0, -2300.0), (-1990.0, -2290.0), (-2010.0, -2310.0)]):
        write_run(root, "wildfire_drqn_cam100", seed, drqn)
        write_run(root, "wildfire_dqn_cam100", seed, dqn)
    write_run(root, "wildfire_drqn32_cam100", 0, -2100.0)
    write_baseline(root, "heuristic__cam100", -2600.0)
    # swarm size: 5 drones with coverage, the thesis's 2 drones without (as the committed runs)
    for seed, (mean, cov, r4) in enumerate([(-6000.0, 0.5, -10.0), (-6500.0, 0.6, -20.0), (-7000.0, 0.7, -30.0)]):
        write_run(root, "wildfire_dqn_n5", seed, mean, coverage=cov, r4=r4)
    for seed, mean in enumerate([-1500.0, -1550.0, -1600.0]):
        write_run(root, "wildfire_dqn_independent", seed, mean)
        write_run(root, "wildfire_dqn_independent", seed, mean - 100.0, snapshot="last")
    write_baseline(root, "heuristic__n5", -7000.0, coverage=0.4)
    write_baseline(root, "heuristic", -2569.0)
    write_baseline(root, "random", -3540.0)
    # qmix: overlapping with team DQN, clearly below independent DQN (-1500 to -1600)
    for seed, mean in enumerate([-2050.0, -1950.0, -2250.0]):
        write_run(root, "wildfire_qmix", seed, mean)
    for seed, mean in enumerate([-2000.0, -2200.0, -1980.0]):
        write_run(root, "wildfire_dqn_team", seed, mean)
    return root


@pytest.fixture
def results(tmp_path: Path) -> Path:
    return synthetic_results(tmp_path / "results")


# -- baselines ---------------------------------------------------------------------------
def test_baseline_folders_name_the_one_condition_that_differs():
    assert BaselineRun("heuristic").name == "heuristic"
    assert BaselineRun("random", camera_range_m=500.0).name == "random"
    assert BaselineRun("random", n_drones=3).name == "random__n3"
    assert BaselineRun("heuristic", camera_range_m=100).name == "heuristic__cam100"
    assert BaselineRun("heuristic", camera_range_m=200.0).name == "heuristic__cam200"
    with pytest.raises(ValueError, match="one condition differs"):
        BaselineRun("heuristic", n_drones=3, camera_range_m=100)
    with pytest.raises(ValueError, match="unknown baseline 'greedy'"):
        BaselineRun("greedy")
    with pytest.raises(ValueError, match="n_drones must be a positive integer"):
        BaselineRun("random", n_drones=0)
    for name in ("heuristic", "random__n3", "heuristic__cam100"):
        assert parse_run(name).name == name


def test_the_heuristic_baseline_reads_the_reduced_camera():
    assert BaselineRun("heuristic", camera_range_m=100).make_policy().policy.ranges_m.max() == pytest.approx(100.0)
    assert BaselineRun("heuristic").make_policy().policy.ranges_m.max() == pytest.approx(500.0)
    assert BaselineRun("random").make_policy().describe() == {"kind": "random", "seed": 0}


def test_validate_baselines_flies_every_condition_once(tmp_path):
    short = {"seeds": [10_000], "env_params": {"episode_steps": 20}, "progress": False}
    written = beyond.validate_baselines("observability", tmp_path, **short)
    names = sorted(p.parent.name.split("-")[0] for p in written)
    assert names == [
        "heuristic",
        "heuristic__cam100",
        "heuristic__cam200",
        "random",
        "random__cam100",
        "random__cam200",
    ]
    assert all(p.is_relative_to(tmp_path / paths.SCRATCH) for p in written)  # other seeds and length: scratch
    [cam100] = [p for p in written if p.parent.name.startswith("heuristic__cam100")]
    record = json.loads((cam100.parent / "config.json").read_text())
    assert record["env_params"] == {"camera_max_range_m": 100.0, "episode_steps": 20} and record["n_drones"] == 2
    assert list(pd.read_csv(cam100).seed) == [10_000] and "coverage" not in pd.read_csv(cam100)
    assert beyond.validate_baselines("observability", tmp_path, **short) == []  # all there: nothing flown again
    assert beyond.validate_baselines("qmix", tmp_path, **short) == []  # the thesis's folders, already done

    swarm = beyond.validate_baselines("swarm_size", tmp_path, **{**short, "env_params": {"episode_steps": 5}})
    [n5] = [p for p in swarm if p.parent.name.startswith("random__n5")]
    assert json.loads((n5.parent / "config.json").read_text())["n_drones"] == 5
    assert 0.0 <= pd.read_csv(n5).coverage.iloc[0] <= 1.0 and len(swarm) == 8


def test_validate_baselines_refuses_a_folder_of_other_seeds(tmp_path):
    for name in paths.BASELINES:  # ten seeds where the thesis's 100 are asked for
        write_baseline(tmp_path, name, -2500.0)
    with pytest.raises(ValueError, match=r"holds the episodes of other seeds \(10 seeds; 100 asked for\)"):
        beyond.validate_baselines("qmix", tmp_path, progress=False)


# -- tables ------------------------------------------------------------------------------
def test_swarm_size_rows_per_seed_per_drone_and_coverage(results):
    table = beyond.build_study("swarm_size", "cpu", results)
    n5 = table.seeds[(table.seeds.n_drones == 5)].sort_values("seed")
    assert list(n5.mean_metric) == pytest.approx([-6000.0, -6500.0, -7000.0])
    assert list(n5.metric_per_drone) == pytest.approx([-1200.0, -1300.0, -1400.0])
    assert list(n5.mean_coverage) == pytest.approx([0.5, 0.6, 0.7])
    assert list(n5.r4_per_drone) == pytest.approx([-2.0, -4.0, -6.0])
    n2 = table.seeds[(table.seeds.n_drones == 2) & (table.seeds.snapshot == "best")]
    assert n2.mean_coverage.isna().all() and list(n2.metric_per_drone) == pytest.approx([-750.0, -775.0, -800.0])
    [note] = [n for n in table.notes if "no coverage column" in n]
    assert "wildfire_dqn_independent (best) seeds 0, 1, 2; wildfire_dqn_independent (last) seeds 0, 1, 2" in note
    assert note.endswith("; random; heuristic") and "heuristic__n5" not in note  # the thesis's baselines lack it

    [agg] = table.aggregates[(table.aggregates.n_drones == 5)].to_dict("records")
    means = [-6000.0, -6500.0, -7000.0]
    assert agg["seeds"] == 3 and agg["iqm"] == pytest.approx(stats.iqm(means))
    assert (agg["iqm_low"], agg["iqm_high"]) == pytest.approx(stats.bootstrap_ci(means))
    assert agg["per_drone_iqm"] == pytest.approx(stats.iqm(means) / 5)
    assert (agg["coverage_iqm_low"], agg["coverage_iqm_high"]) == pytest.approx(stats.bootstrap_ci([0.5, 0.6, 0.7]))
    assert agg["worst_seed"] == -7000.0 and agg["coverage_seeds"] == 3
    assert agg["heuristic"] == pytest.approx(-7000.0) and agg["heuristic_per_drone"] == pytest.approx(-1400.0)
    assert agg["heuristic_coverage"] == pytest.approx(0.4)
    assert agg["r4_per_drone_iqm"] == pytest.approx(stats.iqm([-2.0, -4.0, -6.0]))
    assert agg["heuristic_r4_per_drone"] == pytest.approx(-4.0 / 5)
    [base] = table.baselines[table.baselines.folder == "heuristic__n5"].to_dict("records")
    assert base["r4_per_drone"] == pytest.approx(-0.8)
    md = beyond.to_markdown(table)
    assert "r4 per drone IQM [95 % CI]" in md and f"| {stats.iqm([-2.0, -4.0, -6.0]):.1f} [" in md
    # coverage vs N = 2 cannot be measured (no seed at N = 2 has it); the metric per drone can
    tests = table.tests[(table.tests.n_drones_a == 5) & (table.tests.snapshot == "best")].set_index("quantity")
    assert tests.loc["metric_per_drone", "verdict"] == "worse" and "coverage" not in tests.index
    assert any(f.startswith("DQN (independent reward), mean coverage within 100 m, N = 5 vs N = 2: not yet")
               for f in table.findings)  # fmt: skip
    assert any("each drone scores lower with 5 drones than with 2 drones" in f for f in table.findings)


def test_findings_count_one_drone_in_the_singular():
    one, two = (beyond.Arm("swarm_size", n, "DQN", f"wildfire_dqn_n{n}") for n in (1, 2))
    assert studies._phrase("swarm_size", beyond.Comparison("coverage", one, two), "worse") == (
        "1 drone keeps less of the fire in view than 2 drones"
    )
    assert studies._phrase("swarm_size", beyond.Comparison("metric_per_drone", two, one), "better") == (
        "each drone scores higher with 2 drones than with 1 drone"
    )


def test_observability_findings_say_memory_helps_or_not_yet_measured(results):
    table = beyond.build_study("observability", "cpu", results)
    t = table.tests[(table.tests.a == studies.DRQN_8) & (table.tests.camera_range_m == 100)].iloc[0]
    at100 = [f for f in table.findings if f.startswith("At 100 m")]
    assert at100[0] == (
        "At 100 m, DRQN (L = 8) vs DQN: IQM -2000 vs -2300, P(DRQN (L = 8) > DQN) = 1.00 [1.00, 1.00], "
        f"per-seed Welch p = {t.seed_p:.2g}, over 3 and 3 seeds: memory helps."
    )
    assert at100[1].startswith(
        "At 100 m, DRQN (L = 32) vs DQN: not yet measured (1 seed(s) of DRQN (L = 32), 3 of DQN; at least 2 a side"
    )
    assert any(f.startswith("At 200 m, DRQN (L = 8) vs DQN: not yet measured (0 seed(s)") for f in table.findings)

    # the tests agree with the statistics module on the same numbers
    drqn, dqn = [-2000.0, -1990.0, -2010.0], [-2300.0, -2290.0, -2310.0]
    pooled = welch_test(np.concatenate([m + SPREAD for m in drqn]), np.concatenate([m + SPREAD for m in dqn]))
    assert (t.pooled_T, t.pooled_p) == pytest.approx(pooled[:2])
    assert (t.seed_T, t.seed_p) == pytest.approx(stats.seed_welch(drqn, dqn))
    assert (t.p_improvement_low, t.p_improvement_high) == pytest.approx(stats.probability_of_improvement_ci(drqn, dqn))
    assert t.verdict == "better" and t.seeds_a == 3 and t.p_improvement == 1.0

    # the runs that are missing are named, as are the baselines not validated yet
    assert any("no runs yet" in n and "wildfire_drqn32_cam200" in n for n in table.notes)
    assert any("heuristic__cam200" in n and "--validate-baselines" in n for n in table.notes)
    md = beyond.to_markdown(table)
    assert "| 200 m | DRQN (L = 32) | - | 0 | no runs yet |" in md and "memory helps" in md
    assert "heuristic__cam100 | 10 | -2600" in md


def test_qmix_findings_tell_no_difference_from_hurts(results):
    table = beyond.build_study("qmix", "cpu", results)
    team, independent = table.findings
    assert team.startswith("QMIX vs DQN (team reward): IQM") and team.endswith("no difference shown.")
    assert independent.endswith("centralized training hurts.")
    aggregates = table.aggregates.set_index("method")
    assert aggregates.loc["QMIX", "heuristic"] == pytest.approx(-2569.0)
    assert aggregates.loc["QMIX", "random"] == pytest.approx(-3540.0)


def test_a_benchmarl_algorithm_below_the_controller_is_named_with_its_curve(results):
    from experiments.runs import BenchmarlRun

    for seed, (mappo, ippo) in enumerate([(-2900.0, -1700.0), (-3000.0, -1750.0)]):
        write_episodes(BenchmarlRun("mappo", "cpu", seed).validation_dir(results), episodes(mappo))
        write_episodes(BenchmarlRun("ippo", "cpu", seed).validation_dir(results), episodes(ippo))
    curve = BenchmarlRun("mappo", "cpu", 1).training_dir(results)
    curve.mkdir(parents=True)
    pd.DataFrame({"swarm_steps": [48_000, 96_000], "mean_metric": [-3100.0, -2800.0]}).to_csv(
        curve / paths.EVALUATIONS_CSV, index=False
    )
    from experiments import storage
    from experiments.provenance import write_config

    write_config(curve, storage.stamp({"command": "benchmarl-train"}, curve, [paths.EVALUATIONS_CSV]))
    table = beyond.build_study("benchmarl", "cpu", results)
    [note] = [n for n in table.notes if "does not reach the controller" in n]  # IPPO beats it: no note
    assert note.startswith("BenchMARL MAPPO does not reach the controller at this budget: its best seed validates")
    assert "-2900 against the controller's -2569 (2 seed(s))" in note
    assert "peaked at -2800 (seed 1, 96,000 swarm steps)" in note
    assert note in beyond.to_markdown(table)


def test_the_wording_rule_needs_the_interval_and_the_test():
    assert verdict(2, 2, 1.0, 1.0, 0.3) == "no difference shown"  # 2 vs 2 seeds: [1, 1] by chance 1 in 6
    assert verdict(5, 5, 0.0, 0.2, 0.01) == "worse"
    assert verdict(5, 5, 0.3, 0.9, 0.01) == "no difference shown"
    assert verdict(5, 5, 0.6, 1.0, float("nan")) == "no difference shown"
    assert verdict(5, 1, 0.6, 1.0, 0.01) == "not yet measured"


def test_validations_of_another_camera_are_refused(results):
    # a 100 m DQN validated with the thesis's camera (as `validate` did before it took the experiment's camera)
    for folder in (results / "validation" / "wildfire").glob("*cam100*"):
        wrong = folder.name == "wildfire_dqn_cam100__cpu__seed1_best"
        params = {} if wrong else {"camera_max_range_m": 100.0}
        record = json.loads((folder / "config.json").read_text())  # keeps the digest: the CSV is unchanged
        (folder / "config.json").write_text(json.dumps({**record, "n_drones": 2, "env_params": params}))
    with pytest.raises(IncomparableError, match=r"wildfire_dqn_cam100__cpu__seed1_best.*environment parameters differ"):
        beyond.build_study("observability", "cpu", results)


def test_nothing_measured_is_reported_and_drawn(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    written = beyond.make_beyond(results, tmp_path / "tables", tmp_path / "figures")
    assert sorted(p.name for p in written if p.suffix == ".png") == sorted(beyond.FIGURE_NAMES.values())
    assert all(p.is_file() and p.stat().st_size > 0 for p in written) and len(written) == 5 * len(beyond.STUDIES)
    md = (tmp_path / "tables" / "qmix.md").read_text()
    assert "| QMIX | - | 0 | no runs yet |" in md
    assert "QMIX vs DQN (team reward): not yet measured (0 seed(s) of QMIX, 0 of DQN (team reward)" in md
    assert "no validation yet" in md
    assert pd.read_csv(tmp_path / "tables" / "swarm_size_seeds.csv").empty


def test_tables_are_byte_identical_when_made_again_and_figures_drawn(results, tmp_path):
    out, figures = tmp_path / "tables", tmp_path / "figures"
    first = beyond.make_beyond(results, out, figures)
    tables = {p: p.read_bytes() for p in first if p.suffix != ".png"}
    second = beyond.make_beyond(results, out, figures)
    assert first == second and all(p.read_bytes() == data for p, data in tables.items())
    assert all(p.stat().st_size > 10_000 for p in first if p.suffix == ".png")
    aggregates = pd.read_csv(out / "observability.csv")
    # 100 m: DQN, DRQN (L = 8), DRQN (L = 32); 500 m: DQN best and last
    assert list(zip(aggregates.camera_range_m, aggregates.method, aggregates.snapshot)) == [
        (500, "DQN", "best"),
        (500, "DQN", "last"),
        (100, "DQN", "best"),
        (100, "DRQN (L = 8)", "best"),
        (100, "DRQN (L = 32)", "best"),
    ]
    assert len(pd.read_csv(out / "swarm_size.csv")) == 3  # N = 5 (best) and N = 2 (best, last)


def test_unknown_study_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="unknown study 'size'; choose one of observability, swarm_size, qmix"):
        beyond.make_beyond(tmp_path, tmp_path / "t", tmp_path / "f", studies=["size"])


# -- command line ------------------------------------------------------------------------
def test_the_beyond_command_writes_tables_figures_and_a_record(results, tmp_path, capsys, monkeypatch):
    asked = []
    monkeypatch.setattr(beyond, "validate_baselines", lambda study, res, progress: asked.append(study) or [])
    out, figures = tmp_path / "tables", tmp_path / "figures"
    args = ["beyond", "--results", str(results), "--tables-out", str(out), "--figures-out", str(figures)]
    assert main([*args, "--study", "qmix", "--study", "observability", "--validate-baselines", "--no-progress"]) == 0
    assert asked == ["qmix", "observability"]
    printed = capsys.readouterr().out.split()
    assert (figures / "beyond_qmix.png").as_posix() in printed and (out / "observability.md").as_posix() in printed
    assert not (out / "swarm_size.csv").exists()
    record = json.loads((out / "config.json").read_text())
    assert record["command"] == "beyond" and record["studies"] == ["qmix", "observability"]
    assert main([*args, "--study", "qmix", "observability"]) == 0  # the same tables: the record that made them stays
    assert json.loads((out / "config.json").read_text()) == record
    assert main(args) == 0  # all three studies
    assert (out / "swarm_size.md").is_file() and (figures / "beyond_swarm_size.png").is_file()
    assert build_choices() == list(beyond.STUDIES)


def build_choices() -> list[str]:
    from experiments.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return list(next(a for a in sub.choices["beyond"]._actions if a.dest == "studies").choices)


def test_the_beyond_command_refuses_incomparable_validations(results, tmp_path, capsys):
    config = results / "validation" / "wildfire" / "heuristic" / "config.json"
    config.write_text(json.dumps({**json.loads(config.read_text()), "n_drones": 3}))  # the CSV still matches
    args = ["beyond", "--results", str(results), "--tables-out", str(tmp_path / "t"), "--study", "qmix"]
    assert main([*args, "--figures-out", str(tmp_path / "f")]) == 2
    assert "swarm sizes differ" in capsys.readouterr().err


def test_validate_flies_a_trained_model_in_its_own_environment(tmp_path, monkeypatch):
    """A 100 m camera model is validated with its 100 m camera, and --episode-steps on top."""
    import experiments.validate
    from experiments.config import get_config
    from experiments.train import train

    results = tmp_path / "results"
    cfg = get_config("wildfire_dqn_cam100", "cpu").replace(**{**RUN, "total_swarm_steps": 100, "eval_every": None})
    train(cfg, 0, paths.run_dir("wildfire_dqn_cam100", "cpu", 0, results), progress=False, tensorboard=False)
    captured = {}

    def fake_run_validation(policy, task, folder, seeds, n_drones, env_params, **kw):
        captured.update(env_params=env_params, n_drones=n_drones, seeds=list(seeds))
        return pd.DataFrame({"metric": [-1.0, -2.0]})

    monkeypatch.setattr(experiments.validate, "run_validation", fake_run_validation)
    common = ["--preset", "cpu", "--results", str(results), "--no-progress", "--n-seeds", "2"]
    assert main(["validate", "wildfire_dqn_cam100", *common, "--episode-steps", "7"]) == 0
    assert captured == {"env_params": {"camera_max_range_m": 100.0, "episode_steps": 7}, "n_drones": 2,
                        "seeds": [10_000, 10_001]}  # fmt: skip
    assert main(["validate", "heuristic", *common]) == 0  # a baseline: the command line's environment only
    assert captured["env_params"] == {}


def test_the_beyond_command_explains_itself(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["beyond", "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert "--validate-baselines" in text and "observability, swarm_size, qmix" in text
