"""DRQN: trace buffer, recurrent network and state, acting, training, save/load, ONNX, learning a memory task."""

from __future__ import annotations

import inspect
import zipfile

import numpy as np
import pytest
import torch as th
from _budgets import MEMORY_TASK
from gymnasium import spaces

from algorithms.buffers import EpisodeReplayBuffer
from algorithms.drqn import DRQN, DRQNConfig, RecurrentQNetwork
from algorithms.madqn import MultiAgentDQN
from algorithms.serialization import ModelFileError
from algorithms.testing.envs import CueMemorySwarmVecEnv, best_memoryless_return

REAL_IMAGE = (1, 30, 40)
SMALL_IMAGE = (1, 10, 16)
TINY = dict(
    total_swarm_steps=200, learning_starts=60, train_every=10, target_update_every=40, batch_size=64, buffer_size=2000
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def tiny_model(n_envs: int = 2, n_drones: int = 2, image_shape=SMALL_IMAGE, episode_length: int = 6, **kwargs) -> DRQN:
    env = CueMemorySwarmVecEnv(
        n_envs=n_envs, n_drones=n_drones, episode_length=episode_length, image_shape=image_shape, seed=0
    )
    return DRQN(env, net=kwargs.pop("net", "compact"), seed=0, **{"trace_length": 4, **TINY, **kwargs})


# ---------------------------------------------------------------------- buffer
# Stand-in streams: the features of each stored observation encode (stream, episode, step, is_terminal),
# so that a sampled trace shows where every one of its steps came from.
def _encoded_space() -> spaces.Dict:
    return spaces.Dict(
        {"image": spaces.Box(0, 1, REAL_IMAGE, np.uint8), "features": spaces.Box(-np.inf, np.inf, (4,), np.float32)}
    )


def _obs(streams: np.ndarray, episodes: np.ndarray, steps: np.ndarray, terminal: bool = False) -> dict[str, np.ndarray]:
    n = streams.size
    image = np.zeros((n, *REAL_IMAGE), dtype=np.uint8)
    image[:, 0, 0, 0] = steps % 2  # something uint8 that changes along the episode
    features = np.stack([streams, episodes, steps, np.full(n, float(terminal))], axis=1).astype(np.float32)
    return {"image": image, "features": features}


def _fill(buffer: EpisodeReplayBuffer, n_rows: int, seed: int, reset_at: int | None = None) -> list[dict]:
    """Write ``n_rows`` steps of every stream with random episode lengths; return the per-row log."""
    rng = np.random.default_rng(seed)
    n = buffer.n_envs
    streams = np.arange(n)
    episodes = np.arange(n) * 1000  # a distinct id per (stream, episode)
    steps = np.zeros(n, dtype=np.int64)
    lengths = rng.choice([1, 2, 3, 5, 9, 30], size=n)
    log = []
    for row in range(n_rows):
        if row == reset_at:  # an env reset the buffer does not see as done
            buffer.end_episodes()
            episodes = episodes + 1
            steps[:] = 0
        obs = _obs(streams, episodes, steps)
        done = steps + 1 >= lengths
        truncated = done & (rng.random(n) < 0.5)
        actions = rng.integers(2, size=n)
        rewards = (episodes % 1000) * 100 + steps
        next_obs = _obs(streams, episodes, steps + 1, terminal=True)
        infos = [{"TimeLimit.truncated": bool(truncated[k])} if done[k] else {} for k in range(n)]
        buffer.add(obs, next_obs, actions, rewards, done, infos)
        log.append(
            dict(
                episodes=episodes.copy(),
                steps=steps.copy(),
                done=done,
                truncated=truncated,
                actions=actions,
                rewards=rewards,
            )
        )
        steps = np.where(done, 0, steps + 1)
        episodes = np.where(done, episodes + 1, episodes)
        lengths = np.where(done, rng.choice([1, 2, 3, 5, 9, 30], size=n), lengths)
    return log


def _reference_traces(log: list[dict], capacity: int, n_envs: int, trace_length: int) -> set[tuple[int, int, int]]:
    """Brute force: every (row, stream, length) window that lies in one stored episode of one stream."""
    stored = log[-capacity:]
    first_time = len(log) - len(stored)
    valid = set()
    for k in range(n_envs):
        ep = [r["episodes"][k] for r in stored]
        st = [r["steps"][k] for r in stored]
        done = [r["done"][k] for r in stored]
        for i in range(len(stored)):
            row = (first_time + i) % capacity
            j = i + trace_length - 1
            if j < len(stored) and all(ep[m] == ep[i] and st[m] == st[i] + m - i for m in range(i, j + 1)):
                if done[j] or (j + 1 < len(stored) and ep[j + 1] == ep[i]):
                    valid.add((row, k, trace_length))
            elif st[i] == 0:
                for m in range(i, min(i + trace_length - 1, len(stored))):
                    if ep[m] != ep[i] or st[m] != m - i:
                        break
                    if done[m]:
                        valid.add((row, k, m - i + 1))
                        break
    return valid


@pytest.mark.parametrize("n_rows", [7, 40, 97])  # not full, full once, wrapped several times
@pytest.mark.parametrize("reset_at", [None, 5])
def test_buffer_offers_exactly_the_windows_inside_one_drones_episode(n_rows, reset_at):
    n_envs, capacity, length = 3, 20, 4
    buffer = EpisodeReplayBuffer(
        capacity * n_envs, _encoded_space(), spaces.Discrete(2), "cpu", n_envs=n_envs, trace_length=length, seed=0
    )
    log = _fill(buffer, n_rows, seed=n_rows, reset_at=reset_at)
    got = buffer.valid_indices()
    offered = set(zip(got.starts.tolist(), got.envs.tolist(), got.lengths.tolist(), strict=True))
    assert offered == _reference_traces(log, capacity, n_envs, length)
    assert len(offered) == got.starts.size  # each once


@pytest.mark.parametrize("trace_length, burn_in", [(4, None), (8, 3)])
def test_sampled_traces_are_one_drone_one_episode_in_order_and_masked(trace_length, burn_in):
    n_envs = 4
    buffer = EpisodeReplayBuffer(
        60 * n_envs,
        _encoded_space(),
        spaces.Discrete(2),
        "cpu",
        n_envs=n_envs,
        trace_length=trace_length,
        burn_in=burn_in,
        seed=1,
    )
    log = _fill(buffer, 150, seed=3)
    burn_in = trace_length // 2 if burn_in is None else burn_in
    indices = buffer.sample_indices(400)
    batch = buffer._get_samples(indices)
    features = batch.observations["features"].numpy()
    assert batch.observations["image"].dtype == th.uint8  # images stay uint8 up to the network
    assert features.shape == (400, trace_length + 1, 4)
    assert np.any(indices.lengths < trace_length) and np.any(indices.lengths == trace_length)
    position = np.arange(trace_length)
    for b in range(400):
        n = indices.lengths[b]
        k, episode, t0 = features[b, 0, :3]
        assert k == indices.envs[b]  # the column is the drone
        np.testing.assert_array_equal(features[b, :n, 0], k)  # never crosses drones
        np.testing.assert_array_equal(features[b, :n, 1], episode)  # never crosses episodes
        np.testing.assert_array_equal(features[b, :n, 2], t0 + np.arange(n))  # in order
        assert not features[b, :n, 3].any()
        if n < trace_length:
            assert t0 == 0  # a short episode is sampled whole, from its start
        # the next observation of the last step: the following step, or the terminal observation
        next_step = features[b, n]
        assert next_step[0] == k and next_step[1] == episode and next_step[2] == t0 + n
        np.testing.assert_array_equal(features[b, n + 1 :], 0.0)
        np.testing.assert_array_equal(batch.mask[b].numpy(), (position < n) & (position >= burn_in))
        np.testing.assert_array_equal(batch.rewards[b, :n].numpy(), (episode % 1000) * 100 + t0 + np.arange(n))
        np.testing.assert_array_equal(batch.rewards[b, n:].numpy(), 0.0)
    # dones: 1 only where the episode terminated (not truncated) after the step
    terminated = {}
    for r in log[-60:]:
        for k in range(n_envs):
            terminated[(r["episodes"][k], r["steps"][k])] = r["done"][k] and not r["truncated"][k]
    expected = np.zeros((400, trace_length), dtype=np.float32)
    for b in range(400):
        for j in range(indices.lengths[b]):
            expected[b, j] = terminated[(features[b, j, 1], features[b, j, 2])]
    np.testing.assert_array_equal(batch.dones.numpy(), expected)
    assert expected.sum() > 0


def test_buffer_uses_timeouts_and_terminal_observations():
    buffer = EpisodeReplayBuffer(
        100, _encoded_space(), spaces.Discrete(2), "cpu", n_envs=1, trace_length=3, burn_in=0, seed=0
    )
    for t in range(3):
        done = t == 2
        infos = [{"TimeLimit.truncated": True}] if done else [{}]
        buffer.add(
            _obs(np.array([0]), np.array([7]), np.array([t])),
            _obs(np.array([0]), np.array([7]), np.array([t + 1]), True),
            np.array([1]),
            np.array([1.0]),
            np.array([done]),
            infos,
        )
    assert buffer.n_valid_traces() == 1
    batch = buffer.sample(2)
    np.testing.assert_array_equal(batch.dones.numpy(), 0.0)  # truncated, not terminated: bootstrap
    np.testing.assert_array_equal(batch.observations["features"][0, 3].numpy(), [0, 7, 3, 1])  # terminal obs


def test_buffer_refuses_to_sample_before_it_holds_a_trace():
    buffer = EpisodeReplayBuffer(100, _encoded_space(), spaces.Discrete(2), "cpu", n_envs=2, trace_length=8)
    with pytest.raises(ValueError, match="no trace of 8 steps"):
        buffer.sample(4)
    with pytest.raises(ValueError, match="burn_in"):
        EpisodeReplayBuffer(100, _encoded_space(), spaces.Discrete(2), "cpu", n_envs=2, trace_length=8, burn_in=8)


# --------------------------------------------------------------------- network
def test_thesis_drqn_replaces_the_last_hidden_layer_by_an_lstm_100():
    model = tiny_model(image_shape=REAL_IMAGE, net="thesis")
    q_net = model.q_net
    assert isinstance(q_net, RecurrentQNetwork)
    linears = [m for m in q_net.pre_lstm if isinstance(m, th.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(200, 200)]  # concat -> FC 200
    assert (q_net.lstm.input_size, q_net.lstm.hidden_size, q_net.lstm.num_layers) == (200, 100, 1)
    assert (q_net.q_out.in_features, q_net.q_out.out_features) == (100, 2)
    compact = tiny_model(image_shape=REAL_IMAGE, net="compact").q_net
    assert (compact.lstm.input_size, compact.lstm.hidden_size) == (64, 64)


def test_sequence_forward_equals_step_by_step_with_resets(random_obs):
    model = tiny_model()
    q_net = model.q_net
    batch, steps = 3, 6
    obs = random_obs(batch * steps, seed=2)
    seq = {key: th.as_tensor(value).reshape(batch, steps, *value.shape[1:]) for key, value in obs.items()}
    starts = th.zeros(batch, steps)
    starts[0, 3] = starts[2, 1] = 1.0
    with th.no_grad():
        q_seq, state_seq = q_net(seq, None, starts)
        state = q_net.initial_state(batch)
        q_steps = []
        for t in range(steps):
            q_t, state = q_net.step({k: v[:, t] for k, v in seq.items()}, state, starts[:, t])
            q_steps.append(q_t)
    th.testing.assert_close(q_seq, th.stack(q_steps, dim=1), rtol=1e-5, atol=1e-6)
    th.testing.assert_close(state_seq[0], state[0], rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="sequences"):
        q_net({k: v[:, 0] for k, v in seq.items()})


def test_predict_keeps_one_state_per_drone_and_resets_on_episode_start(random_obs):
    model = tiny_model()
    obs = random_obs(4, seed=3)
    actions, state = model.predict(obs, deterministic=True)
    assert actions.shape == (4,) and [s.shape for s in state] == [(1, 4, 64), (1, 4, 64)]
    q_fresh, _ = model.q_values(obs)
    q_carried, _ = model.q_values(obs, state)
    assert not np.allclose(q_fresh, q_carried)  # the state is memory
    starts = np.array([True, False, True, False])
    q_reset, _ = model.q_values(obs, state, starts)
    np.testing.assert_allclose(q_reset[starts], q_fresh[starts], rtol=0, atol=1e-6)
    np.testing.assert_allclose(q_reset[~starts], q_carried[~starts], rtol=0, atol=1e-6)
    _, s_reset = model.predict(obs, state, starts, deterministic=True)
    _, s_fresh = model.predict(obs, deterministic=True)
    np.testing.assert_allclose(s_reset[0][:, starts], s_fresh[0][:, starts], atol=1e-6)
    # one observation without batch axis
    single = {key: value[0] for key, value in obs.items()}
    action, s1 = model.predict(single, deterministic=True)
    assert np.shape(action) == () and s1[0].shape == (1, 1, 64)
    with pytest.raises(ValueError, match="state must be"):
        model.predict(obs, (state[0][:, :2], state[1][:, :2]), deterministic=True)


def test_rollouts_reset_the_state_of_drones_whose_episode_restarted(random_obs):
    model = tiny_model(learning_starts=0)
    model.learn(total_timesteps=2 * model.n_envs)  # sets up _last_obs, episode starts, the rollout state
    assert model._rollout_state is not None
    obs = random_obs(4, seed=4)
    model._last_obs = obs
    model._rollout_state = tuple(np.full_like(s, 0.5) for s in model._rollout_state)
    model._last_episode_starts = np.array([True, False, False, True])
    model.exploration_rate = 0.0
    model._sample_action(learning_starts=0, n_envs=4)
    _, fresh = model.predict(obs, deterministic=True)
    _, carried = model.predict(obs, tuple(np.full_like(s, 0.5) for s in fresh), deterministic=True)
    for k, start in enumerate(model._last_episode_starts):
        expected = fresh if start else carried
        np.testing.assert_allclose(model._rollout_state[1][:, k], expected[1][:, k], atol=1e-6)


# ---------------------------------------------------------------------- acting
def _model(kind: str, **kwargs) -> MultiAgentDQN:
    """A compact DQN or DRQN on the memory task (both take the same observations)."""
    if kind == "drqn":
        return tiny_model(**kwargs)
    env = CueMemorySwarmVecEnv(n_envs=2, n_drones=2, episode_length=6, image_shape=SMALL_IMAGE, seed=0)
    return MultiAgentDQN(env, net="compact", seed=0, **{**TINY, **kwargs})


def _greedy_actions(model: MultiAgentDQN, obs: dict[str, np.ndarray]) -> np.ndarray:
    q = model.q_values(obs)
    return (q[0] if isinstance(model, DRQN) else q).argmax(axis=1)  # the DRQN's from a zero state


@pytest.mark.parametrize("kind", ["dqn", "drqn"])
def test_both_algorithms_explore_unless_deterministic_one_coin_per_drone(kind, random_obs):
    model = _model(kind)
    assert inspect.signature(type(model).predict).parameters["deterministic"].default is False
    obs = random_obs(2000)
    greedy = _greedy_actions(model, obs)
    model.exploration_rate = 1.0
    np.testing.assert_array_equal(model.predict(obs, deterministic=True)[0], greedy)
    actions = model.predict(obs)[0]  # every row explores: coin flips, whatever the greedy action
    assert 0.45 < actions.mean() < 0.55 and 0.45 < np.mean(actions != greedy) < 0.55
    model.exploration_rate = 0.5
    assert 0.2 < np.mean(model.predict(obs)[0] != greedy) < 0.3  # half explore, half of those flip
    model.exploration_rate = 0.0
    np.testing.assert_array_equal(model.predict(obs)[0], greedy)
    single = {key: value[0] for key, value in obs.items()}  # one observation, no batch axis
    model.exploration_rate = 1.0
    assert model.predict(single)[0].shape == model.predict(single, deterministic=True)[0].shape == ()


@pytest.mark.parametrize("kind", ["dqn", "drqn"])
def test_a_loaded_model_explores_with_the_final_rate(tmp_path, kind, random_obs):
    model = _model(kind, exploration_final_eps=0.2, learning_starts=30)
    model.learn()
    loaded = type(model).load(model.save(tmp_path / kind))
    assert loaded.exploration_rate == model.exploration_rate == 0.2
    obs = random_obs(2000)
    greedy = _greedy_actions(loaded, obs)
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], greedy)
    assert 0.05 < np.mean(loaded.predict(obs)[0] != greedy) < 0.15  # 0.2 explore, half of those flip


