"""Tests of the experiment layer: configs, tables, validation determinism, and smoke runs of every command."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _budgets import TINY
from _results import write_episodes

from experiments import paths
from experiments.cli import main
from experiments.config import (
    COVERAGE_RANGE_M,
    EXPERIMENTS,
    VALIDATION_SEEDS,
    ExperimentConfig,
    check_training_seed,
    get_config,
)
from experiments.evidence import IncomparableError, welch_test
from experiments.lockstep import HeuristicLockstep, ModelPolicy, RandomPolicy, load_model
from experiments.options import add_config_options, config_from_args
from experiments.runs import TrainedRun
from experiments.tables import build_table, make_tables, to_markdown, write_table
from experiments.validate import read_episodes, validate_policy, write_validation

REPO = Path(__file__).resolve().parents[1]


def flood_available() -> bool:
    from experiments.reproduce import task_available

    return task_available("flood")


# -- configs ---------------------------------------------------------------------------------
def test_thesis_presets_are_the_thesis_hyperparameters():
    for name in EXPERIMENTS:
        cfg = get_config(name, "thesis")
        a = cfg.algo
        assert (a.total_swarm_steps, a.batch_size, a.train_every, a.target_update_every) == (3_000_000, 2000, 100, 1000)
        assert (a.learning_starts, a.buffer_size, a.exploration_fraction) == (10_000, 100_000, 0.7)
        assert (a.exploration_initial_eps, a.exploration_final_eps, a.learning_rate, a.gamma) == (1.0, 0.1, 5e-4, 0.99)
        assert (cfg.net, cfg.device, cfg.n_envs, a.max_grad_norm) == ("thesis", "auto", 1, 10.0)
        # two drones, as the thesis flew, except in the swarm-size study (beyond the thesis)
        assert cfg.n_drones == (int(name.rpartition("_n")[2]) if name.startswith("wildfire_dqn_n") else 2)
        assert not cfg.changes_from_preset() and cfg.label == "thesis"
    assert get_config("wildfire_dqn_team", "thesis").reward_scheme == "team"
    assert get_config("wildfire_drqn", "thesis").algo.trace_length == 8
    assert get_config("flood_dqn", "thesis").task == "flood"


def test_quick_presets_use_the_compact_net_and_a_smaller_budget():
    for name in EXPERIMENTS:
        q, t = get_config(name, "quick"), get_config(name, "thesis")
        assert q.net == "compact" and q.algo.total_swarm_steps < t.algo.total_swarm_steps
        assert q.label == "quick" and not q.changes_from_preset()
        assert (q.task, q.reward_scheme, q.algorithm) == (t.task, t.reward_scheme, t.algorithm)
    with pytest.raises(TypeError, match="unknown experiment setting"):
        get_config("flood_dqn", "quick").replace(batchsize=3)


def test_training_seed_must_be_a_non_negative_integer():
    assert VALIDATION_SEEDS == tuple(range(10_000, 10_100))
    cfg = get_config("wildfire_dqn_independent", "quick")
    check_training_seed(cfg, 0)
    check_training_seed(cfg, 10_000)  # streams are tagged: an integer seed cannot meet a validation episode
    for bad in (-1, 1.5, True, "0"):
        with pytest.raises(ValueError, match="training seed"):
            check_training_seed(cfg, bad)


def test_command_line_options_come_from_the_config():
    ap = argparse.ArgumentParser()
    ap.add_argument("experiment")
    ap.add_argument("--preset", default="quick")
    add_config_options(ap)
    args = ap.parse_args(["wildfire_drqn", "--batch-size", "64", "--burn-in", "none", "--lstm-hidden-size", "32"])
    cfg = config_from_args(args)
    assert (cfg.algo.batch_size, cfg.algo.burn_in, cfg.algo.lstm_hidden_size) == (64, None, 32)
    assert cfg.label == "quick*" and set(cfg.changes_from_preset()) == {"batch_size", "lstm_hidden_size"}
    assert config_from_args(ap.parse_args(["flood_dqn"])) == get_config("flood_dqn", "quick")


def test_the_algorithm_config_is_composed_not_repeated():
    from algorithms.drqn import DRQNConfig
    from algorithms.madqn import SwarmDQNConfig

    dqn, drqn = get_config("wildfire_dqn_independent", "quick"), get_config("wildfire_drqn", "quick")
    assert type(dqn.algo) is SwarmDQNConfig and type(drqn.algo) is DRQNConfig
    assert (dqn.algorithm, drqn.algorithm) == ("dqn", "drqn")
    # no algorithm setting is a field of the experiment config itself
    assert not set(ExperimentConfig.own_names()) & {f.name for f in dataclasses.fields(DRQNConfig)}
    # flat names reach the object that holds them
    cfg = dqn.replace(batch_size=64, net="thesis", tau=0.5)
    assert (cfg.algo.batch_size, cfg.net, cfg.algo.tau, cfg.algo.gamma) == (64, "thesis", 0.5, dqn.algo.gamma)
    assert cfg.changes_from_preset() == {"batch_size": 64, "net": "thesis", "tau": 0.5}
    with pytest.raises(TypeError, match="trace_length: DRQN only"):
        dqn.replace(trace_length=20)
    with pytest.raises(ValueError, match="batch_size must be a positive integer"):  # the algorithm's own check
        dqn.replace(batch_size=0)
    # switching the algorithm keeps the shared settings and adds the recurrent ones' defaults
    switched = dqn.replace(algorithm="drqn", trace_length=20)
    assert type(switched.algo) is DRQNConfig and switched.algo.trace_length == 20
    assert switched.algo.batch_size == dqn.algo.batch_size and switched.algo.burn_in is None
    assert switched.replace(algorithm="dqn").algo == dqn.algo


def test_configs_round_trip_and_old_flat_configs_still_load():
    for name in EXPERIMENTS:
        for preset in ("thesis", "quick"):
            cfg = get_config(name, preset)
            assert ExperimentConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    # the flat layout of earlier runs: every setting at the top, DQN runs with unused DRQN fields
    old = {
        **{k: v for k, v in get_config("flood_dqn", "quick").flat().items() if k not in ("tau", "double_q")},
        "trace_length": 8,
        "burn_in": None,
        "lstm_hidden_size": None,
        "n_lstm_layers": 1,
    }
    assert ExperimentConfig.from_dict(old) == get_config("flood_dqn", "quick")
    with pytest.raises(ValueError, match="unknown experiment setting"):
        ExperimentConfig.from_dict({**old, "batchsize": 3})
    committed = sorted((REPO / "results" / "training").glob("*/quick_seed0/config.json"))
    for path in committed:  # the committed runs, written with the flat layout
        record = json.loads(path.read_text())
        assert "algo" not in record["config"]
        assert ExperimentConfig.from_dict(record["config"]) == get_config(record["experiment"], "quick")


def test_dqn_experiments_refuse_drqn_options_on_the_command_line(capsys):
    assert main(["train", "wildfire_dqn_independent", "--trace-length", "20", "--print-config"]) == 2
    assert "DRQN only" in capsys.readouterr().err
    assert main(["train", "wildfire_drqn", "--trace-length", "20", "--double-q", "false", "--print-config"]) == 0
    out = capsys.readouterr().out
    assert "trace_length = 20" in out and "double_q = False" in out and "algorithm = 'drqn'" in out


# -- tables ----------------------------------------------------------------------------------
def _write_episodes(results: Path, task: str, policy: str, metrics: list[float]) -> None:
    m = np.asarray(metrics, dtype=float)
    df = pd.DataFrame(
        {
            "seed": 10_000 + np.arange(len(m)),
            "metric": m,
            "r1": m / 2,
            "r2": m / 4,
            "r3": m / 8,
            "r4": m / 8,
            "steps": 5000,
        }
    )
    write_episodes(paths.validation_dir(task, policy, results), df)


def test_table_7_1_from_synthetic_csvs_matches_a_hand_computed_welch_test(tmp_path):
    """One training seed per method is the n = 1 case of the tables over seeds: the pooled Welch test is the thesis's."""
    independent, team = [1.0, 2.0, 3.0, 4.0], [2.0, 4.0, 6.0, 4.0]
    _write_episodes(tmp_path, "wildfire", "wildfire_dqn_independent__quick__seed0_last", independent)
    _write_episodes(tmp_path, "wildfire", "wildfire_dqn_team__quick__seed0_last", team[:3])
    _write_episodes(tmp_path, "wildfire", "random", [-10.0, -12.0, -11.0, -10.0])
    _write_episodes(tmp_path, "wildfire", "heuristic", [-5.0, -6.0, -5.0, -6.0])
    with pytest.raises(IncomparableError, match="seeds differ"):  # compare refuses samples of other seeds
        make_tables(tmp_path, "quick", names=["table_7_1"])
    shutil.rmtree(paths.validation_dir("wildfire", "wildfire_dqn_team__quick__seed0_last", tmp_path))
    _write_episodes(tmp_path, "wildfire", "wildfire_dqn_team__quick__seed0_last", team)
    table = build_table("table_7_1", "quick", tmp_path)

    # by hand: means 2.5 and 4, variances 5/3 and 8/3, standard error sqrt(5/12 + 8/12) = sqrt(13/12)
    t_hand = (2.5 - 4.0) / math.sqrt(13 / 12)
    dof_hand = (13 / 12) ** 2 / ((5 / 12) ** 2 / 3 + (8 / 12) ** 2 / 3)
    assert welch_test(independent, team)[0] == pytest.approx(t_hand, rel=1e-12)
    assert welch_test(independent, team)[2] == pytest.approx(dof_hand, rel=1e-12)
    row = table.tests.iloc[0]
    assert (row.a, row.b, row.snapshot) == ("DQN, independent reward", "DQN, team reward", "last")
    assert row.pooled_T == pytest.approx(t_hand, rel=1e-12)
    assert row.pooled_p == pytest.approx(welch_test(independent, team)[1], rel=1e-12)
    assert (row.seeds_a, row.seeds_b, row.verdict) == (1, 1, "not yet measured")  # one seed a side
    aggregates = table.aggregates.set_index("method")
    assert aggregates.loc["DQN, team reward", "iqm"] == pytest.approx(4.0)
    assert aggregates.loc["DQN, team reward", ["iqm_low", "iqm_high"]].tolist() == [4.0, 4.0]  # n = 1: its value
    assert table.baselines.set_index("method").loc["random policy", "mean_metric"] == pytest.approx(-10.75)

    write_table(table, tmp_path / "out")
    md = (tmp_path / "out" / "table_7_1.md").read_text()
    assert "**quick**" in md and "random policy" in md and "hand-written controller" in md
    assert f"{t_hand:.2f}" in md and "not yet measured" in md
    again = pd.read_csv(tmp_path / "out" / "table_7_1_tests.csv")
    assert again["pooled_T"].iloc[0] == pytest.approx(t_hand, rel=1e-5)
    # a pure function of the CSVs: the same files give the same table
    assert to_markdown(build_table("table_7_1", "quick", tmp_path)) == md


