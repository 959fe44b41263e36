"""Replay buffers for the swarm's recurrent learner (DRQN).

:class:`EpisodeReplayBuffer` keeps every drone's stream of experience in
order, so that it can hand out **traces**: ``trace_length`` consecutive steps
of one drone's episode, the unit a recurrent Q-network is trained on
(Hausknecht & Stone 2015; the thesis used traces of 8 and 20 steps).

Layout, as SB3's ``ReplayBuffer``: arrays of shape ``(buffer_size // n_envs,
n_envs, ...)``, one column per sub-environment. With
``surveillance_env.SwarmVecEnv`` column ``k = e * N + i`` is drone ``i`` of
environment ``e``, so a column is one drone's stream and a trace never mixes
drones. Each column is a ring: once full, the oldest steps are overwritten.
Every stored step carries the id of its episode and its index in the
episode; a window is a trace only if it lies inside one episode, in order,
and its last step's next observation is known (the following stored step,
or the terminal observation of an episode end). Observations keep the
space's dtype (the ``uint8`` images stay ``uint8``); the next observation of
a step is the following step's observation, so only episode ends keep a copy
of their terminal observation.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import BaseBuffer
from stable_baselines3.common.type_aliases import TensorDict
from stable_baselines3.common.vec_env import VecNormalize


class TraceReplaySamples(NamedTuple):
    """A batch of B traces of length L (SB3's ``ReplayBufferSamples``, over time).

    Attributes
    ----------
    observations : dict of str to Tensor
        ``(B, L + 1, ...)``, in the space's dtype: the observations of the L
        steps, then the next observation of the last step (the terminal
        observation when the episode ended there). Steps past the end of a
        short episode are zeros.
    actions : Tensor
        ``(B, L)`` int64.
    rewards : Tensor
        ``(B, L)`` float32.
    dones : Tensor
        ``(B, L)`` float32, 1 where the episode terminated after the step (time
        limits are not terminations when ``handle_timeout_termination``).
    mask : Tensor
        ``(B, L)`` float32, 1 where the step's TD error enters the loss: the
        steps after the burn-in that lie inside the episode.
    """

    observations: TensorDict
    actions: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    mask: th.Tensor


class TraceIndices(NamedTuple):
    """Where the traces of a batch lie in the buffer (see :meth:`EpisodeReplayBuffer.sample_indices`).

    Attributes
    ----------
    starts : ndarray
        ``(B,)`` row of each trace's first step.
    envs : ndarray
        ``(B,)`` column (sub-environment) of each trace.
    lengths : ndarray
        ``(B,)`` steps of the trace inside the episode: ``trace_length``, or
        fewer for an episode shorter than that (padded).
    """

    starts: np.ndarray
    envs: np.ndarray
    lengths: np.ndarray


class EpisodeReplayBuffer(BaseBuffer):
    """Per-drone episode replay that samples traces (module docstring).

    Parameters
    ----------
    buffer_size : int
        Capacity in transitions, split evenly over the ``n_envs`` columns.
    observation_space : gymnasium.spaces.Dict or Box
    action_space : gymnasium.spaces.Discrete
    device : torch device or "auto"
        Where sampled tensors go.
    n_envs : int
        Sub-environments (streams), E * N for a swarm.
    optimize_memory_usage : bool
        Accepted for SB3's interface; must be False (this buffer already
        stores each observation once).
    trace_length : int
        L, steps per trace (the thesis: 8 and 20).
    burn_in : int, optional
        Leading steps of every trace left out of the loss, used only to warm
        up the LSTM state from zero; default ``trace_length // 2`` (the
        thesis: the first half).
    handle_timeout_termination : bool
        Read ``info["TimeLimit.truncated"]`` so that time limits are not
        stored as terminations (SB3's flag of the same name).
    pad_short_episodes : bool
        Also sample episodes shorter than ``trace_length``, from their first
        step, padded with masked zeros; otherwise they are never sampled.
    seed : int, optional
        Seed of the buffer's own generator, used for sampling.

    Examples
    --------
    Two streams: one episode of 10 steps, and two of 5.

    >>> space = spaces.Box(-1.0, 1.0, (2,), np.float32)
    >>> buffer = EpisodeReplayBuffer(40, space, spaces.Discrete(2), "cpu", n_envs=2, trace_length=4, seed=0)
    >>> for t in range(10):
    ...     done = np.array([t == 9, t % 5 == 4])
    ...     buffer.add(np.full((2, 2), t), np.zeros((2, 2)), np.zeros(2), np.zeros(2), done, [{}, {}])
    >>> buffer.n_valid_traces()  # 7 windows of 4 in the long episode, 2 in each short one
    11
    >>> batch = buffer.sample(3)
    >>> tuple(batch.observations.shape), batch.mask[0].tolist()
    ((3, 5, 2), [0.0, 0.0, 1.0, 1.0])

    Notes
    -----
    Start points are drawn uniformly among all valid ones, with replacement.
    Calling :meth:`end_episodes` (done by the DRQN when ``learn`` resets the
    environment) closes the running episodes without a terminal observation:
    their last step is then never the last step of a trace.
    """

    observation_space: spaces.Space

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        trace_length: int = 8,
        burn_in: int | None = None,
        handle_timeout_termination: bool = True,
        pad_short_episodes: bool = True,
        seed: int | None = None,
    ) -> None:
        if optimize_memory_usage:
            raise ValueError(
                "EpisodeReplayBuffer does not implement optimize_memory_usage (it stores each observation once)"
            )
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"EpisodeReplayBuffer needs a Discrete action space, got {action_space}")
        if isinstance(trace_length, bool) or not isinstance(trace_length, (int, np.integer)) or trace_length < 1:
            raise ValueError(f"trace_length must be a positive integer, got {trace_length!r}")
        burn_in = int(trace_length) // 2 if burn_in is None else burn_in
        if isinstance(burn_in, bool) or not isinstance(burn_in, (int, np.integer)) or not 0 <= burn_in < trace_length:
            raise ValueError(f"burn_in must be an integer in [0, trace_length), got {burn_in!r}")
        super().__init__(buffer_size, observation_space, action_space, device, n_envs=n_envs)
        self.buffer_size = max(buffer_size // n_envs, 1)
        if self.buffer_size <= trace_length:
            raise ValueError(
                f"each of the {n_envs} columns holds {self.buffer_size} steps, not more than trace_length={trace_length}; "
                "enlarge buffer_size"
            )
        self.trace_length = int(trace_length)
        self.burn_in = int(burn_in)
        self.handle_timeout_termination = handle_timeout_termination
        self.pad_short_episodes = pad_short_episodes
        self._rng = np.random.default_rng(seed)

        self._keys: tuple[str, ...] | None
        if isinstance(observation_space, spaces.Dict):
            self._keys = tuple(observation_space.spaces)
            obs_spaces = dict(observation_space.spaces)
        else:
            self._keys = None
            obs_spaces = {"": observation_space}
        shape = (self.buffer_size, self.n_envs)
        self.observations = {
            key: np.zeros((*shape, *space.shape), dtype=space.dtype)  # type: ignore[misc]
            for key, space in obs_spaces.items()
        }
        self.actions = np.zeros(shape, dtype=np.int64)
        self.rewards = np.zeros(shape, dtype=np.float32)
        self.terminated = np.zeros(shape, dtype=bool)  # the episode terminated after this step
        self.episode_ends = np.zeros(shape, dtype=bool)  # the episode ended (terminated or truncated) after it
        self.episode_ids = np.full(shape, -1, dtype=np.int64)  # -1: never written
        self.episode_steps = np.full(shape, -1, dtype=np.int64)
        # Next observation of steps after which an episode ended, keyed by row * n_envs + column.
        self.terminal_observations: dict[int, dict[str, np.ndarray]] = {}
        self._current_ids = np.arange(self.n_envs, dtype=np.int64)
        self._current_steps = np.zeros(self.n_envs, dtype=np.int64)
        self._next_id = self.n_envs
        self._version = 0  # bumped by every change, to reuse the valid start points between changes
        self._valid_cache: tuple[int, np.ndarray, np.ndarray] | None = None

    # ---------------------------------------------------------------- writing
    def _as_dict(self, obs: Any) -> dict[str, np.ndarray]:
        return {key: np.asarray(obs[key]) for key in self._keys} if self._keys is not None else {"": np.asarray(obs)}

    def add(
        self,
        obs: dict[str, np.ndarray] | np.ndarray,
        next_obs: dict[str, np.ndarray] | np.ndarray,
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        """Store one step of every stream (SB3's ``ReplayBuffer.add`` signature).

        ``next_obs`` is read only where ``done``: its rows there are the terminal
        observations (SB3's ``_store_transition`` puts them in).
        """
        row = self.pos
        done = np.asarray(done, dtype=bool).reshape(self.n_envs)
        if self.full:
            for k in range(self.n_envs):
                self.terminal_observations.pop(row * self.n_envs + k, None)
        for key, value in self._as_dict(obs).items():
            self.observations[key][row] = value.reshape(self.observations[key].shape[1:])
        self.actions[row] = np.asarray(action).reshape(self.n_envs)
        self.rewards[row] = np.asarray(reward, dtype=np.float32).reshape(self.n_envs)
        if self.handle_timeout_termination:
            timeouts = np.array([bool(info.get("TimeLimit.truncated", False)) for info in infos], dtype=bool)
        else:
            timeouts = np.zeros(self.n_envs, dtype=bool)
        self.terminated[row] = done & ~timeouts
        self.episode_ends[row] = done
        self.episode_ids[row] = self._current_ids
        self.episode_steps[row] = self._current_steps
        if done.any():
            next_dict = self._as_dict(next_obs)
            for k in np.flatnonzero(done):
                self.terminal_observations[row * self.n_envs + int(k)] = {
                    key: v[k].copy() for key, v in next_dict.items()
                }
        self._current_steps += 1
        self._start_episodes(done)
        self.pos += 1
        if self.pos == self.buffer_size:
            self.full = True
            self.pos = 0
        self._version += 1

    def _start_episodes(self, which: np.ndarray) -> None:
        n_new = int(which.sum())
        self._current_ids[which] = np.arange(self._next_id, self._next_id + n_new)
        self._current_steps[which] = 0
        self._next_id += n_new

    def end_episodes(self, envs: np.ndarray | None = None) -> None:
        """Close the running episode of ``envs`` (default: all) without a terminal observation.

        For an environment reset that the buffer did not see as ``done``.
        """
        which = np.ones(self.n_envs, dtype=bool) if envs is None else np.isin(np.arange(self.n_envs), envs)
        self._start_episodes(which)
        self._version += 1

    def reset(self) -> None:
        super().reset()
        self.episode_ids.fill(-1)
        self.episode_steps.fill(-1)
        self.episode_ends.fill(False)
        self.terminated.fill(False)
        self.terminal_observations.clear()
        self.end_episodes()

    # --------------------------------------------------------------- sampling
    def _valid_starts(self) -> tuple[np.ndarray, np.ndarray]:
        """Flat indices (row * n_envs + column) of the valid trace starts, and each trace's length."""
        if self._valid_cache is not None and self._valid_cache[0] == self._version:
            return self._valid_cache[1], self._valid_cache[2]
        n_length = self.trace_length
        ids, steps, ends = self.episode_ids, self.episode_steps, self.episode_ends

        def ahead(array: np.ndarray, offset: int) -> np.ndarray:
            # ahead(a, j)[t] = a[(t + j) % rows]; the episode and step checks reject wrapped or stale rows.
            return np.roll(array, -offset, axis=0)

        last_ids, last_steps = ahead(ids, n_length - 1), ahead(steps, n_length - 1)
        next_ids, next_steps = ahead(ids, n_length), ahead(steps, n_length)
        in_one_episode = (ids >= 0) & (last_ids == ids) & (last_steps - steps == n_length - 1)
        next_known = ahead(ends, n_length - 1) | ((next_ids == ids) & (next_steps == last_steps + 1))
        full = np.flatnonzero(in_one_episode & next_known)
        starts, lengths = [full], [np.full(full.size, n_length, dtype=np.int64)]

        if self.pad_short_episodes and n_length > 1:
            # Episodes shorter than a trace, stored whole: first step here, end within n_length - 1 rows.
            first = np.flatnonzero((steps == 0).ravel())
            if first.size:
                rows, cols = np.divmod(first, self.n_envs)
                offsets = np.arange(n_length - 1)
                window = (rows[:, None] + offsets) % self.buffer_size
                same = ids[window, cols[:, None]] == ids[rows, cols][:, None]
                ordered = steps[window, cols[:, None]] == offsets
                ended = same & ordered & ends[window, cols[:, None]]
                # The episode is whole if every row up to its end is in order.
                whole = np.cumprod(same & ordered, axis=1).astype(bool)
                hit = ended & whole
                short = hit.any(axis=1)
                starts.append(first[short])
                lengths.append(hit[short].argmax(axis=1) + 1)
        valid = np.concatenate(starts)
        valid_lengths = np.concatenate(lengths)
        self._valid_cache = (self._version, valid, valid_lengths)
        return valid, valid_lengths

    def n_valid_traces(self) -> int:
        """How many distinct traces can be sampled now."""
        return int(self._valid_starts()[0].size)

    def valid_indices(self) -> TraceIndices:
        """Every trace that can be sampled now, once each (the set :meth:`sample_indices` draws from)."""
        valid, lengths = self._valid_starts()
        rows, envs = np.divmod(valid, self.n_envs)
        return TraceIndices(starts=rows, envs=envs, lengths=lengths.copy())

    def sample_indices(self, batch_size: int) -> TraceIndices:
        """Draw ``batch_size`` trace positions uniformly among the valid ones (with replacement)."""
        valid, lengths = self._valid_starts()
        if valid.size == 0:
            raise ValueError(
                f"the buffer holds no trace of {self.trace_length} steps inside one episode yet "
                f"({self.size()} rows x {self.n_envs} streams stored); collect more steps before training "
                "(raise learning_starts) or shorten trace_length"
            )
        pick = self._rng.integers(valid.size, size=batch_size)
        rows, envs = np.divmod(valid[pick], self.n_envs)
        return TraceIndices(starts=rows, envs=envs, lengths=lengths[pick])

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> TraceReplaySamples:  # type: ignore[override]
        """``batch_size`` traces (not transitions), see :class:`TraceReplaySamples`."""
        if env is not None:
            raise ValueError("EpisodeReplayBuffer does not support VecNormalize")
        return self._get_samples(self.sample_indices(batch_size))  # type: ignore[arg-type]

    def _get_samples(self, indices: TraceIndices, env: VecNormalize | None = None) -> TraceReplaySamples:  # type: ignore[override]
        starts, envs, lengths = indices
        n_length = self.trace_length
        steps = np.arange(n_length + 1)
        rows = (starts[:, None] + steps) % self.buffer_size  # (B, L + 1)
        cols = envs[:, None]
        inside = steps[None, :n_length] < lengths[:, None]  # (B, L): steps of the episode

        observations = {key: array[rows, cols] for key, array in self.observations.items()}
        # Position `lengths` holds the next observation of the last step; past it, zeros.
        last_rows = rows[np.arange(starts.size), lengths - 1]
        for b in np.flatnonzero(self.episode_ends[last_rows, envs]):
            terminal = self.terminal_observations[int(last_rows[b]) * self.n_envs + int(envs[b])]
            for key in observations:
                observations[key][b, lengths[b]] = terminal[key]
        after = steps[None, :] > lengths[:, None]
        if after.any():
            for key in observations:
                observations[key][after] = 0

        step_rows, step_cols = rows[:, :n_length], cols
        actions = np.where(inside, self.actions[step_rows, step_cols], 0)
        rewards = np.where(inside, self.rewards[step_rows, step_cols], 0.0).astype(np.float32)
        dones = (inside & self.terminated[step_rows, step_cols]).astype(np.float32)
        mask = (inside & (steps[None, :n_length] >= self.burn_in)).astype(np.float32)

        obs_tensors = {key: self.to_torch(value, copy=False) for key, value in observations.items()}
        return TraceReplaySamples(
            observations=obs_tensors if self._keys is not None else obs_tensors[""],  # type: ignore[arg-type]
            actions=self.to_torch(actions, copy=False),
            rewards=self.to_torch(rewards, copy=False),
            dones=self.to_torch(dones, copy=False),
            mask=self.to_torch(mask, copy=False),
        )


__all__ = ["EpisodeReplayBuffer", "TraceIndices", "TraceReplaySamples"]
