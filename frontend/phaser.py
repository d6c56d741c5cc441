"""Phased-array radar on a pan-tilt unit (the UC SmartFarm CN0566 system): beam steering, range
from the IF spectrum, the seed's navigation equations, dual-sweep PTU fusion, XY maps and
detection points.

Angles are radians at the public API unless a name ends in `_deg`; `PhaserSweep` carries degrees
(steering, pan, tilt) and is converted here. Frames: radar (x along the array boresight), PTU
(x forward of the PTU at zero pan, y left), robot (PTU origin at the lever arm), world (REP-103).

Fusion (seed "Dual-Sweep PTU-Radar Fusion"): a global azimuth α = θ_q^p + θ_n^s is covered by the
sweeps Q(α) = {q : |α - θ_q^p| <= FOV/2}, each weighted w_q(α) = max(0, 1 - |α - θ_q^p| / (FOV/2)):

    C(α, β, r) = Σ_q w_q(α) I_q,m(Θ_q(α), r) / Σ_q w_q(α),   Θ_q(α) = α - θ_q^p.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from scipy.ndimage import map_coordinates

from frontend.background import subtract_background
from frontend.cfar import (
    PHASER_BIAS,
    PHASER_GUARD_CELLS,
    PHASER_REFERENCE_CELLS,
    Edges,
    ca_cfar,
    minmax_normalise,
)
from frontend.fmcw import C
from radarslam.types import PhaserSweep

FOV_DEG = 160.0  # azimuth field of view of one electronic sweep (steering -80..80 degrees)

# Tolerance on angle comparisons in degrees: grids are sums of integer degrees.
ANGLE_TOL_DEG = 1e-9

FloatOrArray = np.ndarray | float
LeverArm = tuple[float, float, float]
NO_LEVER_ARM: LeverArm = (0.0, 0.0, 0.0)


# --- beam steering ---------------------------------------------------------------------------


@dataclass(frozen=True)
class PhasedArray:
    """A uniform linear receive array (defaults: the CN0566, 8 elements at 10 GHz)."""

    n_elements: int = 8
    spacing: float = 0.014  # m between elements
    carrier_hz: float = 10.0e9


CN0566 = PhasedArray()


class Taper(StrEnum):
    """Element amplitude tapers: uniform, or Blackman as the SmartFarm radar uses."""

    UNIFORM = "uniform"
    BLACKMAN = "blackman"


def taper_weights(taper: Taper | str, n: int) -> np.ndarray:
    """Element amplitudes, peak 1. Blackman drops the window's two zero end points (numpy's
    blackman(n + 2)[1:-1]) so no element is switched off; for n = 8 this is the CN0566 gain list
    [8, 34, 84, 127, 127, 84, 34, 8] / 127 within two gain codes."""
    if Taper(taper) is Taper.UNIFORM:
        return np.ones(n)
    w = np.blackman(n + 2)[1:-1]
    return w / w.max()


def element_delay(theta_s: FloatOrArray, spacing: float = CN0566.spacing) -> np.ndarray:
    """Incremental delay between elements for a plane wave from theta_s: dt = d sin(θs) / c."""
    return spacing * np.sin(np.asarray(theta_s)) / C


def steering_from_delay(delay_s: FloatOrArray, spacing: float = CN0566.spacing) -> np.ndarray:
    """Beam angle of an inter-element delay: θs = asin(dt c / d)."""
    s = np.asarray(delay_s) * C / spacing
    if np.any(np.abs(s) > 1.0):
        raise ValueError(f"delay {delay_s} s exceeds the element spacing {spacing} m / c")
    return np.arcsin(s)


def element_phase_step(theta_s: FloatOrArray, array: PhasedArray = CN0566) -> np.ndarray:
    """Incremental phase between elements that steers to θs: 2π f d sin(θs) / c (f the carrier:
    the phase shifters act on the RF signal, so 2π L / λ of the seed)."""
    return 2 * np.pi * array.carrier_hz * element_delay(theta_s, array.spacing)


def channel_signals(
    theta: FloatOrArray,
    array: PhasedArray = CN0566,
    channel_response: np.ndarray | None = None,
) -> np.ndarray:
    """Element signals [..., n] of a unit plane wave from θ, times each channel's complex
    gain/phase response (the hardware error; ideal = 1)."""
    n = np.arange(array.n_elements)
    signals = np.exp(1j * np.asarray(element_phase_step(theta, array))[..., None] * n)
    return signals if channel_response is None else signals * channel_response


def steering_weights(
    theta_s: FloatOrArray,
    array: PhasedArray = CN0566,
    taper: Taper | str = Taper.UNIFORM,
    calibration: np.ndarray | None = None,
) -> np.ndarray:
    """Beamformer weights [..., n]: taper × calibration × the conjugate steering phases."""
    n = np.arange(array.n_elements)
    phases = np.exp(-1j * np.asarray(element_phase_step(theta_s, array))[..., None] * n)
    weights = taper_weights(taper, array.n_elements) * phases
    return weights if calibration is None else weights * calibration


def array_factor(
    theta: FloatOrArray,
    theta_s: FloatOrArray,
    array: PhasedArray = CN0566,
    taper: Taper | str = Taper.UNIFORM,
    calibration: np.ndarray | None = None,
    channel_response: np.ndarray | None = None,
) -> np.ndarray:
    """Complex array factor [steer, target] normalised to 1 on the main lobe of an ideal array."""
    signals = channel_signals(np.atleast_1d(theta), array, channel_response)  # [target, n]
    weights = steering_weights(np.atleast_1d(theta_s), array, taper, calibration)  # [steer, n]
    return weights @ signals.T / taper_weights(taper, array.n_elements).sum()


def calibration_from_reference(reference: np.ndarray) -> np.ndarray:
    """Per-channel complex correction from the element signals of a boresight source (ideally
    all equal): c_n = 1 / r_n, so corrected channels are ideal."""
    reference = np.asarray(reference, dtype=complex)
    if np.any(np.abs(reference) == 0):
        raise ValueError("a dead channel (zero reference) cannot be calibrated")
    return 1.0 / reference


# --- range from the IF spectrum --------------------------------------------------------------


@dataclass(frozen=True)
class IfChirp:
    """FMCW chirp of the SmartFarm radar: the beat appears around an IF tone f_IF, offset by a
    measured bias f_bias."""

    slope_hz_per_s: float = 1.0e12  # S = B / T
    f_if_hz: float = 100e3
    f_bias_hz: float = 10.76e3
    bandwidth_hz: float = 500e6

    @property
    def range_resolution(self) -> float:
        return C / (2.0 * self.bandwidth_hz)


SMARTFARM_CHIRP = IfChirp()


def if_frequency_to_range(f_hz: FloatOrArray, chirp: IfChirp = SMARTFARM_CHIRP) -> np.ndarray:
    """r = (f - f_IF - f_bias) c / (2 S)."""
    return (np.asarray(f_hz) - chirp.f_if_hz - chirp.f_bias_hz) * C / (2.0 * chirp.slope_hz_per_s)


def range_to_if_frequency(r: FloatOrArray, chirp: IfChirp = SMARTFARM_CHIRP) -> np.ndarray:
    return chirp.f_if_hz + chirp.f_bias_hz + 2.0 * chirp.slope_hz_per_s * np.asarray(r) / C


# --- navigation equations --------------------------------------------------------------------


def radar_frame(r: FloatOrArray, theta_s: FloatOrArray) -> np.ndarray:
    """x^s = r cos θs, y^s = r sin θs, as [..., 2]."""
    return np.stack(np.broadcast_arrays(r * np.cos(theta_s), r * np.sin(theta_s)), axis=-1)


def radar_to_ptu(xy_s: np.ndarray, pan: FloatOrArray, tilt: FloatOrArray) -> np.ndarray:
    """PTU frame [..., 3]: rotate by the pan and scale by cos(tilt), so (x^p, y^p) = ρ (cos α^p,
    sin α^p) with α^p = θ^p + θs and ρ = r cos φ^p; z^p = r sin φ^p (the 2D map drops it)."""
    c, s = np.cos(pan), np.sin(pan)
    x = np.cos(tilt) * (c * xy_s[..., 0] - s * xy_s[..., 1])
    y = np.cos(tilt) * (s * xy_s[..., 0] + c * xy_s[..., 1])
    height = np.hypot(xy_s[..., 0], xy_s[..., 1]) * np.sin(tilt)
    return np.stack(np.broadcast_arrays(x, y, height), axis=-1)


def ptu_to_robot(p: np.ndarray, lever_arm: LeverArm) -> np.ndarray:
    """Robot frame: add the PTU's lever arm (l_x, l_y, l_z)."""
    return p + np.asarray(lever_arm, dtype=float)


