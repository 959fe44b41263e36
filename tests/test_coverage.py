"""Coverage of the active cells by the cameras' footprints, and its rollout meter."""

import math

import numpy as np
import pandas as pd
import pytest

from surveillance_env import HeuristicPolicy, SurveillanceEnv
from surveillance_env.coverage import CoverageMeter, coverage
from surveillance_env.rollout import rollout


def _world(n_drones=1, **params):
    env = SurveillanceEnv("wildfire", n_drones=n_drones, episode_steps=50, **params)
    world = env.world
    world.active = np.zeros((100, 100), dtype=bool)
    world.headings = 0.0
    return world


def _coverage_brute_force(world):
    """Straight from the definition: one visit per (active cell, drone), angles by atan2."""
    p = world.aircraft.params
    cells = np.argwhere(world.active)
    if len(cells) == 0:
        return math.nan
    seen = 0
    for row, col in cells:
        cx, cy = (col + 0.5) * world.cell_size_m, (row + 0.5) * world.cell_size_m
        for (x, y), heading in zip(world.positions, world.headings):
            dx, dy = cx - x, cy - y
            if math.hypot(dx, dy) > p.camera_max_range_m:
                continue
            bearing = math.atan2(dy, dx) - heading
            bearing = (bearing + math.pi) % (2 * math.pi) - math.pi
            if p.camera_fov_deg == 360.0 or (dx == dy == 0.0) or abs(bearing) <= math.radians(p.camera_fov_deg) / 2:
                seen += 1
                break
    return seen / len(cells)


@pytest.mark.parametrize("fov", [360.0, 90.0, 10.0])
def test_a_drone_right_above_the_only_active_cell_covers_it(fov):
    world = _world(camera_fov_deg=fov)
    world.active[50, 50] = True  # centre (505, 505)
    world.positions = [[505.0, 505.0]]
    assert coverage(world) == 1.0
    assert type(coverage(world)) is float


def test_a_drone_out_of_range_covers_nothing_and_the_edge_of_the_range_counts():
    world = _world()
    world.active[0, 0] = True  # centre (5, 5)
    world.positions = [[605.0, 5.0]]
    assert coverage(world) == 0.0
    world.positions = [[505.0, 5.0]]  # exactly 500 m: the outermost ring
    assert coverage(world) == 1.0
    world.positions = [[505.0 + 1e-9, 5.0]]
    assert coverage(world) == 0.0


def _two_clusters(world):
    world.active[8:12, 8:12] = True  # 16 cells around (100, 100)
    world.active[88:92, 88:92] = True  # 16 cells around (900, 900), 1100 m and more from the first


def test_two_drones_each_covering_half_cover_all():
    world = _world(2)
    _two_clusters(world)
    world.positions = [[100.0, 100.0], [900.0, 900.0]]
    assert coverage(world) == 1.0
    world.positions = [[100.0, 100.0], [100.0, 100.0]]  # both over the first cluster
    assert coverage(world) == 0.5
    one = _world(1)
    _two_clusters(one)
    one.positions = [[900.0, 900.0]]
    assert coverage(one) == 0.5


def test_no_active_cell_gives_nan():
    world = _world(3)
    assert math.isnan(coverage(world))
    world.active[3, 4] = True
    world.positions = [[45.0, 35.0]] * 3
    assert coverage(world) == 1.0
    world.active[3, 4] = False
    assert math.isnan(coverage(world))


