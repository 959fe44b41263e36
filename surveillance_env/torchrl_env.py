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
#: What the next root takes from a step (:meth:`SwarmTorchEnv.step_and_maybe_reset`) and what it leaves.
_GROUP_STEP_KEYS = ("observation", "reward", "done", "terminated", "truncated")
_ROOT_NEXT_KEYS = ("done", "terminated", "truncated", "state")
_ROOT_STEP_KEYS = ("next", GROUP, "_reset", *_ROOT_NEXT_KEYS)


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
        self._one_channel = first.world.aircraft.image_shape[0] == 1
        self.episode_steps = int(first.world.episode_steps)
        e, n = int(n_envs), self.n_drones
        c, h, w = first.world.aircraft.image_shape
        self._image_shape = (h, w, c) if self.channels_last else (c, h, w)
        features = int(first.world.feature_size)
        state = int(first.state_space.shape[0])
        # the observation of the step being built: fresh arrays each step (handed to torch without a copy),
        # the images already in the layout the spec says
        self._images = np.zeros((e, n, *self._image_shape), dtype=np.float32)
        self._features = np.zeros((e, n, features), dtype=np.float32)
        self._last = (self._images.copy(), self._features.copy())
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
        images = obs.images
        if self.channels_last:  # (N, C, H, W) -> (N, H, W, C): for one channel a reshape of the same bytes
            images = images.reshape(self._images.shape[1:]) if self._one_channel else images.transpose(0, 2, 3, 1)
        self._images[e] = images
        self._features[e] = obs.features

    def _tensordict(self, done: np.ndarray, rewards: np.ndarray | None = None) -> TensorDict:
        """The observation (and rewards) of every swarm, with ``done``, as one tensordict of batch ``[E]``.

        Built without tensordict's per-entry checks (``_new_unsafe``): every entry is a fresh CPU
        tensor of the shape its spec says (``check_env_specs`` in the tests), and the checks cost
        more than the step of a swarm. The arrays written for this step become the tensors; the next
        step writes into new ones.
        """
        e, n = self.batch_size[0], self.n_drones
        images, features = torch.from_numpy(self._images), torch.from_numpy(self._features)
        self._last = (self._images, self._features)  # read only from here on: the tensors own them
        self._images, self._features = np.empty_like(self._images), np.empty_like(self._features)
        cpu = self.device if self.device == torch.device("cpu") else None
        observation = TensorDict._new_unsafe({"image": images, "features": features}, batch_size=(e, n), device=cpu)
        group = {"observation": observation}
        if rewards is not None:
            group["reward"] = torch.from_numpy(rewards)
        done_t = torch.from_numpy(done)
        root = {
            GROUP: TensorDict._new_unsafe(group, batch_size=(e, n), device=cpu),
            "done": done_t,
            "terminated": torch.zeros_like(done_t),
            "truncated": done_t.clone(),
        }
        if self.global_state:
            root["state"] = torch.from_numpy(global_states(self.swarms))
        if self.device != torch.device("cpu"):
            return TensorDict._new_unsafe(root, batch_size=self.batch_size).to(self.device)
        return TensorDict._new_unsafe(root, batch_size=self.batch_size, device=self.device)

    # -- EnvBase -------------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDict:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        which = range(len(self.swarms)) if mask is None else np.flatnonzero(mask.reshape(len(self.swarms), -1).any(-1))
        if len(which) < len(self.swarms):  # the other swarms fly on: their rows are those of the last step
            self._images[:], self._features[:] = self._last
        for e in which:
            stream, self._streams[e] = self._streams[e], None  # a seed applies to the next reset only
            self._write(e, self.swarms[e].reset_swarm(stream))
        return self._tensordict(np.zeros((len(self.swarms), 1), dtype=bool))

    def _step(self, tensordict: TensorDictBase) -> TensorDict:
        actions = tensordict.get((GROUP, "action")).detach().cpu().numpy()
        rewards = np.empty((len(self.swarms), self.n_drones, 1), dtype=np.float32)
        done = np.empty((len(self.swarms), 1), dtype=bool)
        for e, swarm in enumerate(self.swarms):
            obs, rewards[e, :, 0], done[e, 0] = swarm.step_swarm(actions[e])
            self._write(e, obs)
        return self._tensordict(done, rewards)

    def step_and_maybe_reset(self, tensordict: TensorDictBase) -> tuple[TensorDictBase, TensorDictBase]:
        """TorchRL's step, ``step_mdp`` and partial reset in one pass over this environment's keys.

        What TorchRL's collectors call once per step. The output is that of
        :meth:`torchrl.envs.EnvBase.step_and_maybe_reset` (tested key by key): the input
        with ``"next"`` set, and the next root, which holds the next observation, state
        and done flags and every other key of the root (the action too, as TorchRL keeps it). The generic
        path spends about as long on its key bookkeeping as 8 swarms spend flying;
        an input it was not written for (another device, a ``"next"`` or ``"_step"``
        already there) takes the generic path.
        """
        if tensordict.device != self.device or "next" in tensordict.keys() or "_step" in tensordict.keys():
            return super().step_and_maybe_reset(tensordict)
        next_td = self._step(tensordict)
        tensordict.set("next", next_td)
        group_in, group_next = tensordict.get(GROUP), next_td.get(GROUP)
        group = {k: v for k, v in group_in.items() if k not in _GROUP_STEP_KEYS}
        group["observation"] = group_next.get("observation")
        root = {k: v for k, v in tensordict.items() if k not in _ROOT_STEP_KEYS}
        root[GROUP] = TensorDict._new_unsafe(group, batch_size=group_in.batch_size, device=tensordict.device)
        for key in _ROOT_NEXT_KEYS:
            if key in next_td.keys():
                root[key] = next_td.get(key)
        # TorchRL's own partial reset (its done check also marks the swarms to reset, "_reset")
        out = TensorDict._new_unsafe(root, batch_size=self.batch_size, device=tensordict.device)
        if bool(next_td.get("done").any()):  # the reset writes into its input: not into the step's "next"
            out = out.clone()
        return tensordict, self.maybe_reset(out)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            return
        self._streams = list(training_streams(int(seed), len(self.swarms)))


__all__ = ["GROUP", "SwarmTorchEnv"]