def test_tables_note_missing_policies_instead_of_failing(tmp_path):
    (tmp_path / "validation").mkdir()
    table = build_table("table_drqn_vs_dqn", "quick", tmp_path)
    assert table.aggregates.empty and table.tests.empty
    assert any("wildfire_drqn" in n for n in table.notes) and any("controller" in n for n in table.notes)


def test_welch_matches_scipy_on_random_samples():
    from scipy import stats

    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 1, 100), rng.normal(0.3, 2, 80)
    t, p, _ = welch_test(a, b)
    ref = stats.ttest_ind(a, b, equal_var=False)
    assert (t, p) == (ref.statistic, ref.pvalue)


# -- validation ------------------------------------------------------------------------------
SHORT = {"episode_steps": 120}


def test_validation_rows_sum_the_reward_terms():
    df = validate_policy(HeuristicLockstep(), "wildfire", seeds=[10_000, 10_001], env_params=SHORT, progress=False)
    assert list(df.seed) == [10_000, 10_001] and (df.steps == 120).all()
    np.testing.assert_allclose(df.metric, df[["r1", "r2", "r3", "r4"]].sum(axis=1), rtol=1e-12)
    assert (df.metric < 0).all()


@pytest.mark.parametrize("make_policy", [HeuristicLockstep, lambda: RandomPolicy(3)], ids=["heuristic", "random"])
def test_baselines_validate_the_same_whichever_seeds_run_together(make_policy):
    seeds = [10_000, 10_001, 10_002]
    together = validate_policy(make_policy(), "wildfire", seeds, env_params=SHORT, progress=False)
    alone = pd.concat(
        [validate_policy(make_policy(), "wildfire", [s], env_params=SHORT, progress=False) for s in seeds]
    )
    pd.testing.assert_frame_equal(together, alone.reset_index(drop=True), check_exact=True)


