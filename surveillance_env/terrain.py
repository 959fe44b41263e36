"""Eroded random terrain on a Landlab grid (SPEC section 5, the flood task's landscape).

A :class:`Terrain` owns a Landlab ``RasterModelGrid`` with open (fixed-value)
boundaries and redraws its ``topographic__elevation`` field on demand: a
band-limited Brownian surface (Fourier power-law noise) scaled to a chosen
relief, then some years of fluvial erosion with ``FlowAccumulator`` +
``FastscapeEroder`` while the core nodes are uplifted, which carves a valley
network into the noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from surveillance_env._validation import require_non_negative, require_positive

# Landlab flow directors offered, by the short name used in the parameters.
FLOW_DIRECTORS = {"D8": "FlowDirectorD8", "D4": "FlowDirectorSteepest"}


@dataclass(frozen=True)
class TerrainParams:
    """Parameters of the random terrain.

    Defaults are the values measured for SPEC section 5 (maximum relief
    ~18-22 m after erosion on a 100 x 100 grid of 10 m).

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
    flow_director : str
        "D8" (steepest of 8 neighbours, the default) or "D4" (of 4 neighbours) for
        ``FlowAccumulator``.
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
    flow_director: str = "D8"

    def __post_init__(self) -> None:
        require_non_negative(self.spectral_exponent, "spectral_exponent")
        require_non_negative(self.min_frequency, "min_frequency")
        require_positive(self.max_frequency, "max_frequency")
        if not self.min_frequency < self.max_frequency:
            raise ValueError(
                f"min_frequency ({self.min_frequency}) must be below max_frequency ({self.max_frequency})"
            )
        if self.max_frequency > 0.5 * 2**0.5:
            raise ValueError(f"max_frequency must be at most sqrt(2)/2 cycles/cell, got {self.max_frequency}")
        require_positive(self.relief_scale_m, "relief_scale_m")
        v = self.erosion_steps
        if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 0:
            raise ValueError(f"erosion_steps must be an integer >= 0, got {v!r}")
        for name in ("erosion_dt_yr", "m_sp", "n_sp"):
            require_positive(getattr(self, name), name)
        require_non_negative(self.k_sp, "k_sp")
        require_non_negative(self.uplift_m_per_yr, "uplift_m_per_yr")
        if self.flow_director not in FLOW_DIRECTORS:
            raise ValueError(
                f"flow_director must be one of {', '.join(FLOW_DIRECTORS)}, got {self.flow_director!r}"
            )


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

    The grid, its ``FlowAccumulator`` and its ``FastscapeEroder`` are built
    once; :meth:`generate` overwrites every field they read, so a surface
    depends only on the generator passed in (a reused :class:`Terrain` gives
    bit-for-bit the surface a fresh one gives).

    Parameters
    ----------
    shape : (int, int)
        Nodes per column and per row (100 x 100).
    spacing_m : float
        Node spacing, in m (10).
    params : TerrainParams, optional
        The surface's parameters (the defaults when left out).

    Attributes
    ----------
    grid : landlab.RasterModelGrid
        Open boundaries on all four edges; field ``topographic__elevation`` (m) at nodes
        (plus the flow-routing fields of ``FlowAccumulator``, e.g. ``drainage_area``, m^2).

    Examples
    --------
    >>> import numpy as np
    >>> terrain = Terrain((100, 100), 10.0)
    >>> z = terrain.generate(np.random.default_rng(0))
    >>> z.shape, bool(10.0 < z.max() - z.min() < 30.0)
    ((100, 100), True)
    """

    def __init__(
        self, shape: tuple[int, int], spacing_m: float, params: TerrainParams | None = None
    ) -> None:
        from landlab import RasterModelGrid
        from landlab.components import FastscapeEroder, FlowAccumulator

        n_rows, n_cols = (int(s) for s in shape)
        if n_rows < 3 or n_cols < 3:
            raise ValueError(f"the grid needs at least 3 x 3 nodes, got {shape}")
        require_positive(spacing_m, "spacing_m")
        self.params = p = params or TerrainParams()
        self.shape = (n_rows, n_cols)
        self.spacing_m = float(spacing_m)
        self.grid = RasterModelGrid(self.shape, xy_spacing=self.spacing_m)
        self.grid.add_zeros("topographic__elevation", at="node")
        self._flow = FlowAccumulator(self.grid, flow_director=FLOW_DIRECTORS[p.flow_director])
        self._eroder = FastscapeEroder(self.grid, K_sp=p.k_sp, m_sp=p.m_sp, n_sp=p.n_sp)

    @property
    def elevation(self) -> np.ndarray:
        """``topographic__elevation`` as an (n_rows, n_cols) view, m, [row, col]."""
        return self.grid.at_node["topographic__elevation"].reshape(self.shape)

    def generate(self, rng: np.random.Generator) -> np.ndarray:
        """Draw a new surface from ``rng``, erode it, and return :attr:`elevation`."""
        p = self.params
        noise = brownian_surface(rng, self.shape, p.spectral_exponent, p.min_frequency, p.max_frequency)
        noise -= noise.min()
        span = noise.max()
        if span > 0:
            noise *= p.relief_scale_m / span
        z = self.grid.at_node["topographic__elevation"]
        z[:] = noise.ravel()
        core = self.grid.core_nodes
        uplift = p.uplift_m_per_yr * p.erosion_dt_yr
        for _ in range(p.erosion_steps):
            z[core] += uplift
            self._flow.run_one_step()
            self._eroder.run_one_step(p.erosion_dt_yr)
        if p.erosion_steps == 0:
            self._flow.run_one_step()  # keep the routing fields in step with the surface
        return self.elevation
