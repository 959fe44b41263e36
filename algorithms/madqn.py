"""Parameter-shared Double DQN for swarms of drones (SB3's ``DQN`` extended).

:class:`MultiAgentDQN` trains one Q-network that every drone of the swarm
uses: each swarm step stores N transitions (one per drone) in one replay
buffer, and each update samples transitions of any drone. The hyperparameters
are those of the thesis and are given in **swarm steps**
(:class:`SwarmDQNConfig`); :mod:`algorithms.units` converts them to SB3's
counters.
"""

from __future__ import annotations

import dataclasses
import pathlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple, TypeVar

import numpy as np
import stable_baselines3
import torch as th
from gymnasium import spaces
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.callbacks import BaseCallback, CallbackList, ConvertCallback
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import LinearSchedule, check_for_correct_spaces
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from algorithms.callbacks import SwarmProgressBarCallback
from algorithms.policies import FEATURES_KEY, IMAGE_KEY, SwarmDQNPolicy, check_net, check_precision
from algorithms.serialization import (
    ModelFileError,
    json_field,
    read_model_file,
    space_from_json,
    space_to_json,
    write_model_file,
)
from algorithms.units import SB3Counters, SwarmShape, timesteps_to_swarm_steps, to_sb3_counters

SelfMultiAgentDQN = TypeVar("SelfMultiAgentDQN", bound="MultiAgentDQN")
SelfConfig = TypeVar("SelfConfig", bound="SwarmDQNConfig")

# JSON types a saved config field may hold, by the field's annotation.
_CONFIG_FIELD_KINDS: dict[str, tuple[type, ...]] = {
    "int": (int,),
    "float": (float,),
    "bool": (bool,),
    "int | None": (int, type(None)),
    "float | None": (float, type(None)),
}

#: Config fields that model files written before them lack (their defaults keep the old behaviour).
ADDED_FIELDS = frozenset({"final_learning_rate"})


