"""Reward terms r1..r4 of SPEC section 4 and the maps that make them cheap.

The map-dependent terms (r1: distance to the nearest active cell, r2: inactive
cells around the drone) change only when the cells update, so they are
precomputed as two maps at each cell update; a step then reads one value of
each map per drone (see ``surveillance_env._kernels.observe``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from surveillance_env import _kernels
from surveillance_env._validation import non_negative, positive, require_positive, validate_fields

REWARD_SCHEMES = ("independent", "team", "team_sum")


@dataclass(frozen=True)
class RewardParams:
    """Weights and scales of the four reward terms (thesis / Julian & Kochenderfer 2019).

    Attributes
    ----------
    lambda_distance, lambda_inactive, lambda_bank, lambda_proximity : float
        lambda1..lambda4 (finite, >= 0): weights of r1 (distance to the nearest
        active cell), r2 (inactive cells near the drone), r3 (bank angle) and
        r4 (closeness to the other drones).
    distance_scale_m : float
        r1 divides the distance by this (1000 m).
    inactive_radius_cells : float
        r0: radius, in cells, of the disk counted by r2; at most the map's
        diagonal in cells (checked when a world is built: a larger disk covers
        the whole map from every cell).
    proximity_scale_m : float
        c: length scale, in m, of r4's exp(-rho / c).
    """

    lambda_distance: float = 1.0
    lambda_inactive: float = 0.2
    lambda_bank: float = 0.05
    lambda_proximity: float = 0.01
    distance_scale_m: float = 1000.0
    inactive_radius_cells: float = 5.0
    proximity_scale_m: float = 20.0

    def __post_init__(self) -> None:
        validate_fields(
            self,
            {
                "lambda_distance": non_negative(),
                "lambda_inactive": non_negative(),
                "lambda_bank": non_negative(),
                "lambda_proximity": non_negative(),
                "distance_scale_m": positive(),
                "inactive_radius_cells": positive(),
                "proximity_scale_m": positive(),
            },
        )

    @property
    def lambdas(self) -> np.ndarray:
        return np.array([self.lambda_distance, self.lambda_inactive, self.lambda_bank, self.lambda_proximity])

    @property
    def disk_area_cells(self) -> float:
        """pi * r0^2, the normaliser of r2."""
        return math.pi * self.inactive_radius_cells**2


def disk_offsets(radius_cells: float) -> np.ndarray:
    """Integer offsets (dy, dx) with dy^2 + dx^2 <= radius^2, shape (M, 2)."""
    r = int(math.floor(radius_cells))
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    keep = dy**2 + dx**2 <= radius_cells**2
    return np.stack([dy[keep], dx[keep]], axis=1)


class RewardMaps:
    """Precomputes, for a boolean map of active cells, the per-cell inputs of r1 and r2.

    ``distance_m[row, col]``: distance in m from that cell to the nearest active
    cell (0 on active cells; the map diagonal when no cell is active).
    ``inactive_count[row, col]``: inactive cells of the map within r0 of it
    (cells off the map do not count).

    What the compiled step reads is one (2, H, W) array, ``stacked``: the
    squared distance in cells from each cell to the nearest active cell of its
    own column (``2**40`` where the column has none), from which the step takes
    a drone's exact distance as the least of W sums along its row, and the
    inactive counts. :meth:`reset` computes both from scratch; :meth:`update`
    redoes the column distances (two sweeps of the map) and changes the counts
    only around the cells that changed since the last call. ``distance_m`` is
    the whole exact transform, computed when asked for.
    """

    def __init__(self, shape: tuple[int, int], cell_size_m: float, params: RewardParams) -> None:
        # beyond the diagonal every disk holds the whole map; the bound also keeps the disk's
        # tables small (a radius of 1e6 cells would not fit in memory)
        require_positive(
            params.inactive_radius_cells,
            "inactive_radius_cells",
            math.hypot(*shape),
            note=" (the map's diagonal in cells)",
        )
        self.shape = shape
        self.cell_size_m = cell_size_m
        self.params = params
        r = int(math.floor(params.inactive_radius_cells))
        offs = disk_offsets(params.inactive_radius_cells)
        self._half_widths = np.array([offs[offs[:, 0] == dy, 1].max() for dy in range(-r, r + 1)], dtype=np.int64)
        self.diagonal_m = math.hypot(shape[0], shape[1]) * cell_size_m
        self._on_map = self._disk_sum(np.ones(shape, dtype=np.uint8))
        self.stacked = np.empty((2, *shape))
        self._previous = np.zeros(shape, dtype=np.uint8)
        self.reset(np.zeros(shape, dtype=bool))

    @property
    def distance_m(self) -> np.ndarray:
        """Distance (m) from every cell to the nearest active cell (a new array)."""
        out = np.empty(self.shape)
        if self._previous.any():
            _kernels.distance_to_active(self._previous, self.cell_size_m, out)
        else:
            out.fill(self.diagonal_m)
        return out

    @property
    def inactive_count(self) -> np.ndarray:
        return self.stacked[1]

    def _disk_sum(self, values: np.ndarray) -> np.ndarray:
        """Sum of ``values`` over the disk around every cell, zero outside the map."""
        out = np.empty(self.shape, dtype=np.int32)
        _kernels.disk_sum(values, self._half_widths, out)
        return out

    def _update_distance(self, act: np.ndarray) -> None:
        # no active cell: every column reads 2**40 and the step uses the diagonal
        _kernels.column_sq_distance(act, self.stacked[0])

    def reset(self, active: np.ndarray) -> None:
        """Compute both maps from scratch for the boolean map ``active``."""
        act = np.ascontiguousarray(active).view(np.uint8)
        self._update_distance(act)
        self.stacked[1] = self._on_map - self._disk_sum(act)
        self._previous = act.copy()

    def update(self, active: np.ndarray) -> None:
        """Bring both maps up to date with a new boolean map ``active``."""
        act = np.ascontiguousarray(active).view(np.uint8)
        self._update_distance(act)
        # inactive count = on-map count - active count: subtract the change of active cells
        _kernels.disk_update_inactive(self._previous, act, self._half_widths, self.stacked[1])
        self._previous = act.copy()


def reward_terms_reference(
    positions: np.ndarray,
    banks: np.ndarray,
    active: np.ndarray,
    cell_size_m: float,
    max_bank_rad: float,
    params: RewardParams,
) -> np.ndarray:
    """Brute-force r1..r4 (shape (N, 4)) straight from the definitions; for tests."""
    n_rows, n_cols = active.shape
    rows, cols = np.nonzero(active)
    out = np.zeros((len(positions), 4))
    diag = math.hypot(n_rows, n_cols) * cell_size_m
    for i, (x, y) in enumerate(positions):
        cx = min(max(int(x // cell_size_m), 0), n_cols - 1)
        cy = min(max(int(y // cell_size_m), 0), n_rows - 1)
        if len(rows):
            d = np.sqrt((rows - cy) ** 2 + (cols - cx) ** 2).min() * cell_size_m
        else:
            d = diag
        out[i, 0] = -params.lambda_distance * d / params.distance_scale_m
        count = 0
        for r in range(n_rows):
            for c in range(n_cols):
                if (r - cy) ** 2 + (c - cx) ** 2 <= params.inactive_radius_cells**2 and not active[r, c]:
                    count += 1
        out[i, 1] = -params.lambda_inactive * count / params.disk_area_cells
        out[i, 2] = -params.lambda_bank * (banks[i] / max_bank_rad) ** 2
        rho = np.hypot(*(positions - positions[i]).T)
        out[i, 3] = -params.lambda_proximity * np.exp(-np.delete(rho, i) / params.proximity_scale_m).sum()
    return out


def combine(terms: np.ndarray, scheme: str) -> np.ndarray:
    """Per-drone rewards (N,) from per-drone terms (N, 4) under a reward scheme.

    ``independent``: each drone its own sum of terms; ``team``: every drone the
    mean over drones; ``team_sum``: every drone the sum over drones.
    """
    own = np.add.reduce(terms, axis=1)  # terms.sum(axis=1) without its Python layers: once per step
    if scheme == "independent":
        return own
    if scheme == "team":
        return np.full_like(own, own.mean())
    if scheme == "team_sum":
        return np.full_like(own, own.sum())
    raise ValueError(f"unknown reward_scheme {scheme!r}; choose one of {', '.join(REWARD_SCHEMES)}")
