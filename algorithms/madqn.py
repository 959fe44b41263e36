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
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np
import stable_baselines3
import torch as th
from stable_baselines3 import DQN
from stable_baselines3.common.buffers import ReplayBuffer
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.utils import check_for_correct_spaces
from stable_baselines3.common.vec_env import VecEnv
from torch.nn import functional as F

from algorithms.policies import SwarmDQNPolicy, check_net, check_precision
from algorithms.serialization import ModelFileError, read_model_file, space_from_json, space_to_json, write_model_file
from algorithms.units import SB3Counters, SwarmShape, timesteps_to_swarm_steps, to_sb3_counters

SelfMultiAgentDQN = TypeVar("SelfMultiAgentDQN", bound="MultiAgentDQN")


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
        Adam step size (thesis: 5e-4).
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

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))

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
    >>> from algorithms.toy_envs import CorridorSwarmVecEnv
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
            learning_rate=cfg.learning_rate,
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

            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            losses.append(loss.item())
            q_means.append(q_taken.mean().item())

        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(losses)))
        self.logger.record("train/q_mean", float(np.mean(q_means)))

    def _sample_action(
        self, learning_starts: int, action_noise: Any = None, n_envs: int = 1
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.num_timesteps < learning_starts:
            action = self._explore_rng.integers(int(self.action_space.n), size=n_envs)
        else:
            action, _ = self.predict(self._last_obs, deterministic=False)  # type: ignore[arg-type]
        return action, action

    def predict(
        self,
        observation: np.ndarray | dict[str, np.ndarray],
        state: tuple[np.ndarray, ...] | None = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = False,
    ) -> tuple[np.ndarray, tuple[np.ndarray, ...] | None]:
        """Actions for a batch (or one) of observations, epsilon-greedy unless ``deterministic``.

        Each row explores on its own coin with probability ``exploration_rate``.
        """
        if deterministic or self.exploration_rate <= 0.0:
            return self.policy.predict(observation, state, episode_start, deterministic=True)
        first = observation[next(iter(observation))] if isinstance(observation, dict) else np.asarray(observation)
        vectorized = self.policy.is_vectorized_observation(observation)
        shape = (first.shape[0],) if vectorized else ()
        explore = self._explore_rng.random(shape) < self.exploration_rate
        random_actions = self._explore_rng.integers(int(self.action_space.n), size=shape)
        if np.all(explore):
            return random_actions, state
        greedy, state = self.policy.predict(observation, state, episode_start, deterministic=True)
        return np.where(explore, random_actions, greedy), state

    def learn(
        self: SelfMultiAgentDQN,
        total_timesteps: int | None = None,
        callback: MaybeCallback = None,
        log_interval: int = 4,
        tb_log_name: str = "MultiAgentDQN",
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
        callback, log_interval, tb_log_name, reset_num_timesteps, progress_bar
            As in SB3 (``log_interval`` counts drone episodes: N per swarm episode).
        """
        if total_timesteps is None:
            total_timesteps = self.counters.total_timesteps
        return super().learn(
            total_timesteps=total_timesteps,
            callback=callback,
            log_interval=log_interval,
            tb_log_name=tb_log_name,
            reset_num_timesteps=reset_num_timesteps,
            progress_bar=progress_bar,
        )

    def q_values(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Q-values (batch, actions) of the online network for a batch of observations."""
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
        """Write hyperparameters, spaces, counters and weights to ``path``.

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

        Raises
        ------
        ModelFileError
            (a ``ValueError``) when the file is missing, damaged, of another
            kind, or does not fit ``env``.
        """
        header, state_dicts = read_model_file(path, cls.FILE_FORMAT, cls.FILE_FORMAT_VERSION)
        try:
            config = cls.CONFIG_CLASS(**header["config"])
            observation_space = space_from_json(header["observation_space"])
            action_space = space_from_json(header["action_space"])
            saved_shape = SwarmShape(**header["shape"])
            state = header["state"]
            net, precision, policy_kwargs = header["net"], header["precision"], header["policy_kwargs"]
            policy_state, optimizer_state = state_dicts["policy"], state_dicts["optimizer"]
        except (KeyError, TypeError, ValueError) as err:
            raise ModelFileError(
                f"{str(path)!r} is damaged: incomplete header or members ({type(err).__name__}: {err})"
            ) from None

        options = {key: kwargs.pop(key) for key in ("verbose", "tensorboard_log") if key in kwargs}
        precision = kwargs.pop("precision", precision)
        seed = kwargs.pop("seed", state.get("seed"))
        config = config.replace(**kwargs)
        common = dict(
            net=net,
            precision=precision,
            n_drones=saved_shape.n_drones,
            policy_kwargs=policy_kwargs,
            device=device,
            seed=seed,
            **options,
        )
        if env is not None:
            probe = env if isinstance(env, VecEnv) else cls._wrap_env(env)
            try:
                check_for_correct_spaces(probe, observation_space, action_space)
            except ValueError as err:
                raise ModelFileError(f"{str(path)!r} does not fit this env: {err}") from None
            model = cls(probe, config, **common)
        else:
            model = cls(None, config, _init_setup_model=False, **common)
            model.observation_space = observation_space
            model.action_space = action_space
            model.n_envs = saved_shape.num_envs
            model._set_shape(saved_shape)
            model._setup_model()
        try:
            model.policy.load_state_dict(policy_state)
            model.policy.optimizer.load_state_dict(optimizer_state)
        except (RuntimeError, ValueError, KeyError) as err:
            raise ModelFileError(f"{str(path)!r} does not match its own network description: {err}") from None
        model.num_timesteps = int(state["num_timesteps"])
        model._n_updates = int(state["n_updates"])
        model._n_calls = int(state["n_calls"])
        model._episode_num = int(state["episode_num"])
        model.exploration_rate = float(state["exploration_rate"])
        return model


__all__ = ["ModelFileError", "MultiAgentDQN", "SwarmDQNConfig"]
