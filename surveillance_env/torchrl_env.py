"""`SwarmTorchEnv`: E swarms of N drones as one batched TorchRL environment, for BenchMARL and TorchRL.

TorchRL's own :class:`~torchrl.envs.PettingZooWrapper` steps one swarm per
call and builds its tensordicts per step (about 2.3 ms a step here, a hundred
times the environment's own cost). This environment is batched the way
VMAS's tasks are: its batch size is ``[E]``, the number of swarms, and one
:meth:`~torchrl.envs.EnvBase.step` advances every swarm by one decision step
through the compiled kernels (:meth:`SurveillanceEnv.step_swarm`), with the
observations of all E x N drones written into preallocated arrays.

Keys (one group, ``"agents"``, of the N drones; shapes with the batch ``[E]``):

``("agents", "observation", "image")``, (E, N, 30, 40, 1) float32
    The camera image (0/1), channels-last (what BenchMARL's CNN takes); with
    ``channels_last=False``, (E, N, 1, 30, 40).
``("agents", "observation", "features")``, (E, N, 1 + 4(N-1)) float32
    The drone's features (:class:`SurveillanceEnv`).
``"state"``, (E, 5N + B^2) float32
    The swarm's global state (:meth:`SurveillanceEnv.state`), for centralized
    critics and QMIX's mixer; left out with ``global_state=False``.
``("agents", "action")``, (E, N) int64
    0 or 1 per drone.
``("agents", "reward")``, (E, N, 1) float32
    Each drone's reward under ``reward_scheme``.
``"done"``, ``"terminated"``, ``"truncated"``, (E, 1) bool
    The swarm's episode end: there are no terminal states, every swarm is
    truncated after ``episode_steps``.

Seeding: :meth:`~torchrl.envs.EnvBase.set_seed` ``(s)`` gives swarm e the
stream :func:`surveillance_env.vec_env.training_streams` ``(s, E)[e]`` at its
next reset, as :class:`~surveillance_env.vec_env.SwarmVecEnv` does, and
every later episode of that swarm draws from it: the episodes are those of a
:class:`SurveillanceEnv` reset with that stream. A reset with a ``"_reset"``
mask resets only the swarms it marks.

Needs ``torchrl`` (``pip install -e ".[benchmarl]"``).

Examples
--------
>>> env = SwarmTorchEnv("wildfire", n_envs=3, n_drones=2, episode_steps=20)
>>> _ = env.set_seed(0)  # TorchRL returns a seed for a next environment; this one ignores it
>>> td = env.rollout(5)
>>> td.batch_size, td["agents", "observation", "image"].shape
(torch.Size([3, 5]), torch.Size([3, 5, 2, 30, 40, 1]))
>>> td["next", "agents", "reward"].shape, td["state"].shape
(torch.Size([3, 5, 2, 1]), torch.Size([3, 5, 110]))
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from surveillance_env.env import global_states
from surveillance_env.vec_env import make_swarms, training_streams

#: The one agent group: every drone shares a policy (BenchMARL's ``group_map``).
GROUP = "agents"


class SwarmTorchEnv(EnvBase):
    """E :class:`SurveillanceEnv` swarms of N drones as one TorchRL environment of batch size ``[E]``.

    Parameters
    ----------
    task, n_drones, reward_scheme, **params
        As :class:`SurveillanceEnv` (``episode_steps``, the camera options, ...).
    n_envs : int
        E, the number of swarms stepped together.
    channels_last : bool
        Images as (30, 40, 1) (default, BenchMARL's CNN) or (1, 30, 40).
    global_state : bool
        Include ``"state"`` (default; centralized critics, QMIX's mixer); without it
        a step costs less (IPPO, independent learners).
    device : str
        Where the tensordicts live (the environment itself runs on the CPU).
    seed : int, optional
        Calls :meth:`~torchrl.envs.EnvBase.set_seed` (module docstring).
    """

    batch_locked = True

    def __init__(
        self,
        task: str = "wildfire",
        n_envs: int = 1,
        n_drones: int = 2,
        reward_scheme: str = "independent",
        channels_last: bool = True,
        global_state: bool = True,
        device: str = "cpu",
        seed: int | None = None,
        **params: Any,
    ) -> None:
        self.swarms = make_swarms(task, n_envs, n_drones, reward_scheme, **params)
        super().__init__(device=device, batch_size=torch.Size([int(n_envs)]))
        first = self.swarms[0]
        self.task, self.n_drones, self.channels_last = task, int(n_drones), bool(channels_last)
        self.global_state = bool(global_state)
        self.episode_steps = int(first.world.episode_steps)
        e, n = int(n_envs), self.n_drones
        c, h, w = first.world.aircraft.image_shape
        self._image_shape = (h, w, c) if self.channels_last else (c, h, w)
        features = int(first.world.feature_size)
        state = int(first.state_space.shape[0])
        self._images = np.zeros((e, n, c, h, w), dtype=np.float32)
        self._features = np.zeros((e, n, features), dtype=np.float32)
        self._state = np.zeros((e, state), dtype=np.float32)
        self._rewards = np.zeros((e, n, 1), dtype=np.float32)
        self._done = np.zeros((e, 1), dtype=bool)
        self._streams: list[np.random.SeedSequence | None] = [None] * e

        observation = Composite(
            image=Bounded(0.0, 1.0, shape=(e, n, *self._image_shape), dtype=torch.float32, device=self.device),
            features=Unbounded(shape=(e, n, features), dtype=torch.float32, device=self.device),
            shape=(e, n),
        )
        specs = {GROUP: Composite(observation=observation, shape=(e, n))}
        if self.global_state:
            specs["state"] = Unbounded(shape=(e, state), dtype=torch.float32)
        self.observation_spec = Composite(specs, shape=(e,), device=self.device)
        self.action_spec = Composite(
            {GROUP: Composite(action=Categorical(2, shape=(e, n), dtype=torch.int64), shape=(e, n))},
            shape=(e,),
            device=self.device,
        )
        self.reward_spec = Composite(
            {GROUP: Composite(reward=Unbounded(shape=(e, n, 1), dtype=torch.float32), shape=(e, n))},
            shape=(e,),
            device=self.device,
        )
        self.done_spec = Composite(
            {key: Categorical(2, shape=(e, 1), dtype=torch.bool) for key in ("done", "terminated", "truncated")},
            shape=(e,),
            device=self.device,
        )
        if seed is not None:
            self.set_seed(seed)

    # -- the batch, as tensors -----------------------------------------------------------------
    def _write(self, e: int, obs: Any) -> None:
        self._images[e] = obs.images
        self._features[e] = obs.features

    def _tensordict(self, done: torch.Tensor, rewards: np.ndarray | None = None) -> TensorDict:
        """The observation (and rewards) of every swarm, with ``done``, as one tensordict of batch ``[E]``.

        Built without tensordict's per-entry checks (``_new_unsafe``): every entry is a fresh CPU
        tensor of the shape its spec says (``check_env_specs`` in the tests), and the checks cost
        more than the step of a swarm.
        """
        e, n = self.batch_size[0], self.n_drones
        images = torch.from_numpy(self._images.copy())
        if self.channels_last:
            images = images.permute(0, 1, 3, 4, 2)
        features = torch.from_numpy(self._features.copy())
        observation = TensorDict._new_unsafe({"image": images, "features": features}, batch_size=(e, n))
        group = {"observation": observation}
        if rewards is not None:
            group["reward"] = torch.from_numpy(rewards.copy())
        root = {
            GROUP: TensorDict._new_unsafe(group, batch_size=(e, n)),
            "done": done,
            "terminated": torch.zeros_like(done),
            "truncated": done.clone(),
        }
        if self.global_state:
            root["state"] = torch.from_numpy(global_states(self.swarms, self._state).copy())
        td = TensorDict._new_unsafe(root, batch_size=self.batch_size)
        return td if self.device == torch.device("cpu") else td.to(self.device)

    # -- EnvBase -------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDict:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        which = range(len(self.swarms)) if mask is None else np.flatnonzero(mask.reshape(len(self.swarms), -1).any(-1))
        for e in which:
            stream, self._streams[e] = self._streams[e], None  # a seed applies to the next reset only
            self._write(e, self.swarms[e].reset_swarm(stream))
        return self._tensordict(torch.zeros((len(self.swarms), 1), dtype=torch.bool))

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        for e, swarm in enumerate(self.swarms):
            obs, rewards, truncated = swarm.step_swarm(actions[e])
            self._write(e, obs)
            self._rewards[e, :, 0] = rewards
            self._done[e, 0] = truncated
        return self._tensordict(torch.from_numpy(self._done.copy()), self._rewards)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        self._streams = list(training_streams(int(seed), len(self.swarms)))


__all__ = ["GROUP", "SwarmTorchEnv"]
