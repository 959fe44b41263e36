"""A compiled twin of Landlab's ``OverlandFlow`` (de Almeida et al. 2012).

:class:`NumbaOverlandFlow` runs the numerical scheme of
``landlab.components.OverlandFlow`` (Landlab 2.11,
``generate_overland_flow_deAlmeida.py`` and its Cython kernels) on the same
grid fields, as a few numba loops instead of a chain of array calls. It exists
for speed (~4x here: ~1.1 ms instead of ~4.5 ms per 10 s update of the flood
task's 100 x 100 grid): it skips the Python overhead of about ten kernel calls
per internal step, its loops over links and nodes vectorise, and the costly
cube root is only taken where a link's flow depth has changed.

The scheme, per internal time step (Bates et al. 2010; de Almeida et al. 2012):

1. dt = alpha * min(dx, dy) / sqrt(g * h_max), h_max over the nodes that touch an
   active link, shortened so that the steps end exactly at the requested duration;
2. at active links, the flow depth h_l = max(h + z of both ends) - max(z of both
   ends), at least h_init, and the water-surface gradient S; links with h_l <= 0
   get q = 0;
3. q_mean = theta q + (1 - theta) / 2 (q_low + q_high) from the parallel links
   upstream and downstream (theta q + (1 - theta) q_other if only one of them
   exists and is not inactive, q itself if none);
4. q = (q_mean - g dt h_l S) / (1 + g dt n^2 |q| / h_l^(7/3)) where h_l > 1e-6 m
   (0 where 0 < h_l <= 1e-6 m), with the |q| of the previous step;
5. with ``steep_slopes``: |q| <= sqrt(g) h_l^(3/2) (Froude number 1), then
   |q| <= 0.8 h_l dx / (4 dt) (a Courant-type limit);
6. h += -div(q) dt at core nodes; with ``steep_slopes``, depths below h_init are
   then set to h_init / 1000 at every node.

Every floating-point operation is done in the order of Landlab's Cython
kernels, without fast-math or fused multiply-adds, and the cube root is libm's
``cbrt`` as in Landlab (numba lowers ``np.cbrt`` to it; NumPy's own ``np.cbrt``
differs in the last bit for about half of all inputs), so the two give the same
depths and discharges bit for bit (``tests/test_flood.py`` checks it over a dam
break on an eroded terrain). That holds where Landlab's compiled kernels use no
fused multiply-adds either, as its x86-64 wheels; elsewhere expect differences
in the last bits (the test then bounds them at 1e-9 m). Differences from
Landlab's code, none of which changes a result:

- the link and node topology (active links, parallel links, core nodes) is read
  from the grid once, at construction; boundary conditions changed afterwards
  are not seen (build a new solver instead);
- ``rainfall_intensity`` must be a scalar, and the grid a ``RasterModelGrid``;
- NaN or infinite depths are not supported (Landlab would take one step of NaN
  length; this module stops as if there were no water).

Dry regions are not skipped: the thin film h_init that the constructor adds
everywhere keeps flowing downhill and gathering in hollows (on the flood
task's terrain about half of the nodes change depth within every 10 s update),
and the film's discharges feed, through q_mean, the links next to the flood.
So every link is computed at every step; the saving comes from compiled,
vectorised loops and from the cube-root cache.
"""

from __future__ import annotations

import numpy as np
import scipy.constants
from numba import njit

_INACTIVE_LINK = 4  # landlab.grid.linkstatus.LinkStatus.INACTIVE
_ACTIVE_LINK = 0  # LinkStatus.ACTIVE
_H_MIN = 1e-6  # m: at or below this link depth Landlab sets the discharge to 0
_FROUDE = 1.0
_COURANT_SAFETY = 0.8

# bits of the per-link parallel-link code
_LOW = 1  # the parallel link before it (to the left / below) counts in q_mean
_HIGH = 2  # the one after it (to the right / above) counts

