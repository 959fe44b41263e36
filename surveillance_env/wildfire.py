"""Wildfire spread (SPEC section 5): a stochastic cellular model after Julian & Kochenderfer (2019)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from surveillance_env import _kernels
from surveillance_env._validation import integer, positive, real, validate_fields
from surveillance_env.aircraft import AircraftParams
from surveillance_env.rewards import RewardParams
from surveillance_env.world import ActiveCellWorld


@dataclass(frozen=True)
class WildfireParams:
    """Parameters of the wildfire task.

    Attributes
    ----------
    n_cells : int
        Grid of n_cells x n_cells cells (100).
    cell_size_m : float
        Cell side, in m (10 m: a 1 km square).
    update_every : int
        Steps between fire updates (25 steps = 2.5 s).
    episode_steps : int
        Steps per episode (5000 = 500 s).
    fuel_min, fuel_max : int
        Initial fuel per cell, integers uniform in [fuel_min, fuel_max] (reference code: 15..19;
        the thesis text says U(15, 20)); 1 <= fuel_min <= fuel_max <= 32767 (stored as int16).
        One unit burns per update.
    ignition_weight : float
        w, in [0, 1): a burning cell at distance d (cells) ignites a cell with probability w / d^2.
    window : int
        Side of the square neighbourhood (cells, odd, at most 2 n_cells - 1) that can ignite a
        cell (5: d up to 2.83).
    ignition_size : int
        Side of the burning square placed at the centre at the start (3; at most n_cells).
    spinup_updates : int
        Fire updates run before the drones appear (20 = 50 s; an integer >= 0).
    """

    n_cells: int = 100
    cell_size_m: float = 10.0
    update_every: int = 25
    episode_steps: int = 5000
    fuel_min: int = 15
    fuel_max: int = 19
    ignition_weight: float = 0.02
    window: int = 5
    ignition_size: int = 3
    spinup_updates: int = 20

    def __post_init__(self) -> None:
        fuel = integer(1, np.iinfo(np.int16).max)
        validate_fields(
            self,
            {
                "n_cells": integer(1),
                "cell_size_m": positive(),
                "update_every": integer(1),
                "episode_steps": integer(1),
                "fuel_min": fuel,
                "fuel_max": fuel,
                "ignition_weight": real(0.0, 1.0, high_open=True),
                "window": integer(1),
                "ignition_size": integer(1),
                "spinup_updates": integer(0),
            },
        )
        if self.fuel_max < self.fuel_min:
            raise ValueError(f"fuel_max ({self.fuel_max}) must be >= fuel_min ({self.fuel_min})")
        if self.window % 2 != 1 or self.window > 2 * self.n_cells - 1:
            raise ValueError(
                f"window must be odd and at most 2 * n_cells - 1 = {2 * self.n_cells - 1}, got {self.window}"
            )
        if self.ignition_size > self.n_cells:
            raise ValueError(f"ignition_size must be at most n_cells = {self.n_cells}, got {self.ignition_size}")


def ignition_log_kernel(window: int, weight: float) -> np.ndarray:
    """log(1 - w d^-2) over a window x window neighbourhood, 0 at the centre."""
    h = window // 2
    dy, dx = np.mgrid[-h : h + 1, -h : h + 1].astype(float)
    d2 = dy**2 + dx**2
    d2[h, h] = np.inf  # a cell does not ignite itself
    k = np.log1p(-weight / d2)
    return k


class WildfireWorld(ActiveCellWorld):
    """A spreading wildfire on a fuel map; active cells are the burning ones.

    Each update, in this order: burning cells lose one unit of fuel (not
    below 0); every cell ignites with probability
    ``p(s) = 1 - prod_{s' burning, s' != s, in the window} (1 - w / d(s, s')^2)``
    (one correlation of the burning map with ``log(1 - w d^-2)``); a cell burns
    after the update if it burned or ignited and still has fuel.

    Attributes
    ----------
    fuel : ndarray (n, n) int
        Remaining fuel per cell.
    active : ndarray (n, n) bool
        Burning cells.
    """

    def __init__(
        self,
        n_drones: int,
        params: WildfireParams | None = None,
        aircraft: AircraftParams | None = None,
        rewards: RewardParams | None = None,
    ) -> None:
        self.params = p = params or WildfireParams()
        super().__init__(n_drones, p.n_cells, p.cell_size_m, p.update_every, p.episode_steps, aircraft, rewards)
        self._log_kernel = ignition_log_kernel(p.window, p.ignition_weight)
        self.fuel = np.zeros((p.n_cells, p.n_cells), dtype=np.int16)
        self._log_keep = np.zeros((p.n_cells, p.n_cells))
        self.initial_fuel = self.fuel.copy()

    def reset_cells(self, rng: np.random.Generator) -> None:
        p = self.params
        self.fuel = rng.integers(p.fuel_min, p.fuel_max + 1, size=(p.n_cells, p.n_cells)).astype(np.int16)
        self.initial_fuel = self.fuel.copy()
        self.active = np.zeros((p.n_cells, p.n_cells), dtype=bool)
        lo = p.n_cells // 2 - p.ignition_size // 2
        self.active[lo : lo + p.ignition_size, lo : lo + p.ignition_size] = True
        for _ in range(p.spinup_updates):
            self.update_cells()

    def ignition_probability(self) -> np.ndarray:
        """p(s) for every cell given the current burning map (reference: one scipy correlation)."""
        log_keep = ndimage.correlate(self.active.astype(np.float64), self._log_kernel, mode="constant")
        return -np.expm1(log_keep)

    def update_cells(self) -> None:
        # Only cells with a burning neighbour can ignite; one uniform draw each, in row-major order.
        n_candidates = _kernels.fire_log_keep(self.active.view(np.uint8), self._log_kernel, self._log_keep)
        uniforms = self._cells_rng.random(n_candidates)
        active = self.active.copy()  # a fresh array, so that earlier references keep their state
        _kernels.fire_advance(active.view(np.uint8), self.fuel, self._log_keep, uniforms)
        self.active = active

    @property
    def burned(self) -> np.ndarray:
        """Cells that burned out (no fuel left)."""
        return self.fuel == 0
