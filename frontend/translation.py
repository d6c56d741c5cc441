"""Translation between two maps once rotation is removed: windowed phase correlation, sub-pixel.

The current scan is de-rotated in polar form (each ray moved to azimuth + phi), so the cached
polar-to-Cartesian geometry is reused; its map M then satisfies M(q) = P_k(q + d), d = (dx, dy) in
the frame of scan k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import fft as sfft

from frontend.correlation import find_peak, normalised_cross_power


@dataclass(frozen=True)
class TranslationEstimate:
    dx: float  # m, longitudinal, frame of the previous scan
    dy: float  # m, lateral
    psr: float


class TranslationCorrelator:
    """Windowed phase correlation of square maps of one size with real float32 FFTs.

    The spectrum of a map is computed once (`spectrum`) and reused when it becomes the previous map.
    """

    def __init__(self, taper: np.ndarray, cell_size: float):
        self.taper = taper
        self.cell_size = cell_size

    def spectrum(self, image: np.ndarray) -> np.ndarray:
        return sfft.rfft2(image * self.taper, workers=1)

    def estimate(self, previous_hat: np.ndarray, derotated: np.ndarray) -> TranslationEstimate:
        """d such that derotated(q) = previous(q + d); image rows are -x, columns -y."""
        cross = normalised_cross_power(self.spectrum(derotated), previous_hat)
        surface = sfft.irfft2(cross, s=self.taper.shape, workers=1)
        peak = find_peak(surface)
        return TranslationEstimate(
            float(peak.shift[0] * self.cell_size), float(peak.shift[1] * self.cell_size), peak.psr
        )
