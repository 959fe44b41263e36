"""Deep Recurrent Q-Network for swarms of drones (the thesis's DRQN on SB3).

A drone sees only the ground under it; what it saw a few seconds ago is gone
from its next image. The DRQN (Hausknecht & Stone 2015) gives the shared
Q-network a memory: the last hidden layer of the thesis network becomes an
LSTM, trained on **traces**, short windows of one drone's episode drawn from
an episode replay buffer (:class:`algorithms.buffers.EpisodeReplayBuffer`).

Network (``net=``, see :mod:`algorithms.policies`)

===========  =====================================================================
``thesis``   image CNN + feature MLP (as the DQN), concat (200), FC 200, LSTM(100),
             linear to 2 Q-values
``compact``  the compact branches, concat (128), FC 64, LSTM(64), linear to 2
===========  =====================================================================

Training (one gradient step)

1. Sample ``batch_size // trace_length`` traces of ``trace_length`` (L) steps,
   each inside one drone's episode (so ``batch_size`` counts transitions, as
   for the DQN: 2000 -> 250 traces of 8 or 100 traces of 20).
2. Run the online and the target network over the L + 1 observations of each
   trace (the L steps and the next observation of the last), both from a
   zero LSTM state.
3. Double DQN targets ``r + gamma (1 - done) Q_target(s', argmax_a Q_online(s', a))``
   (plain max with ``double_q=False``); Huber loss averaged over the steps of the
   mask: the first ``burn_in`` steps of every trace (default L // 2, the
   thesis's first half) only warm up the state and are left out, as are padded
   steps past the end of short episodes.
4. Adam step after clipping the gradient norm (10).

Everything else is :class:`algorithms.madqn.MultiAgentDQN`'s: hyperparameters
in swarm steps converted by :mod:`algorithms.units`, the thesis's epsilon
schedule with one coin per drone, target copies, ``save``/``load`` without
unpickling code.

Acting keeps one LSTM state per drone: ``predict(obs, state, episode_start)``
has the signature and return of sb3-contrib's ``RecurrentPPO.predict`` (the state
is a tuple ``(h, c)`` of arrays of shape ``(n_lstm_layers, n_obs, hidden)``);
rows of the state are zeroed where ``episode_start`` is true. As for the DQN
(SB3's convention), ``deterministic=False``, the default, is epsilon-greedy
with the model's ``exploration_rate`` and ``deterministic=True`` is greedy.
During ``learn`` the same happens for every sub-environment; during the random
warm-up (``learning_starts``) the network is not run and the states stay zero.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, PyTorchObs
from torch import nn
from torch.nn import functional as F

from algorithms.buffers import EpisodeReplayBuffer
from algorithms.madqn import MultiAgentDQN, SwarmDQNConfig
from algorithms.policies import SwarmDQNPolicy, autocast, check_net, check_precision, head_sizes, mlp

#: LSTM size per net: the thesis's LSTM(100); the compact net keeps its width.
LSTM_SIZES: dict[str, int] = {"thesis": 100, "compact": 64}

LSTMState = tuple[th.Tensor, th.Tensor]


def _flatten_time(obs: PyTorchObs, observation_space: spaces.Space) -> tuple[PyTorchObs, int, int]:
    """``(B, T, ...)`` observations -> ``(B * T, ...)``, and B, T."""
    items = obs.items() if isinstance(obs, dict) else [("", obs)]
    sub_spaces = observation_space.spaces if isinstance(observation_space, spaces.Dict) else {"": observation_space}
    for key, value in items:
        if value.dim() != 2 + len(sub_spaces[key].shape):
            raise ValueError(
                f"RecurrentQNetwork takes sequences (batch, time, ...): {key or 'observation'} has shape "
                f"{tuple(value.shape)} for a space of shape {sub_spaces[key].shape} (for one step use step(); "
                "to export, use algorithms.export.export_onnx)"
            )
    first = obs[next(iter(obs))] if isinstance(obs, dict) else obs
    batch, steps = first.shape[:2]
    if isinstance(obs, dict):
        return {key: value.reshape(batch * steps, *value.shape[2:]) for key, value in obs.items()}, batch, steps
    return obs.reshape(batch * steps, *obs.shape[2:]), batch, steps


class RecurrentQNetwork(BasePolicy):
    """Q-network with an LSTM before the output layer.

    ``features extractor -> net_arch FCs -> LSTM(lstm_hidden_size) -> linear``.
    Under ``precision="bf16"`` the extractor and FCs run in bfloat16 autocast;
    the LSTM (whose cell state accumulates over time) and the output layer run
    in fp32.

    Parameters
    ----------
    observation_space, action_space, features_extractor, features_dim, activation_fn, normalize_images
        As SB3's ``QNetwork``.
    net_arch : list of int
        Hidden sizes of the fully connected layers before the LSTM.
    lstm_hidden_size, n_lstm_layers : int
        Size and depth of the LSTM.
    precision : {"fp32", "bf16"}
    """

    action_space: spaces.Discrete

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Discrete,
        features_extractor: BaseFeaturesExtractor,
        features_dim: int,
        net_arch: list[int] | None = None,
        activation_fn: type[nn.Module] = nn.ReLU,
        normalize_images: bool = False,
        lstm_hidden_size: int = 100,
        n_lstm_layers: int = 1,
        precision: str = "fp32",
    ) -> None:
        super().__init__(
            observation_space, action_space, features_extractor=features_extractor, normalize_images=normalize_images
        )
        self.net_arch = list(net_arch or [])
        self.activation_fn = activation_fn
        self.features_dim = features_dim
        self.lstm_hidden_size = int(lstm_hidden_size)
        self.n_lstm_layers = int(n_lstm_layers)
        self.precision = check_precision(precision)
        self.pre_lstm = mlp(features_dim, self.net_arch, activation_fn)
        lstm_input = self.net_arch[-1] if self.net_arch else features_dim
        self.lstm = nn.LSTM(lstm_input, self.lstm_hidden_size, num_layers=self.n_lstm_layers, batch_first=True)
        self.q_out = nn.Linear(self.lstm_hidden_size, int(action_space.n))

    @property
    def state_shape(self) -> tuple[int, int]:
        """``(n_lstm_layers, lstm_hidden_size)``: a state is ``(h, c)``, each ``(layers, batch, hidden)``."""
        return self.n_lstm_layers, self.lstm_hidden_size

    def initial_state(self, batch: int) -> LSTMState:
        """The zero state for ``batch`` sequences."""
        zeros = th.zeros((self.n_lstm_layers, batch, self.lstm_hidden_size), device=self.device)
        return zeros, zeros.clone()

    def embed(self, obs: PyTorchObs) -> th.Tensor:
        """LSTM inputs ``(B, T, net_arch[-1])`` of observations ``(B, T, ...)`` (fp32)."""
        flat, batch, steps = _flatten_time(obs, self.observation_space)
        with autocast(self.precision, self.device):
            x = self.pre_lstm(self.extract_features(flat, self.features_extractor))
        return x.float().reshape(batch, steps, -1)

    def forward(
        self,
        obs: PyTorchObs,
        state: LSTMState | None = None,
        episode_starts: th.Tensor | None = None,
    ) -> tuple[th.Tensor, LSTMState]:
        """Q-values ``(B, T, actions)`` of sequences ``(B, T, ...)``, and the state after them.

        Parameters
        ----------
        obs : Tensor or dict of Tensor
            ``(B, T, ...)``.
        state : (h, c), optional
            Before the first step; default zero.
        episode_starts : Tensor, optional
            ``(B, T)``, 1 where a new episode starts: the state is zeroed before
            that step.
        """
        x = self.embed(obs)
        batch, steps = x.shape[:2]
        if state is None:
            state = self.initial_state(batch)
        if episode_starts is None or not bool(episode_starts[:, 1:].any()):
            if episode_starts is not None:
                state = _reset(state, episode_starts[:, 0])
            out, state = self.lstm(x, state)
        else:
            outputs = []
            for t in range(steps):
                out_t, state = self.lstm(x[:, t : t + 1], _reset(state, episode_starts[:, t]))
                outputs.append(out_t)
            out = th.cat(outputs, dim=1)
        return self.q_out(out), state

    def step(self, obs: PyTorchObs, state: LSTMState, episode_starts: th.Tensor) -> tuple[th.Tensor, LSTMState]:
        """One step: Q-values ``(B, actions)`` of observations ``(B, ...)``, and the new state."""
        seq = {key: value.unsqueeze(1) for key, value in obs.items()} if isinstance(obs, dict) else obs.unsqueeze(1)
        q, state = self(seq, state, episode_starts.reshape(-1, 1))
        return q[:, 0], state

    def _predict(self, observation: PyTorchObs, deterministic: bool = True) -> th.Tensor:
        # Stateless (zero state, as at an episode's first step); DRQNPolicy.predict carries the state.
        batch = (observation[next(iter(observation))] if isinstance(observation, dict) else observation).shape[0]
        q, _ = self.step(observation, self.initial_state(batch), th.ones(batch, device=self.device))
        return q.argmax(dim=1).reshape(-1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            net_arch=self.net_arch,
            features_dim=self.features_dim,
            activation_fn=self.activation_fn,
            features_extractor=self.features_extractor,
            lstm_hidden_size=self.lstm_hidden_size,
            n_lstm_layers=self.n_lstm_layers,
            precision=self.precision,
        )
        return data


def _reset(state: LSTMState, starts: th.Tensor) -> LSTMState:
    keep = (1.0 - starts.float()).reshape(1, -1, 1)
    return state[0] * keep, state[1] * keep


class DRQNPolicy(SwarmDQNPolicy):
    """Online and target :class:`RecurrentQNetwork` with an Adam optimizer.

    :class:`~algorithms.policies.SwarmDQNPolicy` (same extractor, no image
    rescaling) whose head keeps all hidden layers of ``HEAD_SIZES[net]`` but
    the last, which becomes an LSTM.

    Parameters
    ----------
    observation_space, action_space, lr_schedule, net, precision, **kwargs
        As :class:`~algorithms.policies.SwarmDQNPolicy`.
    net_arch : list of int, optional
        FC sizes before the LSTM; default ``HEAD_SIZES[net][:-1]``.
    lstm_hidden_size : int, optional
        Default :data:`LSTM_SIZES` ``[net]``.
    n_lstm_layers : int
    """

    q_net: RecurrentQNetwork  # type: ignore[assignment]
    q_net_target: RecurrentQNetwork  # type: ignore[assignment]

    def __init__(
        self,
        *args: Any,
        lstm_hidden_size: int | None = None,
        n_lstm_layers: int = 1,
        **kwargs: Any,
    ) -> None:
        net = check_net(kwargs.setdefault("net", "thesis"))
        self.lstm_hidden_size = LSTM_SIZES[net] if lstm_hidden_size is None else int(lstm_hidden_size)
        self.n_lstm_layers = int(n_lstm_layers)
        if self.lstm_hidden_size < 1 or self.n_lstm_layers < 1:
            raise ValueError(
                f"lstm_hidden_size and n_lstm_layers must be >= 1, got {lstm_hidden_size}, {n_lstm_layers}"
            )
        if kwargs.get("net_arch") is None:
            kwargs["net_arch"] = list(head_sizes(net)[:-1])
        super().__init__(*args, **kwargs)

    def make_q_net(self) -> RecurrentQNetwork:  # type: ignore[override]
        net_args = self._update_features_extractor(self.net_args, features_extractor=None)
        return RecurrentQNetwork(
            **net_args,
            lstm_hidden_size=self.lstm_hidden_size,
            n_lstm_layers=self.n_lstm_layers,
            precision=self.precision,
        ).to(self.device)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Greedy actions and the next LSTM state (sb3-contrib's recurrent ``predict``).

        Parameters
        ----------
        observation : dict of ndarray
            A batch ``(n, ...)`` (one row per drone) or a single observation.
        state : (h, c), optional
            Arrays ``(n_lstm_layers, n, hidden)`` returned by the previous call;
            ``None`` is the zero state.
        episode_start : ndarray of bool, optional
            ``(n,)``: rows whose episode starts with this observation (their
            state is zeroed first).
        deterministic : bool
            Ignored: the policy is greedy (exploration is the algorithm's).

        Returns
        -------
        actions : ndarray
            ``(n,)``, or a scalar array for a single observation.
        state : (h, c)
        """
        self.set_training_mode(False)
        obs_tensor, vectorized = self.obs_to_tensor(observation)
        first = obs_tensor[next(iter(obs_tensor))] if isinstance(obs_tensor, dict) else obs_tensor
        n_obs = first.shape[0]
        layers, hidden = self.q_net.state_shape
        if state is None:
            state_t = self.q_net.initial_state(n_obs)
        else:
            if len(state) != 2 or any(np.shape(s) != (layers, n_obs, hidden) for s in state):
                raise ValueError(
                    f"state must be (h, c) with arrays of shape {(layers, n_obs, hidden)}, got "
                    f"{[np.shape(s) for s in state] if isinstance(state, (tuple, list)) else type(state).__name__}"
                )
            state_t = tuple(th.as_tensor(np.asarray(s), dtype=th.float32, device=self.device) for s in state)  # type: ignore[assignment]
        if episode_start is None:
            starts = th.zeros(n_obs, device=self.device)
        else:
            starts = th.as_tensor(np.asarray(episode_start, dtype=np.float32).reshape(n_obs), device=self.device)
        with th.no_grad():
            q, new_state = self.q_net.step(obs_tensor, state_t, starts)
        actions = q.argmax(dim=1).cpu().numpy()
        if not vectorized:
            actions = actions.squeeze(axis=0)
        return actions, (new_state[0].cpu().numpy(), new_state[1].cpu().numpy())

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(lstm_hidden_size=self.lstm_hidden_size, n_lstm_layers=self.n_lstm_layers)
        return data


