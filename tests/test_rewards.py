import math

import numpy as np
import pytest
from scipy import ndimage

from surveillance_env import RewardParams, WildfireWorld, _kernels
from surveillance_env.rewards import RewardMaps, combine, disk_offsets, reward_terms_reference


def _world(n=2, seed=0):
    world = WildfireWorld(n)
    world.reset(np.random.default_rng(seed))
    return world


def test_drone_on_the_only_active_cell_gets_zero_r1():
    world = _world(1)
    world.active[:] = False
    world.active[73, 21] = True  # row = y, col = x: x in [210, 220), y in [730, 740)
    world.maps.update(world.active)
    world.positions[:] = [[215.0, 735.0]]
    assert world.observe().reward_terms[0, 0] == 0.0
    # the transposed cell is far away: a (row, col) / (x, y) mix-up would give 0 there
    world.positions[:] = [[735.0, 215.0]]
    r1 = world.observe().reward_terms[0, 0]
    assert r1 == pytest.approx(-math.hypot(52, 52) * 10 / 1000)


def test_r1_with_no_active_cell_is_the_diagonal():
    world = _world(1)
    world.active[:] = False
    world.maps.update(world.active)
    assert world.observe().reward_terms[0, 0] == pytest.approx(-math.sqrt(2))


def test_r2_counts_inactive_cells_in_the_disk_by_hand():
    world = _world(1)
    world.active[:] = False
    world.active[50, 50:53] = True  # 3 active cells, all within 5 cells of (50, 50)
    world.active[50, 56] = True  # 6 cells away: outside the disk
    world.maps.update(world.active)
    world.positions[:] = [[505.0, 505.0]]
    assert len(disk_offsets(5)) == 81
    r2 = world.observe().reward_terms[0, 1]
    assert r2 == pytest.approx(-0.2 * (81 - 3) / (math.pi * 25))
    # in a corner only the on-map part of the disk counts: dy, dx in [0, 5] with dy^2 + dx^2 <= 25
    world.positions[:] = [[1.0, 1.0]]
    on_map = sum(1 for dy in range(6) for dx in range(6) if dy * dy + dx * dx <= 25)
    assert world.observe().reward_terms[0, 1] == pytest.approx(-0.2 * on_map / (math.pi * 25))