@pytest.mark.parametrize("kind", ["dqn", "drqn"])
def test_observations_of_another_swarm_size_are_refused_by_both(kind):
    model = _model(kind)  # 2 drones
    three = CueMemorySwarmVecEnv(n_envs=1, n_drones=3, image_shape=SMALL_IMAGE).reset()
    message = r"trained for N=2 drones \(features of length 1\+4\(N-1\) = 5\) and got observations for 3 drones"
    with pytest.raises(ValueError, match=message):
        model.predict(three, deterministic=True)
    with pytest.raises(ValueError, match=message):
        model.predict(three, episode_start=np.ones(3, dtype=bool))
    with pytest.raises(ValueError, match=message):
        model.q_values(three)


def test_bf16_autocast_runs_and_keeps_q_values_fp32(random_obs):
    model = tiny_model(precision="bf16", learning_starts=30)
    model.learn()
    assert model._n_updates > 0
    q, _ = model.q_values(random_obs(4))
    assert q.dtype == np.float32 and np.all(np.isfinite(q))
    ref = tiny_model(precision="fp32")
    ref.policy.load_state_dict(model.policy.state_dict())
    q_ref, _ = ref.q_values(random_obs(4))
    np.testing.assert_allclose(q, q_ref, atol=0.05)


# -------------------------------------------------------------------- training
def test_schedule_matches_multi_agent_dqn():
    env = CueMemorySwarmVecEnv(n_envs=2, n_drones=3, image_shape=SMALL_IMAGE)
    drqn = DRQN(env, net="compact", **TINY)
    dqn = MultiAgentDQN(env, net="compact", **TINY)
    assert drqn.counters == dqn.counters
    for progress in (1.0, 0.6, 0.3, 0.0):
        assert drqn.exploration_schedule(progress) == dqn.exploration_schedule(progress)
    thesis = DRQNConfig()
    assert (thesis.trace_length, thesis.effective_burn_in, thesis.n_traces) == (8, 4, 250)
    assert thesis.replace(trace_length=20).n_traces == 100
    with pytest.raises(ValueError, match="burn_in"):
        DRQNConfig(trace_length=8, burn_in=8)
    with pytest.raises(TypeError, match="unknown"):
        thesis.replace(trace_lenght=4)


