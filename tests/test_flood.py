"""The flood task: eroded terrain, dam-break flow (compiled solver vs Landlab's), episode mechanics."""

import platform

import numpy as np
import pytest
from scipy import ndimage

landlab = pytest.importorskip("landlab")

from landlab import RasterModelGrid  # noqa: E402
from landlab.components import OverlandFlow  # noqa: E402

from surveillance_env._overland import NumbaOverlandFlow  # noqa: E402
from surveillance_env.flood import FloodParams, FloodWorld  # noqa: E402
from surveillance_env.terrain import Terrain, TerrainParams  # noqa: E402

CELL_AREA_M2 = 100.0


@pytest.fixture(scope="module")
def world():
    return FloodWorld(2)


def _channel_stats(terrain):
    """(max drainage area in cells, fraction of channel nodes, mean incision of channels in m)."""
    z = terrain.elevation
    area = terrain.grid.at_node["drainage_area"].reshape(z.shape) / terrain.spacing_m**2
    channel = area >= 50
    incision = (ndimage.uniform_filter(z, 3, mode="nearest") - z)[channel].mean()
    return area.max(), channel.mean(), incision


# -- terrain ---------------------------------------------------------------------------------


def test_terrain_relief_and_valley_network_over_seeds():
    terrain = Terrain((100, 100), 10.0)
    flat_noise = Terrain((100, 100), 10.0, TerrainParams(erosion_steps=0))
    reliefs = []
    for seed in range(20):
        z = terrain.generate(np.random.default_rng(seed))
        reliefs.append(z.max() - z.min())
        if seed < 5:
            max_area, channel_fraction, incision = _channel_stats(terrain)
            # water gathers: a few nodes drain hundreds of cells, channels are narrow
            assert max_area >= 300
            assert 0.02 <= channel_fraction <= 0.10
            # and erosion carved them: channels sit well below their neighbours,
            # more than on the same noise left uneroded
            flat_noise.generate(np.random.default_rng(seed))
            incision_noise = _channel_stats(flat_noise)[2]
            assert incision > 0.3
            assert incision > 1.5 * incision_noise
    reliefs = np.array(reliefs)
    assert np.all((reliefs >= 10) & (reliefs <= 30)), reliefs
    assert np.ptp(reliefs) > 0  # every seed its own surface


def test_terrain_boundaries_are_open_and_fixed():
    terrain = Terrain((100, 100), 10.0)
    grid = terrain.grid
    assert np.all(grid.status_at_node[grid.boundary_nodes] == grid.BC_NODE_IS_FIXED_VALUE)
    z0 = terrain.generate(np.random.default_rng(3)).copy()
    # the core was uplifted 50 yr x 0.1 m/yr minus erosion; the boundary ring is the raw noise
    noise = Terrain((100, 100), 10.0, TerrainParams(erosion_steps=0)).generate(np.random.default_rng(3))
    ring = np.ones((100, 100), bool)
    ring[1:-1, 1:-1] = False
    np.testing.assert_array_equal(z0[ring], noise[ring])
    assert np.all(z0[1:-1, 1:-1] <= noise[1:-1, 1:-1] + 5.0 + 1e-9)


# -- the flow solver -------------------------------------------------------------------------


def test_numba_solver_reproduces_landlab_docstring_example():
    # the worked example of Landlab's OverlandFlow: a plane dipping to the south
    def plane():
        grid = RasterModelGrid((4, 5))
        grid.at_node["topographic__elevation"] = np.repeat([0.0, 1.0, 2.0, 3.0], 5)
        grid.at_node["surface_water__depth"] = np.repeat([0.0, 0.0, 0.0, 0.1], 5)
        return grid

    grid, reference = plane(), plane()
    NumbaOverlandFlow(grid, steep_slopes=True).run_one_step()
    # the depths Landlab's docstring prints (4 significant digits)
    expected = np.repeat([1e-5, 1e-5, 1e-5, 1.0001e-1], 5)
    expected[11:14] = 2.001e-2
    np.testing.assert_allclose(grid.at_node["surface_water__depth"], expected, rtol=1e-3)
    q = grid.at_link["surface_water__discharge"]
    assert np.all(q[grid.horizontal_links] == 0.0) and np.all(q[grid.vertical_links] <= 0.0)
    OverlandFlow(reference, steep_slopes=True).run_one_step()
    np.testing.assert_allclose(
        grid.at_node["surface_water__depth"], reference.at_node["surface_water__depth"], rtol=0, atol=1e-15
    )


