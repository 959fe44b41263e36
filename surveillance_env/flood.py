"""Flood after a dam break (SPEC section 5): shallow-water flow over an eroded terrain, with Landlab."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.constants

from surveillance_env._validation import (
    boolean,
    choice,
    integer,
    non_negative,
    positive,
    real,
    validate_fields,
)
from surveillance_env.aircraft import AircraftParams
from surveillance_env.rewards import RewardParams
from surveillance_env.terrain import Terrain, TerrainParams, ThesisTerrainParams, terrain_params
from surveillance_env.world import ActiveCellWorld

FLOW_SOLVERS = ("numba", "landlab")

#: Upper bound of ``FloodParams.flow_dt_s``, s: 10 minutes of flood per update (an episode
#: of 100 updates then spans ~17 h). The solver's internal steps are CFL-limited (about a
#: second while the dam's water is deep), so an update's cost grows about linearly with
#: flow_dt_s: 600 s costs ~60 times the default 10 s; 1e6 s would stall every update
#: for minutes.
MAX_FLOW_DT_S = 600.0


@dataclass(frozen=True)
class FloodParams:
    """Parameters of the flood task.

    Attributes
    ----------
    n_cells : int
        Grid of n_cells x n_cells cells, one Landlab node per cell (100; at least 3).
    cell_size_m : float
        Cell side and node spacing, in m (10 m: a 1 km square).
    update_every : int
        Steps between flood updates (100 steps = 10 s).
    episode_steps : int
        Steps per episode (10000 = 1000 s).
    flow_dt_s : float
        Simulated time per flood update, s (10: real time at 0.1 s per step;
        the solver takes its own adaptive internal steps inside it). At most
        :data:`MAX_FLOW_DT_S` (600 s): the cost of an update grows with it.
    mannings_n : float
        Manning's roughness of the ground, s / m^(1/3) (0.01).
    steep_slopes : bool
        ``OverlandFlow``'s Froude/Courant discharge limits (True; without them depths
        go negative on this terrain).
    h_init_m : float
        Thin film of water ``OverlandFlow`` adds to every node, m (1e-5, Landlab's default).
    alpha : float
        Adaptive time-step coefficient, a Courant number in (0, 1] (0.7, Landlab's default).
    theta : float
        de Almeida's weighting of a link's discharge with its neighbours', in [0, 1]
        (0.8, Landlab's default).
    flow_gravity_mps2 : float
        g of the shallow-water equations, m/s^2 (scipy.constants.g, as Landlab). Named apart
        from the drones' :attr:`AircraftParams.gravity_mps2` (9.8, the thesis's), which sets
        their turn rate: the two are separate keywords of :class:`SurveillanceEnv`.
    dam_depth_m : float
        Water poured on the central cells at the start (5 m).
    dam_size_cells : int
        Side of the central square of cells that gets it (2: the 4 central cells; at most
        n_cells - 2).
    detection_depth_m : float
        A cell is active (flooded, seen by the cameras) where the depth exceeds this (0.05 m).
    spinup_updates : int
        Flood updates run before the drones appear (0; an integer >= 0).
    flow_solver : str
        "numba" (default): ``surveillance_env._overland.NumbaOverlandFlow``, a compiled
        copy of Landlab's scheme with identical results; "landlab": Landlab's own
        ``OverlandFlow`` (the reference, ~4x slower).
    terrain : ThesisTerrainParams or ValleyTerrainParams
        The random terrain: the thesis's generator (default; ridged noise, closed edges)
        or ``"valleys"`` (this package's earlier one, open edges). A generator name or a
        dict of fields (with ``"kind"``) is accepted too (:func:`~surveillance_env.terrain.terrain_params`).
    """

    n_cells: int = 100
    cell_size_m: float = 10.0
    update_every: int = 100
    episode_steps: int = 10000
    flow_dt_s: float = 10.0
    mannings_n: float = 0.01
    steep_slopes: bool = True
    h_init_m: float = 1e-5
    alpha: float = 0.7
    theta: float = 0.8
    flow_gravity_mps2: float = scipy.constants.g
    dam_depth_m: float = 5.0
    dam_size_cells: int = 2
    detection_depth_m: float = 0.05
    spinup_updates: int = 0
    flow_solver: str = "numba"
    terrain: TerrainParams = field(default_factory=ThesisTerrainParams)

    def __post_init__(self) -> None:
        validate_fields(
            self,
            {
                "n_cells": integer(3),
                "cell_size_m": positive(),
                "update_every": integer(1),
                "episode_steps": integer(1),
                "flow_dt_s": positive(MAX_FLOW_DT_S, note=" (MAX_FLOW_DT_S)"),
                "mannings_n": positive(),
                "steep_slopes": boolean(),
                "h_init_m": non_negative(),
                "alpha": real(0.0, 1.0, low_open=True),
                "theta": real(0.0, 1.0),
                "flow_gravity_mps2": positive(),
                "dam_depth_m": positive(),
                "dam_size_cells": integer(1),
                "detection_depth_m": non_negative(),
                "spinup_updates": integer(0),
                "flow_solver": choice(FLOW_SOLVERS),
                "terrain": terrain_params,
            },
        )
        if self.dam_size_cells > self.n_cells - 2:
            raise ValueError(
                f"dam_size_cells must fit inside the boundary ring: at most n_cells - 2 = {self.n_cells - 2}, "
                f"got {self.dam_size_cells}"
            )


class FloodWorld(ActiveCellWorld):
    """A dam break flooding a random eroded terrain; active cells are the flooded ones.

    Each episode draws a new terrain (:class:`~surveillance_env.terrain.Terrain`;
    by default the thesis's generator: ridged fractal noise of 200 m relief,
    closed edges, eroded with Landlab's ``FlowAccumulator`` + ``FastscapeEroder``),
    empties the grid of water, and pours ``dam_depth_m`` of water on the central
    ``dam_size_cells`` x ``dam_size_cells`` cells. Every ``update_every`` steps
    the water flows for ``flow_dt_s`` seconds with Landlab's ``OverlandFlow``
    scheme (de Almeida et al. 2012, ``steep_slopes=True``). A cell is active
    when its depth exceeds ``detection_depth_m``.

    On the thesis's terrain the floods do what the thesis describes (7.2): the
    water runs down the valleys of the flat lowlands, some floods stay local and
    some reach 300 m or more from the dam, some split into separate flooded
    zones, and some thin out below the detection depth everywhere before the
    episode ends (r1 then uses the map diagonal). With its closed edges no water
    leaves the map: the volume changes only where the steep-slopes floor resets
    a depth below ``h_init`` (``NumbaOverlandFlow.floor_volume_m3``,
    ~0.1 % of the water per episode on the seeds tried). On the ``"valleys"`` terrain
    the edges are open and water leaving through them is lost.

    The world reuses one Landlab grid, but every field the terrain and the flow
    read is rewritten at each reset and the flow solver is rebuilt (Landlab's
    ``OverlandFlow`` adds ``h_init`` to the depth field in its constructor, so the
    depth is zeroed first): a reset world replays exactly what a fresh one does
    with the same generator.

    Cell (row, col) is Landlab node (row, col): node spacing = cell size, row 0
    at y = 0. The nodes of the outer ring are boundaries (closed on the thesis's
    terrain, open with fixed depth h_init on ``"valleys"``), never active.

    Attributes
    ----------
    grid : landlab.RasterModelGrid
        Fields ``topographic__elevation`` and ``surface_water__depth`` (m) at nodes.
    terrain : Terrain
        The eroded terrain, redrawn at every reset; owns ``grid``.
    flow : NumbaOverlandFlow or landlab OverlandFlow
        This episode's flow solver (None before the first reset).
    active : ndarray (n, n) bool
        Flooded cells (depth > detection_depth_m).

    Examples
    --------
    >>> import numpy as np
    >>> world = FloodWorld(2)
    >>> obs = world.reset(np.random.default_rng(0))
    >>> int(world.active.sum())  # the 4 cells of the dam
    4
    >>> for _ in range(100):
    ...     obs = world.step(np.array([0, 1]))
    >>> world.n_updates, int(world.active.sum()) > 4
    (1, True)
    """

    def __init__(
        self,
        n_drones: int,
        params: FloodParams | None = None,
        aircraft: AircraftParams | None = None,
        rewards: RewardParams | None = None,
    ) -> None:
        self.params = p = params or FloodParams()
        super().__init__(n_drones, p.n_cells, p.cell_size_m, p.update_every, p.episode_steps, aircraft, rewards)
        self.terrain = Terrain((p.n_cells, p.n_cells), p.cell_size_m, p.terrain)
        self.grid = self.terrain.grid
        self.grid.add_zeros("surface_water__depth", at="node")
        self.flow: Any = None

    def _make_flow(self) -> Any:
        p = self.params
        kwargs = dict(
            h_init=p.h_init_m,
            alpha=p.alpha,
            mannings_n=p.mannings_n,
            g=p.flow_gravity_mps2,
            theta=p.theta,
            steep_slopes=p.steep_slopes,
        )
        if p.flow_solver == "landlab":
            from landlab.components import OverlandFlow

            return OverlandFlow(self.grid, **kwargs)
        from surveillance_env._overland import NumbaOverlandFlow

        return NumbaOverlandFlow(self.grid, **kwargs)

    def reset_cells(self, rng: np.random.Generator) -> None:
        p = self.params
        self.terrain.generate(rng)
        depth = self.grid.at_node["surface_water__depth"]
        depth.fill(0.0)
        lo = p.n_cells // 2 - p.dam_size_cells // 2
        depth.reshape(p.n_cells, p.n_cells)[lo : lo + p.dam_size_cells, lo : lo + p.dam_size_cells] = p.dam_depth_m
        self.flow = self._make_flow()  # adds h_init to the depth, zeroes discharge and gradient
        self._detect()
        for _ in range(p.spinup_updates):
            self.update_cells()

    def update_cells(self) -> None:
        self.flow.run_one_step(self.params.flow_dt_s)
        self._detect()

    def _detect(self) -> None:
        self.active = self.depth > self.params.detection_depth_m

    @property
    def elevation(self) -> np.ndarray:
        """Ground elevation, m, (n, n) [row, col] view of ``topographic__elevation``."""
        return self.grid.at_node["topographic__elevation"].reshape(self.n_cells, self.n_cells)

    @property
    def depth(self) -> np.ndarray:
        """Water depth, m, (n, n) [row, col] view of ``surface_water__depth`` (copy it to keep it)."""
        return self.grid.at_node["surface_water__depth"].reshape(self.n_cells, self.n_cells)
