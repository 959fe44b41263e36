"""Coverage: the share of the points of interest that the swarm's cameras have in view.

:func:`coverage` measures one state of a world: the fraction of its active
cells whose centre lies inside the camera footprint of at least one drone.
The footprint of a drone at position p with heading h is the set of ground
points q with

- ``|q - p| <= camera_max_range_m`` (the outermost range ring), and,
- when ``camera_fov_deg`` F is below 360, a bearing of q from p within
  +-F/2 of h (both edges included; the drone's own position counts as seen).

It is the region the polar image samples (:class:`~surveillance_env.aircraft.AircraftParams`),
taken as a solid disk or sector: a cell between two sample points counts as
covered. With no active cell the coverage is undefined (NaN).

:class:`CoverageMeter` is a :func:`~surveillance_env.rollout.rollout` hook that
averages it over the episodes of a rollout (what
:func:`experiments.validate.validate_policy` reports with ``coverage=True``).

Examples
--------
>>> import numpy as np
>>> from surveillance_env import SurveillanceEnv
>>> env = SurveillanceEnv("wildfire", n_drones=1)
>>> env.world.active = np.zeros((100, 100), dtype=bool)
>>> env.world.active[50, 50] = True  # the cell centred on (505 m, 505 m)
>>> env.world.positions = [[505.0, 505.0]]
>>> coverage(env.world)
1.0
>>> env.world.positions = [[505.0, 1000.0]]  # 495 m away: inside the 500 m rings
>>> coverage(env.world)
1.0
>>> env.world.positions = [[1000.0, 1000.0]]
>>> coverage(env.world)
0.0
"""

from __future__ import annotations

import math
import weakref
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from surveillance_env.world import ActiveCellWorld

if TYPE_CHECKING:
    from surveillance_env.env import SurveillanceEnv


class _ActiveCentres:
    """The centres of a world's active cells, for the map they were computed from."""

    __slots__ = ("key", "x", "y")

    def __init__(self, active: np.ndarray, cell_size_m: float) -> None:
        self.key = active.tobytes()
        rows, cols = np.nonzero(active)
        self.x = (cols + 0.5) * cell_size_m
        self.y = (rows + 0.5) * cell_size_m


# One entry per live world; it goes with the world.
_CENTRES: weakref.WeakKeyDictionary[ActiveCellWorld, _ActiveCentres] = weakref.WeakKeyDictionary()


def _active_centres(world: ActiveCellWorld) -> _ActiveCentres:
    # The map's bytes are the cache key. Tasks replace the map at every update, but tests
    # and users edit it in place (``world.active[r, c] = True``), which neither the array's
    # identity nor the step and update counters see. Comparing 10 kB (100 x 100 cells)
    # costs about 2 microseconds; finding the active cells again, about 75 (measured).
    active = world.active
    cached = _CENTRES.get(world)
    if cached is None or cached.key != active.tobytes():
        cached = _ActiveCentres(active, world.cell_size_m)
        _CENTRES[world] = cached
    return cached


def coverage(world: ActiveCellWorld, range_m: float | None = None) -> float:
    """Share of the active cells whose centre lies in some drone's camera footprint.

    Parameters
    ----------
    world : ActiveCellWorld
        The world of an environment (``env.world``), in any state.
    range_m : float, optional
        Radius of the footprint instead of ``camera_max_range_m``. With the
        thesis's 500 m camera two drones over a wildfire see every burning
        cell almost all the time; a smaller radius, e.g. 100 m (the inner 17
        of the 30 range rings, where the image samples the ground densely),
        measures how closely the swarm watches the fire.

    Returns
    -------
    float
        In [0, 1]; NaN when no cell is active. The footprint is defined in the
        module's docstring (range <= ``camera_max_range_m``, and bearing within
        +-``camera_fov_deg`` / 2 of the heading below 360 degrees).

    Notes
    -----
    Vectorised over drones x active cells; the active cells' centres are cached
    per world and found again only when the map changes. Measured (CPU time,
    best of 20) on a wildfire world mid-episode (seed 0, step 2500 of the
    heuristic, 307 burning cells) on a CPU core shared with other jobs, where
    ``np.add`` on 300 floats took 1.2 microseconds (a few times an idle
    core's): 23 microseconds per call for N = 2 and 43 for N = 10 with the
    360-degree camera, 44 and 82 with a 90-degree field of view. The first
    call after the map changed (once every ``update_every`` = 25 steps) adds
    about 75.
    """
    if not isinstance(world, ActiveCellWorld):
        raise TypeError(f"coverage needs an ActiveCellWorld (env.world), got {type(world).__name__}")
    centres = _active_centres(world)
    n_active = centres.x.size
    if n_active == 0:
        return math.nan
    p = world.aircraft.params
    radius = p.camera_max_range_m if range_m is None else _check_range(range_m)
    state = world.state
    dx = centres.x - state[:, 0:1]  # (N, M): drone -> cell
    dy = centres.y - state[:, 1:2]
    d2 = dx * dx + dy * dy
    seen = d2 <= radius * radius
    if p.camera_fov_deg < 360.0:
        # bearing within +-F/2 <=> cos(bearing) >= cos(F/2), with cos(bearing) = (d . u_h) / |d|;
        # monotonic for bearings in [0, pi], so it holds for F above 180 degrees too
        # cos and sin from the C library, drone by drone: NumPy's vectorised cos / sin differ
        # in the last bit between CPUs (SIMD on some, libm on others), and a cell exactly at the
        # sector's edge would then count on one machine and not on another
        cos_h = np.array([[math.cos(h)] for h in state[:, 2]])
        sin_h = np.array([[math.sin(h)] for h in state[:, 2]])
        along = dx * cos_h + dy * sin_h
        seen &= along >= math.cos(math.radians(0.5 * p.camera_fov_deg)) * np.sqrt(d2)
    return int(np.count_nonzero(seen.any(axis=0))) / n_active