# The terrains the two solvers are compared on: FloodParams keywords per case (a new
# terrain generator gets its entry here).
SOLVER_TERRAINS = {"default": {}}


def _dam_break_pair(seed, n_updates, **flood_kw):
    """Depths and discharges after each update of the same dam break, Landlab vs numba."""
    depths = {}
    for solver in ("landlab", "numba"):
        w = FloodWorld(1, FloodParams(flow_solver=solver, **flood_kw))
        w.reset(np.random.default_rng(seed))
        out = []
        for _ in range(n_updates):
            w.update_cells()
            out.append((w.depth.copy(), w.grid.at_link["surface_water__discharge"].copy()))
        depths[solver] = out
    return depths["landlab"], depths["numba"]


@pytest.mark.parametrize("terrain", list(SOLVER_TERRAINS))
@pytest.mark.parametrize("seed", [11, 12])
def test_numba_solver_matches_landlab_over_a_whole_episode(terrain, seed):
    n_updates = FloodParams().episode_steps // FloodParams().update_every  # 100 updates of 10 s
    ref, fast = _dam_break_pair(seed, n_updates, **SOLVER_TERRAINS[terrain])
    assert len(ref) == len(fast) == 100
    worst = max(np.abs(a[0] - b[0]).max() for a, b in zip(ref, fast))
    assert worst < 1e-9  # m
    flooded = [(h > 0.05).sum() for h, _ in ref]
    assert flooded[-1] > 20 and len(set(flooded)) > 10  # the water spread, and kept changing
    if platform.machine().lower() in ("x86_64", "amd64"):
        # same operations in the same order, no fused multiply-adds, libm's cbrt: bit for bit
        for (h_ref, q_ref), (h_fast, q_fast) in zip(ref, fast):
            np.testing.assert_array_equal(h_fast, h_ref)
            np.testing.assert_array_equal(q_fast, q_ref)


def test_numba_solver_matches_landlab_with_closed_edges_and_no_steep_slopes():
    # the same scheme off the flood task's settings: closed edges and a closed interior
    # node, a rectangular grid, the plain (not steep_slopes) scheme, a per-link roughness
    z = Terrain((30, 40), 10.0).generate(np.random.default_rng(2)).ravel().copy()
    results = []
    for cls in (OverlandFlow, NumbaOverlandFlow):
        grid = RasterModelGrid((30, 40), xy_spacing=10.0)
        grid.add_field("topographic__elevation", z.copy(), at="node")
        grid.set_closed_boundaries_at_grid_edges(True, False, True, False)
        grid.status_at_node[12 * 40 + 13] = grid.BC_NODE_IS_CLOSED
        h = grid.add_zeros("surface_water__depth", at="node")
        h.reshape(30, 40)[14:16, 19:21] = 3.0
        n = np.linspace(0.01, 0.05, grid.number_of_links)
        flow = cls(grid, mannings_n=n, steep_slopes=False)
        for _ in range(5):
            flow.run_one_step(10.0)
        results.append(h.copy())
    assert np.abs(results[0] - results[1]).max() < 1e-9


