"""Shared record types: the only module every package may import (numpy only, no project imports).

Units are SI, frames follow REP-103 (x forward, y left, yaw counter-clockwise); times are
float seconds.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum

import numpy as np


def wrap_angle(angle: float | np.ndarray) -> float | np.ndarray:
    """Wrap angles to (-pi, pi]."""
    wrapped = np.pi - np.mod(np.pi - np.asarray(angle, dtype=float), 2.0 * np.pi)
    return float(wrapped) if np.ndim(wrapped) == 0 else wrapped


# SE(2) poses (x, y, yaw). The arithmetic runs on plain floats: numpy scalar arithmetic gives the
# same values a few times slower, and the filters call these tens of thousands of times a run.


def wrap(angle: float) -> float:
    """Scalar wrap to (-pi, pi] (`wrap_angle` without its array overhead)."""
    wrapped = math.remainder(angle, 2.0 * math.pi)
    return math.pi if wrapped == -math.pi else wrapped


def _xyt(pose) -> list[float]:
    return np.asarray(pose, dtype=float)[:3].tolist()


def _compose(a: list[float], b: list[float]) -> list[float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return [a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], wrap(a[2] + b[2])]


def _inverse(a: list[float]) -> list[float]:
    c, s = math.cos(a[2]), math.sin(a[2])
    return [-c * a[0] - s * a[1], s * a[0] - c * a[1], wrap(-a[2])]


def compose(a, b) -> np.ndarray:
    """a ∘ b: pose b given in the frame of a, expressed in a's parent frame."""
    return np.array(_compose(_xyt(a), _xyt(b)))


def inverse(a) -> np.ndarray:
    return np.array(_inverse(_xyt(a)))


def between(a, b) -> np.ndarray:
    """a^-1 ∘ b: pose b in the frame of a."""
    return np.array(_compose(_inverse(_xyt(a)), _xyt(b)))


def frame_rotation(yaw: float) -> np.ndarray:
    """[3, 3] rotation of (x, y, yaw) increments from the frame of a pose at heading `yaw` into
    its parent frame: R C R^T takes a covariance C there, R^T C R back."""
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class Window(StrEnum):
    """Range-FFT windows (first side lobes -13.3, -31.5, -42.7, -58 dB)."""

    RECT = "rect"
    HANN = "hann"
    HAMMING = "hamming"
    BLACKMAN = "blackman"

    @property
    def scipy_name(self) -> str:
        return "boxcar" if self is Window.RECT else self.value


class PowerEncoding(StrEnum):
    LINEAR = "linear"  # float32, units of the mean thermal-noise power per bin
    DB_U8 = "db_u8"  # uint8, value 0..255 maps linearly onto db_range (Navtech-like)


@dataclass(frozen=True)
class FmcwParams:
    """Chirp parameters needed to turn beat samples into range."""

    carrier_hz: float
    bandwidth_hz: float
    ramp_s: float
    sample_rate_hz: float
    f_bias_hz: float = 0.0

    @property
    def slope_hz_per_s(self) -> float:
        return self.bandwidth_hz / self.ramp_s

    @property
    def range_resolution(self) -> float:
        return 299_792_458.0 / (2.0 * self.bandwidth_hz)


@dataclass
class PolarScan:
    """One revolution of a panoramic radar.

    `t` is the scan's reference time (the mean ray time). Each ray has its own azimuth (sensor
    frame, counter-clockwise from forward) and time. Exactly one of `power` [ray, bin] or `beat`
    [ray, sample] is present; `beat` scans carry `fmcw` so the front-end can compute range itself.
    """

    t: float
    azimuths: np.ndarray
    ray_times: np.ndarray
    range_resolution: float
    range_offset: float = 0.0
    power: np.ndarray | None = None
    encoding: PowerEncoding = PowerEncoding.LINEAR
    db_range: tuple[float, float] = (0.0, 0.0)
    beat: np.ndarray | None = None
    fmcw: FmcwParams | None = None

    def __post_init__(self) -> None:
        if (self.power is None) == (self.beat is None):
            raise ValueError("a PolarScan holds exactly one of power or beat")
        data = self.power if self.power is not None else self.beat
        assert data is not None
        n = len(self.azimuths)
        if data.ndim != 2 or data.shape[0] != n or len(self.ray_times) != n:
            raise ValueError(f"scan shape {data.shape} does not match {n} azimuths and ray times")
        if self.beat is not None and self.fmcw is None:
            raise ValueError("a beat-signal scan needs its FMCW parameters")

    @property
    def n_bins(self) -> int:
        assert self.power is not None
        return int(self.power.shape[1])

    def ranges(self) -> np.ndarray:
        """Range of each power bin centre in metres."""
        return self.range_offset + self.range_resolution * np.arange(self.n_bins)

    def power_db(self, n_bins: int | None = None) -> np.ndarray:
        """Power in dB as float32, whatever the storage encoding (the first `n_bins` bins only,
        if given: a display needs only the near ones)."""
        assert self.power is not None
        power = self.power if n_bins is None else self.power[:, :n_bins]
        if self.encoding is PowerEncoding.DB_U8:
            lo, hi = self.db_range
            return (lo + power.astype(np.float32) * ((hi - lo) / 255.0)).astype(np.float32)
        return (10.0 * np.log10(np.maximum(power, 1e-12))).astype(np.float32)


