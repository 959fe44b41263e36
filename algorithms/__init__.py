"""Multi-agent deep RL for drone swarms on Stable-Baselines3.

The layout mirrors SB3: :mod:`algorithms.madqn` (parameter-shared Double DQN),
:mod:`algorithms.drqn` (its recurrent variant), :mod:`algorithms.policies`
(the networks), :mod:`algorithms.buffers` (episode replay for the DRQN),
:mod:`algorithms.units` (swarm steps versus SB3's counters),
:mod:`algorithms.serialization` (model files that load without unpickling
code), :mod:`algorithms.export` (ONNX export and an onboard runner),
:mod:`algorithms.callbacks` (a progress bar in swarm steps) and
:mod:`algorithms.testing.envs` (small tasks with the swarm's spaces, for tests).

``import algorithms`` stays light: the ONNX and DRQN modules load on first use
of their names.
"""

from __future__ import annotations

import importlib
from typing import Any

from algorithms.madqn import MultiAgentDQN, SwarmDQNConfig
from algorithms.policies import HEAD_SIZES, ImageFeatureExtractor, SwarmDQNPolicy
from algorithms.serialization import ModelFileError
from algorithms.units import SB3Counters, SwarmShape, to_sb3_counters

# name -> module that defines it, imported on first access.
_LAZY = {
    "DRQN": "algorithms.drqn",
    "export_onnx": "algorithms.export",
    "OnboardPolicy": "algorithms.export",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'algorithms' has no attribute {name!r}")


__all__ = [
    "HEAD_SIZES",
    "ImageFeatureExtractor",
    "ModelFileError",
    "MultiAgentDQN",
    "SB3Counters",
    "SwarmDQNConfig",
    "SwarmDQNPolicy",
    "SwarmShape",
    "to_sb3_counters",
    *_LAZY,
]
