"""Checkpoints that resume a training run bit for bit.

A model file (:meth:`MultiAgentDQN.save <algorithms.madqn.MultiAgentDQN.save>`)
keeps what acting needs. A checkpoint keeps everything that the rest of a
training run depends on, so that a run stopped at a checkpoint and resumed
from it ends with the same weights, the same training log and the same
snapshots as the run that was never stopped (tested):

- the online and target networks and the optimizer's state;
- the replay buffer (with its own generator, for the episode buffer of DRQN);
- SB3's counters and the rollout's state: ``num_timesteps``, updates, calls,
  episodes, epsilon, progress, the last observations and episode starts,
  the episode-statistics buffers, DRQN's LSTM state of the acting drones;
- the environments, whole (mid-episode, with their generators);
- every random generator training draws from: the model's exploration
  generator, the action space's, NumPy's and Python's global ones (SB3's
  replay buffer samples with ``np.random``) and torch's (CPU and CUDA);
- whatever the caller adds (the state of its callbacks).

**When.** A checkpoint is only taken at a *rollout boundary*: between two
iterations of SB3's ``learn`` loop, after an update and before the next
steps are collected, where no half-done step or update is in flight.
:class:`~algorithms.madqn.MultiAgentDQN` calls its ``boundary_hooks`` there,
every ``train_every`` swarm steps; a hook may save a checkpoint and raise
:class:`StopTraining` to end ``learn`` on the spot (what a signal handler
asks for). Resuming is :func:`load_checkpoint` into a freshly built model of
the same config and env, then ``learn(remaining, reset_num_timesteps=False)``
(:func:`remaining_timesteps`).

**Integrity.** ``torch.load`` reads a damaged file without a word (a flipped
bit in a tensor loads as another number), so every checkpoint has a digest
file beside it, ``PATH.sha256``, with the SHA-256 of the checkpoint and of the
one before it, written before the new checkpoint replaces the old one: a
process killed between the two writes leaves a checkpoint that matches one of
them, and a damaged one matches neither (:class:`CheckpointError`).

**Trust.** A checkpoint is a pickle (``torch.save`` of Python objects):
load only checkpoints your own runs wrote. Finished runs delete theirs; what
they publish are model files, which load without unpickling code.

Examples
--------
>>> import tempfile, pathlib
>>> from algorithms import MultiAgentDQN
>>> from algorithms.testing.envs import CorridorSwarmVecEnv
>>> def build():
...     return MultiAgentDQN(CorridorSwarmVecEnv(n_envs=1, n_drones=2), net="compact", seed=0,
...                          total_swarm_steps=120, learning_starts=40, train_every=10,
...                          target_update_every=20, batch_size=16, buffer_size=500)
>>> path = pathlib.Path(tempfile.mkdtemp()) / "checkpoint.pt"
>>> def stop_at_60(model):
...     if model.swarm_steps >= 60:
...         save_checkpoint(model, path)
...         raise StopTraining
>>> model = build()
>>> model.boundary_hooks.append(stop_at_60)
>>> try:
...     _ = model.learn()
... except StopTraining:
...     pass
>>> resumed = build()
>>> extra = load_checkpoint(resumed, path)
>>> resumed.swarm_steps
60
>>> _ = resumed.learn(remaining_timesteps(resumed), reset_num_timesteps=False)
>>> uninterrupted = build().learn()
>>> all(bool((a == b).all()) for a, b in zip(resumed.policy.state_dict().values(),
...                                          uninterrupted.policy.state_dict().values()))
True
"""

from __future__ import annotations

import hashlib
import json
import pathlib
import random
from typing import Any

import numpy as np
import torch as th

from algorithms import durable

CHECKPOINT_FORMAT = "algorithms.checkpoint"
CHECKPOINT_VERSION = 1

#: Model attributes a checkpoint restores as they are (those the model lacks are skipped).
_ATTRIBUTES = (
    "num_timesteps",
    "_n_updates",
    "_n_calls",
    "_episode_num",
    "exploration_rate",
    "_current_progress_remaining",
    "_last_obs",
    "_last_episode_starts",
    "_last_original_obs",
    "ep_info_buffer",
    "ep_success_buffer",
    "_rollout_state",  # DRQN: the LSTM state of the drones acting
)


class StopTraining(Exception):
    """Raised by a boundary hook to end ``learn`` at a rollout boundary (the state is whole there)."""


class CheckpointError(ValueError):
    """A checkpoint that cannot be resumed: missing, damaged, or of another model or config."""


def _generator_state(space: Any) -> Any:
    rng = getattr(space, "_np_random", None)
    return None if rng is None else rng.bit_generator.state


def _global_rng_state() -> dict[str, Any]:
    state = {"numpy": np.random.get_state(), "python": random.getstate(), "torch": th.get_rng_state()}
    if th.cuda.is_available() and th.cuda.is_initialized():
        state["cuda"] = th.cuda.get_rng_state_all()
    return state


