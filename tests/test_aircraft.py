import math

import numpy as np
import pytest

from surveillance_env import Aircraft, AircraftParams, WildfireWorld


def test_turn_radius_at_50_degrees_matches_coordinated_turn():
    world = WildfireWorld(1)
    world.reset(np.random.default_rng(0))
    world.positions[:] = [[500.0, 500.0]]
    world.headings[:] = [0.0]
    # ten "raise bank" actions reach the 50 deg limit; then fly a full circle
    for _ in range(10):
        world.advance(np.array([0]))
    assert math.degrees(world.banks[0]) == pytest.approx(50.0)
    pts = []
    for _ in range(400):
        world.advance(np.array([0]))
        pts.append(world.positions[0].copy())
    pts = np.array(pts)
    # least-squares circle through the track: x^2 + y^2 + D x + E y + F = 0
    a = np.column_stack([pts, np.ones(len(pts))])
    d, e, _ = np.linalg.lstsq(a, -(pts**2).sum(axis=1), rcond=None)[0]
    centre = np.array([-d / 2, -e / 2])
    radii = np.linalg.norm(pts - centre, axis=1)
    expected = 20.0**2 / (9.8 * math.tan(math.radians(50)))
    assert expected == pytest.approx(34.25, abs=0.01)  # "about 34 m"
    # a polygon of chords of a circle: mean radius within 0.5 %
    assert radii.mean() == pytest.approx(expected, rel=5e-3)
    assert radii.std() < 0.01 * expected
    assert Aircraft().turn_radius_m(50.0) == pytest.approx(expected)


def test_kinematics_order_bank_then_heading_then_position():
    world = WildfireWorld(2)
    world.reset(np.random.default_rng(1))
    p0, h0 = world.positions.copy(), world.headings.copy()
    world.advance(np.array([0, 1]))
    bank = np.radians([5.0, -5.0])
    np.testing.assert_allclose(world.banks, bank)
    h1 = (h0 + 9.8 * np.tan(bank) / 20.0 * 0.1) % (2 * np.pi)
    np.testing.assert_allclose(world.headings, h1)
    np.testing.assert_allclose(world.positions, p0 + 2.0 * np.stack([np.cos(h1), np.sin(h1)], 1))


def test_bank_is_clipped_and_positions_stay_on_the_map():
    world = WildfireWorld(3)
    world.reset(np.random.default_rng(2))
    for _ in range(30):
        world.advance(np.array([1, 1, 0]))
    np.testing.assert_allclose(np.degrees(world.banks), [-50, -50, 50])
    world.banks[:] = 0
    world.headings[:] = 0.0
    for _ in range(600):  # straight east for 1.2 km
        world.advance(np.array([0, 1, 0]) if _ % 2 == 0 else np.array([1, 0, 1]))
    assert np.all(world.positions >= 0) and np.all(world.positions <= 1000.0)
    assert np.any(world.positions[:, 0] == 1000.0)


def test_camera_ranges_follow_the_tangent_law():
    ac = Aircraft()
    d = math.radians(2.635)
    k = np.arange(1, 31)
    np.testing.assert_allclose(ac.ranges_m, 500 * np.tan(k * d) / math.tan(30 * d))
    assert ac.ranges_m[-1] == pytest.approx(500.0)
    assert np.all(np.diff(np.diff(ac.ranges_m)) > 0)  # denser right below the drone


