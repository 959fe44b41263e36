"""The small test tasks of algorithms.testing.envs: their baselines are what the learning tests compare with."""

from __future__ import annotations

import numpy as np
import pytest

from algorithms.testing.envs import CorridorSwarmVecEnv, CueMemorySwarmVecEnv, best_memoryless_return


def _random_walk_returns(env: CorridorSwarmVecEnv, n_episodes: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    env.reset()
    returns: list[float] = []
    while len(returns) < n_episodes:
        _, _, _, infos = env.step(rng.integers(2, size=env.num_envs))
        returns += [info["episode"]["r"] for info in infos if "episode" in info]
    return np.asarray(returns)


@pytest.mark.parametrize("length, max_steps", [(8, 20), (6, 5), (10, 40)])
def test_corridor_random_policy_return_is_what_a_random_walk_scores(length, max_steps):
    env = CorridorSwarmVecEnv(n_envs=32, n_drones=2, length=length, max_steps=max_steps, seed=0)
    returns = _random_walk_returns(env, n_episodes=4000)
    standard_error = returns.std() / np.sqrt(returns.size)
    assert abs(returns.mean() - env.random_policy_return()) < 4 * standard_error


def test_corridor_optimal_return_is_what_walking_straight_scores():
    env = CorridorSwarmVecEnv(n_envs=8, n_drones=2, seed=0)
    env.reset()
    returns: list[float] = []
    while len(returns) < 2000:
        towards_goal = (env._goal > env._pos).astype(np.int64)  # the image shows the goal; read it from the state
        _, _, _, infos = env.step(towards_goal)
        returns += [info["episode"]["r"] for info in infos if "episode" in info]
    assert abs(np.mean(returns) - env.optimal_return()) < 0.02
    assert env.optimal_return() > env.random_policy_return() + 1.5  # the gap the learning test closes


def test_no_memoryless_policy_scores_on_the_cue_task():
    bound = best_memoryless_return(
        lambda: CueMemorySwarmVecEnv(n_envs=4, n_drones=2, episode_length=4, seed=5), 4 * 500
    )
    assert abs(bound) < 0.1  # 2000 drone episodes: sampling noise ~0.02


class _LeakyCueEnv(CueMemorySwarmVecEnv):
    """The cue task with a bug: the last step's features show the cue."""

    def _observe(self):
        obs = super()._observe()
        obs["features"][:, 1] = np.where(self._t == self.episode_length - 1, self._cue, 0)
        return obs


def test_the_memoryless_bound_detects_a_leak_and_refuses_action_dependent_tasks():
    assert best_memoryless_return(lambda: _LeakyCueEnv(n_envs=4, n_drones=2, episode_length=4, seed=5), 4 * 500) == 1.0
    with pytest.raises(ValueError, match="depend on the actions"):
        best_memoryless_return(lambda: CorridorSwarmVecEnv(n_envs=1, n_drones=2, seed=0), 50)
