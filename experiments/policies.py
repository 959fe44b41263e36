"""The policies that validation compares, behind one lockstep interface.

Validation steps many episodes together and asks the policy, once per step,
for the actions of every drone of every episode (:class:`LockstepPolicy`).
Three kinds are offered:

:class:`ModelPolicy`
    A trained :class:`algorithms.MultiAgentDQN` or :class:`algorithms.DRQN`,
    greedy. Its network always sees batches of exactly ``chunk_rows`` drones
    (the last batch padded), because a CPU convolution or matrix product may
    round a row differently depending on how many rows come with it: with a
    fixed batch shape every drone's Q-values depend on its own observation
    only, so validating any subset of the seeds reproduces the full run bit
    for bit. A recurrent model keeps one LSTM state per drone.
:class:`RandomPolicy`
    Uniform random actions; each episode draws from its own generator,
    seeded by ``(policy seed, episode seed)``, so it too is independent of
    which episodes run together.
:class:`HeuristicLockstep`
    :class:`surveillance_env.HeuristicPolicy`, the hand-written controller.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

#: Drone rows per network call. Measured on 2 CPU cores with the compact net:
#: 36-57 us per row at 32-64 rows, 88 us at 128 and more (cache effects).
DEFAULT_CHUNK_ROWS = 50

MODEL_FORMATS = {"algorithms.MultiAgentDQN": "dqn", "algorithms.DRQN": "drqn"}


class LockstepPolicy(Protocol):
    """A policy for many episodes stepped together (rows ``e * N + i``: drone i of episode e)."""

    name: str

    def start(self, episode_seeds: Sequence[int], n_drones: int) -> None:
        """Begin one episode per seed."""

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        """Actions ``(E * N,)`` for the observations ``{"image": (E*N, 1, 30, 40), "features": (E*N, F)}``."""

    def describe(self) -> dict[str, Any]:
        """What identifies the policy, for the validation's ``config.json``."""


def model_kind(path: str | Path) -> str:
    """``"dqn"`` or ``"drqn"``: the algorithm that wrote the model file ``path``."""
    from algorithms.serialization import HEADER_NAME, ModelFileError

    path = Path(path)
    try:
        with zipfile.ZipFile(path) as archive:
            header = json.loads(archive.read(HEADER_NAME))
    except (OSError, KeyError, zipfile.BadZipFile, json.JSONDecodeError) as err:
        raise ModelFileError(f"{str(path)!r} is not a model file of this package ({err})") from None
    fmt = header.get("format")
    if fmt not in MODEL_FORMATS:
        raise ModelFileError(f"{str(path)!r} holds a {fmt!r} model; expected one of {', '.join(MODEL_FORMATS)}")
    return MODEL_FORMATS[fmt]


def load_model(path: str | Path, device: str = "cpu") -> Any:
    """Load a trained model with the class that saved it (no code is unpickled)."""
    if model_kind(path) == "drqn":
        from algorithms.drqn import DRQN

        return DRQN.load(path, device=device)
    from algorithms.madqn import MultiAgentDQN

    return MultiAgentDQN.load(path, device=device)


