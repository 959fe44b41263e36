"""`SwarmVecEnv`: E swarm environments x N drones as one SB3 VecEnv with a shared policy."""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from surveillance_env.env import SurveillanceEnv

#: Mixed into the entropy of every training stream (ASCII "SWRM"): no training stream
#: equals the stream of an integer seed, which validation and evaluation episodes use.
TRAINING_STREAM_TAG = 0x5357524D


def training_streams(seed: int, n_swarms: int) -> list[np.random.SeedSequence]:
    """The environment streams of training seed ``seed``, one per swarm (:class:`SwarmVecEnv`).

    >>> a, b = training_streams(0, 2)
    >>> a.entropy == b.entropy == (TRAINING_STREAM_TAG, 0), a.spawn_key, b.spawn_key
    (True, (0,), (1,))
    """
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"a training seed must be an integer >= 0, got {seed!r}")
    return np.random.SeedSequence((TRAINING_STREAM_TAG, int(seed))).spawn(int(n_swarms))


def make_swarms(
    task: str, n_envs: int, n_drones: int = 2, reward_scheme: str = "independent", **params: Any
) -> list[SurveillanceEnv]:
    """E identical swarms, the environments that :class:`SwarmVecEnv` and ``SwarmTorchEnv`` step together.

    Raises ``ValueError`` unless ``n_envs`` is an integer >= 1 (and for any bad setting, as
    :class:`SurveillanceEnv` does).
    """
    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise ValueError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    return [SurveillanceEnv(task, n_drones=n_drones, reward_scheme=reward_scheme, **params) for _ in range(n_envs)]


