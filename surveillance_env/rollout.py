"""The one episode loop: E episodes of a task stepped in lockstep under one policy.

Validation, the figures, the episode GIFs, the demo and the benchmarks all fly
their episodes with :func:`rollout`. It resets E environments (one seed each),
then at every step asks the policy once for the actions of all drones of all
episodes, steps every environment, and sums the reward terms. What a caller
wants to keep besides the sums (frames, trajectories, map snapshots, a
progress bar) it collects with *hooks*, functions called after the reset and
after every step.

The policy follows the lockstep interface (:class:`LockstepPolicy`): rows
``e * N + i`` of the batched observation are drone i of episode e, and
``act`` returns one action per row. :func:`as_lockstep` wraps anything with
Stable-Baselines3's ``predict`` (a trained model,
:class:`~surveillance_env.HeuristicPolicy`; always greedy, ``deterministic=True``)
or a plain function ``observation -> actions``.

Examples
--------
>>> from surveillance_env import HeuristicPolicy, SurveillanceEnv
>>> envs = [SurveillanceEnv("wildfire", n_drones=2, episode_steps=30) for _ in range(3)]
>>> result = rollout(envs, HeuristicPolicy(), seeds=[0, 1, 2])
>>> result.steps, result.reward_terms.shape, result.metrics.shape
(30, (3, 4), (3,))
>>> bool((result.metrics < 0).all())
True

A hook that keeps every drone position of the first episode:

>>> tracks = []
>>> def keep(step, envs, last):
...     tracks.append(envs[0].world.positions.copy())
>>> _ = rollout(envs[:1], HeuristicPolicy(), seeds=[0], max_steps=10, hooks=[keep])
>>> len(tracks), tracks[0].shape
(11, (2, 2))
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from surveillance_env.env import LockstepSwarms
from surveillance_env.world import SwarmObservation

if TYPE_CHECKING:
    from surveillance_env.env import SurveillanceEnv

#: ``hook(step, envs, last)``: called with step 0 after the reset and step t after the t-th
#: step of every environment; ``last`` is True on the rollout's final call.
Hook = Callable[[int, Sequence["SurveillanceEnv"], bool], None]


class LockstepPolicy(Protocol):
    """A policy for many episodes stepped together (rows ``e * N + i``: drone i of episode e)."""

    name: str

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        """Begin one episode per seed (reset recurrent states, per-episode generators)."""

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``(E * N,)`` for ``{"image": (E*N, 1, 30, 40), "features": (E*N, F)}``."""


class PredictPolicy:
    """A policy with SB3's ``predict(obs, state, episode_start, deterministic)`` in lockstep.

    Every row is one drone; a recurrent ``predict`` (e.g. :class:`algorithms.DRQN`)
    gets its own state back each step and ``episode_start`` True on the first.

    Parameters
    ----------
    policy : object with ``predict``
        A trained model or :class:`~surveillance_env.HeuristicPolicy`.
    name : str, optional
        Label (default: the policy's class name).
    deterministic : bool
        Passed to ``predict``; True (greedy) by default, as validation flies.
    """

    def __init__(self, policy: Any, name: str | None = None, deterministic: bool = True) -> None:
        if not hasattr(policy, "predict"):
            raise TypeError(f"{type(policy).__name__} has no predict() method")
        self.policy = policy
        self.name = name or type(policy).__name__
        self.deterministic = deterministic
        self._state: Any = None
        self._starts = np.zeros(0, dtype=bool)

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        self._state = None
        self._starts = np.ones(len(episode_seeds) * n_drones, dtype=bool)

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        actions, self._state = self.policy.predict(
            observation, state=self._state, episode_start=self._starts, deterministic=self.deterministic
        )
        self._starts[:] = False
        return np.asarray(actions).reshape(-1)


class FunctionPolicy:
    """A function ``observation -> actions`` (all rows at once) in lockstep; it keeps no state."""

    def __init__(self, fn: Callable[[dict[str, np.ndarray]], Any], name: str = "function") -> None:
        self.fn = fn
        self.name = name

    def start(self, episode_seeds: Sequence[int | None], n_drones: int) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return np.asarray(self.fn(observation)).reshape(-1)


def as_lockstep(policy: Any) -> LockstepPolicy:
    """``policy`` itself if it has ``start`` and ``act``, else a :class:`PredictPolicy` or :class:`FunctionPolicy`."""
    if hasattr(policy, "start") and hasattr(policy, "act"):
        return policy
    if hasattr(policy, "predict"):
        return PredictPolicy(policy)
    if callable(policy):
        return FunctionPolicy(policy)
    raise TypeError(
        f"a {type(policy).__name__} is no policy: give start()/act() (lockstep), predict() (SB3) or a function"
    )


