"""The compiled stream-power erosion loop (surveillance_env._erosion) against Landlab's."""

import platform

import numpy as np
import pytest
from scipy import ndimage

landlab = pytest.importorskip("landlab")

from landlab import HexModelGrid, RasterModelGrid  # noqa: E402
from landlab.components import FastscapeEroder, FlowAccumulator  # noqa: E402

from surveillance_env._erosion import NumbaStreamPowerErosion  # noqa: E402

# Same operations in the same order, no fused multiply-adds: bit for bit on x86-64;
# elsewhere Landlab's compiled kernels may fuse, so only nearly equal.
BIT_FOR_BIT = platform.machine().lower() in ("x86_64", "amd64")

LANDLAB_DIRECTOR = {"D4": "FlowDirectorSteepest", "D8": "FlowDirectorD8"}


def _assert_same(actual, expected):
    if BIT_FOR_BIT:
        np.testing.assert_array_equal(actual, expected)
    else:
        np.testing.assert_allclose(actual, expected, rtol=1e-12, atol=1e-9)


def valley_surface(seed, shape=(100, 100), relief=200.0, smoothing=3.0):
    """Smoothed noise turned into ridges and valleys: relief * (1 - noise)^2, noise in [0, 1]."""
    noise = ndimage.gaussian_filter(np.random.default_rng(seed).random(shape), smoothing, mode="wrap")
    noise = (noise - noise.min()) / (noise.max() - noise.min())
    return (relief * (1.0 - noise) ** 2).ravel()


def uniform_surface(seed, shape=(100, 100), relief=200.0):
    return relief * np.random.default_rng(seed).random(shape[0] * shape[1])