def robot_to_world(p: np.ndarray, robot_xyz: Sequence[float], robot_yaw: float) -> np.ndarray:
    """World frame: R_z(θ^b) p + robot position."""
    c, s = np.cos(robot_yaw), np.sin(robot_yaw)
    rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return p @ rz.T + np.asarray(robot_xyz, dtype=float)


def sensor_to_world(
    r: FloatOrArray,
    theta_s: FloatOrArray,
    pan: FloatOrArray,
    tilt: FloatOrArray,
    lever_arm: LeverArm,
    robot_xyz: Sequence[float],
    robot_yaw: float,
) -> np.ndarray:
    """The chain radar -> PTU -> robot -> world, [..., 3] (z keeps the beam height r sin φ)."""
    p = radar_to_ptu(radar_frame(r, theta_s), pan, tilt)
    return robot_to_world(ptu_to_robot(p, lever_arm), robot_xyz, robot_yaw)


def sensor_to_world_2d(
    r: FloatOrArray,
    theta_s: FloatOrArray,
    pan: FloatOrArray,
    tilt: FloatOrArray,
    lever_arm: LeverArm,
    robot_xyz: Sequence[float],
    robot_yaw: float,
) -> np.ndarray:
    """The seed's closed-form 2D projection map, [..., 3] with z^w = z_b + l_z."""
    lx, ly, lz = lever_arm
    c, s = np.cos(robot_yaw), np.sin(robot_yaw)
    rho = r * np.cos(tilt)
    heading = pan + theta_s + robot_yaw
    x = robot_xyz[0] + lx * c - ly * s + rho * np.cos(heading)
    y = robot_xyz[1] + lx * s + ly * c + rho * np.sin(heading)
    return np.stack(np.broadcast_arrays(x, y, robot_xyz[2] + lz), axis=-1)