def test_flat_ground_dam_break_is_symmetric_and_keeps_its_water():
    # nearly: steep_slopes resets depths below h_init to h_init / 1000, which makes a
    # little water at the wet front (~0.1 % here); a wrong flux would lose far more
    grid = RasterModelGrid((41, 41), xy_spacing=10.0)
    grid.add_zeros("topographic__elevation", at="node")
    h = grid.add_zeros("surface_water__depth", at="node")
    h.reshape(41, 41)[19:22, 19:22] = 2.0
    flow = NumbaOverlandFlow(grid, mannings_n=0.01, steep_slopes=True)
    v0 = h[grid.core_nodes].sum()
    for _ in range(8):
        flow.run_one_step(10.0)
        hh = h.reshape(41, 41)
        np.testing.assert_allclose(hh, hh[::-1, :], atol=1e-12)
        np.testing.assert_allclose(hh, hh.T, atol=1e-12)
        assert h[grid.core_nodes].sum() == pytest.approx(v0, rel=5e-3)
    assert (hh > 0.05).sum() > 9  # it spread out of the 3 x 3 dam
    assert hh[20, 20] < 2.0


def test_lake_at_rest_stays_at_rest():
    grid = RasterModelGrid((20, 20), xy_spacing=10.0)
    grid.add_zeros("topographic__elevation", at="node")
    grid.add_ones("surface_water__depth", at="node")
    flow = NumbaOverlandFlow(grid, mannings_n=0.01, steep_slopes=True)
    h0 = grid.at_node["surface_water__depth"].copy()
    flow.run_one_step(30.0)
    np.testing.assert_array_equal(grid.at_node["surface_water__depth"], h0)


# -- the flood world -------------------------------------------------------------------------


def test_reset_pours_the_dam_on_the_four_central_cells(world):
    world.reset(np.random.default_rng(0))
    assert np.argwhere(world.active).tolist() == [[49, 49], [49, 50], [50, 49], [50, 50]]
    np.testing.assert_allclose(world.depth[49:51, 49:51], 5.0 + 1e-5)
    assert world.elevation.shape == world.depth.shape == (100, 100)
    assert world.n_updates == 0 and world.steps == 0


def test_full_episode_depths_stay_finite_and_non_negative(world):
    world.reset(np.random.default_rng(1))
    actions = np.random.default_rng(2).integers(0, 2, size=(world.episode_steps, 2))
    for t in range(world.episode_steps):
        obs = world.step(actions[t])
        if world.steps % world.update_every == 0:
            d = world.depth
            assert np.all(np.isfinite(d)) and d.min() >= 0.0
            np.testing.assert_array_equal(world.active, d > world.params.detection_depth_m)
            assert not world.active[[0, -1], :].any() and not world.active[:, [0, -1]].any()
    assert world.truncated and world.n_updates == 100
    assert obs.images.shape == (2, 1, 30, 40) and np.all(np.isfinite(obs.reward_terms))


def test_water_volume_is_kept_until_it_reaches_the_edge():
    # the steep_slopes floor (depths below h_init reset to h_init / 1000) makes and destroys
    # a little water; Landlab's scheme is otherwise conservative
    w = FloodWorld(1)
    core = w.grid.core_nodes
    ring = np.zeros((100, 100), bool)
    ring[[1, -2], 1:-1] = ring[1:-1, [1, -2]] = True
    for seed in range(3):
        w.reset(np.random.default_rng(seed))
        h = w.grid.at_node["surface_water__depth"]
        v0 = h[core].sum() * CELL_AREA_M2
        for _ in range(30):
            w.update_cells()
            if (w.depth[ring] > 1e-3).any():
                break
            assert h[core].sum() * CELL_AREA_M2 == pytest.approx(v0, rel=0.05)
        assert v0 == pytest.approx(4 * 5.0 * CELL_AREA_M2 + 98 * 98 * 1e-5 * CELL_AREA_M2)


