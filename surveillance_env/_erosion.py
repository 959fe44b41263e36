"""A compiled twin of Landlab's ``FlowAccumulator`` + ``FastscapeEroder`` loop.

:class:`NumbaStreamPowerErosion` runs, for a number of time steps, what this
Landlab (2.11) loop does on a ``RasterModelGrid``::

    fa = FlowAccumulator(grid, flow_director="FlowDirectorSteepest")  # or "FlowDirectorD8"
    sp = FastscapeEroder(grid, K_sp=k_sp, m_sp=m_sp, n_sp=n_sp, threshold_sp=threshold_sp)
    for _ in range(n_steps):
        fa.run_one_step()
        sp.run_one_step(dt)
        z[grid.core_nodes] += uplift_per_step  # or before fa.run_one_step()

and gives the same elevations, receivers and drainage areas bit for bit, about
15 times faster (100 steps on 100 x 100 nodes: ~75 ms of CPU instead of ~1.2 s
here; the Landlab loop spends most of its time in Python between its kernels,
the sweeps over the links are vectorised here). Each step:

1. flow directions (``FlowDirectorSteepest``: D4; or ``FlowDirectorD8``): the
   slope of an active link (with D8, also of an active diagonal) is
   ``-(z_head - z_tail) * (1 / dx)`` (``1 / dy`` for vertical links, as
   Landlab's raster gradient) with D4, ``-(z_head - z_tail) / length`` with D8;
   Landlab visits the links in order, and a node takes as receiver the lower end
   of a link strictly steeper than its steepest so far (so on a tie the first
   link wins). Fixed-value and fixed-gradient nodes are their own receivers
   (base level), as are pits and closed nodes. Here the nodes are swept once
   per direction (vectorised) in the order in which Landlab meets a node's links;
2. an order of the nodes with each receiver before its donors: breadth first
   from the base-level nodes, each node's donors in increasing id order (Landlab
   builds a depth-first stack instead; any such order gives the same erosion);
3. drainage area: the cell area of each node (0 at perimeter nodes, which have
   no cell, and at closed nodes) plus its donors' drainage areas, added in
   decreasing id order as Landlab's reversed stack adds them (the order matters
   where cell areas are not integers);
4. Fastscape erosion: ``alpha = K * dt * A**m / L**n`` (``L`` the length of the
   link to the receiver, alpha = 0 where the node is below its receiver) and, in
   that order, wherever a node is above its (already eroded) receiver, the
   implicit update ``z = z_r + x (z - z_r)``, with ``x = (1 + beta) / (1 + alpha)``
   for n = 1 (``beta`` = threshold * dt / (z - z_r)), otherwise the root of
   ``x - 1 + alpha (z - z_r)**(n - 1) x**n - beta`` by Brent's method, as
   Landlab's Cython kernel does with SciPy's ``brentq`` (the same iteration and
   tolerances, and C ``powf``, single-precision powers, as Landlab).

Every floating-point operation is done in Landlab's order, without fast-math or
fused multiply-adds, and ``A**m`` is taken with NumPy's ``np.power`` on the
whole drainage-area array, the call Landlab makes (NumPy's SIMD ``pow`` may
differ from libm's in the last bit). That gives Landlab's results bit for bit
where Landlab's compiled kernels use no fused multiply-adds either, as its
x86-64 wheels (``tests/test_erosion.py`` checks it, with D4 and D8, n = 1 and
not, with and without a threshold, closed and open edges, uneven spacings).
Differences from Landlab, none of which changes a result:

- the topology (active links and diagonals, node status, cell areas, core
  nodes) is read from the grid once, at construction; boundary conditions
  changed afterwards are not seen (build a new object instead);
- only a ``RasterModelGrid`` of at least 3 columns (D8); no depression finder;
  the discharge field is the drainage area (Landlab's default, with unit
  runoff); ``threshold_sp`` is one number; ``erode_flooded_nodes`` is Landlab's
  default (True);
- no grid field is read or written: :meth:`~NumbaStreamPowerErosion.run`
  updates the elevation array it is given in place, and the routing of the last
  step is kept in attributes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_ACTIVE_LINK = 0  # landlab.grid.linkstatus.LinkStatus.ACTIVE
_FIXED_VALUE = 1  # landlab.grid.nodestatus.NodeStatus.FIXED_VALUE
_FIXED_GRADIENT = 2  # NodeStatus.FIXED_GRADIENT
_CLOSED = 4  # NodeStatus.CLOSED
_CORE = 0  # NodeStatus.CORE

# SciPy's brentq defaults, which Landlab passes explicitly
_BRENT_XTOL = 1e-12
_BRENT_RTOL = 4.4408920985006262e-16
_BRENT_MAXITER = 100

FLOW_DIRECTORS = {
    "D4": "D4",
    "Steepest": "D4",
    "FlowDirectorSteepest": "D4",
    "D8": "D8",
    "FlowDirectorD8": "D8",
}

# error_model="numpy": IEEE division (no zero-division checks)
_jit = njit(cache=True, error_model="numpy")


@_jit
def _slot_pass_mul(z_node, z_other, valid, scale, steepest, slot, s):
    """One direction of step 1 over a run of nodes (vectorised): slope = (z_i - z_j) * scale."""
    for k in range(z_node.size):
        zi = z_node[k]
        zj = z_other[k]
        slope = (zi - zj) * scale[k]
        take = valid[k] & (zi > zj) & (slope > steepest[k])
        steepest[k] = slope if take else steepest[k]
        slot[k] = s if take else slot[k]


@_jit
def _slot_pass_div(z_node, z_other, valid, length, steepest, slot, s):
    """As :func:`_slot_pass_mul`, with slope = (z_i - z_j) / length."""
    for k in range(z_node.size):
        zi = z_node[k]
        zj = z_other[k]
        slope = (zi - zj) / length[k]
        take = valid[k] & (zi > zj) & (slope > steepest[k])
        steepest[k] = slope if take else steepest[k]
        slot[k] = s if take else slot[k]


@_jit
def _breadth_first(padded_receiver, pad, offsets_by_id, order, n_nodes):
    """Step 2: breadth first from the base-level nodes (their own receivers), each
    node's donors (the neighbours that drain to it) in increasing id order,
    branch-free; returns the number of base-level nodes, which come first."""
    receiver = padded_receiver[pad : pad + n_nodes]
    tail = 0
    for i in range(n_nodes):
        order[tail] = i
        tail += receiver[i] == i
    n_roots = tail
    for head in range(n_nodes):
        if head >= tail:
            break  # unreachable: every node drains to a base-level node
        node = order[head]
        for s in range(offsets_by_id.size):
            j = node + offsets_by_id[s]
            order[tail] = j
            tail += padded_receiver[pad + j] == node
    return n_roots


@_jit
def _accumulate(order, n_roots, receiver, cell_area, area):
    """Step 3: drainage area in reverse order: each node's donors are added in
    decreasing id order, after their own donors: the sums of Landlab's reversed stack."""
    n_nodes = receiver.size
    for i in range(n_nodes):
        area[i] = cell_area[i]
    for k in range(n_nodes - 1, n_roots - 1, -1):
        donor = order[k]
        area[receiver[donor]] += area[donor]