def test_loss_ignores_burn_in_and_padding_and_uses_double_q():
    model = tiny_model(learning_starts=30)
    model.learn()
    batch = model.replay_buffer.sample(16)
    loss, _ = model.td_loss(batch)
    outside = 1.0 - batch.mask
    changed = batch._replace(rewards=batch.rewards + 100.0 * outside)
    th.testing.assert_close(model.td_loss(changed)[0], loss)
    assert not th.allclose(model.td_loss(batch._replace(rewards=batch.rewards + batch.mask))[0], loss)
    # Double DQN: the online net picks the next action, the target net values it
    with th.no_grad():
        q_online, _ = model.q_net(batch.observations)
        q_target, _ = model.q_net_target(batch.observations)
        next_q = q_target[:, 1:].gather(2, q_online[:, 1:].argmax(2, keepdim=True)).squeeze(2)
        targets = batch.rewards + (1 - batch.dones) * model.gamma * next_q
        taken = q_online[:, :-1].gather(2, batch.actions.unsqueeze(2)).squeeze(2)
        expected = (
            th.nn.functional.smooth_l1_loss(taken, targets, reduction="none") * batch.mask
        ).sum() / batch.mask.sum()
    th.testing.assert_close(loss.detach(), expected)


def test_train_updates_and_clips():
    model = tiny_model(learning_starts=30, max_grad_norm=1e-3, learning_rate=1e-2)
    model.learn()
    before = [p.detach().clone() for p in model.q_net.parameters()]
    model.train(gradient_steps=1, batch_size=model.batch_size)
    after = list(model.q_net.parameters())
    assert any(not th.equal(a, b) for a, b in zip(after, before, strict=True))
    grad_norm = th.sqrt(sum((p.grad**2).sum() for p in model.q_net.parameters() if p.grad is not None))
    assert grad_norm.item() == pytest.approx(1e-3, rel=1e-4)  # clipped in place to max_grad_norm
    assert model.logger.name_to_value["train/loss"] > 0