# --- dual-sweep fusion -----------------------------------------------------------------------


@dataclass
class FusedScan:
    """Fused polar map of one robot pose in the PTU frame: intensity [azimuth, range bin]."""

    azimuth: np.ndarray  # rad, global α = pan + steering, ascending
    ranges: np.ndarray  # m, bin j at j * range_resolution
    intensity: np.ndarray
    elevation: float  # rad, β of ρ = r cos β
    robot_pose_id: int
    t: float  # time of the last sweep

    @property
    def range_resolution(self) -> float:
        return float(self.ranges[1] - self.ranges[0])


def global_angles_deg(pans_deg: Sequence[float], steering_deg: np.ndarray) -> np.ndarray:
    """Every α = θ^p + θ^s, sorted and without repeats."""
    alpha = np.add.outer(np.asarray(pans_deg, dtype=float), np.asarray(steering_deg, dtype=float))
    return np.unique(np.round(alpha.ravel(), 9))


def fusion_weights(alpha_deg: np.ndarray, pan_deg: float, fov_deg: float = FOV_DEG) -> np.ndarray:
    """w_q(α) = max(0, 1 - |α - θ_q^p| / (FOV/2))."""
    return np.maximum(0.0, 1.0 - np.abs(np.asarray(alpha_deg) - pan_deg) / (fov_deg / 2.0))


def _rows_at(intensity: np.ndarray, steering_deg: np.ndarray, local_deg: np.ndarray) -> np.ndarray:
    """Intensity rows at arbitrary steering angles, linear between the measured ones."""
    position = np.interp(local_deg, steering_deg, np.arange(len(steering_deg)))
    lo = np.floor(position).astype(int)
    hi = np.minimum(lo + 1, len(steering_deg) - 1)
    frac = (position - lo)[:, None]
    return (1.0 - frac) * intensity[lo] + frac * intensity[hi]


