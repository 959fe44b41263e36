"""Worlds: the swarm's state and dynamics, and the grid of cells it watches.

:class:`World` owns the drones' state arrays and advances them;
:class:`ActiveCellWorld` adds a square grid with a boolean map of active
cells (points of interest) updated every ``update_every`` steps. Tasks
(:class:`~surveillance_env.wildfire.WildfireWorld`,
:class:`~surveillance_env.flood.FloodWorld`) subclass it and implement
:meth:`ActiveCellWorld.reset_cells` and :meth:`ActiveCellWorld.update_cells`.
"""

from __future__ import annotations

import copy
import math
import statistics
import time
from collections import OrderedDict
from typing import Any, NamedTuple

import numpy as np

from surveillance_env import _kernels
from surveillance_env._validation import require_int, require_positive
from surveillance_env.aircraft import Aircraft, AircraftParams
from surveillance_env.rewards import RewardMaps, RewardParams


class SwarmObservation(NamedTuple):
    """What every drone sees and earns after a step (arrays indexed by drone)."""

    images: np.ndarray  # (N, 1, rings, azimuths) uint8, 1 = point of interest
    features: np.ndarray  # (N, 1 + 4(N-1)) float32
    reward_terms: np.ndarray  # (N, 4) float64, r1..r4 of each drone
    reward_sums: np.ndarray  # (N,) float64, each drone's r1 + r2 + r3 + r4 (numpy's terms.sum(axis=1))


class _StateColumns:
    """Columns of a swarm's ``state`` array as an attribute that reads a view and assigns in place."""

    def __init__(self, columns: int | slice, doc: str) -> None:
        self.columns, self.__doc__ = columns, doc

    def __get__(self, swarm: Any, owner: type | None = None) -> Any:
        return self if swarm is None else swarm.state[:, self.columns]

    def __set__(self, swarm: Any, value: np.ndarray) -> None:
        swarm.state[:, self.columns] = value


class ThreadChooser:
    """Picks the one-thread or the threaded step kernel for a large swarm by timing both.

    Both kernels give the same values bit for bit, so the choice changes only the
    speed. Threads pay off when the machine has idle cores; when other processes
    keep every core busy, a threaded step waits for its second thread to be
    scheduled and can take 100 times longer. So every ``every`` plain steps the
    world flies ``probes`` steps, the two kernels alternately, and uses the one
    whose probes took less time at the median until the next round. A single
    step's time moves by up to 2x on a shared machine, and the two kernels differ
    by about 1.4x on two idle cores, so a round takes several probes of each.
    """

    def __init__(self, every: int = 1024, probes: int = 8) -> None:
        self.probes = require_int(probes, "probes", 2)
        if self.probes % 2:
            raise ValueError(f"probes must be even (both kernels take turns), got {probes}")
        self.every = require_int(every, "every", self.probes + 1)
        self.count = 0
        self.threaded = False
        self._times: tuple[list[float], list[float]] = ([], [])

    def next(self) -> tuple[bool, bool]:
        """(threaded, timed) for the next plain step."""
        phase = self.count % self.every
        self.count += 1
        if phase < self.probes:
            return bool(phase % 2), True
        return self.threaded, False

    def record(self, threaded: bool, seconds: float) -> None:
        """The time of a probe step; after the round's last probe, choose."""
        self._times[int(threaded)].append(seconds)
        if (self.count - 1) % self.every == self.probes - 1:
            one, threads = (statistics.median(t) if t else math.inf for t in self._times)
            self.threaded = threads < one
            self._times = ([], [])