@pytest.mark.parametrize("task", ["wildfire", "flood"])
def test_validations_fly_the_cells_of_seeds_seen_before_from_the_replay_with_the_same_rows(task, monkeypatch):
    from experiments import validate
    from surveillance_env.world import CellReplay

    fresh = CellReplay()
    monkeypatch.setattr(validate, "_CELLS", fresh)
    assert validate.cell_replay() is fresh
    seeds = [10_000, 10_001]
    first = validate_policy(HeuristicLockstep(), task, seeds, env_params=SHORT, progress=False)
    assert fresh.recorded == 2 and fresh.hits == 0
    again = validate_policy(RandomPolicy(3), task, seeds[::-1], env_params=SHORT, progress=False)
    assert fresh.hits == 2
    second = validate_policy(HeuristicLockstep(), task, seeds, env_params=SHORT, progress=False)
    assert fresh.hits == 4 and fresh.recorded == 2
    pd.testing.assert_frame_equal(first, second, check_exact=True)
    monkeypatch.setattr(validate, "_CELLS", CellReplay(max_bytes=0))  # keeps nothing: every cell model runs
    pd.testing.assert_frame_equal(
        again, validate_policy(RandomPolicy(3), task, seeds[::-1], env_params=SHORT, progress=False), check_exact=True
    )
    assert validate.cell_replay().hits == 0


def _tiny_model(algorithm: str = "dqn"):
    from experiments.train import make_env, make_model

    cfg = get_config("wildfire_drqn" if algorithm == "drqn" else "wildfire_dqn_independent", "quick")
    cfg = cfg.replace(n_envs=1, episode_steps=50, total_swarm_steps=100, learning_starts=50, batch_size=32)
    return make_model(cfg, make_env(cfg, 0), seed=0)


@pytest.mark.parametrize("algorithm", ["dqn", "drqn"])
def test_model_validation_is_bit_for_bit_reproducible(tmp_path, algorithm):
    model = _tiny_model(algorithm)
    model.save(tmp_path / "model.zip")
    seeds = [10_000, 10_001, 10_002]
    # chunk_rows=4: the 6 drone rows make one full and one padded network call
    policy = ModelPolicy(model, "tiny", chunk_rows=4)
    first = validate_policy(policy, "wildfire", seeds, env_params=SHORT, progress=False)
    write_validation(first, tmp_path / "val", policy, "wildfire", 2, SHORT, 0.0)
    stored = read_episodes(tmp_path / "val" / paths.EPISODES_CSV)
    pd.testing.assert_frame_equal(stored, first, check_exact=True)

    reloaded = ModelPolicy(load_model(tmp_path / "model.zip"), "tiny", chunk_rows=4)
    for subset in ([10_001], [10_002, 10_000]):
        again = validate_policy(reloaded, "wildfire", subset, env_params=SHORT, progress=False).set_index("seed")
        pd.testing.assert_frame_equal(again, stored.set_index("seed").loc[subset], check_exact=True)