class ModelPolicy:
    """A trained model acting greedily, in fixed-size batches (module docstring).

    Parameters
    ----------
    model : MultiAgentDQN or DRQN
    name : str
        Label in results.
    chunk_rows : int
        Drone rows per network call.
    """

    def __init__(self, model: Any, name: str = "model", chunk_rows: int = DEFAULT_CHUNK_ROWS, source: str | None = None) -> None:
        if chunk_rows < 1:
            raise ValueError(f"chunk_rows must be >= 1, got {chunk_rows}")
        self.model = model
        self.name = name
        self.chunk_rows = int(chunk_rows)
        self.source = source
        self.recurrent = hasattr(model.policy, "q_net") and hasattr(model.policy.q_net, "state_shape")
        self._state: tuple[np.ndarray, np.ndarray] | None = None
        self._starts = np.zeros(0, dtype=bool)

    @property
    def n_drones(self) -> int:
        return int(self.model.shape.n_drones)

    def start(self, episode_seeds: Sequence[int], n_drones: int) -> None:
        if n_drones != self.n_drones:
            raise ValueError(f"{self.name} was trained for {self.n_drones} drones, not {n_drones}")
        rows = len(episode_seeds) * n_drones
        self._starts = np.ones(rows, dtype=bool)
        if self.recurrent:
            layers, hidden = self.model.policy.q_net.state_shape
            self._state = (np.zeros((layers, rows, hidden), np.float32), np.zeros((layers, rows, hidden), np.float32))

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        images, features = observation["image"], observation["features"]
        rows = len(images)
        c = self.chunk_rows
        actions = np.empty(rows, dtype=np.int64)
        pad_img = np.zeros((c, *images.shape[1:]), images.dtype)
        pad_feat = np.zeros((c, *features.shape[1:]), features.dtype)
        for lo in range(0, rows, c):
            hi = min(lo + c, rows)
            n = hi - lo
            if n == c:
                obs = {"image": images[lo:hi], "features": features[lo:hi]}
            else:
                pad_img[:n], pad_feat[:n] = images[lo:hi], features[lo:hi]
                pad_img[n:], pad_feat[n:] = 0, 0
                obs = {"image": pad_img, "features": pad_feat}
            if self.recurrent:
                assert self._state is not None
                state = tuple(self._pad_state(s[:, lo:hi], c) for s in self._state)
                starts = np.ones(c, dtype=bool)
                starts[:n] = self._starts[lo:hi]
                a, new_state = self.model.predict(obs, state=state, episode_start=starts, deterministic=True)
                self._state[0][:, lo:hi] = new_state[0][:, :n]
                self._state[1][:, lo:hi] = new_state[1][:, :n]
            else:
                a, _ = self.model.predict(obs, deterministic=True)
            actions[lo:hi] = np.asarray(a).reshape(-1)[:n]
        self._starts[:] = False
        return actions

    @staticmethod
    def _pad_state(part: np.ndarray, rows: int) -> np.ndarray:
        if part.shape[1] == rows:
            return part
        out = np.zeros((part.shape[0], rows, part.shape[2]), part.dtype)
        out[:, : part.shape[1]] = part
        return out

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "model",
            "algorithm": "drqn" if self.recurrent else "dqn",
            "model": self.source,
            "net": getattr(self.model, "net", None),
            "precision": getattr(self.model, "precision", None),
            "swarm_steps_trained": int(getattr(self.model, "swarm_steps", 0)),
            "chunk_rows": self.chunk_rows,
        }


class RandomPolicy:
    """Uniformly random actions, one generator per episode seeded by ``(seed, episode seed)``."""

    name = "random"

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self._rngs: list[np.random.Generator] = []
        self._n = 1

    def start(self, episode_seeds: Sequence[int], n_drones: int) -> None:
        self._rngs = [np.random.default_rng([self.seed, int(s)]) for s in episode_seeds]
        self._n = n_drones

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        return np.concatenate([rng.integers(2, size=self._n) for rng in self._rngs])

    def describe(self) -> dict[str, Any]:
        return {"kind": "random", "seed": self.seed}


class HeuristicLockstep:
    """The hand-written controller (:class:`surveillance_env.HeuristicPolicy`): steer to fire/flood, circle it."""

    name = "heuristic"

    def __init__(self, **kwargs: Any) -> None:
        from surveillance_env import HeuristicPolicy

        self.kwargs = kwargs
        self.policy = HeuristicPolicy(**kwargs)

    def start(self, episode_seeds: Sequence[int], n_drones: int) -> None:
        pass

    def act(self, observation: dict[str, np.ndarray]) -> np.ndarray:
        actions, _ = self.policy.predict(observation, deterministic=True)
        return np.asarray(actions)

    def describe(self) -> dict[str, Any]:
        p = self.policy
        return {
            "kind": "heuristic",
            "orbit_radius_m": p.orbit_radius_m,
            "gain": p.gain,
            "search_bank_fraction": p.search_bank_fraction,
        }


def baseline(name: str, seed: int = 0) -> LockstepPolicy:
    """``"random"`` (seeded) or ``"heuristic"``."""
    if name == "random":
        return RandomPolicy(seed)
    if name == "heuristic":
        return HeuristicLockstep()
    raise ValueError(f"unknown baseline {name!r}; choose random or heuristic")


__all__ = [
    "DEFAULT_CHUNK_ROWS", "HeuristicLockstep", "LockstepPolicy", "ModelPolicy", "RandomPolicy", "baseline",
    "load_model", "model_kind",
]
