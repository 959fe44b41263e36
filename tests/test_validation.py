"""Bad parameters get a ValueError that names them and the accepted range; NumPy scalars pass."""

import dataclasses
import math

import numpy as np
import pytest

from surveillance_env import AircraftParams, RewardParams, SurveillanceEnv, WildfireParams, WildfireWorld
from surveillance_env._validation import (
    require_bool,
    require_choice,
    require_int,
    require_real,
    split_params,
    validate_fields,
)
from surveillance_env.flood import MAX_FLOW_DT_S, FloodParams

# (params class, keyword, bad value, what the message must say)
BAD = [
    (AircraftParams, "speed_mps", True, r"speed_mps must be a finite number > 0, got True"),
    (AircraftParams, "speed_mps", math.inf, r"speed_mps must be a finite number > 0, got inf"),
    (AircraftParams, "speed_mps", math.nan, r"speed_mps must be a finite number > 0, got nan"),
    (AircraftParams, "speed_mps", "20", r"speed_mps must be a finite number > 0, got '20'"),
    (AircraftParams, "speed_mps", -1.0, r"speed_mps must be a finite number > 0, got -1.0"),
    (AircraftParams, "max_bank_deg", 90.0, r"max_bank_deg must be a finite number in \(0, 90\), got 90.0"),
    (AircraftParams, "max_bank_deg", 120, r"max_bank_deg must be a finite number in \(0, 90\), got 120"),
    (AircraftParams, "bank_step_deg", 0.0, r"bank_step_deg must be a finite number in \(0, 90\)"),
    (AircraftParams, "camera_clamp_to_edge", "no", r"camera_clamp_to_edge must be True or False, got 'no'"),
    (AircraftParams, "camera_clamp_to_edge", 0, r"camera_clamp_to_edge must be True or False, got 0"),
    (AircraftParams, "camera_n_azimuths", 40.0, r"camera_n_azimuths must be an integer >= 1, got 40.0"),
    (AircraftParams, "camera_n_ranges", 0, r"camera_n_ranges must be an integer >= 1, got 0"),
    (AircraftParams, "start_low_m", -5.0, r"start_low_m must be a finite number >= 0"),
    (RewardParams, "lambda_distance", math.inf, r"lambda_distance must be a finite number >= 0, got inf"),
    (RewardParams, "lambda_inactive", -math.inf, r"lambda_inactive must be a finite number >= 0, got -inf"),
    (RewardParams, "lambda_bank", math.nan, r"lambda_bank must be a finite number >= 0, got nan"),
    (RewardParams, "lambda_proximity", np.float64(np.inf), r"lambda_proximity must be a finite number >= 0"),
    (RewardParams, "proximity_scale_m", math.inf, r"proximity_scale_m must be a finite number > 0"),
    (RewardParams, "inactive_radius_cells", False, r"inactive_radius_cells must be a finite number > 0"),
    (WildfireParams, "spinup_updates", 2.5, r"spinup_updates must be an integer >= 0, got 2.5"),
    (WildfireParams, "spinup_updates", -1, r"spinup_updates must be an integer >= 0, got -1"),
    (WildfireParams, "fuel_max", 40000, r"fuel_max must be an integer in \[1, 32767\], got 40000"),
    (WildfireParams, "ignition_weight", 1.0, r"ignition_weight must be a finite number in \[0, 1\), got 1.0"),
    (WildfireParams, "window", 7.0, r"window must be an integer >= 1, got 7.0"),
    (WildfireParams, "episode_steps", True, r"episode_steps must be an integer >= 1, got True"),
    (FloodParams, "flow_dt_s", 1e6, rf"flow_dt_s must be a finite number in \(0, {MAX_FLOW_DT_S:g}\]"),
    (FloodParams, "flow_dt_s", math.inf, r"flow_dt_s must be a finite number in \(0, 600\]"),
    (FloodParams, "spinup_updates", 2.5, r"spinup_updates must be an integer >= 0, got 2.5"),
    (FloodParams, "steep_slopes", "yes", r"steep_slopes must be True or False, got 'yes'"),
    (FloodParams, "alpha", 1.5, r"alpha must be a finite number in \(0, 1\], got 1.5"),
    (FloodParams, "theta", -0.1, r"theta must be a finite number in \[0, 1\], got -0.1"),
    (FloodParams, "flow_gravity_mps2", math.inf, r"flow_gravity_mps2 must be a finite number > 0"),
    (FloodParams, "flow_solver", "fortran", r"flow_solver must be one of 'numba', 'landlab', got 'fortran'"),
    (FloodParams, "n_cells", 2, r"n_cells must be an integer >= 3, got 2"),
]


@pytest.mark.parametrize("cls, name, value, message", BAD, ids=[f"{c.__name__}.{n}={v!r}" for c, n, v, _ in BAD])
def test_bad_value_is_rejected_with_its_name_and_range(cls, name, value, message):
    with pytest.raises(ValueError, match=message):
        cls(**{name: value})


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("speed_mps", True, "speed_mps"),
        ("max_bank_deg", 90, "max_bank_deg"),
        ("lambda_bank", math.inf, "lambda_bank"),
        ("camera_clamp_to_edge", "no", "camera_clamp_to_edge must be True or False"),
        ("spinup_updates", 2.5, "spinup_updates must be an integer"),
        ("inactive_radius_cells", 1e6, r"inactive_radius_cells must be a finite number in \(0, 141.421\]"),
        ("inactive_radius_cells", 142.0, r"the map's diagonal in cells"),
        ("track_steps", 0, "track_steps must be an integer >= 1"),
        ("start_high_m", 1200.0, r"start_high_m must be at most the map's side \(1000 m\)"),
    ],
)
def test_bad_keyword_of_the_env_is_rejected_clearly(name, value, message):
    with pytest.raises(ValueError, match=message):
        SurveillanceEnv("wildfire", 2, **{name: value})