class _Recorder:
    """A lockstep wrapper that keeps every observation it passes on and every action it gets back."""

    def __init__(self, policy):
        self.policy, self.name = policy, policy.name
        self.observations, self.actions = [], []

    def start(self, seeds, n_drones):
        self.policy.start(seeds, n_drones)

    def act(self, observation):
        self.observations.append({k: v.copy() for k, v in observation.items()})
        self.actions.append(self.policy.act(observation))
        return self.actions[-1]


def test_validate_model_flies_what_wrap_returns_and_records_the_model(tmp_path):
    from experiments.validate import validate_model

    model = _tiny_model()
    model.metadata = {"experiment": "wildfire_dqn_independent", "training_seed": 3}
    cfg = get_config("wildfire_dqn_independent", "quick")
    wrapped = []

    class Passing(_Recorder):
        def describe(self):
            return self.policy.describe()

    def wrap(policy):
        wrapped.append(Passing(policy))
        return wrapped[-1]

    df = validate_model(
        model, tmp_path / "m.zip", "tiny", cfg, tmp_path / "val", [10_000, 10_001], SHORT, progress=False, wrap=wrap
    )
    [recorder] = wrapped
    assert len(recorder.actions) == SHORT["episode_steps"]  # every step went through the wrapper
    assert all(a.shape == (4,) for a in recorder.actions)  # 2 episodes x 2 drones: N from the model, not the wrapper
    plain = validate_policy(ModelPolicy(model, "tiny"), "wildfire", [10_000, 10_001], env_params=SHORT, progress=False)
    pd.testing.assert_frame_equal(df, plain, check_exact=True)
    record = json.loads((tmp_path / "val" / "config.json").read_text())
    assert record["model_metadata"] == model.metadata and record["experiment"] == "wildfire_dqn_independent"


def _float64_q_independently(model, observations):
    """Q-values (T, rows, actions) of the steps ``observations``, from ``model.q_net.double()`` on a copy.

    All steps and rows in one batch; a DRQN runs its LSTM over each drone's whole sequence at once
    (from the zero state), not step by step.
    """
    import copy

    import torch as th

    net = copy.deepcopy(model.q_net).double()
    steps, rows = len(observations), len(observations[0]["image"])
    obs = {k: th.as_tensor(np.stack([o[k] for o in observations]), dtype=th.float64) for k in ("image", "features")}
    with th.no_grad():
        if not hasattr(net, "lstm"):
            flat = {k: v.reshape(steps * rows, *v.shape[2:]) for k, v in obs.items()}
            return net.q_net(net.features_extractor(flat)).reshape(steps, rows, -1).numpy()
        seq = {k: v.transpose(0, 1).reshape(rows * steps, *v.shape[2:]) for k, v in obs.items()}  # drone-major
        x = net.pre_lstm(net.features_extractor(seq)).reshape(rows, steps, -1)
        out, _ = net.lstm(x)
        return net.q_out(out).transpose(0, 1).numpy()


def _undecided_tiny_model(algorithm: str):
    """:func:`_tiny_model` with its output bias shifted so that it takes both actions about equally often.

    (Barely trained, it would take one action everywhere; here the two Q-values are close at many steps.)
    """
    import torch as th

    from surveillance_env import SurveillanceEnv
    from surveillance_env.rollout import rollout

    model = _tiny_model(algorithm)
    envs = [SurveillanceEnv("wildfire", n_drones=2, episode_steps=60) for _ in range(3)]
    recorder = _Recorder(HeuristicLockstep())
    rollout(envs, recorder, [10_000, 10_001, 10_002])
    obs = {k: np.concatenate([o[k] for o in recorder.observations]) for k in ("image", "features")}
    q = model.q_values(obs, episode_start=np.ones(len(obs["image"]), bool))[0] if algorithm == "drqn" else None
    q = model.q_values(obs) if q is None else q
    out = model.q_net.q_out if algorithm == "drqn" else model.q_net.q_net[-1]
    with th.no_grad():
        out.bias[1] -= float(np.median(q[:, 1] - q[:, 0]))
    return model