def make_grid(shape, spacing=10.0, edges="open"):
    """A raster grid; ``edges``: "open" (Landlab's default, fixed value), "closed", or a mix."""
    grid = RasterModelGrid(shape, xy_spacing=spacing)
    if edges == "closed":
        grid.set_closed_boundaries_at_grid_edges(True, True, True, True)
    elif edges == "one_open":  # right, top, left closed: drains to the bottom edge only
        grid.set_closed_boundaries_at_grid_edges(True, True, True, False)
    elif edges == "mixed":
        # closed right edge, a fixed-gradient left edge, a closed and a fixed-value interior node
        grid.set_closed_boundaries_at_grid_edges(True, False, False, False)
        grid.status_at_node[grid.nodes_at_left_edge] = grid.BC_NODE_IS_FIXED_GRADIENT
        n_cols = shape[1]
        grid.status_at_node[(shape[0] // 3) * n_cols + n_cols // 3] = grid.BC_NODE_IS_CLOSED
        grid.status_at_node[(shape[0] // 2) * n_cols + n_cols // 2] = grid.BC_NODE_IS_FIXED_VALUE
    else:
        assert edges == "open"
    return grid


#: The loops' settings beyond the surface and the schedule (the package's defaults).
LOOP_DEFAULTS = dict(
    uplift_before=False, director="D4", spacing=10.0, edges="open", k_sp=0.3, m_sp=0.5, n_sp=1.0, threshold_sp=0.0
)


def landlab_loop(z0, shape, n_steps, dt, uplift, **options):
    """Landlab's loop; returns the grid (elevations and the last step's routing in its fields)."""
    o = {**LOOP_DEFAULTS, **options}
    uplift_before, director, spacing, edges = o["uplift_before"], o["director"], o["spacing"], o["edges"]
    k_sp, m_sp, n_sp, threshold_sp = o["k_sp"], o["m_sp"], o["n_sp"], o["threshold_sp"]
    grid = make_grid(shape, spacing, edges)
    z = grid.add_field("topographic__elevation", z0.copy(), at="node")
    fa = FlowAccumulator(grid, flow_director=LANDLAB_DIRECTOR[director])
    sp = FastscapeEroder(grid, K_sp=k_sp, m_sp=m_sp, n_sp=n_sp, threshold_sp=threshold_sp)
    for _ in range(n_steps):
        if uplift_before:
            z[grid.core_nodes] += uplift
        fa.run_one_step()
        sp.run_one_step(dt)
        if not uplift_before:
            z[grid.core_nodes] += uplift
    return grid


def numba_loop(z0, shape, n_steps, dt, uplift, **options):
    o = {**LOOP_DEFAULTS, **options}
    uplift_before, director, spacing, edges = o["uplift_before"], o["director"], o["spacing"], o["edges"]
    k_sp, m_sp, n_sp, threshold_sp = o["k_sp"], o["m_sp"], o["n_sp"], o["threshold_sp"]
    grid = make_grid(shape, spacing, edges)
    eroder = NumbaStreamPowerErosion(grid, k_sp, m_sp, n_sp, threshold_sp, flow_director=director)
    z = z0.copy()
    eroder.run(z, n_steps, dt, uplift, uplift_before)
    return z, eroder


def _assert_valid_order(eroder):
    order = eroder.upstream_order
    receivers = eroder.receivers
    assert np.array_equal(np.sort(order), np.arange(order.size))
    position = np.empty_like(order)
    position[order] = np.arange(order.size)
    donor = receivers != np.arange(receivers.size)
    assert np.all(position[receivers[donor]] < position[donor])  # receivers first


# -- the flood task's loop, 100 steps on 100 x 100 nodes ------------------------------------


@pytest.mark.parametrize("edges", ["closed", "open"])
@pytest.mark.parametrize(("surface", "seed"), [(valley_surface, 0), (valley_surface, 1), (uniform_surface, 2)])
def test_d4_loop_matches_landlab_bit_for_bit(surface, seed, edges):
    z0 = surface(seed)
    reference = landlab_loop(z0, (100, 100), 100, 0.5, 0.001 * 0.5, edges=edges)
    z, eroder = numba_loop(z0, (100, 100), 100, 0.5, 0.001 * 0.5, edges=edges)
    z_ref = reference.at_node["topographic__elevation"]
    _assert_same(z, z_ref)
    assert np.abs(z_ref - z0).max() > 1.0  # it did erode
    # and the last step's routing, too
    np.testing.assert_array_equal(eroder.receivers, reference.at_node["flow__receiver_node"])
    _assert_same(eroder.drainage_area, reference.at_node["drainage_area"])


@pytest.mark.parametrize("edges", ["open", "closed"])
@pytest.mark.parametrize("seed", [3, 4])
def test_d8_terrain_loop_matches_landlab_bit_for_bit(seed, edges):
    # the terrain generator's settings: D8, uplift before routing, K 0.05, 1 yr steps
    z0 = valley_surface(seed, relief=20.0)
    kw = dict(director="D8", edges=edges, k_sp=0.05, uplift_before=True)
    reference = landlab_loop(z0, (100, 100), 50, 1.0, 0.1, **kw)
    z, eroder = numba_loop(z0, (100, 100), 50, 1.0, 0.1, **kw)
    _assert_same(z, reference.at_node["topographic__elevation"])
    assert np.abs(z - z0).max() > 1.0
    np.testing.assert_array_equal(eroder.receivers, reference.at_node["flow__receiver_node"])


# -- one step: the routing --------------------------------------------------------------------


def _integer_surface(seed, shape):
    """Elevations 0..4 m: many flats and equal slopes, where the first link in Landlab's order wins."""
    return np.random.default_rng(seed).integers(0, 5, shape[0] * shape[1]).astype(float)


@pytest.mark.parametrize("director", ["D4", "D8"])
@pytest.mark.parametrize("edges", ["open", "closed", "mixed"])
@pytest.mark.parametrize("surface", ["valleys", "uniform", "integers"])
def test_one_step_routing_matches_landlab(surface, edges, director):
    shape = (40, 50)
    z0 = {
        "valleys": valley_surface(5, shape),
        "uniform": uniform_surface(6, shape),
        "integers": _integer_surface(7, shape),
    }[surface]
    reference = landlab_loop(z0, shape, 1, 0.5, 0.0, director=director, edges=edges)
    z, eroder = numba_loop(z0, shape, 1, 0.5, 0.0, director=director, edges=edges)
    np.testing.assert_array_equal(eroder.receivers, reference.at_node["flow__receiver_node"])
    np.testing.assert_array_equal(eroder.links_to_receiver, reference.at_node["flow__link_to_receiver_node"])
    _assert_same(eroder.steepest_slope, reference.at_node["topographic__steepest_slope"])
    _assert_same(eroder.drainage_area, reference.at_node["drainage_area"])
    _assert_same(z, reference.at_node["topographic__elevation"])
    _assert_valid_order(eroder)
    n_donors = np.bincount(eroder.receivers, minlength=z.size) - 1 * (eroder.receivers == np.arange(z.size))
    assert n_donors.max() >= 2  # a real network, with confluences


def test_route_alone_gives_the_routing_of_the_surface():
    shape = (30, 30)
    z0 = valley_surface(8, shape)
    reference = landlab_loop(z0, shape, 1, 0.5, 0.0, edges="closed")
    grid = make_grid(shape, edges="closed")
    eroder = NumbaStreamPowerErosion(grid, 0.3, 0.5, 1.0)
    z = z0.copy()
    eroder.route(z)
    np.testing.assert_array_equal(z, z0)  # no erosion
    np.testing.assert_array_equal(eroder.receivers, reference.at_node["flow__receiver_node"])
    _assert_same(eroder.drainage_area, reference.at_node["drainage_area"])
    # every core cell drains to one pit (no outlet: closed edges), the closed nodes have no area
    pits = eroder.receivers == np.arange(z.size)
    assert eroder.drainage_area[pits].sum() == 100.0 * 28 * 28
    assert np.all(eroder.drainage_area[grid.closed_boundary_nodes] == 0.0)


# -- off the flood task's settings ---------------------------------------------------------------

OTHER_CASES = {
    # n != 1: Brent's method, as Landlab with SciPy's brentq and C powf
    "n=2": dict(n_sp=2.0, k_sp=0.01, edges="closed"),
    "n=0.7, D8": dict(n_sp=0.7, k_sp=0.05, director="D8", uplift_before=True),
    # an erosion threshold, with n = 1 and not
    "threshold": dict(threshold_sp=5.0),
    "threshold, n=1.5, D8": dict(threshold_sp=2.0, n_sp=1.5, k_sp=0.05, director="D8"),
    "K per node, m=0.37": dict(k_sp=np.linspace(0.1, 0.5, 30 * 36), m_sp=0.37),
    # cell areas and diagonal lengths that are not integers: the order of the sums matters
    "spacing 0.1, D8": dict(spacing=0.1, director="D8"),
    "spacing (3, 7)": dict(spacing=(3.0, 7.0), edges="one_open"),
    "spacing (0.3, 0.7), D8": dict(spacing=(0.3, 0.7), director="D8", edges="mixed"),
    "mixed edges": dict(edges="mixed"),
}


@pytest.mark.parametrize("case", list(OTHER_CASES))
def test_other_settings_match_landlab(case):
    shape = (30, 36)
    kw = dict(OTHER_CASES[case])
    if isinstance(kw.get("k_sp"), np.ndarray):
        assert kw["k_sp"].size == shape[0] * shape[1]
    n_steps = 10 if kw.get("n_sp", 1.0) != 1.0 else 30
    z0 = valley_surface(9, shape, smoothing=2.0)
    reference = landlab_loop(z0, shape, n_steps, 0.5, 0.0005, **kw)
    z, eroder = numba_loop(z0, shape, n_steps, 0.5, 0.0005, **kw)
    _assert_same(z, reference.at_node["topographic__elevation"])
    _assert_same(eroder.drainage_area, reference.at_node["drainage_area"])
    np.testing.assert_array_equal(eroder.receivers, reference.at_node["flow__receiver_node"])
    assert np.abs(z - z0).max() > 1.0


def test_threshold_stops_erosion_where_stream_power_is_below_it():
    shape = (30, 36)
    z0 = valley_surface(10, shape, smoothing=2.0)
    z_free, _ = numba_loop(z0, shape, 5, 0.5, 0.0)
    z_thr, _ = numba_loop(z0, shape, 5, 0.5, 0.0, threshold_sp=1e9)
    np.testing.assert_array_equal(z_thr, z0)
    assert np.all(z_free <= z0) and np.any(z_free < z0 - 1.0)


# -- the object ---------------------------------------------------------------------------------


def test_reused_eroder_gives_what_a_fresh_one_gives():
    shape = (30, 30)
    grid = make_grid(shape, edges="closed")
    eroder = NumbaStreamPowerErosion(grid, 0.3, 0.5, 1.0, flow_director="D8")
    first = valley_surface(11, shape)
    eroder.run(first.copy(), 20, 0.5, 0.0005)
    z0 = valley_surface(12, shape)
    z = z0.copy()
    eroder.run(z, 20, 0.5, 0.0005)
    z_fresh, _ = numba_loop(z0, shape, 20, 0.5, 0.0005, director="D8", edges="closed")
    np.testing.assert_array_equal(z, z_fresh)
    # steps can be split across calls
    z_split = z0.copy()
    eroder.run(z_split, 7, 0.5, 0.0005)
    eroder.run(z_split, 13, 0.5, 0.0005)
    np.testing.assert_array_equal(z_split, z_fresh)


def test_uplift_only_and_no_steps():
    shape = (10, 12)
    grid = make_grid(shape)
    z0 = uniform_surface(13, shape)
    eroder = NumbaStreamPowerErosion(grid, k_sp=0.0)
    z = z0.copy()
    eroder.run(z, 0, 1.0, 5.0)
    np.testing.assert_array_equal(z, z0)
    eroder.run(z.reshape(shape), 3, 1.0, 0.25)  # a 2-D view of the nodes works in place too
    expected = z0.copy()
    for _ in range(3):
        expected[grid.core_nodes] += 0.25
    np.testing.assert_array_equal(z, expected)


@pytest.mark.parametrize(
    "kw",
    [
        dict(n_sp=0.0),
        dict(n_sp=-1.0),
        dict(m_sp=np.nan),
        dict(threshold_sp=-1.0),
        dict(threshold_sp=np.ones(3)),
        dict(k_sp=np.ones(7)),
        dict(flow_director="Dinf"),
    ],
)
def test_bad_parameters_raise(kw):
    with pytest.raises(ValueError):
        NumbaStreamPowerErosion(make_grid((5, 6)), **kw)


def test_bad_grids_and_arrays_raise():
    with pytest.raises(TypeError):
        NumbaStreamPowerErosion(HexModelGrid((4, 4)))
    with pytest.raises(ValueError):
        NumbaStreamPowerErosion(RasterModelGrid((4, 2)), flow_director="D8")  # diagonals alias links
    eroder = NumbaStreamPowerErosion(make_grid((5, 6)))
    with pytest.raises(TypeError):
        eroder.run(np.zeros(30, dtype=np.float32), 1, 1.0)
    with pytest.raises(TypeError):
        eroder.run(np.zeros(60)[::2], 1, 1.0)
    with pytest.raises(ValueError):
        eroder.run(np.zeros(31), 1, 1.0)
    with pytest.raises(ValueError):
        eroder.run(np.zeros(30), -1, 1.0)