@dataclass(frozen=True)
class SwarmDQNConfig:
    """Hyperparameters of :class:`MultiAgentDQN`; defaults are the thesis's.

    Periods are in swarm steps (one decision of the whole swarm); sizes are in
    transitions (one drone's step).

    Attributes
    ----------
    total_swarm_steps : int
        Training length used by ``learn()`` without ``total_timesteps``
        (thesis: 3e6).
    batch_size : int
        Transitions per gradient step (thesis: 2000).
    train_every : int
        Swarm steps between updates (thesis: 100).
    gradient_steps : int
        Gradient steps per update (thesis: 1, so 30k updates in a run).
    target_update_every : int
        Swarm steps between copies of the online into the target network
        (thesis: 1000).
    learning_starts : int
        Swarm steps of random actions before the first update (thesis: 10000).
    buffer_size : int
        Replay buffer capacity in transitions (thesis: 100000).
    exploration_fraction : float
        Fraction of training over which epsilon decays linearly (thesis: 0.7).
    exploration_initial_eps, exploration_final_eps : float
        Epsilon at the start and after the decay (thesis: 1.0, 0.1).
    learning_rate : float
        Adam step size (thesis: 5e-4), at the start of training.
    final_learning_rate : float or None
        If set, the step size falls linearly from ``learning_rate`` to this
        value over the whole run (SB3's progress); None keeps it constant
        (thesis).
    gamma : float
        Discount (thesis: 0.99).
    max_grad_norm : float
        Gradient-norm clip (thesis: 10, Stable Baselines' default).
    tau : float
        Target update coefficient; 1 = hard copy (thesis).
    double_q : bool
        Double DQN targets: the online net picks the next action, the target
        net values it (van Hasselt et al. 2016). False gives DQN's max.
    """

    total_swarm_steps: int = 3_000_000
    batch_size: int = 2000
    train_every: int = 100
    gradient_steps: int = 1
    target_update_every: int = 1000
    learning_starts: int = 10_000
    buffer_size: int = 100_000
    exploration_fraction: float = 0.7
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.1
    learning_rate: float = 5e-4
    final_learning_rate: float | None = None
    gamma: float = 0.99
    max_grad_norm: float = 10.0
    tau: float = 1.0
    double_q: bool = True

    def __post_init__(self) -> None:
        for name in (
            "total_swarm_steps",
            "batch_size",
            "train_every",
            "gradient_steps",
            "target_update_every",
            "buffer_size",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        if (
            isinstance(self.learning_starts, bool)
            or not isinstance(self.learning_starts, int)
            or self.learning_starts < 0
        ):
            raise ValueError(f"learning_starts must be an integer >= 0, got {self.learning_starts!r}")
        for name in ("exploration_fraction", "exploration_initial_eps", "exploration_final_eps", "gamma", "tau"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ValueError(f"{name} must be in [0, 1], got {value!r}")
        for name in ("learning_rate", "max_grad_norm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.final_learning_rate is not None and not self.final_learning_rate > 0:
            raise ValueError(f"final_learning_rate must be > 0 or None, got {self.final_learning_rate!r}")

    def learning_rate_schedule(self) -> float | Callable[[float], float]:
        """SB3's ``learning_rate``: the constant, or a function of the progress remaining (1 -> 0)."""
        if self.final_learning_rate is None:
            return self.learning_rate
        return LinearSchedule(self.learning_rate, self.final_learning_rate, 1.0)

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

    @classmethod
    def from_json(cls: type[SelfConfig], data: Any, where: str = "config") -> SelfConfig:
        """Rebuild a config from the ``dataclasses.asdict`` data of a model file.

        Every field must be there, with its JSON type (an integer for an
        ``int`` field, ...); a ``ValueError`` names the first that is not.
        Fields added after a file was written (:data:`ADDED_FIELDS`) may be
        absent and keep their defaults, which reproduce the earlier behaviour.
        """
        if not isinstance(data, dict):
            raise ValueError(f"{where} should be a JSON object, got {type(data).__name__}")
        unknown = sorted(set(data) - set(cls.field_names()))
        if unknown:
            raise ValueError(f"{where} has unknown field(s) {unknown}")
        values = {
            f.name: json_field(data, f.name, _CONFIG_FIELD_KINDS.get(str(f.type), (object,)), where)
            for f in dataclasses.fields(cls)
            if f.name in data or f.name not in ADDED_FIELDS
        }
        return cls(**values)

    def replace(self, **changes: Any) -> SwarmDQNConfig:
        """A copy with ``changes``; unknown names raise a ``TypeError`` listing the valid ones."""
        unknown = sorted(set(changes) - set(self.field_names()))
        if unknown:
            raise TypeError(f"unknown SwarmDQNConfig field(s) {unknown}; valid fields: {', '.join(self.field_names())}")
        return dataclasses.replace(self, **changes)

    def counters(self, shape: SwarmShape) -> SB3Counters:
        """This schedule in SB3's units for ``shape`` (see :func:`algorithms.units.to_sb3_counters`)."""
        return to_sb3_counters(
            shape,
            total_swarm_steps=self.total_swarm_steps,
            learning_starts=self.learning_starts,
            train_every=self.train_every,
            target_update_every=self.target_update_every,
            gradient_steps=self.gradient_steps,
        )


class MultiAgentDQN(DQN):
    """Parameter-shared Double DQN for a swarm of N identical drones.

    The environment is an SB3 ``VecEnv`` of E environments x N drones
    (``surveillance_env.SwarmVecEnv``, sub-environment ``e * N + i`` is drone
    ``i`` of environment ``e``); every drone acts with the same network and
    every swarm step adds N transitions to one replay buffer.

    Differences from SB3's ``DQN``:

    - Double DQN targets (``config.double_q``), Huber loss, gradient-norm
      clipping, Adam (the last three as in SB3).
    - Hyperparameters in swarm steps (:class:`SwarmDQNConfig`), converted once
      by :func:`algorithms.units.to_sb3_counters`; ``self.counters`` holds the
      SB3 values actually used.
    - Epsilon-greedy exploration draws a coin per drone (SB3 draws one for the
      whole batch, which would make all drones explore at the same steps), from
      a ``numpy.random.Generator`` seeded by ``seed``.
    - The network is :class:`~algorithms.policies.SwarmDQNPolicy` (``net=``,
      ``precision=``); images are not rescaled.
    - ``save``/``load`` write and read a zip of JSON + tensors that loads
      without unpickling code (:mod:`algorithms.serialization`).
    - ``learn(progress_bar=True)`` counts swarm steps
      (:class:`~algorithms.callbacks.SwarmProgressBarCallback`), not transitions.

    Acting follows SB3's convention: ``predict(obs)`` (``deterministic=False``,
    the default) is epsilon-greedy with the model's current
    ``exploration_rate``, one coin per drone; ``predict(obs,
    deterministic=True)`` is greedy, which is what evaluation wants. The rate
    follows the schedule during ``learn`` and is saved with the model, so a
    model loaded after training explores with the schedule's final value
    (``exploration_final_eps``, 0.1 in the thesis). Observations of another
    swarm size than the model was trained for raise a ``ValueError``.

    Parameters
    ----------
    env : VecEnv or gymnasium.Env
        The swarm's environment; ``None`` only while loading.
    config : SwarmDQNConfig, optional
        Hyperparameters (default: the thesis's).
    net : {"thesis", "compact"}
        Q-network (:mod:`algorithms.policies`).
    precision : {"fp32", "bf16"}
        Forward-pass precision; ``"bf16"`` uses autocast + channels-last.
    n_drones : int, optional
        N, if ``env`` has no ``n_drones`` attribute (default there: 1).
    policy_kwargs : dict, optional
        More arguments of the policy (e.g. ``optimizer_kwargs``); must be
        plain JSON values for ``save``.
    replay_buffer_class, replay_buffer_kwargs, stats_window_size, tensorboard_log, verbose, seed, device
        As in SB3's ``DQN``.
    **overrides
        Fields of :class:`SwarmDQNConfig`, replacing those of ``config``.

    Examples
    --------
    >>> from algorithms.testing.envs import CorridorSwarmVecEnv
    >>> env = CorridorSwarmVecEnv(n_envs=1, n_drones=2)
    >>> model = MultiAgentDQN(env, net="compact", total_swarm_steps=200, learning_starts=50,
    ...                       train_every=10, target_update_every=50, batch_size=32, buffer_size=1000, seed=0)
    >>> model.counters.total_timesteps, model.counters.train_freq
    (400, 10)
    >>> _ = model.learn()
    >>> model.swarm_steps
    200
    """

    FILE_FORMAT: ClassVar[str] = "algorithms.MultiAgentDQN"
    FILE_FORMAT_VERSION: ClassVar[int] = 1
    CONFIG_CLASS: ClassVar[type] = SwarmDQNConfig  # what load() rebuilds the saved config as
    policy: SwarmDQNPolicy

    def __init__(
        self,
        env: GymEnv | None,
        config: SwarmDQNConfig | None = None,
        *,
        net: str = "thesis",
        precision: str = "fp32",
        n_drones: int | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        replay_buffer_class: type[ReplayBuffer] | None = None,
        replay_buffer_kwargs: dict[str, Any] | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
        **overrides: Any,
    ) -> None:
        self.config = (config or SwarmDQNConfig()).replace(**overrides)
        self.net = check_net(net)
        self.precision = check_precision(precision)
        policy_kwargs = dict(policy_kwargs or {})
        for key in ("net", "precision"):
            if key in policy_kwargs:
                raise ValueError(f"pass {key}= to MultiAgentDQN, not in policy_kwargs")
        self._extra_policy_kwargs = policy_kwargs
        if env is None:
            if _init_setup_model:
                raise ValueError("MultiAgentDQN needs an env (env=None is only for loading)")
            # Placeholder until load() knows the shape.
            self.shape = SwarmShape(n_swarms=1, n_drones=n_drones or 1)
        else:
            self.shape = SwarmShape.from_env(env, n_drones=n_drones)
        self.counters = self.config.counters(self.shape)
        cfg = self.config
        super().__init__(
            SwarmDQNPolicy,
            env,  # type: ignore[arg-type]
            learning_rate=cfg.learning_rate_schedule(),
            buffer_size=cfg.buffer_size,
            batch_size=cfg.batch_size,
            tau=cfg.tau,
            gamma=cfg.gamma,
            replay_buffer_class=replay_buffer_class,
            replay_buffer_kwargs=replay_buffer_kwargs,
            exploration_fraction=cfg.exploration_fraction,
            exploration_initial_eps=cfg.exploration_initial_eps,
            exploration_final_eps=cfg.exploration_final_eps,
            max_grad_norm=cfg.max_grad_norm,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs={"net": self.net, "precision": self.precision, **policy_kwargs},
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
            **self.counters.dqn_kwargs(),
        )
        self.double_q = cfg.double_q
        self._explore_rng = np.random.default_rng(seed)
        #: What the model is, for the people and programs that load it (task, experiment,
        #: training seed, environment parameters ...): plain JSON values, saved with the model.
        self.metadata: dict[str, Any] = {}
        #: Functions ``hook(model)`` called at every rollout boundary (see :meth:`collect_rollouts`).
        self.boundary_hooks: list[Callable[[Any], None]] = []
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ shape
    def _set_shape(self, shape: SwarmShape) -> None:
        """Recompute SB3's counters for a new E x N grouping."""
        self.shape = shape
        self.counters = self.config.counters(shape)
        for key, value in self.counters.dqn_kwargs().items():
            setattr(self, key, value)
        self._convert_train_freq()  # the (n, "step") tuple -> SB3's TrainFreq

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        """SB3's ``set_env``; also regroups the counters for the new env's E x N."""
        shape = SwarmShape.from_env(env, n_drones=self.shape.n_drones)
        if self.replay_buffer is not None and self.replay_buffer.n_envs != shape.num_envs:
            raise ValueError(
                f"the replay buffer has {self.replay_buffer.n_envs} columns and the new env "
                f"{shape.num_envs} sub-environments; build a new model (or load one) for this env"
            )
        super().set_env(env, force_reset=force_reset)
        self._set_shape(shape)

    @property
    def swarm_steps(self) -> int:
        """Swarm steps taken so far (``num_timesteps // N``)."""
        return timesteps_to_swarm_steps(self.num_timesteps, self.shape)

    # --------------------------------------------------------------- training
    def _setup_model(self) -> None:
        super()._setup_model()
        self._explore_rng = np.random.default_rng(self.seed)

    def set_random_seed(self, seed: int | None = None) -> None:
        super().set_random_seed(seed)
        if seed is not None:
            self._explore_rng = np.random.default_rng(seed)

    def _on_step(self) -> None:
        super()._on_step()
        self.logger.record("rollout/swarm_steps", self.swarm_steps)

    @th.no_grad()
    def td_targets(
        self,
        rewards: th.Tensor,
        dones: th.Tensor,
        next_observations: dict[str, th.Tensor],
        discounts: th.Tensor | float,
    ) -> th.Tensor:
        """One-step targets ``r + discount * (1 - done) * Q_target(s', a')``, shape (batch, 1).

        With ``double_q`` the next action ``a'`` is the online network's
        argmax, valued by the target network; otherwise ``a'`` maximizes the
        target network. ``dones`` from SB3's buffer are already 0 for time-limit
        truncations, which are bootstrapped.
        """
        next_q_target = self.q_net_target(next_observations)
        if self.double_q:
            next_actions = self.q_net(next_observations).argmax(dim=1, keepdim=True)
            next_q = next_q_target.gather(1, next_actions)
        else:
            next_q = next_q_target.max(dim=1, keepdim=True).values
        return rewards + (1.0 - dones) * discounts * next_q

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        """Gradient steps on Double DQN targets with the Huber loss."""
        assert self.replay_buffer is not None
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)

        losses, q_means = [], []
        for _ in range(gradient_steps):
            batch = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
            discounts = batch.discounts if batch.discounts is not None else self.gamma
            targets = self.td_targets(batch.rewards, batch.dones, batch.next_observations, discounts)
            q_taken = self.q_net(batch.observations).gather(1, batch.actions.long())
            loss = F.smooth_l1_loss(q_taken, targets)

            losses.append(self._gradient_step(loss))
            q_means.append(q_taken.mean().item())

        self._record_updates(gradient_steps, losses, q_means)

    def _gradient_step(self, loss: th.Tensor) -> float:
        """One optimizer step on ``loss``, its gradient norm clipped to ``max_grad_norm``; returns the loss."""
        self.policy.optimizer.zero_grad()
        loss.backward()
        th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
        self.policy.optimizer.step()
        return loss.item()

    def _record_updates(
        self, gradient_steps: int, losses: list[float], q_means: list[float], q_key: str = "train/q_mean"
    ) -> None:
        """Count ``gradient_steps`` updates and log their mean loss and mean Q-value (under ``q_key``)."""
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))
        self.logger.record(q_key, float(np.mean(q_means)))

    def collect_rollouts(self, *args: Any, **kwargs: Any) -> Any:
        """SB3's ``collect_rollouts``, after calling every hook of :attr:`boundary_hooks`.

        This is the *rollout boundary*: ``learn`` calls it once per
        ``train_every`` swarm steps, after the previous update, so the whole
        training state is consistent here (nothing collected and not yet
        stored, no update half done). Checkpoints are taken here
        (:mod:`algorithms.checkpoint`); a hook raising
        :class:`~algorithms.checkpoint.StopTraining` ends ``learn``.
        """
        for hook in self.boundary_hooks:
            hook(self)
        return super().collect_rollouts(*args, **kwargs)

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.num_timesteps < learning_starts:
            action = self._explore_rng.integers(int(self.action_space.n), size=n_envs)
        else:
            action = self._behaviour_action()
        return action, action

    def _behaviour_action(self) -> np.ndarray:
        """Epsilon-greedy actions for ``self._last_obs`` once learning has started."""
        action, _ = self.predict(self._last_obs, deterministic=False)  # type: ignore[arg-type]
        return action

    def check_observation(self, observation: Any) -> None:
        """Raise a ``ValueError`` saying what is wrong if ``observation`` does not fit the network.

        ``observation`` is one drone's ``{"image", "features"}`` or a batch of
        them (a leading axis on both). Features of another length mean another
        swarm size: the features of N drones have length 1 + 4(N-1).
        """
        space = self.observation_space
        if not isinstance(space, spaces.Dict):
            return
        if not isinstance(observation, dict):
            raise ValueError(
                f"observations are dicts with {IMAGE_KEY!r} and {FEATURES_KEY!r}, got {type(observation).__name__}"
            )
        missing = sorted({IMAGE_KEY, FEATURES_KEY} - set(observation))
        if missing:
            raise ValueError(f"the observation lacks key(s) {missing}; it has {sorted(observation)}")
        image, features = np.shape(observation[IMAGE_KEY]), np.shape(observation[FEATURES_KEY])
        image_space, n_features = space[IMAGE_KEY].shape, space[FEATURES_KEY].shape[0]
        if features[-1:] != (n_features,):
            got = features[-1] if features else 0
            trained = f"N={(n_features - 1) // 4 + 1} drones (features of length 1+4(N-1) = {n_features})"
            if (n_features - 1) % 4:
                trained = f"features of length {n_features}"
            seen = f"{(got - 1) // 4 + 1} drones" if got >= 1 and (got - 1) % 4 == 0 else "no whole number of drones"
            raise ValueError(
                f"the model was trained for {trained} and got observations for {seen} (features of shape {features})"
            )
        if image[-len(image_space) :] != image_space:
            raise ValueError(f"the model takes images of shape {image_space} (or a batch of them), got {image}")
        single = len(image) == len(image_space) and len(features) == 1
        batch = len(image) == len(image_space) + 1 and len(features) == 2 and image[0] == features[0]
        if not (single or batch):
            raise ValueError(
                f"image {image} and features {features} are neither one observation nor a batch of the same size"
            )

    def _explore(self, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        """Epsilon-greedy coins (True: explore), one per row, and the random actions of the rows."""
        explore = self._explore_rng.random(shape) < self.exploration_rate
        random_actions = self._explore_rng.integers(int(self.action_space.n), size=shape)
        return explore, random_actions

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for a batch (or one) of observations (SB3's convention).

        Parameters
        ----------
        observation : dict of ndarray
            ``(n, ...)`` rows (one per drone) or a single observation.
        state, episode_start
            Unused (the network has no memory); returned / accepted as in SB3.
        deterministic : bool
            False (the default): epsilon-greedy with ``exploration_rate``, each
            row exploring on its own coin. True: greedy.

        Raises
        ------
        ValueError
            If the observation does not fit the network, e.g. it comes from
            another swarm size (:meth:`check_observation`).
        """
        self.check_observation(observation)
        if deterministic or self.exploration_rate <= 0.0:
            return self.policy.predict(observation, state, episode_start, deterministic=True)
        first = observation[next(iter(observation))] if isinstance(observation, dict) else np.asarray(observation)
        vectorized = self.policy.is_vectorized_observation(observation)
        shape = (first.shape[0],) if vectorized else ()
        explore, random_actions = self._explore(shape)
        if np.all(explore):
            return random_actions, state
        greedy, state = self.policy.predict(observation, state, episode_start, deterministic=True)
        return np.where(explore, random_actions, greedy), state

    def learn(
        self: SelfMultiAgentDQN,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfMultiAgentDQN:
        """SB3's ``learn``.

        Parameters
        ----------
        total_timesteps : int, optional
            In SB3's unit, transitions (N per swarm step); the default is
            ``config.total_swarm_steps`` converted. The exploration schedule is
            relative to this length.
        callback, log_interval, reset_num_timesteps
            As in SB3 (``log_interval`` counts drone episodes: N per swarm episode).
        tb_log_name : str, optional
            TensorBoard run name; default: the class's name (``MultiAgentDQN``, ``DRQN``, ``QMIX``).
        progress_bar : bool
            Show a bar over the swarm steps of this call
            (:class:`~algorithms.callbacks.SwarmProgressBarCallback`).
        """
        if total_timesteps is None:
            total_timesteps = self.counters.total_timesteps
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=type(self).__name__ if tb_log_name is None else tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def _init_callback(self, callback: MaybeCallback, progress_bar: bool = False) -> BaseCallback:
        # SB3's own bar counts transitions (N per swarm step); ours counts swarm steps.
        if progress_bar:
            if isinstance(callback, list):
                callback = CallbackList(callback)
            if not isinstance(callback, BaseCallback):
                callback = ConvertCallback(callback)
            callback = CallbackList([callback, SwarmProgressBarCallback()])
        return super()._init_callback(callback, progress_bar=False)

    def q_values(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Q-values (batch, actions) of the online network for a batch of observations."""
        self.check_observation(observation)
        obs_tensor, _ = self.policy.obs_to_tensor(observation)
        with th.no_grad():
            return self.q_net(obs_tensor).cpu().numpy()

    # ------------------------------------------------------------ save / load
    def _header(self) -> dict[str, Any]:
        return {
            "format": self.FILE_FORMAT,
            "format_version": self.FILE_FORMAT_VERSION,
            "versions": {"torch": th.__version__, "stable_baselines3": stable_baselines3.__version__},
            "config": dataclasses.asdict(self.config),
            "net": self.net,
            "precision": self.precision,
            "policy_kwargs": self._extra_policy_kwargs,
            "shape": {"n_swarms": self.shape.n_swarms, "n_drones": self.shape.n_drones},
            "metadata": self.metadata,
            "observation_space": space_to_json(self.observation_space),
            "action_space": space_to_json(self.action_space),
            "state": {
                "num_timesteps": int(self.num_timesteps),
                "n_updates": int(self._n_updates),
                "n_calls": int(self._n_calls),
                "episode_num": int(self._episode_num),
                "exploration_rate": float(self.exploration_rate),
                "seed": self.seed,
            },
        }

    def save(self, path: str | pathlib.Path) -> pathlib.Path:  # type: ignore[override]
        """Write hyperparameters, spaces, counters, :attr:`metadata` and weights to ``path``.

        The replay buffer is not included (``save_replay_buffer`` as in SB3).
        A name without suffix gets ``.zip``; returns the path written.
        """
        state_dicts = {"policy": self.policy.state_dict(), "optimizer": self.policy.optimizer.state_dict()}
        try:
            return write_model_file(path, self._header(), state_dicts)
        except ValueError as err:
            raise ValueError(f"{err} (policy_kwargs must be plain JSON values to be saved)") from None

    @classmethod
    def load(  # type: ignore[override]
        cls: type[SelfMultiAgentDQN],
        path: str | pathlib.Path,
        env: GymEnv | None = None,
        device: th.device | str = "auto",
        **kwargs: Any,
    ) -> SelfMultiAgentDQN:
        """Rebuild a model written by :meth:`save`.

        Parameters
        ----------
        path : path
            The file (``.zip`` may be left out).
        env : VecEnv, optional
            To continue training or evaluate with; its spaces must match the
            saved ones. Without it the model can ``predict`` only.
        device : torch device or "auto"
        **kwargs
            ``precision``, ``verbose``, ``tensorboard_log``, ``seed`` or fields of
            :class:`SwarmDQNConfig` to change.

        The counters and ``exploration_rate`` are those saved: for a model
        saved after training, the schedule's final value, with which
        ``predict(obs)`` explores (``deterministic=True`` for greedy actions).

        Raises
        ------
        ModelFileError
            (a ``ValueError``) when the file is missing, damaged, of another
            kind, or does not fit ``env``.
        """
        header, state_dicts = read_model_file(path, cls.FILE_FORMAT, cls.FILE_FORMAT_VERSION)
        try:
            saved = cls._read_header(header, state_dicts)
        except ValueError as err:
            raise ModelFileError(f"{str(path)!r} is damaged: {err}") from None

        options = {key: kwargs.pop(key) for key in ("verbose", "tensorboard_log") if key in kwargs}
        precision = check_precision(kwargs.pop("precision", saved.precision))
        seed = kwargs.pop("seed", saved.seed)
        config = saved.config.replace(**kwargs)
        common = dict(
            net=saved.net,
            precision=precision,
            n_drones=saved.shape.n_drones,
            policy_kwargs=saved.policy_kwargs,
            device=device,
            seed=seed,
            **options,
            **cls._extra_init_kwargs(header),
        )
        if env is not None:
            probe = env if isinstance(env, VecEnv) else cls._wrap_env(env)
            try:
                check_for_correct_spaces(probe, saved.observation_space, saved.action_space)
            except ValueError as err:
                raise ModelFileError(f"{str(path)!r} does not fit this env: {err}") from None
        try:
            if env is not None:
                model = cls(probe, config, **common)
            else:
                model = cls(None, config, _init_setup_model=False, **common)
                model.observation_space = saved.observation_space
                model.action_space = saved.action_space
                model.n_envs = saved.shape.num_envs
                model._set_shape(saved.shape)
                model._setup_model()
        except (TypeError, ValueError) as err:
            raise ModelFileError(f"{str(path)!r} describes a model that cannot be built: {err}") from None
        try:
            model.policy.load_state_dict(saved.policy_state)
            model.policy.optimizer.load_state_dict(saved.optimizer_state)
            _check_optimizer_state(model.policy.optimizer)
        except (RuntimeError, ValueError, KeyError, TypeError) as err:
            raise ModelFileError(f"{str(path)!r} does not match its own network description: {err}") from None
        counters = saved.counters
        model.num_timesteps = counters["num_timesteps"]
        model._n_updates = counters["n_updates"]
        model._n_calls = counters["n_calls"]
        model._episode_num = counters["episode_num"]
        model.exploration_rate = float(counters["exploration_rate"])
        model.metadata = saved.metadata
        return model

    @classmethod
    def _extra_init_kwargs(cls, header: dict[str, Any]) -> dict[str, Any]:
        """Constructor arguments a subclass reads from its own header fields (none here)."""
        return {}

    @classmethod
    def _read_header(cls, header: dict[str, Any], state_dicts: dict[str, Any]) -> _SavedModel:
        """The checked contents of a model file; a ``ValueError`` names the first bad field."""
        state = json_field(header, "state", dict)
        counters: dict[str, Any] = {
            key: json_field(state, key, int, "state")
            for key in ("num_timesteps", "n_updates", "n_calls", "episode_num")
        }
        negative = [key for key, value in counters.items() if value < 0]
        if negative:
            raise ValueError(f"state.{negative[0]} should be >= 0, got {counters[negative[0]]}")
        counters["exploration_rate"] = json_field(state, "exploration_rate", float, "state")
        if not 0.0 <= counters["exploration_rate"] <= 1.0:
            raise ValueError(f"state.exploration_rate should be in [0, 1], got {counters['exploration_rate']}")
        shape = json_field(header, "shape", dict)
        net, precision = json_field(header, "net", str), json_field(header, "precision", str)
        check_net(net)
        check_precision(precision)
        observation_space = space_from_json(json_field(header, "observation_space", dict), "observation_space")
        action_space = space_from_json(json_field(header, "action_space", dict), "action_space")
        if not isinstance(action_space, spaces.Discrete):
            raise ValueError(f"action_space should be Discrete, got {action_space}")
        for name in ("policy", "optimizer"):
            if not isinstance(state_dicts.get(name), dict):
                raise ValueError(f"it has no {name} state ({name}.pth)")
        return _SavedModel(
            config=cls.CONFIG_CLASS.from_json(json_field(header, "config", dict)),
            observation_space=observation_space,
            action_space=action_space,
            shape=SwarmShape(json_field(shape, "n_swarms", int, "shape"), json_field(shape, "n_drones", int, "shape")),
            net=net,
            precision=precision,
            policy_kwargs=json_field(header, "policy_kwargs", dict),
            metadata=json_field(header, "metadata", dict) if "metadata" in header else {},
            seed=json_field(state, "seed", (int, type(None)), "state"),
            counters=counters,
            policy_state=state_dicts["policy"],
            optimizer_state=state_dicts["optimizer"],
        )


class _SavedModel(NamedTuple):
    """What :meth:`MultiAgentDQN.load` reads from a model file."""

    config: SwarmDQNConfig
    observation_space: spaces.Space
    action_space: spaces.Discrete
    shape: SwarmShape
    net: str
    precision: str
    policy_kwargs: dict[str, Any]
    metadata: dict[str, Any]
    seed: int | None
    counters: dict[str, Any]
    policy_state: dict[str, Any]
    optimizer_state: dict[str, Any]


def _check_optimizer_state(optimizer: th.optim.Optimizer) -> None:
    """Raise a ``ValueError`` if a per-parameter state tensor (e.g. Adam's moments) has another shape than its parameter.

    ``Optimizer.load_state_dict`` does not check this; the first update would fail instead.
    """
    for group in optimizer.param_groups:
        for param in group["params"]:
            for key, value in optimizer.state.get(param, {}).items():
                if isinstance(value, th.Tensor) and value.dim() > 0 and value.shape != param.shape:
                    raise ValueError(
                        f"optimizer state {key!r} has shape {tuple(value.shape)} for a parameter of shape "
                        f"{tuple(param.shape)}"
                    )


__all__ = ["ModelFileError", "MultiAgentDQN", "SwarmDQNConfig"]