class _Batch:
    """The active cells' centres of E worlds in one array, and one compiled count of the seen ones per step.

    A world's centres are found again when its map is replaced or its cells were
    updated (``n_updates``): :class:`CoverageMeter` follows worlds that a
    rollout steps, whose tasks replace the map at every update.
    """

    def __init__(self, worlds: Sequence[ActiveCellWorld], range_m: float | None) -> None:
        from numba.typed import List

        for w in worlds:
            if not isinstance(w, ActiveCellWorld):
                raise TypeError(f"coverage needs an ActiveCellWorld (env.world), got {type(w).__name__}")
        self.worlds = list(worlds)
        self._keys: list[tuple[np.ndarray, int] | None] = [None] * len(worlds)
        self._centres: list[_ActiveCentres | None] = [None] * len(worlds)
        self._states = List([w.state for w in worlds])
        self._x = self._y = np.zeros(0)
        self._offsets = np.zeros(len(worlds) + 1, dtype=np.int64)
        self._seen = np.zeros(len(worlds), dtype=np.int64)
        radius, cos_half = [], []
        for w in worlds:
            p = w.aircraft.params
            r = p.camera_max_range_m if range_m is None else range_m
            radius.append(r * r)
            # the sector test of coverage(), or none for a full circle
            cos_half.append(math.cos(math.radians(0.5 * p.camera_fov_deg)) if p.camera_fov_deg < 360.0 else math.nan)
        self._radius2 = np.array(radius)
        self._sector = not all(math.isnan(c) for c in cos_half)
        self._cos_half_arr = np.array(cos_half)
        n = max((w.n_drones for w in worlds), default=0)
        self._cos_h = np.zeros((len(worlds), n))
        self._sin_h = np.zeros((len(worlds), n))

    def count(self, worlds: Sequence[ActiveCellWorld]) -> tuple[np.ndarray, np.ndarray]:
        """The seen active cells and the active cells of every world now, (E,) int each."""
        if len(worlds) != len(self.worlds) or any(a is not b for a, b in zip(worlds, self.worlds)):
            raise ValueError("CoverageMeter follows the environments it saw at step 0")
        stale = False
        for e, w in enumerate(worlds):
            key = self._keys[e]
            if key is None or key[0] is not w.active or key[1] != w.n_updates:
                self._keys[e] = (w.active, w.n_updates)
                self._centres[e] = _ActiveCentres(w.active, w.cell_size_m)
                stale = True
        if stale:
            centres = self._centres
            self._x = np.concatenate([c.x for c in centres])  # type: ignore[union-attr]
            self._y = np.concatenate([c.y for c in centres])  # type: ignore[union-attr]
            self._offsets[1:] = np.cumsum([c.x.size for c in centres])  # type: ignore[union-attr]
        if self._sector:  # cos and sin of the headings from the C library, as coverage() takes them
            for e, w in enumerate(worlds):
                for i, h in enumerate(w.state[:, 2].tolist()):
                    self._cos_h[e, i], self._sin_h[e, i] = math.cos(h), math.sin(h)
        _count_seen(
            self._x, self._y, self._offsets, self._states, self._radius2, self._cos_half_arr, self._cos_h, self._sin_h,
            self._seen,
        )  # fmt: skip
        return self._seen, np.diff(self._offsets)