@pytest.mark.parametrize("algorithm", ["dqn", "drqn"])
def test_model_policy_acts_on_float64_q_values_and_leaves_the_model_alone(monkeypatch, algorithm):
    import torch as th

    model = _undecided_tiny_model(algorithm)
    weights = {k: v.clone() for k, v in model.policy.state_dict().items()}
    policy = ModelPolicy(model, "tiny", chunk_rows=4, certified=False)  # every row's Q-values (certified: below)
    q_seen = []
    q_values = policy.q_values
    monkeypatch.setattr(policy, "q_values", lambda obs: q_seen.append(q_values(obs)) or q_seen[-1])
    recorder = _Recorder(policy)
    validate_policy(recorder, "wildfire", [10_000, 10_001, 10_002], env_params={"episode_steps": 60}, progress=False)
    actions, q_policy = np.stack(recorder.actions), np.stack(q_seen)
    q_ref = _float64_q_independently(model, recorder.observations)

    assert q_policy.dtype == np.float64
    # float64 through and through (a float32 network or LSTM state would be ~1e-7 off)
    np.testing.assert_allclose(q_policy, q_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(actions, q_ref.argmax(axis=2))
    np.testing.assert_array_equal(actions, q_policy.argmax(axis=2))
    assert set(np.unique(actions)) == {0, 1}  # both actions are taken: the comparison means something
    # the copy is the model's network: its own float32 Q-values agree to float32 precision
    first = recorder.observations[0]
    q32 = model.q_values(first, episode_start=np.ones(6, bool))[0] if algorithm == "drqn" else model.q_values(first)
    assert q32.dtype == np.float32
    np.testing.assert_allclose(q32, q_policy[0], rtol=1e-5, atol=1e-5)
    assert not np.array_equal(q32, q_policy[0])
    # the caller's model keeps its float32 weights, unchanged, and its float32 forward
    after = model.policy.state_dict()
    assert after.keys() == weights.keys()
    for key, value in weights.items():
        assert after[key].dtype == th.float32 and after[key].device.type == "cpu"
        assert th.equal(after[key], value), key
    assert all(p.dtype == th.float32 for p in model.policy.parameters())
    assert model.predict(first, episode_start=np.ones(6, bool), deterministic=True)[0].shape == (6,)
    assert policy.describe()["q_values"] == "float64, cpu" and policy.describe()["actions"] == "float64"


@pytest.mark.parametrize("algorithm", ["dqn", "drqn"])
def test_model_policy_rows_do_not_depend_on_their_batch(algorithm, random_obs):
    model = _tiny_model(algorithm)
    steps = [random_obs(10, image_shape=(1, 30, 40), seed=t) for t in range(4)]  # 5 episodes x 2 drones

    def run(episodes):
        """Q-values of every step when only ``episodes`` (rows 2e, 2e + 1 of ``steps``) fly, in that order."""
        policy = ModelPolicy(model, "tiny", chunk_rows=4)  # 10 rows: batches of 4, 4 and 2 (+2 padding)
        policy.start(episodes, 2)
        rows = [r for e in episodes for r in (2 * e, 2 * e + 1)]
        return np.stack([policy.q_values({k: v[rows] for k, v in obs.items()}) for obs in steps])

    everyone = run([0, 1, 2, 3, 4])
    for episodes in ([3], [4], [3, 0, 1], [4, 3, 2, 1, 0], [2, 4]):
        rows = [r for e in episodes for r in (2 * e, 2 * e + 1)]
        np.testing.assert_array_equal(run(episodes), everyone[:, rows], err_msg=f"episodes {episodes}")  # bit for bit


@pytest.mark.parametrize("algorithm", ["dqn", "drqn"])
def test_model_policy_breaks_exact_ties_with_action_0_and_resolves_float64_gaps(algorithm, random_obs):
    model = _tiny_model(algorithm)
    policy = ModelPolicy(model, "tiny", chunk_rows=4, certified=False)  # the float64 copy is edited below
    out = policy.net.q_out if algorithm == "drqn" else policy.net.q_net[-1]
    obs = random_obs(6, image_shape=(1, 30, 40))
    out.weight.data.zero_()
    out.bias.data[:] = -50.0
    policy.start([0, 1, 2], 2)
    assert (policy.act(obs) == 0).all()
    out.bias.data[1] = -50.0 + 1e-11  # a gap that float32 cannot see at Q = -50 (spacing 4e-6)
    assert (policy.act(obs) == 1).all()
    assert (model.q_values(obs)[0] if algorithm == "drqn" else model.q_values(obs)).std() > 0  # the model is intact


def test_certified_actions_break_exact_ties_with_action_0_and_see_the_smallest_float32_gap(random_obs):
    import torch as th

    model = _tiny_model("dqn")
    obs = random_obs(6, image_shape=(1, 30, 40))
    obs["image"] = (obs["image"] > 0.5).astype(np.uint8)
    out = model.q_net.q_net[-1]
    with th.no_grad():
        out.weight.zero_()
        out.bias[:] = -50.0
    tied = ModelPolicy(model, "tiny", chunk_rows=4)
    assert tied.certificate is not None
    assert (tied.act(obs) == 0).all()  # a gap of exactly 0 is never certified: float64 breaks the tie
    assert tied.certificate.rows_certified == 0
    with th.no_grad():
        out.bias[1] = float(np.nextafter(np.float32(-50.0), np.float32(0)))  # 4e-6 above: float32's spacing
    close = ModelPolicy(model, "tiny", chunk_rows=4)
    assert (close.act(obs) == 1).all() and close.certificate.rows_certified == 6


def _committed(task: str, policy: str) -> Path:
    return paths.validation_csv(task, policy, REPO / "results")


@pytest.mark.parametrize("baseline", ["heuristic", "random"])
def test_committed_baseline_validation_is_reproduced_exactly(baseline):
    csv = _committed("wildfire", baseline)
    if not csv.is_file():
        pytest.skip(f"no committed {csv.relative_to(REPO)}")
    stored = read_episodes(csv).set_index("seed")
    policy = HeuristicLockstep() if baseline == "heuristic" else RandomPolicy(0)
    seeds = list(stored.index[:2])
    coverage = {"coverage": True, "coverage_range_m": COVERAGE_RANGE_M} if "coverage" in stored else {}
    again = validate_policy(policy, "wildfire", seeds, progress=False, **coverage).set_index("seed")
    pd.testing.assert_frame_equal(again, stored.loc[seeds], check_exact=True)


def _committed_seed_validations() -> list[str]:
    """Committed validation folders of multi-seed runs (EXP__PRESET__seedS_SNAP) that the test below checks.

    Of the thesis's experiments, the folder ``reproduce`` checks by default
    (:func:`experiments.reproduce.sample_folders`: one model per experiment and preset); of the
    experiments beyond the thesis, one folder of all of them (the smallest SHA-256 of its name,
    as ``sample_folders`` chooses). A sampled episode costs about a minute of one core, so the
    test's cost stays flat as runs and experiments accumulate; ``reproduce`` checks one folder of
    every experiment and ``reproduce --every-folder`` all of them.
    """
    from experiments.committed import _digest, sample_folders
    from experiments.config import THESIS_EXPERIMENTS
    from experiments.runs import parse_run

    root = REPO / "results" / "validation"
    # the quick preset's single runs are checked by the test below
    folders = [
        p.parent
        for p in root.glob("*/*/config.json")
        if isinstance(run := parse_run(p.parent.name), TrainedRun) and run.preset != "quick"
    ]
    thesis = [f for f in folders if parse_run(f.name).experiment in THESIS_EXPERIMENTS]
    beyond = [f for f in folders if f not in thesis]
    chosen = sample_folders(thesis) + ([min(beyond, key=lambda f: _digest(f.name))] if beyond else [])
    return sorted(f.relative_to(root).as_posix() for f in chosen)


@pytest.mark.slow
@pytest.mark.parametrize("folder", _committed_seed_validations())
def test_committed_seed_run_validation_is_reproduced_exactly(folder):
    """The episodes ``reproduce`` samples of a committed seed run, flown again, equal the committed rows."""
    from experiments.committed import check_committed

    check = check_committed(REPO / "results" / "validation" / folder, results=REPO / "results")
    assert len(check.seeds) == 2
    assert check.ok, check.details


@pytest.mark.slow
@pytest.mark.parametrize("experiment", list(EXPERIMENTS))
def test_committed_model_validation_is_reproduced_exactly(experiment):
    cfg = get_config(experiment, "quick")
    model = TrainedRun(experiment, "quick", 0, "last").model_file(REPO / "results")
    csv = _committed(cfg.task, TrainedRun(experiment, "quick", 0, "last").name)
    if not (model.is_file() and csv.is_file()):
        pytest.skip(f"no committed quick model and validation of {experiment}")
    stored = read_episodes(csv).set_index("seed")
    seeds = list(stored.index[:2])
    policy = ModelPolicy(load_model(model), experiment)
    again = validate_policy(policy, cfg.task, seeds, progress=False).set_index("seed")
    pd.testing.assert_frame_equal(again, stored.loc[seeds], check_exact=True)


# -- the command line ------------------------------------------------------------------------
@pytest.mark.parametrize("command", ["train", "validate", "compare", "figures", "reproduce", "report"])
def test_every_command_explains_itself(command, capsys):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"])
    assert exc.value.code == 0
    assert len(capsys.readouterr().out) > 300


def test_module_help_lists_the_commands():
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "experiments", "--help"], capture_output=True, text=True, cwd=REPO, check=True
    )
    for command in ("train", "validate", "compare", "figures", "reproduce"):
        assert command in out.stdout


