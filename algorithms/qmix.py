"""QMIX for drone swarms: centralized training, decentralized execution (SB3's ``DQN`` extended).

QMIX (Rashid et al., "QMIX: Monotonic Value Function Factorisation for Deep
Multi-Agent Reinforcement Learning", ICML 2018) learns one Q-function per
drone, ``Q_i(o_i, a_i)``, and trains them *through* a mixing network that
combines them into the swarm's value::

    Q_tot(s, a_1..a_N) = mixer(Q_1(o_1, a_1), ..., Q_N(o_N, a_N); s)

on the team reward, where ``s`` is a global state no drone observes. The
mixer's weights come from hypernetworks of ``s`` and pass through an
absolute value, so ``Q_tot`` is monotonic in every ``Q_i``
(:class:`QMixer`): the joint greedy action is every drone's own greedy
action, and the drones fly decentralized, each greedy on its own Q, exactly
as the parameter-shared DQN's drones do.

What is reused and what is written here:

- The per-drone network is the DQN's (:class:`~algorithms.policies.SwarmDQNPolicy`,
  ``net="thesis"`` or ``"compact"``), shared by all drones, as in the
  thesis's DQN; the QMIX paper used recurrent agents (a GRU), we keep the
  feed-forward one so that the comparison with the team-reward DQN differs
  in the mixer alone.
- SB3 supplies the loop (:class:`MultiAgentDQN`, hence ``DQN``): rollouts,
  epsilon schedule, target-network period, logger, ``learn``/``predict``,
  and the replay storage (``DictReplayBuffer``): :class:`JointReplayBuffer`
  adds the global states and samples *joint* transitions, all N drones of
  one swarm at one step (SB3's buffer already stores the drones of a swarm
  step side by side in one row).
- The mixer follows the paper's architecture (pymarl's ``QMixer``: one
  hidden layer of ``mixing_embed_dim`` ELU units, hypernetworks of
  ``hypernet_dim`` units for the first and last weights, a state-dependent
  bias through a 2-layer network); it is a few lines of PyTorch and no
  maintained package ships it on SB3, so it is written here.

The global state is the environment's (``SurveillanceEnv.state``: every
drone's position, heading and bank, and the share of active cells in each
100 m x 100 m block), supplied by ``SwarmVecEnv(..., global_state=True)``
in the infos of every step.

The team reward is the mean of the drones' stored rewards: with
``reward_scheme="team"`` every drone already gets that mean, with
``"independent"`` QMIX still optimizes the swarm's mean reward.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.buffers import DictReplayBuffer
from stable_baselines3.common.type_aliases import GymEnv, TensorDict
from stable_baselines3.common.utils import polyak_update
from stable_baselines3.common.vec_env import VecNormalize
from torch import nn
from torch.nn import functional as F

from algorithms.madqn import MultiAgentDQN, SwarmDQNConfig
from algorithms.policies import SwarmDQNPolicy


@dataclass(frozen=True)
class QMIXConfig(SwarmDQNConfig):
    """Hyperparameters of :class:`QMIX`: those of the DQN plus the mixer's.

    Every field of :class:`~algorithms.madqn.SwarmDQNConfig` keeps its meaning
    (``batch_size`` counts transitions: a batch holds ``batch_size // N`` joint
    transitions of N drones each; ``target_update_every`` copies the agent
    network and the mixer together).

    Attributes
    ----------
    mixing_embed_dim : int
        Hidden units of the mixing network (QMIX paper: 32).
    hypernet_dim : int
        Hidden units of the hypernetworks that make the mixer's weights
        (QMIX paper: 64).
    """

    mixing_embed_dim: int = 32
    hypernet_dim: int = 64

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("mixing_embed_dim", "hypernet_dim"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")


class QMixer(nn.Module):
    """Monotonic mixing network: ``Q_tot = |W2(s)|^T elu(|W1(s)|^T q + b1(s)) + b2(s)``.

    ``W1`` (N x E), ``W2`` (E) and ``b1`` (E) are made by linear hypernetworks
    of the state (``W1`` and ``W2`` with one hidden ReLU layer of
    ``hypernet_dim`` units), ``b2`` by a 2-layer network; the absolute values
    make every ``dQ_tot / dq_i >= 0``.

    Parameters
    ----------
    n_agents : int
        N, Q-values mixed.
    state_dim : int
        Length of the global state.
    embed_dim : int
        E, hidden units of the mixer.
    hypernet_dim : int
        Hidden units of the weight hypernetworks.

    Examples
    --------
    >>> mixer = QMixer(n_agents=3, state_dim=4)
    >>> q, s = th.zeros(5, 3), th.randn(5, 4)
    >>> mixer(q, s).shape
    torch.Size([5])
    >>> bool((mixer(q + 1.0, s) >= mixer(q, s)).all())
    True
    """

    def __init__(self, n_agents: int, state_dim: int, embed_dim: int = 32, hypernet_dim: int = 64) -> None:
        super().__init__()
        self.n_agents, self.state_dim, self.embed_dim = int(n_agents), int(state_dim), int(embed_dim)
        self.hyper_w1 = nn.Sequential(
            nn.Linear(state_dim, hypernet_dim), nn.ReLU(), nn.Linear(hypernet_dim, n_agents * embed_dim)
        )
        self.hyper_b1 = nn.Linear(state_dim, embed_dim)
        self.hyper_w2 = nn.Sequential(nn.Linear(state_dim, hypernet_dim), nn.ReLU(), nn.Linear(hypernet_dim, embed_dim))
        self.hyper_b2 = nn.Sequential(nn.Linear(state_dim, embed_dim), nn.ReLU(), nn.Linear(embed_dim, 1))

    def forward(self, agent_qs: th.Tensor, states: th.Tensor) -> th.Tensor:
        """``Q_tot`` (B,) of the drones' chosen Q-values ``agent_qs`` (B, N) in ``states`` (B, S)."""
        batch = agent_qs.shape[0]
        w1 = th.abs(self.hyper_w1(states)).view(batch, self.n_agents, self.embed_dim)
        b1 = self.hyper_b1(states).view(batch, 1, self.embed_dim)
        hidden = F.elu(th.bmm(agent_qs.view(batch, 1, self.n_agents), w1) + b1)
        w2 = th.abs(self.hyper_w2(states)).view(batch, self.embed_dim, 1)
        b2 = self.hyper_b2(states).view(batch, 1, 1)
        return (th.bmm(hidden, w2) + b2).view(batch)


