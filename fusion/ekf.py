"""EKF fallback: a pose from gyro, odometer, GNSS, radar and landmarks when the graph degrades.

Built on filterpy's `ExtendedKalmanFilter` (which takes no motion model: `predict_x` is overridden
and sets `self.F`; its `update` already uses the Joseph form, and a residual hook wraps angles).
`predict` and the update step do filterpy's arithmetic call for call, without its per-call
bookkeeping copies (the filter runs tens of thousands of steps per run): results are bit-identical.

State (6): [x, y, yaw, v, yaw_rate, gyro_bias], world frame ENU/REP-103, v along the body x axis.
Each radar clone held augments it by 3, the cloned pose [xc, yc, yawc].

Design choices
- Process model: constant speed and turn rate (midpoint integration, sub-stepped to at most
  `EkfParams.max_step`); white acceleration and yaw acceleration make v and yaw_rate random walks
  that step between prediction steps (see `process_noise`), with a random walk on the gyro bias
  and a small position noise for wheel slip / model error.
- Gyro and odometer are *measurements*, not control inputs: gyro z = yaw_rate + bias, odometer
  z = v (its speed field; the cumulative distance is not used). The state keeps v and yaw_rate, so
  the filter coasts on them through a gyro or odometer outage. The bias is only observable through
  yaw information (GNSS track, radar relative poses, landmarks), which splits yaw_rate from bias.
- Radar odometry (T_0^-1 T_1) uses stochastic cloning: `clone(t0)` copies the pose into the state
  with its full cross-covariance, `update_relative(rel)` applies h = T_clone0^-1 T_clone1 (or
  T_now) and re-clones at rel.t1 for the next pair. Scans arrive after their time, so a radar
  clock clones the pose at each expected scan time as the filter passes it (see `clone`).
- Every update is Mahalanobis-gated (chi-square at `gate_probability`); per sensor the filter counts
  accepted / rejected / skipped updates and keeps the last NIS and a bounded NIS history.
- Sensor faults that pass the per-update gate: GNSS fixes whose mean innovation over
  `gnss_bias_window` is beyond the gate share an offset the receiver does not report (multipath)
  and are held out until a window looks unbiased again (`_BiasMonitor`); the odometer's scale
  error is measured against each radar pair, and one that persists beyond the model's correlation
  time becomes the variance of its correlated error (`_check_slip`); one-way radar yaw
  innovations widen the gyro bias, or the turn rate when no gyro drives the heading
  (`_check_heading_run`). Without the gyro the yaw acceleration noise is that of a headland turn.
- Late measurements (t earlier than the filter time, within `max_lag`) are shifted to the filter
  time by the filter's own propagated motion since then (a dead-reckoned chain kept for `max_lag`
  seconds, unaffected by update jumps); older ones are skipped and counted.
- `seed(estimate)` replaces the pose and its covariance by the factor graph's estimate while
  keeping v, yaw_rate, bias and their conditional covariance given the pose (see `seed`).
"""

from __future__ import annotations

import functools
import math
from collections import Counter, deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from scipy import linalg
from scipy.stats import chi2

from radarslam.types import (
    GnssPosition,
    GyroSample,
    LandmarkObservations,
    OdometerSample,
    PoseEstimate,
    RelativePose,
    between,
    compose,
    inverse,
    wrap,
)

# state layout
IX, IY, IYAW, IV, IW, IB = range(6)
N_CORE = 6
N_POSE = 3
N_AUGMENTED = N_CORE + N_POSE  # with one clone
POSE = slice(0, N_POSE)
POSE_DOF = 3
MAX_MEASUREMENT_DIM = 3

# NIS records kept per sensor for a health monitor
NIS_HISTORY = 500
# a clone matches a relative pose when their start times agree to this (s)
CLONE_TIME_TOLERANCE = 1e-6
# The radar clock (see `clone`): a clone taken on it stands for a scan whose time is within this
# share of the scan period, the clock keeps cloning for this many periods after the latest scan,
# and no more than this many clones are held (the oldest goes).
CLOCK_TOLERANCE = 0.25
CLOCK_PERIODS = 3
MAX_CLONES = 4
# a span this close above a multiple of max_step takes no extra prediction step
STEP_ROUNDING = 1e-9
TWO_PI = 2.0 * math.pi
ODOMETER_INTERVAL = 0.02  # s: assumed before the second odometer sample (50 Hz)
MIN_ODOMETER_INTERVAL = 1e-3  # s: guards the variance against duplicate timestamps
ODOMETER_TRAVEL_SPAN = 10.0  # s of odometer travel kept to compare with radar pairs
MAX_ODOMETER_GAP = 0.5  # s: a longer silence restarts the travel record
# a sensor held out for a bias is readmitted on a consistent window this full (share of the span)
READMIT_SHARE = 0.5
# a bias is only suspected while most of the window's fixes pass the gate (see _gnss_biased)
MAX_GATED_SHARE = 0.6
READMIT_PROBABILITY = 0.95  # chi-square quantile the window's mean NIS must be below to clear
# a fix whose reported variance is this many times the receiver's nominal one is flagged by it
FLAGGED_VARIANCE_RATIO = 2.0
NOMINAL_VARIANCE_SPAN = 60.0  # s: the nominal variance is the smallest reported over this span
SLIP_SPAN_TOLERANCE = 0.1  # share of odometer_slip_persistence that pair timing may be off
SLIP_YAW_AGREEMENT = float(chi2.ppf(0.95, 1))  # a slip leaves the pair's yaw in its 95 % bounds
SHORT_SLIP_SIGMAS = 3.0  # a pair's odometer scale error beyond this many model sigmas may be a slip
MIN_PAIR_TRAVEL_SIGMAS = 10.0  # a radar pair measures the odometer scale once it moved this far


class Sensor(StrEnum):
    """Update sources, the keys of `FallbackEkf.stats` (SEED counts `seed` calls)."""

    GYRO = "gyro"
    ODOMETER = "odometer"
    GNSS = "gnss"
    RADAR = "radar"
    LANDMARK = "landmark"
    SEED = "seed"


class SkipReason(StrEnum):
    STALE = "stale"  # older than max_lag behind the filter time
    NO_CLONE = "no_clone"
    CLONE_MISMATCH = "clone_mismatch"  # rel.t0 differs from the held clone's time
    INVALID = "invalid"  # RelativePose.valid is False, or a non-finite input
    SINGULAR = "singular"  # innovation covariance not positive definite
    BIASED = "biased"  # GNSS fixes that share an offset the receiver does not report