def fuse_intensities(
    pans_deg: Sequence[float],
    steering_deg: np.ndarray,
    intensities: Sequence[np.ndarray],
    fov_deg: float = FOV_DEG,
) -> tuple[np.ndarray, np.ndarray]:
    """(α in degrees, fused C [α, bin]) from one intensity [steer, bin] per pan.

    A sweep covers α when |α - θ^p| <= FOV/2 and its steering grid reaches Θ = α - θ^p. Where the
    covering weights sum to zero (α = ±(max pan + FOV/2), seen only at the edge of one sweep) the
    plain mean of the covering sweeps is used, as the SmartFarm mosaic does; uncovered α give 0.
    """
    if not intensities or len(intensities) != len(pans_deg):
        raise ValueError(f"need one intensity per pan, got {len(intensities)} for {len(pans_deg)}")
    steering = np.asarray(steering_deg, dtype=float)
    alpha = global_angles_deg(pans_deg, steering)
    n_bins = intensities[0].shape[1]
    weighted, weight = np.zeros((len(alpha), n_bins)), np.zeros(len(alpha))
    plain, count = np.zeros((len(alpha), n_bins)), np.zeros(len(alpha))
    for pan, intensity in zip(pans_deg, intensities, strict=True):
        local = alpha - pan
        covered = (np.abs(local) <= fov_deg / 2 + ANGLE_TOL_DEG) & (
            (local >= steering[0] - ANGLE_TOL_DEG) & (local <= steering[-1] + ANGLE_TOL_DEG)
        )
        rows = _rows_at(intensity, steering, local[covered])
        w = fusion_weights(alpha[covered], pan, fov_deg)
        weighted[covered] += w[:, None] * rows
        weight[covered] += w
        plain[covered] += rows
        count[covered] += 1
    fused = np.where(
        (weight > 0)[:, None],
        weighted / np.where(weight > 0, weight, 1.0)[:, None],
        plain / np.maximum(count, 1)[:, None],
    )
    return alpha, fused


def _pose_sweeps(sweeps: Sequence[PhaserSweep], tilt_deg: int | None) -> list[PhaserSweep]:
    if not sweeps:
        raise ValueError("no sweeps to fuse")
    poses = {s.robot_pose_id for s in sweeps}
    if len(poses) != 1:
        raise ValueError(f"sweeps of one robot pose expected, got poses {sorted(poses)}")
    chosen = [s for s in sweeps if tilt_deg is None or s.tilt_deg == tilt_deg]
    if not chosen:
        tilts = sorted({s.tilt_deg for s in sweeps})
        raise ValueError(f"no sweep at tilt {tilt_deg} degrees (have {tilts})")
    first = chosen[0]
    for s in chosen:
        same_grid = np.array_equal(s.steering_deg, first.steering_deg)
        if not same_grid or s.data.shape != first.data.shape:
            raise ValueError(f"sweep at t={s.t} has another steering grid or shape {s.data.shape}")
    if np.any(np.diff(first.steering_deg) <= 0):
        raise ValueError("steering angles must be strictly ascending")
    return chosen


def _intensity(sweep: PhaserSweep, background: np.ndarray | None) -> np.ndarray:
    return np.abs(sweep.data) if background is None else subtract_background(sweep.data, background)


def fuse_sweeps(
    sweeps: Sequence[PhaserSweep],
    fov_deg: float = FOV_DEG,
    tilt_deg: int | None = None,
    background: np.ndarray | None = None,
) -> FusedScan:
    """Fuse the sweeps of one robot pose into a polar map [global azimuth, range bin].

    Intensities are |data| (minus `background` [steer, bin] if given). With `tilt_deg` only that
    tilt is used (β = tilt); without, the intensities of every tilt at a pan are averaged and β is
    the elevation whose cosine is the mean cosine of the tilts used (so ρ = r cos β is the mean
    ground range), with the sign of the mean tilt. All sweeps must share one steering grid and
    range bins.
    """
    chosen = _pose_sweeps(sweeps, tilt_deg)
    steering = np.asarray(chosen[0].steering_deg, dtype=float)
    pans = sorted({s.pan_deg for s in chosen})
    per_pan = [
        np.mean([_intensity(s, background) for s in chosen if s.pan_deg == pan], axis=0)
        for pan in pans
    ]
    alpha_deg, fused = fuse_intensities(pans, steering, per_pan, fov_deg)
    tilts = np.deg2rad([s.tilt_deg for s in chosen])
    elevation = np.copysign(np.arccos(np.mean(np.cos(tilts))), np.mean(tilts))
    return FusedScan(
        azimuth=np.deg2rad(alpha_deg),
        ranges=chosen[0].range_resolution * np.arange(fused.shape[1]),
        intensity=fused,
        elevation=float(elevation),
        robot_pose_id=chosen[0].robot_pose_id,
        t=max(s.t for s in chosen),
    )