class World:
    """The drones' state arrays and their kinematics (see :class:`Aircraft`).

    Attributes
    ----------
    positions : ndarray (N, 2)
        x, y in m, inside [0, size_m]^2.
    headings : ndarray (N,)
        Heading in rad, in [0, 2 pi), counter-clockwise from the x axis.
    banks : ndarray (N,)
        Bank angle in rad; a positive bank turns the drone left (counter-clockwise).
    """

    def __init__(self, n_drones: int, size_m: float, aircraft: AircraftParams | None = None) -> None:
        self.n_drones = require_int(n_drones, "n_drones", 1)
        self.size_m = require_positive(size_m, "size_m")
        self.aircraft = Aircraft(aircraft)
        p = self.aircraft.params
        if p.start_high_m > self.size_m:
            raise ValueError(f"start_high_m must be at most the map's side ({self.size_m:g} m), got {p.start_high_m}")
        self._turn_coef = p.gravity_mps2 / p.speed_mps * p.dt_s
        self._step_len = p.speed_mps * p.dt_s
        # one (N, 4) array (x, y, heading, bank): what the compiled step reads and writes
        self.state = np.zeros((self.n_drones, 4))
        self.consts = np.zeros(_kernels.N_CONSTS)
        c = self.consts
        c[_kernels.C_BANK_STEP] = self.aircraft.bank_step_rad
        c[_kernels.C_MAX_BANK] = self.aircraft.max_bank_rad
        c[_kernels.C_TURN_COEF] = self._turn_coef
        c[_kernels.C_STEP_LEN] = self._step_len
        c[_kernels.C_WORLD_SIZE] = self.size_m
        c[_kernels.C_CLAMP] = float(p.camera_clamp_to_edge)
        c[_kernels.C_FEATURE_RANGE] = p.feature_range_m

    positions = _StateColumns(slice(0, 2), "(N, 2) positions x, y, m (a view of ``state``; assignable)")
    headings = _StateColumns(2, "(N,) headings, rad (a view of ``state``; assignable)")
    banks = _StateColumns(3, "(N,) bank angles, rad (a view of ``state``; assignable)")

    def reset_drones(self, rng: np.random.Generator) -> None:
        """Uniform start positions in the start square, uniform headings, wings level."""
        p = self.aircraft.params
        self.positions = rng.uniform(p.start_low_m, p.start_high_m, size=(self.n_drones, 2))
        self.headings = rng.uniform(0.0, 2.0 * math.pi, size=self.n_drones)
        self.banks = 0.0

    def _actions(self, actions: np.ndarray) -> np.ndarray:
        actions = np.asarray(actions)
        if actions.shape != (self.n_drones,):
            raise ValueError(f"expected {self.n_drones} actions, got shape {actions.shape}")
        if actions.dtype.kind not in "iub":
            if not np.all(np.isin(actions, (0, 1))):
                raise ValueError(f"actions must be 0 or 1, got {actions.tolist()}")
            actions = actions.astype(np.int64)
        return actions

    def advance(self, actions: np.ndarray) -> None:
        """Move every drone one decision step; ``actions`` is an int array of 0/1 per drone."""
        actions = self._actions(actions)
        bad = _kernels.advance(self.state, actions, self.consts)
        if bad >= 0:
            raise ValueError(f"action of drone {bad} is {actions[bad].item()!r}; actions must be 0 or 1")


class CellReplay:
    """The maps of active cells of whole episodes, so that a world flies an episode again without its cell model.

    An :class:`ActiveCellWorld`'s cells draw only from the generator :meth:`~ActiveCellWorld.reset`
    spawns for them from the episode's seed, and the drones never act on them: the sequence of
    maps of an episode is a function of the world's kind, its parameters (``world.params``) and
    that seed. A world given a replay (``world.cell_replay = replay``) records the maps of an
    episode it flies to its last cell update, 8 cells a byte; when it is reset with the same key again
    it takes them from here and runs no cell model. :attr:`~ActiveCellWorld.active`,
    ``n_updates``, the reward maps and everything the drones observe are as without the replay,
    bit for bit (tested); the cell model's own state (``FloodWorld.depth``, the terrain,
    ``WildfireWorld.fuel``) is not made: code that reads it must not use a replay. A world that
    steps past the recorded maps runs its cell model from the episode's start to where it is,
    then on.

    Validation flies the same held-out seeds with every model (:func:`experiments.validate.validate_policy`
    keeps one replay per process): the flood's terrain, spin-up and overland flow are about a sixth
    of a flood model's validation.

    Parameters
    ----------
    max_bytes : int
        The packed maps kept, least recently used first out (a wildfire episode of the defaults:
        about 250 kB, a flood one about 130 kB).
    """

    def __init__(self, max_bytes: int = 256 << 20) -> None:
        self.max_bytes = require_int(max_bytes, "max_bytes", 0)
        self._episodes: OrderedDict[tuple, tuple[np.ndarray, ...]] = OrderedDict()
        self.bytes = 0
        self.hits = 0
        self.recorded = 0

    def __len__(self) -> int:
        return len(self._episodes)

    @staticmethod
    def key(world: ActiveCellWorld, cells_rng: np.random.Generator) -> tuple | None:
        """What identifies an episode's maps, or None where the cells' generator has no seed to name."""
        seq = getattr(cells_rng.bit_generator, "seed_seq", None)
        params = getattr(world, "params", None)
        if not isinstance(seq, np.random.SeedSequence) or params is None:
            return None
        return (
            type(world).__qualname__,
            repr(params),
            world.n_cells,
            world.update_every,
            world.episode_steps,
            type(cells_rng.bit_generator).__name__,
            repr(seq.entropy),
            tuple(seq.spawn_key),
            seq.pool_size,
        )

    def get(self, key: tuple) -> tuple[np.ndarray, ...] | None:
        maps = self._episodes.get(key)
        if maps is not None:
            self._episodes.move_to_end(key)
            self.hits += 1
        return maps

    def put(self, key: tuple, maps: tuple[np.ndarray, ...]) -> None:
        size = sum(m.nbytes for m in maps)
        if key in self._episodes or size > self.max_bytes:
            return
        self._episodes[key] = maps
        self.bytes += size
        self.recorded += 1
        while self.bytes > self.max_bytes:
            _, old = self._episodes.popitem(last=False)
            self.bytes -= sum(m.nbytes for m in old)