def test_smoke_train_validate_compare_figures(tmp_path):
    results = tmp_path / "results"
    common = ["--results", str(results), "--no-progress"]
    # shortened runs go under scratch/ unless sent elsewhere: here into the folders compare reads
    run = paths.run_dir("wildfire_dqn_independent", "quick", 0, results)
    assert main(["train", "wildfire_dqn_independent", *TINY, *common, "--out", str(run)]) == 0
    record = json.loads((run / "config.json").read_text())
    assert record["status"] == "finished" and record["seed"] == 0 and record["package_version"]
    assert "git_commit" in record and record["config"]["algo"]["total_swarm_steps"] == 240
    assert record["git_dirty"] in (True, False)  # this test runs inside the repository
    assert ExperimentConfig.from_dict(record["config"]).algo.total_swarm_steps == 240
    assert record["changed_from_preset"]["episode_steps"] == 40
    log = pd.read_csv(run / paths.TRAINING_LOG)
    assert list(log.columns[:4]) == ["episode", "swarm_steps", "mean_drone_return", "episode_metric"]
    assert len(log) == 240 // 40 and (log.swarm_steps.diff().dropna() >= 0).all()
    assert any((run / "tensorboard").rglob("events.out.tfevents.*"))

    val = ["--n-seeds", "2", "--episode-steps", "40", *common]
    for policy, name in (
        ("wildfire_dqn_independent", "wildfire_dqn_independent__quick__seed0_last"),
        ("random", "random"),
    ):
        out = paths.validation_dir("wildfire", name, results)
        assert main(["validate", policy, *val, "--out", str(out)]) == 0
    assert main(["validate", "heuristic", "--task", "wildfire", *val]) == 0  # to scratch/: other seeds and length
    scratch = paths.validation_dir("wildfire", "heuristic", results, {"seeds": "10000-10001", "episode_steps": 40})
    assert scratch.parts[-4] == "scratch" and (scratch / paths.EPISODES_CSV).is_file()
    assert not paths.validation_dir("wildfire", "heuristic", results).exists()
    scratch.rename(paths.validation_dir("wildfire", "heuristic", results))
    # --coverage: each episode's mean coverage after r4, and the record says so
    covered = tmp_path / "covered"
    assert main(["validate", "wildfire_dqn_independent", *val, "--out", str(covered), "--coverage"]) == 0
    df = read_episodes(covered / paths.EPISODES_CSV)
    assert list(df.columns).index("coverage") == list(df.columns).index("r4") + 1
    assert df.coverage.between(0.0, 1.0).all() and df.coverage.notna().all()
    record = json.loads((covered / "config.json").read_text())
    assert record["coverage"] is True and record["coverage_range_m"] == COVERAGE_RANGE_M
    assert "coverage" not in read_episodes(paths.validation_csv("wildfire", "random", results)).columns
    for policy in ("wildfire_dqn_independent__quick__seed0_last", "random", "heuristic"):
        df = read_episodes(paths.validation_csv("wildfire", policy, results))
        assert list(df.seed) == [10_000, 10_001]
        assert (
            json.loads((paths.validation_dir("wildfire", policy, results) / "config.json").read_text())["command"]
            == "validate"
        )

    assert main(["compare", "--preset", "quick", *common]) == 0
    md = (paths.tables_dir(results) / "quick" / "table_7_1.md").read_text()
    assert "random policy" in md and "team reward" not in md.split("|---")[1]  # team not trained: noted, not a row
    figs = tmp_path / "figs"
    assert (
        main(
            [
                "figures",
                "--out",
                str(figs),
                "--only",
                "5.1",
                "5.3",
                "7.1",
                "7.2",
                "7.3",
                "--episode-steps",
                "40",
                "--preset",
                "quick",
                *common,
            ]
        )
        == 0
    )
    for name in (
        "fig_5_1_wildfire.png",
        "fig_5_3_observation.png",
        "fig_7_1_training.png",
        "fig_7_2_wildfire_episode.png",
        "fig_7_3_training_rewards.png",
    ):
        assert (figs / name).stat().st_size > 10_000
    assert (figs / "config.json").is_file()