# error_model="numpy": IEEE division (no zero-division checks, which would block SIMD)
_jit = njit(cache=True, error_model="numpy")


@_jit
def _link_depth_and_slope(z_t, z_h, h_t, h_h, length, active, h_link, slope, q, h_init):
    """Step 2 on one contiguous run of links (all arrays aligned on the run)."""
    for c in range(z_t.size):
        w_t = h_t[c] + z_t[c]
        w_h = h_h[c] + z_h[c]
        hl = max(w_t, w_h) - max(z_t[c], z_h[c])
        hl = h_init if hl < h_init else hl
        s = (w_h - w_t) / length[c]
        if active[c]:
            h_link[c] = hl
            slope[c] = s
            if hl <= 0.0:
                q[c] = 0.0


@_jit
def _link_powers(links, h_link, h_key, h73, h_init, h73_init):
    """h_l^(7/3) at the active links, recomputed only where h_l changed."""
    for k in range(links.size):
        link = links[k]
        hl = h_link[link]
        if hl != h_key[link]:
            h_key[link] = hl
            h73[link] = h73_init if hl == h_init else hl * hl * np.cbrt(hl)


@_jit
def _link_discharge(
    q,
    q_self,
    q_low,
    q_high,
    parallel,
    h_link,
    slope,
    h73,
    mannings,
    active,
    theta,
    one_minus_theta,
    g_dt,
    dx_over_dt,
    froude_factor,
    steep_slopes,
):
    """Steps 3-5 on one contiguous run of links; ``q_*`` hold the previous step's discharge."""
    for c in range(q.size):
        q_old = q_self[c]
        code = parallel[c]
        if code == _LOW | _HIGH:
            q_mean = theta * q_old + one_minus_theta * ((0.0 + q_low[c]) + q_high[c]) * 0.5
        elif code == _LOW:
            q_mean = theta * q_old + one_minus_theta * (0.0 + q_low[c])
        elif code == _HIGH:
            q_mean = theta * q_old + one_minus_theta * (0.0 + q_high[c])
        else:
            q_mean = q_old
        hl = h_link[c]
        n = mannings[c]
        q_new = (q_mean - g_dt * hl * slope[c]) / (1.0 + g_dt * n * n * abs(q_old) / h73[c])
        if not hl > _H_MIN:
            q_new = 0.0 if hl > 0.0 else q_old
        if steep_slopes:
            # copysign(fmin(|q|, limit), q), fmin keeping the number when the limit is NaN
            limit = froude_factor * hl * np.sqrt(hl)
            a = abs(q_new)
            q_new = np.copysign(a if (limit != limit or a < limit) else limit, q_new)
            limit = 0.25 * hl * dx_over_dt * _COURANT_SAFETY
            a = abs(q_new)
            q_new = np.copysign(a if (limit != limit or a < limit) else limit, q_new)
        if active[c]:
            q[c] = q_new


@_jit
def _node_depths(h, q_right, q_left, q_up, q_down, core, dx, dy, inv_area, rainfall, dt):
    """Step 6 (without the floor) on one run of interior nodes of a row."""
    for c in range(h.size):
        div = (dy * (q_right[c] - q_left[c]) + dx * (q_up[c] - q_down[c])) * inv_area
        new = h[c] + (rainfall - div) * dt
        if core[c]:
            h[c] = new


@_jit
def _floor_depths(h, h_init, h_floor):
    """The steep-slopes floor; returns the depth it added, summed over the nodes (m)."""
    added = 0.0
    for k in range(h.size):
        if h[k] < h_init:
            added += h_floor - h[k]
            h[k] = h_floor
    return added


@_jit
def _max_depth(h, active_nodes):
    h_max = -np.inf
    for k in range(active_nodes.size):
        v = h[active_nodes[k]]
        if v > h_max:
            h_max = v
    return h_max


