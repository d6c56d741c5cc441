"""Radar odometry between consecutive panoramic scans (pure: no I/O).

Per scan: polar power -> intensity above the noise floor -> Cartesian map -> Radon-Fourier
signature.
Per pair: rotation from the signatures, de-rotation of the current scan, translation by phase
correlation. The covariance grows as the correlation peaks weaken; a pair whose peaks are too weak
(flat correlation, empty or featureless scan) is flagged invalid rather than given zeros.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy import fft as sfft

from frontend.fmcw import beat_to_power
from frontend.ppi import CartesianGrid, DeskewingResampler, PpiCache
from frontend.rotation import RotationEstimator, RotationMethod, SignatureGrid, radial_taper
from frontend.translation import TranslationCorrelator, rotate_polar
from radarslam.types import PolarScan, RelativePose, Window

ROTATION_MAP_PIXELS = 512
STILL = (0.0, 0.0, 0.0)
RETRY_PSR = 3.0  # a pair this clear is trusted enough to re-run de-skew with its own motion
SPEED_GUESSES = (5.0, 10.0, 15.0, 20.0)  # m/s forward, tried when a pair cannot be registered
NOISE_FLOOR_STRIDE = 7  # bins sampled for the median noise floor


@dataclass(frozen=True)
class OdometryParams:
    method: RotationMethod = RotationMethod.RADON
    cell_size: float = 0.5  # m per pixel of the Cartesian map
    max_range: float = 100.0  # m, map half-width
    min_range: float = 3.0  # m, near-range mask
    floor_db: float = 6.0  # intensity = dB above (scan median + floor_db), clipped at 0
    min_psr: float = 6.0  # weaker rotation or translation peaks flag the pair invalid
    n_theta: int = 360
    window: Window = Window.HANN  # range FFT window for beat-signal scans
    deskew: bool = True  # move every ray to the scan time using the previous motion estimate

    @property
    def n_pixels(self) -> int:
        """Even, FFT-friendly, and a multiple of the rotation binning."""
        b = self.rotation_binning
        return b * sfft.next_fast_len(
            -(-int(np.ceil(2 * self.max_range / self.cell_size)) // b), real=True
        )

    @property
    def rotation_binning(self) -> int:
        """Pixels averaged per side for the rotation map: about 512 pixels across is enough."""
        return max(1, int(np.ceil(2 * self.max_range / self.cell_size)) // ROTATION_MAP_PIXELS)


@dataclass
class _Frame:
    t: float
    polar: np.ndarray
    azimuths: np.ndarray
    ray_times: np.ndarray
    velocity: tuple[float, float, float]  # (vx, vy, yaw rate) the map was de-skewed with
    range_resolution: float
    range_offset: float
    image_hat: np.ndarray = field(default_factory=lambda: np.zeros(0))  # windowed map spectrum
    signature: np.ndarray = field(default_factory=lambda: np.zeros(0))
    empty: bool = True


def _velocity(rel: RelativePose) -> tuple[float, float, float]:
    dt = rel.t1 - rel.t0
    return (rel.dx / dt, rel.dy / dt, rel.dyaw / dt)


def _moved(used: tuple[float, float, float], found: tuple[float, float, float]) -> bool:
    """True if the de-skew velocity was wrong enough to matter (0.5 m/s or 0.05 rad/s)."""
    return bool(
        np.hypot(used[0] - found[0], used[1] - found[1]) > 0.5 or abs(used[2] - found[2]) > 0.05
    )


def antenna_direction(azimuths: np.ndarray) -> int:
    """+1 if the antenna turns counter-clockwise (azimuth grows with ray index), else -1."""
    return 1 if np.sum(np.diff(np.unwrap(azimuths))) > 0 else -1


def undistort_yaw(map_yaw: float, direction: int) -> float:
    """Vehicle yaw from the rotation between two motion-distorted maps.

    While the vehicle turns by phi per revolution, each map spans 2 pi + direction * phi of world
    bearings squeezed into 2 pi of azimuth, so maps differ by phi / (1 + direction * phi / 2 pi).
    """
    return map_yaw / (1.0 - direction * map_yaw / (2.0 * np.pi))


class RadarOdometry:
    """Feed scans in time order; each call returns the motion since the previous scan."""

    def __init__(self, params: OdometryParams | None = None):
        self.p = params or OdometryParams()
        self.grid = CartesianGrid(self.p.cell_size, self.p.n_pixels)
        self.ppi = PpiCache(self.grid)
        self.binning = self.p.rotation_binning
        self.rotation = RotationEstimator(
            self.p.method, self.p.n_pixels // self.binning, SignatureGrid(n_theta=self.p.n_theta)
        )
        self.translation = TranslationCorrelator(radial_taper(self.p.n_pixels), self.p.cell_size)
        self.deskewer = DeskewingResampler(self.grid, self.p.max_range)
        self.previous: _Frame | None = None
        self.velocity = STILL

    def _map(self, frame: _Frame, rotation: float = 0.0) -> np.ndarray:
        """Cartesian map of a frame, de-skewed when its velocity is known, drawn rotated by phi."""
        if frame.velocity == STILL:
            polar = rotate_polar(frame.polar, frame.azimuths, rotation) if rotation else frame.polar
            shape = (frame.polar.shape[1], frame.range_resolution, frame.range_offset)
            return self.ppi.get(frame.azimuths, *shape)(polar)
        return self.deskewer(
            frame.polar, frame.azimuths, frame.ray_times, frame.t, frame.range_resolution,
            frame.range_offset, frame.velocity, rotation,
        )  # fmt: skip

    def intensity(self, scan: PolarScan) -> tuple[np.ndarray, float]:
        """Polar intensity (dB above the noise floor, near range masked) and its bin size."""
        if scan.beat is not None:
            assert scan.fmcw is not None
            power, dr = beat_to_power(scan.beat, scan.fmcw, self.p.max_range, self.p.window)
            db = 10.0 * np.log10(np.maximum(power, 1e-6))
        else:
            db, dr = scan.power_db(), scan.range_resolution
        floor = np.median(db[:, ::NOISE_FLOOR_STRIDE]) + self.p.floor_db
        level = np.clip(db - floor, 0.0, None).astype(np.float32)
        ranges = scan.range_offset + dr * np.arange(db.shape[1])
        level[:, ranges < self.p.min_range] = 0.0
        return level, dr

    def _frame(self, scan: PolarScan) -> _Frame:
        polar, dr = self.intensity(scan)
        velocity = self.velocity if self.p.deskew else STILL
        geometry = (dr, scan.range_offset)
        frame = _Frame(scan.t, polar, scan.azimuths, scan.ray_times, velocity, *geometry)
        return self._draw(frame)

    def _draw(self, frame: _Frame) -> _Frame:
        """Map, translation spectrum and rotation signature of a frame at its velocity."""
        image = self._map(frame)
        b, n = self.binning, self.p.n_pixels // self.binning
        coarse = image.reshape(n, b, n, b).mean(axis=(1, 3)) if b > 1 else image
        frame.image_hat = self.translation.spectrum(image)
        frame.signature = self.rotation.signature(coarse)
        frame.empty = not np.any(image)
        return frame

    def process(self, scan: PolarScan) -> RelativePose | None:
        frame = self._frame(scan)
        previous, self.previous = self.previous, frame
        if previous is None:
            return None
        rel = self._register(previous, frame)
        if self.p.deskew and not rel.valid and not (previous.empty or frame.empty):
            rel, self.previous = self._best_guess(previous, frame, rel)
        if (
            self.p.deskew
            and rel.quality >= RETRY_PSR
            and _moved(self.previous.velocity, _velocity(rel))
        ):
            # The prediction was off (start, acceleration): de-skew both scans with this motion.
            rel, self.previous = self._redraw_and_register(previous, frame, _velocity(rel))
        if rel.valid:
            self.velocity = _velocity(rel)
        return rel

    def _redraw_and_register(
        self, previous: _Frame, frame: _Frame, velocity
    ) -> tuple[RelativePose, _Frame]:
        """The pair registered again with both scans de-skewed at `velocity`, and the new frame."""
        previous = self._draw(replace(previous, velocity=velocity))
        current = self._draw(replace(frame, velocity=velocity))
        return self._register(previous, current), current

    def _best_guess(
        self, previous: _Frame, frame: _Frame, rel: RelativePose
    ) -> tuple[RelativePose, _Frame]:
        """A weak pair may be too distorted to register: try de-skewing at a few forward speeds.

        Without a prediction (the first pair, or after a loss) fast driving smears both maps; the
        speed whose de-skew gives the clearest correlation is kept if it beats the original pair.
        """
        best = (rel, frame)
        for speed in SPEED_GUESSES:
            trial = self._redraw_and_register(previous, frame, (speed, 0.0, 0.0))
            if trial[0].quality > best[0].quality:
                best = trial
        return best

    def _register(self, prev: _Frame, cur: _Frame) -> RelativePose:
        rot = self.rotation.estimate(prev.signature, cur.signature)
        yaw = rot.angle
        if prev.velocity == STILL and cur.velocity == STILL:
            yaw = undistort_yaw(rot.angle, antenna_direction(cur.azimuths))
        trans = self.translation.estimate(prev.image_hat, self._map(cur, yaw))
        quality = min(rot.psr, trans.psr)
        valid = bool(
            not (prev.empty or cur.empty) and np.isfinite(quality) and quality >= self.p.min_psr
        )
        cov = self._covariance(rot.psr, trans.psr)
        return RelativePose(prev.t, cur.t, trans.dx, trans.dy, yaw, cov, quality, valid)

    def _covariance(self, rot_psr: float, trans_psr: float) -> np.ndarray:
        """One bin (angle) or one cell (position) at the minimum PSR, shrinking as 1/PSR."""
        bin_angle = np.pi / self.p.n_theta
        s_rot = bin_angle * self.p.min_psr / max(rot_psr, 1e-3)
        s_xy = self.p.cell_size * self.p.min_psr / max(trans_psr, 1e-3)
        return np.diag([s_xy**2, s_xy**2, s_rot**2])