@_jit
def _route(
    z,
    offsets,
    valid,
    scale,
    edge,
    divide,
    core,
    uplift,
    steepest,
    slot,
    receiver_link,
    padded_receiver,
    pad,
    offsets_by_id,
    order,
    cell_area,
    area,
    length_n,
    length_node,
):
    """Steps 1-3 (after the uplift, if any); returns the number of base-level nodes.

    Slot s of node i is its neighbour i + offsets[s]; the slots are in the order
    in which Landlab's loop over the links meets a node's links, and
    ``valid[s, i]`` says whether that link is active (never at base-level nodes,
    which Landlab makes their own receivers afterwards). The candidate slope is
    (z_i - z_j) * (1 / spacing) (D4) or (z_i - z_j) / length (D8), bitwise the
    ``link_slope`` or ``-link_slope`` that Landlab compares (IEEE subtraction,
    multiplication and division are symmetric in sign), and a node keeps the
    first strictly steepest descent, as Landlab's sequential loop.
    ``padded_receiver`` is the receiver array with ``pad`` entries of -1 on each
    side, so that the search for donors needs no bounds tests; ``order`` has
    room for as many spare entries as there are slots.
    """
    n_nodes = z.size
    if uplift != 0.0:
        for k in range(core.size):
            z[core[k]] += uplift

    # 1. steepest descent, one direction at a time
    for i in range(n_nodes):
        steepest[i] = 0.0
        slot[i] = -1
    for s in range(offsets.size):
        off = offsets[s]
        lo = max(0, -off)
        hi = min(n_nodes, n_nodes - off)
        if divide:
            _slot_pass_div(
                z[lo:hi], z[lo + off : hi + off], valid[s, lo:hi], scale[s, lo:hi], steepest[lo:hi], slot[lo:hi], s
            )
        else:
            _slot_pass_mul(
                z[lo:hi], z[lo + off : hi + off], valid[s, lo:hi], scale[s, lo:hi], steepest[lo:hi], slot[lo:hi], s
            )
    receiver = padded_receiver[pad : pad + n_nodes]
    for i in range(n_nodes):
        s = slot[i]
        if s >= 0:
            link = edge[s, i]
            receiver[i] = i + offsets[s]
            receiver_link[i] = link
            length_node[i] = length_n[link]
        else:
            receiver[i] = i
            receiver_link[i] = -1
            length_node[i] = 1.0

    n_roots = _breadth_first(padded_receiver, pad, offsets_by_id, order, n_nodes)
    _accumulate(order, n_roots, receiver, cell_area, area)
    return n_roots