class SwarmVecEnv(VecEnv):
    """Presents E :class:`SurveillanceEnv` swarms of N drones as E*N sub-environments.

    Sub-environment ``k = e * N + i`` is drone ``i`` of swarm ``e``; every drone
    shares one policy (parameter sharing), and one :meth:`step` advances every
    swarm by one decision step with one batched policy call. At the time
    limit every drone of the swarm gets ``done=True`` with
    ``info["TimeLimit.truncated"] = True`` and ``info["terminal_observation"]``
    (its last observation), and the swarm restarts from its generator.

    Episode statistics at the end of an episode, in ``info["episode"]``:
    ``r`` (the drone's return under the training reward scheme), ``l`` (steps),
    ``t`` (wall time), ``metric`` (the swarm's episode metric: sum over steps and
    drones of the individual rewards, the same for every drone of the swarm),
    and ``terms`` (that drone's sums of r1..r4).

    Seeding: ``seed(s)`` (or ``seed=`` here) gives swarm e the stream
    :func:`training_streams` ``(s, E)[e]`` at the next :meth:`reset`: a child
    of ``np.random.SeedSequence((TRAINING_STREAM_TAG, s))``, spawned per swarm,
    and every later episode of that swarm draws from it. Streams of two
    training seeds, or of two swarms, share no episode, and none equals an
    episode seeded with a plain integer (the validation and evaluation
    seeds), whose entropy lacks the tag. (SB3's convention, ``s + e``, made
    training seeds 0 and 2 fly the same episodes in most swarms.)

    Global state (``global_state=True``, for centralized training such as
    :class:`algorithms.qmix.QMIX`): every step's infos carry, for every
    drone k of swarm e, ``info["state"]``, swarm e's
    :meth:`SurveillanceEnv.state` when the actions were chosen, and
    ``info["next_state"]``, its state after the step (the episode's last
    state at a time limit, before the restart). The drones of a swarm share
    the two arrays; :attr:`state_dim` is their length.

    Parameters
    ----------
    task, n_drones, reward_scheme, **params
        As :class:`SurveillanceEnv`.
    n_envs : int
        E, the number of swarms.
    seed : int, optional
        Seeds the first :meth:`reset` as :meth:`seed` does (unseeded when left out).
    global_state : bool
        Add the swarms' global states to the infos (above).
    """

    def __init__(
        self,
        task: str = "wildfire",
        n_envs: int = 1,
        n_drones: int = 2,
        reward_scheme: str = "independent",
        seed: int | None = None,
        global_state: bool = False,
        **params: Any,
    ) -> None:
        if not isinstance(global_state, (bool, np.bool_)):
            raise ValueError(f"global_state must be True or False, got {global_state!r}")
        self.envs = make_swarms(task, n_envs, n_drones, reward_scheme, **params)
        first = self.envs[0]
        self.task = task
        self.n_envs = int(n_envs)
        self.n_drones = first.n_drones
        self.reward_scheme = reward_scheme
        super().__init__(
            self.n_envs * self.n_drones,
            first.observation_space("drone_0"),
            first.action_space("drone_0"),
        )
        n = self.num_envs
        self._returns = np.zeros(n)
        self._terms = np.zeros((n, 4))
        self._lengths = np.zeros(n, dtype=np.int64)
        self._t0 = [time.time()] * self.n_envs
        self._actions: np.ndarray | None = None
        self.global_state = bool(global_state)
        #: Length of a swarm's global state (:meth:`SurveillanceEnv.state`).
        self.state_dim = int(first.state_space.shape[0])
        self._states: list[np.ndarray | None] = [None] * self.n_envs
        if seed is not None:
            self.seed(seed)

    def __setstate__(self, state: dict[str, Any]) -> None:
        # Checkpoints of runs started before the global state existed lack its attributes.
        state.setdefault("global_state", False)
        state.setdefault("_states", [None] * state["n_envs"])
        self.__dict__.update(state)
        if "state_dim" not in state:
            self.state_dim = int(self.envs[0].state_space.shape[0]) if hasattr(self.envs[0], "state_space") else 0

    # -- helpers ---------------------------------------------------------------------------
    def _slice(self, e: int) -> slice:
        return slice(e * self.n_drones, (e + 1) * self.n_drones)

    def _empty_obs(self) -> dict[str, np.ndarray]:
        space: spaces.Dict = self.observation_space  # type: ignore[assignment]
        return {
            "image": np.empty((self.num_envs, *space["image"].shape), dtype=np.uint8),
            "features": np.empty((self.num_envs, *space["features"].shape), dtype=np.float32),
        }

    def _reset_env(self, e: int, seed: int | None) -> Any:
        sl = self._slice(e)
        self._returns[sl] = 0.0
        self._terms[sl] = 0.0
        self._lengths[sl] = 0
        self._t0[e] = time.time()
        obs = self.envs[e].reset_swarm(seed)
        if self.global_state:
            self._states[e] = self.envs[e].state()
        return obs

    # -- VecEnv API ------------------------------------------------------------------------
    def seed(self, seed: int | None = None) -> list[np.random.SeedSequence | None]:  # type: ignore[override]
        """Seed the next :meth:`reset`: swarm e gets :func:`training_streams` ``(seed, E)[e]`` (class docstring)."""
        if seed is None:
            streams: list[np.random.SeedSequence | None] = [None] * self.n_envs
        else:
            streams = list(training_streams(seed, self.n_envs))
        self._seeds = [streams[k // self.n_drones] for k in range(self.num_envs)]  # type: ignore[assignment]
        return streams

    def reset(self) -> dict[str, np.ndarray]:
        obs = self._empty_obs()
        for e in range(self.n_envs):
            o = self._reset_env(e, self._seeds[e * self.n_drones])
            sl = self._slice(e)
            obs["image"][sl] = o.images
            obs["features"][sl] = o.features
        self._reset_seeds()
        self._reset_options()
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions).reshape(self.num_envs)

    def step_wait(self):
        actions = self._actions
        if actions is None:
            raise RuntimeError("step_async must be called before step_wait")
        n = self.n_drones
        obs = self._empty_obs()
        rewards = np.empty(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for e, env in enumerate(self.envs):
            sl = self._slice(e)
            o, r, truncated = env.step_swarm(actions[sl])
            if self.global_state:
                state, next_state = self._states[e], env.state()
                self._states[e] = next_state
            rewards[sl] = r
            self._returns[sl] += r
            self._terms[sl] += o.reward_terms
            self._lengths[sl] += 1
            if truncated:
                dones[sl] = True
                metric = float(self._terms[sl].sum())
                elapsed = time.time() - self._t0[e]
                for i in range(n):
                    k = e * n + i
                    infos[k] = {
                        "TimeLimit.truncated": True,
                        "terminal_observation": {
                            "image": o.images[i].copy(),
                            "features": o.features[i].copy(),
                        },
                        "episode": {
                            "r": float(self._returns[k]),
                            "l": int(self._lengths[k]),
                            "t": round(elapsed, 6),
                            "metric": metric,
                            "terms": self._terms[k].copy(),
                        },
                    }
                o = self._reset_env(e, None)
            if self.global_state:
                for k in range(e * n, (e + 1) * n):
                    infos[k]["state"] = state
                    infos[k]["next_state"] = next_state
            obs["image"][sl] = o.images
            obs["features"][sl] = o.features
        self._actions = None
        return obs, rewards, dones, infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def _env_indices(self, indices: VecEnvIndices) -> list[int]:
        # sub-env (drone) indices -> swarm indices, each swarm once
        if indices is None:
            return list(range(self.n_envs))
        if isinstance(indices, (int, np.integer)):
            indices = [int(indices)]
        return sorted({int(k) // self.n_drones for k in indices})

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.envs[k // self.n_drones], attr_name) for k in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for e in self._env_indices(indices):
            setattr(self.envs[e], attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs) -> list[Any]:
        return [getattr(self.envs[e], method_name)(*method_args, **method_kwargs) for e in self._env_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

    def get_images(self) -> Sequence[np.ndarray | None]:
        from surveillance_env import render as _render

        return [_render.frame(env) for env in self.envs]
