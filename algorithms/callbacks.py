"""Callbacks for training swarms (SB3's ``common.callbacks``, counted in swarm steps).

SB3's ``ProgressBarCallback`` counts transitions: with N drones its bar reads
N times the swarm steps actually flown (40,000 for 20,000 swarm steps of two
drones). :class:`SwarmProgressBarCallback` counts swarm steps instead;
``learn(progress_bar=True)`` of :class:`~algorithms.madqn.MultiAgentDQN` and
:class:`~algorithms.drqn.DRQN` uses it.

:class:`BestSnapshotCallback` scores the policy every K swarm steps with a
function of the caller's (e.g. the greedy policy's mean episode metric on
held-out seeds) and keeps a copy of the best weights: consecutive snapshots of
a short DQN run can differ by most of the random-to-heuristic gap, so the last
one is a poor summary of what the run learned.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any

from stable_baselines3.common.callbacks import BaseCallback
from tqdm.auto import tqdm


class SwarmProgressBarCallback(BaseCallback):
    """A tqdm bar over the swarm steps of one ``learn`` call.

    The bar's total is the number of swarm steps ``learn`` will take: the
    transitions left to ``total_timesteps``, rounded up to whole ``VecEnv``
    steps (E * N transitions, E swarm steps each). Needs a model with a
    ``shape`` (:class:`~algorithms.units.SwarmShape`), as the algorithms of
    this package have.

    Parameters
    ----------
    unit : str
        Label of the bar's unit.
    **tqdm_kwargs
        More arguments of ``tqdm`` (e.g. ``desc``, ``file``).

    Attributes
    ----------
    pbar : tqdm
        The bar of the running (or last) ``learn`` call.
    """

    pbar: Any

    def __init__(self, unit: str = "swarm step", **tqdm_kwargs: Any) -> None:
        super().__init__()
        self.unit = unit
        self.tqdm_kwargs = tqdm_kwargs
        self._done = 0

    def _swarm_steps(self) -> int:
        return int(self.model.num_timesteps) // self.model.shape.n_drones

    def _on_training_start(self) -> None:
        shape = self.model.shape
        remaining = max(0, int(self.locals["total_timesteps"]) - int(self.model.num_timesteps))
        vec_steps = -(-remaining // shape.num_envs)
        self._done = self._swarm_steps()
        self.pbar = tqdm(total=vec_steps * shape.n_swarms, unit=self.unit, **self.tqdm_kwargs)

    def _on_step(self) -> bool:
        now = self._swarm_steps()
        self.pbar.update(now - self._done)
        self._done = now
        return True

    def _on_training_end(self) -> None:
        self.pbar.refresh()
        self.pbar.close()


class BestSnapshotCallback(BaseCallback):
    """Score the policy every ``every_swarm_steps`` and at the end; keep the best weights.

    Parameters
    ----------
    score : callable
        ``score(model) -> float``, higher is better; it must not train the
        model or draw from its random generators (a greedy evaluation on
        environments of its own does neither).
    every_swarm_steps : int
        Swarm steps between two scores (the untrained policy is not scored;
        the final one is, after the last update).

    Attributes
    ----------
    history : list of (int, float)
        ``(swarm steps, score)`` of every snapshot scored, in order.
    best_score : float
    best_swarm_steps : int
    best_state : dict
        A deep copy of ``model.policy.state_dict()`` at the best snapshot
        (``model.policy.load_state_dict(callback.best_state)`` restores it).
    """

    def __init__(self, score: Callable[[Any], float], every_swarm_steps: int) -> None:
        super().__init__()
        if isinstance(every_swarm_steps, bool) or not isinstance(every_swarm_steps, int) or every_swarm_steps < 1:
            raise ValueError(f"every_swarm_steps must be a positive integer, got {every_swarm_steps!r}")
        self.score, self.every = score, every_swarm_steps
        self.history: list[tuple[int, float]] = []
        self.best_score = float("-inf")
        self.best_swarm_steps = -1
        self.best_state: dict[str, Any] = {}
        self._next = every_swarm_steps

    def _swarm_steps(self) -> int:
        return int(self.model.num_timesteps) // self.model.shape.n_drones

    def _snapshot(self) -> None:
        steps = self._swarm_steps()
        value = float(self.score(self.model))
        self.history.append((steps, value))
        if value > self.best_score:
            self.best_score, self.best_swarm_steps = value, steps
            self.best_state = copy.deepcopy(self.model.policy.state_dict())

    def _on_step(self) -> bool:
        # The step that ends the run is scored by _on_training_end, after its last update.
        last = self.model.num_timesteps >= self.model._total_timesteps
        if self._swarm_steps() >= self._next and not last:
            self._snapshot()
            self._next += self.every
        return True

    def _on_training_end(self) -> None:
        self._snapshot()


__all__ = ["BestSnapshotCallback", "SwarmProgressBarCallback"]
