"""The swarm's agent prototype: a fixed-wing drone with a down-looking camera.

All drones of a swarm are identical, so one :class:`Aircraft` describes every
one of them; the state of the swarm lives in arrays owned by
:class:`~surveillance_env.world.World`. The hot loops are compiled with numba
(see ``surveillance_env._kernels``); this module holds the parameters and
the reference formulas that the tests check against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from surveillance_env._validation import boolean, integer, non_negative, positive, real, validate_fields


@dataclass(frozen=True)
class AircraftParams:
    """Kinematics and camera of one fixed-wing drone.

    Defaults follow the thesis (SPEC section 2-3) and Julian & Kochenderfer (2019).

    Attributes
    ----------
    speed_mps : float
        Constant airspeed v, in m/s.
    dt_s : float
        Decision period, in s (10 Hz).
    bank_step_deg : float
        Change of the bank angle per action, in degrees, in (0, 90). Action 0
        raises the bank by this much, action 1 lowers it.
    max_bank_deg : float
        Bank angle limit (absolute value), in degrees, in (0, 90): at 90 the
        turn rate g tan(bank) / v would be infinite. A positive bank turns the
        drone left (counter-clockwise seen from above), a negative one right.
    gravity_mps2 : float
        Gravitational acceleration g, in m/s^2, that sets the turn rate.
    start_low_m, start_high_m : float
        Start positions are drawn uniformly in [start_low_m, start_high_m]^2
        (0 <= low < high; the square must lie on the map).
    camera_n_azimuths : int
        Image columns (>= 1), n azimuths evenly spread over the field of view
        (see ``camera_fov_deg``), counter-clockwise: towards the left, the side
        a positive bank turns to.
    camera_n_ranges : int
        Image rows (>= 1): range rings. Row k-1 samples range
        ``R * tan(k*D) / tan(n*D)`` for k = 1..n, denser right below the drone.
    camera_max_range_m : float
        R, the range of the outermost ring, in m.
    camera_fov_deg : float
        Field of view F, in degrees, in (0, 360]. At 360 (the thesis's camera)
        column j looks ``2 pi j / n`` rad counter-clockwise from the heading:
        column 0 straight ahead, column n/4 to the left. Below 360 the columns
        cover the sector of width F centred on the heading, column j at
        ``radians(F) * ((j + 0.5) / n - 0.5)`` rad from it: column 0 at the
        right edge, the last column at the left edge, straight ahead between
        the two middle columns (for even n).
    camera_ring_step_deg : float
        D, the angular step between rings seen from the drone, in degrees
        (n * D must stay below 90: the outermost ring below the horizon).
    camera_clamp_to_edge : bool
        Samples that fall off the map read the nearest edge cell (reference
        behaviour). If False they read "nothing of interest" (0).
    feature_range_m : float
        The range to another drone is divided by this in the features (500 m).

    Notes
    -----
    ``camera_max_range_m`` and ``camera_fov_deg`` are the two knobs of reduced
    observability: a smaller R pulls every ring in (the tangent law scales
    with R), a smaller F narrows the columns onto a forward sector. Neither
    changes the image's shape (1, camera_n_ranges, camera_n_azimuths), so a
    network built for the thesis's camera takes either; the samples only get
    denser. :func:`surveillance_env.coverage.coverage` measures the footprint
    (range <= R and bearing within +-F/2 of the heading).
    """

    speed_mps: float = 20.0
    dt_s: float = 0.1
    bank_step_deg: float = 5.0
    max_bank_deg: float = 50.0
    gravity_mps2: float = 9.8
    start_low_m: float = 200.0
    start_high_m: float = 800.0
    camera_n_azimuths: int = 40
    camera_n_ranges: int = 30
    camera_max_range_m: float = 500.0
    camera_fov_deg: float = 360.0
    camera_ring_step_deg: float = 2.635
    camera_clamp_to_edge: bool = True
    feature_range_m: float = 500.0

    def __post_init__(self) -> None:
        below_right_angle = real(0.0, 90.0, low_open=True, high_open=True)
        validate_fields(
            self,
            {
                "speed_mps": positive(),
                "dt_s": positive(),
                "bank_step_deg": below_right_angle,
                "max_bank_deg": below_right_angle,
                "gravity_mps2": positive(),
                "start_low_m": non_negative(),
                "start_high_m": positive(),
                "camera_n_azimuths": integer(1),
                "camera_n_ranges": integer(1),
                "camera_max_range_m": positive(),
                "camera_fov_deg": positive(360.0),
                "camera_ring_step_deg": below_right_angle,
                "camera_clamp_to_edge": boolean(),
                "feature_range_m": positive(),
            },
        )
        if self.start_low_m >= self.start_high_m:
            raise ValueError(f"start_low_m ({self.start_low_m}) must be below start_high_m ({self.start_high_m})")
        if self.camera_n_ranges * self.camera_ring_step_deg >= 90.0:
            raise ValueError(
                "camera_n_ranges * camera_ring_step_deg must stay below 90 degrees "
                "(the outermost ring would be at the horizon)"
            )


def camera_azimuths_rad(n_azimuths: int, fov_deg: float = 360.0) -> np.ndarray:
    """Angles of the image columns from the heading, in rad, counter-clockwise, shape (n,).

    Over the full circle (``fov_deg == 360``) column j looks ``2 pi j / n``
    (column 0 straight ahead; computed exactly as the thesis's camera always
    has, so that its images stay bit for bit the same). Over a sector of F
    degrees the columns sit at the centres of n equal slices of the sector
    centred on the heading, ``radians(F) * ((j + 0.5) / n - 0.5)``.

    Examples
    --------
    >>> np.degrees(camera_azimuths_rad(4)).tolist()
    [0.0, 90.0, 180.0, 270.0]
    >>> np.degrees(camera_azimuths_rad(4, 90.0)).round(6).tolist()
    [-33.75, -11.25, 11.25, 33.75]
    """
    if fov_deg == 360.0:
        return 2.0 * np.pi * np.arange(n_azimuths) / n_azimuths
    return math.radians(fov_deg) * ((np.arange(n_azimuths) + 0.5) / n_azimuths - 0.5)


class Aircraft:
    """Fixed-wing drone prototype: kinematics and camera geometry.

    Kinematics per decision step, in this order (all drones at once)::

        bank    <- clip(bank + a * step, -max_bank, max_bank),  a = +1 for action 0, -1 for action 1
        heading <- (heading + g * tan(bank) / v * dt) mod 2 pi
        position <- clip(position + v * dt * (cos heading, sin heading), 0, world size)

    with x east, y north and the heading counter-clockwise from east. A
    positive bank makes the heading grow, so it **turns the drone left**
    (counter-clockwise seen from above); a negative bank turns it right.
    Action 0 (bank up) therefore steers left, action 1 right; held, either
    one flies a circle of radius v^2 / (g tan(max_bank)) (34 m at 20 m/s and
    50 degrees) with its centre on that side.

    The camera samples, for every drone, a polar grid of ``n_ranges x n_azimuths``
    points on the ground (see :class:`AircraftParams`): ring k at range
    ``ranges_m[k]``, column j at ``azimuths_rad[j]`` from the heading
    (:func:`camera_azimuths_rad`), which the compiled camera reads as cosines
    and sines (see :class:`~surveillance_env.world.ActiveCellWorld`).

    Parameters
    ----------
    params : AircraftParams
        Physical constants; the defaults are the thesis's.

    Examples
    --------
    >>> ac = Aircraft()
    >>> round(ac.turn_radius_m(50.0), 1)
    34.2
    """

    def __init__(self, params: AircraftParams | None = None) -> None:
        self.params = params or AircraftParams()
        p = self.params
        k = np.arange(1, p.camera_n_ranges + 1, dtype=np.float64)
        d = math.radians(p.camera_ring_step_deg)
        self.ranges_m = p.camera_max_range_m * np.tan(k * d) / math.tan(p.camera_n_ranges * d)
        self.azimuths_rad = camera_azimuths_rad(p.camera_n_azimuths, p.camera_fov_deg)
        self.max_bank_rad = math.radians(p.max_bank_deg)
        self.bank_step_rad = math.radians(p.bank_step_deg)
        self.image_shape = (1, p.camera_n_ranges, p.camera_n_azimuths)

    def turn_radius_m(self, bank_deg: float) -> float:
        """Radius of a steady coordinated turn at ``bank_deg``: v^2 / (g tan(bank))."""
        p = self.params
        return p.speed_mps**2 / (p.gravity_mps2 * math.tan(math.radians(bank_deg)))

    def sample_points(self, position: np.ndarray, heading: float) -> np.ndarray:
        """Ground points (x, y) in m sampled by the camera of one drone, shape (rings, azimuths, 2).

        Reference (slow, readable) version of what the compiled step computes.
        """
        ang = heading + self.azimuths_rad
        x = position[0] + self.ranges_m[:, None] * np.cos(ang)[None, :]
        y = position[1] + self.ranges_m[:, None] * np.sin(ang)[None, :]
        return np.stack([x, y], axis=-1)