# ------------------------------------------------------------------ save / load
def test_save_load_round_trip_is_exact(tmp_path, random_obs):
    model = tiny_model(learning_starts=30)
    model.learn()
    path = model.save(tmp_path / "drqn")
    assert path.suffix == ".zip"
    env = CueMemorySwarmVecEnv(n_envs=2, n_drones=2, episode_length=6, image_shape=SMALL_IMAGE, seed=0)
    for loaded in (DRQN.load(path), DRQN.load(path, env=env)):
        assert loaded.config == model.config and loaded.counters == model.counters
        assert (loaded.num_timesteps, loaded._n_updates, loaded.exploration_rate) == (
            model.num_timesteps,
            model._n_updates,
            model.exploration_rate,
        )
        for (name, a), (_, b) in zip(
            model.policy.state_dict().items(), loaded.policy.state_dict().items(), strict=True
        ):
            assert th.equal(a, b), name
        saved_opt, loaded_opt = model.policy.optimizer.state_dict(), loaded.policy.optimizer.state_dict()
        for key in saved_opt["state"]:
            for field, value in saved_opt["state"][key].items():
                assert th.equal(th.as_tensor(value), th.as_tensor(loaded_opt["state"][key][field]))
        s_a = s_b = None
        for t in range(5):
            obs = random_obs(4, seed=10 + t)
            q_a, s_a = model.q_values(obs, s_a)
            q_b, s_b = loaded.q_values(obs, s_b)
            np.testing.assert_array_equal(q_a, q_b)
    continued = DRQN.load(path, env=env)
    continued.learn(total_timesteps=40, reset_num_timesteps=False)
    assert continued._n_updates > model._n_updates