def test_flood_env_rejects_a_huge_flow_step():
    with pytest.raises(ValueError, match=r"flow_dt_s must be a finite number in \(0, 600\] \(MAX_FLOW_DT_S\)"):
        SurveillanceEnv("flood", 2, flow_dt_s=1e6)


def test_largest_inactive_radius_works():
    # the bound is the diagonal: at it every disk holds the whole map
    world = WildfireWorld(1, rewards=RewardParams(inactive_radius_cells=math.hypot(100, 100)))
    world.reset(np.random.default_rng(0))
    inactive = (~world.active).sum()
    np.testing.assert_array_equal(world.maps.inactive_count, inactive)


@pytest.mark.parametrize(
    "cls, kw",
    [
        (AircraftParams, {"speed_mps": np.float32(20.0), "max_bank_deg": np.float64(50.0)}),
        (AircraftParams, {"camera_n_azimuths": np.int64(40), "camera_n_ranges": np.int32(30)}),
        (AircraftParams, {"camera_clamp_to_edge": np.bool_(False)}),
        (AircraftParams, {"start_low_m": 0, "gravity_mps2": 10}),  # Python ints are numbers too
        (RewardParams, {"lambda_bank": np.float16(0.5), "inactive_radius_cells": np.int8(3)}),
        (WildfireParams, {"fuel_min": np.int32(3), "fuel_max": np.uint8(4), "spinup_updates": np.int64(2)}),
        (FloodParams, {"flow_dt_s": np.float32(MAX_FLOW_DT_S), "spinup_updates": np.int16(0)}),
    ],
)
def test_numpy_scalars_are_accepted_and_stored_as_python_numbers(cls, kw):
    params, defaults = cls(**kw), cls()
    for name, value in kw.items():
        stored = getattr(params, name)
        assert stored == value
        # stored as the Python type of the field (float, int or bool), whatever came in
        assert type(stored) is type(getattr(defaults, name))


def test_float32_speed_flies_exactly_like_the_python_float():
    # a float32 left in the constants would change g / v * dt in the last bits
    runs = []
    for speed in (20.0, np.float32(20.0)):
        env = SurveillanceEnv("wildfire", 2, speed_mps=speed)
        env.reset_swarm(3)
        for t in range(50):
            env.step_swarm(np.array([t % 2, 0]))
        runs.append(env.world.state.copy())
    np.testing.assert_array_equal(*runs)


def test_every_field_of_every_params_class_is_checked():
    # validate_fields refuses a dataclass with an unchecked field; build every class once
    for cls in (AircraftParams, RewardParams, WildfireParams, FloodParams):
        cls()

    @dataclasses.dataclass(frozen=True)
    class Unchecked:
        a: float = 1.0
        b: float = 2.0

        def __post_init__(self):
            validate_fields(self, {"a": lambda v, n: v})

    with pytest.raises(TypeError, match="no check for"):
        Unchecked()


def test_no_keyword_belongs_to_two_models():
    for task_cls in (WildfireParams, FloodParams):
        routed = split_params({"gravity_mps2": 9.0}, (task_cls, AircraftParams, RewardParams))
        assert routed[1] == {"gravity_mps2": 9.0}
    with pytest.raises(TypeError, match="declared by both"):
        split_params({}, (WildfireParams, WildfireParams))


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: require_real(5.0, "x", 0, 1), r"x must be a finite number in \[0, 1\], got 5.0"),
        (lambda: require_real(0.0, "x", 0, 1, low_open=True), r"x must be a finite number in \(0, 1\]"),
        (lambda: require_real(1.0, "x", None, 1, high_open=True), r"x must be a finite number < 1, got 1.0"),
        (lambda: require_real(None, "x"), r"x must be a finite number, got None"),
        (lambda: require_int(np.float64(2.0), "n", 1), r"n must be an integer >= 1, got .*2\.0"),
        (lambda: require_int(11, "n", 1, 10), r"n must be an integer in \[1, 10\], got 11"),
        (lambda: require_bool(1, "flag"), r"flag must be True or False, got 1"),
        (lambda: require_choice("c", "mode", ("a", "b")), r"mode must be one of 'a', 'b', got 'c'"),
    ],
)
def test_helpers_name_the_parameter_and_the_range(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_helpers_return_plain_python_values():
    assert type(require_real(np.float32(1.5), "x")) is float and require_real(np.float32(1.5), "x") == 1.5
    assert type(require_real(np.int64(2), "x")) is float
    assert type(require_int(np.uint16(7), "n")) is int and require_int(np.uint16(7), "n") == 7
    assert require_bool(np.bool_(True), "flag") is True
    assert require_choice("b", "mode", ("a", "b")) == "b"