class QMIXPolicy(SwarmDQNPolicy):
    """:class:`~algorithms.policies.SwarmDQNPolicy` plus a :class:`QMixer` and its target copy.

    The optimizer updates the agent network and the mixer together; the
    saved state holds both (and both targets).

    Parameters
    ----------
    observation_space, action_space, lr_schedule, net, precision, net_arch
        As :class:`~algorithms.policies.SwarmDQNPolicy`.
    n_agents, state_dim, mixing_embed_dim, hypernet_dim
        The mixer's (:class:`QMixer`).
    **kwargs
        Passed on (``optimizer_class``, ``optimizer_kwargs``, ...).
    """

    def __init__(
        self,
        observation_space: spaces.Dict,
        action_space: spaces.Discrete,
        lr_schedule: Any,
        *,
        n_agents: int,
        state_dim: int,
        mixing_embed_dim: int = 32,
        hypernet_dim: int = 64,
        **kwargs: Any,
    ) -> None:
        self.n_agents, self.state_dim = int(n_agents), int(state_dim)
        self.mixing_embed_dim, self.hypernet_dim = int(mixing_embed_dim), int(hypernet_dim)
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def make_mixer(self) -> QMixer:
        return QMixer(self.n_agents, self.state_dim, self.mixing_embed_dim, self.hypernet_dim).to(self.device)

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.mixer = self.make_mixer()
        self.mixer_target = self.make_mixer()
        self.mixer_target.load_state_dict(self.mixer.state_dict())
        self.mixer_target.train(False)
        self.optimizer = self.optimizer_class(  # type: ignore[call-arg]
            [*self.q_net.parameters(), *self.mixer.parameters()], lr=lr_schedule(1), **self.optimizer_kwargs
        )

    def set_training_mode(self, mode: bool) -> None:
        super().set_training_mode(mode)
        self.mixer.train(mode)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            n_agents=self.n_agents,
            state_dim=self.state_dim,
            mixing_embed_dim=self.mixing_embed_dim,
            hypernet_dim=self.hypernet_dim,
        )
        return data


class JointReplaySamples(NamedTuple):
    """A batch of B joint transitions of N drones (SB3's ``ReplayBufferSamples``, per swarm).

    Attributes
    ----------
    observations, next_observations : dict of str to Tensor
        ``(B, N, ...)`` in the space's dtype.
    actions : Tensor
        ``(B, N)`` int64.
    rewards : Tensor
        ``(B, N)`` float32, each drone's reward.
    dones : Tensor
        ``(B,)`` float32, 1 where the episode terminated (time limits, with
        ``handle_timeout_termination``, are not terminations).
    states, next_states : Tensor
        ``(B, S)`` float32, the swarm's global state before and after the step.
    """

    observations: TensorDict
    actions: th.Tensor
    rewards: th.Tensor
    dones: th.Tensor
    next_observations: TensorDict
    states: th.Tensor
    next_states: th.Tensor