def save_checkpoint(model: Any, path: str | pathlib.Path, extra: dict[str, Any] | None = None) -> pathlib.Path:
    """Write everything the rest of ``model``'s training depends on to ``path`` (atomically).

    ``extra`` is stored as is (e.g. callback states) and returned by
    :func:`load_checkpoint`. Call it at a rollout boundary only (module docstring).
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "model_class": type(model).__name__,
        "config": model.config,
        "policy": model.policy.state_dict(),
        "optimizer": model.policy.optimizer.state_dict(),
        "replay_buffer": model.replay_buffer,
        "env": model.env,
        "attributes": {name: getattr(model, name) for name in _ATTRIBUTES if hasattr(model, name)},
        "explore_rng": model._explore_rng.bit_generator.state,
        "action_space_rng": _generator_state(model.action_space),
        "global_rng": _global_rng_state(),
        "extra": extra or {},
    }
    partial = path.with_name(path.name + ".writing")
    th.save(state, partial)
    digests = {"sha256": _sha256(partial), "previous": _recorded_digests(path).get("sha256")}
    durable.write_bytes(_digest_path(path), json.dumps(digests).encode())  # first the digest, then the file
    return durable.replace(partial, path)  # a checkpoint is whole or absent, even if the process dies here


def _digest_path(path: pathlib.Path) -> pathlib.Path:
    return path.with_name(path.name + ".sha256")


def _sha256(path: pathlib.Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _recorded_digests(path: pathlib.Path) -> dict[str, Any]:
    try:
        digests = json.loads(_digest_path(path).read_text())
    except (OSError, ValueError):
        return {}
    return digests if isinstance(digests, dict) else {}


def check_checkpoint(path: str | pathlib.Path) -> None:
    """Raise :class:`CheckpointError` unless ``path`` is the checkpoint its digest file names (or the one before)."""
    path = pathlib.Path(path)
    recorded = _recorded_digests(path)
    if not recorded:
        raise CheckpointError(f"{path.as_posix()} has no readable digest file ({_digest_path(path).name})")
    if _sha256(path) not in {recorded.get("sha256"), recorded.get("previous")} - {None}:
        raise CheckpointError(f"{path.as_posix()} is damaged (its SHA-256 is not the one written with it)")


def load_checkpoint(model: Any, path: str | pathlib.Path) -> dict[str, Any]:
    """Restore a checkpoint into ``model`` (built with the same config); returns its ``extra``.

    Raises
    ------
    CheckpointError
        If the file is missing, damaged (:func:`check_checkpoint`) or unreadable,
        or was written by another model class or another config.
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise CheckpointError(f"no checkpoint at {path.as_posix()}")
    check_checkpoint(path)
    try:
        state = th.load(path, map_location=model.device, weights_only=False)
    except Exception as err:  # pickle and zip errors of many kinds
        raise CheckpointError(f"{path.as_posix()} is not a readable checkpoint ({type(err).__name__}: {err})") from None
    if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path.as_posix()} is not a checkpoint of this package")
    if state.get("format_version", 0) > CHECKPOINT_VERSION:
        raise CheckpointError(f"{path.as_posix()} has a newer checkpoint format; update the package")
    if state["model_class"] != type(model).__name__:
        raise CheckpointError(
            f"{path.as_posix()} was written by a {state['model_class']}, not a {type(model).__name__}"
        )
    if state["config"] != model.config:
        raise CheckpointError(
            f"{path.as_posix()} was written with another config: {state['config']} (this model: {model.config})"
        )
    model.policy.load_state_dict(state["policy"])
    model.policy.optimizer.load_state_dict(state["optimizer"])
    model.replay_buffer = state["replay_buffer"]
    model.set_env(state["env"], force_reset=False)
    for name, value in state["attributes"].items():
        setattr(model, name, value)
    model._explore_rng.bit_generator.state = state["explore_rng"]
    if state["action_space_rng"] is not None:
        model.action_space.seed(0)  # creates the generator, whose state is then replaced
        model.action_space.np_random.bit_generator.state = state["action_space_rng"]
    rng = state["global_rng"]
    np.random.set_state(rng["numpy"])
    random.setstate(rng["python"])
    th.set_rng_state(rng["torch"])
    if "cuda" in rng and th.cuda.is_available():
        th.cuda.set_rng_state_all(rng["cuda"])
    return state["extra"]


def remaining_timesteps(model: Any) -> int:
    """SB3 timesteps (transitions) left to the model's configured total: what ``learn`` resumes with."""
    return max(0, int(model.counters.total_timesteps) - int(model.num_timesteps))


__all__ = [
    "CheckpointError",
    "check_checkpoint",
    "StopTraining",
    "load_checkpoint",
    "remaining_timesteps",
    "save_checkpoint",
]