def test_smoke_train_drqn(tmp_path):
    out = tmp_path / "drqn"
    assert main(["train", "wildfire_drqn", *TINY, "--out", str(out), "--no-progress", "--no-tensorboard"]) == 0
    from experiments.lockstep import model_kind

    assert model_kind(out / paths.MODEL_NAME) == "drqn"


# -- folders and provenance ------------------------------------------------------------------
def _run_elsewhere(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``python *args`` from ``cwd`` (outside the repository), finding the package by PYTHONPATH."""
    import os

    env = {**os.environ, "PYTHONPATH": str(REPO), "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300)


def test_default_folders_are_the_repositorys_whatever_the_working_directory(tmp_path):
    assert paths.RESULTS == REPO / "results" and paths.FIGURES == REPO / "thesis_figures"
    code = (
        "from experiments import paths; from experiments.reproduce import validation_jobs; "
        "jobs, notes = validation_jobs('quick'); "
        "print(paths.RESULTS.as_posix()); print(sorted(j.experiment for j in jobs if j.model))"
    )
    out = _run_elsewhere(tmp_path, "-c", code)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == (REPO / "results").as_posix()
    committed = sorted(p.parent.parent.name for p in (REPO / "results" / "training").glob("*/quick_seed0/model.zip"))
    assert lines[1] == str(committed)  # from another folder the committed models are still found


@pytest.mark.parametrize("command", ["compare", "reproduce", "figures"])
def test_commands_fail_clearly_on_a_missing_results_folder(tmp_path, monkeypatch, capsys, command):
    monkeypatch.chdir(tmp_path)  # outside the repository
    missing = tmp_path / "no_results"
    extra = (
        ["--out", "figs", "--only", "7.1"]
        if command == "figures"
        else ["--figures", "figs"]
        if command == "reproduce"
        else []
    )
    assert main([command, "--results", "no_results", "--no-progress", *extra]) == 2
    assert f"results folder {missing.as_posix()} does not exist" in capsys.readouterr().err
    assert not missing.exists() and not (tmp_path / "figs").exists()  # nothing written


def test_validating_a_missing_model_names_the_file(tmp_path, capsys):
    assert main(["validate", "flood_dqn", "--results", str(tmp_path), "--no-progress"]) == 2
    assert "model file" in capsys.readouterr().err


def test_git_dirty_flag(tmp_path):
    import shutil

    from experiments.provenance import git_dirty, run_record

    assert run_record("test")["git_dirty"] in (True, False)
    assert git_dirty(tmp_path) is None  # not a repository
    if shutil.which("git") is None:
        pytest.skip("no git program")
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "pkg").mkdir()
    assert git_dirty(tmp_path / "pkg") is False  # empty repository, asked from a subfolder
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "episodes.csv").write_text("seed\n")
    assert git_dirty(tmp_path / "pkg") is False  # a run's own outputs are not code changes
    (tmp_path / "pkg" / "module.py").write_text("x = 1\n")
    assert git_dirty(tmp_path / "pkg") is True


def test_records_name_the_processor(tmp_path):
    import os

    from experiments import provenance

    machine = provenance.run_record("test")["machine"]
    assert machine["cpus"] == os.cpu_count() and machine["processor"]
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(
        "processor\t: 0\nmodel name\t: Some CPU 9000\nflags\t\t: fpu sse2 avx2 avx512f\n\n"
        "processor\t: 1\nmodel name\t: Some CPU 9000\nflags\t\t: fpu sse2 avx2 avx512f\n"
    )
    assert provenance.machine_info(cpuinfo)["processor"] == "Some CPU 9000"
    assert provenance.machine_info(cpuinfo)["simd"] == "avx512f"
    cpuinfo.write_text("model name\t: Old CPU\nflags\t\t: fpu sse2\n")
    assert provenance.machine_info(cpuinfo)["simd"] == "other"


# -- figures ---------------------------------------------------------------------------------
def test_fly_episode_keeps_positions_and_the_rollouts_metric():
    from experiments.figures import fly_episode
    from surveillance_env import SurveillanceEnv
    from surveillance_env.rollout import rollout

    ep = fly_episode(
        HeuristicLockstep(), "wildfire", 10_000, snapshot_steps=[0, 25, 40], env_params={"episode_steps": 40}
    )
    assert ep.positions.shape == (41, 2, 2) and not np.isnan(ep.positions).any()
    assert sorted(ep.snapshots) == [0, 25, 40]
    assert not np.array_equal(ep.snapshots[0]["fuel"], ep.snapshots[40]["fuel"])  # the fire burned on
    env = SurveillanceEnv("wildfire", 2, episode_steps=40)
    again = rollout([env], HeuristicLockstep(), [10_000])
    assert ep.metric == again.metrics[0]
    np.testing.assert_array_equal(ep.positions[-1], env.world.positions)


def test_episode_figure_names_its_model(tmp_path, monkeypatch):
    from experiments import figures

    titles = []
    monkeypatch.setattr(figures, "save", lambda fig, path: titles.append(fig._suptitle.get_text()) or path)
    model = _tiny_model()
    target = TrainedRun("wildfire_dqn_independent", "quick", 0, "last").model_file(tmp_path)
    target.parent.mkdir(parents=True)
    model.save(target)
    figures.fig_episode(
        tmp_path / "f.png", tmp_path, "wildfire", "wildfire_dqn_independent", "quick", env_params={"episode_steps": 30}
    )
    assert "wildfire_dqn_independent (quick preset, training seed 0, last snapshot; no validated seed)" in titles[0]
    assert "seed 10000" in titles[0]
    model.save(TrainedRun("wildfire_dqn_independent", "quick", 0, "best").model_file(tmp_path))
    figures.fig_episode(
        tmp_path / "f.png", tmp_path, "wildfire", "wildfire_dqn_independent", "quick", env_params={"episode_steps": 30}
    )
    assert "(quick preset, training seed 0, best snapshot; " in titles.pop()
    figures.fig_episode(
        tmp_path / "f.png",
        tmp_path / "elsewhere",
        "wildfire",
        "wildfire_dqn_team",
        "quick",
        env_params={"episode_steps": 30},
    )
    assert "hand-written controller" in titles[1]


def test_observation_figure_shows_the_whole_map_and_keeps_the_legend_off_it(tmp_path, monkeypatch):
    from experiments import maps

    kept = []
    monkeypatch.setattr(maps, "save", lambda fig, path: kept.append(fig) or path)
    maps.fig_observation(tmp_path / "f.png", warmup_s=2.0, env_params={"episode_steps": 100})
    fig = kept[0]
    ax = fig.axes[0]
    x0, x1 = ax.get_xlim()
    y0, y1 = ax.get_ylim()
    assert x0 < 0 and y0 < 0 and x1 > 1000 and y1 > 1000  # the map's edges are inside the axes
    fig.canvas.draw()
    legend = ax.get_legend().get_window_extent()
    assert legend.y1 <= ax.get_window_extent().y0  # under the axes, not over the map


def test_training_reward_legends_stay_off_the_data(tmp_path, monkeypatch):
    from experiments import curves

    kept = []
    monkeypatch.setattr(curves, "save", lambda fig, path: kept.append(fig) or path)
    for exp in ("wildfire_dqn_independent", "flood_dqn"):
        log = TrainedRun(exp, "quick", 0).training_dir(tmp_path) / paths.TRAINING_LOG
        log.parent.mkdir(parents=True)
        # returns spread over the whole panel, corners included
        returns = np.r_[-100.0, -5000.0, np.linspace(-5000, -100, 38), -100.0, -5000.0]
        pd.DataFrame(
            {
                "episode": np.arange(1, 43),
                "swarm_steps": 5000 * np.arange(1, 43),
                "mean_drone_return": returns,
                "episode_metric": 2 * returns,
            }
        ).to_csv(log, index=False)
        (log.parent / paths.MODEL_NAME).write_bytes(b"")  # a finished run
    curves.fig_training_rewards(tmp_path / "f.png", tmp_path, "quick")
    fig = kept[0]
    fig.canvas.draw()
    for ax in fig.axes:
        legend, box = ax.get_legend().get_window_extent(), ax.get_window_extent()
        assert legend.y1 <= box.y0 or legend.x0 >= box.x1 or legend.x1 <= box.x0 or legend.y0 >= box.y1
