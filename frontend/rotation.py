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

`point_targets` and `refine_motion` then refine the whole motion where the scene has compact
strong returns (poles, trunks, posts): their centroids in the polar data, de-skewed with the
pair's own velocity and matched across the pair, give the yaw to a few 1e-5 rad (exp2: 4.8e-4 ->
0.8e-4 rad iqr per pair, dx 3 cm -> 2 mm). The maps cannot: each is de-skewed with the previous
pair's velocity (a velocity change between scans turns one map against the other by about
dv T / (2 pi r)), and their interpolated log intensities move with where a target falls between
rays (the ring estimate of a 0.17 degree turn in place was 40 % short).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import fft as sfft
from scipy import sparse
from scipy.spatial import cKDTree

from frontend.compiled import compiled
from frontend.correlation import (
    find_peak,
    normalised_cross_power,
    phase_correlate_2d,
    phase_correlate_axis,
    refine,
)
from frontend.rotation_method import RotationMethod  # callers import it from here too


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
        # map_coordinates(order=1, mode="grid-wrap") on the rfft2 magnitude, as one sparse
        # product: the same samples at a fifth of the time.
        self.resample = _wrapped_bilinear((n_pixels, n_pixels // 2 + 1), *self.coords)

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
            polar = (self.resample @ magnitude.ravel()).astype(magnitude.dtype)
            polar = polar.reshape(self.coords.shape[1:])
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


def _wrapped_bilinear(shape: tuple[int, int], rows: np.ndarray, cols: np.ndarray):
    """Sparse float64 bilinear sampling of an image of `shape` at fractional pixels, the
    neighbours wrapped around each axis. Apart from `_bilinear_taps` (float32 weights, 0 off the
    image, for the rings): float64 weights keep the samples map_coordinates' to the last bit."""
    r, c = rows.ravel(), cols.ravel()
    r0, c0 = np.floor(r), np.floor(c)
    fr, fc = r - r0, c - c0
    i0, j0 = r0.astype(np.intp) % shape[0], c0.astype(np.intp) % shape[1]
    i1, j1 = (i0 + 1) % shape[0], (j0 + 1) % shape[1]
    index = np.concatenate(
        [i0 * shape[1] + j0, i0 * shape[1] + j1, i1 * shape[1] + j0, i1 * shape[1] + j1]
    )
    weight = np.concatenate([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc])
    sample = np.tile(np.arange(r.size), 4)
    return sparse.csr_matrix((weight, (sample, index)), shape=(r.size, shape[0] * shape[1]))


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
            shift = (origin[0] / self.cell, origin[1] / self.cell)
            samples = _bilinear_zero_padded(image, self.rows32, self.cols32, shift)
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


def _bilinear_zero_padded(
    image: np.ndarray, rows: np.ndarray, cols: np.ndarray, shift: tuple[float, float] = (0.0, 0.0)
) -> np.ndarray:
    """Bilinear float32 samples at fractional pixels (rows, cols) - shift, 0 off the image: the
    image gets a border of two zero pixels and indices are clipped into it, which is cheaper
    than masking."""
    padded = np.pad(np.asarray(image, dtype=np.float32), PAD)
    out = np.empty(rows.shape, np.float32)
    _sample_padded(
        padded, rows.astype(np.float32, copy=False).ravel(),
        cols.astype(np.float32, copy=False).ravel(), np.float32(shift[0]), np.float32(shift[1]),
        out.ravel(),
    )  # fmt: skip
    return out


@compiled()
def _sample_padded(padded, rows, cols, row_shift, col_shift, out):
    """`_bilinear_zero_padded`'s samples, in float32 (bit-identical to its numpy expressions)."""
    flat, n, last_row = padded.ravel(), padded.shape[1], padded.shape[0] - 2
    pad = np.float32(PAD)
    for i in range(out.size):
        r, c = (rows[i] - row_shift) + pad, (cols[i] - col_shift) + pad
        r0, c0 = np.floor(r), np.floor(c)
        fr, fc = r - r0, c - c0
        k = min(max(int(r0), 0), last_row) * n + min(max(int(c0), 0), n - 2)
        top = flat[k]
        top += fc * (flat[k + 1] - top)
        bottom = flat[k + n]
        bottom += fc * (flat[k + n + 1] - bottom)
        out[i] = top + fr * (bottom - top)


# --- Point targets --------------------------------------------------------------------------


@dataclass(frozen=True)
class PointParams:
    """Compact strong returns (poles, trunks, posts), measured to a small fraction of a ray."""

    min_level_db: float = 15.0  # dB above the floor at the peak
    # A point target falls by `contrast_db` `reach` rays and bins from its peak, a wall seen
    # broadside or along its length does not. `reach` is also the centroids' half-width: the
    # main lobe of the beam and of the range kernel fit in.
    contrast_db: float = 6.0
    reach: int = 3
    gate: float = 1.0  # m: a match lies this close once the correlation's motion is applied...
    isolation: float = 3.0  # m: ... and no other previous point does
    min_matches: int = 8
    outlier_sigma: float = 4.0  # a match off by more (in its own sigma) is not a static point
    # Errors the thermal noise does not explain: what is left of the centroid's sampling bias
    # (0.01-0.05 mrad on the simulator's beam) and the range kernel's.
    angle_floor: float = 3e-5  # rad
    range_floor: float = 0.003  # m
    # The refined motion errs by about this many times the sigma its matches' noise predicts
    # (K2Pi simulator: 2.7x on the orchard, 3.3x on exp2; the de-skew's and centroids' biases
    # are not in that noise): the covariance of a fit is scaled by these, per axis (dx, dy,
    # dyaw). With 3.0 on each, the errors of 1570 kept fits on six 5-minute orchard runs were
    # 1.3, 1.05 and 1.1 times the fit's sigmas (dx most: the de-skew's velocity error moves the
    # points along the track).
    model_error: tuple[float, float, float] = (3.9, 3.15, 3.3)


@dataclass(frozen=True)
class PointFit:
    """A pair's motion from its matched point targets."""

    motion: tuple[float, float, float]  # (dx, dy, dyaw)
    covariance: np.ndarray  # (3, 3) of (dx, dy, dyaw): the matches' noise, scaled by model_error
    n_matches: int  # matches kept as static points


@dataclass(frozen=True)
class PointTargets:
    """Centroids of the point targets of one scan, with their thermal-noise variances."""

    range: np.ndarray  # m
    azimuth: np.ndarray  # rad, sensor frame, as seen at the return's own time
    dt: np.ndarray  # s, the return's time minus the scan's reference time
    range_var: np.ndarray  # m^2
    azimuth_var: np.ndarray  # rad^2

    def __len__(self) -> int:
        return len(self.range)

    def placed(self, velocity: np.ndarray) -> np.ndarray:
        """(x, y) in the sensor frame at the reference time, the sensor moving at a constant
        `velocity` (vx, vy, yaw rate in its own frame), that is along an arc."""
        turn = velocity[2] * self.dt
        shift = _arc(turn) @ velocity[:2]  # (n, 2): the sensor's position at each return's time
        angle = self.azimuth + turn
        return np.column_stack([self.range * np.cos(angle), self.range * np.sin(angle)]) + (
            shift * self.dt[:, None]
        )


def _arc(turn: np.ndarray) -> np.ndarray:
    """(..., 2, 2) V(turn) = [[sin t / t, -(1 - cos t) / t], [(1 - cos t) / t, sin t / t]]: a
    constant body velocity u for a time T moves the sensor by V(w T) u T (the SE(2) exponential)."""
    along = np.sinc(turn / np.pi)
    across = turn / 2 * np.sinc(turn / (2 * np.pi)) ** 2  # (1 - cos t) / t, finite at t = 0
    return np.stack([np.stack([along, -across], -1), np.stack([across, along], -1)], -2)


def _velocity(motion: np.ndarray, dt: float) -> np.ndarray:
    """The constant body velocity (vx, vy, yaw rate) that moves the sensor by `motion` in `dt`
    (the SE(2) logarithm): on a turn of 0.44 rad per scan, dx / dt and dy / dt would invent a
    lateral velocity of a fifth of the speed."""
    return np.append(np.linalg.solve(_arc(np.asarray(motion[2])), motion[:2]), motion[2]) / dt


def _on_even_grid(samples: np.ndarray, offset: np.ndarray, rounds: int = 3) -> np.ndarray:
    """Rows of a band-limited sequence on the even grid, from samples taken `offset` (in grid
    steps) off it: samples = u + offset u', u' the band-limited derivative of u, by iteration."""
    lag = np.arange(samples.shape[1])[:, None] - np.arange(samples.shape[1])[None, :]
    derivative = np.where(lag != 0, (-1.0) ** lag / np.where(lag != 0, lag, 1), 0.0)
    even = samples
    for _ in range(rounds):
        even = samples - offset * (even @ derivative.T)
    return even


def point_targets(
    level: np.ndarray,
    azimuths: np.ndarray,
    ray_times: np.ndarray,
    t_ref: float,
    range_step: float,
    range_offset: float,
    floor_db: float,
    p: PointParams | None = None,
) -> PointTargets:
    """Point targets of a polar intensity (dB above a floor `floor_db` over the median noise).

    Both positions are centroids of linear power, which are exact for a band-limited return
    on a uniform grid (the two-way beam and the windowed range kernel nearly are); a parabola
    through three dB samples, the usual refinement, is biased by up to 0.1 mrad depending on
    where the target falls between rays, and uses less of the return.
    The rays are not evenly spaced (encoder irregularity): the amplitude (the one-way beam,
    band-limited well below the ray rate, unlike the power) is first moved onto an even grid.
    Returns spanning the start and end of the revolution (seen a revolution apart) are skipped.
    """
    p = p or PointParams()
    k = p.reach
    ray, col = _compact_peaks(level, p)
    # Power in units of the floor above it; the mean thermal noise is `noise` in those units
    # (the median of exponential noise is ln 2 of its mean).
    noise = 1.0 / (np.log(2.0) * 10.0 ** (floor_db / 10.0))
    offsets = np.arange(-k, k + 1)

    def linear(rays: np.ndarray, cols: np.ndarray) -> np.ndarray:
        return np.power(10.0, level[rays, cols] / 10.0) - 1.0

    def centroid(power: np.ndarray, n_summed: int) -> tuple[np.ndarray, np.ndarray]:
        """Offset (in samples) and its variance. A bin of signal S and noise of mean n varies by
        n (2 S + n) = n (2 L + 2 - n), L its linear level; a sum P of m bins by n (2 P + m (2 - n)).
        """
        total = power.sum(axis=1)
        c = (power * offsets).sum(axis=1) / total
        var = noise * (2.0 * np.maximum(power, 0.0) + n_summed * (2.0 - noise))
        return c, ((offsets - c[:, None]) ** 2 * var).sum(axis=1) / total**2

    # Range: bins around the peak, summed over the peak ray and its neighbours.
    near_rays = ray[:, None, None] + np.arange(-1, 2)[None, :, None]
    c_range, v_range = centroid(
        linear(near_rays, col[:, None, None] + offsets[None, None, :]).sum(axis=1), 3
    )
    # Azimuth: rays around the peak (two more for the interpolation), summed over three bins.
    rays = ray[:, None] + np.arange(-k - 2, k + 3)[None, :]
    amplitude = np.sqrt(
        np.maximum(linear(rays[:, :, None], col[:, None, None] + np.arange(-1, 2)), 0.0).sum(2)
    )
    position = np.angle(np.exp(1j * (azimuths[rays] - azimuths[ray][:, None])))
    step = float(np.mean(np.angle(np.exp(1j * np.diff(azimuths)))))
    even = _on_even_grid(amplitude, position / step - np.arange(-k - 2, k + 3))[:, 2:-2]
    c_ray, v_ray = centroid(np.maximum(even, 0.0) ** 2, 3)
    # The return's time, between the peak ray's and the next ray's on its side.
    side = np.where(c_ray >= 0, 1, -1)
    fraction = np.abs(c_ray * step / position[np.arange(len(ray)), k + 2 + side])
    t = ray_times[ray] + fraction * (ray_times[ray + side] - ray_times[ray])
    return PointTargets(
        range_offset + (col + c_range) * range_step,
        azimuths[ray] + c_ray * step,
        t - t_ref,
        v_range * range_step**2,
        v_ray * step**2,
    )


def _compact_peaks(level: np.ndarray, p: PointParams) -> tuple[np.ndarray, np.ndarray]:
    """(ray, bin) of the local maxima over +-2 rays and bins that stand above `min_level_db` and
    fall by `contrast_db` `reach` rays and bins away, with room for the centroids (rays `reach`
    + 2 and bins `reach` from the edges; `reach` >= 2)."""
    if p.reach < 2:  # the compiled loop reads +-2 bins around cells `reach` from the edges
        raise ValueError(f"PointParams.reach must be at least 2, got {p.reach}")
    level = np.ascontiguousarray(level, dtype=level.dtype if level.dtype.kind == "f" else float)
    as_level = level.dtype.type  # the thresholds in the level's precision, as numpy compares
    return _compact_cells(level, as_level(p.min_level_db), as_level(p.contrast_db), p.reach)


@compiled()
def _compact_cells(level, min_level, contrast, k):
    """`_compact_peaks` in row-major order (as np.nonzero): a cell is tested against its
    neighbours only once it is strong (~700 of 126k on a Navtech scan)."""
    n_rays, n_bins = level.shape
    found = np.empty((2, np.count_nonzero(level >= min_level)), np.intp)
    count = 0
    for r in range(k + 2, n_rays - k - 2):
        for c in range(k, n_bins - k):
            peak = level[r, c]
            if not peak >= min_level or not _is_local_max(level, r, c):
                continue
            low = peak - contrast
            if (
                level[r - k, c] <= low and level[r + k, c] <= low
                and level[r, c - k] <= low and level[r, c + k] <= low
            ):  # fmt: skip
                found[0, count], found[1, count] = r, c
                count += 1
    return found[0, :count].copy(), found[1, :count].copy()


@compiled(inline="always")
def _is_local_max(level, r, c):
    """No cell within +-2 rays and bins is higher."""
    peak = level[r, c]
    for dr in range(-2, 3):
        for dc in range(-2, 3):
            if not peak >= level[r + dr, c + dc]:
                return False
    return True


def refine_motion(
    previous: PointTargets,
    current: PointTargets,
    motion: tuple[float, float, float],
    dt: float,
    p: PointParams | None = None,
) -> PointFit | None:
    """The pair's (dx, dy, dyaw) refined from matched point targets, with its covariance, or
    None with too few.

    Both scans are de-skewed with the pair's own velocity (the constant one that gives
    `motion` in `dt`), updated once from the refined motion: de-skewing each scan with an older
    estimate (as the maps are) moves its points by the velocity error times their ray time,
    which turns them when the velocity changes between scans. Matches are the mutual nearest
    neighbours after `motion`, isolated from other points; the weighted least squares then drops
    those its noise does not explain.
    """
    p = p or PointParams()
    if min(len(previous), len(current)) < p.min_matches:
        return None
    m = np.asarray(motion, dtype=float)
    v = _velocity(m, dt)
    i, j = _matches(previous.placed(v), _to_previous(current.placed(v), m), p)
    if len(i) < p.min_matches:
        return None
    range_var = previous.range_var[i] + current.range_var[j] + p.range_floor**2
    angle_var = previous.azimuth_var[i] + current.azimuth_var[j] + p.angle_floor**2
    keep = np.ones(len(i), dtype=bool)
    for _ in range(2):
        v = _velocity(m, dt)
        a, b = previous.placed(v)[i], _to_previous(current.placed(v)[j], m)
        found = _robust_step(a, b, range_var, angle_var, keep, p)
        if found is None:
            return None
        step, keep, step_cov = found
        m = _compose(m, step)
    motion = (float(m[0]), float(m[1]), float(m[2]))
    scale = np.diag(p.model_error)
    return PointFit(motion, scale @ step_cov @ scale, int(keep.sum()))


def _to_previous(xy: np.ndarray, motion: np.ndarray) -> np.ndarray:
    c, s = np.cos(motion[2]), np.sin(motion[2])
    return xy @ np.array([[c, s], [-s, c]]) + motion[:2]


def _compose(motion: np.ndarray, step: np.ndarray) -> np.ndarray:
    """`step` (a small motion in the previous frame) applied after `motion`."""
    c, s = np.cos(step[2]), np.sin(step[2])
    x, y = motion[0], motion[1]
    return np.array([c * x - s * y + step[0], s * x + c * y + step[1], motion[2] + step[2]])


def _matches(
    previous: np.ndarray, current: np.ndarray, p: PointParams
) -> tuple[np.ndarray, np.ndarray]:
    """(previous, current) indices of mutual nearest neighbours closer than the gate, with no
    other previous point within `isolation` of the current one."""
    if len(previous) < 2:
        return np.zeros(0, int), np.zeros(0, int)
    distance, index = cKDTree(previous).query(current, k=2)
    back = cKDTree(current).query(previous[index[:, 0]])[1]
    ok = (back == np.arange(len(current))) & (distance[:, 0] < p.gate)
    ok &= distance[:, 1] > p.isolation
    return index[ok, 0], np.flatnonzero(ok)


def _robust_step(
    a: np.ndarray,
    b: np.ndarray,
    range_var: np.ndarray,
    angle_var: np.ndarray,
    keep: np.ndarray,
    p: PointParams,
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Small (dx, dy, dyaw) with a ~ b + d + dyaw J b over the kept matches, the matches kept
    and the step's covariance from their noise: the first rounds drop residuals far above the
    median (the starting motion may be centimetres off), the last ones those beyond
    `outlier_sigma`."""
    radial = a / np.linalg.norm(a, axis=1)[:, None]
    tangential = np.column_stack([-radial[:, 1], radial[:, 0]])
    sigma = (np.sqrt(range_var), np.linalg.norm(a, axis=1) * np.sqrt(angle_var))
    turn = np.column_stack([-b[:, 1], b[:, 0]])
    rows = [
        np.column_stack([e, (turn * e).sum(axis=1)]) / s[:, None]
        for e, s in zip((radial, tangential), sigma, strict=True)
    ]
    rhs = [((a - b) * e).sum(axis=1) / s for e, s in zip((radial, tangential), sigma, strict=True)]
    design, target = np.concatenate(rows), np.concatenate(rhs)

    def solve(kept: np.ndarray) -> np.ndarray:
        use = np.concatenate([kept, kept])
        return np.linalg.lstsq(design[use], target[use], rcond=None)[0]

    for round_ in range(4):
        residual = (target - design @ solve(keep)).reshape(2, -1)
        whitened = np.hypot(*residual)
        loose = 4.0 * 1.4826 * float(np.median(whitened[keep]))
        keep = whitened < (max(p.outlier_sigma, loose) if round_ < 2 else p.outlier_sigma)
        if keep.sum() < p.min_matches:
            return None
    used = design[np.concatenate([keep, keep])]
    return solve(keep), keep, np.linalg.inv(used.T @ used)