def test_cell_updates_land_exactly_every_100_steps(world):
    world.reset(np.random.default_rng(5))
    before = world.depth.copy()
    for t in range(1, 251):
        world.step(np.array([t % 2, 0]))
        assert world.n_updates == t // 100
        if t % 100 == 0:
            assert not np.array_equal(world.depth, before)
            before = world.depth.copy()
        else:
            np.testing.assert_array_equal(world.depth, before)


def _trajectory(w, seed, steps=250):
    obs = w.reset(np.random.default_rng(seed))
    out = [obs]
    actions = np.random.default_rng(seed + 1).integers(0, 2, size=(steps, w.n_drones))
    for a in actions:
        out.append(w.step(a))
    return out, w.elevation.copy(), w.depth.copy()


@pytest.mark.parametrize("solver", ["numba", "landlab"])
def test_reset_world_replays_a_fresh_world(solver):
    used = FloodWorld(2, FloodParams(flow_solver=solver))
    _trajectory(used, seed=8)
    used.depth[:] = 7.0  # even tampering with the old episode's water must not leak
    replay, z_used, d_used = _trajectory(used, seed=9)
    fresh, z_fresh, d_fresh = _trajectory(FloodWorld(2, FloodParams(flow_solver=solver)), seed=9)
    np.testing.assert_array_equal(z_used, z_fresh)
    np.testing.assert_array_equal(d_used, d_fresh)
    for a, b in zip(replay, fresh):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_different_seeds_give_different_floods(world):
    _, z1, d1 = _trajectory(world, seed=20, steps=100)
    _, z2, d2 = _trajectory(world, seed=21, steps=100)
    assert not np.array_equal(z1, z2) and not np.array_equal(d1, d2)


def test_params_accept_a_terrain_dict():
    p = FloodParams(terrain={"k_sp": 0.02})
    assert isinstance(p.terrain, TerrainParams) and p.terrain.k_sp == 0.02


@pytest.mark.parametrize(
    "kw",
    [
        {"n_cells": 0}, {"n_cells": 2}, {"update_every": 0}, {"episode_steps": 1.5},
        {"cell_size_m": 0.0}, {"flow_dt_s": -1.0}, {"mannings_n": 0.0}, {"dam_depth_m": -5.0},
        {"dam_size_cells": 99}, {"detection_depth_m": -0.01}, {"h_init_m": -1e-5},
        {"theta": 1.5}, {"alpha": 0.0}, {"steep_slopes": "yes"}, {"flow_solver": "fortran"},
        {"spinup_updates": -1}, {"terrain": {"bogus": 1}}, {"terrain": {"k_sp": -0.1}},
        {"terrain": {"min_frequency": 0.2, "max_frequency": 0.1}}, {"terrain": {"flow_director": "D6"}},
        {"terrain": {"erosion_steps": -1}}, {"terrain": {"relief_scale_m": 0.0}}, {"terrain": 3},
    ],
)
def test_bad_params_raise(kw):
    with pytest.raises(ValueError):
        FloodParams(**kw)


def test_flow_gravity_is_the_flood_solvers_own_parameter():
    # the drones' gravity_mps2 (turn rate) and the flood's flow_gravity_mps2 are distinct keywords
    from surveillance_env import SurveillanceEnv

    env = SurveillanceEnv("flood", 1, flow_gravity_mps2=9.0, gravity_mps2=9.5)
    assert env.world.params.flow_gravity_mps2 == 9.0
    assert env.world.aircraft.params.gravity_mps2 == 9.5
    env.reset(seed=0)
    assert env.world.flow._g == 9.0
    assert not hasattr(FloodParams(), "gravity_mps2")
    # and the flow depends on it: the same dam break under a weaker g spreads differently
    depths = []
    for g in (9.81, 5.0):
        w = FloodWorld(1, FloodParams(flow_gravity_mps2=g))
        w.reset(np.random.default_rng(0))
        w.update_cells()
        depths.append(w.depth.copy())
    assert not np.array_equal(*depths)
