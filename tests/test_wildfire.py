import numpy as np
import pytest
from scipy import ndimage

from surveillance_env import WildfireParams, WildfireWorld
from surveillance_env.wildfire import ignition_log_kernel


def _lone_fire(n_drones=1, **kw):
    world = WildfireWorld(n_drones, WildfireParams(spinup_updates=0, **kw))
    world.reset(np.random.default_rng(0))
    world.active[:] = False
    world.active[50, 50] = True
    return world


@pytest.mark.parametrize(
    "offset, p", [((0, 1), 0.02), ((1, 1), 0.01), ((0, 2), 0.005), ((2, 2), 0.0025), ((0, 3), 0.0)]
)
def test_lone_burning_cell_ignites_at_distance_d_with_probability_w_over_d2(offset, p):
    world = _lone_fire()
    np.testing.assert_allclose(world.ignition_probability()[50 + offset[0], 50 + offset[1]], p)
    # and statistically through the compiled update, many independent trials
    trials, hits = 6000, 0
    rng = np.random.default_rng(123)
    world._cells_rng = rng
    for _ in range(trials):
        world.active[:] = False
        world.active[50, 50] = True
        world.fuel[:] = 10
        world.update_cells()
        hits += world.active[50 + offset[0], 50 + offset[1]]
    se = np.sqrt(max(p, 1e-4) * (1 - p) / trials)
    assert abs(hits / trials - p) < 4.5 * se


def test_probability_combines_neighbours_independently():
    world = _lone_fire()
    world.active[50, 52] = True
    # cell (50, 51) has two burning neighbours at distance 1
    assert world.ignition_probability()[50, 51] == pytest.approx(1 - 0.98**2)
    kern = ignition_log_kernel(5, 0.02)
    assert kern[2, 2] == 0 and kern.shape == (5, 5)


def test_compiled_update_matches_scipy_reference_probabilities():
    world = WildfireWorld(1)
    world.reset(np.random.default_rng(4))
    for _ in range(10):
        world.update_cells()
    prob = world.ignition_probability()
    log_keep = ndimage.correlate(world.active.astype(float), ignition_log_kernel(5, 0.02), mode="constant")
    np.testing.assert_allclose(prob, -np.expm1(log_keep))
    from surveillance_env import _kernels

    out = np.zeros((100, 100))
    n = _kernels.fire_log_keep(world.active.view(np.uint8), world._log_kernel, out)
    np.testing.assert_allclose(out, log_keep, atol=1e-12)
    assert n == int((log_keep < -1e-15).sum())


def test_fuel_runs_out_after_the_right_number_of_updates():
    world = _lone_fire(ignition_weight=0.0)  # no spread: watch one cell burn
    world.fuel[50, 50] = 7
    burning = []
    for _ in range(10):
        world.update_cells()
        burning.append(bool(world.active[50, 50]))
    # 7 units: burning after updates 1..6, out at update 7
    assert burning == [True] * 6 + [False] * 4
    assert world.fuel[50, 50] == 0
    world.update_cells()
    assert world.fuel[50, 50] == 0  # never below zero


def test_fuel_initialisation_and_start_fire():
    world = WildfireWorld(1, WildfireParams(spinup_updates=0))
    world.reset(np.random.default_rng(5))
    assert world.initial_fuel.min() == 15 and world.initial_fuel.max() == 19
    assert world.active.sum() == 9 and world.active[49:52, 49:52].all()
    world = WildfireWorld(1)
    world.reset(np.random.default_rng(5))
    assert world.steps == 0 and world.n_updates == 0
    assert world.active.sum() > 9  # 20 spin-up updates have spread it
    # the start square burned from the first update on with at most 19 units: out after 20
    assert world.burned[49:52, 49:52].all() and not world.active[49:52, 49:52].any()


def test_fuel_burns_exactly_where_and_while_cells_burn():
    world = WildfireWorld(1, WildfireParams(spinup_updates=0))
    world.reset(np.random.default_rng(7))
    burning_updates = np.zeros(world.fuel.shape, dtype=int)
    for _ in range(45):
        burning, fuel = world.active.copy(), world.fuel.copy()
        world.update_cells()
        # one unit less exactly on the cells that were burning, nowhere else
        np.testing.assert_array_equal(fuel - world.fuel, burning.astype(fuel.dtype))
        # burning cells have fuel; a cell that stops burning had run out
        assert (world.fuel[world.active] > 0).all()
        assert (world.fuel[burning & ~world.active] == 0).all()
        burning_updates += burning
    np.testing.assert_array_equal(world.initial_fuel - world.fuel, burning_updates)
    # burned out = burned as many updates as it had fuel; the fire has spread well past the start
    np.testing.assert_array_equal(world.burned, burning_updates == world.initial_fuel)
    assert world.burned.sum() > 20 and world.active.sum() > 20


@pytest.mark.parametrize("every", [25, 7])
def test_cell_updates_land_exactly_every_k_steps(every):
    world = WildfireWorld(1, WildfireParams(update_every=every))
    world.reset(np.random.default_rng(6))
    seen = []
    for t in range(1, 4 * every + 1):
        before = world.n_updates
        fuel_before = world.fuel.copy()
        world.step(np.array([t % 2]))
        if world.n_updates != before:
            seen.append(t)
            assert (world.fuel != fuel_before).any()
        else:
            assert (world.fuel == fuel_before).all()
    assert seen == [every * i for i in range(1, 5)]


def test_bad_wildfire_params():
    for bad in ({"fuel_min": 0}, {"window": 4}, {"ignition_weight": 1.5}, {"fuel_max": 3}):
        with pytest.raises(ValueError):
            WildfireParams(**bad)