@dataclass(frozen=True)
class Rollout:
    """What :func:`rollout` returns.

    Attributes
    ----------
    seeds : tuple
        The episode seeds, in the order of the environments.
    reward_terms : ndarray (E, 4)
        Per episode, the sums over steps and drones of r1..r4 (individual rewards,
        whatever reward scheme the environments were built with).
    steps : int
        Steps flown (all episodes have the same length).
    observation : dict
        The last batched observation (``"image"``, ``"features"``; rows ``e * N + i``).
    """

    seeds: tuple[int | None, ...]
    reward_terms: np.ndarray
    steps: int
    observation: dict[str, np.ndarray]

    @property
    def metrics(self) -> np.ndarray:
        """The episode metric of every episode: the sum of its four reward-term sums."""
        return np.array([float(row.sum()) for row in self.reward_terms])


def rollout(
    envs: Sequence[SurveillanceEnv],
    policy: Any,
    seeds: Sequence[int | None],
    max_steps: int | None = None,
    hooks: Sequence[Hook] = (),
) -> Rollout:
    """Fly one episode per environment, all in lockstep, with ``policy``.

    Parameters
    ----------
    envs : sequence of SurveillanceEnv
        E environments of one task with the same N and episode length; each is
        reset with its seed (left reset at the end, at the last step flown).
    policy : LockstepPolicy, or see :func:`as_lockstep`
        Asked once per step for all E * N actions.
    seeds : sequence of int or None
        One per environment (None: continue that environment's seed stream).
    max_steps : int, optional
        Stop after this many steps (default: at the end of the episodes).
    hooks : sequence of :data:`Hook`
        Called after the reset (step 0) and after every step.

    Returns
    -------
    Rollout
        The reward-term sums per episode (and so the episode metrics). The sums
        of an episode depend on its seed and the policy only: with a policy
        whose actions do not depend on the other rows (every policy of this
        package) an episode gives the same numbers bit for bit whichever
        episodes fly with it.
    """
    envs = list(envs)
    seeds = tuple(seeds)
    if not envs:
        raise ValueError("rollout needs at least one environment")
    if len(seeds) != len(envs):
        raise ValueError(f"one seed per environment: {len(envs)} environments, {len(seeds)} seeds")
    n, episode_steps = envs[0].n_drones, envs[0].world.episode_steps
    for env in envs[1:]:
        if (env.n_drones, env.world.episode_steps) != (n, episode_steps):
            raise ValueError("the environments of one rollout need the same number of drones and episode length")
    steps = episode_steps if max_steps is None else min(int(max_steps), episode_steps)
    if steps < 0:
        raise ValueError(f"max_steps must be >= 0, got {max_steps}")
    policy = as_lockstep(policy)

    first = [env.reset_swarm(seed) for env, seed in zip(envs, seeds)]
    images = np.concatenate([o.images for o in first])
    features = np.concatenate([o.features for o in first])
    step_terms = np.empty((len(envs) * n, first[0].reward_terms.shape[1]))
    step_sums = np.empty(len(envs) * n)
    # every environment observes straight into its rows of the batch
    swarms = LockstepSwarms(envs, SwarmObservation(images, features, step_terms, step_sums))
    terms = np.zeros((len(envs), step_terms.shape[1]))
    policy.start(seeds, n)
    for hook in hooks:
        hook(0, envs, steps == 0)
    flown = 0
    for t in range(1, steps + 1):
        actions = np.asarray(policy.act({"image": images, "features": features}))
        done = swarms.step(actions)
        # each episode's sums over its drones, in the drones' order (as o.reward_terms.sum(axis=0))
        terms += step_terms.reshape(len(envs), n, -1).sum(axis=1)
        flown = t
        for hook in hooks:
            hook(t, envs, done or t == steps)
        if done:
            break
    return Rollout(seeds, terms, flown, {"image": images, "features": features})


class ProgressBar:
    """A hook that moves a tqdm bar by one step per episode (total: steps x episodes).

    One bar can follow several rollouts (validation flies its seeds in batches);
    :meth:`close` it at the end.
    """

    def __init__(self, total: int, desc: str, **tqdm_kwargs: Any) -> None:
        from tqdm.auto import tqdm

        tqdm_kwargs.setdefault("unit", "step")
        self.bar = tqdm(total=total, desc=desc, **tqdm_kwargs)

    def __call__(self, step: int, envs: Sequence[SurveillanceEnv], last: bool) -> None:
        if step:
            self.bar.update(len(envs))

    def close(self) -> None:
        self.bar.close()


__all__ = [
    "FunctionPolicy",
    "Hook",
    "LockstepPolicy",
    "PredictPolicy",
    "ProgressBar",
    "Rollout",
    "as_lockstep",
    "rollout",
]
