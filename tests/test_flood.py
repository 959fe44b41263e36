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
from surveillance_env.terrain import (  # noqa: E402
    TERRAINS,
    Terrain,
    ThesisTerrainParams,
    ValleyTerrainParams,
    terrain_params,
)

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


def test_valley_terrain_relief_and_valley_network_over_seeds():
    terrain = Terrain((100, 100), 10.0, "valleys")
    flat_noise = Terrain((100, 100), 10.0, ValleyTerrainParams(erosion_steps=0))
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


def test_valley_terrain_boundaries_are_open_and_fixed():
    terrain = Terrain((100, 100), 10.0, "valleys")
    grid = terrain.grid
    assert np.all(grid.status_at_node[grid.boundary_nodes] == grid.BC_NODE_IS_FIXED_VALUE)
    z0 = terrain.generate(np.random.default_rng(3)).copy()
    # the core was uplifted 50 yr x 0.1 m/yr minus erosion; the boundary ring is the raw noise
    noise = Terrain((100, 100), 10.0, ValleyTerrainParams(erosion_steps=0)).generate(np.random.default_rng(3))
    ring = np.ones((100, 100), bool)
    ring[1:-1, 1:-1] = False
    np.testing.assert_array_equal(z0[ring], noise[ring])
    assert np.all(z0[1:-1, 1:-1] <= noise[1:-1, 1:-1] + 5.0 + 1e-9)


def _lowland_share(z):
    """Share of the nodes within 5 % of the relief above the lowest point."""
    return float((z < z.min() + 0.05 * (z.max() - z.min())).mean())


def test_thesis_terrain_is_the_default_with_closed_edges():
    assert isinstance(FloodParams().terrain, ThesisTerrainParams)
    terrain = Terrain((100, 100), 10.0)
    grid = terrain.grid
    assert isinstance(terrain.params, ThesisTerrainParams)
    assert np.all(grid.status_at_node[grid.boundary_nodes] == grid.BC_NODE_IS_CLOSED)
    assert grid.number_of_core_nodes == 98 * 98
    world = FloodWorld(1)
    world.reset(np.random.default_rng(0))
    assert world.flow.n_internal_steps == 0 and world.terrain.params.closed_edges


def test_thesis_terrain_statistics_over_seeds():
    # ridged noise x 200 m, squared: sharp ridges over broad flat lowlands (the 2019 generator)
    terrain = Terrain((100, 100), 10.0)
    reliefs, lowland = [], []
    for seed in range(20):
        z = terrain.generate(np.random.default_rng(seed))
        reliefs.append(z.max() - z.min())
        lowland.append(_lowland_share(z))
    reliefs, lowland = np.array(reliefs), np.array(lowland)
    # measured over seeds 0..39: relief 177-200 m, lowland share 0.58-0.96
    assert np.all((reliefs > 150) & (reliefs <= 200.5)), reliefs
    assert np.all(lowland > 0.5) and np.median(lowland) > 0.8, lowland
    assert np.ptp(reliefs) > 0
    # the valleys terrain is another landscape: ~20 m relief, a lowland share far below
    valleys = Terrain((100, 100), 10.0, "valleys").generate(np.random.default_rng(0))
    assert valleys.max() - valleys.min() < 30 and _lowland_share(valleys) < 0.3


@pytest.mark.parametrize("kind", list(TERRAINS))
def test_compiled_erosion_equals_landlab_components(kind):
    for seed in (0, 1):
        surfaces = []
        for solver in ("numba", "landlab"):
            terrain = Terrain((100, 100), 10.0, {"kind": kind, "erosion_solver": solver})
            surfaces.append(terrain.generate(np.random.default_rng(seed)).copy())
            surfaces.append(terrain.grid.at_node["drainage_area"].copy())
        if platform.machine().lower() in ("x86_64", "amd64"):
            np.testing.assert_array_equal(surfaces[0], surfaces[2])
            np.testing.assert_array_equal(surfaces[1], surfaces[3])
        else:
            np.testing.assert_allclose(surfaces[0], surfaces[2], rtol=1e-12, atol=1e-9)