@_jit
def _powf(x, y):
    """C ``powf(x, y)`` on doubles rounded to single precision, as Landlab's Cython."""
    return np.float64(np.float32(x) ** np.float32(y))


@_jit
def _erode_fn(x, alpha, beta, n):
    return x - 1.0 + (alpha * _powf(x, n)) - beta


@_jit
def _brentq(xa, xb, alpha, beta, n):
    """SciPy's ``brentq`` (C, Charles Harris) on :func:`_erode_fn`, with its default tolerances."""
    xtol = _BRENT_XTOL
    rtol = _BRENT_RTOL
    xpre = xa
    xcur = xb
    xblk = 0.0
    fblk = 0.0
    spre = 0.0
    scur = 0.0
    fpre = _erode_fn(xpre, alpha, beta, n)
    fcur = _erode_fn(xcur, alpha, beta, n)
    if fpre * fcur > 0:
        raise ValueError("f(a) and f(b) must have different signs")
    if fpre == 0:
        return xpre
    if fcur == 0:
        return xcur
    for _ in range(_BRENT_MAXITER):
        if fpre != 0 and fcur != 0 and (math.copysign(1.0, fpre) != math.copysign(1.0, fcur)):
            xblk = xpre
            fblk = fpre
            scur = xcur - xpre
            spre = scur
        if abs(fblk) < abs(fcur):
            xpre = xcur
            xcur = xblk
            xblk = xpre
            fpre = fcur
            fcur = fblk
            fblk = fpre
        delta = (xtol + rtol * abs(xcur)) / 2
        sbis = (xblk - xcur) / 2
        if fcur == 0 or abs(sbis) < delta:
            return xcur
        if abs(spre) > delta and abs(fcur) < abs(fpre):
            if xpre == xblk:
                # interpolate
                stry = -fcur * (xcur - xpre) / (fcur - fpre)
            else:
                # extrapolate
                dpre = (fpre - fcur) / (xpre - xcur)
                dblk = (fblk - fcur) / (xblk - xcur)
                stry = -fcur * (fblk * dblk - fpre * dpre) / (dblk * dpre * (fblk - fpre))
            a = abs(spre)
            b = 3 * abs(sbis) - delta
            if 2 * abs(stry) < (a if a < b else b):
                # good short step
                spre = scur
                scur = stry
            else:
                spre = sbis
                scur = sbis
        else:
            spre = sbis
            scur = sbis
        xpre = xcur
        fpre = fcur
        if abs(scur) > delta:
            xcur += scur
        else:
            xcur += delta if sbis > 0 else -delta
        fcur = _erode_fn(xcur, alpha, beta, n)
    raise RuntimeError("brentq failed to converge after 100 iterations")