@_jit
def _run(
    duration,
    z,
    h,
    q,
    q_pad,
    h_link,
    slope,
    h_key,
    h73,
    links,
    active_link,
    parallel,
    length,
    mannings,
    core,
    active_nodes,
    n_rows,
    n_cols,
    dx,
    dy,
    h_init,
    alpha,
    g,
    theta,
    rainfall,
    steep_slopes,
):
    """Advance the flow by ``duration`` s in place; returns (elapsed s, internal steps, floor depth m).

    Links are numbered as in Landlab's raster: each row of nodes has its
    n_cols - 1 horizontal links, then (below the top row) the n_cols vertical
    links to the row above. ``q_pad`` is q with one row of links of padding on
    each side, so that the parallel links of every link can be read without
    bounds tests (the codes in ``parallel`` say which of them count).
    """
    nc = n_cols
    per_row = 2 * nc - 1
    n_links = q.size
    one_minus_theta = 1.0 - theta
    froude_factor = _FROUDE * np.sqrt(g)
    h_floor = h_init * 10.0**-3
    inv_area = 1.0 / (dx * dy)
    h73_init = h_init * h_init * np.cbrt(h_init)
    # Runs of links along the rows: (first tail node, first link, links, node stride, q_pad stride);
    # a row's n_cols - 1 horizontal links, then (below the top row) its n_cols vertical links.
    n_runs = 2 * n_rows - 1
    runs = np.empty((n_runs, 5), dtype=np.int64)
    for i in range(n_runs):
        r, vertical = i // 2, i % 2
        runs[i, 0] = r * nc
        runs[i, 1] = r * per_row + vertical * (nc - 1)
        runs[i, 2] = nc - 1 + vertical
        runs[i, 3] = nc if vertical else 1
        runs[i, 4] = per_row if vertical else 1
    n_steps = 0
    elapsed = 0.0
    floor_added = 0.0
    while elapsed < duration:
        remaining = duration - elapsed
        h_max = _max_depth(h, active_nodes)
        if active_nodes.size == 0 or not h_max > 0.0:
            elapsed = duration
            break
        dt = alpha * min(dx, dy) / np.sqrt(g * h_max)
        if remaining < dt:
            dt = remaining
        elapsed += dt
        n_steps += 1

        for i in range(runs.shape[0]):
            a, f, n, s_node, s_pad = runs[i, 0], runs[i, 1], runs[i, 2], runs[i, 3], runs[i, 4]
            _link_depth_and_slope(
                z[a : a + n],
                z[a + s_node : a + s_node + n],
                h[a : a + n],
                h[a + s_node : a + s_node + n],
                length[f : f + n],
                active_link[f : f + n],
                h_link[f : f + n],
                slope[f : f + n],
                q[f : f + n],
                h_init,
            )
        _link_powers(links, h_link, h_key, h73, h_init, h73_init)

        q_pad[per_row : per_row + n_links] = q
        g_dt = g * dt
        dx_over_dt = dx / dt
        for i in range(runs.shape[0]):
            f, n, s_pad = runs[i, 1], runs[i, 2], runs[i, 4]
            p = per_row + f
            _link_discharge(
                q[f : f + n],
                q_pad[p : p + n],
                q_pad[p - s_pad : p - s_pad + n],
                q_pad[p + s_pad : p + s_pad + n],
                parallel[f : f + n],
                h_link[f : f + n],
                slope[f : f + n],
                h73[f : f + n],
                mannings[f : f + n],
                active_link[f : f + n],
                theta,
                one_minus_theta,
                g_dt,
                dx_over_dt,
                froude_factor,
                steep_slopes,
            )

        for r in range(1, n_rows - 1):
            # node (r, c): links right f + c, left f + c - 1, up f + nc - 1 + c, down f - nc + c
            a = r * nc + 1
            f = r * per_row
            m = nc - 2
            _node_depths(
                h[a : a + m],
                q[f + 1 : f + 1 + m],
                q[f : f + m],
                q[f + nc : f + nc + m],
                q[f - nc + 1 : f - nc + 1 + m],
                core[a : a + m],
                dx,
                dy,
                inv_area,
                rainfall,
                dt,
            )
        if steep_slopes:
            floor_added += _floor_depths(h, h_init, h_floor)
    return elapsed, n_steps, floor_added