def test_thesis_terrain_is_the_same_in_another_process():
    import hashlib
    import subprocess
    import sys

    code = (
        "import hashlib, numpy as np; from surveillance_env.terrain import Terrain; "
        "print(hashlib.sha256(Terrain((100, 100), 10.0).generate(np.random.default_rng(7)).tobytes()).hexdigest())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()[-1]
    here = hashlib.sha256(Terrain((100, 100), 10.0).generate(np.random.default_rng(7)).tobytes()).hexdigest()
    assert out == here


def test_terrain_params_from_names_dicts_and_objects():
    assert isinstance(terrain_params("valleys"), ValleyTerrainParams)
    assert terrain_params({"kind": "valleys", "k_sp": 0.02}).k_sp == 0.02
    assert terrain_params({"octaves": 5}).octaves == 5
    p = ThesisTerrainParams(erosion_steps=3)
    assert terrain_params(p) is p
    assert FloodParams(terrain="valleys").terrain == ValleyTerrainParams()
    with pytest.raises(ValueError, match="unknown terrain generator 'hills'"):
        terrain_params("hills")
    with pytest.raises(ValueError, match="min_frequency.*'thesis' terrain"):
        terrain_params({"min_frequency": 0.1})
    with pytest.raises(ValueError, match="octaves"):
        ThesisTerrainParams(octaves=0)


def _flood_episode(world, seed):
    """(flooded cells after each update, max zones of >= 5 cells at one time, farthest flooded cell from the dam, m)."""
    world.reset(np.random.default_rng(seed))
    n = world.n_cells
    rows, cols = np.mgrid[0:n, 0:n]
    centre = (n - 1) / 2
    flooded, zones, reach = [], 0, 0.0
    for _ in range(world.params.episode_steps // world.params.update_every):
        world.update_cells()
        active = world.active
        flooded.append(int(active.sum()))
        labels, count = ndimage.label(active)
        sizes = np.bincount(labels.ravel())[1:]
        zones = max(zones, int((sizes >= 5).sum()))
        if active.any():
            reach = max(reach, world.cell_size_m * float(np.hypot(rows[active] - centre, cols[active] - centre).max()))
    return flooded, zones, reach


def test_thesis_floods_spread_split_and_vanish_over_seeds():
    # Thesis 7.2: "some floods are local, some reach far from the origin, some disappear
    # quickly and some divide into several affected zones". Measured over seeds 0..39:
    # 7 vanish, 7 reach >= 300 m, 37 split into >= 2 zones of >= 5 cells, 19 stay within 200 m.
    world = FloodWorld(1)
    vanished = far = split = local = 0
    r1_checked = False
    for seed in range(40):
        flooded, zones, reach = _flood_episode(world, seed)
        if flooded[-1] == 0 and not r1_checked:
            # a vanished flood leaves no active cell: r1 falls back to the map diagonal (SPEC section 4)
            assert not world.active.any()
            world.maps.update(world.active)  # as a step with a cell update does
            r1 = world.observe().reward_terms[:, 0]
            diagonal_km = np.hypot(world.n_cells, world.n_cells) * world.cell_size_m / 1000.0
            np.testing.assert_allclose(r1, -1.0 * diagonal_km)  # lambda1 = 1
            r1_checked = True
        vanished += flooded[-1] == 0
        far += reach >= 300
        split += zones >= 2
        local += reach < 200
        assert max(flooded) > 4  # every flood spreads beyond the dam's 4 cells
    assert vanished >= 3 and far >= 3 and split >= 10 and local >= 5, (vanished, far, split, local)
    assert r1_checked


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_closed_edges_conserve_water_over_an_episode(seed):
    world = FloodWorld(1)
    world.reset(np.random.default_rng(seed))
    depth = world.grid.at_node["surface_water__depth"]
    before = depth.sum() * CELL_AREA_M2
    for _ in range(100):
        world.update_cells()
    after = depth.sum() * CELL_AREA_M2
    # the only source or sink is the steep-slopes floor of the scheme, which the solver counts
    assert after - before == pytest.approx(world.flow.floor_volume_m3, abs=1e-9 * before)
    assert abs(world.flow.floor_volume_m3) < 0.02 * before
    # with open edges water leaves the map: the same balance does not hold there
    open_world = FloodWorld(1, FloodParams(terrain="valleys"))
    open_world.reset(np.random.default_rng(seed))
    depth = open_world.grid.at_node["surface_water__depth"]
    before = depth.sum() * CELL_AREA_M2
    for _ in range(100):
        open_world.update_cells()
    assert abs(depth.sum() * CELL_AREA_M2 - before - open_world.flow.floor_volume_m3) > 1e-6 * before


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
SOLVER_TERRAINS = {"thesis": {}, "valleys": {"terrain": "valleys"}}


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
    assert max(flooded) > 20 and len(set(flooded)) > 10  # the water spread, and kept changing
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
    assert isinstance(p.terrain, ThesisTerrainParams) and p.terrain.k_sp == 0.02


@pytest.mark.parametrize(
    "kw",
    [
        {"n_cells": 0},
        {"n_cells": 2},
        {"update_every": 0},
        {"episode_steps": 1.5},
        {"cell_size_m": 0.0},
        {"flow_dt_s": -1.0},
        {"mannings_n": 0.0},
        {"dam_depth_m": -5.0},
        {"dam_size_cells": 99},
        {"detection_depth_m": -0.01},
        {"h_init_m": -1e-5},
        {"theta": 1.5},
        {"alpha": 0.0},
        {"steep_slopes": "yes"},
        {"flow_solver": "fortran"},
        {"spinup_updates": -1},
        {"terrain": {"bogus": 1}},
        {"terrain": {"k_sp": -0.1}},
        {"terrain": {"min_frequency": 0.2, "max_frequency": 0.1}},
        {"terrain": {"flow_director": "D6"}},
        {"terrain": {"erosion_steps": -1}},
        {"terrain": {"relief_scale_m": 0.0}},
        {"terrain": 3},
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
