"""Swarms of fixed-wing drones watching wildfires and floods (PettingZoo environments).

Registered names: ``"wildfire-v0"`` and ``"flood-v0"`` (N given as ``n_drones``), and
``"wildfire-{N}drones-v0"`` / ``"flood-{N}drones-v0"``; build one with :func:`make`.
"""

from __future__ import annotations

import re
from typing import Any

from surveillance_env.aircraft import Aircraft, AircraftParams
from surveillance_env.env import TASKS, SurveillanceEnv
from surveillance_env.heuristic import HeuristicPolicy
from surveillance_env.rewards import RewardParams
from surveillance_env.vec_env import SwarmVecEnv
from surveillance_env.wildfire import WildfireParams, WildfireWorld
from surveillance_env.world import ActiveCellWorld, SwarmObservation, World

__version__ = "0.1.0"

_NAME = re.compile(r"^(?P<task>wildfire|flood)(-(?P<n>\d+)drones)?-v0$")


def registered_names() -> list[str]:
    """The environment names :func:`make` understands (N from 1 to 10 listed; any N works)."""
    names = [f"{t}-v0" for t in TASKS]
    names += [f"{t}-{n}drones-v0" for t in TASKS for n in range(1, 11)]
    return names


def make(name: str, **kwargs: Any) -> SurveillanceEnv:
    """Build a registered environment, e.g. ``make("wildfire-2drones-v0")``."""
    m = _NAME.match(name)
    if m is None:
        raise ValueError(f"unknown environment {name!r}; examples: {', '.join(registered_names()[:4])}")
    if m.group("n") is not None:
        if "n_drones" in kwargs:
            raise ValueError(f"{name!r} already fixes n_drones")
        kwargs["n_drones"] = int(m.group("n"))
    return SurveillanceEnv(m.group("task"), **kwargs)


def __getattr__(name: str):
    # the flood model imports Landlab, which takes a second: load it on first use
    if name in ("FloodWorld", "FloodParams"):
        from surveillance_env import flood

        return getattr(flood, name)
    raise AttributeError(name)


__all__ = [
    "ActiveCellWorld", "Aircraft", "AircraftParams", "FloodParams", "FloodWorld", "HeuristicPolicy",
    "RewardParams", "SurveillanceEnv", "SwarmObservation", "SwarmVecEnv", "WildfireParams",
    "WildfireWorld", "World", "make", "registered_names",
]