@_jit
def _erode(
    z,
    order,
    n_roots,
    receiver,
    k_dt,
    area_m,
    length_node,
    alpha,
    factor,
    thresh_dt,
    n,
    core,
    uplift,
):
    """Step 4 (FastscapeEroder.run_one_step after its ``np.power(A, m)``), then the uplift if any.

    ``length_node`` is L**n of each node's link to its receiver (1 at base-level nodes).
    """
    n_nodes = z.size
    if n == 1.0 and thresh_dt == 0.0:
        # beta = 0 / (z - z_r) = 0, so x = (1 + 0) / (1 + alpha) does not depend on z;
        # and the routing made every node but the base-level ones (first in ``order``)
        # drain to a strictly lower receiver, so Landlab's "alpha = 0 where
        # z < z[receiver]" never applies
        for i in range(n_nodes):
            a = k_dt[i] * area_m[i] / length_node[i]
            alpha[i] = a
            factor[i] = (1.0 + 0.0) / (1.0 + a)
        for k in range(n_roots, n_nodes):
            src = order[k]
            dst = receiver[src]
            z_old = z[src]
            z_down = z[dst]
            # erode_fn(1, alpha, 0, 1) = 1 - 1 + alpha * powf(1, 1) - 0 = alpha
            if z_old > z_down and alpha[src] > 0:
                x = factor[src]
                if x > 0:
                    z[src] = z_down + x * (z_old - z_down)
                else:
                    z[src] = z_down + 1.0e-15
    else:
        for i in range(n_nodes):
            a = k_dt[i] * area_m[i] / length_node[i]
            if z[i] < z[receiver[i]]:
                a = 0.0
            alpha[i] = a
        n_is_one = n == 1.0
        for k in range(n_roots, n_nodes):
            src = order[k]
            dst = receiver[src]
            if src != dst and z[src] > z[dst]:
                z_old = z[src]
                z_down = z[dst]
                z_diff = z_old - z_down
                if n_is_one:
                    alpha_param = alpha[src]  # * powf(z_diff, 0) == * 1
                    beta = thresh_dt / z_diff
                    check = 1.0 - 1.0 + alpha_param - beta  # erode_fn(1, ...): powf(1, 1) == 1
                else:
                    alpha_param = alpha[src] * _powf(z_diff, n - 1.0)
                    beta = thresh_dt / z_diff
                    check = _erode_fn(1.0, alpha_param, beta, n)
                if check > 0:
                    if n_is_one:
                        x = (1.0 + beta) / (1.0 + alpha_param)
                    else:
                        x = _brentq(0.0, 1.0, alpha_param, beta, n)
                    if x > 0:
                        z[src] = z_down + x * (z_old - z_down)
                    else:
                        z[src] = z_down + 1.0e-15
    if uplift != 0.0:
        for k in range(core.size):
            z[core[k]] += uplift


