"""A small task that needs memory, with the swarm's observation and action spaces.

Like sb3-contrib's CartPole without velocities for ``RecurrentPPO``, this
checks that a recurrent learner remembers, in seconds: a memoryless Q-network
cannot score above chance on it. It goes through the exact data path of
``surveillance_env.SwarmVecEnv`` (E environments x N drones as E * N
sub-environments, ``(1, 30, 40)`` uint8 images, ``1 + 4(N-1)`` float
features, ``Discrete(2)`` actions, SB3's info keys at episode ends).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from algorithms.toy_envs import ToyVecEnv


class CueMemorySwarmVecEnv(ToyVecEnv):
    """Every drone must recall a cue shown only at the first step of its episode.

    Each drone (sub-environment) plays its own episodes of ``episode_length``
    steps. At the start of an episode a cue c in {0, 1} is drawn; only the
    first image shows it. The action taken at the last step is rewarded +1 if
    it equals c, -1 otherwise; the other steps give 0 whatever the action.

    ========  =================================================================
    Action    0 or 1; only the last step's counts
    Image     ``(1, rows, columns)`` uint8: at the first step the upper half of
              the rows is lit for c = 0, the lower half for c = 1; afterwards
              blank
    Features  ``1 + 4(N-1)`` float32: the clock ``t / (episode_length - 1)``,
              then zeros (the shape of the real features, no cue)
    Reward    0, and +1 / -1 at the last step for the right / wrong action
    End       terminated after ``episode_length`` steps
    ========  =================================================================

    A policy without memory knows when to answer (the clock) but not what:
    its best mean return is 0. A policy that remembers scores 1.

    Parameters
    ----------
    n_envs : int
        E, environments; each holds ``n_drones`` drones.
    n_drones : int
        N.
    episode_length : int
        Steps per episode (>= 2).
    image_shape : tuple of int
        ``(channels, rows, columns)``, rows >= 2.
    seed : int, optional
        Seed of the environment's generator (``VecEnv.seed`` also works).

    Examples
    --------
    >>> env = CueMemorySwarmVecEnv(n_envs=1, n_drones=2, episode_length=3, seed=0)
    >>> obs = env.reset()
    >>> obs["image"].shape, obs["features"].shape
    ((2, 1, 30, 40), (2, 5))
    >>> answer = env.cues  # what a perfect memory would answer
    >>> for _ in range(3):
    ...     obs, rewards, dones, infos = env.step(answer)
    >>> rewards.tolist(), dones.tolist(), infos[0]["episode"]["r"]
    ([1.0, 1.0], [True, True], 1.0)
    """

    def __init__(
        self,
        n_envs: int = 2,
        n_drones: int = 2,
        episode_length: int = 8,
        image_shape: tuple[int, int, int] = (1, 30, 40),
        seed: int | None = None,
    ) -> None:
        if episode_length < 2 or image_shape[1] < 2:
            raise ValueError(f"need episode_length >= 2 and >= 2 image rows, got {episode_length}, {image_shape}")
        self.n_envs = int(n_envs)
        self.n_drones = int(n_drones)
        self.episode_length = int(episode_length)
        observation_space = spaces.Dict(
            {
                "image": spaces.Box(0, 1, image_shape, np.uint8),
                "features": spaces.Box(-np.inf, np.inf, (1 + 4 * (self.n_drones - 1),), np.float32),
            }
        )
        self.render_mode = None
        super().__init__(self.n_envs * self.n_drones, observation_space, spaces.Discrete(2))
        self._rng = np.random.default_rng(seed)
        m = self.num_envs
        self._cue = np.zeros(m, dtype=np.int64)
        self._t = np.zeros(m, dtype=np.int64)
        self._return = np.zeros(m, dtype=np.float64)
        self._actions = np.zeros(m, dtype=np.int64)

    @property
    def cues(self) -> np.ndarray:
        """The cue of each sub-environment's running episode (for tests and baselines)."""
        return self._cue.copy()

    def _start(self, idx: np.ndarray) -> None:
        self._cue[idx] = self._rng.integers(2, size=idx.size)
        self._t[idx] = 0
        self._return[idx] = 0.0

    def _observe(self) -> dict[str, np.ndarray]:
        shape = self.observation_space["image"].shape
        half = shape[1] // 2
        image = np.zeros((self.num_envs, *shape), dtype=np.uint8)
        first = self._t == 0
        image[first & (self._cue == 0), :, :half] = 1
        image[first & (self._cue == 1), :, half:] = 1
        features = np.zeros((self.num_envs, 1 + 4 * (self.n_drones - 1)), dtype=np.float32)
        features[:, 0] = self._t / (self.episode_length - 1)
        return {"image": image, "features": features}

    def reset(self) -> VecEnvObs:
        if self._seeds[0] is not None:
            self._rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._start(np.arange(self.num_envs))
        return self._observe()

    def step_wait(self) -> VecEnvStepReturn:
        last = self._t == self.episode_length - 1
        rewards = np.where(last, np.where(self._actions == self._cue, 1.0, -1.0), 0.0).astype(np.float32)
        self._return += rewards
        self._t += 1
        dones = last
        obs = self._observe()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done_idx = np.flatnonzero(dones)
        for i in done_idx:
            infos[i] = {
                "terminal_observation": {key: value[i].copy() for key, value in obs.items()},
                "TimeLimit.truncated": False,
                "episode": {"r": float(self._return[i]), "l": int(self._t[i]), "t": 0.0},
            }
        if done_idx.size:
            self._start(done_idx)
            fresh = self._observe()
            for key in obs:
                obs[key][done_idx] = fresh[key][done_idx]
        return obs, rewards, dones, infos



__all__ = ["CueMemorySwarmVecEnv"]