# --- outputs: detection points and XY map ----------------------------------------------------


@dataclass
class PhaserDetections:
    """CFAR detections of a fused scan, strongest first: polar in the PTU frame, x/y in the robot
    frame (2D projection ρ = r cos β plus the lever arm)."""

    azimuth: np.ndarray  # rad
    range: np.ndarray  # m from the PTU
    x: np.ndarray
    y: np.ndarray
    intensity: np.ndarray  # fused intensity (not normalised)

    def __len__(self) -> int:
        return len(self.range)


def detect(
    scan: FusedScan,
    lever_arm: LeverArm = NO_LEVER_ARM,
    n_guard: int = PHASER_GUARD_CELLS,
    n_ref: int = PHASER_REFERENCE_CELLS,
    bias: float = PHASER_BIAS,
    edges: Edges | str = Edges.PAD,
) -> PhaserDetections:
    """CA-CFAR along range for every azimuth after min-max normalisation per azimuth (SmartFarm
    defaults; edges padded as their code does, since a profile holds few range bins)."""
    hits = ca_cfar(minmax_normalise(scan.intensity, axis=1), n_guard, n_ref, bias, 1, edges)
    rows, cols = np.nonzero(hits)
    order = np.argsort(-scan.intensity[rows, cols], kind="stable")
    rows, cols = rows[order], cols[order]
    azimuth, rng = scan.azimuth[rows], scan.ranges[cols]
    rho = rng * np.cos(scan.elevation)
    return PhaserDetections(
        azimuth=azimuth,
        range=rng,
        x=lever_arm[0] + rho * np.cos(azimuth),
        y=lever_arm[1] + rho * np.sin(azimuth),
        intensity=scan.intensity[rows, cols],
    )


@dataclass
class XYMap:
    """Cartesian image of a fused scan in the robot frame: image[i, j] is the pixel centred at
    (x_min + (j + 0.5) res, y_min + (i + 0.5) res); row 0 is the smallest y."""

    image: np.ndarray
    x_min: float
    y_min: float
    resolution: float

    def x_centres(self) -> np.ndarray:
        return self.x_min + (np.arange(self.image.shape[1]) + 0.5) * self.resolution

    def y_centres(self) -> np.ndarray:
        return self.y_min + (np.arange(self.image.shape[0]) + 0.5) * self.resolution


def xy_map(
    scan: FusedScan,
    lever_arm: LeverArm = NO_LEVER_ARM,
    resolution: float = 0.05,
    extent: tuple[float, float, float, float] = (-5.0, 5.0, -5.0, 5.0),
) -> XYMap:
    """Rasterise a fused scan over `extent` (x_min, x_max, y_min, y_max) in the robot frame: each
    pixel samples the polar map bilinearly at its azimuth and slant range r = ρ / cos β; pixels
    outside the azimuth coverage or beyond the last range bin are 0."""
    x_min, x_max, y_min, y_max = extent
    nx, ny = round((x_max - x_min) / resolution), round((y_max - y_min) / resolution)
    grid = XYMap(np.zeros((ny, nx)), x_min, y_min, resolution)
    px, py = np.meshgrid(grid.x_centres() - lever_arm[0], grid.y_centres() - lever_arm[1])
    azimuth = np.arctan2(py, px)
    rows = np.interp(azimuth, scan.azimuth, np.arange(len(scan.azimuth)))
    cols = np.hypot(px, py) / np.cos(scan.elevation) / scan.range_resolution
    sampled = map_coordinates(scan.intensity, [rows, cols], order=1, mode="constant", cval=0.0)
    inside = (azimuth >= scan.azimuth[0]) & (azimuth <= scan.azimuth[-1])
    grid.image[:] = np.where(inside, sampled, 0.0)
    return grid