def test_r3_and_r4_by_hand():
    world = _world(3)
    world.positions[:] = [[100.0, 100.0], [130.0, 140.0], [900.0, 900.0]]
    world.banks[:] = np.radians([25.0, -50.0, 0.0])
    t = world.observe().reward_terms
    np.testing.assert_allclose(t[:, 2], [-0.05 * 0.25, -0.05, 0.0])
    d01 = 50.0
    d02 = math.hypot(800, 800)
    d12 = math.hypot(770, 760)
    np.testing.assert_allclose(
        t[:, 3],
        [
            -0.01 * (math.exp(-d01 / 20) + math.exp(-d02 / 20)),
            -0.01 * (math.exp(-d01 / 20) + math.exp(-d12 / 20)),
            -0.01 * (math.exp(-d02 / 20) + math.exp(-d12 / 20)),
        ],
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lookup_terms_match_brute_force_definitions(seed):
    world = _world(4, seed)
    rng = np.random.default_rng(seed)
    for _ in range(rng.integers(50, 400)):
        world.step(rng.integers(0, 2, 4))
    ref = reward_terms_reference(
        world.positions, world.banks, world.active, 10.0, world.aircraft.max_bank_rad, world.reward_params
    )
    np.testing.assert_allclose(world.observe().reward_terms, ref, atol=1e-12)


@pytest.mark.parametrize("density", [0.0005, 0.02, 0.5])
def test_compiled_distance_transform_equals_scipy(density):
    a = np.random.default_rng(3).random((100, 100)) < density
    a[0, 0] = True
    out = np.empty((100, 100))
    _kernels.distance_to_active(a.view(np.uint8), 10.0, out)
    np.testing.assert_array_equal(out, ndimage.distance_transform_edt(~a) * 10.0)


@pytest.mark.parametrize("density", [0.0, 0.0001, 0.003, 0.05, 0.6])
def test_step_r1_equals_the_whole_distance_transform_bit_for_bit(density):
    # the step takes r1 from per-column distances; it must be the exact transform's value
    rng = np.random.default_rng(11)
    world = _world(50, seed=5)
    for _ in range(4):
        world.active = rng.random(world.active.shape) < density
        if density == 0.0001:
            world.active[:] = False
            world.active[rng.integers(0, 100), rng.integers(0, 100)] = True
        world.maps.update(world.active)
        world.positions[:] = rng.uniform(-20.0, 1020.0, size=(50, 2))  # off-map positions clamp
        cx = np.clip(np.floor(world.positions[:, 0] / 10.0).astype(int), 0, 99)
        cy = np.clip(np.floor(world.positions[:, 1] / 10.0).astype(int), 0, 99)
        expected = -1.0 * world.maps.distance_m[cy, cx] / 1000.0
        np.testing.assert_array_equal(world.observe().reward_terms[:, 0], expected)
    if density == 0.0:
        assert world.maps.distance_m.max() == world.maps.diagonal_m


def test_disk_count_equals_convolution():
    a = np.random.default_rng(4).random((100, 100)) < 0.3
    maps = RewardMaps(a.shape, 10.0, RewardParams())
    maps.update(a)
    r = 5
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    disk = (dy**2 + dx**2 <= 25).astype(int)
    expected = ndimage.convolve((~a).astype(int), disk, mode="constant", cval=0)
    np.testing.assert_array_equal(maps.inactive_count, expected)


def test_reward_schemes():
    terms = np.array([[-1.0, -0.1, 0.0, 0.0], [-0.5, 0.0, -0.05, 0.0]])
    np.testing.assert_allclose(combine(terms, "independent"), [-1.1, -0.55])
    np.testing.assert_allclose(combine(terms, "team"), [-0.825, -0.825])
    np.testing.assert_allclose(combine(terms, "team_sum"), [-1.65, -1.65])
    with pytest.raises(ValueError, match="reward_scheme"):
        combine(terms, "selfish")
    with pytest.raises(ValueError, match="lambda_bank"):
        RewardParams(lambda_bank=-1)


@pytest.mark.parametrize("scheme", ["independent", "team", "team_sum"])
def test_step_rewards_are_combine_of_the_terms_bit_for_bit(scheme):
    # the step sums each drone's terms in compiled code: it must be numpy's sum, signed zeros included
    from surveillance_env import SurveillanceEnv

    env = SurveillanceEnv("wildfire", n_drones=3, reward_scheme=scheme)
    env.reset_swarm(seed=4)
    rng = np.random.default_rng(4)
    for _ in range(600):
        obs, rewards, _ = env.step_swarm(rng.integers(0, 2, 3))
        expected = combine(obs.reward_terms, scheme)
        assert rewards.dtype == expected.dtype
        np.testing.assert_array_equal(rewards.view(np.int64), expected.view(np.int64))
        sums = np.add.reduce(obs.reward_terms, axis=1)
        np.testing.assert_array_equal(obs.reward_sums.view(np.int64), sums.view(np.int64))


def test_reward_sums_keep_numpys_signed_zero():
    world = _world(1)
    world.active[:] = True  # r1 = -0.0 on an active cell, r2 = -0.0 with no inactive cell
    world.maps.update(world.active)
    world.banks[:] = 0.0  # r3 = -0.0; r4 = -0.0 with one drone
    obs = world.observe()
    assert np.all(obs.reward_terms == 0.0) and np.all(np.signbit(obs.reward_terms))
    expected = np.add.reduce(obs.reward_terms, axis=1)
    assert np.signbit(obs.reward_sums[0]) == np.signbit(expected[0])
