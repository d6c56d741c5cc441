"""Radar odometry between consecutive panoramic scans (pure: no I/O).

Per scan: polar power -> intensity above the noise floor -> Cartesian map -> Radon-Fourier
signature.
Per pair: rotation from the signatures, de-rotation of the current scan, translation by phase
correlation, then the rotation refined on rings of the maps about the previous sensor. The
covariance grows as the correlation peaks weaken; a pair whose peaks are too weak (flat
correlation, empty or featureless scan) is flagged invalid rather than given zeros.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import ClassVar

import numpy as np
from scipy import fft as sfft

from frontend.compiled import compiled
from frontend.fmcw import beat_to_power
from frontend.ppi import CartesianGrid, DeskewingResampler, PpiCache, rotate_polar
from frontend.rotation import (
    PointParams,
    PointTargets,
    RingCorrelator,
    RotationEstimate,
    RotationEstimator,
    RotationMethod,
    SignatureGrid,
    point_targets,
    radial_taper,
    refine_motion,
)
from frontend.translation import SubCell, TranslationCorrelator, TranslationEstimate
from radarslam.types import PolarScan, PowerEncoding, RelativePose, Window

ROTATION_MAP_PIXELS = 512
STILL = (0.0, 0.0, 0.0)
RETRY_PSR = 3.0  # a pair this clear is trusted enough to re-run de-skew with its own motion
SPEED_GUESSES = (5.0, 10.0, 15.0, 20.0)  # m/s forward, tried when a pair cannot be registered
NOISE_FLOOR_STRIDE = 7  # bins sampled for the median noise floor
TYPICAL_RANGE = 50.0  # m, where a yaw-rate error is weighed against the map cell
DESKEW_REACH = 0.1  # share of the range de-skew may look beyond a pixel (10 m at 100 m)
# Longest pair (s) whose motion is extrapolated to predict the next: a turn's ramp lasts a second
# or two. Navtech (0.25 s): urban KITTI drift 0.34 -> 0.16 %. K2Pi (1 s): no gain (orchard drift
# 1.05 -> 1.06 %, as many redraws), and one of 110 dropout runs fell below 90 % EKF NEES.
EXTRAPOLATED_PAIR_S = 0.5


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
    translation_binning: int = 1  # correlate translation on a map binned by this factor per side
    refine_rotation: bool = True  # correct the signature's angle on the aligned maps' rings
    subcell: SubCell = SubCell.PARABOLA  # translation peak refinement (radarslam.odometry picks)
    points: PointParams = field(default_factory=PointParams)  # targets that refine the motion
    refine_points: bool = True  # refine the motion on point targets (needs refine_rotation)

    @property
    def n_pixels(self) -> int:
        """Even, FFT-friendly, and a multiple of both binnings."""
        b = int(np.lcm(self.rotation_binning, self.translation_binning))
        return b * sfft.next_fast_len(
            -(-int(np.ceil(2 * self.max_range / self.cell_size)) // b), real=True
        )

    @property
    def rotation_binning(self) -> int:
        """Pixels averaged per side for the rotation map: about 512 pixels across is enough."""
        return max(1, round(np.ceil(2 * self.max_range / self.cell_size) / ROTATION_MAP_PIXELS))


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
    rings_hat: np.ndarray = field(default_factory=lambda: np.zeros(0))  # azimuth spectra of rings
    translation_map: np.ndarray = field(default_factory=lambda: np.zeros(0))  # kept for rings
    signature: np.ndarray = field(default_factory=lambda: np.zeros(0))
    empty: bool = True
    points: PointTargets | None = None  # of the polar intensity, which a redraw keeps: found once


@dataclass(frozen=True)
class PairDiagnostics:
    """What one registration computed, by reference: nothing is copied or recomputed."""

    pair: RelativePose
    rotation: RotationEstimate  # .correlation: the theta correlation
    translation: TranslationEstimate  # .surface: the translation correlation surface
    cell_size: float  # m per cell of the translation surface


def _same_motion(a: RelativePose, b: RelativePose) -> bool:
    return (a.t0, a.t1, a.dx, a.dy, a.dyaw) == (b.t0, b.t1, b.dx, b.dy, b.dyaw)


def _velocity(rel: RelativePose) -> tuple[float, float, float]:
    dt = rel.t1 - rel.t0
    return (rel.dx / dt, rel.dy / dt, rel.dyaw / dt)


def _moved(used, found, revolution: float, cell: float) -> bool:
    """True if de-skewing with `used` instead of `found` moves returns by more than a map cell.

    Over half a revolution a velocity error dv displaces points by dv T / 2, and a yaw-rate error
    dw by dw T / 2 times their range (taken at a typical 50 m).
    """
    dv = float(np.hypot(used[0] - found[0], used[1] - found[1]))
    dw = abs(used[2] - found[2])
    return max(dv, dw * TYPICAL_RANGE) * revolution / 2 > cell


def bin_image(image: np.ndarray, b: int) -> np.ndarray:
    """Mean over b x b pixel blocks (the size is a multiple of b)."""
    if b == 1:
        return image
    total = np.zeros_like(image[::b, ::b])
    for i in range(b):
        for j in range(b):
            total += image[i::b, j::b]  # strided adds: much faster than mean over axes
    return total * np.float32(1.0 / (b * b))


def pool_range(
    level: np.ndarray, dr: float, range_offset: float, factor: int
) -> tuple[np.ndarray, float, float]:
    """Mean over groups of `factor` range bins (a last partial group is dropped), with the new bin
    size and the centre range of the first group."""
    if factor == 1:
        return level, dr, range_offset
    n = level.shape[1] // factor
    total = level[:, 0 : n * factor : factor].copy()
    for k in range(1, factor):
        total += level[:, k : n * factor : factor]  # strided adds: faster than reshape-mean
    total *= np.float32(1.0 / factor)
    return total, dr * factor, range_offset + dr * (factor - 1) / 2


def antenna_direction(azimuths: np.ndarray) -> int:
    """+1 if the antenna turns counter-clockwise (azimuth grows with ray index), else -1."""
    return 1 if np.sum(np.diff(np.unwrap(azimuths))) > 0 else -1


def undistort_yaw(map_yaw: float, direction: int) -> float:
    """Vehicle yaw from the rotation between two motion-distorted maps.

    While the vehicle turns by phi per revolution, each map spans 2 pi + direction * phi of world
    bearings squeezed into 2 pi of azimuth, so maps differ by phi / (1 + direction * phi / 2 pi).
    """
    return map_yaw / (1.0 - direction * map_yaw / (2.0 * np.pi))


@compiled()
def _pooled_levels(codes, k, near, f, n, c0_above_k, scale):
    """Per ray, groups of f codes (the first `near` count as 0): (sum of max(c - k, 0) -
    (c0 - k) (count of c > k)) a / f, in float32 as the numpy expressions it replaced (one pass
    over the bytes instead of 2 f strided ones)."""
    out = np.empty((codes.shape[0], n), np.float32)
    for ray in range(codes.shape[0]):
        for group in range(n):
            total, count = 0, 0
            for i in range(max(group * f, near), group * f + f):
                c = np.int64(codes[ray, i])
                if c > k:
                    total += c - k
                    count += 1
            out[ray, group] = (np.float32(total) - c0_above_k * np.float32(count)) * scale
    return out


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
        tb = self.p.translation_binning
        self.translation = TranslationCorrelator(
            radial_taper(self.p.n_pixels // tb), self.p.cell_size * tb, self.p.subcell
        )
        self.rings = RingCorrelator(self.p.n_pixels // tb, self.p.cell_size * tb)
        self.deskewer = DeskewingResampler(self.grid, self.p.max_range)
        self.previous: _Frame | None = None
        self.velocity = STILL  # what the next scan is de-skewed with
        self._last_valid: RelativePose | None = None
        self._registrations: list[PairDiagnostics] = []  # of the latest scan (retries included)
        self._usual_psr: list[tuple[float, float]] = []  # (rotation, translation), valid pairs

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

    def intensity(self, scan: PolarScan) -> tuple[np.ndarray, float, float]:
        """Polar intensity (dB above the noise floor, near range masked) over the bins the map
        reaches, averaged along range in groups about one map cell long; with the range step and
        the range of the first bin.

        Averaging first lets a map cell much coarser than the range bins see every bin (a bilinear
        sample would skip most), and keeps the resampling small.
        """
        if scan.power is not None and scan.encoding is PowerEncoding.DB_U8:
            return self._u8_intensity(scan)
        if scan.beat is not None:
            assert scan.fmcw is not None
            power, dr = beat_to_power(scan.beat, scan.fmcw, self.p.max_range, self.p.window)
            db = 10.0 * np.log10(np.maximum(power, 1e-6))
        else:
            db, dr = scan.power_db(), scan.range_resolution
        floor = np.median(db[:, ::NOISE_FLOOR_STRIDE]) + self.p.floor_db
        n = self._bins_in_map(db.shape[1], dr, scan.range_offset)
        level = np.clip(db[:, :n] - floor, 0.0, None).astype(np.float32)
        level[:, : self._near_bins(dr, scan.range_offset)] = 0.0
        return pool_range(level, dr, scan.range_offset, self._pooling(dr))

    def _pooling(self, dr: float) -> int:
        return max(1, int(self.p.cell_size / dr + 1e-6))

    def _near_bins(self, dr: float, range_offset: float) -> int:
        """Bins closer than the near-range mask."""
        return max(0, int(np.ceil((self.p.min_range - range_offset) / dr - 1e-9)))

    def _bins_in_map(self, n_bins: int, dr: float, range_offset: float) -> int:
        """Bins the correlations can see: their window is 0 beyond the inscribed circle, and
        de-skew reads at most `DESKEW_REACH` further out."""
        reach = (1.0 + DESKEW_REACH) * self.p.max_range + self.p.cell_size
        return min(n_bins, int(np.ceil((reach - range_offset) / dr)) + 2)

    def _u8_intensity(self, scan: PolarScan) -> tuple[np.ndarray, float, float]:
        """The same for 8-bit log scans (the hot path), in integer arithmetic on the codes.

        A code c is a dB value lo + a c, so its intensity is a (c - c0) above the floor code c0
        and 0 below. With k = floor(c0), the codes above c0 are those above k, so a group's sum
        is (sum of max(c - k, 0)) - (c0 - k) (count of c > k): byte operations, no float pass.
        """
        assert scan.power is not None
        dr, f = scan.range_resolution, self._pooling(scan.range_resolution)
        counts = np.bincount(scan.power[:, ::NOISE_FLOOR_STRIDE].ravel(), minlength=256)
        median_code = int(np.searchsorted(np.cumsum(counts), (counts.sum() + 1) / 2))
        lo, hi = scan.db_range
        a = (hi - lo) / 255.0
        c0 = median_code + self.p.floor_db / a
        n = self._bins_in_map(scan.n_bins, dr, scan.range_offset) // f
        k = min(255, int(np.floor(c0)))
        near = self._near_bins(dr, scan.range_offset)
        level = _pooled_levels(scan.power, k, near, f, n, np.float32(c0 - k), np.float32(a / f))
        return level, dr * f, scan.range_offset + dr * (f - 1) / 2

    def _frame(self, scan: PolarScan) -> _Frame:
        polar, dr, range_offset = self.intensity(scan)
        velocity = self.velocity if self.p.deskew else STILL
        geometry = (dr, range_offset)
        frame = _Frame(scan.t, polar, scan.azimuths, scan.ray_times, velocity, *geometry)
        return self._draw(frame)

    def _draw(self, frame: _Frame) -> _Frame:
        """Map, translation spectrum and rotation signature of a frame at its velocity."""
        image = self._map(frame)
        translation_map = bin_image(image, self.p.translation_binning)
        frame.image_hat = self.translation.spectrum(translation_map)
        if self.p.refine_rotation:
            frame.rings_hat = self.rings.rings(translation_map)
            frame.translation_map = translation_map
        if self.binning == self.p.translation_binning:  # one map and one taper: one spectrum
            frame.signature = self.rotation.signature(translation_map, frame.image_hat)
        else:
            frame.signature = self.rotation.signature(bin_image(image, self.binning))
        frame.empty = not np.any(image)
        return frame

    def process(self, scan: PolarScan) -> RelativePose | None:
        frame = self._frame(scan)
        previous, self.previous = self.previous, frame
        if previous is None:
            return None
        rel = self._register(previous, frame)
        lost = self.velocity == STILL and not (previous.empty or frame.empty)
        if self.p.deskew and not rel.valid and lost:
            # No prediction yet (start, or never a valid pair): guess the speed to de-skew with.
            rel, self.previous = self._best_guess(previous, frame, rel)
        revolution = float(frame.ray_times[-1] - frame.ray_times[0])
        moved = _moved(self.previous.velocity, _velocity(rel), revolution, self.p.cell_size)
        if self.p.deskew and rel.quality >= RETRY_PSR and moved:
            # The prediction was off (start, acceleration): de-skew both scans with this motion.
            rel, self.previous = self._redraw_and_register(previous, frame, _velocity(rel))
        if rel.valid:
            self.velocity = self._predicted(rel)
        return rel

    def _predicted(self, rel: RelativePose) -> tuple[float, float, float]:
        """The velocity the next pair should find, from `rel` (kept for the next call): its own,
        moved on by its change from the valid pair before when the two are consecutive and
        short. On a turn's ramp or under braking the last velocity alone lags by a pair, and more
        scans are de-skewed twice (a Navtech turn in the test: 9 redraws, 3 extrapolated)."""
        last, self._last_valid = self._last_valid, rel
        now = _velocity(rel)
        if last is None or last.t1 != rel.t0 or rel.t1 - rel.t0 > EXTRAPOLATED_PAIR_S:
            return now
        step = (rel.t1 - rel.t0) / ((rel.t1 - last.t0) / 2)  # the next mid-time, in mid-spacings
        before = _velocity(last)
        return (
            now[0] + step * (now[0] - before[0]),
            now[1] + step * (now[1] - before[1]),
            now[2] + step * (now[2] - before[2]),
        )

    def reset(self) -> None:
        """Forget the previous scan and the motion: the next scan starts a new sequence."""
        self.previous, self.velocity, self._last_valid = None, STILL, None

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
        derotated = bin_image(self._map(cur, yaw), self.p.translation_binning)
        trans = self.translation.estimate(prev.image_hat, derotated)
        if self.p.refine_rotation:
            yaw = self._refined_yaw(prev, cur, yaw, trans)
        quality = min(rot.psr, trans.psr)
        valid = bool(
            not (prev.empty or cur.empty) and np.isfinite(quality) and quality >= self.p.min_psr
        )
        motion = (trans.dx, trans.dy, yaw)
        cov = self._covariance(rot.psr, trans.psr)
        if self.p.refine_rotation and self.p.refine_points and valid:
            motion, cov = self._point_refined(prev, cur, motion, cov, rot.psr)
        rel = RelativePose(prev.t, cur.t, *motion, cov, quality, valid)
        self._remember(PairDiagnostics(rel, rot, trans, self.translation.cell_size))
        return rel

    def _point_refined(
        self,
        prev: _Frame,
        cur: _Frame,
        motion: tuple[float, float, float],
        cov: np.ndarray,
        rot_psr: float,
    ) -> tuple[tuple[float, float, float], np.ndarray]:
        """The motion refined on point targets where they pin the yaw finer than the correlations
        of the maps do at their best (the fit's yaw sigma below the pair's core sigma,
        without the inflation for weak peaks), else the correlations' motion.

        Compact strong returns among few others pin it much finer (exp2's poles: yaw 4.8e-4 ->
        0.8e-4 rad, dx 3 cm -> 2 mm iqr; the fit's sigma a third of the pair's). Among clutter
        (a Navtech street: ~10 matches kept of ~120 points) the fit's sigma is 4x the pair's and
        its yaw in fact 5x worse than the correlations' (1.6e-3 against 3.5e-4 rad rms). The
        inflated sigma of a weak pair is no bar: the 49 fits that passed it in a 10-minute
        Navtech drive (most on turns) were 2x worse in yaw than the correlations. A kept fit
        brings its own covariance (`PointParams.model_error`): the correlations' one is 5x wider
        than its error, and with it the EKF's NEES fell below its bounds on radar alone (a GNSS
        outage: 77 % of the run in bounds, 97 % with the fit's).
        """
        dt = cur.t - prev.t
        fit = refine_motion(self._points(prev), self._points(cur), motion, dt, self.p.points)
        if fit is None or fit.covariance[2, 2] >= self._core_yaw_sigma(rot_psr) ** 2:
            return motion, cov
        return fit.motion, fit.covariance

    def _points(self, frame: _Frame) -> PointTargets:
        """The frame's point targets, found on first use (a frame is in two pairs)."""
        if frame.points is None:
            frame.points = point_targets(
                frame.polar, frame.azimuths, frame.ray_times, frame.t, frame.range_resolution,
                frame.range_offset, self.p.floor_db, self.p.points,
            )  # fmt: skip
        return frame.points

    def _refined_yaw(
        self, prev: _Frame, cur: _Frame, yaw: float, trans: TranslationEstimate
    ) -> float:
        """The yaw from rings about the previous sensor in both maps as drawn, if it is clear and
        close to `yaw` (a far one means a wrong translation misaligned the rings).

        The current map's own rings are used, not the de-rotated map's: de-rotation blends
        neighbouring rays by the fraction of a ray the angle falls on, which biases the angle.
        """
        c, s = np.cos(yaw), np.sin(yaw)
        origin = (-(c * trans.dx + s * trans.dy), s * trans.dx - c * trans.dy)  # R(-yaw)(-d)
        ring = self.rings.estimate(prev.rings_hat, self.rings.rings(cur.translation_map, origin))
        refined = ring.angle
        if prev.velocity == STILL and cur.velocity == STILL:
            refined = undistort_yaw(refined, antenna_direction(cur.azimuths))
        if ring.psr < self.p.min_psr or abs(refined - yaw) > self.rings.grid.max_residual:
            return yaw
        return refined

    def _remember(self, registration: PairDiagnostics) -> None:
        if self._registrations and self._registrations[-1].pair.t1 != registration.pair.t1:
            self._registrations.clear()  # a new scan: the older correlations can go
        self._registrations.append(registration)

    def diagnostics(self, rel: RelativePose) -> PairDiagnostics | None:
        """The correlations behind `rel`, a pair the latest `process` call returned (possibly
        with another validity or quality), or None."""
        return next((r for r in reversed(self._registrations) if _same_motion(r.pair, rel)), None)

    # The pair covariance, fitted on simulated orchard runs against the ground truth (K2Pi: five
    # 300 s runs, 1464 valid pairs, two with the radar 10-15 dB weaker; Navtech: one 150 s run,
    # 599 pairs) by Gaussian likelihood, core and tail together.
    # Core: the errors shrink as 1/PSR, in map cells for position and theta bins for yaw.
    # Sigma x PSR (dx, dy) per sub-cell method, fitted with the tail below: parabola (K2Pi
    # orchard) 4.3 and 3.1 cells, yaw 0.86 bins; at its PSRs of ~220 and ~20, 0.007 m and
    # 0.4 mrad. Band-limited (Navtech orchard, 0.39 m cells) 9.8 and 4.5 cells, yaw 0.75 bins;
    # its dx sigma is mostly a forward bias of ~2 % at that run's speed. The former one cell /
    # bin at PSR 6 was 1.4x (dx) to 7x (yaw) too wide in sigma.
    CORE_CELLS: ClassVar[dict[SubCell, tuple[float, float]]] = {
        SubCell.PARABOLA: (4.3, 3.0),  # dx, dy
        SubCell.BAND_LIMITED: (9.8, 4.5),
    }
    YAW_BINS = 0.85  # yaw sigma x rotation PSR, in theta bins (pi / n_theta)
    # Tail: a pair whose peaks are weaker than this run's usual ones (a headland turn, whose two
    # scans are smeared differently) errs by up to ~10x the core at the same PSR, so the PSR
    # alone cannot tell (a Navtech turn's PSRs are above a K2Pi straight's). rho = the lower of
    # the two PSRs over its usual level (the REFERENCE_QUANTILE % point of the last
    # REFERENCE_PAIRS valid registrations'), and every sigma is multiplied by
    # min(1 + (DROP_SCALE (1 - rho))^DROP_POWER, MAX_INFLATION): x1.1 at rho 0.9, x2.7 at 0.8,
    # x10 from 0.7 down (K2Pi fit: 5.7, 4.0, 10.9). The normalised errors then have rms
    # 0.85-1.1 per component and run, and in every band of the inflation, 0.3-2.4 % beyond 3
    # sigma (the former model: rms 2.4-2.8 dx, 1.6-2.0 dy, 0.4 yaw, 5-7 % beyond 3 sigma). The
    # Navtech's tail is smaller (cap ~4: a quarter of the motion per scan), so its turning
    # pairs come out about twice too wide.
    # A pair flagged invalid (31 in the five runs, at a turn's first or last scan) errs by 18-31x
    # its core (0.56 m, 0.44 m, 57 mrad rms), but is only used filled in from its neighbours by
    # the post-processing, with 10x its variance (radarslam.slam): at the same cap the filled
    # pairs' yaw sigma is right (53 mrad for 45 mrad rms; position 8x wide). A cap of 30 for
    # invalid pairs left the links of a radar-only graph so loose that a 10-minute orchard run
    # ended at 11.8 m ATE (0.55 m at 10).
    # A refit on the pairs the point targets leave unrefined (scale 7.0, power 4.2, cap 14)
    # matched their spread better (rms 1.3-1.4 -> 1.0) but the EKF's NEES was in bounds less
    # often (four of eight orchard runs 3-8 points lower, one graph lost its heading): kept.
    DROP_SCALE = 5.7
    DROP_POWER = 4.0
    MAX_INFLATION = 10.0
    REFERENCE_PAIRS = 50
    REFERENCE_QUANTILE = 80.0

    def _core_yaw_sigma(self, rot_psr: float) -> float:
        """The yaw sigma of a registration whose peaks are as strong as usual (see above)."""
        return self.YAW_BINS * (np.pi / self.p.n_theta) / max(rot_psr, 1e-3)

    def _covariance(self, rot_psr: float, trans_psr: float) -> np.ndarray:
        """Diagonal (dx, dy, yaw) covariance of a registration from its two PSRs (see above)."""
        rot, trans = max(rot_psr, 1e-3), max(trans_psr, 1e-3)
        usual, rho = self._usual_psr, 1.0
        if usual:
            level = np.percentile(np.array(usual), self.REFERENCE_QUANTILE, axis=0)
            rho = min(1.0, rot / level[0], trans / level[1])
        if min(rot_psr, trans_psr) >= self.p.min_psr:  # False for NaN too
            usual.append((rot_psr, trans_psr))
            del usual[: -self.REFERENCE_PAIRS]
        drop = (self.DROP_SCALE * (1.0 - rho)) ** self.DROP_POWER
        inflation = min(1.0 + drop, self.MAX_INFLATION)
        cell = self.p.cell_size * inflation / trans
        along, across = self.CORE_CELLS[self.p.subcell]
        s_yaw = self._core_yaw_sigma(rot) * inflation
        return np.diag([(along * cell) ** 2, (across * cell) ** 2, s_yaw**2])
