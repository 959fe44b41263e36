"""QMIX (algorithms.qmix): the monotonic mixer, joint replay, global states, learning, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from _budgets import QMIX_SMALL as SMALL
from _budgets import TWO_STEP

from algorithms import ModelFileError, MultiAgentDQN
from algorithms.qmix import QMIX, JointReplayBuffer, QMIXConfig, QMixer
from algorithms.testing.envs import CorridorSwarmVecEnv, TwoStepGameVecEnv, greedy_joint_return
from surveillance_env import SurveillanceEnv, SwarmVecEnv

pytestmark = pytest.mark.usefixtures("one_torch_thread")


# ---------------------------------------------------------------------------- the mixer
@pytest.mark.parametrize("n_agents", [1, 2, 5])
def test_the_mixed_value_never_decreases_when_one_agents_q_grows(n_agents):
    th.manual_seed(n_agents)
    mixer = QMixer(n_agents=n_agents, state_dim=7, embed_dim=16, hypernet_dim=32)
    qs = (th.randn(512, n_agents) * 10).requires_grad_(True)
    states = th.randn(512, 7) * 3
    (grad,) = th.autograd.grad(mixer(qs, states).sum(), qs)
    assert (grad >= 0).all()
    assert (grad > 0).float().mean() > 0.5  # monotonic, not flat
    for i in range(n_agents):
        bigger = qs.detach().clone()
        bigger[:, i] += th.rand(512) * 5
        assert (mixer(bigger, states) >= mixer(qs.detach(), states) - 1e-5).all()


def test_without_the_absolute_values_the_mixer_would_not_be_monotonic():
    """The test above can fail: the same networks with signed weights give negative slopes."""
    th.manual_seed(0)
    mixer = QMixer(n_agents=3, state_dim=4)
    qs = th.randn(256, 3, requires_grad=True)
    states = th.randn(256, 4)
    w1 = mixer.hyper_w1(states).view(256, 3, mixer.embed_dim)
    hidden = th.nn.functional.elu(th.bmm(qs.view(256, 1, 3), w1) + mixer.hyper_b1(states).view(256, 1, -1))
    signed = th.bmm(hidden, mixer.hyper_w2(states).view(256, -1, 1)).sum()
    (grad,) = th.autograd.grad(signed, qs)
    assert (grad < 0).any()


def test_the_mixer_depends_on_the_state():
    th.manual_seed(1)
    mixer = QMixer(n_agents=2, state_dim=3)
    qs = th.randn(8, 2)
    assert not th.allclose(mixer(qs, th.zeros(8, 3)), mixer(qs, th.ones(8, 3)))


# ------------------------------------------------------------------ the global state
def test_the_environment_state_holds_every_drone_and_a_block_summary_of_the_map():
    env = SurveillanceEnv("wildfire", n_drones=3, episode_steps=60, state_blocks=5)
    env.reset_swarm(4)
    for _ in range(30):
        env.step_swarm(np.array([0, 1, 0]))
    state, world = env.state(), env.world
    assert state.dtype == np.float32 and state.shape == env.state_space.shape == (3 * 5 + 25,)
    drones = state[:15].reshape(3, 5)
    np.testing.assert_allclose(drones[:, :2], world.positions / 1000.0, rtol=1e-6)
    np.testing.assert_allclose(drones[:, 2], np.cos(world.headings), atol=1e-6)
    np.testing.assert_allclose(drones[:, 3], np.sin(world.headings), atol=1e-6)
    np.testing.assert_allclose(drones[:, 4], world.banks / np.radians(50), atol=1e-6)
    blocks = state[15:].reshape(5, 5)
    assert blocks[2, 2] > 0  # the fire starts at the centre
    np.testing.assert_allclose(blocks[1, 3], world.active[20:40, 60:80].mean(), rtol=1e-6)
    assert abs(blocks.mean() - world.active.mean()) < 1e-6
    assert env.state_space.contains(state)


@pytest.mark.parametrize("blocks", [0, 3, 2.5, True])
def test_a_block_count_that_does_not_divide_the_grid_is_refused(blocks):
    with pytest.raises(ValueError, match="state_blocks"):
        SurveillanceEnv("wildfire", n_drones=2, state_blocks=blocks)


def test_the_vec_env_pairs_each_step_with_the_states_before_and_after_it():
    env = SwarmVecEnv("wildfire", n_envs=2, n_drones=2, seed=0, global_state=True, episode_steps=5)
    env.reset()
    before = [e.state() for e in env.envs]
    for t in range(7):
        _, _, dones, infos = env.step(np.zeros(4, dtype=np.int64))
        after = [e.state() for e in env.envs]
        for k, info in enumerate(infos):
            e = k // 2
            np.testing.assert_array_equal(info["state"], before[e])
            if dones[k]:  # the episode's last state, not the restart's
                assert not np.array_equal(info["next_state"], after[e])
                assert t == 4
            else:
                np.testing.assert_array_equal(info["next_state"], after[e])
        assert infos[0]["state"] is infos[1]["state"]  # one array per swarm
        before = after
    assert env.state_dim == 2 * 5 + 100
    plain = SwarmVecEnv("wildfire", n_envs=1, n_drones=2, seed=0, episode_steps=5)
    plain.reset()
    assert "state" not in plain.step(np.zeros(2, dtype=np.int64))[3][0]


def test_qmix_refuses_an_env_without_global_states():
    with pytest.raises(ValueError, match="global_state=True"):
        QMIX(SwarmVecEnv("wildfire", n_envs=1, n_drones=2, episode_steps=5), **SMALL)
    with pytest.raises(ValueError, match="global state"):
        QMIX(CorridorSwarmVecEnv(n_envs=1, n_drones=2), **SMALL)
    with pytest.raises(TypeError, match="QMIXConfig"):
        QMIX(TwoStepGameVecEnv(n_envs=1), config=MultiAgentDQN.CONFIG_CLASS(), **SMALL)


def test_the_mixer_sizes_are_checked():
    with pytest.raises(ValueError, match="mixing_embed_dim"):
        QMIXConfig(mixing_embed_dim=0)
    with pytest.raises(ValueError, match="hypernet_dim"):
        QMIXConfig(hypernet_dim=2.5)


# ---------------------------------------------------------------------- joint replay
def test_the_joint_buffer_samples_whole_swarms_with_their_states():
    np.random.seed(0)
    model = QMIX(TwoStepGameVecEnv(n_envs=4), seed=0, **{**SMALL, "learning_starts": 10_000})
    model.learn(total_timesteps=2 * 120)
    buffer = model.replay_buffer
    assert isinstance(buffer, JointReplayBuffer) and buffer.n_swarms == 4
    samples = buffer.sample(300)
    features = samples.observations["features"].numpy()
    assert features.shape == (300, 2, 5) and samples.actions.shape == (300, 2)
    # both drones of a joint sample are drones 0 and 1 of one game at one step: the same state
    np.testing.assert_array_equal(features[:, 0, 3], 0.0)
    np.testing.assert_array_equal(features[:, 1, 3], 1.0)
    np.testing.assert_array_equal(features[:, 0, :3], samples.states.numpy())
    np.testing.assert_array_equal(features[:, 1, :3], samples.states.numpy())
    first = samples.states.numpy()[:, 0] == 1
    assert 0 < first.mean() < 1
    # from the first state, drone 0's action picks the next state; the game ends after the second
    picked = samples.next_states.numpy()[first].argmax(axis=1)
    np.testing.assert_array_equal(picked, 1 + samples.actions.numpy()[first, 0])
    np.testing.assert_array_equal(samples.dones.numpy(), (~first).astype(np.float32))
    rewards = samples.rewards.numpy()
    np.testing.assert_array_equal(rewards[:, 0], rewards[:, 1])
    in_2b = samples.states.numpy()[:, 2] == 1
    acts = samples.actions.numpy()[in_2b]
    np.testing.assert_array_equal(rewards[in_2b, 0], TwoStepGameVecEnv.PAYOFF_2B[acts[:, 0], acts[:, 1]])


def test_the_joint_buffer_needs_the_state_infos():
    env = SwarmVecEnv("wildfire", n_envs=1, n_drones=2, seed=0, episode_steps=5)
    buffer = JointReplayBuffer(40, env.observation_space, env.action_space, n_envs=2, n_drones=2, state_dim=3)
    obs = env.reset()
    next_obs, rewards, dones, infos = env.step(np.zeros(2, dtype=np.int64))
    with pytest.raises(ValueError, match="global_state=True"):
        buffer.add(obs, next_obs, np.zeros(2), rewards, dones, infos)
    with pytest.raises(ValueError, match="multiple"):
        JointReplayBuffer(40, env.observation_space, env.action_space, n_envs=3, n_drones=2, state_dim=3)


# -------------------------------------------------------------------------- learning
# Uniformly random behaviour (epsilon 1 throughout): both learners see the same kind of data and
# differ only in how they value it. Measured over training seeds 0-4 at this budget: QMIX's greedy
# drones scored 8 on all five; the parameter-shared DQN on the team reward scored 7 on all (its Q
# of state 2B is the mean over the partner's random actions, at most 4.5 < 7).


def test_qmix_solves_the_two_step_game_where_independent_learners_settle_for_7():
    qmix = QMIX(TwoStepGameVecEnv(n_envs=8), seed=0, **TWO_STEP).learn()
    assert greedy_joint_return(qmix, TwoStepGameVecEnv(n_envs=1)) == TwoStepGameVecEnv.OPTIMAL_RETURN == 8.0
    iql = MultiAgentDQN(TwoStepGameVecEnv(n_envs=8), seed=0, **TWO_STEP).learn()
    assert greedy_joint_return(iql, TwoStepGameVecEnv(n_envs=1)) == 7.0
    # the mixed value of the optimal joint action is learned: about 8 in 2B, discounted from the first state
    env = TwoStepGameVecEnv(n_envs=1)
    first = env.reset()
    second, _, _, infos = env.step(np.array([1, 0]))
    joint = lambda obs: {k: v[None] for k, v in obs.items()}  # noqa: E731
    q_2b = qmix.mixed_q(joint(second), np.array([[1, 1]]), infos[0]["next_state"][None])[0]
    q_first = qmix.mixed_q(joint(first), np.array([[1, 0]]), infos[0]["state"][None])[0]
    assert abs(q_2b - 8.0) < 0.5 and abs(q_first - 0.99 * 8.0) < 0.5


# ------------------------------------------------------------------------- save / load
def test_save_and_load_round_trip_the_agent_network_and_the_mixer(tmp_path):
    env = TwoStepGameVecEnv(n_envs=2)
    model = QMIX(env, seed=3, mixing_embed_dim=8, hypernet_dim=16, **SMALL).learn()
    model.metadata = {"experiment": "test"}
    path = model.save(tmp_path / "qmix")
    loaded = QMIX.load(path)  # no env: the state length comes from the file
    assert loaded.state_dim == 3 and loaded.config == model.config and loaded.metadata == {"experiment": "test"}
    for (name, a), b in zip(model.policy.state_dict().items(), loaded.policy.state_dict().values()):
        assert th.equal(a, b), name
    obs = env.reset()
    np.testing.assert_array_equal(loaded.q_values(obs), model.q_values(obs))
    joint = {k: v.reshape(2, 2, *v.shape[1:]) for k, v in obs.items()}
    actions, states = np.array([[0, 1], [1, 1]]), np.eye(3, dtype=np.float32)[[0, 2]]
    np.testing.assert_array_equal(loaded.mixed_q(joint, actions, states), model.mixed_q(joint, actions, states))
    np.testing.assert_array_equal(loaded.predict(obs, deterministic=True)[0], model.predict(obs, deterministic=True)[0])
    with pytest.raises(ModelFileError):
        QMIX.load(path, env=SwarmVecEnv("wildfire", n_envs=1, n_drones=2, global_state=True, episode_steps=5))
    with pytest.raises(ModelFileError):
        MultiAgentDQN.load(path)  # another kind of file
