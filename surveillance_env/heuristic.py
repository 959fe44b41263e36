"""A hand-written controller: fly to the nearest point of interest in view, then circle it.

It uses only what a drone observes (its camera image and its own bank angle),
so it runs as a decentralized policy through the same interface as a trained
model, and is the "hand-written" baseline row of every table.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from surveillance_env.aircraft import Aircraft, AircraftParams


class HeuristicPolicy:
    """Steer towards the nearest active pixel of the camera image; circle when over it.

    For each drone: find the innermost range ring that shows an active cell and,
    on that ring, the active azimuth closest to straight ahead. If that ring is
    nearer than ``orbit_radius_m``, hold the maximum bank (a tight
    counter-clockwise circle over the point of interest); otherwise bank
    proportionally to the bearing (``gain`` bank per bearing, clipped at the
    limit). With nothing in view, hold ``search_bank_fraction`` of the limit
    (a wide search circle). The chosen bank is reached with the two actions
    (0: +5 deg, 1: -5 deg; a positive bank turns left).

    Two interfaces: :meth:`predict`, Stable-Baselines3's, on batched arrays
    (``{"image": (B, 1, rings, azimuths), "features": (B, F)}`` -> actions (B,)),
    as :meth:`SurveillanceEnv.step_swarm` and the VecEnv adapter use them; and
    calling the policy on PettingZoo's per-agent dict, as
    :meth:`SurveillanceEnv.reset` and :meth:`SurveillanceEnv.step` return it
    (``{agent: {"image", "features"}}`` -> ``{agent: action}``).

    Parameters
    ----------
    aircraft : AircraftParams
        Must match the environment's (camera geometry, bank limit).
    orbit_radius_m : float
        Start circling when the nearest active cell in view is this close.
    gain : float
        Bank angle per unit bearing (rad/rad) when flying towards a target.
    search_bank_fraction : float
        Bank (fraction of the limit) flown when nothing is in view.

    Examples
    --------
    Batched arrays (nothing in view, wings level: bank up, towards the search circle):

    >>> import numpy as np
    >>> pol = HeuristicPolicy()
    >>> obs = {"image": np.zeros((1, 1, 30, 40), np.uint8), "features": np.zeros((1, 1), np.float32)}
    >>> pol.predict(obs)[0]
    array([0])

    A PettingZoo loop:

    >>> from surveillance_env import SurveillanceEnv
    >>> env = SurveillanceEnv("wildfire", n_drones=2, episode_steps=100)
    >>> observations, infos = env.reset(seed=0)
    >>> actions = pol(observations)
    >>> actions.keys() == observations.keys(), set(actions.values()) <= {0, 1}
    (True, True)
    >>> while env.agents:
    ...     observations, rewards, terminations, truncations, infos = env.step(pol(observations))
    >>> env.world.steps
    100
    """

    def __init__(
        self,
        aircraft: AircraftParams | None = None,
        orbit_radius_m: float = 40.0,
        gain: float = 1.5,
        search_bank_fraction: float = 0.5,
    ) -> None:
        ac = Aircraft(aircraft)
        self.ranges_m = ac.ranges_m
        self.max_bank_rad = ac.max_bank_rad
        az = ac.azimuths_rad
        self.bearings = np.where(az > math.pi, az - 2 * math.pi, az)
        self.orbit_radius_m = orbit_radius_m
        self.gain = gain
        self.search_bank_fraction = search_bank_fraction

    def desired_bank(self, images: np.ndarray) -> np.ndarray:
        """Bank angle (rad) each drone should fly, from images of shape (B, 1, rings, azimuths)."""
        img = np.asarray(images)[:, 0].astype(bool)
        ring_has = img.any(axis=2)
        seen = ring_has.any(axis=1)
        ring = ring_has.argmax(axis=1)
        rows = img[np.arange(len(img)), ring]
        cost = np.where(rows, np.abs(self.bearings)[None, :], np.inf)
        col = cost.argmin(axis=1)
        bearing = self.bearings[col]
        bank = np.clip(self.gain * bearing, -self.max_bank_rad, self.max_bank_rad)
        bank = np.where(self.ranges_m[ring] < self.orbit_radius_m, self.max_bank_rad, bank)
        return np.where(seen, bank, self.search_bank_fraction * self.max_bank_rad)

    def __call__(self, observations: Mapping[str, Mapping[str, np.ndarray]]) -> dict[str, int]:
        """PettingZoo form: ``{agent: {"image", "features"}}`` -> ``{agent: action}`` (Python ints)."""
        agents = list(observations)
        if not agents:
            return {}
        try:
            batch = {
                "image": np.stack([observations[a]["image"] for a in agents]),
                "features": np.stack([np.asarray(observations[a]["features"]).ravel()[:1] for a in agents]),
            }
        except (KeyError, TypeError, IndexError):
            raise ValueError(
                "expected PettingZoo observations {agent: {'image': ..., 'features': ...}}, "
                f"got {type(observations).__name__} with keys {agents[:3]}"
            ) from None
        actions, _ = self.predict(batch)
        return dict(zip(agents, actions.tolist()))

    def predict(self, observation: Any, state=None, episode_start=None, deterministic: bool = True):
        """SB3-style: batched Dict observation -> (actions (B,), None).

        A single drone's observation (image of shape (1, rings, azimuths)) gives a
        single action; PettingZoo's per-agent dict gives ``({agent: action}, None)``.
        """
        if isinstance(observation, Mapping) and "image" not in observation:
            return self(observation), None
        images = np.asarray(observation["image"])
        if images.ndim == 3:
            images = images[None]
            single = True
        else:
            single = False
        bank = np.asarray(observation["features"]).reshape(len(images), -1)[:, 0] * self.max_bank_rad
        want = self.desired_bank(images)
        actions = np.where(bank < want - 1e-9, 0, 1)
        return (actions[0] if single else actions), None
