"""MultiAgentDQN: swarm-step conversion, Double DQN targets, exploration, save/load, learning."""

from __future__ import annotations

import io
import time
import warnings
import zipfile

import numpy as np
import pytest
import torch as th
from _budgets import CORRIDOR_TASK
from stable_baselines3 import DQN
from stable_baselines3.common import base_class as sb3_base_class
from stable_baselines3.dqn import dqn as sb3_dqn

from algorithms import callbacks
from algorithms.madqn import MultiAgentDQN, SwarmDQNConfig
from algorithms.serialization import HEADER_NAME, ModelFileError
from algorithms.testing.envs import CorridorSwarmVecEnv
from algorithms.units import SwarmShape, swarm_steps_to_timesteps, timesteps_to_swarm_steps, to_sb3_counters

SMALL_IMAGE = (1, 10, 16)
TINY = dict(
    total_swarm_steps=400, learning_starts=100, train_every=4, target_update_every=40, batch_size=32, buffer_size=2000
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_model(n_envs: int = 2, n_drones: int = 2, image_shape=SMALL_IMAGE, **kwargs) -> MultiAgentDQN:
    env = CorridorSwarmVecEnv(n_envs=n_envs, n_drones=n_drones, image_shape=image_shape, seed=0)
    return MultiAgentDQN(env, net=kwargs.pop("net", "compact"), seed=0, **{**TINY, **kwargs})


def evaluate(
    model, n_envs: int = 4, n_drones: int = 2, steps: int = 200, image_shape=SMALL_IMAGE, seed: int = 123
) -> float:
    env = CorridorSwarmVecEnv(n_envs=n_envs, n_drones=n_drones, image_shape=image_shape, seed=seed)
    obs, returns = env.reset(), []
    for _ in range(steps):
        actions, _ = model.predict(obs, deterministic=True)
        obs, _, _, infos = env.step(actions)
        returns += [info["episode"]["r"] for info in infos if "episode" in info]
    return float(np.mean(returns))


# ---------------------------------------------------------------- conversion
def test_thesis_schedule_in_sb3_counters_one_env_two_drones():
    config = SwarmDQNConfig()
    c = config.counters(SwarmShape(n_swarms=1, n_drones=2))
    assert c.total_timesteps == 6_000_000  # 3e6 swarm steps x 2 transitions
    assert c.learning_starts == 20_000
    assert c.train_freq == 100  # VecEnv steps = swarm steps when E = 1
    assert c.gradient_steps == 1
    assert c.target_update_interval == 2000  # SB3 divides by num_envs = 2 -> every 1000 VecEnv steps
    assert (c.train_every, c.target_update_every) == (100, 1000)
    # 30k updates in a thesis run
    assert (c.total_timesteps - c.learning_starts) // (c.train_freq * c.shape.num_envs) == 29_900


def test_thesis_schedule_with_four_envs_of_three_drones():
    shape = SwarmShape(n_swarms=4, n_drones=3)
    c = SwarmDQNConfig().counters(shape)
    assert shape.num_envs == 12
    assert c.total_timesteps == 9_000_000
    assert c.learning_starts == 30_000
    assert c.train_freq == 25  # 25 VecEnv steps x 4 swarms = 100 swarm steps
    assert c.target_update_interval // shape.num_envs == 250  # VecEnv steps, = 1000 swarm steps
    assert swarm_steps_to_timesteps(10, shape) == 30
    assert timesteps_to_swarm_steps(30, shape) == 10


def test_periods_that_the_env_count_does_not_divide_are_rounded_with_a_warning():
    with pytest.warns(UserWarning, match="train_every=100"):
        c = to_sb3_counters(
            SwarmShape(3, 2), total_swarm_steps=1000, learning_starts=0, train_every=100, target_update_every=999
        )
    assert c.train_freq == 33 and c.train_every == 99
    assert c.target_update_every == 999 and c.target_update_interval == 333 * 6


def test_more_envs_than_the_training_period_scales_gradient_steps():
    c = to_sb3_counters(
        SwarmShape(8, 2), total_swarm_steps=1000, learning_starts=0, train_every=2, target_update_every=8
    )
    assert c.train_freq == 1 and c.gradient_steps == 4  # 8 swarm steps per VecEnv step, one update per 2


def test_shape_from_env_reads_the_swarm_attributes():
    env = CorridorSwarmVecEnv(n_envs=3, n_drones=2, image_shape=SMALL_IMAGE)
    assert SwarmShape.from_env(env) == SwarmShape(3, 2)
    assert SwarmShape.from_env(env, n_drones=1) == SwarmShape(6, 1)
    with pytest.raises(ValueError, match="not a multiple"):
        SwarmShape.from_env(env, n_drones=4)


def test_model_hands_the_converted_counters_to_sb3():
    model = tiny_model(n_envs=2, n_drones=2)
    assert model.shape == SwarmShape(2, 2)
    assert model.learning_starts == 100 * 2
    assert model.train_freq.frequency == 2 and model.train_freq.unit.value == "step"
    assert model.target_update_interval == 40 * 2
    assert model.batch_size == 32
    assert model.replay_buffer.buffer_size * model.replay_buffer.n_envs == 2000
    assert model.exploration_final_eps == 0.1 and model.exploration_fraction == 0.7


def test_updates_and_target_copies_happen_every_so_many_swarm_steps(monkeypatch):
    copies = []
    original = sb3_dqn.polyak_update
    monkeypatch.setattr(sb3_dqn, "polyak_update", lambda *a, **k: (copies.append(1), original(*a, **k)))
    model = tiny_model(n_envs=2, n_drones=2)
    updates = []
    train = model.train
    model.train = lambda gradient_steps, batch_size: (updates.append(gradient_steps), train(gradient_steps, batch_size))
    model.learn()
    assert model.swarm_steps == 400
    # SB3 trains after every rollout of train_freq VecEnv steps once past learning_starts
    assert sum(updates) == (400 - 100) // 4
    assert len(copies) // 2 == 400 // 40  # two polyak calls per copy (weights, batch-norm stats)
    assert model.exploration_rate == pytest.approx(0.1)


def test_progress_bar_counts_swarm_steps(monkeypatch):
    bars = []

    class RecordingBar(callbacks.tqdm):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            bars.append(self)

    monkeypatch.setattr(callbacks, "tqdm", RecordingBar)
    monkeypatch.setattr(sb3_base_class, "ProgressBarCallback", lambda: pytest.fail("SB3's bar counts transitions"))
    model = tiny_model(n_envs=2, n_drones=2, total_swarm_steps=200)  # 200 swarm steps = 400 transitions
    model.learn(progress_bar=True)
    assert len(bars) == 1
    assert (bars[0].total, bars[0].n, bars[0].unit) == (200, 200, "swarm step")
    model.learn(total_timesteps=2 * 100, reset_num_timesteps=False, progress_bar=True)  # 100 more swarm steps
    assert (bars[1].total, bars[1].n, model.swarm_steps) == (100, 100, 300)
    calls = []
    model.learn(total_timesteps=2 * 100, callback=lambda _locals, _globals: calls.append(1) is None, progress_bar=True)
    assert bars[2].total == bars[2].n == 100
    assert len(calls) == 100 // 2  # the user's callback still runs, once per VecEnv step (2 swarm steps)


def test_best_snapshot_callback_keeps_the_weights_of_the_best_score():
    from algorithms.callbacks import BestSnapshotCallback

    model = tiny_model(n_envs=2, n_drones=2, total_swarm_steps=600, learning_starts=20)
    scores, states = iter([1.0, 5.0, 2.0, 4.0, 3.0, 0.0]), []

    def score(m):
        states.append({k: v.clone() for k, v in m.policy.state_dict().items()})
        return next(scores)

    selection = BestSnapshotCallback(score, every_swarm_steps=100)
    model.learn(callback=selection)
    assert [s for s, _ in selection.history] == [100, 200, 300, 400, 500, 600]
    assert (selection.best_swarm_steps, selection.best_score) == (200, 5.0)
    assert not all(th.equal(states[1][k], states[-1][k]) for k in states[1])  # training went on after the best
    model.policy.load_state_dict(selection.best_state)
    assert all(th.equal(v, states[1][k]) for k, v in model.policy.state_dict().items())
    with pytest.raises(ValueError, match="every_swarm_steps"):
        BestSnapshotCallback(score, every_swarm_steps=0)


def test_unknown_hyperparameters_are_rejected_with_the_valid_names():
    with pytest.raises(TypeError, match="valid fields: total_swarm_steps"):
        tiny_model(train_freq=4)
    with pytest.raises(ValueError, match="gamma"):
        SwarmDQNConfig(gamma=1.5)


# ---------------------------------------------------------------- algorithm
def test_double_dqn_target_uses_online_argmax_and_target_value(random_obs):
    model = tiny_model()
    for network, bias in ((model.q_net, [0.0, 1.0]), (model.q_net_target, [5.0, 2.0])):
        out = network.q_net[-1]
        with th.no_grad():
            out.weight.zero_()
            out.bias.copy_(th.tensor(bias))
    obs, _ = model.policy.obs_to_tensor(random_obs(3))
    rewards = th.tensor([[1.0], [1.0], [-1.0]])
    dones = th.tensor([[0.0], [1.0], [0.0]])
    targets = model.td_targets(rewards, dones, obs, 0.5)
    # online argmax = action 1, target value of action 1 = 2 (plain DQN would take max = 5)
    assert th.allclose(targets, th.tensor([[1.0 + 0.5 * 2.0], [1.0], [-1.0 + 0.5 * 2.0]]))
    model.double_q = False
    assert th.allclose(model.td_targets(rewards, dones, obs, 0.5)[0], th.tensor([1.0 + 0.5 * 5.0]))


def test_same_seed_same_training(random_obs):
    # One after the other: SB3 seeds the global numpy/torch generators at construction
    # (its replay buffer samples with numpy's global generator).
    a = tiny_model().learn()
    b = tiny_model().learn()
    obs = random_obs(64)
    assert np.array_equal(a.q_values(obs), b.q_values(obs))


def test_bf16_training_runs(random_obs):
    model = tiny_model(precision="bf16", total_swarm_steps=200)
    model.learn()
    assert model._n_updates > 0
    assert np.isfinite(model.q_values(random_obs(64))).all()


# ---------------------------------------------------------------- save/load
def test_save_load_round_trip_gives_identical_q_values(tmp_path, random_obs):
    model = tiny_model()
    model.learn()
    path = model.save(tmp_path / "model")
    assert path.suffix == ".zip"
    obs = random_obs(64)
    for env in (None, CorridorSwarmVecEnv(n_envs=2, n_drones=2, image_shape=SMALL_IMAGE)):
        loaded = MultiAgentDQN.load(tmp_path / "model", env=env)
        assert np.array_equal(loaded.q_values(obs), model.q_values(obs))
        assert np.array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
        assert loaded.config == model.config and loaded.counters == model.counters
        assert (loaded.net, loaded.precision, loaded.num_timesteps) == ("compact", "fp32", model.num_timesteps)
        for key, value in model.policy.optimizer.state_dict()["state"][0].items():
            assert th.equal(loaded.policy.optimizer.state_dict()["state"][0][key], value)


def test_loaded_model_continues_training_on_a_new_env_shape(tmp_path):
    model = tiny_model()
    model.learn()
    model.save(tmp_path / "model.zip")
    env = CorridorSwarmVecEnv(n_envs=3, n_drones=2, image_shape=SMALL_IMAGE, seed=1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # 40 swarm steps over 3 envs is rounded
        loaded = MultiAgentDQN.load(tmp_path / "model.zip", env=env, total_swarm_steps=60)
    assert loaded.shape == SwarmShape(3, 2)
    loaded.learn(reset_num_timesteps=False, total_timesteps=loaded.num_timesteps + 2 * 60)
    assert loaded.swarm_steps >= model.swarm_steps + 60


def test_load_can_change_the_precision(tmp_path, random_obs):
    model = tiny_model()
    model.save(tmp_path / "model")
    loaded = MultiAgentDQN.load(tmp_path / "model", precision="bf16")
    obs = random_obs(64)
    assert loaded.precision == "bf16"
    np.testing.assert_allclose(loaded.q_values(obs), model.q_values(obs), atol=0.05)


def test_bad_files_give_a_readable_error(tmp_path):
    model = tiny_model()
    good = model.save(tmp_path / "good.zip")

    with pytest.raises(ModelFileError, match="no model file"):
        MultiAgentDQN.load(tmp_path / "missing.zip")

    garbage = tmp_path / "garbage.zip"
    garbage.write_bytes(np.random.default_rng(0).bytes(3000))
    with pytest.raises(ModelFileError, match="not a readable zip"):
        MultiAgentDQN.load(garbage)

    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ModelFileError):
        MultiAgentDQN.load(truncated)

    damaged = tmp_path / "damaged.zip"
    with zipfile.ZipFile(good) as src, zipfile.ZipFile(damaged, "w") as dst:
        for item in src.namelist():
            dst.writestr(item, b"\x00not a tensor file" if item == "policy.pth" else src.read(item))
    with pytest.raises(ModelFileError, match="policy.pth cannot be read"):
        MultiAgentDQN.load(damaged)

    sb3_file = tmp_path / "sb3.zip"
    DQN("MultiInputPolicy", model.env, buffer_size=100, learning_starts=0).save(sb3_file)
    with pytest.raises(ModelFileError, match="SB3's own format"):
        MultiAgentDQN.load(sb3_file)

    other_env = CorridorSwarmVecEnv(n_envs=2, n_drones=3, image_shape=SMALL_IMAGE)
    with pytest.raises(ModelFileError, match="does not fit this env"):
        MultiAgentDQN.load(good, env=other_env)
    assert issubclass(ModelFileError, ValueError)


def _tensor_file(src, member, change):
    with zipfile.ZipFile(src) as archive:
        state = th.load(io.BytesIO(archive.read(member)), weights_only=True)
    change(state)
    buffer = io.BytesIO()
    th.save(state, buffer)
    return buffer.getvalue()


def _set(path, value):
    """A header edit: set (or with value None, delete) the field at ``path``."""

    def edit(header):
        *parents, last = path.split(".")
        for key in parents:
            header = header[key]
        if value is None:
            del header[last]
        else:
            header[last] = value

    return edit


def _first_weight(state):
    return next(key for key in state if key.endswith("weight"))


TAMPERED_HEADERS = {
    "missing counter": (_set("state.num_timesteps", None), r"state\.num_timesteps is missing"),
    "missing config": (_set("config", None), r"header\.config is missing"),
    "missing config field": (_set("config.gamma", None), r"config\.gamma is missing"),
    "unknown config field": (_set("config.gama", 0.9), r"config has unknown field\(s\) \['gama'\]"),
    "string for an integer": (
        _set("config.batch_size", "32"),
        r"config\.batch_size should be an integer, got a string",
    ),
    "string for a number": (_set("state.exploration_rate", "low"), r"state\.exploration_rate should be a number"),
    "true for an integer": (_set("shape.n_drones", True), r"shape\.n_drones should be an integer, got a boolean"),
    "array for an object": (_set("shape", [2, 2]), r"header\.shape should be an object, got an array"),
    "string for a seed": (_set("state.seed", "0"), r"state\.seed should be an integer or null"),
    "bad space shape": (
        _set("observation_space.spaces.features.shape", "five"),
        r"observation_space\.features\.shape should be an array",
    ),
    "unknown space type": (_set("action_space.type", "Tuple"), r"action_space\.type 'Tuple' is not a known"),
    "unknown net": (_set("net", "resnet"), r"net must be one of"),
    "out of range": (_set("config.gamma", 2.0), r"gamma must be in \[0, 1\]"),
    "negative counter": (_set("state.n_updates", -1), r"state\.n_updates should be >= 0"),
    "policy_kwargs not an object": (_set("policy_kwargs", ["lr"]), r"header\.policy_kwargs should be an object"),
    "features of another swarm": (
        _set("observation_space.spaces.features.shape", [9]),
        r"does not match its own network description",
    ),
}


@pytest.mark.parametrize("case", TAMPERED_HEADERS)
def test_tampered_headers_raise_model_file_errors_naming_the_field(tmp_path, rewrite_model_file, case):
    edit, message = TAMPERED_HEADERS[case]
    good = tiny_model().save(tmp_path / "good.zip")
    with pytest.raises(ModelFileError, match=message):
        MultiAgentDQN.load(rewrite_model_file(good, tmp_path / "bad.zip", edit_header=edit))


def _moment_of_wrong_shape(state):
    state["state"][0]["exp_avg"] = th.zeros(7)


TAMPERED_MEMBERS = {
    "header not JSON": (HEADER_NAME, b"{not json", r"header\.json cannot be read"),
    "header JSON, not an object": (HEADER_NAME, b"[1, 2]", r"not a JSON object"),
    "no policy weights": ("policy.pth", None, r"no policy state \(policy\.pth\)"),
    "a weight of the wrong shape": (
        "policy.pth",
        lambda s: s.update({_first_weight(s): th.zeros(3, 3)}),
        r"(?s)does not match its own network description.*size mismatch",
    ),
    "a weight that is not a tensor": (
        "policy.pth",
        lambda s: s.update({_first_weight(s): [1.0, 2.0]}),
        r"does not match its own network description",
    ),
    "an optimizer moment of the wrong shape": (
        "optimizer.pth",
        _moment_of_wrong_shape,
        r"optimizer state 'exp_avg' has shape \(7,\)",
    ),
}


@pytest.mark.parametrize("case", TAMPERED_MEMBERS)
def test_tampered_members_raise_model_file_errors(tmp_path, rewrite_model_file, case):
    member, content, message = TAMPERED_MEMBERS[case]
    model = tiny_model()
    model.learn(total_timesteps=2 * (100 + 8))  # a few updates: Adam has moments to save
    good = model.save(tmp_path / "good.zip")
    if callable(content):
        content = _tensor_file(good, member, content)
    with pytest.raises(ModelFileError, match=message):
        MultiAgentDQN.load(rewrite_model_file(good, tmp_path / "bad.zip", members={member: content}))


def test_observations_of_another_swarm_size_are_refused_clearly():
    model = tiny_model(n_drones=2)
    three = CorridorSwarmVecEnv(n_envs=1, n_drones=3, image_shape=SMALL_IMAGE).reset()
    message = r"trained for N=2 drones \(features of length 1\+4\(N-1\) = 5\) and got observations for 3 drones"
    for call in (
        lambda: model.predict(three, deterministic=True),
        lambda: model.predict(three),
        lambda: model.q_values(three),
    ):
        with pytest.raises(ValueError, match=message):
            call()
    one = {key: value[0] for key, value in three.items()}
    with pytest.raises(ValueError, match="got observations for 3 drones"):
        model.predict(one, deterministic=True)
    wrong_image = {"image": np.zeros((2, 1, 30, 40), np.uint8), "features": np.zeros((2, 5), np.float32)}
    with pytest.raises(ValueError, match=r"takes images of shape \(1, 10, 16\)"):
        model.predict(wrong_image)
    with pytest.raises(ValueError, match="lacks key"):
        model.predict({"image": wrong_image["image"]})


# ---------------------------------------------------------------- the real env
def test_trains_saves_and_reloads_on_the_swarm_vec_env(tmp_path):
    surveillance_env = pytest.importorskip("surveillance_env")
    env = surveillance_env.SwarmVecEnv("wildfire", n_envs=2, n_drones=2, seed=0)
    model = MultiAgentDQN(env, net="compact", seed=0, **{**TINY, "total_swarm_steps": 200, "train_every": 20})
    assert model.shape == SwarmShape(2, 2)
    model.learn()
    assert model.swarm_steps == 200 and model._n_updates == (200 - 100) // 20
    obs = env.reset()
    assert obs["image"].dtype == np.uint8
    loaded = MultiAgentDQN.load(model.save(tmp_path / "wildfire"), env=env)
    assert np.array_equal(loaded.q_values(obs), model.q_values(obs))


# ---------------------------------------------------------------- learning


def test_learns_the_corridor_task_through_dict_observations():
    start = time.perf_counter()
    model = tiny_model(**CORRIDOR_TASK)
    corridor = CorridorSwarmVecEnv(image_shape=SMALL_IMAGE)
    optimal, random_walk = corridor.optimal_return(), corridor.random_policy_return()
    assert evaluate(model) < 0.5
    model.learn()
    score = evaluate(model)
    # turning the wrong way once costs 0.2
    assert score > optimal - 0.15, (
        f"mean return {score:.2f} after {time.perf_counter() - start:.0f} s "
        f"(optimal: {optimal:.2f}, random walk: {random_walk:.2f})"
    )


@pytest.mark.slow
def test_learns_with_the_full_size_image():
    model = tiny_model(image_shape=(1, 30, 40), **CORRIDOR_TASK)
    model.learn()
    assert evaluate(model, image_shape=(1, 30, 40)) > CorridorSwarmVecEnv().optimal_return() - 0.15
