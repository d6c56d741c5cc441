"""Translation between two maps once rotation is removed: windowed phase correlation, sub-pixel.

The current scan is de-rotated in polar form (each ray moved to azimuth + phi), so the cached
polar-to-Cartesian geometry is reused; its map M then satisfies M(q) = P_k(q + d), d = (dx, dy) in
the frame of scan k.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy import fft as sfft

from frontend.correlation import find_peak, interpolated_peak, normalised_cross_power


class SubCell(StrEnum):
    """How the translation peak is refined between cells (see RadarOdometry._covariance)."""

    PARABOLA = "parabola"  # three samples per axis: little spread, pulled toward whole cells
    BAND_LIMITED = "band-limited"  # frontend.correlation.interpolated_peak: unbiased, wider


@dataclass(frozen=True)
class TranslationEstimate:
    dx: float  # m, longitudinal, frame of the previous scan
    dy: float  # m, lateral
    psr: float
    # The circular correlation surface (a reference, for diagnostics): see `centred_surface`.
    surface: np.ndarray | None = field(default=None, repr=False, compare=False)


def centred_surface(surface: np.ndarray, half: int) -> np.ndarray:
    """The (2 half + 1)^2 shifts around zero of a circular correlation surface, drawn like a PPI
    map: zero shift at the centre pixel, +dx (forward) up, +dy (left) to the left.

    Surface bin (i, j) is a shift of (i, j) cells (modulo the size), so row r of the result is a
    shift of dx = half - r cells and column c one of dy = half - c cells. `half` is clipped so
    that no shift appears twice.
    """
    half = min(half, (min(surface.shape) - 1) // 2)
    steps = half - np.arange(2 * half + 1)
    return surface[np.ix_(steps % surface.shape[0], steps % surface.shape[1])]


class TranslationCorrelator:
    """Windowed phase correlation of square maps of one size with real float32 FFTs.

    The spectrum of a map is computed once (`spectrum`) and reused when it becomes the previous map.
    """

    def __init__(self, taper: np.ndarray, cell_size: float, subcell: SubCell = SubCell.PARABOLA):
        self.taper = taper
        self.cell_size = cell_size
        self.find_peak = interpolated_peak if subcell is SubCell.BAND_LIMITED else find_peak

    def spectrum(self, image: np.ndarray) -> np.ndarray:
        return sfft.rfft2(image * self.taper, workers=1)

    def estimate(self, previous_hat: np.ndarray, derotated: np.ndarray) -> TranslationEstimate:
        """d such that derotated(q) = previous(q + d); image rows are -x, columns -y."""
        cross = normalised_cross_power(self.spectrum(derotated), previous_hat)
        surface = sfft.irfft2(cross, s=self.taper.shape, workers=1, overwrite_x=True)  # a temp
        peak = self.find_peak(surface)
        return TranslationEstimate(
            float(peak.shift[0] * self.cell_size),
            float(peak.shift[1] * self.cell_size),
            peak.psr,
            surface,
        )