@pytest.mark.parametrize("heading", [0.0, 1.0, 3.5])
@pytest.mark.parametrize("ring", [0, 9, 29])
def test_active_cell_straight_ahead_shows_in_column_zero(heading, ring):
    world = WildfireWorld(1)
    world.reset(np.random.default_rng(0))
    ac = world.aircraft
    r = ac.ranges_m[ring]
    world.positions[:] = [[503.0 - 0.5 * r * math.cos(heading), 497.0 - 0.5 * r * math.sin(heading)]]
    world.headings[:] = [heading]
    x, y = world.positions[0] + r * np.array([math.cos(heading), math.sin(heading)])
    world.active[:] = False
    world.active[int(y // 10), int(x // 10)] = True
    img = world.observe().images[0, 0]
    assert img[ring, 0] == 1
    # a quarter turn to the left of the heading lands in column n/4
    world.active[:] = False
    x, y = world.positions[0] + r * np.array([math.cos(heading + math.pi / 2), math.sin(heading + math.pi / 2)])
    if 0 <= x < 1000 and 0 <= y < 1000:
        world.active[int(y // 10), int(x // 10)] = True
        assert world.observe().images[0, 0][ring, 10] == 1


def test_samples_off_the_map_read_the_edge_or_nothing():
    for clamp, expected in ((True, 1), (False, 0)):
        world = WildfireWorld(1, aircraft=AircraftParams(camera_clamp_to_edge=clamp))
        world.reset(np.random.default_rng(0))
        world.positions[:] = [[995.0, 500.0]]
        world.headings[:] = [0.0]  # looking east, off the map
        world.active[:] = False
        world.active[50, 99] = True
        img = world.observe().images[0, 0]
        assert img[-1, 0] == expected


def test_features_hand_computed():
    world = WildfireWorld(2)
    world.reset(np.random.default_rng(0))
    world.positions[:] = [[100.0, 100.0], [400.0, 500.0]]
    world.headings[:] = [0.0, math.pi]
    world.banks[:] = np.radians([10.0, -25.0])
    f = world.observe().features
    assert f.dtype == np.float32 and f.shape == (2, 5)
    b01 = math.atan2(400, 300) / (2 * math.pi)
    b10 = (math.atan2(-400, -300) - math.pi) / (2 * math.pi)
    b10 = b10 - math.ceil(b10 - 0.5)
    np.testing.assert_allclose(f[0], [0.2, 1.0, b01, b10, -0.5], atol=1e-6)
    np.testing.assert_allclose(f[1, [0, 1, 2, 4]], [-0.5, 1.0, b10, 0.2], atol=1e-6)
    assert np.all(f[:, [2, 3]] > -0.5) and np.all(f[:, [2, 3]] <= 0.5)


def test_params_are_validated():
    with pytest.raises(ValueError, match="speed_mps"):
        AircraftParams(speed_mps=-1)
    with pytest.raises(ValueError, match="start_low_m"):
        AircraftParams(start_low_m=900)
    with pytest.raises(ValueError, match="n_drones"):
        WildfireWorld(0)
    world = WildfireWorld(2)
    world.reset(np.random.default_rng(0))
    with pytest.raises(ValueError, match="0 or 1"):
        world.advance(np.array([0, 2]))
    with pytest.raises(ValueError, match="0 or 1"):
        world.advance(np.array([0.5, 0.0]))
    with pytest.raises(ValueError, match="expected 2 actions"):
        world.advance(np.array([0]))


def _camera_from_sample_points(ac, position, heading, active, cell, clamp):
    """The image the camera should see, read straight from Aircraft.sample_points."""
    pts = ac.sample_points(np.asarray(position), heading) / cell  # in cells, (rings, azimuths, 2)
    n_rows, n_cols = active.shape
    col = np.floor(pts[..., 0]).astype(int)
    row = np.floor(pts[..., 1]).astype(int)
    on_map = (col >= 0) & (col < n_cols) & (row >= 0) & (row < n_rows)
    image = active[np.clip(row, 0, n_rows - 1), np.clip(col, 0, n_cols - 1)]
    if not clamp:
        image = image & on_map
    return image.astype(np.uint8), pts, on_map


@pytest.mark.parametrize("camera", [{}, {"camera_fov_deg": 90.0, "camera_max_range_m": 120.0}])
@pytest.mark.parametrize("clamp", [True, False])
def test_compiled_camera_matches_sample_points(clamp, camera):
    world = WildfireWorld(1, aircraft=AircraftParams(camera_clamp_to_edge=clamp, **camera))
    world.reset(np.random.default_rng(0))
    # a salt-and-pepper map: reading any neighbouring cell instead would show
    world.active = np.random.default_rng(1).random(world.active.shape) < 0.5
    ac = world.aircraft
    positions = [(500.0, 500.0), (3.0, 997.0), (0.0, 0.0), (1000.0, 431.7), (12.5, 500.0), (999.9, 0.1)]
    headings = [0.0, 0.3, math.pi / 2, 2.0, math.pi, 4.4, 2 * math.pi - 1e-3]
    off_map_samples = 0
    for position in positions:
        for heading in headings:
            world.positions[:] = [position]
            world.headings[:] = [heading]
            image = world.observe().images[0, 0]
            expected, pts, on_map = _camera_from_sample_points(ac, position, heading, world.active, 10.0, clamp)
            off_map_samples += int((~on_map).sum())
            # the two compute the points in a different order: they may floor differently only
            # on a sample that lies on a cell boundary to rounding error
            on_boundary = (np.abs(pts - np.round(pts)) < 1e-9).any(axis=-1)
            wrong = image != expected
            assert not (wrong & ~on_boundary).any(), (position, heading, np.argwhere(wrong & ~on_boundary))
            assert wrong.sum() <= 2
    assert off_map_samples > 1000  # the edges were exercised


@pytest.mark.parametrize("action, side", [(0, 1.0), (1, -1.0)])
def test_action_zero_turns_left_and_action_one_right(action, side):
    # x east, y north, heading counter-clockwise from east: a positive bank (action 0) turns left
    world = WildfireWorld(1)
    world.reset(np.random.default_rng(0))
    world.positions[:] = [[500.0, 500.0]]
    world.headings[:] = [0.0]  # flying east
    track, headings = [], []
    for _ in range(60):
        world.advance(np.array([action]))
        track.append(world.positions[0].copy())
        headings.append(world.headings[0])
    track = np.array(track)
    assert side * math.degrees(world.banks[0]) == pytest.approx(50.0)
    # the heading turns the same way every step: counter-clockwise for action 0
    turn = np.angle(np.exp(1j * np.diff(np.array([0.0] + headings))))
    assert np.all(side * turn > 0)
    # the first quarter of the turn goes north (left of east) for action 0, south for action 1
    assert side * (track[:15, 1] - 500.0).min() > 0
    # and every step the velocity rotates counter-clockwise (positive cross product) for action 0
    v = np.diff(track, axis=0)
    cross = v[:-1, 0] * v[1:, 1] - v[:-1, 1] * v[1:, 0]
    assert np.all(side * cross > 0)


def _features_plain_loop(state, max_bank, feature_range):
    """Features straight from SPEC section 3: one Python visit per ordered pair (i, j)."""
    n = len(state)
    out = np.zeros((n, 1 + 4 * (n - 1)), dtype=np.float32)
    for i in range(n):
        out[i, 0] = state[i, 3] / max_bank
        col = 1
        for j in range(n):
            if j == i:
                continue
            dx, dy = state[j, 0] - state[i, 0], state[j, 1] - state[i, 1]
            bearing = (math.atan2(dy, dx) - state[i, 2]) / (2 * math.pi)
            reverse = (math.atan2(-dy, -dx) - state[j, 2]) / (2 * math.pi)
            out[i, col : col + 4] = [
                math.sqrt(dx * dx + dy * dy) / feature_range,
                bearing - math.ceil(bearing - 0.5),
                reverse - math.ceil(reverse - 0.5),
                state[j, 3] / max_bank,
            ]
            col += 4
    return out


@pytest.mark.parametrize("n", [2, 3, 7])
def test_features_equal_a_plain_loop_over_ordered_pairs_bit_for_bit(n):
    # the compiled step visits each unordered pair once; it must give exactly what one
    # visit per ordered pair gives, also for drones on one line (dy = 0: atan2 sees the
    # sign of the zero) and on top of each other, as when they are pinned to the map's edge
    world = WildfireWorld(n)
    world.reset(np.random.default_rng(n))
    rng = np.random.default_rng(10 + n)
    for trial in range(20):
        world.state[:] = np.column_stack(
            [rng.uniform(0, 1000, (n, 2)), rng.uniform(0, 2 * np.pi, n), rng.uniform(-0.8, 0.8, n)]
        )
        if trial % 2:
            world.state[:, 1] = rng.choice([0.0, 1000.0], n)  # on the bottom / top edge
        if trial % 4 == 3:
            world.state[1, :2] = world.state[0, :2]  # two drones at one point
        expected = _features_plain_loop(world.state, world.aircraft.max_bank_rad, 500.0)
        np.testing.assert_array_equal(world.observe().features, expected)


@pytest.mark.parametrize("task,n", [("wildfire", 16), ("wildfire", 17), ("flood", 50)])
def test_threaded_step_equals_the_one_thread_step_bit_for_bit(task, n):
    # from PARALLEL_MIN_DRONES on the world steps with the threaded kernels: same images,
    # features, terms and rewards as the one-thread kernels, cell updates included
    from surveillance_env import SurveillanceEnv, _kernels
    from surveillance_env.world import ThreadChooser

    assert n >= _kernels.PARALLEL_MIN_DRONES
    runs = []
    for parallel in (False, True, None):  # one thread, threads, chosen by timing (the default)
        env = SurveillanceEnv(task, n_drones=n)
        assert env.world.parallel is None
        env.world._chooser = ThreadChooser(every=7, probes=4)  # a round every 7 steps: both kernels take turns
        env.world.parallel = parallel
        env.reset_swarm(seed=n)
        rng = np.random.default_rng(n)
        steps = []
        for t in range(110):  # past a cell update of both tasks (every 25 and 100 steps)
            actions = rng.integers(0, 2, n)
            if t == 60:
                env.world.state[:3, 1] = 0.0  # three drones on the bottom edge: the dy = 0 case
            steps.append(env.step_swarm(actions)[:2])
        runs.append(steps)
    for (o1, r1), (o2, r2) in [*zip(runs[0], runs[1]), *zip(runs[0], runs[2])]:
        for a, b in ((o1.images, o2.images), (o1.features, o2.features), (o1.reward_terms, o2.reward_terms)):
            np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))
        np.testing.assert_array_equal(o1.reward_sums.view(np.int64), o2.reward_sums.view(np.int64))
        np.testing.assert_array_equal(r1.view(np.int64), r2.view(np.int64))
    assert SurveillanceEnv("wildfire", n_drones=_kernels.PARALLEL_MIN_DRONES - 1).world.parallel is False


def test_thread_chooser_probes_both_kernels_and_keeps_the_faster():
    from surveillance_env.world import ThreadChooser

    chooser = ThreadChooser(every=6, probes=4)
    seen = []
    for step in range(18):
        threaded, timed = chooser.next()
        seen.append((threaded, timed))
        if timed:  # threads fast in the first round, slow (a busy machine) in the second
            slow = threaded if step >= 6 else not threaded
            chooser.record(threaded, 1e-2 if slow else 1e-4)
        if step == 5:
            assert chooser.threaded
        if step == 11:
            assert not chooser.threaded
    assert seen[:6] == [(False, True), (True, True), (False, True), (True, True), (True, False), (True, False)]
    assert [t for t, _ in seen[10:12]] == [False, False] and not any(timed for _, timed in seen[10:12])
    # one lucky probe does not decide: the kernels are compared at the median of their probes
    chooser = ThreadChooser(every=9, probes=8)
    for step in range(8):
        threaded, timed = chooser.next()
        assert timed and threaded == bool(step % 2)
        lucky = threaded and step == 1  # one threaded step had both cores, the other three waited
        chooser.record(threaded, 1e-5 if lucky else (1e-2 if threaded else 1e-4))
    assert not chooser.threaded
    with pytest.raises(ValueError, match="every"):
        ThreadChooser(every=4, probes=4)
    with pytest.raises(ValueError, match="even"):
        ThreadChooser(probes=3)
    assert ThreadChooser().probes == 8


# -- reduced observability: field of view and range ----------------------------------------------


@pytest.mark.parametrize("n", [1, 7, 40])
def test_full_circle_azimuths_are_the_thesis_formula_bit_for_bit(n):
    # committed results were made with these images: the 360-degree camera must not move by one ulp
    ac = Aircraft(AircraftParams(camera_n_azimuths=n, camera_fov_deg=360.0))
    np.testing.assert_array_equal(ac.azimuths_rad, 2.0 * np.pi * np.arange(n) / n)
    np.testing.assert_array_equal(Aircraft(AircraftParams(camera_n_azimuths=n)).azimuths_rad, ac.azimuths_rad)
    world = WildfireWorld(1, aircraft=AircraftParams(camera_n_azimuths=n))
    np.testing.assert_array_equal(world._azimuths, [np.cos(ac.azimuths_rad), np.sin(ac.azimuths_rad)])


@pytest.mark.parametrize("fov", [1.0, 90.0, 200.0, 359.0])
def test_a_sector_camera_spreads_its_columns_evenly_around_the_heading(fov):
    ac = Aircraft(AircraftParams(camera_fov_deg=fov))
    assert ac.image_shape == (1, 30, 40)
    j = np.arange(40)
    np.testing.assert_allclose(ac.azimuths_rad, math.radians(fov) * ((j + 0.5) / 40 - 0.5), rtol=0, atol=1e-15)
    step = math.radians(fov) / 40
    np.testing.assert_allclose(np.diff(ac.azimuths_rad), step)
    # half a column inside either edge, symmetric about straight ahead, right (clockwise) edge first
    assert ac.azimuths_rad[0] == pytest.approx(-math.radians(fov) / 2 + step / 2)
    np.testing.assert_allclose(ac.azimuths_rad + ac.azimuths_rad[::-1], 0.0, atol=1e-15)


def _single_cell_image(aircraft, drone_xy, heading, cell_xy):
    world = WildfireWorld(1, aircraft=aircraft)
    world.reset(np.random.default_rng(0))
    world.positions[:] = [drone_xy]
    world.headings[:] = [heading]
    world.active = np.zeros_like(world.active)
    world.active[int(cell_xy[1] // 10), int(cell_xy[0] // 10)] = True
    return world.observe().images[0, 0]


@pytest.mark.parametrize("heading", [0.0, 2.0, 5.0])
def test_a_cell_behind_the_drone_is_out_of_a_forward_field_of_view(heading):
    drone = np.array([505.0, 505.0])
    behind = drone - 100.0 * np.array([math.cos(heading), math.sin(heading)])
    assert _single_cell_image(AircraftParams(camera_fov_deg=360.0), drone, heading, behind).sum() > 0
    assert _single_cell_image(AircraftParams(camera_fov_deg=90.0), drone, heading, behind).sum() == 0
    # straight ahead it is in view of the narrow camera, in its two middle columns
    ahead = drone + 100.0 * np.array([math.cos(heading), math.sin(heading)])
    image = _single_cell_image(AircraftParams(camera_fov_deg=90.0), drone, heading, ahead)
    assert image.sum() > 0 and set(np.nonzero(image)[1]) <= {19, 20}


def test_a_sector_camera_column_looks_along_its_azimuth():
    params = AircraftParams(camera_fov_deg=90.0)
    ac = Aircraft(params)
    drone, heading, ring, col = np.array([503.0, 497.0]), 1.0, 25, 33  # column 33: 30.4 deg left
    angle = heading + ac.azimuths_rad[col]
    cell = drone + ac.ranges_m[ring] * np.array([math.cos(angle), math.sin(angle)])
    image = _single_cell_image(params, drone, heading, cell)
    assert image[ring, col] == 1
    assert set(np.nonzero(image)[1]) <= {col - 1, col, col + 1}


def test_a_short_range_camera_sees_near_cells_only():
    drone, heading = np.array([505.0, 505.0]), 0.0
    near, far = drone + [50.0, 0.0], drone + [300.0, 0.0]
    short = AircraftParams(camera_max_range_m=120.0)
    assert _single_cell_image(short, drone, heading, near).sum() > 0
    assert _single_cell_image(short, drone, heading, far).sum() == 0
    # the 500 m camera sees a cell that far out where one of its rings crosses it (ring 27, 283 m)
    on_ring = drone + [Aircraft().ranges_m[26], 0.0]
    assert _single_cell_image(AircraftParams(), drone, heading, on_ring).sum() > 0
    assert _single_cell_image(short, drone, heading, on_ring).sum() == 0
    assert Aircraft(short).ranges_m[-1] == pytest.approx(120.0)
    assert Aircraft(short).image_shape == Aircraft().image_shape


@pytest.mark.parametrize("fov", [0, 0.0, -5, 400, 360.0001, math.nan, math.inf, True, "90", None])
def test_bad_field_of_view_is_rejected_by_name(fov):
    with pytest.raises(ValueError, match=r"camera_fov_deg must be a finite number in \(0, 360\], got"):
        AircraftParams(camera_fov_deg=fov)


def test_field_of_view_accepts_the_whole_range():
    assert AircraftParams(camera_fov_deg=np.float32(90.0)).camera_fov_deg == 90.0
    assert type(AircraftParams(camera_fov_deg=np.int64(360)).camera_fov_deg) is float
    assert AircraftParams(camera_fov_deg=1e-3).camera_fov_deg == 1e-3