def test_load_rejects_damaged_and_foreign_files(tmp_path):
    model = tiny_model()
    path = model.save(tmp_path / "drqn.zip")
    data = path.read_bytes()
    (tmp_path / "garbage.zip").write_bytes(b"not a zip at all")
    (tmp_path / "cut.zip").write_bytes(data[: len(data) // 2])
    for name in ("garbage.zip", "cut.zip", "missing.zip"):
        with pytest.raises(ModelFileError):
            DRQN.load(tmp_path / name)
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(tmp_path / "bad_weights.zip", "w") as dst:
        for item in src.namelist():
            dst.writestr(item, src.read(item) if not item.endswith("policy.pth") else b"\x00" * 64)
    with pytest.raises(ModelFileError, match="damaged"):
        DRQN.load(tmp_path / "bad_weights.zip")
    dqn_path = MultiAgentDQN(model.env, net="compact", **TINY).save(tmp_path / "dqn.zip")
    with pytest.raises(ModelFileError, match="class that saved it"):
        DRQN.load(dqn_path)
    with pytest.raises(ModelFileError, match="class that saved it"):
        MultiAgentDQN.load(path)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("trace_length", "8", r"config\.trace_length should be an integer, got a string"),
        ("burn_in", 1.5, r"config\.burn_in should be an integer or null, got a number"),
        ("pad_short_episodes", 1, r"config\.pad_short_episodes should be a boolean"),
        ("burn_in", 4, r"burn_in must be an integer in \[0, trace_length=4\)"),
        ("lstm_hidden_size", None, None),  # null is valid there: the net's default size
    ],
)
def test_load_names_a_bad_recurrent_config_field(tmp_path, rewrite_model_file, field, value, message):
    model = tiny_model()
    good = model.save(tmp_path / "drqn.zip")
    bad = rewrite_model_file(good, tmp_path / "bad.zip", edit_header=lambda h: h["config"].update({field: value}))
    if message is None:
        assert DRQN.load(bad).q_net.lstm_hidden_size == 64
    else:
        with pytest.raises(ModelFileError, match=message):
            DRQN.load(bad)


