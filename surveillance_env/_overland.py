"""A compiled twin of Landlab's ``OverlandFlow`` (de Almeida et al. 2012).

:class:`NumbaOverlandFlow` runs the numerical scheme of
``landlab.components.OverlandFlow`` (Landlab 2.11,
``generate_overland_flow_deAlmeida.py``) on the same grid fields, as a few
numba loops instead of a sequence of array calls. It exists for speed: one
10 s update of a 100 x 100 dam break takes ~10 ms with Landlab here and about
a tenth of that with this module (see ``benchmarks/``).

The scheme, per internal time step (Bates et al. 2010; de Almeida et al. 2012):

1. dt = alpha * min(dx, dy) / sqrt(g * h_max), h_max over the nodes touching an
   active link, cut so the steps end exactly at the requested duration;
2. at active links, the flow depth h_l = max(h + z at both ends) - max(z at both
   ends), then at least h_init; the water-surface gradient S; links with h_l <= 0
   get q = 0;
3. q_mean = theta q + (1 - theta) / 2 (q_left + q_right) over the parallel links
   upstream and downstream (one of them if the other is missing or inactive);
4. q = (q_mean - g dt h_l S) / (1 + g dt n^2 |q| / h_l^(7/3)) where h_l > 1e-6 m
   (0 where 0 < h_l <= 1e-6 m);
5. with ``steep_slopes``: |q| <= sqrt(g) h_l^(3/2) (Froude 1) and
   |q| <= 0.8 * h_l dx / (4 dt) (a Courant-type limit);
6. h += -div(q) dt at core nodes, then, with ``steep_slopes``, depths below
   h_init are set to h_init / 1000 everywhere.

Every floating-point operation is done in the same order as in Landlab's
Cython kernels, without fast-math or fused multiply-adds, and the cube root
is libm's ``cbrt`` as in Landlab, so on the same machine the two give the
same depths bit for bit (``tests/test_flood.py`` checks it over a real dam
break). Two choices differ from Landlab and do not change results: the link
and node topology (active links, parallel links, core nodes) is read from the
grid once, at construction, so boundary conditions changed afterwards are not
seen (make a new solver instead); and ``rainfall_intensity`` must be a scalar.
"""

from __future__ import annotations

import numpy as np
import scipy.constants
from numba import njit

_INACTIVE_LINK = 4  # landlab.grid.linkstatus.LinkStatus.INACTIVE
_ACTIVE_LINK = 0  # LinkStatus.ACTIVE
_H_MIN = 1e-6  # m: below this link depth Landlab sets the discharge to 0
_FROUDE = 1.0
_COURANT_SAFETY = 0.8


@njit(cache=True)
def _max_depth(h, active_nodes):
    h_max = -np.inf
    for k in range(active_nodes.size):
        v = h[active_nodes[k]]
        if v > h_max:
            h_max = v
    return h_max


@njit(cache=True)
def _clamp(q, threshold):
    # copysign(fmin(|q|, threshold), q), with fmin's NaN rule (the other operand wins)
    a = abs(q)
    if threshold != threshold or a < threshold:
        m = a
    else:
        m = threshold
    return np.copysign(m, q)