@dataclass(frozen=True)
class EkfParams:
    """Noise densities are per sqrt(s) (continuous white noise); sigmas are 1-sigma."""

    accel_noise: float = 0.5  # m/s^2/sqrt(Hz) on dv/dt
    yaw_accel_noise: float = 0.05  # rad/s^2/sqrt(Hz) on d(yaw_rate)/dt while the gyro reports
    # Without the gyro nothing measures the rate, and a headland turn reaches ~0.5 rad/s within
    # about a second: at 0.05 the radar pairs of a turn were gated out and the heading was lost
    # (all_but_radar: NEES in bounds 88-91 % -> 92-95 %, ATE 0.94 -> 0.68 m).
    unmeasured_yaw_accel_noise: float = 0.3  # rad/s^2/sqrt(Hz), after gyro_silence s without it
    gyro_silence: float = 0.5  # s
    # rad/s/sqrt(s) on d(bias)/dt: the simulated gyro's (sim.sensors.GyroParams). At 1e-4 (5x
    # that) the heading sigma grows 5x faster while GNSS is out or held out, and the wider sigma
    # let a 3 m GNSS bias back in (everything_degraded seed 1: NEES in bounds 64 % at 1e-4,
    # 96 % at 2e-5; the other scenarios within 3 points either way).
    bias_random_walk: float = 2e-5
    # m/sqrt(s) on x and y (slip, model error). At 0.02, with the radar clock and the rates held
    # over a step, the filter was under-confident: on 55 orchard runs 3.9 % of the poses fell
    # below the NEES bounds; at 0.01 3.4 %, and no run was in bounds less than 90 % of the time.
    position_noise: float = 0.01
    # Wheel speed errors that do not average out (scale error, slip): a relative speed error this
    # large, correlated over odometer_error_time. Each sample's variance grows by
    # (sigma v)^2 * error_time / sample interval, so the information per second is the same at any
    # odometer rate. On 5-minute simulated orchards (1 % scale error, 20 % slip events) this took
    # the NEES inside its 95 % bounds from 63-65 % of the time to 97-98 %, and ATE 0.24 -> 0.12 m.
    odometer_scale_sigma: float = 0.03
    odometer_error_time: float = 2.0  # s
    # a scale error of one sign seen over this long by the radar is a slip beyond the model
    odometer_slip_persistence: float = 3.0  # s
    bias_step_run: int = 2  # radar yaw innovations beyond the gate, one way, that mean a step
    # GNSS fixes over this span whose mean innovation is beyond the gate share a bias (multipath)
    gnss_bias_window: float = 2.0  # s
    bias_step_sigma: float = 0.05  # rad/s: how far a gyro bias may have stepped
    initial_position_sigma: float = 10.0  # m
    initial_yaw_sigma: float = 0.2  # rad
    initial_speed_sigma: float = 2.0  # m/s
    initial_yaw_rate_sigma: float = 0.2  # rad/s
    initial_bias_sigma: float = 0.02  # rad/s
    gate_probability: float = 0.999
    max_step: float = 0.02  # s, longest single prediction step
    max_lag: float = 0.5  # s, late measurements older than this are skipped
    # after this many consecutive gate rejections of one sensor its next update is applied anyway
    # (a filter that lost track would otherwise lock itself out); None never forces
    relock_after: int | None = 50
    gnss_lever_arm: tuple[float, float] = (0.0, 0.0)  # antenna in the body frame (m)

    def initial_covariance(self) -> np.ndarray:
        sigmas = [
            self.initial_position_sigma,
            self.initial_position_sigma,
            self.initial_yaw_sigma,
            self.initial_speed_sigma,
            self.initial_yaw_rate_sigma,
            self.initial_bias_sigma,
        ]
        return np.diag(np.square(sigmas))


class NisRecord(NamedTuple):
    t: float
    nis: float
    dof: int
    accepted: bool


@dataclass
class SensorStats:
    """Counters and NIS of one update source (NIS is recorded for rejected updates too).

    `accepted` counts applied updates, `forced` the subset applied despite the gate (relock).
    """

    accepted: int = 0
    rejected: int = 0
    forced: int = 0
    consecutive_rejected: int = 0
    skipped: Counter[SkipReason] = field(default_factory=Counter)
    last_nis: float = math.nan
    history: deque[NisRecord] = field(default_factory=lambda: deque(maxlen=NIS_HISTORY))

    @property
    def n_skipped(self) -> int:
        return sum(self.skipped.values())


# ---------------------------------------------------------------------------------------------
# SE(2) helpers on (x, y, yaw) arrays


