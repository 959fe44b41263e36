"""Swarm steps versus SB3's counters: the one place where they are converted.

The thesis counts time in **swarm steps**: one decision of the whole swarm
(every drone acts once, 0.1 s of flight). Stable-Baselines3 counts otherwise.
With E environments of N drones presented as one ``VecEnv`` of ``E * N``
sub-environments (``surveillance_env.SwarmVecEnv``):

- ``total_timesteps`` and ``learning_starts``: transitions; SB3 adds
  ``E * N`` to ``num_timesteps`` after every ``VecEnv.step``, so one swarm step
  is N of them.
- ``exploration_fraction``: a fraction of ``total_timesteps``, hence the same
  fraction of the swarm steps.
- ``target_update_interval``: transitions; SB3 copies the network every
  ``interval // (E * N)`` ``VecEnv`` steps, and one ``VecEnv`` step is E swarm
  steps.
- ``train_freq``: ``VecEnv`` steps (E swarm steps each).
- ``batch_size`` and ``buffer_size``: transitions in both counts (SB3 splits
  the buffer over the ``E * N`` columns).

:func:`to_sb3_counters` turns the swarm-step schedule into those numbers. When E
does not divide a period given in swarm steps, the period is rounded to a
whole number of ``VecEnv`` steps and a warning says so; the
:class:`SB3Counters` it returns record the periods actually used.

Examples
--------
The thesis schedule with one environment of two drones:

>>> c = to_sb3_counters(SwarmShape(n_swarms=1, n_drones=2), total_swarm_steps=3_000_000,
...                     learning_starts=10_000, train_every=100, target_update_every=1000)
>>> c.total_timesteps, c.learning_starts, c.train_freq, c.target_update_interval
(6000000, 20000, 100, 2000)
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

from stable_baselines3.common.vec_env import VecEnv


def _require_positive_int(value: Any, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return value


@dataclass(frozen=True)
class SwarmShape:
    """How a ``VecEnv``'s sub-environments group into swarms.

    Sub-environment ``e * n_drones + i`` is drone ``i`` of environment ``e``.

    Attributes
    ----------
    n_swarms : int
        E, environments (swarms) stepped together.
    n_drones : int
        N, drones per environment, all driven by the one shared policy.
    """

    n_swarms: int
    n_drones: int

    def __post_init__(self) -> None:
        _require_positive_int(self.n_swarms, "n_swarms")
        _require_positive_int(self.n_drones, "n_drones")

    @property
    def num_envs(self) -> int:
        """Sub-environments of the ``VecEnv``: ``E * N``."""
        return self.n_swarms * self.n_drones

    @classmethod
    def from_env(cls, env: Any, n_drones: int | None = None) -> SwarmShape:
        """Read the shape of ``env``.

        ``n_drones`` wins if given; otherwise the env's ``n_drones`` attribute
        (``SwarmVecEnv`` has one, and SB3's VecEnv wrappers forward it) is
        used; an env without one counts as single-drone swarms (N = 1). A
        non-vectorized env is one swarm.
        """
        num_envs = env.num_envs if isinstance(env, VecEnv) else 1
        if n_drones is None:
            n_drones = getattr(env, "n_drones", None) if isinstance(env, VecEnv) else None
            n_drones = 1 if n_drones is None else int(n_drones)
        _require_positive_int(n_drones, "n_drones")
        if num_envs % n_drones:
            raise ValueError(f"the env has {num_envs} sub-environments, not a multiple of n_drones={n_drones}")
        return cls(n_swarms=num_envs // n_drones, n_drones=n_drones)


@dataclass(frozen=True)
class SB3Counters:
    """A swarm-step schedule in SB3's units (module docstring).

    Attributes
    ----------
    shape : SwarmShape
        The grouping it was computed for.
    total_timesteps : int
        For ``learn``; transitions.
    learning_starts : int
        Transitions collected with random actions before the first update.
    train_freq : int
        ``VecEnv`` steps between updates.
    gradient_steps : int
        Gradient steps per update.
    target_update_interval : int
        Transitions between target-network copies; a multiple of ``E * N``
        so that SB3's ``interval // num_envs`` is exact.
    train_every, target_update_every : int
        The periods actually used, in swarm steps (after rounding).
    """

    shape: SwarmShape
    total_timesteps: int
    learning_starts: int
    train_freq: int
    gradient_steps: int
    target_update_interval: int
    train_every: int
    target_update_every: int

    def dqn_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of SB3's ``DQN`` that these counters set."""
        return {
            "learning_starts": self.learning_starts,
            "train_freq": (self.train_freq, "step"),
            "gradient_steps": self.gradient_steps,
            "target_update_interval": self.target_update_interval,
        }


def swarm_steps_to_timesteps(swarm_steps: int, shape: SwarmShape) -> int:
    """Swarm steps -> SB3 timesteps (transitions): ``swarm_steps * N``."""
    return int(swarm_steps) * shape.n_drones


def timesteps_to_swarm_steps(timesteps: int, shape: SwarmShape) -> int:
    """SB3 timesteps (transitions) -> whole swarm steps: ``timesteps // N``."""
    return int(timesteps) // shape.n_drones


def _in_vec_steps(period: int, shape: SwarmShape, name: str) -> int:
    """A period in swarm steps as a whole number (>= 1) of ``VecEnv`` steps."""
    vec_steps = max(1, round(period / shape.n_swarms))
    if vec_steps * shape.n_swarms != period:
        warnings.warn(
            f"{name}={period} swarm steps is not a multiple of the {shape.n_swarms} environments stepped "
            f"together; using {vec_steps * shape.n_swarms} swarm steps ({vec_steps} VecEnv steps)",
            stacklevel=3,
        )
    return vec_steps


def to_sb3_counters(
    shape: SwarmShape,
    *,
    total_swarm_steps: int,
    learning_starts: int,
    train_every: int,
    target_update_every: int,
    gradient_steps: int = 1,
) -> SB3Counters:
    """Convert a schedule given in swarm steps to SB3's counters.

    Parameters
    ----------
    shape : SwarmShape
        E environments x N drones.
    total_swarm_steps, learning_starts, train_every, target_update_every : int
        In swarm steps: training length, random-action warm-up, period of the
        updates, period of the target-network copies.
    gradient_steps : int
        Gradient steps per update.

    Returns
    -------
    SB3Counters

    Notes
    -----
    If E is larger than ``train_every`` the env cannot be stepped that
    finely: one update per ``VecEnv`` step is made with
    ``gradient_steps * round(E / train_every)`` gradient steps, keeping the
    number of gradient steps per swarm step.
    """
    for value, name in (
        (total_swarm_steps, "total_swarm_steps"),
        (train_every, "train_every"),
        (target_update_every, "target_update_every"),
        (gradient_steps, "gradient_steps"),
    ):
        _require_positive_int(value, name)
    if isinstance(learning_starts, bool) or not isinstance(learning_starts, int) or learning_starts < 0:
        raise ValueError(f"learning_starts must be an integer >= 0, got {learning_starts!r}")

    if train_every >= shape.n_swarms:
        train_freq = _in_vec_steps(train_every, shape, "train_every")
        effective_train_every = train_freq * shape.n_swarms
    else:
        train_freq = 1
        repeats = round(shape.n_swarms / train_every)
        if repeats * train_every != shape.n_swarms:
            warnings.warn(
                f"train_every={train_every} swarm steps does not divide the {shape.n_swarms} environments "
                f"stepped together; making {repeats * gradient_steps} gradient steps per VecEnv step",
                stacklevel=2,
            )
        gradient_steps *= repeats
        effective_train_every = train_every
    target_vec_steps = _in_vec_steps(target_update_every, shape, "target_update_every")
    return SB3Counters(
        shape=shape,
        total_timesteps=swarm_steps_to_timesteps(total_swarm_steps, shape),
        learning_starts=swarm_steps_to_timesteps(learning_starts, shape),
        train_freq=train_freq,
        gradient_steps=gradient_steps,
        target_update_interval=target_vec_steps * shape.num_envs,
        train_every=effective_train_every,
        target_update_every=target_vec_steps * shape.n_swarms,
    )


__all__ = ["SB3Counters", "SwarmShape", "swarm_steps_to_timesteps", "timesteps_to_swarm_steps", "to_sb3_counters"]