@njit(cache=True)
def _run(
    duration, z, h, q, h_link, slope, q_mean, links, tail, head, left, right,
    n_parallel, length, mannings, is_core, active_nodes, n_rows, n_cols, dx, dy,
    h_init, alpha, g, theta, rainfall, steep_slopes,
):
    """Advance the flow by ``duration`` s in place; returns (elapsed s, internal steps)."""
    n_links = links.size
    one_minus_theta = 1.0 - theta
    froude_factor = _FROUDE * np.sqrt(g)
    h_floor = h_init * 10.0**-3
    inv_area = 1.0 / (dx * dy)
    links_per_row = 2 * n_cols - 1
    # h_l^(7/3) and sqrt(h_l) at the common floor depth h_l = h_init, computed as below
    h73_init = h_init * h_init * np.cbrt(h_init)
    sqrt_init = np.sqrt(h_init)
    n_steps = 0
    elapsed = 0.0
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

        # flow depth and water-surface gradient at active links; dry links carry nothing
        for k in range(n_links):
            link = links[k]
            t = tail[link]
            hd = head[link]
            w_t = h[t] + z[t]
            w_h = h[hd] + z[hd]
            hl = max(w_t, w_h) - max(z[t], z[hd])
            if hl < h_init:
                hl = h_init
            h_link[link] = hl
            slope[link] = (w_h - w_t) / length[link]
            if hl <= 0.0:
                q[link] = 0.0

        # theta-weighted mean with the parallel links, from the discharge of the last step
        for k in range(n_links):
            link = links[k]
            n_par = n_parallel[link]
            if n_par == 2:
                total = q[left[link]] + q[right[link]]
                q_mean[link] = theta * q[link] + one_minus_theta * total * 0.5
            elif n_par == 1:
                total = q[left[link]] if left[link] >= 0 else q[right[link]]
                q_mean[link] = theta * q[link] + one_minus_theta * total
            else:
                q_mean[link] = q[link]

        g_dt = g * dt
        dx_over_dt = dx / dt
        for k in range(n_links):
            link = links[k]
            hl = h_link[link]
            if hl > _H_MIN:
                n = mannings[link]
                if hl == h_init:
                    h73 = h73_init
                else:
                    h73 = hl * hl * np.cbrt(hl)
                numerator = q_mean[link] - g_dt * hl * slope[link]
                denominator = 1.0 + g_dt * n * n * abs(q[link]) / h73
                ql = numerator / denominator
            elif hl > 0.0:
                ql = 0.0
            else:
                ql = q[link]
            if steep_slopes:
                sq = sqrt_init if hl == h_init else np.sqrt(hl)
                ql = _clamp(ql, froude_factor * hl * sq)
                ql = _clamp(ql, 0.25 * hl * dx_over_dt * _COURANT_SAFETY)
            q[link] = ql

        # flux divergence at interior nodes, applied at core nodes
        for row in range(1, n_rows - 1):
            node = row * n_cols
            link = row * links_per_row
            for col in range(1, n_cols - 1):
                if is_core[node + col]:
                    div = (
                        dy * (q[link + 1] - q[link]) + dx * (q[link + n_cols] - q[link - n_cols + 1])
                    ) * inv_area
                    dhdt = rainfall - div
                    h[node + col] = h[node + col] + dhdt * dt
                link += 1
        if steep_slopes:
            for node in range(h.size):
                if h[node] < h_init:
                    h[node] = h_floor
    return elapsed, n_steps


@njit(cache=True)
def _count_parallel(links, left, right, status, out):
    for k in range(links.size):
        link = links[k]
        count = 0
        if left[link] != -1 and status[left[link]] != _INACTIVE_LINK:
            count += 1
        else:
            left[link] = -1
        if right[link] != -1 and status[right[link]] != _INACTIVE_LINK:
            count += 1
        else:
            right[link] = -1
        out[link] = count


