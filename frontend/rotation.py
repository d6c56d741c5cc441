"""Rotation between consecutive panoramic maps from the Radon-Fourier transform (the K2Pi paper).

The 1D FFT along rho of the Radon transform, R^(gamma, theta), has a magnitude that ignores
translation and that a rotation by phi shifts along theta. Phase-correlating two magnitudes along
theta gives phi, restricted to [-pi/2, pi/2) by the semi-symmetry
R(rho, theta) = R(-rho, theta + pi).

- `radon-explicit` follows the paper step by step: skimage's Radon transform, FFT along rho.
- `radon` (default) uses the projection-slice theorem: FFT_rho R(., theta) is the 2D FFT of the map
  along the line at angle theta, so one 2D FFT plus a polar resampling of its magnitude suffices.
- `fourier-mellin` is the log-polar baseline the paper found less accurate.

Maps are tapered by a radially symmetric window, so the window itself favours no angle.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy import fft as sfft
from scipy.ndimage import map_coordinates

from frontend.correlation import phase_correlate_2d, phase_correlate_axis


class RotationMethod(StrEnum):
    RADON = "radon"
    RADON_EXPLICIT = "radon-explicit"
    FOURIER_MELLIN = "fourier-mellin"


@dataclass(frozen=True)
class SignatureGrid:
    n_theta: int = 360  # bins over [0, pi)
    n_gamma: int = 48
    gamma_lo: float = 0.05  # band of spatial frequencies, fraction of Nyquist
    gamma_hi: float = 0.8
    angular_band: float = 0.25  # keep theta harmonics m <= angular_band * pi * radius (in bins)


@dataclass(frozen=True)
class RotationEstimate:
    angle: float  # rad, in [-pi/2, pi/2)
    psr: float  # peak-to-sidelobe ratio of the theta correlation
    # The theta correlation per circular shift bin (a reference, for diagnostics): see
    # `correlation_curve`.
    correlation: np.ndarray | None = field(default=None, repr=False, compare=False)


def correlation_curve(correlation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(yaw in degrees, ascending over [-90, 90); correlation) of a theta correlation.

    Bin i of the circular correlation is a map shift of s = i (i <= n/2) or i - n bins of
    180/n degrees, i.e. a yaw of -s * 180/n (the sign as in `RotationEstimator.estimate`). This is
    the map rotation, before any `frontend.odometry.undistort_yaw` correction.
    """
    n = len(correlation)
    index = np.arange(n)
    yaw = -np.where(index <= n // 2, index, index - n) * (180.0 / n)
    order = np.argsort(yaw, kind="stable")
    return yaw[order], np.asarray(correlation)[order]


def radial_taper(n: int, flat: float = 0.75, edge: float = 0.97) -> np.ndarray:
    """1 inside `flat` of the inscribed radius, a cosine roll-off to exactly 0 at `edge`."""
    c = (n - 1) / 2.0
    idx = np.arange(n) - c
    r = np.hypot(idx[:, None], idx[None, :]) / (n / 2.0)
    roll = np.clip((r - flat) / (edge - flat), 0.0, 1.0)
    return (0.5 * (1.0 + np.cos(np.pi * roll))).astype(np.float32)


class RotationEstimator:
    """Signatures of square maps of one size, and the rotation between two signatures."""

    def __init__(self, method: RotationMethod, n_pixels: int, grid: SignatureGrid | None = None):
        self.method = method
        self.n = n_pixels
        self.grid = grid or SignatureGrid()
        self.taper = radial_taper(n_pixels)
        self.theta = np.arange(self.grid.n_theta) * np.pi / self.grid.n_theta
        g = self.grid
        if method is RotationMethod.FOURIER_MELLIN:
            self.gamma = g.gamma_lo * (g.gamma_hi / g.gamma_lo) ** np.linspace(0.0, 1.0, g.n_gamma)
        else:
            self.gamma = np.linspace(g.gamma_lo, g.gamma_hi, g.n_gamma)
        radius = self.gamma[:, None] * (n_pixels / 2.0)
        # rfft2 keeps columns k >= 0: theta in [0, pi) has k_col = gamma sin(theta) >= 0.
        self.coords = np.stack([radius * np.cos(self.theta), radius * np.sin(self.theta)])
        # A circle of radius r bins holds about pi r independent spectrum samples: finer angular
        # detail is interpolation error tied to the pixel lattice, which would pull angles to zero.
        harmonic = np.abs(np.fft.fftfreq(g.n_theta) * g.n_theta)
        self.band = harmonic[None, :] <= g.angular_band * np.pi * radius

    def signature(self, image: np.ndarray) -> np.ndarray:
        """|R^(gamma, theta)| sampled on the (gamma, theta) grid, shape (n_gamma, n_theta)."""
        if image.shape != (self.n, self.n):
            raise ValueError(
                f"map {image.shape} does not match the estimator's {self.n} x {self.n}"
            )
        tapered = image.astype(np.float32) * self.taper
        if self.method is RotationMethod.RADON_EXPLICIT:
            polar = self._explicit(tapered)
        else:
            magnitude = np.abs(sfft.rfft2(tapered, workers=1))
            polar = map_coordinates(magnitude, self.coords, order=1, mode="grid-wrap")
        return np.fft.ifft(np.fft.fft(polar, axis=1) * self.band, axis=1).real

    def _explicit(self, image: np.ndarray) -> np.ndarray:
        from skimage.transform import radon

        sinogram = radon(image.astype(float), theta=np.rad2deg(self.theta), circle=True)
        spectrum = np.abs(np.fft.rfft(sinogram, axis=0))
        freq = np.arange(spectrum.shape[0]) / (sinogram.shape[0] / 2.0)  # fraction of Nyquist
        return np.stack(
            [np.interp(self.gamma, freq, spectrum[:, j]) for j in range(spectrum.shape[1])], axis=1
        )

    def estimate(self, previous: np.ndarray, current: np.ndarray) -> RotationEstimate:
        """Vehicle rotation from the previous map's signature to the current one's."""
        if self.method is RotationMethod.FOURIER_MELLIN:
            peak = phase_correlate_2d(
                np.log1p(np.maximum(previous, 0)), np.log1p(np.maximum(current, 0))
            )
            shift, psr = peak.shift[1], peak.psr
            curve = None if peak.surface is None else _row_through(peak.surface, peak.shift[0])
        else:
            peak = phase_correlate_axis(previous, current, axis=1)
            shift, psr, curve = peak.shift[0], peak.psr, peak.surface
        # The scene turns the other way in the sensor frame: a map shift of -phi is a yaw of +phi.
        return RotationEstimate(float(-shift * np.pi / self.grid.n_theta), psr, curve)


def _row_through(surface: np.ndarray, row_shift: float) -> np.ndarray:
    """The theta correlation of a (log-gamma, theta) surface at the peak's scale shift."""
    return surface[round(row_shift) % surface.shape[0]]