class JointReplayBuffer(DictReplayBuffer):
    """SB3's ``DictReplayBuffer`` that also keeps each swarm's global state and samples whole swarms.

    The VecEnv's sub-environment ``k = e * N + i`` is drone i of swarm e
    (``surveillance_env.SwarmVecEnv``), and SB3's buffer stores a VecEnv step
    as one row, so the N drones of a swarm step sit side by side. Each row
    also stores, per swarm, ``info["state"]`` and ``info["next_state"]`` of its
    first drone (the VecEnv's ``global_state=True``). :meth:`sample` draws a
    row and a swarm per joint transition (``numpy.random``, as SB3's buffers).

    Parameters
    ----------
    buffer_size, observation_space, action_space, device, n_envs, optimize_memory_usage, handle_timeout_termination
        As SB3's ``DictReplayBuffer``; ``buffer_size`` counts transitions (drones).
    n_drones : int
        N; ``n_envs`` must be a multiple of it.
    state_dim : int
        Length of the global state.
    """

    def __init__(
        self,
        buffer_size: int,
        observation_space: spaces.Dict,
        action_space: spaces.Space,
        device: th.device | str = "auto",
        n_envs: int = 1,
        optimize_memory_usage: bool = False,
        handle_timeout_termination: bool = True,
        *,
        n_drones: int,
        state_dim: int,
    ) -> None:
        if n_envs % n_drones:
            raise ValueError(f"n_envs ({n_envs}) must be a multiple of n_drones ({n_drones})")
        super().__init__(
            buffer_size,
            observation_space,
            action_space,
            device=device,
            n_envs=n_envs,
            optimize_memory_usage=optimize_memory_usage,
            handle_timeout_termination=handle_timeout_termination,
        )
        self.n_drones = int(n_drones)
        self.n_swarms = n_envs // self.n_drones
        self.state_dim = int(state_dim)
        self.states = np.zeros((self.buffer_size, self.n_swarms, self.state_dim), dtype=np.float32)
        self.next_states = np.zeros_like(self.states)

    def add(  # type: ignore[override]
        self,
        obs: dict[str, np.ndarray],
        next_obs: dict[str, np.ndarray],
        action: np.ndarray,
        reward: np.ndarray,
        done: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        for e in range(self.n_swarms):
            info = infos[e * self.n_drones]
            if "state" not in info or "next_state" not in info:
                raise ValueError(
                    "QMIX trains on the swarms' global states, and the env's infos carry none: "
                    "build it with SwarmVecEnv(..., global_state=True)"
                )
            self.states[self.pos, e] = info["state"]
            self.next_states[self.pos, e] = info["next_state"]
        super().add(obs, next_obs, action, reward, done, infos)

    def sample(self, batch_size: int, env: VecNormalize | None = None) -> JointReplaySamples:  # type: ignore[override]
        """``batch_size`` joint transitions (whole swarms), uniformly over the stored ones."""
        upper = self.buffer_size if self.full else self.pos
        rows = np.random.randint(0, upper, size=batch_size)
        swarms = np.random.randint(0, self.n_swarms, size=batch_size)
        cols = swarms[:, None] * self.n_drones + np.arange(self.n_drones)
        r = rows[:, None]
        first = swarms * self.n_drones
        dones = self.dones[rows, first] * (1.0 - self.timeouts[rows, first])
        return JointReplaySamples(
            observations={key: self.to_torch(value[r, cols]) for key, value in self.observations.items()},
            actions=self.to_torch(self.actions[r, cols].reshape(batch_size, self.n_drones)).long(),
            rewards=self.to_torch(self.rewards[r, cols]),
            dones=self.to_torch(dones),
            next_observations={key: self.to_torch(value[r, cols]) for key, value in self.next_observations.items()},
            states=self.to_torch(self.states[rows, swarms]),
            next_states=self.to_torch(self.next_states[rows, swarms]),
        )


class QMIX(MultiAgentDQN):
    """QMIX on a swarm of N drones: a shared per-drone Q-network trained through a monotonic mixer.

    Training (module docstring) minimizes the Huber loss between
    ``Q_tot(s, a)`` and ``r + gamma (1 - done) Q_tot_target(s', a')``, with
    ``r`` the mean of the drones' rewards and ``a'`` every drone's greedy next
    action (Double-Q: chosen by the online agent network, valued by the
    target agent network and the target mixer; ``double_q=False``: the
    target network's max). Acting is :class:`~algorithms.madqn.MultiAgentDQN`'s:
    every drone epsilon-greedy (one coin per drone) or greedy on its own
    Q-values, so validation, export and the rollout adapters treat a QMIX
    model as a DQN.

    Parameters
    ----------
    env : VecEnv
        E swarms x N drones that supply global states (``SwarmVecEnv(...,
        global_state=True)``, or any VecEnv with ``n_drones``, ``state_dim``
        and the ``"state"``/``"next_state"`` infos); ``None`` only while loading.
    config : QMIXConfig, optional
        Hyperparameters (default: the DQN's thesis values and the paper's mixer).
    state_dim : int, optional
        Length of the global state; read from ``env.state_dim`` when left out.
    policy_kwargs : dict, optional
        As :class:`~algorithms.madqn.MultiAgentDQN`; the mixer's sizes come from ``config``.
    replay_buffer_kwargs : dict, optional
        More arguments of :class:`JointReplayBuffer` (e.g. ``handle_timeout_termination``).
    **kwargs
        The keywords of :class:`~algorithms.madqn.MultiAgentDQN` (``net``,
        ``precision``, ``n_drones``, ``seed``, ``device``, ...) and fields of
        :class:`QMIXConfig`.

    Examples
    --------
    >>> from algorithms.testing.envs import TwoStepGameVecEnv
    >>> env = TwoStepGameVecEnv(n_envs=4, seed=0)
    >>> model = QMIX(env, net="compact", total_swarm_steps=400, learning_starts=100, train_every=4,
    ...              target_update_every=48, batch_size=64, buffer_size=2000, seed=0)
    >>> _ = model.learn()
    >>> model.policy.mixer.n_agents, model.replay_buffer.n_swarms
    (2, 4)
    """

    FILE_FORMAT: ClassVar[str] = "algorithms.QMIX"
    FILE_FORMAT_VERSION: ClassVar[int] = 1
    CONFIG_CLASS: ClassVar[type] = QMIXConfig
    policy: QMIXPolicy  # type: ignore[assignment]
    replay_buffer: JointReplayBuffer  # type: ignore[assignment]
    config: QMIXConfig

    def __init__(
        self,
        env: GymEnv | None,
        config: QMIXConfig | None = None,
        *,
        state_dim: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        config = QMIXConfig() if config is None else config
        if not isinstance(config, QMIXConfig):
            raise TypeError(f"QMIX needs a QMIXConfig, got {type(config).__name__}")
        for key in ("n_agents", "state_dim", "mixing_embed_dim", "hypernet_dim"):
            if key in (policy_kwargs or {}):
                raise ValueError(f"set {key} through QMIXConfig or a keyword of QMIX, not policy_kwargs")
        for key in ("n_drones", "state_dim"):
            if key in (replay_buffer_kwargs or {}):
                raise ValueError(f"replay_buffer_kwargs may not set {key}; it comes from the env")
        if env is not None:
            if getattr(env, "global_state", True) is False:
                raise ValueError(
                    "QMIX trains on the swarms' global states: build the env with SwarmVecEnv(..., global_state=True)"
                )
            env_dim = getattr(env, "state_dim", None)
            if env_dim is None:
                raise ValueError("QMIX needs an env with a global state (a state_dim attribute and state infos)")
            if state_dim is not None and int(state_dim) != int(env_dim):
                raise ValueError(f"state_dim={state_dim} but the env's global state has length {env_dim}")
            state_dim = int(env_dim)
        elif state_dim is None:
            raise ValueError("QMIX without an env needs state_dim")
        if isinstance(state_dim, bool) or int(state_dim) != state_dim or state_dim < 1:
            raise ValueError(f"state_dim must be a positive integer, got {state_dim!r}")
        if "replay_buffer_class" in kwargs:
            raise ValueError(
                "QMIX always stores joint transitions (JointReplayBuffer); replay_buffer_class is not a keyword"
            )
        self.state_dim = int(state_dim)
        super().__init__(
            env,
            config,
            policy_kwargs=policy_kwargs,
            replay_buffer_class=JointReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            **kwargs,
        )
        if self.config.batch_size < self.shape.n_drones:
            raise ValueError(
                f"batch_size ({self.config.batch_size} transitions) must hold one joint transition of "
                f"{self.shape.n_drones} drones"
            )

    # --------------------------------------------------------------- building
    def _setup_model(self) -> None:
        cfg = self.config
        self.policy_class = QMIXPolicy
        self.replay_buffer_class = JointReplayBuffer
        self.replay_buffer_kwargs = {
            **(self.replay_buffer_kwargs or {}),
            "n_drones": self.shape.n_drones,
            "state_dim": self.state_dim,
        }
        self.policy_kwargs.update(
            n_agents=self.shape.n_drones,
            state_dim=self.state_dim,
            mixing_embed_dim=cfg.mixing_embed_dim,
            hypernet_dim=cfg.hypernet_dim,
        )
        super()._setup_model()

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``; the new env's global state must have the model's length."""
        if getattr(env, "state_dim", None) != self.state_dim or getattr(env, "global_state", True) is False:
            raise ValueError(
                f"QMIX needs an env with global states of length {self.state_dim} "
                f"(SwarmVecEnv(..., global_state=True)), got state_dim={getattr(env, 'state_dim', None)}"
            )
        super().set_env(env, force_reset=force_reset)

    @classmethod
    def _extra_init_kwargs(cls, header: dict[str, Any]) -> dict[str, Any]:
        return {"state_dim": header.get("state_dim")}

    def _header(self) -> dict[str, Any]:
        return {**super()._header(), "state_dim": self.state_dim}

    # --------------------------------------------------------------- training
    @property
    def joint_batch_size(self) -> int:
        """Joint transitions per gradient step: ``batch_size // N``."""
        return self.config.batch_size // self.shape.n_drones

    def _on_step(self) -> None:
        # The same period as SB3's copy of the agent network (DQN._on_step counts calls the same way).
        if (self._n_calls + 1) % max(self.target_update_interval // self.n_envs, 1) == 0:
            polyak_update(self.policy.mixer.parameters(), self.policy.mixer_target.parameters(), self.tau)
        super()._on_step()

    def _agent_q(self, network: nn.Module, observations: TensorDict) -> th.Tensor:
        """Q-values (B, N, actions) of ``network`` for joint observations (B, N, ...)."""
        batch, n = next(iter(observations.values())).shape[:2]
        flat = {key: value.reshape(batch * n, *value.shape[2:]) for key, value in observations.items()}
        return network(flat).view(batch, n, -1)

    @th.no_grad()
    def joint_targets(self, samples: JointReplaySamples) -> th.Tensor:
        """``r + gamma (1 - done) Q_tot_target(s', greedy a')``, shape (B,) (class docstring)."""
        next_q_target = self._agent_q(self.q_net_target, samples.next_observations)
        if self.double_q:
            next_actions = self._agent_q(self.q_net, samples.next_observations).argmax(dim=2, keepdim=True)
            next_q = next_q_target.gather(2, next_actions).squeeze(2)
        else:
            next_q = next_q_target.max(dim=2).values
        next_q_tot = self.policy.mixer_target(next_q, samples.next_states)
        team_reward = samples.rewards.mean(dim=1)
        return team_reward + (1.0 - samples.dones) * self.gamma * next_q_tot

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """Gradient steps on the mixed Q-value (``batch_size`` transitions: ``batch_size // N`` swarms)."""
        assert self.replay_buffer is not None
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        n_joint = max(batch_size // self.shape.n_drones, 1)
        losses, q_means = [], []
        for _ in range(gradient_steps):
            samples = self.replay_buffer.sample(n_joint, env=self._vec_normalize_env)
            targets = self.joint_targets(samples)
            q = self._agent_q(self.q_net, samples.observations)
            q_taken = q.gather(2, samples.actions.unsqueeze(2)).squeeze(2)
            q_tot = self.policy.mixer(q_taken, samples.states)
            loss = F.smooth_l1_loss(q_tot, targets)

            losses.append(self._gradient_step(loss))
            q_means.append(q_tot.mean().item())

        self._record_updates(gradient_steps, losses, q_means, "train/q_tot_mean")

    def mixed_q(self, observation: dict[str, np.ndarray], actions: np.ndarray, state: np.ndarray) -> np.ndarray:
        """``Q_tot`` of one swarm per row: observations (B, N, ...), actions (B, N), states (B, S) -> (B,)."""
        obs = {key: th.as_tensor(np.asarray(value), device=self.device) for key, value in observation.items()}
        with th.no_grad():
            q = self._agent_q(self.q_net, obs)
            taken = q.gather(2, th.as_tensor(np.asarray(actions), device=self.device).long().unsqueeze(2)).squeeze(2)
            states = th.as_tensor(np.asarray(state, dtype=np.float32), device=self.device)
            return self.policy.mixer(taken, states).cpu().numpy()


__all__ = ["QMIX", "JointReplayBuffer", "JointReplaySamples", "QMIXConfig", "QMIXPolicy", "QMixer"]
