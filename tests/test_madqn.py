"""MultiAgentDQN: swarm-step conversion, Double DQN targets, exploration, save/load, learning."""

from __future__ import annotations

import time
import warnings
import zipfile

import numpy as np
import pytest
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.dqn import dqn as sb3_dqn

from algorithms.madqn import MultiAgentDQN, SwarmDQNConfig
from algorithms.serialization import ModelFileError
from algorithms.toy_envs import CorridorSwarmVecEnv
from algorithms.units import SwarmShape, swarm_steps_to_timesteps, timesteps_to_swarm_steps, to_sb3_counters

SMALL_IMAGE = (1, 10, 16)
TINY = dict(
    total_swarm_steps=400, learning_starts=100, train_every=4, target_update_every=40, batch_size=32, buffer_size=2000
)


@pytest.fixture(autouse=True)
def _one_thread():
    threads = th.get_num_threads()
    th.set_num_threads(1)
    yield
    th.set_num_threads(threads)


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


def sample_obs(batch: int = 64, image_shape=SMALL_IMAGE, n_features: int = 5, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "image": rng.integers(0, 2, (batch, *image_shape)).astype(np.uint8),
        "features": rng.normal(size=(batch, n_features)).astype(np.float32),
    }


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


def test_unknown_hyperparameters_are_rejected_with_the_valid_names():
    with pytest.raises(TypeError, match="valid fields: total_swarm_steps"):
        tiny_model(train_freq=4)
    with pytest.raises(ValueError, match="gamma"):
        SwarmDQNConfig(gamma=1.5)


# ---------------------------------------------------------------- algorithm
def test_double_dqn_target_uses_online_argmax_and_target_value():
    model = tiny_model()
    for network, bias in ((model.q_net, [0.0, 1.0]), (model.q_net_target, [5.0, 2.0])):
        out = network.q_net[-1]
        with th.no_grad():
            out.weight.zero_()
            out.bias.copy_(th.tensor(bias))
    obs, _ = model.policy.obs_to_tensor(sample_obs(3))
    rewards = th.tensor([[1.0], [1.0], [-1.0]])
    dones = th.tensor([[0.0], [1.0], [0.0]])
    targets = model.td_targets(rewards, dones, obs, 0.5)
    # online argmax = action 1, target value of action 1 = 2 (plain DQN would take max = 5)
    assert th.allclose(targets, th.tensor([[1.0 + 0.5 * 2.0], [1.0], [-1.0 + 0.5 * 2.0]]))
    model.double_q = False
    assert th.allclose(model.td_targets(rewards, dones, obs, 0.5)[0], th.tensor([1.0 + 0.5 * 5.0]))


def test_each_drone_explores_on_its_own_coin():
    model = tiny_model()
    obs = sample_obs(2000)
    greedy, _ = model.predict(obs, deterministic=True)
    model.exploration_rate = 0.5
    actions, _ = model.predict(obs)
    changed = np.mean(actions != greedy)
    assert 0.2 < changed < 0.3  # half explore, half of those pick the other action
    model.exploration_rate = 0.0
    assert np.array_equal(model.predict(obs)[0], greedy)
    single = {key: value[0] for key, value in obs.items()}
    assert model.predict(single, deterministic=True)[0].shape == ()


def test_same_seed_same_training():
    # One after the other: SB3 seeds the global numpy/torch generators at construction
    # (its replay buffer samples with numpy's global generator).
    a = tiny_model().learn()
    b = tiny_model().learn()
    obs = sample_obs()
    assert np.array_equal(a.q_values(obs), b.q_values(obs))


def test_bf16_training_runs():
    model = tiny_model(precision="bf16", total_swarm_steps=200)
    model.learn()
    assert model._n_updates > 0
    assert np.isfinite(model.q_values(sample_obs())).all()


# ---------------------------------------------------------------- save/load
def test_save_load_round_trip_gives_identical_q_values(tmp_path):
    model = tiny_model()
    model.learn()
    path = model.save(tmp_path / "model")
    assert path.suffix == ".zip"
    obs = sample_obs()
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


def test_load_can_change_the_precision(tmp_path):
    model = tiny_model()
    model.save(tmp_path / "model")
    loaded = MultiAgentDQN.load(tmp_path / "model", precision="bf16")
    obs = sample_obs()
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
    model = tiny_model(
        total_swarm_steps=6000,
        learning_starts=500,
        train_every=4,
        target_update_every=200,
        batch_size=64,
        buffer_size=20_000,
        exploration_fraction=0.3,
        exploration_final_eps=0.02,
        learning_rate=1e-3,
        gamma=0.9,
    )
    random_score = -0.9  # measured for a random walk, about -1.0
    assert evaluate(model) < 0.5
    model.learn()
    score = evaluate(model)
    # optimal is 0.75 on average; turning the wrong way once costs 0.2
    assert score > 0.6, f"mean return {score:.2f} after {time.perf_counter() - start:.0f} s (random: {random_score})"


@pytest.mark.slow
def test_learns_with_the_full_size_image():
    model = tiny_model(
        image_shape=(1, 30, 40),
        total_swarm_steps=6000,
        learning_starts=500,
        train_every=4,
        target_update_every=200,
        batch_size=64,
        buffer_size=20_000,
        exploration_fraction=0.3,
        exploration_final_eps=0.02,
        learning_rate=1e-3,
        gamma=0.9,
    )
    model.learn()
    assert evaluate(model, image_shape=(1, 30, 40)) > 0.6