# ------------------------------------------------------------------------ ONNX
def test_onnx_export_matches_torch_over_a_sequence(tmp_path, random_obs):
    from algorithms.export import OnboardPolicy, export_onnx

    n_envs, n_drones = 2, 2
    env = CueMemorySwarmVecEnv(n_envs=n_envs, n_drones=n_drones, image_shape=REAL_IMAGE, seed=0)
    model = DRQN(env, net="thesis", seed=0, **TINY)
    onboard = OnboardPolicy(export_onnx(model, tmp_path / "drqn.onnx"))
    assert onboard.is_recurrent and onboard.metadata["kind"] == "drqn"
    rng = np.random.default_rng(0)
    state = None
    for t in range(12):
        obs = random_obs(n_envs * n_drones, image_shape=REAL_IMAGE, seed=100 + t)
        starts = np.ones(4, dtype=bool) if t == 0 else rng.random(4) < 0.25
        q_torch, state = model.q_values(obs, state, starts)
        q_onnx = onboard.q_values(obs["image"], obs["features"], starts)  # keeps its own state per drone
        np.testing.assert_allclose(q_onnx, q_torch, rtol=1e-5, atol=1e-5)


# -------------------------------------------------------------------- learning
def _memory_task(seed: int) -> CueMemorySwarmVecEnv:
    return CueMemorySwarmVecEnv(n_envs=4, n_drones=2, episode_length=8, seed=seed)


