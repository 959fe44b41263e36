"""Checkpoints resume training bit for bit (algorithms.checkpoint), for DQN, DRQN and QMIX."""

from __future__ import annotations

import numpy as np
import pytest
import torch as th
from _budgets import CHECKPOINT as SCHEDULE

from algorithms import MultiAgentDQN
from algorithms.checkpoint import CheckpointError, StopTraining, load_checkpoint, remaining_timesteps, save_checkpoint
from algorithms.drqn import DRQN
from algorithms.qmix import QMIX
from algorithms.testing.envs import CorridorSwarmVecEnv, CueMemorySwarmVecEnv, TwoStepGameVecEnv

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def build(algorithm: str, seed: int = 3):
    if algorithm == "dqn":
        return MultiAgentDQN(CorridorSwarmVecEnv(n_envs=2, n_drones=2), net="compact", seed=seed, **SCHEDULE)
    if algorithm == "qmix":  # the mixer, its target and the buffer's global states are state too
        return QMIX(TwoStepGameVecEnv(n_envs=2), net="compact", seed=seed, **SCHEDULE)
    return DRQN(CueMemorySwarmVecEnv(n_envs=2, n_drones=2), net="compact", seed=seed, trace_length=4, **SCHEDULE)


def weights(model) -> list[np.ndarray]:
    return [t.detach().cpu().numpy().copy() for t in model.policy.state_dict().values()]


def learn_with_stops(algorithm: str, stops: list[int], tmp_path) -> tuple[object, list[int]]:
    """Train, stopping at each swarm step of ``stops`` and resuming a freshly built model from the checkpoint."""
    path = tmp_path / f"{algorithm}.pt"
    model, stopped_at = build(algorithm), []
    remaining = list(stops)

    def hook(m) -> None:
        if remaining and m.swarm_steps >= remaining[0]:
            remaining.pop(0)
            stopped_at.append(m.swarm_steps)
            save_checkpoint(m, path, extra={"stopped_at": m.swarm_steps})
            raise StopTraining

    model.boundary_hooks.append(hook)
    fresh = True
    while True:
        try:
            if fresh:
                model.learn()
            else:
                model.learn(remaining_timesteps(model), reset_num_timesteps=False)
            return model, stopped_at
        except StopTraining:
            # a whole new process would start from here: global generators scrambled on purpose
            np.random.seed(12345)
            th.manual_seed(999)
            model = build(algorithm)
            assert load_checkpoint(model, path) == {"stopped_at": stopped_at[-1]}
            model.boundary_hooks.append(hook)
            fresh = False


@pytest.mark.parametrize("algorithm", ["dqn", "drqn", "qmix"])
def test_a_run_stopped_and_resumed_twice_equals_the_uninterrupted_run_bit_for_bit(algorithm, tmp_path):
    np.random.seed(0)
    reference = build(algorithm).learn()
    # before learning starts, and mid-episode after updates began (corridor episodes: 20 steps)
    np.random.seed(0)
    resumed, stopped_at = learn_with_stops(algorithm, [30, 175], tmp_path)
    assert stopped_at == [30, 180]  # rollout boundaries: every 10 swarm steps
    assert resumed.swarm_steps == reference.swarm_steps == 300
    assert resumed._n_updates == reference._n_updates > 0
    for a, b in zip(weights(resumed), weights(reference)):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(
        resumed.policy.q_net_target.state_dict().values(), reference.policy.q_net_target.state_dict().values()
    ):
        assert th.equal(a, b)
    assert resumed.exploration_rate == reference.exploration_rate
    # what follows training is the same too: the next episodes and the next exploration coins
    assert np.array_equal(resumed._explore_rng.random(5), reference._explore_rng.random(5))


def test_resuming_without_the_checkpoint_the_global_generator_changes_the_run(tmp_path):
    """The test above can fail: losing one piece of state (here NumPy's generator, which the replay buffer samples with) changes the weights."""
    np.random.seed(0)
    reference = build("dqn").learn()
    path = tmp_path / "c.pt"
    model = build("dqn")

    def hook(m):
        if m.swarm_steps >= 150:
            save_checkpoint(m, path)
            raise StopTraining

    model.boundary_hooks.append(hook)
    np.random.seed(0)
    with pytest.raises(StopTraining):
        model.learn()
    model = build("dqn")
    load_checkpoint(model, path)
    np.random.seed(7)  # what a checkpoint that forgot the global generator would leave
    model.learn(remaining_timesteps(model), reset_num_timesteps=False)
    assert any(not np.array_equal(a, b) for a, b in zip(weights(model), weights(reference)))


def test_a_checkpoint_of_another_config_or_class_is_refused(tmp_path):
    path = save_checkpoint(build("dqn"), tmp_path / "c.pt")
    other = MultiAgentDQN(
        CorridorSwarmVecEnv(n_envs=2, n_drones=2), net="compact", seed=3, **{**SCHEDULE, "batch_size": 8}
    )
    with pytest.raises(CheckpointError, match="another config"):
        load_checkpoint(other, path)
    with pytest.raises(CheckpointError, match="MultiAgentDQN, not a DRQN"):
        load_checkpoint(build("drqn"), path)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(build("dqn"), tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="has no readable digest file"):
        load_checkpoint(build("dqn"), tmp_path / "junk.pt")
    # one flipped bit: torch.load would read it without a word; its digest does not match
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0x10
    path.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="is damaged"):
        load_checkpoint(build("dqn"), path)


def test_a_process_killed_between_the_digest_and_the_checkpoint_leaves_a_checkpoint_that_loads(tmp_path):
    path = save_checkpoint(build("dqn"), tmp_path / "c.pt")
    old = path.read_bytes()
    save_checkpoint(build("dqn"), path, extra={"second": True})
    path.write_bytes(old)  # as if the rename of the second had never happened; its digest was written first
    load_checkpoint(build("dqn"), path)