class ActiveCellWorld(World):
    """A :class:`World` over a square grid of cells with a boolean map of active cells.

    The map is indexed ``active[row, col]`` with row = floor(y / cell) and
    col = floor(x / cell) (origin at the lower-left corner, y up, as Landlab's
    ``RasterModelGrid`` orders its nodes). Every ``update_every`` steps (an
    integer step counter that restarts with the episode) :meth:`update_cells`
    advances the cell model and the reward maps are recomputed.

    Parameters
    ----------
    n_drones : int
        N, the swarm's size (>= 1).
    n_cells : int
        The grid has n_cells x n_cells cells.
    cell_size_m : float
        Side of a cell, in m.
    update_every : int
        Steps between cell updates.
    episode_steps : int
        Steps per episode (the time limit).
    aircraft : AircraftParams, optional
        The drones (the thesis's by default).
    rewards : RewardParams, optional
        Weights and scales of the reward terms (the thesis's by default).
    """

    def __init__(
        self,
        n_drones: int,
        n_cells: int = 100,
        cell_size_m: float = 10.0,
        update_every: int = 25,
        episode_steps: int = 5000,
        aircraft: AircraftParams | None = None,
        rewards: RewardParams | None = None,
    ) -> None:
        n_cells = require_int(n_cells, "n_cells", 1)
        cell_size_m = require_positive(cell_size_m, "cell_size_m")
        super().__init__(n_drones, n_cells * cell_size_m, aircraft)
        self.n_cells = n_cells
        self.cell_size_m = cell_size_m
        self.update_every = require_int(update_every, "update_every", 1)
        self.episode_steps = require_int(episode_steps, "episode_steps", 1)
        self.reward_params = rewards or RewardParams()
        self.active = np.zeros((self.n_cells, self.n_cells), dtype=bool)
        self.maps = RewardMaps(self.active.shape, self.cell_size_m, self.reward_params)
        self.steps = 0
        self.n_updates = 0  # cell updates since reset, spin-up excluded
        ac = self.aircraft
        self._azimuths = np.stack([np.cos(ac.azimuths_rad), np.sin(ac.azimuths_rad)])
        rp = self.reward_params
        c = self.consts
        c[_kernels.C_CELL_SIZE] = self.cell_size_m
        c[_kernels.C_LAMBDA : _kernels.C_LAMBDA + 4] = rp.lambdas
        c[_kernels.C_DIST_SCALE] = rp.distance_scale_m
        c[_kernels.C_DISK_AREA] = rp.disk_area_cells
        c[_kernels.C_PROX_SCALE] = rp.proximity_scale_m
        c[_kernels.C_DIAGONAL] = self.maps.diagonal_m
        self._cells_rng = np.random.default_rng()
        #: A :class:`CellReplay` to record episodes' maps in and fly them again from (None: the cell model, always).
        self.cell_replay: CellReplay | None = None
        self._replaying: tuple[np.ndarray, ...] | None = None  # the packed maps of this episode, from the replay
        self._recording: list[np.ndarray] | None = None
        self._cell_key: tuple | None = None
        self._cells_start: np.random.Generator | None = None  # the cells' generator as reset got it (replays)
        self.feature_size = 1 + 4 * (self.n_drones - 1)
        # Large swarms may split their drones over numba's threads (NUMBA_NUM_THREADS), with the
        # same values: None lets a ThreadChooser time both kernels, True / False force one.
        self.parallel: bool | None = None if self.n_drones >= _kernels.PARALLEL_MIN_DRONES else False
        self._chooser = ThreadChooser()
        self._obs_shapes = (
            (self.n_drones, *ac.image_shape),
            (self.n_drones, self.feature_size),
            (self.n_drones, 4),
            self.n_drones,
        )

    @property
    def active(self) -> np.ndarray:
        """The boolean map of active cells, (n, n) [row, col]."""
        return self._active

    @active.setter
    def active(self, value: np.ndarray) -> None:
        self._active = np.ascontiguousarray(value, dtype=bool)
        self._active_u8 = self._active.view(np.uint8)  # what the compiled step reads

    # -- to be provided by tasks -------------------------------------------------------------
    def reset_cells(self, rng: np.random.Generator) -> None:
        """Draw the initial cell state from ``rng`` and set :attr:`active`."""
        raise NotImplementedError

    def update_cells(self) -> None:
        """Advance the cell model by one update (randomness from ``self._cells_rng``)."""
        raise NotImplementedError

    # -- episode -----------------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> SwarmObservation:
        """Start an episode; every random draw comes from ``rng``."""
        cells_rng, drones_rng = rng.spawn(2)
        self._cells_rng = cells_rng
        self.steps = 0
        self.n_updates = 0
        replay = self.cell_replay
        key = None if replay is None else replay.key(self, cells_rng)
        self._cell_key, self._recording = key, None
        self._replaying = None if key is None or replay is None else replay.get(key)
        if self._replaying is not None:
            self._cells_start = copy.deepcopy(cells_rng)
            self.active = self._unpack(self._replaying[0])
        else:
            self.reset_cells(cells_rng)
            if key is not None:
                self._recording = [np.packbits(self.active)]
        self.maps.reset(self.active)
        self.reset_drones(drones_rng)
        return self.observe()

    def step(self, actions: np.ndarray, out: SwarmObservation | None = None) -> SwarmObservation:
        """Advance the drones, update the cells when due, then observe (into ``out``'s arrays if given:
        C-contiguous, of the shapes and dtypes of :class:`SwarmObservation`; they are returned)."""
        if (self.steps + 1) % self.update_every == 0:
            self.advance(actions)
            self.steps += 1
            self._next_cells()
            self.n_updates += 1
            self.maps.update(self.active)
            return self.observe(out)
        # the common case: one compiled call moves and observes the swarm
        if type(actions) is not np.ndarray or actions.dtype.kind not in "iub" or actions.shape != (self.n_drones,):
            actions = self._actions(actions)
        obs = self._empty_observation() if out is None else out
        threaded, timed = (self.parallel, False) if self.parallel is not None else self._chooser.next()
        if timed:
            t0 = time.perf_counter()
        bad = _kernels.step(self.state, actions, bool(threaded), *self._kernel_args(obs))
        if timed:
            self._chooser.record(threaded, time.perf_counter() - t0)
        if bad >= 0:
            raise ValueError(f"action of drone {bad} is {actions[bad].item()!r}; actions must be 0 or 1")
        self.steps += 1
        return obs

    def _next_cells(self) -> None:
        """The cells' next map: the replay's, else the cell model's (recorded if this episode is)."""
        if self._replaying is not None:
            if self.n_updates + 1 < len(self._replaying):
                self.active = self._unpack(self._replaying[self.n_updates + 1])
                return
            # past the recorded maps: the cell model from the episode's start to here
            assert self._cells_start is not None
            self._cells_rng, self._replaying = self._cells_start, None
            self.reset_cells(self._cells_rng)
            for _ in range(self.n_updates):
                self.update_cells()
        self.update_cells()
        if self._recording is not None:
            self._recording.append(np.packbits(self.active))
            if len(self._recording) > self.episode_steps // self.update_every:  # the episode's every map
                if self.cell_replay is not None and self._cell_key is not None:
                    self.cell_replay.put(self._cell_key, tuple(self._recording))
                self._recording = None

    def _unpack(self, packed: np.ndarray) -> np.ndarray:
        return np.unpackbits(packed, count=self.n_cells * self.n_cells).view(bool).reshape(self.n_cells, self.n_cells)

    @property
    def truncated(self) -> bool:
        """True once the episode's time limit is reached."""
        return self.steps >= self.episode_steps

    def observe(self, out: SwarmObservation | None = None) -> SwarmObservation:
        """Images, features and reward terms of every drone in the current state (into ``out`` if given)."""
        obs = self._empty_observation() if out is None else out
        threaded = self.parallel if self.parallel is not None else self._chooser.threaded
        (_kernels.observe_parallel if threaded else _kernels.observe)(self.state, *self._kernel_args(obs))
        return obs

    def _empty_observation(self) -> SwarmObservation:
        s_img, s_feat, s_terms, s_sums = self._obs_shapes
        return SwarmObservation(
            np.empty(s_img, dtype=np.uint8), np.empty(s_feat, dtype=np.float32), np.empty(s_terms), np.empty(s_sums)
        )

    def _kernel_args(self, obs: SwarmObservation) -> tuple:
        # the arguments the observe and step kernels share after the state (and the actions)
        return (
            self.consts,
            self._active_u8,
            self.aircraft.ranges_m,
            self._azimuths,
            self.maps.stacked,
            obs.images,
            obs.features,
            obs.reward_terms,
            obs.reward_sums,
        )