def _greedy_return(model: DRQN, n_episodes: int = 200, seed: int = 123) -> float:
    env = _memory_task(seed)
    obs, state, starts, returns = env.reset(), None, np.ones(env.num_envs, dtype=bool), []
    while len(returns) < n_episodes:
        actions, state = model.predict(obs, state, starts, deterministic=True)
        obs, _, starts, infos = env.step(actions)
        returns += [info["episode"]["r"] for info in infos if "episode" in info]
    return float(np.mean(returns))


def test_drqn_learns_a_task_that_no_memoryless_policy_can():
    """The cue is seen at step 0 only and must be acted on at step 7: the DRQN scores ~ +1.

    The bar is the best memoryless policy, found exhaustively on the
    evaluation episodes (:func:`~algorithms.testing.envs.best_memoryless_return`):
    ~0, i.e. nothing at the answering step tells the cue (were the task to
    leak it, the bound would rise towards 1 and the first assertion fail).
    No DQN is trained beside the DRQN: its feed-forward network is itself a
    memoryless policy, so its score stays below that bound by construction,
    and asserting it would check nothing the bound does not. Clearing the
    bound by a wide margin is what only a policy that remembers can do.
    """
    bound = best_memoryless_return(lambda: _memory_task(seed=123), n_steps=8 * 200)  # 1600 drone episodes
    assert bound < 0.1
    drqn = DRQN(_memory_task(seed=1), net="compact", trace_length=8, seed=0, **MEMORY_TASK).learn()
    score = _greedy_return(drqn)
    assert score > 0.8 and score > bound + 0.7, f"greedy return {score:.2f}, best memoryless {bound:.2f}"


def test_drqn_runs_on_the_wildfire_swarm_vec_env():
    from surveillance_env import SwarmVecEnv

    env = SwarmVecEnv("wildfire", n_envs=2, n_drones=2, seed=0, episode_steps=60)
    model = DRQN(env, net="compact", seed=0, trace_length=8, **{**TINY, "learning_starts": 80})
    model.learn()
    assert model._n_updates > 0 and len(model.ep_info_buffer) == 4  # 4 drone episodes ended by the time limit
    # per stream: the finished 60-step episode (53 windows) and the running one (40 steps, 32 with a next observation)
    assert model.replay_buffer.n_valid_traces() == 4 * (53 + 32)
    batch = model.replay_buffer.sample(64)
    assert batch.observations["image"].dtype == th.uint8
    assert batch.dones.sum() == 0  # time limits are not terminations
    actions, state = model.predict(env.reset(), episode_start=np.ones(env.num_envs, dtype=bool), deterministic=True)
    assert actions.shape == (4,) and state[0].shape == (1, 4, 64)