def test_a_forward_field_of_view_leaves_out_cells_behind_the_drone():
    for heading in (0.0, 2.5, 4.0):
        drone = np.array([505.0, 505.0])
        u = np.array([math.cos(heading), math.sin(heading)])
        for fov, behind_seen in ((360.0, 1.0), (270.0, 0.0), (90.0, 0.0)):
            world = _world(camera_fov_deg=fov)
            world.positions = [drone]
            world.headings = heading
            x, y = drone - 200.0 * u
            world.active[int(y // 10), int(x // 10)] = True
            assert coverage(world) == behind_seen, (heading, fov)
            x, y = drone + 200.0 * u
            world.active[int(y // 10), int(x // 10)] = True
            assert coverage(world) == 0.5 + 0.5 * behind_seen, (heading, fov)


def test_a_short_range_leaves_out_far_cells():
    world = _world(camera_max_range_m=120.0)
    world.positions = [[505.0, 505.0]]
    world.active[50, 80] = True  # 300 m east
    assert coverage(world) == 0.0
    world.active[50, 55] = True  # 50 m east
    assert coverage(world) == 0.5


def test_an_edit_of_the_map_in_place_is_seen():
    # the active centres are cached per world: an in-place edit must not leave them stale
    world = _world()
    world.positions = [[5.0, 5.0]]
    world.active[0, 0] = True
    assert coverage(world) == 1.0
    world.active[99, 99] = True
    assert coverage(world) == 0.5
    world.active[:] = False
    assert math.isnan(coverage(world))
    world.active = np.ones((100, 100), dtype=bool)
    assert 0.0 < coverage(world) < 1.0


def test_the_cache_goes_with_its_world():
    import gc

    from surveillance_env import coverage as coverage_module

    world = _world()
    world.active[0, 0] = True
    coverage(world)
    assert world in coverage_module._CENTRES
    before = len(coverage_module._CENTRES)
    del world
    gc.collect()
    assert len(coverage_module._CENTRES) == before - 1


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize(
    "params",
    [{}, {"camera_fov_deg": 90.0}, {"camera_fov_deg": 200.0, "camera_max_range_m": 300.0}, {"camera_fov_deg": 5.0}],
    ids=["full", "fov90", "fov200-r300", "fov5"],
)
def test_agrees_with_a_brute_force_double_loop_on_random_states(seed, params):
    rng = np.random.default_rng(seed)
    partial = 0
    for n_drones in (1, 3, 6):
        world = _world(n_drones, **params)
        for _ in range(3):
            world.active = rng.random((100, 100)) < rng.uniform(0.002, 0.05)
            world.positions = rng.uniform(0.0, 1000.0, (n_drones, 2))
            world.headings = rng.uniform(0.0, 2 * math.pi, n_drones)
            expected = _coverage_brute_force(world)
            assert coverage(world) == expected  # the same count of the same cells
            partial += 0.0 < expected < 1.0
    assert partial >= 3  # neither all nor nothing in view: the footprint's edges were exercised


def test_agrees_with_a_brute_force_double_loop_along_an_episode():
    # the map changes every 25 steps (fresh arrays from the fire model): the cache must follow
    envs = [SurveillanceEnv("wildfire", n_drones=3, episode_steps=120, camera_fov_deg=120.0)]
    checked = []

    def check(step, envs, last):
        world = envs[0].world
        checked.append((coverage(world), _coverage_brute_force(world)))

    rollout(envs, HeuristicPolicy(), [7], hooks=[check])
    got, expected = np.array(checked).T
    np.testing.assert_array_equal(got, expected)
    assert len(np.unique(got)) > 5


@pytest.mark.parametrize("fov", [90.0, 360.0])
def test_the_meter_averages_the_steps_after_the_reset(fov):
    # a short-range camera, so that the coverage varies (the 500 m one sees the young fire whole); 80 steps
    # cross three cell updates, after which the meter finds the burning cells again
    camera = {"camera_fov_deg": fov, "camera_max_range_m": 150.0}
    envs = [SurveillanceEnv("wildfire", n_drones=2, episode_steps=80, **camera) for _ in range(3)]
    per_step = {e: [] for e in range(3)}
    steps_seen = []

    def collect(step, envs, last):
        steps_seen.append(step)
        if step > 0:
            for e, env in enumerate(envs):
                per_step[e].append(coverage(env.world))

    meter = CoverageMeter()
    rollout(envs, HeuristicPolicy(), [0, 1, 2], hooks=[meter, collect])
    assert steps_seen == list(range(81))
    expected = [sum(per_step[e], 0.0) / len(per_step[e]) for e in range(3)]
    assert meter.values().tolist() == expected  # coverage() of every step, summed in step order: bit for bit
    assert meter.counts.tolist() == [80, 80, 80]  # step 0 left out
    assert len(set(np.round(np.concatenate(list(per_step.values())), 12))) > 3  # not a constant


def test_the_meter_skips_steps_without_active_cells_and_restarts_with_a_rollout():
    envs = [SurveillanceEnv("wildfire", n_drones=2, episode_steps=40) for _ in range(3)]
    per_step = {e: [] for e in range(3)}

    def put_out(step, envs, last):
        # episode 1: the fire goes out after step 10 (an empty map stays empty); episode 2: at the reset
        if step == 10:
            envs[1].world.active = np.zeros((100, 100), dtype=bool)
        if step == 0:
            envs[2].world.active = np.zeros((100, 100), dtype=bool)

    def collect(step, envs, last):
        for e, env in enumerate(envs):
            if step > 0:
                per_step[e].append(coverage(env.world))

    meter = CoverageMeter()
    rollout(envs, HeuristicPolicy(), [3, 4, 5], hooks=[put_out, meter, collect])
    assert meter.counts.tolist() == [40, 9, 0]
    values = meter.values()
    assert values[0] == pytest.approx(np.mean(per_step[0]), rel=1e-12)
    assert values[1] == pytest.approx(np.mean(per_step[1][:9]), rel=1e-12)
    assert np.isnan(per_step[1][9:]).all() and math.isnan(values[2])
    # a second rollout with the same meter starts from zero, with its own number of episodes
    rollout(envs[:1], HeuristicPolicy(), [3], hooks=[meter])
    assert meter.values().tolist() == [values[0]] and meter.counts.tolist() == [40]


def test_the_meter_must_see_the_reset():
    envs = [SurveillanceEnv("wildfire", n_drones=2, episode_steps=5) for _ in range(2)]
    with pytest.raises(ValueError, match="at step 0"):
        CoverageMeter()(1, envs, False)
    assert CoverageMeter().values().shape == (0,)


def test_coverage_needs_a_world():
    with pytest.raises(TypeError, match="ActiveCellWorld"):
        coverage(SurveillanceEnv("wildfire", n_drones=1))


def test_validate_policy_with_coverage_adds_one_column_and_changes_nothing_else():
    from experiments.lockstep import HeuristicLockstep
    from experiments.validate import COLUMNS, COVERAGE_COLUMNS, validate_policy

    kw = dict(seeds=[10_000, 10_001], env_params={"episode_steps": 20}, progress=False)
    plain = validate_policy(HeuristicLockstep(), "wildfire", **kw)
    with_coverage = validate_policy(HeuristicLockstep(), "wildfire", coverage=True, **kw)
    assert list(plain.columns) == COLUMNS
    assert list(with_coverage.columns) == COVERAGE_COLUMNS
    assert COVERAGE_COLUMNS == ["seed", "metric", "r1", "r2", "r3", "r4", "coverage", "steps"]
    pd.testing.assert_frame_equal(with_coverage.drop(columns="coverage"), plain, check_exact=True)
    assert ((with_coverage.coverage >= 0.0) & (with_coverage.coverage <= 1.0)).all()
    # the column is the meter's mean over the episode, in batches of one seed as of two
    one_by_one = validate_policy(HeuristicLockstep(), "wildfire", coverage=True, episodes_per_batch=1, **kw)
    pd.testing.assert_frame_equal(one_by_one, with_coverage, check_exact=True)


def test_run_validation_with_coverage_writes_the_column_and_says_so(tmp_path):
    from experiments.lockstep import HeuristicLockstep
    from experiments.storage import read_record as read_config
    from experiments.validate import COLUMNS, COVERAGE_COLUMNS, read_episodes, run_validation

    args = (HeuristicLockstep(), "wildfire")
    kw = dict(seeds=[10_000], env_params={"episode_steps": 20}, progress=False)
    run_validation(*args, tmp_path / "plain", **kw)
    run_validation(*args, tmp_path / "coverage", coverage=True, **kw)
    assert list(read_episodes(tmp_path / "plain" / "episodes.csv").columns) == COLUMNS
    assert list(read_episodes(tmp_path / "coverage" / "episodes.csv").columns) == COVERAGE_COLUMNS
    assert "coverage" not in read_config(tmp_path / "plain")
    assert read_config(tmp_path / "coverage")["coverage"] is True
    with pytest.raises(ValueError, match="coverage must be True or False"):
        run_validation(*args, tmp_path / "bad", coverage="yes", **kw)


def test_a_smaller_footprint_radius_leaves_out_cells_the_camera_still_sees():
    env = SurveillanceEnv("wildfire", n_drones=1)
    env.world.active = np.zeros((100, 100), dtype=bool)
    env.world.active[50, 50] = True  # centred on (505 m, 505 m)
    env.world.positions = [[655.0, 505.0]]  # 150 m east
    assert coverage(env.world) == 1.0
    assert coverage(env.world, range_m=100.0) == 0.0
    assert coverage(env.world, range_m=150.0) == 1.0
    for bad in (0.0, -1.0, float("nan"), float("inf"), True, "100"):
        with pytest.raises(ValueError, match="range_m"):
            coverage(env.world, range_m=bad)
    with pytest.raises(ValueError, match="range_m"):
        CoverageMeter(range_m=-5.0)