class NumbaStreamPowerErosion:
    """Compiled ``FlowAccumulator`` + ``FastscapeEroder`` steps on a raster grid.

    Same results as Landlab's loop (see the module docstring).

    Parameters
    ----------
    grid : landlab.RasterModelGrid
        Its topology and boundary conditions are read once, here.
    k_sp : float or array of float
        Erodibility K, one value or one per node (``FastscapeEroder``'s ``K_sp``).
    m_sp, n_sp : float
        Exponents on drainage area and on slope (n_sp > 0; n_sp == 1 has a closed
        form, other values are solved by Brent's method as in Landlab, much slower).
    threshold_sp : float
        Erosion threshold (>= 0), one value.
    flow_director : str
        "D4" (``FlowDirectorSteepest``, Landlab's default) or "D8" (``FlowDirectorD8``).

    Attributes
    ----------
    receivers, links_to_receiver, steepest_slope, drainage_area : ndarray
        The routing of the last step (done before that step's erosion), as Landlab's
        ``flow__receiver_node``, ``flow__link_to_receiver_node`` (-1 where none; with
        D8 a D8 index, diagonals after links), ``topographic__steepest_slope`` and
        ``drainage_area`` (m^2) would be.
    upstream_order : ndarray
        The nodes, each after its receiver (not Landlab's ``flow__upstream_node_order``).

    Examples
    --------
    The example of Landlab's ``FastscapeEroder`` docstring (D8, K_sp = 1, one step of 1):

    >>> import numpy as np
    >>> from landlab import RasterModelGrid
    >>> grid = RasterModelGrid((5, 5), xy_spacing=10.0)
    >>> z = np.array([
    ...     [7.0, 7.0, 7.0, 7.0, 7.0],
    ...     [7.0, 5.0, 3.2, 6.0, 7.0],
    ...     [7.0, 2.0, 3.0, 5.0, 7.0],
    ...     [7.0, 1.0, 1.9, 4.0, 7.0],
    ...     [7.0, 0.0, 7.0, 7.0, 7.0],
    ... ]).ravel()
    >>> eroder = NumbaStreamPowerErosion(grid, k_sp=1.0, flow_director="D8")
    >>> eroder.run(z, n_steps=1, dt=1.0)
    >>> z
    array([7.        , 7.        , 7.        , 7.        , 7.        ,
           7.        , 2.92996598, 2.02996598, 4.01498299, 7.        ,
           7.        , 0.85993197, 1.87743897, 3.28268321, 7.        ,
           7.        , 0.28989795, 0.85403051, 2.42701526, 7.        ,
           7.        , 0.        , 7.        , 7.        , 7.        ])
    >>> eroder.drainage_area.reshape(5, 5)[1:4, 1:4]
    array([[100., 200., 100.],
           [400., 100., 100.],
           [600., 300., 100.]])
    """

    def __init__(
        self,
        grid,
        k_sp: float | np.ndarray = 0.001,
        m_sp: float = 0.5,
        n_sp: float = 1.0,
        threshold_sp: float = 0.0,
        flow_director: str = "D4",
    ) -> None:
        from landlab import RasterModelGrid

        if not isinstance(grid, RasterModelGrid):
            raise TypeError(f"NumbaStreamPowerErosion needs a RasterModelGrid, got {type(grid).__name__}")
        if flow_director not in FLOW_DIRECTORS:
            raise ValueError(f"flow_director must be one of {', '.join(FLOW_DIRECTORS)}, got {flow_director!r}")
        if not n_sp > 0:
            raise ValueError(f"n_sp must be > 0, got {n_sp!r}")
        if not np.isfinite(m_sp):
            raise ValueError(f"m_sp must be finite, got {m_sp!r}")
        if np.ndim(threshold_sp) != 0 or not threshold_sp >= 0:
            raise ValueError(f"threshold_sp must be a scalar >= 0, got {threshold_sp!r}")
        n_nodes = grid.number_of_nodes
        k = np.asarray(k_sp, dtype=np.float64)
        if k.ndim not in (0, 1) or (k.ndim == 1 and k.size != n_nodes):
            raise ValueError(f"k_sp must be a scalar or one value per node ({n_nodes}), got shape {k.shape}")
        self._grid = grid
        self._k = np.ascontiguousarray(np.broadcast_to(k, n_nodes))
        self._m = float(m_sp)
        self._n = float(n_sp)
        self._threshold = float(threshold_sp)
        self.flow_director = FLOW_DIRECTORS[flow_director]
        self._topology(grid)

        self._pad = int(np.abs(self._offsets).max())
        self._padded_receiver = np.full(n_nodes + 2 * self._pad, -1, dtype=np.int64)
        self._padded_receiver[self._pad : self._pad + n_nodes] = np.arange(n_nodes)
        self.links_to_receiver = np.full(n_nodes, -1, dtype=np.int64)
        self.steepest_slope = np.zeros(n_nodes)
        self._slot = np.full(n_nodes, -1, dtype=np.int64)
        # the order, plus the spare entries that the branch-free breadth-first search writes to
        self._order = np.arange(n_nodes + self._offsets.size, dtype=np.int64)
        self._n_roots = n_nodes
        self.drainage_area = self._cell_area.copy()
        self._area_m = np.zeros(n_nodes)
        self._length_node = np.ones(n_nodes)
        self._alpha = np.zeros(n_nodes)
        self._factor = np.zeros(n_nodes)

    def _topology(self, grid) -> None:
        n_nodes = grid.number_of_nodes
        n_cols = grid.shape[1]
        status = np.asarray(grid.status_at_node)
        if self.flow_director == "D4":
            # FlowDirectorSteepest: the active links, in increasing id order
            edges = np.asarray(grid.active_links, dtype=np.int64)
            tails = np.asarray(grid.node_at_link_tail)[edges]
            heads = np.asarray(grid.node_at_link_head)[edges]
            # Landlab's raster gradient multiplies the difference by 1 / dx or 1 / dy
            scale = np.where(heads - tails == 1, 1.0 / float(grid.dx), 1.0 / float(grid.dy))
            self._divide = False
            # at a node, the links down, left, right, up come in this order
            offsets = [-n_cols, -1, 1, n_cols]
        else:
            # FlowDirectorD8: every link and diagonal (links first) that is active
            edges = np.flatnonzero(np.asarray(grid.status_at_d8) == _ACTIVE_LINK).astype(np.int64)
            nodes = np.asarray(grid.nodes_at_d8)[edges]
            tails, heads = nodes[:, 0], nodes[:, 1]
            # the difference divided by the length (NumPy's true division)
            scale = np.asarray(grid.length_of_d8, dtype=np.float64)[edges]
            self._divide = True
            # then the diagonals from the lower left, lower right, to the upper left, upper right
            offsets = [-n_cols, -1, 1, n_cols, -n_cols - 1, -n_cols + 1, n_cols - 1, n_cols + 1]
        self._offsets = np.array(offsets, dtype=np.int64)
        n_slots = self._offsets.size
        if np.unique(self._offsets).size != n_slots:
            raise ValueError(f"the grid is too narrow for {self.flow_director} routing: {grid.shape}")
        self._offsets_by_id = np.sort(self._offsets)

        # each end of each link, in the order Landlab's loop visits them
        node = np.concatenate((tails, heads)).astype(np.int64)
        other = np.concatenate((heads, tails)).astype(np.int64)
        position = np.tile(np.arange(edges.size), 2)
        slot = np.searchsorted(self._offsets_by_id, other - node)
        slot = np.argsort(self._offsets)[np.minimum(slot, n_slots - 1)]
        if np.any(self._offsets[slot] != other - node):
            raise ValueError("unexpected link topology: not a Landlab raster grid?")
        sort = np.lexsort((position, node))
        same_node = node[sort][1:] == node[sort][:-1]
        if np.any(same_node & (slot[sort][1:] <= slot[sort][:-1])):
            raise ValueError("unexpected link order: not a Landlab raster grid?")
        self._valid = np.zeros((n_slots, n_nodes), dtype=np.bool_)
        self._scale = np.ones((n_slots, n_nodes))
        self._edge = np.full((n_slots, n_nodes), -1, dtype=np.int64)
        self._valid[slot, node] = True
        self._scale[slot, node] = np.tile(scale, 2)
        self._edge[slot, node] = np.tile(edges, 2)

        baselevel = (status == _FIXED_VALUE) | (status == _FIXED_GRADIENT)
        self._valid[:, baselevel] = False  # Landlab resets them to be their own receivers
        self._core = np.flatnonzero(status == _CORE).astype(np.int64)
        # FlowAccumulator: cell area at nodes (0 where no cell), 0 at closed nodes
        cell_area = np.array(grid.cell_area_at_node, dtype=np.float64)
        cell_area[status == _CLOSED] = 0.0
        self._cell_area = cell_area
        # FastscapeEroder: length_of_d8 ** n, the NumPy operation Landlab applies to these lengths
        self._length_n = np.ascontiguousarray(np.asarray(grid.length_of_d8, dtype=np.float64) ** self._n)

    @property
    def grid(self):
        return self._grid

    @property
    def receivers(self) -> np.ndarray:
        """The last routing's receiver of each node (itself at base-level nodes and pits)."""
        return self._padded_receiver[self._pad : self._pad + self._grid.number_of_nodes]

    @property
    def upstream_order(self) -> np.ndarray:
        """The last routing's nodes, each after its receiver (base-level nodes first).

        A breadth-first order, not Landlab's depth-first ``flow__upstream_node_order``:
        any order with receivers before donors gives the same erosion, and the drainage
        areas are summed in Landlab's order all the same.
        """
        return self._order[: self._grid.number_of_nodes]

    def route(self, z: np.ndarray) -> None:
        """Route the flow on ``z`` and accumulate the drainage area, without eroding."""
        self._route(self._check(z), 0.0)

    def _check(self, z: np.ndarray) -> np.ndarray:
        if not isinstance(z, np.ndarray) or z.dtype != np.float64 or not z.flags.c_contiguous:
            raise TypeError("z must be a contiguous float64 array")
        if z.size != self._grid.number_of_nodes:
            raise ValueError(f"z must have one value per node ({self._grid.number_of_nodes}), got {z.size}")
        return z.reshape(-1)

    def _route(self, z: np.ndarray, uplift: float) -> None:
        self._n_roots = _route(
            z,
            self._offsets,
            self._valid,
            self._scale,
            self._edge,
            self._divide,
            self._core,
            uplift,
            self.steepest_slope,
            self._slot,
            self.links_to_receiver,
            self._padded_receiver,
            self._pad,
            self._offsets_by_id,
            self._order,
            self._cell_area,
            self.drainage_area,
            self._length_n,
            self._length_node,
        )

    def run(
        self, z: np.ndarray, n_steps: int, dt: float, uplift_per_step: float = 0.0, uplift_before: bool = False
    ) -> None:
        """Erode the node elevations ``z`` (m) in place for ``n_steps`` steps of ``dt``.

        Each step routes the flow, erodes, and then adds ``uplift_per_step`` to the
        core nodes (with ``uplift_before``, adds it first, before the routing).
        No uplift at all if ``uplift_per_step`` is 0.
        """
        z = self._check(z)
        if not isinstance(n_steps, (int, np.integer)) or isinstance(n_steps, bool) or n_steps < 0:
            raise ValueError(f"n_steps must be an integer >= 0, got {n_steps!r}")
        dt = float(dt)
        uplift = float(uplift_per_step)
        before, after = (uplift, 0.0) if uplift_before else (0.0, uplift)
        k_dt = self._k * dt  # Landlab: K[...] * dt * A**m / L**n, left to right
        thresh_dt = self._threshold * dt
        receivers = self.receivers
        for _ in range(n_steps):
            self._route(z, before)
            # Landlab's own call, on the whole array (NumPy's SIMD pow is not libm's)
            np.power(self.drainage_area, self._m, out=self._area_m)
            _erode(
                z,
                self._order,
                self._n_roots,
                receivers,
                k_dt,
                self._area_m,
                self._length_node,
                self._alpha,
                self._factor,
                thresh_dt,
                self._n,
                self._core,
                after,
            )