def _rot(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


def compose_jacobians(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jacobians of compose(a, b) with respect to a and to b."""
    c, s = math.cos(a[2]), math.sin(a[2])
    ja = np.eye(3)
    ja[0, 2] = -s * b[0] - c * b[1]
    ja[1, 2] = c * b[0] - s * b[1]
    jb = np.eye(3)
    jb[:2, :2] = [[c, -s], [s, c]]
    return ja, jb


# ---------------------------------------------------------------------------------------------
# process model


def motion_model(x: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Constant speed and turn rate over dt (midpoint heading): the new core state and its F."""
    px, py, yaw, v, w, bias = x[:N_CORE].tolist()
    heading = yaw + 0.5 * w * dt
    c, s = math.cos(heading), math.sin(heading)
    new = np.array([px + v * dt * c, py + v * dt * s, wrap(yaw + w * dt), v, w, bias])
    f = np.eye(N_CORE)
    f[IX, IYAW], f[IY, IYAW] = -v * dt * s, v * dt * c
    f[IX, IV], f[IY, IV] = dt * c, dt * s
    f[IX, IW], f[IY, IW] = -0.5 * v * dt * dt * s, 0.5 * v * dt * dt * c
    f[IYAW, IW] = dt
    return new, f


def process_noise(
    x: np.ndarray, dt: float, params: EkfParams, yaw_accel_noise: float | None = None
) -> np.ndarray:
    """Discrete Q over the core state for one step of dt.

    White acceleration drives v and white yaw acceleration the yaw rate as random walks that
    step at the end of each prediction step (q dt on v and on yaw_rate alone), plus a position
    noise on x, y and a random walk on the bias. yaw_accel_noise defaults to the params' one.

    The rates hold over a step because the gyro and the odometer report the rate for the
    interval that follows their sample (the zero-order hold robot integrators assume, and the
    simulator's). The continuous model's cross terms (q dt^2 / 2 between yaw and yaw rate) made
    every gyro innovation move the heading already integrated, as if the rate had changed within
    the last step: over a headland U-turn's ramp to 0.44 rad/s, half the ramp times the gyro
    interval, 2.2 mrad, 1.4 times the filter's heading sigma, undone at the ramp down (orchard
    runs, seeds 0-4: the poses above the NEES bounds 1.9 % -> 0.9 %).
    """
    q = np.zeros((N_CORE, N_CORE))
    yaw_accel = params.yaw_accel_noise if yaw_accel_noise is None else yaw_accel_noise
    q[IX, IX] = q[IY, IY] = params.position_noise**2 * dt
    q[IV, IV] = params.accel_noise**2 * dt
    q[IW, IW] = yaw_accel**2 * dt
    q[IB, IB] = params.bias_random_walk**2 * dt
    return q


# ---------------------------------------------------------------------------------------------
# measurement models (x is the full state, 6 or 9 long)


def gnss_h(x: np.ndarray, lever_arm: Sequence[float]) -> np.ndarray:
    """Antenna position in the world: vehicle position + R(yaw) lever_arm."""
    return x[:2] + _rot(float(x[IYAW])) @ np.asarray(lever_arm, dtype=float)


def gnss_jacobian(x: np.ndarray, lever_arm: Sequence[float]) -> np.ndarray:
    lx, ly = lever_arm
    c, s = math.cos(x[IYAW]), math.sin(x[IYAW])
    h = np.zeros((2, len(x)))
    h[0, IX] = h[1, IY] = 1.0
    h[0, IYAW], h[1, IYAW] = -s * lx - c * ly, c * lx - s * ly
    return h


def relative_pose_h(x: np.ndarray, start: int = N_CORE, end: int = 0) -> np.ndarray:
    """T_start^-1 T_end as (dx, dy, dyaw), for the poses at state indices start and end (by
    default the first clone and the current pose)."""
    return between(x[start : start + N_POSE], x[end : end + N_POSE])


def relative_pose_jacobian(x: np.ndarray, start: int = N_CORE, end: int = 0) -> np.ndarray:
    """d relative_pose_h / d x (3 x len(x))."""
    c, s = math.cos(x[start + 2]), math.sin(x[start + 2])
    rt = np.array([[c, s], [-s, c]])
    d = x[end : end + 2] - x[start : start + 2]
    h = np.zeros((3, len(x)))
    h[:2, end : end + 2] = rt
    h[:2, start : start + 2] = -rt
    h[:2, start + 2] = np.array([[-s, c], [-c, -s]]) @ d
    h[2, end + 2], h[2, start + 2] = 1.0, -1.0
    return h


def landmark_h(x: np.ndarray, landmark: np.ndarray) -> np.ndarray:
    """(bearing, range) of a world landmark seen from the vehicle pose."""
    d = landmark - x[:2]
    return np.array([wrap(math.atan2(d[1], d[0]) - x[IYAW]), math.hypot(d[0], d[1])])


def landmark_jacobians(x: np.ndarray, landmark: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """d landmark_h / d x (2 x len(x)) and d landmark_h / d landmark (2 x 2)."""
    dx, dy = landmark - x[:2]
    r2 = dx * dx + dy * dy
    r = math.sqrt(r2)
    h_l = np.array([[-dy / r2, dx / r2], [dx / r, dy / r]])
    h = np.zeros((2, len(x)))
    h[:, IX : IY + 1] = -h_l
    h[0, IYAW] = -1.0
    return h, h_l


def pose_nees(estimate: PoseEstimate, truth: Sequence[float]) -> float:
    """NEES of (x, y, yaw) against a true pose, yaw error wrapped."""
    e = np.array(
        [
            estimate.x - truth[0],
            estimate.y - truth[1],
            wrap(estimate.yaw - truth[2]),
        ]
    )
    return float(e @ np.linalg.solve(estimate.covariance, e))


@functools.cache
def _selector(dim: int, columns: tuple[int, ...]) -> np.ndarray:
    """A read-only 1 x dim measurement row summing the given state entries."""
    h = np.zeros((1, dim))
    h[0, list(columns)] = 1.0
    h.setflags(write=False)
    return h


@functools.cache
def _residual(angle_rows: tuple[int, ...]) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """A filterpy residual hook: z - h with the given rows wrapped to (-pi, pi]."""

    def residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
        y = np.asarray(z, dtype=float) - hx
        for row in angle_rows:
            y[row] = wrap(y[row])
        return y

    return residual


class _MotionChain:
    """The filter's own dead-reckoned motion (update jumps excluded) over the last `span` s."""

    def __init__(self, span: float) -> None:
        self.span = span
        self.t: deque[float] = deque()
        self.pose: deque[np.ndarray] = deque()

    def restart(self, t: float) -> None:
        self.t.clear()
        self.pose.clear()
        self.t.append(t)
        self.pose.append(np.zeros(3))

    def advance(self, t: float, step: np.ndarray) -> None:
        self.t.append(t)
        self.pose.append(compose(self.pose[-1], step))
        while len(self.t) > 2 and self.t[1] < t - self.span:
            self.t.popleft()
            self.pose.popleft()

    def at(self, t: float) -> np.ndarray | None:
        """Chain pose at time t (interpolated), None before the window."""
        if t >= self.t[-1]:
            return self.pose[-1]
        if t < self.t[0]:
            return None
        i = len(self.t) - 1
        while self.t[i - 1] > t:
            i -= 1
        t0, t1 = self.t[i - 1], self.t[i]
        a = (t - t0) / (t1 - t0)
        p0, p1 = self.pose[i - 1], self.pose[i]
        xy = (1.0 - a) * p0[:2] + a * p1[:2]
        return np.array([xy[0], xy[1], wrap(p0[2] + a * wrap(p1[2] - p0[2]))])

    def since(self, t: float) -> np.ndarray | None:
        """Motion from time t to the latest time, in the frame at t (None if t is too old)."""
        if t >= self.t[-1]:
            return np.zeros(3)
        then = self.at(t)
        return None if then is None else between(then, self.pose[-1])


class _BiasMonitor:
    """Recent innovations of a sensor: a bias that every single measurement passes the gate with.

    A consistent filter's innovations have zero mean. Over a short window the state error is
    nearly common to all of them while independent measurement noise averages down, so their mean
    has covariance H P H^T + mean(R) / n; a mean beyond the chi-square gate of that covariance is
    an offset the sensor does not report (GNSS multipath). The state changes the window's applied
    updates made are kept, so that the filter can own up to what the bias already moved.
    """

    def __init__(self, span: float) -> None:
        self.span = span
        self.suspect = False  # the sensor is held out until its window is consistent again
        self.flagged_onset = False  # the receiver flagged its fixes (a larger variance) at onset
        self._variances: deque[tuple[float, float]] = deque()
        self._innovations: deque[tuple[float, np.ndarray, np.ndarray]] = deque()
        self._corrections: deque[tuple[float, np.ndarray]] = deque()
        self._passed: deque[tuple[float, bool]] = deque()

    def __len__(self) -> int:
        return len(self._innovations)

    @property
    def extent(self) -> float:
        """Time from the oldest to the newest innovation held (s)."""
        return self._innovations[-1][0] - self._innovations[0][0] if self._innovations else 0.0

    def observe(self, t: float, y: np.ndarray, r: np.ndarray) -> None:
        self._innovations.append((t, y, r))
        _prune(self._innovations, t - self.span)

    def flagged(self, t: float, r: np.ndarray) -> bool:
        """Whether the receiver flags this fix: its reported variance is well above the smallest
        it reported over NOMINAL_VARIANCE_SPAN s before (a receiver sees part of a multipath).
        Fixes held out for a bias do not count, so a long bias never becomes nominal."""
        variance = float(np.trace(r))
        if not self.suspect or not self._variances:
            self._variances.append((t, variance))
            _prune(self._variances, t - NOMINAL_VARIANCE_SPAN)
        nominal = min(v for _, v in self._variances)
        return variance > FLAGGED_VARIANCE_RATIO * nominal

    def count(self, t: float, in_gate: bool) -> None:
        """Every measurement, whether it passed the per-update gate."""
        self._passed.append((t, in_gate))
        _prune(self._passed, t - self.span)

    @property
    def gated_share(self) -> float:
        """Share of the window's measurements that failed the per-update gate."""
        return sum(not ok for _, ok in self._passed) / max(len(self._passed), 1)

    def forget(self) -> None:
        """Drop the innovations (a reset or seed moved the state they were taken against); a
        sensor held out stays so until a new window clears it."""
        self._innovations.clear()
        self._corrections.clear()
        self._passed.clear()

    def applied(self, t: float, change: np.ndarray) -> None:
        self._corrections.append((t, change))
        _prune(self._corrections, t - self.span)

    def owed(self) -> np.ndarray:
        """Sum of the core state changes the window's applied updates made."""
        return sum((c for _, c in self._corrections), np.zeros(N_CORE))

    def mean_nis(self, hph: np.ndarray) -> float:
        """NIS of the window's mean innovation (hph: the state part H P H^T, taken as common)."""
        y = np.mean([y for _, y, _ in self._innovations], axis=0)
        r = np.mean([r for _, _, r in self._innovations], axis=0)
        return _nis(y, hph + r / len(self._innovations))


def _prune(items: deque, oldest: float) -> None:
    """Drop the leading (t, ...) entries older than `oldest`."""
    while items and items[0][0] < oldest:
        items.popleft()


class _OdometerTravel:
    """Distance the odometer says was driven (trapezoidal speed integral) over the last `span` s."""

    def __init__(self, span: float) -> None:
        self.span = span
        self._t: deque[float] = deque()
        self._distance: deque[float] = deque()
        self._speed = 0.0

    def add(self, t: float, speed: float) -> None:
        if self._t and 0.0 <= t - self._t[-1] <= MAX_ODOMETER_GAP:
            step = 0.5 * (self._speed + speed) * (t - self._t[-1])
            self._t.append(t)
            self._distance.append(self._distance[-1] + step)
        else:  # the first sample, or after a silence: what happened in the gap is unknown
            self._t.clear()
            self._distance.clear()
            self._t.append(t)
            self._distance.append(0.0)
        self._speed = speed
        while len(self._t) > 2 and self._t[0] < t - self.span:
            self._t.popleft()
            self._distance.popleft()

    def between(self, t0: float, t1: float) -> float | None:
        """Distance from t0 to t1; None unless the record covers both (the latest speed may
        carry it up to MAX_ODOMETER_GAP past the last sample)."""
        if not self._t or t0 < self._t[0] or t1 > self._t[-1] + MAX_ODOMETER_GAP:
            return None
        t, d = np.fromiter(self._t, float), np.fromiter(self._distance, float)
        end = float(np.interp(t1, t, d)) + self._speed * max(0.0, t1 - t[-1])
        return end - float(np.interp(t0, t, d))


@dataclass
class _Clone:
    t: float  # the scan time it stands for (its clock time until a scan claims it)
    offset: np.ndarray  # own motion from t to the filter time at which the pose was cloned
    taken: float  # that filter time


class FallbackEkf(ExtendedKalmanFilter):
    """Pose EKF over [x, y, yaw, v, yaw_rate, gyro_bias] with radar stochastic cloning.

    Feed time-ordered samples through the `process_*`, `clone`/`update_relative` and
    `update_landmarks` methods; each predicts up to the sample time and returns whether the update
    was applied. `pose()` gives the current estimate; `seed()` resets the pose from the graph.
    """

    def __init__(self, params: EkfParams | None = None) -> None:
        super().__init__(dim_x=N_CORE, dim_z=MAX_MEASUREMENT_DIM)
        self.params = params if params is not None else EkfParams()
        self.t: float | None = None
        self._odometer_t: float | None = None
        self._gyro_t: float | None = None  # the latest gyro sample's time
        # per motion sensor: the white-noise variance per second of what it drives
        self._white: dict[Sensor, float] = {}
        self._yaw_run: list[float] = []  # the latest gated-out radar yaw innovations (rad)
        self.bias_steps = 0
        self.turn_rate_steps = 0  # heading runs on radar alone (see _check_heading_run)
        self.gnss_biases = 0  # GNSS bias onsets seen (see _BiasMonitor)
        self.odometer_slips = 0  # onsets of odometer scale errors beyond its model
        self.short_slips = 0  # radar pairs let in by the travel of a short slip (_own_short_slip)
        self._gnss_bias = _BiasMonitor(self.params.gnss_bias_window)
        self._travel = _OdometerTravel(ODOMETER_TRAVEL_SPAN)
        self._odometer_scale_var = self.params.odometer_scale_sigma**2
        self._slipping = False
        self._scale_errors: deque[tuple[float, float, float, float]] = deque()  # t0, t1, e, var
        self.x = np.zeros(N_CORE)
        self.P = self.params.initial_covariance()
        self.stats: dict[Sensor, SensorStats] = {s: SensorStats() for s in Sensor}
        self._clones: list[_Clone] = []  # in state order
        self._period: float | None = None  # the radar's scan period, from its latest pair
        self._tick: float | None = None  # when the radar clock clones next
        self._last_scan: float | None = None
        self._chain = _MotionChain(self.params.max_lag)
        self._dt = 0.0
        self._gates: dict[int, float] = {}

    # --- state management --------------------------------------------------------------------

    def reset(self, t: float, x: np.ndarray, P: np.ndarray) -> None:
        """Set the core state (6) and covariance (6x6) at time t; drops any clone."""
        x = np.asarray(x, dtype=float).copy()
        P = np.asarray(P, dtype=float).copy()
        if x.shape != (N_CORE,) or P.shape != (N_CORE, N_CORE):
            raise ValueError(f"reset needs a {N_CORE}-state and its covariance")
        x[IYAW] = wrap(x[IYAW])
        self._set_dim(N_CORE)
        self.x, self.P = x, 0.5 * (P + P.T)
        self.t = float(t)
        self._clones.clear()
        self._tick = None
        self._chain.restart(t)
        self._gnss_bias.forget()

    def seed(self, estimate: PoseEstimate) -> bool:
        """Replace the pose and its covariance by an external estimate, keeping v, yaw_rate, bias.

        The pose error is mapped linearly e' = M e with M = chol(C) chol(P_pose)^-1, so the pose
        block becomes C exactly, the cross-covariances follow M and the covariance of v, yaw_rate
        and bias *given the pose* is unchanged (their learned correlation with yaw survives). A held
        clone moves rigidly with the pose (the clone-to-now relative pose and its covariance are
        kept). An estimate older than the filter time is carried forward by the filter's own motion
        since then; one older than max_lag is skipped. The first seed of an unstarted filter
        initialises it with the default covariance for v, yaw_rate and bias.
        """
        cov = np.asarray(estimate.covariance, dtype=float)
        target = np.array([estimate.x, estimate.y, estimate.yaw], dtype=float)
        stats = self.stats[Sensor.SEED]
        if cov.shape != (3, 3) or not (np.all(np.isfinite(cov)) and np.all(np.isfinite(target))):
            stats.skipped[SkipReason.INVALID] += 1
            return False
        if self.t is None:
            self._start(estimate.t)
        shifted = self._carry_forward(estimate.t, target, cov)
        if shifted is None:
            stats.skipped[SkipReason.STALE] += 1
            return False
        try:
            self._replace_pose(*shifted)
        except np.linalg.LinAlgError:
            stats.skipped[SkipReason.SINGULAR] += 1
            return False
        self._gnss_bias.forget()
        stats.accepted += 1
        return True

    def pose(self) -> PoseEstimate:
        """The current pose estimate (t is nan before the first sample)."""
        t = math.nan if self.t is None else self.t
        return PoseEstimate(
            t, float(self.x[IX]), float(self.x[IY]), float(self.x[IYAW]), self.P[POSE, POSE].copy()
        )

    def pose_at(self, t: float) -> PoseEstimate | None:
        """The pose at a recent past time t (within max_lag), from the filter's own motion since.

        The covariance is the current one (the uncertainty of the step back is not removed).
        """
        motion = self._chain.since(t) if self.t is not None else None
        if motion is None:
            return None
        back = compose(self.x[POSE], inverse(motion))
        return PoseEstimate(
            t, float(back[0]), float(back[1]), float(back[2]), self.P[POSE, POSE].copy()
        )

    def nees(self, truth: Sequence[float]) -> float:
        """NEES of the current pose against a true (x, y, yaw)."""
        return pose_nees(self.pose(), truth)

    @property
    def bias(self) -> float:
        return float(self.x[IB])

    @property
    def speed(self) -> float:
        return float(self.x[IV])

    @property
    def yaw_rate(self) -> float:
        return float(self.x[IW])

    @property
    def has_clone(self) -> bool:
        return bool(self._clones)

    # --- prediction ----------------------------------------------------------------------------

    def predict(self, dt: float) -> None:
        """One prediction step of dt seconds: filterpy's predict with this model's F and Q (the
        prior is kept by reference, not copied)."""
        self._dt = dt
        q = process_noise(self.x, dt, self.params, self._yaw_accel_noise())
        if self.dim_x != N_CORE:
            q, q[:N_CORE, :N_CORE] = np.zeros((self.dim_x, self.dim_x)), q
        self.Q = q
        before = self.x  # predict_x replaces the array, so this keeps the old pose
        self.predict_x()
        self.P = np.dot(self.F, self.P).dot(self.F.T) + self.Q
        self.x_prior, self.P_prior = self.x, self.P
        self.P = 0.5 * (self.P + self.P.T)
        if self.t is not None:
            self.t += dt
            self._chain.advance(self.t, between(before[POSE], self.x[POSE]))

    def _yaw_accel_noise(self) -> float:
        """The yaw acceleration noise: small while the gyro measures the rate (see EkfParams)."""
        p, t, heard = self.params, self.t, self._gyro_t
        if t is not None and heard is not None and t - heard <= p.gyro_silence:
            return p.yaw_accel_noise
        return p.unmeasured_yaw_accel_noise

    def predict_x(self, u: object = 0) -> None:
        """Propagate the core state by the constant speed/turn-rate model; the clone stays."""
        new, f_core = motion_model(self.x, self._dt)
        if self.dim_x == N_CORE:
            self.F, self.x = f_core, new
            return
        self.F = np.eye(self.dim_x)
        self.F[:N_CORE, :N_CORE] = f_core
        self.x = self.x.copy()
        self.x[:N_CORE] = new

    def predict_to(self, t: float) -> None:
        """Predict up to time t in steps of at most max_step (no-op if t is not ahead), cloning
        the pose on the radar clock's ticks on the way."""
        if self.t is None:
            self._start(t)
            return
        while (tick := self._due_tick(t)) is not None:
            self._predict_span(tick)
            self._augment(_Clone(tick, np.zeros(N_POSE), tick))
            self._tick = tick + self._period if self._period is not None else None
        self._predict_span(t)

    def _predict_span(self, t: float) -> None:
        assert self.t is not None
        span = t - self.t
        if span <= 0.0:
            return
        n = max(1, math.ceil(span / self.params.max_step - STEP_ROUNDING))
        for _ in range(n):
            self.predict(span / n)
        self.t = float(t)  # no accumulated rounding
        self._chain.t[-1] = t

    # --- sensors -------------------------------------------------------------------------------

    def process_gyro(self, sample: GyroSample) -> bool:
        """Gyro yaw rate: z = yaw_rate + bias."""
        if not self._advance(Sensor.GYRO, sample.t):
            return False
        h = _selector(self.dim_x, (IW, IB))
        z = np.array([sample.yaw_rate])
        r = np.array([[sample.sigma**2]])
        if self._gyro_t is not None and sample.t > self._gyro_t:
            self._white[Sensor.GYRO] = sample.sigma**2 * (sample.t - self._gyro_t)
        self._gyro_t = sample.t
        return self._gated_update(Sensor.GYRO, sample.t, z, h @ self.x, h, r)

    def process_odometer(self, sample: OdometerSample) -> bool:
        """Odometer speed: z = v."""
        if not self._advance(Sensor.ODOMETER, sample.t):
            return False
        h = _selector(self.dim_x, (IV,))
        z = np.array([sample.speed])
        r = np.array([[self._odometer_variance(sample)]])
        self._travel.add(sample.t, sample.speed)
        return self._gated_update(Sensor.ODOMETER, sample.t, z, h @ self.x, h, r)

    def _odometer_variance(self, sample: OdometerSample) -> float:
        """White noise plus the correlated scale error (its variance as last measured, see
        `_check_slip`), spread so that the information per second is the same at any rate."""
        interval = ODOMETER_INTERVAL if self._odometer_t is None else sample.t - self._odometer_t
        self._odometer_t = sample.t
        self._white[Sensor.ODOMETER] = sample.sigma**2 * max(interval, 0.0)
        correlated = self._odometer_scale_var * sample.speed**2 * self.params.odometer_error_time
        return sample.sigma**2 + correlated / max(interval, MIN_ODOMETER_INTERVAL)

    def process_gnss(self, fix: GnssPosition, lever_arm: Sequence[float] | None = None) -> bool:
        """GNSS antenna position in ENU; lever_arm (body frame) defaults to the params' one."""
        arm = self.params.gnss_lever_arm if lever_arm is None else tuple(lever_arm)
        if not self._advance(Sensor.GNSS, fix.t):
            return False
        motion = self._chain.since(fix.t)
        assert motion is not None  # _advance checked the lag
        then = compose(self.x[POSE], inverse(motion))
        hx = gnss_h(self.x, arm)
        z = np.array([fix.east, fix.north]) + hx - gnss_h(then, arm)
        h = gnss_jacobian(self.x, arm)
        r = np.asarray(fix.covariance, dtype=float)
        if self._gnss_biased(fix.t, z - hx, h, r):
            self._record_held_out(fix.t, z - hx, h @ self.P @ h.T + r)
            return False
        before = self.x[:N_CORE].copy()
        forced = self.stats[Sensor.GNSS].forced
        widens = not self._gnss_bias.suspect
        applied = self._gated_update(Sensor.GNSS, fix.t, z, hx, h, r, relock_widens=widens)
        if self.stats[Sensor.GNSS].forced > forced:
            # the innovations held were taken against the lost state
            self._gnss_bias.forget()
            self._gnss_bias.suspect = False
        elif applied:
            change = self.x[:N_CORE] - before
            change[IYAW] = wrap(change[IYAW])
            self._gnss_bias.applied(fix.t, change)
        return applied

    def _record_held_out(self, t: float, y: np.ndarray, s: np.ndarray) -> None:
        """A fix held out as biased is counted, and its NIS recorded like a rejected update's
        (the health monitor judges GNSS by these records)."""
        stats = self.stats[Sensor.GNSS]
        stats.skipped[SkipReason.BIASED] += 1
        stats.last_nis = _nis(y, s)
        stats.history.append(NisRecord(float(t), stats.last_nis, len(y), False))

    def _gnss_biased(self, t: float, y: np.ndarray, h: np.ndarray, r: np.ndarray) -> bool:
        """Whether the fixes of the last `gnss_bias_window` s that pass the gate share an offset
        (`_BiasMonitor`): GNSS is held out from its onset until the window's mean is consistent.

        At the onset the state changes that the window's applied fixes made are added to the
        core covariance: the filter owns up to how far the bias already pulled it.

        When the receiver flagged the onset (`_BiasMonitor.flagged`), its flag decides instead:
        flagged fixes stay out, the first unflagged one ends the hold-out. The window alone
        readmitted a long bias once the filter's sigma had grown to cover it, and then gated
        out the clean fixes after it (everything_degraded seed 7: NEES in bounds 53 % -> 94 %,
        EKF max error 2.7 -> 0.8 m)."""
        monitor = self._gnss_bias
        flagged = monitor.flagged(t, r)
        if monitor.suspect and monitor.flagged_onset:
            if flagged:
                return True  # the receiver still flags what the innovations showed biased
            # it flagged the biased fixes and no longer does: the bias has ended
            monitor.forget()
            monitor.suspect = False
        hph = h @ self.P @ h.T
        in_gate = _nis(y, hph + r) <= self._gate(len(y))
        monitor.count(t, in_gate)
        if not in_gate or monitor.gated_share > MAX_GATED_SHARE:
            # Gross outliers are the gate's to reject (and to relock after). When most fixes
            # fail the gate, the filter rather than a bias within the receiver's sigma is off.
            return False
        monitor.observe(t, y, r)
        if len(monitor) < 2:
            return monitor.suspect
        nis = monitor.mean_nis(hph)
        if monitor.suspect:
            # Cleared only by a window that looks unbiased (hysteresis: the onset needed the gate)
            # and holds enough fixes to average the noise away.
            cleared = nis <= chi2.ppf(READMIT_PROBABILITY, len(y)) and not flagged
            monitor.suspect = not (cleared and monitor.extent >= READMIT_SHARE * monitor.span)
            return monitor.suspect
        if nis <= self._gate(len(y)):
            return False
        owed = monitor.owed()
        self.P[:N_CORE, :N_CORE] += np.outer(owed, owed)
        monitor.suspect = True
        monitor.flagged_onset = flagged
        self.gnss_biases += 1
        return True

    def clone(self, t: float) -> bool:
        """Hold a clone of the pose at radar scan time t (dropping older clones).

        A scan is published when its revolution ends, after its time: cloning then is late, and
        the filter's own motion since t is not in P. So the filter keeps a radar clock, phased
        on the latest scan and ticking once per scan period, and clones the pose on each tick
        as its time passes it; a scan then claims the clone of its tick. Without a matching tick
        (the first scans, a changed period) the pose is cloned now and the pair shifted by the
        filter's own motion since t, its white noise added (see `_own_motion_noise`).
        """
        if self.t is None:
            self._start(t)
        self.predict_to(t)
        self._drop_clones_before(t)
        self._last_scan = t
        if self._claim(t) is None:
            offset = self._chain.since(t)
            if offset is None:
                self.stats[Sensor.RADAR].skipped[SkipReason.STALE] += 1
                self._schedule()
                return False
            assert self.t is not None
            self._augment(_Clone(t, offset, self.t))
        self._schedule()
        return True

    def update_relative(self, rel: RelativePose, reclone: bool = True) -> bool:
        """Radar odometry T_0^-1 T_1 against the clone of the scan at rel.t0, and the clone of
        the scan at rel.t1 or else the current pose; re-clones at rel.t1 for the next pair.

        Skipped (and counted) when no clone stands for rel.t0, rel is invalid or too old; gated
        like every update.
        """
        stats = self.stats[Sensor.RADAR]
        reason = self._relative_skip_reason(rel)
        if reason is SkipReason.STALE:
            stats.skipped[reason] += 1
            self._drop_clones_before(rel.t1)
            return False
        self.predict_to(rel.t1)
        if rel.valid and rel.t1 > rel.t0:
            self._period = rel.t1 - rel.t0
        applied = False
        if reason is not None:
            stats.skipped[reason] += 1
        else:
            applied = self._relative_update(rel)
        if reclone:
            self.clone(rel.t1)
        return applied

    def update_landmarks(
        self,
        obs: LandmarkObservations,
        landmark_xy: np.ndarray,
        landmark_cov: np.ndarray | None = None,
    ) -> int:
        """Bearing-range updates against known landmarks; row i of landmark_xy is matched to
        observation i (rows of NaN are unmatched). The landmark covariance [n, 2, 2] is propagated
        into R. Each observation is gated on its own; returns the number applied."""
        if len(obs) == 0 or not self._advance(Sensor.LANDMARK, obs.t):
            return 0
        motion = self._chain.since(obs.t)
        assert motion is not None
        landmark_xy = np.asarray(landmark_xy, dtype=float)
        applied = 0
        for i in range(len(obs)):
            if not np.all(np.isfinite(landmark_xy[i])):
                continue
            z = _shift_bearing_range(obs.bearing[i], obs.range[i], motion)
            lm_cov = None if landmark_cov is None else landmark_cov[i]
            applied += self._landmark_update(obs.t, z, obs.covariance[i], landmark_xy[i], lm_cov)
        return applied

    # --- internals -----------------------------------------------------------------------------

    def _start(self, t: float) -> None:
        self.t = float(t)
        self._chain.restart(t)

    def _set_dim(self, n: int) -> None:
        self.dim_x = n
        self._I = np.eye(n)
        self.F = np.eye(n)
        self.Q = np.zeros((n, n))

    @staticmethod
    def _block(i: int) -> int:
        """State index of clone i's pose."""
        return N_CORE + N_POSE * i

    def _augment(self, clone: _Clone) -> None:
        """Append a clone of the current pose, with its full cross-covariance."""
        if len(self._clones) >= MAX_CLONES:
            self._drop(min(range(len(self._clones)), key=lambda i: self._clones[i].t))
        n = self.dim_x
        j = np.zeros((n + N_POSE, n))
        j[:n, :n] = np.eye(n)
        j[n:, POSE] = np.eye(N_POSE)
        self.x = j @ self.x
        self.P = j @ self.P @ j.T
        self._set_dim(n + N_POSE)
        self._clones.append(clone)

    def _drop(self, i: int) -> None:
        keep = np.r_[0 : self._block(i), self._block(i + 1) : self.dim_x]
        self.x = self.x[keep]
        self.P = self.P[np.ix_(keep, keep)]
        self._set_dim(len(keep))
        del self._clones[i]

    def _drop_clones_before(self, t: float) -> None:
        """Drop the clones of scans before t (and clock ticks too early to stand for it)."""
        for i in reversed(range(len(self._clones))):
            if self._clones[i].t < t - self._tolerance():
                self._drop(i)

    def _tolerance(self) -> float:
        if self._period is None:
            return CLONE_TIME_TOLERANCE
        return max(CLONE_TIME_TOLERANCE, CLOCK_TOLERANCE * self._period)

    def _find(self, t: float, tolerance: float) -> int | None:
        near = [(abs(c.t - t), i) for i, c in enumerate(self._clones) if abs(c.t - t) <= tolerance]
        return min(near)[1] if near else None

    def _claim(self, t: float) -> int | None:
        """The clone standing for the scan at t, its time set to t and its offset to the own
        motion from t to when it was taken; None if there is none (or t is too old)."""
        i = self._find(t, self._tolerance())
        if i is None:
            return None
        clone = self._clones[i]
        if clone.t != t:
            then, taken = self._chain.at(t), self._chain.at(clone.taken)
            if then is None or taken is None:
                return None
            clone.t, clone.offset = t, between(then, taken)
        return i

    def _schedule(self) -> None:
        """Phase the radar clock on the latest scan: its first tick after the filter time."""
        if self._period is None or self._last_scan is None or self.t is None:
            self._tick = None
            return
        ahead = math.floor((self.t - self._last_scan) / self._period) + 1
        self._tick = self._last_scan + max(ahead, 1) * self._period

    def _due_tick(self, t: float) -> float | None:
        """The clock tick up to t, while the radar was heard within CLOCK_PERIODS periods."""
        tick, period, last = self._tick, self._period, self._last_scan
        if tick is None or period is None or last is None or self.t is None:
            return None
        if not self.t < tick <= t or tick > last + CLOCK_PERIODS * period:
            return None
        return tick

    def _advance(self, sensor: Sensor, t: float) -> bool:
        """Predict to t; False (and counted) when t is more than max_lag behind."""
        if self.t is None:
            self._start(t)
        assert self.t is not None
        if t < self.t - self.params.max_lag or self._chain.at(t) is None:
            self.stats[sensor].skipped[SkipReason.STALE] += 1
            return False
        self.predict_to(t)
        return True

    def _carry_forward(
        self, t: float, pose: np.ndarray, cov: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """A pose at time t moved to the filter time by the filter's own motion since t."""
        self.predict_to(t)
        motion = self._chain.since(t)
        if motion is None:
            return None
        ja, _ = compose_jacobians(pose, motion)
        return compose(pose, motion), ja @ cov @ ja.T

    def _replace_pose(self, pose: np.ndarray, cov: np.ndarray) -> None:
        old_pose = self.x[POSE].copy()
        m = np.linalg.cholesky(0.5 * (cov + cov.T)) @ np.linalg.inv(
            np.linalg.cholesky(self.P[POSE, POSE])
        )
        t = np.eye(self.dim_x)
        t[POSE, POSE] = m
        self.x = self.x.copy()
        self.x[POSE] = pose
        correction = compose(pose, inverse(old_pose))
        for k in range(len(self._clones)):
            clone = slice(self._block(k), self._block(k) + N_POSE)
            t[clone, POSE] = m - np.eye(N_POSE)
            self.x[clone] = compose(correction, self.x[clone])
        p = t @ self.P @ t.T
        p[POSE, POSE] = 0.5 * (cov + cov.T)
        self.P = 0.5 * (p + p.T)

    def _relative_skip_reason(self, rel: RelativePose) -> SkipReason | None:
        if not rel.valid or not np.all(np.isfinite([rel.dx, rel.dy, rel.dyaw])):
            return SkipReason.INVALID
        if self.t is not None and rel.t1 < self.t - self.params.max_lag:
            return SkipReason.STALE
        if not self._clones:
            return SkipReason.NO_CLONE
        if self._find(rel.t0, CLONE_TIME_TOLERANCE) is None:
            return SkipReason.CLONE_MISMATCH
        return None

    def _relative_update(self, rel: RelativePose) -> bool:
        """h = T_start^-1 T_end: the clone of rel.t0 against the clone of rel.t1 if the clock
        took one, else against the current pose; the pair is moved to when each was taken."""
        start = self._find(rel.t0, CLONE_TIME_TOLERANCE)
        assert start is not None
        end = self._claim(rel.t1)
        end = None if end == start else end
        motion = self._chain.since(rel.t1) if end is None else self._clones[end].offset
        if motion is None:
            self.stats[Sensor.RADAR].skipped[SkipReason.STALE] += 1
            return False
        z, r = _shift_relative(rel, self._clones[start].offset, motion)
        r = r + self._own_motion_noise(rel, start, end)
        scale = self._pair_scale_error(rel)
        self._check_slip(rel, scale)
        poses = (self._block(start), 0 if end is None else self._block(end))
        hx, h = relative_pose_h(self.x, *poses), relative_pose_jacobian(self.x, *poses)
        self._check_heading_run(z, hx, h, r, rel, poses)
        h = relative_pose_jacobian(self.x, *poses)  # after a heading run moved the state
        hx = relative_pose_h(self.x, *poses)
        self._own_short_slip(rel, scale, z, hx, h, r, poses)
        return self._gated_update(Sensor.RADAR, rel.t1, z, hx, h, r, angle_rows=(2,))

    def _own_motion_noise(self, rel: RelativePose, start: int, end: int | None) -> np.ndarray:
        """Covariance of the white noise in the filter's own motion over the parts of the pair's
        interval that lie outside the span between its two poses were taken.

        Moved to when its poses were taken, the pair is compared with the filter's own motion
        over its interval; a part of that motion before the start pose was taken (or after the
        end clone was) is common to both poses, so P does not hold its errors and the update
        would take them for errors between the poses. Only the gyro's and the odometer's white
        noise is counted: an error they keep over time (a bias, a scale) is the same in both.
        A scan is published when its revolution ends, half a revolution after its time; cloned
        then, half its pair's interval lay before the cloning, and the gyro's noise over it was
        as large as a refined K2Pi pair's yaw sigma (0.2 mrad a second). The radar clock's
        clones are taken on time, so this is 0 once it runs.
        """
        span = max(min(self._clones[start].taken, rel.t1) - rel.t0, 0.0)
        if end is not None:
            span += max(rel.t1 - self._clones[end].taken, 0.0)
        yaw = self._white_noise(Sensor.GYRO, rel.t1)
        travel = self._white_noise(Sensor.ODOMETER, rel.t1)
        return np.diag([travel, travel, yaw]) * span

    def _white_noise(self, sensor: Sensor, t: float) -> float:
        """The sensor's white-noise variance per second, 0 once it has been silent for longer than
        gyro_silence."""
        heard = self._gyro_t if sensor is Sensor.GYRO else self._odometer_t
        if heard is None or t - heard > self.params.gyro_silence:
            return 0.0
        return self._white.get(sensor, 0.0)

    def _check_heading_run(
        self,
        z: np.ndarray,
        hx: np.ndarray,
        h: np.ndarray,
        r: np.ndarray,
        rel: RelativePose,
        poses: tuple[int, int],
    ) -> None:
        """Radar yaw innovations beyond the gate, `bias_step_run` in a row and all one way: the
        heading turned in a way the filter does not model. Erratic radar outliers (a misjudged
        U-turn) change sign.

        With the gyro driving the heading over the pair this is a gyro bias step: the bias
        variance is widened so the filter follows it (its random walk would take hours). Without
        the gyro, the turn rate itself moved faster than its process noise allows (a headland
        turn on radar alone): its variance is widened by the rate the innovations imply.

        The heading turned before this pair is about the sum of the run's earlier innovations:
        the radar measured it, but the gate kept it out. The heading (the start clone's with every
        later pose's) is corrected by it, and its square goes into the variance of all, fully
        correlated, in case the run was radar error after all; no relative update takes that
        back, so the filter owns up to it until GNSS or landmarks fix the heading. This pair's
        own innovation widens the yaw from its end pose on only (its update then splits it with
        the bias).
        On everything_degraded (a 0.01 rad/s bias step with a 15 % wheel slip) with the radar's
        calibrated covariance, the earlier version (the whole sum as variance of the current yaw
        alone) kept a 4-6 mrad sigma on a 17-30 mrad heading error: NEES in bounds 33-45 %, now
        96-97 %."""
        y = wrap(float(z[2] - hx[2]))
        s = float(h[2] @ self.P @ h[2] + r[2, 2])
        if y * y <= self._gate(1) * s:
            self._yaw_run.clear()
            return
        self._yaw_run.append(y)
        run = self._yaw_run[-self.params.bias_step_run :]
        if len(run) < self.params.bias_step_run or len({v > 0 for v in run}) != 1:
            return
        if self._gyro_t is not None and self._gyro_t >= rel.t0:
            self.P[IB, IB] += self.params.bias_step_sigma**2
            self.bias_steps += 1
        else:
            rate = sum(run) / (len(run) * max(rel.t1 - rel.t0, self.params.max_step))
            self.P[IW, IW] += rate**2
            self.turn_rate_steps += 1
        past = sum(run[:-1])
        self._turn(poses[0], past, past**2)
        self._turn(poses[1], 0.0, run[-1] ** 2)  # this pair's own turn: from its end pose on
        self._yaw_run.clear()

    def _turn(self, pivot: int, angle: float, variance: float) -> None:
        """Turn the pose at state index `pivot` by `angle`, and every later pose (later clones,
        the current pose) rigidly about its position, so the motion since it, in its frame, is
        kept; add `variance` along that turn to the covariance."""
        centre = self.x[pivot : pivot + 2].copy()
        u = np.zeros(self.dim_x)
        u[pivot + 2] = 1.0
        self.x = self.x.copy()
        for i in self._later(pivot):
            d = self.x[i : i + 2] - centre
            u[i : i + 3] = -d[1], d[0], 1.0
            self.x[i : i + 2] = centre + _rot(angle) @ d
            self.x[i + 2] += angle
        self.x[pivot + 2] += angle
        self._normalise()
        self.P += variance * np.outer(u, u)

    def _later(self, pose: int) -> list[int]:
        """State indices of the poses taken after the one at index `pose`."""
        if pose == 0:
            return []
        taken = self._clones[(pose - N_CORE) // N_POSE].taken
        later = [j for j, clone in enumerate(self._clones) if clone.taken > taken]
        return [0, *(self._block(j) for j in later)]

    def _pair_scale_error(self, rel: RelativePose) -> _ScaleError | None:
        travel = self._travel.between(rel.t0, rel.t1)
        return None if travel is None else _scale_error(rel, travel)

    def _check_slip(self, rel: RelativePose, measured: _ScaleError | None) -> None:
        """Measure the odometer's scale error against the radar pair (travel / arc - 1).

        An error that keeps one sign over `odometer_slip_persistence` s, longer than the model's
        correlation time, is a slip the model does not cover: its square (less the radar's
        share, the smallest over those pairs) becomes the variance of the odometer's correlated
        error, so the slipping wheel gives way to the radar instead of locking it out. It falls
        back once a pair agrees. Shorter slips are left to the model (inflating after them only
        de-weighted a wheel that already gripped again, and cost accuracy). The distance run
        before the slip is established is not added to P: on the orchard runs that let biased
        GNSS back in (everything_degraded NEES in bounds 94 % -> 44 %); GNSS corrects it."""
        if measured is None:
            return
        errors = self._scale_errors
        errors.append((rel.t0, rel.t1, measured.error, measured.variance))
        span = self.params.odometer_slip_persistence
        _prune(errors, rel.t1 - (1.0 + SLIP_SPAN_TOLERANCE) * span)
        covered = sum(t1 - t0 for t0, t1, _, _ in errors)
        one_way = len({e > 0.0 for _, _, e, _ in errors}) == 1
        excess = min(e * e - var for _, _, e, var in errors)
        nominal = self.params.odometer_scale_sigma**2
        # Coverage is needed to establish a slip, not to keep one: after a gap in the radar
        # evidence (a turn's weak pairs) the window is short, and reading that as grip trusted a
        # wheel still reading 30 % long through the turn (wheel_slip NEES in bounds 81 %).
        established = self._slipping or covered >= (1.0 - SLIP_SPAN_TOLERANCE) * span
        slipping = one_way and established and excess > nominal
        if slipping and not self._slipping:
            self.odometer_slips += 1
        self._slipping = slipping
        self._odometer_scale_var = excess if slipping else nominal

    def _own_short_slip(
        self,
        rel: RelativePose,
        measured: _ScaleError | None,
        z: np.ndarray,
        hx: np.ndarray,
        h: np.ndarray,
        r: np.ndarray,
        poses: tuple[int, int],
    ) -> None:
        """Widen P by the travel a short wheel slip added over the pair, if that alone takes
        the pair inside its gate.

        A slip shorter than `odometer_slip_persistence` is left to the odometer's correlated
        error model, which a 20 % slip over a second far exceeds: the radar pair that exposes
        it was gated out, and without GNSS the slipped travel stayed in the position with a P
        that did not hold it (gnss_outage_120s seed 8: 0.4 m along the row, NEES in bounds
        76 %). The pair's end pose and every later one move along the direction of travel by
        the excess; with it in P the pair is applied and the covariance owns the jump. A pair
        whose yaw disagrees too shows more than a slip and is left to the gate (let in during a
        gyro bias step, everything_degraded seed 5 fell from 93 % to 86 %).
        """
        limit = SHORT_SLIP_SIGMAS * self.params.odometer_scale_sigma
        if measured is None or abs(measured.error) <= limit:
            return
        y, gate = _residual((2,))(z, hx), self._gate(len(z))
        s = h @ self.P @ h.T + r
        if _nis(y, s) <= gate or y[2] ** 2 > SLIP_YAW_AGREEMENT * s[2, 2]:
            return
        start, end = poses
        heading = self.x[start + 2] + 0.5 * rel.dyaw
        along = np.zeros(self.dim_x)
        for i in [end, *self._later(end)]:
            along[i : i + 2] = math.cos(heading), math.sin(heading)
        excess = measured.arc * measured.error  # the travel beyond the radar's arc
        widened = self.P + excess * excess * np.outer(along, along)
        if _nis(y, h @ widened @ h.T + r) <= gate:
            self.P = widened
            self.short_slips += 1

    def _landmark_update(
        self,
        t: float,
        z: np.ndarray,
        cov: np.ndarray,
        landmark: np.ndarray,
        landmark_cov: np.ndarray | None,
    ) -> bool:
        h, h_l = landmark_jacobians(self.x, landmark)
        r = np.asarray(cov, dtype=float)
        if landmark_cov is not None:
            r = r + h_l @ landmark_cov @ h_l.T
        hx = landmark_h(self.x, landmark)
        return self._gated_update(Sensor.LANDMARK, t, z, hx, h, r, angle_rows=(0,))

    def _gate(self, dof: int) -> float:
        if dof not in self._gates:
            self._gates[dof] = float(chi2.ppf(self.params.gate_probability, dof))
        return self._gates[dof]

    def _passes_gate(self, stats: SensorStats, nis: float, dof: int) -> bool:
        """The chi-square gate, with relock after too many consecutive rejections."""
        if nis <= self._gate(dof):
            stats.consecutive_rejected = 0
            return True
        relock = self.params.relock_after
        if relock is not None and stats.consecutive_rejected >= relock:
            stats.consecutive_rejected = 0
            stats.forced += 1
            return True
        stats.consecutive_rejected += 1
        stats.rejected += 1
        return False

    def _gated_update(
        self,
        sensor: Sensor,
        t: float,
        z: np.ndarray,
        hx: np.ndarray,
        h: np.ndarray,
        r: np.ndarray,
        angle_rows: tuple[int, ...] = (),
        relock_widens: bool = False,
    ) -> bool:
        """Chi-square gate, then filterpy's (Joseph-form) update; records the NIS at time t.

        With `relock_widens` a relock takes the filter, not the sensor, to be lost: the
        covariance is first widened by the innovation (mapped to the state), so that the forced
        update moves the state onto the measurement and the covariance owns the jump."""
        stats = self.stats[sensor]
        residual = _residual(angle_rows)
        y = residual(z, hx)
        nis = _nis(y, h @ self.P @ h.T + r)
        if not (math.isfinite(nis) and nis >= 0.0):
            stats.skipped[SkipReason.SINGULAR] += 1
            return False
        accepted = self._passes_gate(stats, nis, len(z))
        stats.last_nis = nis
        stats.history.append(NisRecord(float(t), nis, len(z), accepted))
        if not accepted:
            return False
        if relock_widens and nis > self._gate(len(z)):
            jump = np.linalg.pinv(h) @ y
            self.P = self.P + np.outer(jump, jump)
        self._update(z, hx, h, r, residual)
        self._normalise()
        stats.accepted += 1
        return True

    def _update(
        self,
        z: np.ndarray,
        hx: np.ndarray,
        h: np.ndarray,
        r: np.ndarray,
        residual: Callable[[np.ndarray, np.ndarray], np.ndarray],
    ) -> None:
        """filterpy's EKF update (Joseph form) for a Jacobian h and prediction hx, operation for
        operation, without its argument handling and copies (the posterior is a reference)."""
        pht = np.dot(self.P, h.T)
        self.S = np.dot(h, pht) + r
        self.SI = np.array([[1.0 / self.S[0, 0]]]) if len(z) == 1 else linalg.inv(self.S)
        self.K = pht.dot(self.SI)
        self.y = residual(z, hx)
        self.x = self.x + np.dot(self.K, self.y)
        i_kh = self._I - np.dot(self.K, h)
        self.P = np.dot(i_kh, self.P).dot(i_kh.T) + np.dot(self.K, r).dot(self.K.T)
        self.z, self.x_post, self.P_post = z, self.x, self.P
        self._log_likelihood = self._likelihood = self._mahalanobis = None

    def _normalise(self) -> None:
        """Wrap yaw (and the clones' yaws) and keep P symmetric."""
        self.x[IYAW] = wrap(self.x[IYAW])
        for k in range(len(self._clones)):
            self.x[self._block(k) + 2] = wrap(self.x[self._block(k) + 2])
        self.P = 0.5 * (self.P + self.P.T)


def _nis(y: np.ndarray, s: np.ndarray) -> float:
    """y^T S^-1 y (nan when S is singular)."""
    if len(y) == 1:
        return float(y[0] * y[0] / s[0, 0]) if s[0, 0] > 0.0 else math.nan
    try:
        return float(y @ np.linalg.solve(s, y))
    except np.linalg.LinAlgError:
        return math.nan


def _shift_relative(
    rel: RelativePose, clone_offset: np.ndarray, motion: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Measurement T(t0)^-1 T(t1) moved to clone time and filter time: a^-1 ∘ z ∘ b.

    a is the own motion from t0 to the cloning time, b from t1 to now; the covariance follows.
    """
    z = np.array([rel.dx, rel.dy, rel.dyaw], dtype=float)
    a_inv = inverse(clone_offset)
    left = compose(a_inv, z)
    _, j_z = compose_jacobians(a_inv, z)
    j_left, _ = compose_jacobians(left, motion)
    j = j_left @ j_z
    return compose(left, motion), j @ np.asarray(rel.covariance, dtype=float) @ j.T


class _ScaleError(NamedTuple):
    error: float  # odometer travel over the radar pair's arc, less one
    variance: float  # of `error`, from the radar's translation covariance
    arc: float  # m, the radar pair's


def _scale_error(rel: RelativePose, travel: float) -> _ScaleError | None:
    """The odometer's scale error over a radar pair; None while the pair is too short to
    tell."""
    chord = math.hypot(rel.dx, rel.dy)
    u = np.array([rel.dx, rel.dy]) / max(chord, 1e-12)
    chord_var = float(u @ np.asarray(rel.covariance, dtype=float)[:2, :2] @ u)
    if chord * chord < MIN_PAIR_TRAVEL_SIGMAS**2 * chord_var or chord == 0.0:
        return None
    arc = chord * _arc_per_chord(rel.dyaw)
    return _ScaleError(travel / arc - 1.0, chord_var / (chord * chord), arc)


def _arc_per_chord(turn: float) -> float:
    """Arc length over chord length of a circular arc turning by `turn` rad."""
    half = 0.5 * abs(turn)
    return half / math.sin(half) if half > 1e-6 else 1.0


def _shift_bearing_range(bearing: float, rng: float, motion: np.ndarray) -> np.ndarray:
    """A bearing-range seen at t moved into the body frame at the filter time."""
    if not np.any(motion):
        return np.array([bearing, rng])
    point = np.array([rng * math.cos(bearing), rng * math.sin(bearing)])
    local = _rot(float(motion[2])).T @ (point - motion[:2])
    return np.array([math.atan2(local[1], local[0]), math.hypot(local[0], local[1])])
