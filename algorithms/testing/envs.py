"""Small tasks with the swarm's observation and action spaces, for tests.

Like SB3's ``common.envs`` (IdentityEnv, BitFlippingEnv ...), these exist to
check that an algorithm learns through the exact data path of the real
environments (``surveillance_env.SwarmVecEnv``) in seconds rather than hours:
Dict observations with a ``(1, 30, 40)`` uint8 image and ``1 + 4(N-1)``
float features, ``Discrete(2)`` actions, E environments x N drones presented
as one SB3 ``VecEnv`` of E * N sub-environments with ``n_envs`` and
``n_drones`` attributes, and SB3's info keys at episode ends.

:class:`CorridorSwarmVecEnv`
    A task a memoryless policy solves by reading the image (for the DQN).
:class:`CueMemorySwarmVecEnv`
    A task no memoryless policy can score on (for the DRQN), as sb3-contrib's
    CartPole without velocities is for ``RecurrentPPO``;
    :func:`best_memoryless_return` measures that bound.
:class:`TwoStepGameVecEnv`
    QMIX's two-step cooperative game, with a global state (for QMIX), where
    independent learners settle for 7 and the optimum is 8.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvObs, VecEnvStepReturn


class ToyVecEnv(VecEnv):
    """What the small test VecEnvs share: one process holding every drone of E environments x N drones.

    A subclass draws the start of episodes in ``_start(idx)`` (from
    ``self._rng``), builds the observations of every sub-environment in
    ``_observe()``, and ends ``step_wait`` with :meth:`_end_step`, which adds
    SB3's info keys and restarts finished episodes.

    Parameters
    ----------
    n_envs : int
        E, environments; each holds ``n_drones`` drones.
    n_drones : int
        N.
    image_shape : tuple of int
        ``(channels, rows, columns)`` of the image.
    seed : int, optional
        Seed of the environment's generator (``VecEnv.seed`` also works).
    """

    def __init__(self, n_envs: int, n_drones: int, image_shape: tuple[int, int, int], seed: int | None) -> None:
        self.n_envs = int(n_envs)
        self.n_drones = int(n_drones)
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
        self._t = np.zeros(m, dtype=np.int64)
        self._return = np.zeros(m, dtype=np.float64)
        self._actions = np.zeros(m, dtype=np.int64)

    def _start(self, idx: np.ndarray) -> None:
        raise NotImplementedError

    def _observe(self) -> dict[str, np.ndarray]:
        raise NotImplementedError

    def reset(self) -> VecEnvObs:
        if self._seeds[0] is not None:
            self._rng = np.random.default_rng(self._seeds[0])
        self._reset_seeds()
        self._start(np.arange(self.num_envs))
        return self._observe()

    def _end_step(self, rewards: np.ndarray, terminated: np.ndarray, truncated: np.ndarray) -> VecEnvStepReturn:
        """Observe, fill the infos of finished episodes and restart them (after the step's state update)."""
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
    ``d`` its distance to the goal: 0.75 on average for ``length = 8``
    (:meth:`optimal_return`). A uniformly random walk scores -0.957 on average
    there (:meth:`random_policy_return`, computed exactly).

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

    Examples
    --------
    >>> env = CorridorSwarmVecEnv(n_envs=1, n_drones=2, seed=0)
    >>> round(env.random_policy_return(), 3), round(env.optimal_return(), 3)
    (-0.957, 0.75)
    """

    STEP_REWARD = -0.1
    GOAL_REWARD = 1.0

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
        self.length = int(length)
        self.max_steps = int(max_steps)
        super().__init__(n_envs, n_drones, image_shape, seed)
        self._pos = np.zeros(self.num_envs, dtype=np.int64)
        self._goal = np.zeros(self.num_envs, dtype=np.int64)
        # First column of each cell's block, and one past its last.
        self._col_edges = (np.arange(self.length + 1) * image_shape[2]) // self.length

    def _starts(self) -> np.ndarray:
        """The start cells :meth:`_start` draws from (uniformly)."""
        return np.arange(2, self.length - 2)

    def random_policy_return(self) -> float:
        """Mean return of the uniformly random policy, exactly (dynamic programming over cell and time)."""
        cells = np.arange(self.length)
        moves = [np.clip(cells - 1, 0, self.length - 1), np.clip(cells + 1, 0, self.length - 1)]
        means = []
        for goal in (0, self.length - 1):
            value = np.zeros(self.length)  # expected return with no step left
            for _ in range(self.max_steps):
                value = np.mean(
                    [np.where(nxt == goal, self.GOAL_REWARD, self.STEP_REWARD + value[nxt]) for nxt in moves], axis=0
                )
            means.append(value[self._starts()].mean())
        return float(np.mean(means))

    def optimal_return(self) -> float:
        """Mean return of walking straight to the goal."""
        distances = np.concatenate([self._starts(), self.length - 1 - self._starts()])
        returns = np.where(
            distances <= self.max_steps,
            self.GOAL_REWARD + self.STEP_REWARD * (distances - 1),
            self.STEP_REWARD * self.max_steps,
        )
        return float(returns.mean())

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

    def step_wait(self) -> VecEnvStepReturn:
        self._pos = np.clip(self._pos + 2 * self._actions - 1, 0, self.length - 1)
        self._t += 1
        terminated = self._pos == self._goal
        truncated = (self._t >= self.max_steps) & ~terminated
        rewards = np.where(terminated, self.GOAL_REWARD, self.STEP_REWARD).astype(np.float32)
        return self._end_step(rewards, terminated, truncated)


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
    its best mean return is 0 (:func:`best_memoryless_return` measures it). A
    policy that remembers scores 1.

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
        self.episode_length = int(episode_length)
        super().__init__(n_envs, n_drones, image_shape, seed)
        self._cue = np.zeros(self.num_envs, dtype=np.int64)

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

    def step_wait(self) -> VecEnvStepReturn:
        last = self._t == self.episode_length - 1
        rewards = np.where(last, np.where(self._actions == self._cue, 1.0, -1.0), 0.0).astype(np.float32)
        self._t += 1
        return self._end_step(rewards, terminated=last, truncated=np.zeros_like(last))


class TwoStepGameVecEnv(ToyVecEnv):
    """The two-step cooperative game of the QMIX paper (Rashid et al. 2018, section 6.1), for 2 drones.

    Both drones of an environment play one game per episode and get the same
    (team) reward. At the first step (state 1) only drone 0's action counts:
    0 leads to state 2A, 1 to state 2B. In 2A every joint action pays 7; in 2B
    the payoff is ``[[0, 1], [1, 8]]`` (row: drone 0's action, column: drone 1's).
    The episode terminates after the second step.

    ========  =================================================================
    Action    0 or 1
    Image     ``image_shape`` uint8, blank (the state is in the features)
    Features  5 float32: one-hot of the state (1, 2A, 2B), the drone's index
              (0 or 1), 0
    Reward    0 at the first step; the state's payoff at the second
    End       terminated after two steps
    Global    ``info["state"]`` / ``info["next_state"]``: the one-hot of the
              state (``state_dim`` 3; after the last step, that of the state
              played), as ``surveillance_env.SwarmVecEnv(global_state=True)``
    ========  =================================================================

    The optimal joint policy (2B, then both 1) scores 8. Learners that value
    their own actions against a partner acting at random, as independent
    Q-learners on uniformly explored data do, value 2B at most 4.5 (the mean
    of its row or column 1) and choose 2A, scoring 7; a factorization that
    represents the joint value of 2B, as QMIX's mixer can, finds 8.

    Parameters
    ----------
    n_envs : int
        E, games played side by side (2 drones each).
    image_shape : tuple of int
        ``(channels, rows, columns)`` of the blank image.
    seed : int, optional
        Unused by the game (it is deterministic); kept for the VecEnv API.

    Examples
    --------
    >>> env = TwoStepGameVecEnv(n_envs=1)
    >>> _ = env.reset()
    >>> _, rewards, dones, _ = env.step(np.array([1, 0]))  # drone 0 picks 2B
    >>> _, rewards, dones, infos = env.step(np.array([1, 1]))
    >>> rewards.tolist(), dones.tolist(), infos[0]["state"].tolist()
    ([8.0, 8.0], [True, True], [0.0, 0.0, 1.0])
    """

    PAYOFF_2A = np.full((2, 2), 7.0)
    PAYOFF_2B = np.array([[0.0, 1.0], [1.0, 8.0]])
    OPTIMAL_RETURN = 8.0
    global_state = True
    state_dim = 3

    def __init__(self, n_envs: int = 8, image_shape: tuple[int, int, int] = (1, 4, 4), seed: int | None = None) -> None:
        super().__init__(n_envs, 2, image_shape, seed)
        self._state = np.zeros(self.n_envs, dtype=np.int64)  # 0: state 1, 1: 2A, 2: 2B

    def _start(self, idx: np.ndarray) -> None:
        self._state[np.unique(idx // self.n_drones)] = 0
        self._t[idx] = 0
        self._return[idx] = 0.0

    def _one_hot(self, states: np.ndarray) -> np.ndarray:
        return np.eye(3, dtype=np.float32)[states]

    def _observe(self) -> dict[str, np.ndarray]:
        image = np.zeros((self.num_envs, *self.observation_space["image"].shape), dtype=np.uint8)
        features = np.zeros((self.n_envs, 2, 5), dtype=np.float32)
        features[:, :, :3] = self._one_hot(self._state)[:, None, :]
        features[:, 1, 3] = 1.0
        return {"image": image, "features": features.reshape(self.num_envs, 5)}

    def step_wait(self) -> VecEnvStepReturn:
        actions = self._actions.reshape(self.n_envs, 2)
        before = self._state.copy()
        first = before == 0
        payoff = np.where(before == 1, self.PAYOFF_2A[actions[:, 0], actions[:, 1]], 0.0)
        payoff = np.where(before == 2, self.PAYOFF_2B[actions[:, 0], actions[:, 1]], payoff)
        after = np.where(first, 1 + actions[:, 0], before)
        self._state = after
        self._t += 1
        rewards = np.repeat(payoff, 2).astype(np.float32)
        terminated = np.repeat(~first, 2)
        states, next_states = self._one_hot(before), self._one_hot(after)
        obs, rewards, dones, infos = self._end_step(rewards, terminated, np.zeros_like(terminated))
        for k, info in enumerate(infos):
            info["state"], info["next_state"] = states[k // 2], next_states[k // 2]
        return obs, rewards, dones, infos


def greedy_joint_return(model: Any, env: TwoStepGameVecEnv) -> float:
    """Return of one game of ``env`` with every drone greedy (``model.predict(..., deterministic=True)``)."""
    obs, total = env.reset(), 0.0
    for _ in range(2):
        actions, _ = model.predict(obs, deterministic=True)
        obs, rewards, _, _ = env.step(np.asarray(actions))
        total += float(rewards[0])
    return total


def best_memoryless_return(make_env: Callable[[], VecEnv], n_steps: int) -> float:
    """Mean episode return of the best memoryless policy, found exhaustively on a sample.

    For tasks whose observations do not depend on the actions (as in
    :class:`CueMemorySwarmVecEnv`): ``make_env()`` is built and stepped
    ``n_steps`` times once per action, always taking that action; with the
    same seed every run sees the same observations (checked), so each run
    gives the reward of its action at every observation. The best memoryless
    policy takes, at each distinct observation, the action whose rewards sum
    highest over the sample; no policy that maps the current observation to
    an action (a feed-forward Q-network's, stochastic or not) does better on
    this sample. Only episodes that end within ``n_steps`` count.

    A task that needs memory gives ~0 (up to the sampling noise of the
    sums, ~1/sqrt(episodes)); one that leaks the answer into an observation
    gives more.

    Raises
    ------
    ValueError
        If the observations differ between the runs (they depend on the actions).
    """
    runs = []
    for action in range(int(make_env().action_space.n)):
        env = make_env()
        obs, rows = env.reset(), []
        for _ in range(n_steps):
            keys = [b"".join(obs[key][k].tobytes() for key in sorted(obs)) for k in range(env.num_envs)]
            obs, rewards, dones, _ = env.step(np.full(env.num_envs, action))
            rows.append((keys, rewards.astype(np.float64), dones.copy()))
        env.close()
        runs.append(rows)
    totals: dict[bytes, np.ndarray] = defaultdict(lambda: np.zeros(len(runs)))
    pending: list[list[tuple[bytes, np.ndarray]]] = [[] for _ in range(len(runs[0][0][0]))]
    episodes = 0
    for steps in zip(*runs, strict=True):
        keys = steps[0][0]
        if any(other[0] != keys or not np.array_equal(other[2], steps[0][2]) for other in steps[1:]):
            raise ValueError("the observations depend on the actions; best_memoryless_return needs a task where not")
        for k, key in enumerate(keys):
            pending[k].append((key, np.array([step[1][k] for step in steps])))
            if steps[0][2][k]:
                for seen, rewards in pending[k]:
                    totals[seen] += rewards
                pending[k] = []
                episodes += 1
    if episodes == 0:
        raise ValueError(f"no episode ended within {n_steps} steps")
    return float(sum(per_action.max() for per_action in totals.values()) / episodes)


__all__ = [
    "CorridorSwarmVecEnv",
    "CueMemorySwarmVecEnv",
    "ToyVecEnv",
    "TwoStepGameVecEnv",
    "best_memoryless_return",
    "greedy_joint_return",
]
