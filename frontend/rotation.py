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

`RingCorrelator` refines the angle once the translation is known: the magnitude spectrum loses
the positions of the returns, and speckle (RCS fluctuating from scan to scan) reshuffles it, which
limits the signature to 0.6e-3..1.7e-3 rad (iqr per pair on the simulator's exp1-4). Resampled on
rings about the previous sensor, the aligned maps differ by a shift in azimuth that the returns'
positions themselves give.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np
from scipy import fft as sfft
from scipy import sparse
from scipy.ndimage import map_coordinates

from frontend.correlation import (
    find_peak,
    normalised_cross_power,
    phase_correlate_2d,
    phase_correlate_axis,
    refine,
)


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

    def signature(self, image: np.ndarray, spectrum: np.ndarray | None = None) -> np.ndarray:
        """|R^(gamma, theta)| sampled on the (gamma, theta) grid, shape (n_gamma, n_theta).

        `spectrum`, if the caller has it, is rfft2(image * taper): it saves the 2D FFT.
        """
        if image.shape != (self.n, self.n):
            raise ValueError(
                f"map {image.shape} does not match the estimator's {self.n} x {self.n}"
            )
        if self.method is RotationMethod.RADON_EXPLICIT:
            polar = self._explicit(image.astype(np.float32) * self.taper)
        else:
            if spectrum is None:
                spectrum = sfft.rfft2(image.astype(np.float32) * self.taper, workers=1)
            magnitude = np.abs(spectrum)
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


@dataclass(frozen=True)
class RingGrid:
    n_azimuth: int = 720
    ring_step: float = 2.0  # cells between rings (1 is 5% more accurate at twice the cost)
    min_radius: float = 5.0  # m: closer in, a cell spans several degrees
    edge: float = 0.95  # fraction of the map half-width the outer ring reaches
    # Azimuth harmonics are kept up to the lower of these limits, because patterns fixed to the
    # sensor frame (the 1-degree rays, the pixel lattice) do not turn with the scene and pull
    # the angle towards zero: 180 per turn is a 2-degree period, and a ring of circumference c
    # cells carries about c / 4 harmonics free of the lattice.
    max_harmonic: int = 180
    lattice_band: float = 0.25
    # rad from the signature angle (about 5 of its typical errors): a larger correction means
    # misaligned rings (a wrong translation, a smeared turn), and taking it added orchard drift.
    max_residual: float = 0.005
    upsample: int = 1000


PAD = 2  # zero pixels around a map sampled off its centre


class RingCorrelator:
    """Rotation between two maps from their rings about one place (the previous sensor): phase
    correlation along the azimuth, over the harmonics free of sensor-fixed patterns."""

    def __init__(self, n_pixels: int, cell_size: float, grid: RingGrid | None = None):
        self.grid = g = grid or RingGrid()
        self.n, self.cell = n_pixels, cell_size
        half = (n_pixels - 1) / 2.0
        radii = np.arange(g.min_radius / cell_size, g.edge * half, g.ring_step)
        azimuth = np.arange(g.n_azimuth) * (2 * np.pi / g.n_azimuth)
        self.rows = half - radii[:, None] * np.cos(azimuth)  # pixels, +x is up
        self.cols = half - radii[:, None] * np.sin(azimuth)  # +y is left
        self.rows32, self.cols32 = self.rows.astype(np.float32), self.cols.astype(np.float32)
        harmonic = np.arange(g.max_harmonic + 1)  # only these are kept of each ring's spectrum
        limit = np.minimum(g.max_harmonic, g.lattice_band * 2 * np.pi * radii[:, None])
        self.band = (harmonic > 0) & (harmonic <= limit)
        # Rings about the map centre, the case of every scan's own map, as one sparse product.
        index, weight = _bilinear_taps((n_pixels, n_pixels), self.rows, self.cols)
        sample = np.tile(np.arange(self.rows.size), 4)
        self.centred = sparse.csr_matrix(
            (np.ravel(weight), (sample, np.ravel(index))), shape=(self.rows.size, n_pixels**2)
        )

    def rings(self, image: np.ndarray, origin: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """Azimuth spectrum (rfft, harmonics up to the band's) of the image on rings about
        `origin` (x, y in m), sampled bilinearly and 0 off the map."""
        if origin == (0.0, 0.0):
            flat = np.ascontiguousarray(image, dtype=np.float32).ravel()
            samples = (self.centred @ flat).reshape(self.rows.shape)
        else:
            rows = self.rows32 - np.float32(origin[0] / self.cell)
            cols = self.cols32 - np.float32(origin[1] / self.cell)
            samples = _bilinear_zero_padded(image, rows, cols)
        return np.fft.rfft(samples, axis=1)[:, : self.band.shape[1]]

    def estimate(self, previous: np.ndarray, current: np.ndarray) -> RotationEstimate:
        """Vehicle yaw between the rings of the previous map and those of the current map about
        the same place: a return at azimuth a + yaw before is seen at a after."""
        cross = normalised_cross_power(current, previous) * self.band
        n = self.grid.n_azimuth
        summed = np.zeros(n, complex)
        summed[: self.band.shape[1]] = cross.sum(axis=0)
        summed[-self.grid.max_harmonic :] = np.conj(summed[1 : self.grid.max_harmonic + 1][::-1])
        curve = np.fft.ifft(summed).real  # Hermitian: the real correlation along the azimuth
        peak = refine(summed, find_peak(curve), self.grid.upsample)
        return RotationEstimate(float(-peak.shift[0] * 2 * np.pi / n), peak.psr, curve)


def _bilinear_taps(shape: tuple[int, ...], rows: np.ndarray, cols: np.ndarray):
    """Flat indices and float32 weights of the four bilinear neighbours of fractional pixels,
    the weights 0 where a neighbour is off the image."""
    n_rows, n_cols = shape
    r0, c0 = np.floor(rows).astype(np.intp), np.floor(cols).astype(np.intp)
    inside = (r0 >= 0) & (r0 < n_rows - 1) & (c0 >= 0) & (c0 < n_cols - 1)
    k = np.where(inside, r0 * n_cols + c0, 0)
    fr = np.where(inside, rows - r0, 0.0).astype(np.float32)
    fc = (cols - c0).astype(np.float32)
    top = np.where(inside, 1.0 - fr, 0.0).astype(np.float32)
    index = (k, k + 1, k + n_cols, k + n_cols + 1)
    return index, (top * (1 - fc), top * fc, fr * (1 - fc), fr * fc)


def _bilinear_zero_padded(image: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Bilinear float32 samples at fractional pixels, 0 off the image: the image gets a border of
    two zero pixels and indices are clipped into it, which is cheaper than masking."""
    padded = np.pad(np.asarray(image, dtype=np.float32), PAD)
    n = padded.shape[1]
    rows, cols = rows + np.float32(PAD), cols + np.float32(PAD)
    r0, c0 = np.floor(rows), np.floor(cols)
    fr, fc = rows - r0, cols - c0
    k = np.clip(r0.astype(np.intp), 0, padded.shape[0] - 2) * n
    k += np.clip(c0.astype(np.intp), 0, n - 2)
    flat = padded.ravel()
    top = flat[k]
    top += fc * (flat[k + 1] - top)
    k += n
    bottom = flat[k]
    bottom += fc * (flat[k + 1] - bottom)
    top += fr * (bottom - top)
    return top