class NumbaOverlandFlow:
    """Compiled drop-in for ``landlab.components.OverlandFlow`` on a raster grid.

    Same constructor and ``run_one_step(dt)`` as Landlab's component; it reads
    ``topographic__elevation`` and updates ``surface_water__depth`` (m, at nodes),
    ``surface_water__discharge`` (m^2/s per unit width, at links) and
    ``water_surface__gradient`` (at links) in place. As Landlab's constructor, it
    adds ``h_init`` to the depth field and zeroes the discharge. See the module
    docstring for the scheme and for the two ways it differs from Landlab's code
    (neither changes the results).

    Parameters
    ----------
    grid : landlab.RasterModelGrid
    h_init : float
        Thin film added to every node, m; the floor of the link depth (1e-5).
    alpha : float
        Time-step coefficient (0.7).
    mannings_n : float or array of float
        Manning's roughness, s / m^(1/3), scalar or one per link (0.03).
    g : float
        Gravity, m/s^2 (scipy.constants.g, as Landlab).
    theta : float
        Weight of a link's own discharge in the mean with its parallel links (0.8).
    rainfall_intensity : float
        Rain, m/s (0).
    steep_slopes : bool
        Limit discharge by Froude and Courant numbers and floor the depths (False).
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
            raise TypeError("NumbaOverlandFlow needs a RasterModelGrid")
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
        mannings = np.ascontiguousarray(
            np.broadcast_to(np.asarray(mannings_n, dtype=float), grid.number_of_links)
        )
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
        self._mannings = mannings

        self._links = np.ascontiguousarray(grid.active_links, dtype=np.int64)
        nodes_at_link = grid.nodes_at_link
        self._tail = np.ascontiguousarray(nodes_at_link[:, 0], dtype=np.int64)
        self._head = np.ascontiguousarray(nodes_at_link[:, 1], dtype=np.int64)
        parallel = grid.parallel_links_at_link
        self._left = np.ascontiguousarray(parallel[:, 0], dtype=np.int64)
        self._right = np.ascontiguousarray(parallel[:, 1], dtype=np.int64)
        self._n_parallel = np.zeros(grid.number_of_links, dtype=np.int64)
        _count_parallel(
            self._links, self._left, self._right,
            np.ascontiguousarray(grid.status_at_link, dtype=np.uint8), self._n_parallel,
        )
        self._length = np.ascontiguousarray(grid.length_of_link, dtype=float)
        self._is_core = np.zeros(grid.number_of_nodes, dtype=np.bool_)
        self._is_core[grid.core_nodes] = True
        active = np.any(grid.link_status_at_node == _ACTIVE_LINK, axis=1)
        self._active_nodes = np.flatnonzero(active).astype(np.int64)

        grid.at_link["surface_water__discharge"].fill(0.0)
        grid.at_node["surface_water__depth"] += self._h_init
        grid.at_link["water_surface__gradient"].fill(0.0)
        self._h_links = np.full(grid.number_of_links, self._h_init)
        self._q_mean = np.zeros(grid.number_of_links)
        self.n_internal_steps = 0  # internal time steps taken so far (for diagnostics)

    @property
    def grid(self):
        return self._grid

    @property
    def h(self) -> np.ndarray:
        """The depth of water at each node, m."""
        return self._grid.at_node["surface_water__depth"]

    def run_one_step(self, dt: float | None = None) -> float:
        """Advance the flow by ``dt`` s (one stable internal step if None); returns it."""
        grid = self._grid
        if dt is None:
            h_max = _max_depth(self.h, self._active_nodes)
            if self._active_nodes.size == 0 or not h_max > 0.0:
                raise ValueError("no water on landscape and dt not provided, unable to determine time step")
            dt = self._alpha * min(grid.dx, grid.dy) / np.sqrt(self._g * h_max)
        h = grid.at_node["surface_water__depth"]
        q = grid.at_link["surface_water__discharge"]
        slope = grid.at_link["water_surface__gradient"]
        z = grid.at_node["topographic__elevation"]
        for name, a in (("surface_water__depth", h), ("surface_water__discharge", q),
                        ("water_surface__gradient", slope), ("topographic__elevation", z)):
            if a.dtype != np.float64 or not a.flags.c_contiguous:
                raise TypeError(f"field {name} must be a contiguous float64 array")
        elapsed, n_steps = _run(
            float(dt), z, h, q, self._h_links, slope, self._q_mean, self._links,
            self._tail, self._head, self._left, self._right, self._n_parallel, self._length,
            self._mannings, self._is_core, self._active_nodes, grid.shape[0], grid.shape[1],
            float(grid.dx), float(grid.dy), self._h_init, self._alpha, self._g, self._theta,
            self._rainfall, self._steep_slopes,
        )
        self.n_internal_steps += n_steps
        return elapsed