class NumbaOverlandFlow:
    """Compiled drop-in for ``landlab.components.OverlandFlow`` on a raster grid.

    Same constructor arguments and ``run_one_step(dt)`` as Landlab's component,
    same results (see the module docstring). It reads ``topographic__elevation``
    (m, at nodes) and updates in place ``surface_water__depth`` (m, at nodes),
    ``surface_water__discharge`` (m^2/s, discharge per unit width, at links) and
    ``water_surface__gradient`` (at links). As Landlab's constructor does, it adds
    ``h_init`` to the depth field and zeroes the discharge and gradient.

    Parameters
    ----------
    grid : landlab.RasterModelGrid
        Fields ``topographic__elevation`` and ``surface_water__depth`` at nodes.
    h_init : float
        Thin film added to every node and floor of the link depth, m (1e-5).
    alpha : float
        Time-step coefficient (0.7).
    mannings_n : float or array of float
        Manning's roughness, s / m^(1/3), one value or one per link (0.03).
    g : float
        Gravity, m/s^2 (``scipy.constants.g``, as Landlab).
    theta : float
        Weight of a link's own discharge in the mean with its parallel links (0.8).
    rainfall_intensity : float
        Rain, m/s (0).
    steep_slopes : bool
        Limit the discharge by the Froude and Courant numbers and floor the depths
        (False, as Landlab; the flood task needs True).

    Attributes
    ----------
    n_internal_steps : int
        Internal (adaptive) time steps taken since construction.
    floor_volume_m3 : float
        Water the steep-slopes floor has added since construction, m^3 (negative where
        it removed some): it sets depths below ``h_init`` to ``h_init / 1000``, so a
        node that an internal step drained below zero gains water and one left between
        the two loses some. It is the scheme's only source or sink of water besides
        open boundaries and rain: with closed edges and no rain the total depth
        changes by exactly this amount, to rounding.
    """

    def __init__(
        self,
        grid,
        h_init: float = 0.00001,
        alpha: float = 0.7,
        mannings_n: float | np.ndarray = 0.03,
        g: float = scipy.constants.g,
        theta: float = 0.8,
        rainfall_intensity: float = 0.0,
        steep_slopes: bool = False,
    ) -> None:
        from landlab import RasterModelGrid

        if not isinstance(grid, RasterModelGrid):
            raise TypeError(f"NumbaOverlandFlow needs a RasterModelGrid, got {type(grid).__name__}")
        if not h_init >= 0:
            raise ValueError(f"h_init must be >= 0, got {h_init!r}")
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha!r}")
        if not g > 0:
            raise ValueError(f"g must be > 0, got {g!r}")
        if not 0.0 <= theta <= 1.0:
            raise ValueError(f"theta must be in [0, 1], got {theta!r}")
        if np.ndim(rainfall_intensity) != 0 or not rainfall_intensity >= 0:
            raise ValueError(f"rainfall_intensity must be a scalar >= 0, got {rainfall_intensity!r}")
        n_links = grid.number_of_links
        self._mannings = np.ascontiguousarray(np.broadcast_to(np.asarray(mannings_n, dtype=np.float64), n_links))
        for name in ("surface_water__discharge", "water_surface__gradient"):
            if not grid.has_field(name, at="link"):
                grid.add_empty(name, at="link")
        self._grid = grid
        self._h_init = float(h_init)
        self._alpha = float(alpha)
        self._g = float(g)
        self._theta = float(theta)
        self._rainfall = float(rainfall_intensity)
        self._steep_slopes = bool(steep_slopes)
        self._topology(grid)

        grid.at_link["surface_water__discharge"].fill(0.0)
        grid.at_node["surface_water__depth"] += self._h_init
        grid.at_link["water_surface__gradient"].fill(0.0)
        self._h_link = np.full(n_links, self._h_init)
        self._h_key = np.full(n_links, np.nan)  # the h_l that _h73 was computed for
        self._h73 = np.zeros(n_links)
        self._q_pad = np.zeros(n_links + 2 * (2 * grid.shape[1] - 1))
        self.n_internal_steps = 0
        self.floor_volume_m3 = 0.0

    def _topology(self, grid) -> None:
        n_links = grid.number_of_links
        n_cols = grid.shape[1]
        per_row = 2 * n_cols - 1
        status = np.asarray(grid.status_at_link)
        self._links = np.ascontiguousarray(grid.active_links, dtype=np.int64)
        self._active_link = np.zeros(n_links, dtype=np.bool_)
        self._active_link[self._links] = True

        # which parallel links count in q_mean, checked against the raster numbering used by _run
        link = np.arange(n_links)
        horizontal = (link % per_row) < n_cols - 1
        offset = np.where(horizontal, 1, per_row)
        self._parallel = np.zeros(n_links, dtype=np.uint8)
        for side, sign, bit in ((0, -1, _LOW), (1, 1, _HIGH)):
            other = np.asarray(grid.parallel_links_at_link)[:, side]
            exists = other != -1
            if np.any(other[exists] != (link + sign * offset)[exists]):
                raise ValueError("unexpected link numbering: not a Landlab raster grid?")
            counts = exists & (status[np.where(exists, other, 0)] != _INACTIVE_LINK)
            self._parallel[counts] |= bit
        if not np.allclose(grid.length_of_link, np.where(horizontal, grid.dx, grid.dy)):
            raise ValueError("unexpected link lengths: not a Landlab raster grid?")
        self._length = np.ascontiguousarray(grid.length_of_link, dtype=np.float64)
        self._core = np.zeros(grid.number_of_nodes, dtype=np.bool_)
        self._core[grid.core_nodes] = True
        touches_active = np.any(grid.link_status_at_node == _ACTIVE_LINK, axis=1)
        self._active_nodes = np.flatnonzero(touches_active).astype(np.int64)

    @property
    def grid(self):
        return self._grid

    @property
    def h(self) -> np.ndarray:
        """The depth of water at each node, m."""
        return self._grid.at_node["surface_water__depth"]

    def calc_time_step(self) -> float:
        """The stable time step alpha * min(dx, dy) / sqrt(g * h_max), s."""
        h_max = _max_depth(self.h, self._active_nodes)
        if self._active_nodes.size == 0 or not h_max > 0.0:
            raise ValueError("no water on landscape, unable to determine time step")
        return self._alpha * min(self._grid.dx, self._grid.dy) / np.sqrt(self._g * h_max)

    def run_one_step(self, dt: float | None = None) -> float:
        """Advance the flow by ``dt`` s (by one stable step if None); returns the time simulated."""
        grid = self._grid
        if dt is None:
            dt = self.calc_time_step()
        fields = (
            grid.at_node["topographic__elevation"],
            grid.at_node["surface_water__depth"],
            grid.at_link["surface_water__discharge"],
            grid.at_link["water_surface__gradient"],
        )
        for a in fields:
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise TypeError("the flow fields must be contiguous float64 arrays")
        z, h, q, slope = fields
        elapsed, n_steps, floor_added = _run(
            float(dt),
            z,
            h,
            q,
            self._q_pad,
            self._h_link,
            slope,
            self._h_key,
            self._h73,
            self._links,
            self._active_link,
            self._parallel,
            self._length,
            self._mannings,
            self._core,
            self._active_nodes,
            grid.shape[0],
            grid.shape[1],
            float(grid.dx),
            float(grid.dy),
            self._h_init,
            self._alpha,
            self._g,
            self._theta,
            self._rainfall,
            self._steep_slopes,
        )
        self.n_internal_steps += n_steps
        self.floor_volume_m3 += floor_added * float(grid.dx) * float(grid.dy)
        return elapsed