@dataclass
class PhaserSweep:
    """One electronic sweep of the phased array at one pan/tilt (UC SmartFarm RadarData message).

    `data` is complex [steering angle, range bin].
    """

    t: float
    data: np.ndarray
    steering_deg: np.ndarray
    pan_deg: int
    tilt_deg: int
    robot_pose_id: int
    range_resolution: float


@dataclass(frozen=True)
class GyroSample:
    t: float
    yaw_rate: float
    sigma: float


@dataclass(frozen=True)
class OdometerSample:
    """Cumulative travelled distance (m) and speed (m/s) from the wheel encoder."""

    t: float
    distance: float
    speed: float
    sigma: float


class FixStatus(IntEnum):
    """sensor_msgs/NavSatStatus values."""

    NO_FIX = -1
    FIX = 0
    SBAS_FIX = 1
    GBAS_FIX = 2


@dataclass(frozen=True)
class GnssFix:
    """A fix in WGS84 with its ENU covariance (m^2, row-major east-north-up)."""

    t: float
    latitude: float
    longitude: float
    altitude: float
    status: FixStatus
    covariance: tuple[float, ...] = field(default=(0.0,) * 9)


@dataclass(frozen=True)
class GnssPosition:
    """A GNSS antenna position in the local ENU frame (m) with its 2x2 covariance (m^2)."""

    t: float
    east: float
    north: float
    covariance: np.ndarray


@dataclass(frozen=True)
class GroundTruthPose:
    """True vehicle pose in the local ENU world frame, with body-frame velocities."""

    t: float
    x: float
    y: float
    yaw: float
    v: float = 0.0
    yaw_rate: float = 0.0


@dataclass
class SceneTruth:
    """Ground-truth landmarks (point features with an id) and wall segments [x0, y0, x1, y1]."""

    landmark_ids: np.ndarray
    landmark_xy: np.ndarray
    landmark_radius: np.ndarray
    landmark_kinds: list[str]
    walls: np.ndarray
    t: float = 0.0


@dataclass(frozen=True)
class RelativePose:
    """Pose of scan t1 in the frame of scan t0 (T_0^-1 T_1)."""

    t0: float
    t1: float
    dx: float
    dy: float
    dyaw: float
    covariance: np.ndarray
    quality: float
    valid: bool = True
    filled: bool = False  # interpolated by the post-processing over a pair the front-end flagged


@dataclass
class LandmarkObservations:
    """Trees seen in one scan, in the robot frame at scan time `t`.

    `bearing` (rad, counter-clockwise from x) and `range` (m) have shape [n]; `covariance` is
    [n, 2, 2] over (bearing, range).
    """

    t: float
    bearing: np.ndarray
    range: np.ndarray
    covariance: np.ndarray

    def __len__(self) -> int:
        return len(self.bearing)

    def xy(self) -> np.ndarray:
        """Observed tree centres [n, 2] in the robot frame."""
        r, b = self.range, self.bearing
        return np.column_stack([r * np.cos(b), r * np.sin(b)])


@dataclass(frozen=True)
class PoseEstimate:
    """A pose of the vehicle in the world frame with its 3x3 covariance over (x, y, yaw)."""

    t: float
    x: float
    y: float
    yaw: float
    covariance: np.ndarray


Record = (
    PolarScan | PhaserSweep | GyroSample | OdometerSample | GnssFix | GroundTruthPose | SceneTruth
)
