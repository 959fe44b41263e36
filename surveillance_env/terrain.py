"""Eroded random terrain on a Landlab grid (SPEC section 5, the flood task's landscape).

A :class:`Terrain` owns a Landlab ``RasterModelGrid`` and redraws its
``topographic__elevation`` field on demand: a random noise surface, then
fluvial erosion with D4/D8 flow routing (``FlowAccumulator``) and the
stream-power law (``FastscapeEroder``) while the core nodes are uplifted, which
carves valleys into the noise. Two generators are offered:

``"thesis"`` (:class:`ThesisTerrainParams`, the flood task's default)
    The generator of the thesis's code (``FloodWorld.simple_topography`` of
    ``dabalda/drl_for_natural_disaster_monitoring``, built on the Fourier noise
    of ``dandrino/terrain-erosion-3-ways``): ridged fractal noise, the sum over
    octaves p = 1..9 of ``|fBm band [2^p, 2^(p+1)) - 0.5| / 2^p``, normalised,
    then (1 - x)^2 x 200 m, which makes broad flat lowlands and sharp ridges;
    all four grid edges closed (no water or sediment leaves); 100 steps of
    dt = 0.5 of D4 routing + ``FastscapeEroder(K_sp=0.3, m_sp=0.5, n_sp=1)``,
    with an uplift of 0.001 per unit time added to the core nodes after each
    step. Its random numbers come from the episode's generator (the 2019 code
    drew them from the global ``np.random``).
``"valleys"`` (:class:`ValleyTerrainParams`)
    This package's earlier design, not the thesis's: a band-limited Brownian
    surface of 20 m relief, open (fixed-value) edges, 50 one-year steps of D8
    routing + ``FastscapeEroder(K_sp=0.05)`` with 0.1 m/yr uplift first:
    ~18-22 m of relief, a valley network, small floods that settle early.

The erosion runs on ``surveillance_env._erosion.NumbaStreamPowerErosion``
(``erosion_solver="numba"``, the default), a compiled twin of the Landlab loop
that gives the same elevations bit for bit ~15 times faster, or on Landlab's
own components (``erosion_solver="landlab"``, the reference).

Examples
--------
>>> import numpy as np
>>> z = Terrain((100, 100), 10.0, "thesis").generate(np.random.default_rng(0))
>>> bool(150.0 < z.max() - z.min() <= 200.0)
True
>>> z = Terrain((100, 100), 10.0, "valleys").generate(np.random.default_rng(0))
>>> bool(10.0 < z.max() - z.min() < 30.0)
True
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any

import numpy as np

from surveillance_env._validation import (
    boolean,
    choice,
    integer,
    non_negative,
    positive,
    real,
    require_positive,
    validate_fields,
)

# Landlab flow directors offered, by the short name used in the parameters.
FLOW_DIRECTORS = {"D8": "FlowDirectorD8", "D4": "FlowDirectorSteepest"}
EROSION_SOLVERS = ("numba", "landlab")


def _erosion_checks() -> dict[str, Any]:
    return {
        "erosion_steps": integer(0),
        "erosion_dt_yr": positive(),
        "k_sp": non_negative(),
        "m_sp": positive(),
        "n_sp": positive(),
        "uplift_m_per_yr": non_negative(),
        "uplift_before_erosion": boolean(),
        "flow_director": choice(FLOW_DIRECTORS),
        "closed_edges": boolean(),
        "erosion_solver": choice(EROSION_SOLVERS),
    }


@dataclass(frozen=True)
class ThesisTerrainParams:
    """The thesis's terrain generator (module docstring), the flood task's default.

    Attributes
    ----------
    relief_scale_m : float
        The ridged noise, in [0, 1], is multiplied by this, m (200, the 2019 code's
        ``vertical_scale``).
    octaves : int
        Octaves p = 1..octaves of the ridged noise (9). Octave p keeps the radial
        frequencies in the open band (2^p, 2^(p+1)) cycles per map side; on a 100 x 100
        grid the bands from p = 7 on are empty (above the Nyquist corner, ~70.7) and
        add only a constant, as in the 2019 code.
    spectral_exponent : float
        Amplitude of each Fourier component: f^spectral_exponent (-1, the 2019 code's
        ``fbm(shape, -1, ...)``), with uniformly random phases.
    erosion_steps : int
        Erosion steps (100: ``total_time`` 50 / ``dt`` 0.5 in the 2019 code).
    erosion_dt_yr : float
        Length of one erosion step (0.5), in Landlab's time unit for the stream-power law.
    k_sp, m_sp, n_sp : float
        ``FastscapeEroder``'s erodibility and exponents (0.3, 0.5, 1).
    uplift_m_per_yr : float
        Uplift of the core nodes per unit time (0.001).
    uplift_before_erosion : bool
        Add the step's uplift before routing and erosion (False: after, as the 2019 code).
    flow_director : str
        "D4" (``FlowDirectorSteepest``, ``FlowAccumulator``'s default and the 2019 code's) or "D8".
    closed_edges : bool
        All four grid edges closed (True, the 2019 code's ``set_closed_boundaries_at_grid_edges``).
    erosion_solver : str
        "numba" (compiled twin, default) or "landlab" (Landlab's components).
    """

    relief_scale_m: float = 200.0
    octaves: int = 9
    spectral_exponent: float = -1.0
    erosion_steps: int = 100
    erosion_dt_yr: float = 0.5
    k_sp: float = 0.3
    m_sp: float = 0.5
    n_sp: float = 1.0
    uplift_m_per_yr: float = 0.001
    uplift_before_erosion: bool = False
    flow_director: str = "D4"
    closed_edges: bool = True
    erosion_solver: str = "numba"

    kind = "thesis"

    def __post_init__(self) -> None:
        validate_fields(
            self,
            {
                "relief_scale_m": positive(),
                "octaves": integer(1, 16),
                "spectral_exponent": real(-8.0, 8.0),
                **_erosion_checks(),
            },
        )

    def noise(self, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
        """The initial surface, m: ridged fractal noise x :attr:`relief_scale_m`."""
        return self.relief_scale_m * ridged_fractal_surface(rng, shape, self.octaves, self.spectral_exponent)


@dataclass(frozen=True)
class ValleyTerrainParams:
    """This package's earlier terrain (module docstring): Brownian noise, open edges.

    Defaults are the values measured for it (maximum relief ~18-22 m after
    erosion on a 100 x 100 grid of 10 m).

    Attributes
    ----------
    spectral_exponent : float
        beta: the noise's power spectral density goes as f^-beta (2: a Brownian surface).
    min_frequency, max_frequency : float
        The band kept, in cycles per cell (0.01-0.1: wavelengths of 10 to 100 cells).
        Frequencies are radial, sqrt(fx^2 + fy^2).
    relief_scale_m : float
        The noise is shifted and scaled to span [0, relief_scale_m] m before erosion (20 m).
    erosion_steps : int
        Erosion time steps (50: with 1 yr steps, 50 years).
    erosion_dt_yr : float
        Length of one erosion step, in years (1).
    k_sp : float
        Stream-power erodibility K of ``FastscapeEroder`` (0.05; units m^(1-2m) / yr).
    m_sp, n_sp : float
        Stream-power exponents on drainage area and slope (Landlab's defaults 0.5 and 1).
    uplift_m_per_yr : float
        Rock uplift rate of the core nodes, m/yr (0.1); boundary nodes stay put.
    uplift_before_erosion : bool
        Add each step's uplift before routing and erosion (True).
    flow_director : str
        "D8" (steepest of 8 neighbours, the default) or "D4" (of 4 neighbours).
    closed_edges : bool
        False (default): the edges are open, fixed-value nodes, where water and sediment leave.
    erosion_solver : str
        "numba" (compiled twin, default) or "landlab" (Landlab's components).
    """

    spectral_exponent: float = 2.0
    min_frequency: float = 0.01
    max_frequency: float = 0.1
    relief_scale_m: float = 20.0
    erosion_steps: int = 50
    erosion_dt_yr: float = 1.0
    k_sp: float = 0.05
    m_sp: float = 0.5
    n_sp: float = 1.0
    uplift_m_per_yr: float = 0.1
    uplift_before_erosion: bool = True
    flow_director: str = "D8"
    closed_edges: bool = False
    erosion_solver: str = "numba"

    kind = "valleys"

    def __post_init__(self) -> None:
        validate_fields(
            self,
            {
                "spectral_exponent": non_negative(),
                "min_frequency": non_negative(),
                "max_frequency": positive(0.5 * 2**0.5, note=" cycles/cell (sqrt(2)/2)"),
                "relief_scale_m": positive(),
                **_erosion_checks(),
            },
        )
        if not self.min_frequency < self.max_frequency:
            raise ValueError(f"min_frequency ({self.min_frequency}) must be below max_frequency ({self.max_frequency})")

    def noise(self, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
        """The initial surface, m: Brownian noise shifted and scaled to [0, relief_scale_m]."""
        noise = brownian_surface(rng, shape, self.spectral_exponent, self.min_frequency, self.max_frequency)
        noise -= noise.min()
        span = noise.max()
        if span > 0:
            noise *= self.relief_scale_m / span
        return noise


TerrainParams = ThesisTerrainParams | ValleyTerrainParams
#: Generator name -> its parameter class.
TERRAINS: dict[str, type] = {"thesis": ThesisTerrainParams, "valleys": ValleyTerrainParams}


def terrain_params(value: Any, name: str = "terrain") -> TerrainParams:
    """Parameters from a generator name, a parameter object, or a dict of fields.

    A dict may name its generator under ``"kind"`` (default ``"thesis"``); its
    other keys are fields of that generator's class.

    >>> terrain_params("valleys").relief_scale_m
    20.0
    >>> terrain_params({"kind": "thesis", "erosion_steps": 10}).erosion_steps
    10
    """
    if isinstance(value, str):
        value = {"kind": value}
    if isinstance(value, dict):
        fields = dict(value)
        kind = fields.pop("kind", "thesis")
        if kind not in TERRAINS:
            raise ValueError(f"{name}: unknown terrain generator {kind!r}; choose one of {', '.join(TERRAINS)}")
        cls = TERRAINS[kind]
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - known)
        if unknown:
            raise ValueError(
                f"unknown {name} parameter(s) {', '.join(unknown)} of the {kind!r} terrain; "
                f"accepted: kind, {', '.join(sorted(known))}"
            )
        return cls(**fields)
    if not isinstance(value, tuple(TERRAINS.values())):
        raise ValueError(
            f"{name} must be a generator name ({', '.join(TERRAINS)}), a dict or one of "
            f"{', '.join(c.__name__ for c in TERRAINS.values())}, got {type(value).__name__}"
        )
    return value


def _band_envelope(shape: tuple[int, int], exponent: float, lower: float, upper: float) -> np.ndarray | None:
    """Fourier amplitudes f^exponent in the open band (lower, upper), None if the band is empty."""
    freqs = [np.fft.fftfreq(n, d=1.0 / n) for n in shape]
    radial = np.hypot(*np.meshgrid(*freqs, indexing="ij"))
    band = (radial > lower) & (radial < upper) & (radial != 0)
    if not band.any():
        return None
    envelope = np.zeros(shape)
    envelope[band] = radial[band] ** exponent
    return envelope


@functools.lru_cache(maxsize=16)
def _octave_envelopes(shape: tuple[int, int], octaves: int, exponent: float) -> tuple[np.ndarray | None, ...]:
    # The same for every surface of a shape: computed once (a reset redraws only the phases).
    envelopes = tuple(_band_envelope(shape, exponent, 2.0**p, 2.0 ** (p + 1)) for p in range(1, octaves + 1))
    for e in envelopes:
        if e is not None:
            e.setflags(write=False)
    return envelopes


def fourier_band_noise(
    rng: np.random.Generator,
    shape: tuple[int, int],
    exponent: float,
    lower: float,
    upper: float,
    envelope: np.ndarray | None = None,
) -> np.ndarray:
    """Noise of random phases whose Fourier amplitudes go as f^exponent in the band (lower, upper).

    Frequencies f are radial and counted in cycles per map side (integers along
    each axis). The result, the real part of the inverse transform, is
    normalised to [0, 1]; an empty band gives a constant 1 (what the 2019 code's
    ``np.interp`` normalisation returns for a flat array). The phases are drawn
    from ``rng`` in every case, so that each octave takes the same share of the
    stream. ``envelope`` may pass the band's amplitudes precomputed.
    """
    shape = (int(shape[0]), int(shape[1]))
    u = rng.random(shape)
    if envelope is None:
        envelope = _band_envelope(shape, exponent, lower, upper)
    if envelope is None:
        return np.ones(shape)
    out = np.real(np.fft.ifft2(np.fft.fft2(np.exp(2j * np.pi * u)) * envelope))
    lo, hi = out.min(), out.max()
    if not hi > lo:
        return np.ones(shape)
    return (out - lo) / (hi - lo)


def ridged_fractal_surface(
    rng: np.random.Generator, shape: tuple[int, int], octaves: int = 9, exponent: float = -1.0
) -> np.ndarray:
    """The thesis's ridged noise in [0, 1]: ``(1 - normalise(sum_p |band_p - 0.5| / 2^p))^2``.

    Octave p = 1..octaves is :func:`fourier_band_noise` in (2^p, 2^(p+1)); the
    folded octaves are ridges where the band noise crosses its middle value,
    the square flattens the lowlands.
    """
    shape = (int(shape[0]), int(shape[1]))
    envelopes = _octave_envelopes(shape, int(octaves), float(exponent))
    total = np.zeros(shape)
    for p, envelope in zip(range(1, octaves + 1), envelopes):
        a = 2.0**p
        band = fourier_band_noise(rng, shape, exponent, a, 2.0 * a, envelope=envelope)
        total += np.abs(band - 0.5) / a
    lo, hi = total.min(), total.max()
    x = (total - lo) / (hi - lo) if hi > lo else np.zeros(shape)
    return (1.0 - x) ** 2


def brownian_surface(
    rng: np.random.Generator,
    shape: tuple[int, int],
    spectral_exponent: float = 2.0,
    min_frequency: float = 0.01,
    max_frequency: float = 0.1,
) -> np.ndarray:
    """Band-limited power-law (Fourier) noise, unscaled.

    White Gaussian noise is filtered in the Fourier domain by an amplitude
    f^(-beta/2) for radial frequencies f (cycles per cell) in
    [min_frequency, max_frequency] and 0 elsewhere, so the power spectrum goes
    as f^-beta inside the band. The result is periodic, has zero mean and is
    returned unscaled, shape ``shape`` ([row, col]).
    """
    n_rows, n_cols = shape
    white = rng.standard_normal((n_rows, n_cols))
    fy = np.fft.fftfreq(n_rows)[:, None]
    fx = np.fft.rfftfreq(n_cols)[None, :]
    f = np.hypot(fx, fy)
    band = (f >= min_frequency) & (f <= max_frequency) & (f > 0)
    gain = np.zeros_like(f)
    gain[band] = f[band] ** (-0.5 * spectral_exponent)
    return np.fft.irfft2(np.fft.rfft2(white) * gain, s=(n_rows, n_cols))


class Terrain:
    """A Landlab ``RasterModelGrid`` whose elevation is redrawn by :meth:`generate`.

    The grid and its erosion solver are built once; :meth:`generate`
    overwrites every field they read, so a surface depends only on the
    generator passed in (a reused :class:`Terrain` gives bit for bit the
    surface a fresh one gives).

    Parameters
    ----------
    shape : (int, int)
        Nodes per column and per row (100 x 100).
    spacing_m : float
        Node spacing, in m (10).
    params : ThesisTerrainParams, ValleyTerrainParams, str or dict, optional
        The generator and its parameters (:func:`terrain_params`; default: the thesis's).

    Attributes
    ----------
    grid : landlab.RasterModelGrid
        Closed or open edges as the parameters say; fields ``topographic__elevation`` (m)
        and, after :meth:`generate`, ``drainage_area`` (m^2) and ``flow__receiver_node``
        of the last erosion step's routing.
    """

    def __init__(self, shape: tuple[int, int], spacing_m: float, params: Any = None) -> None:
        from landlab import RasterModelGrid

        n_rows, n_cols = (int(s) for s in shape)
        if n_rows < 3 or n_cols < 3:
            raise ValueError(f"the grid needs at least 3 x 3 nodes, got {shape}")
        require_positive(spacing_m, "spacing_m")
        self.params = p = terrain_params("thesis" if params is None else params)
        self.shape = (n_rows, n_cols)
        self.spacing_m = float(spacing_m)
        self.grid = RasterModelGrid(self.shape, xy_spacing=self.spacing_m)
        if p.closed_edges:
            self.grid.set_closed_boundaries_at_grid_edges(True, True, True, True)
        self.grid.add_zeros("topographic__elevation", at="node")
        if p.erosion_solver == "landlab":
            from landlab.components import FastscapeEroder, FlowAccumulator

            self._flow = FlowAccumulator(self.grid, flow_director=FLOW_DIRECTORS[p.flow_director])
            self._eroder = FastscapeEroder(self.grid, K_sp=p.k_sp, m_sp=p.m_sp, n_sp=p.n_sp)
        else:
            from surveillance_env._erosion import NumbaStreamPowerErosion

            self._twin = NumbaStreamPowerErosion(
                self.grid, k_sp=p.k_sp, m_sp=p.m_sp, n_sp=p.n_sp, flow_director=p.flow_director
            )
            self.grid.add_zeros("drainage_area", at="node")
            self.grid.add_field("flow__receiver_node", np.arange(self.grid.number_of_nodes), at="node")

    @property
    def elevation(self) -> np.ndarray:
        """``topographic__elevation`` as an (n_rows, n_cols) view, m, [row, col]."""
        return self.grid.at_node["topographic__elevation"].reshape(self.shape)

    def generate(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a new surface from ``rng``, erode it, and return :attr:`elevation`."""
        p = self.params
        z = self.grid.at_node["topographic__elevation"]
        z[:] = p.noise(rng, self.shape).ravel()
        uplift = p.uplift_m_per_yr * p.erosion_dt_yr
        if p.erosion_solver == "landlab":
            core = self.grid.core_nodes
            for _ in range(p.erosion_steps):
                if p.uplift_before_erosion:
                    z[core] += uplift
                self._flow.run_one_step()
                self._eroder.run_one_step(p.erosion_dt_yr)
                if not p.uplift_before_erosion:
                    z[core] += uplift
            if p.erosion_steps == 0:
                self._flow.run_one_step()  # keep the routing fields in step with the surface
        else:
            if p.erosion_steps:
                self._twin.run(z, p.erosion_steps, p.erosion_dt_yr, uplift, uplift_before=p.uplift_before_erosion)
            else:
                self._twin.route(z)
            self.grid.at_node["drainage_area"][:] = self._twin.drainage_area
            self.grid.at_node["flow__receiver_node"][:] = self._twin.receivers
        return self.elevation
