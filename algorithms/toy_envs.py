"""Small tasks with the swarm's observation and action spaces, for tests.

Like SB3's ``common.envs`` (IdentityEnv, BitFlippingEnv ...), these exist to
check that an algorithm learns through the exact data path of the real
environments (``surveillance_env.SwarmVecEnv``) in seconds rather than hours:
Dict observations with a ``(1, 30, 40)`` uint8 image and ``1 + 4(N-1)``
float features, ``Discrete(2)`` actions, E environments x N drones presented
as one SB3 ``VecEnv`` of E * N sub-environments with ``n_envs`` and
``n_drones`` attributes, and SB3's info keys at episode ends.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn


class ToyVecEnv(VecEnv):
    """What the small test VecEnvs share: a single process holding every sub-environment."""

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def close(self) -> None:
        pass

    def _indices(self, indices: VecEnvIndices) -> Sequence[int]:
        if indices is None:
            return range(self.num_envs)
        return [indices] if isinstance(indices, int) else list(indices)

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any
    ) -> list[Any]:
        method = getattr(self, method_name)
        return [method(*method_args, **method_kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._indices(indices)]


class CorridorSwarmVecEnv(ToyVecEnv):
    """Every drone walks a corridor of cells to the end its image points at.

    Each drone (sub-environment) lives on its own corridor of ``length`` cells.
    At the start of its episode a goal end (cell 0 or ``length - 1``) is drawn
    at random and the drone starts on a random inner cell at least two cells
    from either end. Only the image tells where the goal is, so a learner has
    to read the image branch.

    ========  =================================================================
    Action    0: one cell towards 0; 1: one cell towards ``length - 1``
    Image     ``(1, rows, columns)`` uint8; the upper half of the rows lights
              the goal cell's block of columns, the lower half the drone's
    Features  ``1 + 4(N-1)`` float32: own position scaled to [-1, 1], then per
              other drone of the same environment its signed offset / length
              and three zeros (the shape of the real features, no goal hint)
    Reward    -0.1 per step; +1 on the step that reaches the goal
    End       terminated at the goal; truncated after ``max_steps`` steps
    ========  =================================================================

    A drone that turns the right way at once scores ``1 - 0.1 (d - 1)`` with
    ``d`` its distance to the goal (0.5 to 0.9 for ``length = 8``); a random
    walk scores about -0.6.

    Parameters
    ----------
    n_envs : int
        E, environments; each holds ``n_drones`` drones.
    n_drones : int
        N.
    length : int
        Cells per corridor (>= 6).
    max_steps : int
        Time limit per episode.
    image_shape : tuple of int
        ``(channels, rows, columns)``; needs ``columns >= length``.
    seed : int, optional
        Seed of the environment's generator (``VecEnv.seed`` also works).
    """

    def __init__(
        self,
        n_envs: int = 2,
        n_drones: int = 2,
        length: int = 8,
        max_steps: int = 20,
        image_shape: tuple[int, int, int] = (1, 30, 40),
        seed: int | None = None,
    ) -> None:
        if length < 6 or image_shape[2] < length or image_shape[1] < 2:
            raise ValueError(f"need length >= 6 and an image with >= length columns, got {length}, {image_shape}")
        self.n_envs = int(n_envs)
        self.n_drones = int(n_drones)
        self.length = int(length)
        self.max_steps = int(max_steps)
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
        self._pos = np.zeros(m, dtype=np.int64)
        self._goal = np.zeros(m, dtype=np.int64)
        self._t = np.zeros(m, dtype=np.int64)
        self._return = np.zeros(m, dtype=np.float64)
        self._actions = np.zeros(m, dtype=np.int64)
        columns = image_shape[2]
        # First column of each cell's block, and one past its last.
        self._col_edges = (np.arange(self.length + 1) * columns) // self.length

    def _start(self, idx: np.ndarray) -> None:
        self._goal[idx] = np.where(self._rng.random(idx.size) < 0.5, 0, self.length - 1)
        self._pos[idx] = self._rng.integers(2, self.length - 2, size=idx.size)
        self._t[idx] = 0
        self._return[idx] = 0.0

    def _observe(self) -> dict[str, np.ndarray]:
        shape = self.observation_space["image"].shape
        half = shape[1] // 2
        columns = np.arange(shape[2])
        image = np.zeros((self.num_envs, *shape), dtype=np.uint8)
        for rows, cell in ((slice(0, half), self._goal), (slice(half, shape[1]), self._pos)):
            lit = (columns >= self._col_edges[cell][:, None]) & (columns < self._col_edges[cell + 1][:, None])
            image[:, :, rows, :] = lit[:, None, None, :]
        pos = self._pos.reshape(self.n_envs, self.n_drones).astype(np.float32)
        offsets = (pos[:, None, :] - pos[:, :, None]) / self.length  # [e, i, j] = pos_j - pos_i
        features = np.zeros((self.n_envs, self.n_drones, 1 + 4 * (self.n_drones - 1)), dtype=np.float32)
        features[:, :, 0] = 2.0 * pos / (self.length - 1) - 1.0
        for i in range(self.n_drones):
            others = [j for j in range(self.n_drones) if j != i]
            features[:, i, 1::4] = offsets[:, i, others]
        return {"image": image, "features": features.reshape(self.num_envs, -1)}

    def reset(self) -> VecEnvObs:
        if self._seeds[0] is not None:
            self._rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._start(np.arange(self.num_envs))
        return self._observe()

    def step_wait(self) -> VecEnvStepReturn:
        self._pos = np.clip(self._pos + 2 * self._actions - 1, 0, self.length - 1)
        self._t += 1
        terminated = self._pos == self._goal
        truncated = (self._t >= self.max_steps) & ~terminated
        rewards = np.where(terminated, 1.0, -0.1).astype(np.float32)
        self._return += rewards
        dones = terminated | truncated
        obs = self._observe()
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        done_idx = np.flatnonzero(dones)
        for i in done_idx:
            infos[i] = {
                "terminal_observation": {key: value[i].copy() for key, value in obs.items()},
                "TimeLimit.truncated": bool(truncated[i]),
                "episode": {"r": float(self._return[i]), "l": int(self._t[i]), "t": 0.0},
            }
        if done_idx.size:
            self._start(done_idx)
            fresh = self._observe()
            for key in obs:
                obs[key][done_idx] = fresh[key][done_idx]
        return obs, rewards, dones, infos

__all__ = ["CorridorSwarmVecEnv", "ToyVecEnv"]