@dataclass(frozen=True)
class DRQNConfig(SwarmDQNConfig):
    """Hyperparameters of :class:`DRQN`: those of the DQN plus the recurrent ones.

    Every field of :class:`~algorithms.madqn.SwarmDQNConfig` keeps its meaning
    and thesis default (``batch_size`` counts transitions: 2000 ->
    ``2000 // trace_length`` traces).

    Attributes
    ----------
    trace_length : int
        L, steps per trace (thesis: 8 and 20; default 8).
    burn_in : int, optional
        Leading steps of each trace left out of the loss; default ``L // 2``
        (thesis: the first half).
    lstm_hidden_size : int, optional
        Default :data:`LSTM_SIZES` ``[net]`` (thesis: 100).
    n_lstm_layers : int
        Stacked LSTM layers (thesis: 1).
    pad_short_episodes : bool
        Sample episodes shorter than a trace, padded (the wildfire and flood
        episodes, 5000 and 10000 steps, are never that short).
    """

    trace_length: int = 8
    burn_in: int | None = None
    lstm_hidden_size: int | None = None
    n_lstm_layers: int = 1
    pad_short_episodes: bool = True

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("trace_length", "n_lstm_layers"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if self.burn_in is not None and (
            isinstance(self.burn_in, bool)
            or not isinstance(self.burn_in, int)
            or not 0 <= self.burn_in < self.trace_length
        ):
            raise ValueError(
                f"burn_in must be an integer in [0, trace_length={self.trace_length}), got {self.burn_in!r}"
            )
        if self.lstm_hidden_size is not None and (
            isinstance(self.lstm_hidden_size, bool)
            or not isinstance(self.lstm_hidden_size, int)
            or self.lstm_hidden_size < 1
        ):
            raise ValueError(f"lstm_hidden_size must be a positive integer or None, got {self.lstm_hidden_size!r}")
        if self.batch_size < self.trace_length:
            raise ValueError(
                f"batch_size ({self.batch_size} transitions) must hold at least one trace of {self.trace_length}"
            )

    @property
    def n_traces(self) -> int:
        """Traces per gradient step: ``batch_size // trace_length``."""
        return self.batch_size // self.trace_length

    @property
    def effective_burn_in(self) -> int:
        """``burn_in``, or ``trace_length // 2`` when it is None."""
        return self.trace_length // 2 if self.burn_in is None else self.burn_in


class DRQN(MultiAgentDQN):
    """Parameter-shared Deep Recurrent Q-Network for a swarm of N drones.

    See the module docstring for the network and the update. The interface
    is :class:`~algorithms.madqn.MultiAgentDQN`'s, with recurrent ``predict``:
    ``predict(obs, state, episode_start)`` explores with ``exploration_rate``
    (epsilon-greedy, one coin per drone) unless ``deterministic=True``, which is
    greedy; a model loaded after training explores with the schedule's final
    value (``exploration_final_eps``), as the DQN does.

    Parameters
    ----------
    env : VecEnv or gymnasium.Env
        E environments x N drones (``surveillance_env.SwarmVecEnv``); ``None``
        only while loading.
    config : DRQNConfig, optional
        Hyperparameters (default: the thesis's, traces of 8).
    policy_kwargs : dict, optional
        As :class:`~algorithms.madqn.MultiAgentDQN`; the LSTM's sizes come from ``config``.
    replay_buffer_kwargs : dict, optional
        More arguments of :class:`~algorithms.buffers.EpisodeReplayBuffer`
        (e.g. ``handle_timeout_termination``); trace settings come from ``config``.
    **kwargs
        The keywords of :class:`~algorithms.madqn.MultiAgentDQN` (``net``,
        ``precision``, ``n_drones``, ``seed``, ``device``, ...; with
        ``precision="bf16"`` autocast covers the CNN and FC layers, the LSTM and
        output stay fp32), and fields of :class:`DRQNConfig`.

    Examples
    --------
    >>> from algorithms.testing.envs import CueMemorySwarmVecEnv
    >>> env = CueMemorySwarmVecEnv(n_envs=2, n_drones=2, episode_length=8, seed=0)
    >>> model = DRQN(env, net="compact", total_swarm_steps=200, learning_starts=100, train_every=20,
    ...              target_update_every=100, batch_size=64, buffer_size=2000, trace_length=8, seed=0)
    >>> model.config.n_traces
    8
    >>> _ = model.learn()
    >>> obs = env.reset()
    >>> actions, state = model.predict(obs, episode_start=np.ones(env.num_envs, dtype=bool), deterministic=True)
    >>> actions.shape, state[0].shape
    ((4,), (1, 4, 64))
    """

    FILE_FORMAT: ClassVar[str] = "algorithms.DRQN"
    FILE_FORMAT_VERSION: ClassVar[int] = 1
    CONFIG_CLASS: ClassVar[type] = DRQNConfig
    policy: DRQNPolicy  # type: ignore[assignment]
    replay_buffer: EpisodeReplayBuffer  # type: ignore[assignment]
    config: DRQNConfig

    def __init__(
        self,
        env: GymEnv | None,
        config: DRQNConfig | None = None,
        *,
        policy_kwargs: dict[str, Any] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        config = DRQNConfig() if config is None else config
        if not isinstance(config, DRQNConfig):
            raise TypeError(f"DRQN needs a DRQNConfig, got {type(config).__name__}")
        for key in ("lstm_hidden_size", "n_lstm_layers", "net_arch"):
            if key in (policy_kwargs or {}):
                raise ValueError(f"set {key} through DRQNConfig (or a keyword of DRQN), not policy_kwargs")
        for key in ("trace_length", "burn_in", "pad_short_episodes", "seed"):
            if key in (replay_buffer_kwargs or {}):
                raise ValueError(f"replay_buffer_kwargs may not set {key}; it comes from the config (or seed=)")
        if "replay_buffer_class" in kwargs:
            raise ValueError(
                "DRQN always stores whole episodes (EpisodeReplayBuffer); replay_buffer_class is not a keyword"
            )
        self._rollout_state: tuple[np.ndarray, ...] | None = None
        super().__init__(
            env,
            config,
            policy_kwargs=policy_kwargs,
            replay_buffer_class=EpisodeReplayBuffer,
            replay_buffer_kwargs=replay_buffer_kwargs,
            **kwargs,
        )

    # --------------------------------------------------------------- building
    def _setup_model(self) -> None:
        cfg = self.config
        self.policy_class = DRQNPolicy
        self.replay_buffer_class = EpisodeReplayBuffer
        self.replay_buffer_kwargs = {
            **(self.replay_buffer_kwargs or {}),
            "trace_length": cfg.trace_length,
            "burn_in": cfg.effective_burn_in,
            "pad_short_episodes": cfg.pad_short_episodes,
            "seed": self.seed,
        }
        self.policy_kwargs.update(lstm_hidden_size=cfg.lstm_hidden_size, n_lstm_layers=cfg.n_lstm_layers)
        super()._setup_model()
        self._rollout_state = None

    # --------------------------------------------------------------- training
    def _setup_learn(
        self,
        total_timesteps: int,
        callback: MaybeCallback = None,
        reset_num_timesteps: bool = True,
        tb_log_name: str = "run",
        progress_bar: bool = False,
    ) -> Any:
        env_reset = reset_num_timesteps or self._last_obs is None
        result = super()._setup_learn(total_timesteps, callback, reset_num_timesteps, tb_log_name, progress_bar)
        if env_reset:
            # The env restarted every drone's episode; the buffer must not join old and new steps.
            self._rollout_state = None
            if self.replay_buffer is not None:
                self.replay_buffer.end_episodes()
        return result

    def _behaviour_action(self) -> np.ndarray:
        # The LSTM state advances with every rollout step, explored or not.
        action, self._rollout_state = self.predict(
            self._last_obs,  # type: ignore[arg-type]
            self._rollout_state,
            self._last_episode_starts,
            deterministic=False,
        )
        return action

    def _store_transition(
        self,
        replay_buffer: Any,
        buffer_action: np.ndarray,
        new_obs: np.ndarray | dict[str, np.ndarray],
        reward: np.ndarray,
        dones: np.ndarray,
        infos: list[dict[str, Any]],
    ) -> None:
        super()._store_transition(replay_buffer, buffer_action, new_obs, reward, dones, infos)
        # Next action's LSTM state starts from zero for drones whose episode just restarted.
        self._last_episode_starts = np.asarray(dones, dtype=bool).copy()

    def td_loss(self, batch: Any) -> tuple[th.Tensor, th.Tensor]:
        """Masked Huber loss of a :class:`~algorithms.buffers.TraceReplaySamples` batch, and Q of the taken actions.

        Both networks start every trace from the zero state.
        """
        q_all, _ = self.q_net(batch.observations)  # (B, L + 1, actions)
        with th.no_grad():
            q_target_all, _ = self.q_net_target(batch.observations)
            if self.double_q:
                next_actions = q_all[:, 1:].detach().argmax(dim=2, keepdim=True)
                next_q = q_target_all[:, 1:].gather(2, next_actions).squeeze(2)
            else:
                next_q = q_target_all[:, 1:].max(dim=2).values
            targets = batch.rewards + (1.0 - batch.dones) * self.gamma * next_q
        q_taken = q_all[:, :-1].gather(2, batch.actions.long().unsqueeze(2)).squeeze(2)
        errors = F.smooth_l1_loss(q_taken, targets, reduction="none")
        loss = (errors * batch.mask).sum() / batch.mask.sum().clamp(min=1.0)
        return loss, q_taken

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """Gradient steps on masked Double DQN targets over traces.

        ``batch_size`` counts transitions: each step samples ``batch_size // trace_length`` traces.
        """
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        n_traces = max(1, batch_size // self.config.trace_length)
        losses, q_means = [], []
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(n_traces)
            loss, q_taken = self.td_loss(batch)
            losses.append(self._gradient_step(loss))
            q_means.append(float((q_taken.detach() * batch.mask).sum() / batch.mask.sum().clamp(min=1.0)))
        self._record_updates(gradient_steps, losses, q_means)

    def predict(  # type: ignore[override]
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        """Actions and the next LSTM state, one row per drone (sb3-contrib ``RecurrentPPO.predict``).

        Parameters
        ----------
        observation : dict of ndarray
            ``(n, ...)``, e.g. the E * N rows of ``SwarmVecEnv``, or one observation.
        state : (h, c), optional
            As returned by the previous call (arrays ``(n_lstm_layers, n, hidden)``);
            ``None``: zero.
        episode_start : ndarray of bool, optional
            ``(n,)``, true where this observation starts an episode (SB3's
            ``evaluate_policy`` passes it): those rows' state is zeroed.
        deterministic : bool
            False (the default, SB3's convention): epsilon-greedy with
            ``exploration_rate``, one coin per row. True: greedy. The state
            advances the same way either way.

        Raises
        ------
        ValueError
            If the observation does not fit the network, e.g. it comes from
            another swarm size (:meth:`~algorithms.madqn.MultiAgentDQN.check_observation`),
            or ``state`` does not fit it.
        """
        self.check_observation(observation)
        actions, new_state = self.policy.predict(observation, state, episode_start)
        if not deterministic and self.exploration_rate > 0.0:
            explore, random_actions = self._explore(actions.shape)
            actions = np.where(explore, random_actions, actions)
        return actions, new_state

    def q_values(  # type: ignore[override]
        self,
        observation: dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
    ) -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray]]:
        """Q-values ``(n, actions)`` of the online network for one step of n drones, and the next state."""
        self.check_observation(observation)
        obs_tensor, _ = self.policy.obs_to_tensor(observation)
        first = obs_tensor[next(iter(obs_tensor))] if isinstance(obs_tensor, dict) else obs_tensor
        n_obs = first.shape[0]
        if state is None:
            state_t = self.q_net.initial_state(n_obs)
        else:
            state_t = tuple(th.as_tensor(np.asarray(s), dtype=th.float32, device=self.device) for s in state)  # type: ignore[assignment]
        starts = th.zeros(n_obs) if episode_start is None else th.as_tensor(np.asarray(episode_start, dtype=np.float32))
        with th.no_grad():
            q, (h, c) = self.q_net.step(obs_tensor, state_t, starts.to(self.device))
        return q.cpu().numpy(), (h.cpu().numpy(), c.cpu().numpy())


__all__ = ["DRQN", "DRQNConfig", "DRQNPolicy", "LSTM_SIZES", "RecurrentQNetwork"]