@njit(cache=True)
def _count_seen(x, y, offsets, states, radius2, cos_half, cos_h, sin_h, out):
    """For each world e, how many of its active cells' centres (``x``, ``y`` from ``offsets[e]`` to
    ``offsets[e + 1]``) some drone of ``states[e]`` sees: :func:`coverage`'s tests, in its arithmetic."""
    for e in range(len(states)):
        state = states[e]
        sector = not math.isnan(cos_half[e])
        count = 0
        for m in range(offsets[e], offsets[e + 1]):
            for i in range(state.shape[0]):
                dx = x[m] - state[i, 0]
                dy = y[m] - state[i, 1]
                d2 = dx * dx + dy * dy
                if d2 <= radius2[e] and (
                    not sector or dx * cos_h[e, i] + dy * sin_h[e, i] >= cos_half[e] * math.sqrt(d2)
                ):
                    count += 1
                    break
        out[e] = count


def _check_range(range_m: float) -> float:
    if isinstance(range_m, bool) or not isinstance(range_m, (int, float, np.integer, np.floating)):
        raise ValueError(f"range_m must be a positive number or None, got {range_m!r}")
    if not 0 < range_m < math.inf:
        raise ValueError(f"range_m must be a positive number or None, got {range_m!r}")
    return float(range_m)


class CoverageMeter:
    """A rollout hook: the mean :func:`coverage` of every episode of a rollout.

    Per environment of the rollout it averages ``coverage(env.world)`` over
    the steps t = 1..T of the episode at which at least one cell is active.
    Step 0 (the state right after the reset, before any action) is left out:
    the coverage measures where the policy flew the drones, not where they
    were dropped. A step with no active cell has no coverage and is skipped.

    ``range_m`` is passed to :func:`coverage` (None: the camera's range).
    One meter follows one rollout at a time: the call with step 0 (after the
    reset) starts it afresh for the rollout's environments. It counts the seen
    cells of every environment in one compiled call per step, in the
    arithmetic of :func:`coverage` (the same values bit for bit): about 2
    microseconds of CPU per step and episode with 2 drones and 100 episodes in
    lockstep (measured).

    Examples
    --------
    >>> from surveillance_env import HeuristicPolicy, SurveillanceEnv
    >>> from surveillance_env.rollout import rollout
    >>> envs = [SurveillanceEnv("wildfire", n_drones=2, episode_steps=50) for _ in range(3)]
    >>> meter = CoverageMeter()
    >>> _ = rollout(envs, HeuristicPolicy(), seeds=[0, 1, 2], hooks=[meter])
    >>> meter.values().shape, bool(((meter.values() >= 0) & (meter.values() <= 1)).all())
    ((3,), True)
    >>> meter.counts.tolist()  # a fire burns at every step of these episodes
    [50, 50, 50]
    """

    def __init__(self, range_m: float | None = None) -> None:
        #: Footprint radius passed to :func:`coverage` (None: the camera's range).
        self.range_m = None if range_m is None else _check_range(range_m)
        self._sums = np.zeros(0)
        self._counts = np.zeros(0, dtype=np.int64)
        self._batch: _Batch | None = None

    def __call__(self, step: int, envs: Sequence[SurveillanceEnv], last: bool) -> None:
        if step == 0:
            self._sums = np.zeros(len(envs))
            self._counts = np.zeros(len(envs), dtype=np.int64)
            self._batch = _Batch([env.world for env in envs], self.range_m)
            return
        if len(envs) != len(self._sums):
            raise ValueError(
                f"CoverageMeter got {len(envs)} environments at step {step} but {len(self._sums)} at step 0 "
                "(pass it to rollout's hooks, which call it after the reset)"
            )
        seen, n_active = self._batch.count([env.world for env in envs])
        for e in np.flatnonzero(n_active):  # coverage(env.world, range_m) of each, where it is defined
            self._sums[e] += int(seen[e]) / int(n_active[e])
            self._counts[e] += 1

    @property
    def counts(self) -> np.ndarray:
        """Steps averaged per episode, (E,) int: those of 1..T with an active cell."""
        return self._counts.copy()

    def values(self) -> np.ndarray:
        """The mean coverage of every episode, (E,) float; NaN for one without an active cell."""
        out = np.full(len(self._sums), math.nan)
        np.divide(self._sums, self._counts, out=out, where=self._counts > 0)
        return out


__all__ = ["CoverageMeter", "coverage"]
