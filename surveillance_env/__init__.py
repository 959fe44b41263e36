"""Swarms of fixed-wing drones watching wildfires and floods (PettingZoo environments).

Registered names: ``"wildfire-v0"`` and ``"flood-v0"`` (N given as ``n_drones``), and
``"wildfire-1drone-v0"``, ``"wildfire-{N}drones-v0"`` for N >= 2 (likewise ``"flood-..."``);
build one with :func:`make`.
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

_NAME = re.compile(r"^(?P<task>[a-z]+)(-(?P<n>[1-9]\d*)(?P<noun>drones?))?-v0$")


def env_name(task: str, n_drones: int | None = None) -> str:
    """The registered name of ``task`` with N drones: ``"wildfire-1drone-v0"``, ``"flood-3drones-v0"``.

    Without ``n_drones``, the name that takes N as a keyword (``"wildfire-v0"``).
    """
    if n_drones is None:
        return f"{task}-v0"
    return f"{task}-{n_drones}drone{'' if n_drones == 1 else 's'}-v0"


def registered_names() -> list[str]:
    """The environment names :func:`make` understands (N from 1 to 10 listed; any N >= 1 works)."""
    return [env_name(t) for t in TASKS] + [env_name(t, n) for t in TASKS for n in range(1, 11)]


def make(name: str, **kwargs: Any) -> SurveillanceEnv:
    """Build a registered environment, e.g. ``make("wildfire-2drones-v0")``.

    Examples
    --------
    >>> make("flood-1drone-v0").n_drones
    1
    >>> make("wildfire-v0", n_drones=3).possible_agents
    ['drone_0', 'drone_1', 'drone_2']
    """
    m = _NAME.match(name) if isinstance(name, str) else None
    hint = ""
    valid = m is not None and m.group("task") in TASKS
    if valid and m.group("n") is not None:
        expected = env_name(m.group("task"), int(m.group("n")))  # "1drone", "2drones", ...
        valid = name == expected
        hint = f"did you mean {expected!r}? "
    if not valid:
        raise ValueError(
            f"unknown environment {name!r}; {hint}registered: {', '.join(registered_names())} "
            "(and '<task>-<N>drones-v0' for any N > 10)"
        )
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
    "ActiveCellWorld",
    "Aircraft",
    "AircraftParams",
    "FloodParams",
    "FloodWorld",
    "HeuristicPolicy",
    "RewardParams",
    "SurveillanceEnv",
    "SwarmObservation",
    "SwarmVecEnv",
    "WildfireParams",
    "WildfireWorld",
    "World",
    "env_name",
    "make",
    "registered_names",
]
