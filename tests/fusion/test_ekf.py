"""EKF fallback on simulated drives: constant speed and turn rate, biased gyro, GNSS, radar."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.ekf import (
    IB,
    IV,
    IW,
    IYAW,
    MAX_ODOMETER_GAP,
    N_AUGMENTED,
    N_CORE,
    EkfParams,
    FallbackEkf,
    Sensor,
    SkipReason,
    _arc_per_chord,
    _OdometerTravel,
    between,
    gnss_h,
    gnss_jacobian,
    landmark_h,
    landmark_jacobians,
    motion_model,
    process_noise,
    relative_pose_h,
    relative_pose_jacobian,
)
from radarslam.types import (
    GnssPosition,
    GyroSample,
    LandmarkObservations,
    OdometerSample,
    PoseEstimate,
    RelativePose,
    wrap_angle,
)

SPEED = 5.0
TURN_RATE = 0.1
GYRO_BIAS = 0.01
GYRO_SIGMA = 0.005
GYRO_DT = 0.01
ODOMETER_SIGMA = 0.05
ODOMETER_DT = 0.02
GNSS_SIGMA = 1.0
GNSS_DT = 1.0
RADAR_DT = 0.25
RADAR_SIGMAS = (0.02, 0.02, 0.001)
DURATION = 60.0
CHECK_DT = 0.1
# initial estimate spread: position, yaw, speed, yaw rate, bias
INITIAL_SIGMAS = (1.0, 1.0, 0.05, 0.5, 0.05, 0.02)
# without GNSS an initial heading error is never corrected: start with a well-known pose
KNOWN_POSE_SIGMAS = (0.1, 0.1, 0.002, 0.5, 0.05, 0.02)


@dataclass(frozen=True)
class Drive:
    yaw_rate: float
    yaw0: float = 0.0

    def pose(self, t: float) -> np.ndarray:
        """Exact constant speed / turn rate trajectory from the origin."""
        w, y0 = self.yaw_rate, self.yaw0
        if w == 0.0:
            return np.array([SPEED * t * math.cos(y0), SPEED * t * math.sin(y0), y0])
        yaw = y0 + w * t
        x = SPEED / w * (math.sin(yaw) - math.sin(y0))
        y = -SPEED / w * (math.cos(yaw) - math.cos(y0))
        return np.array([x, y, wrap_angle(yaw)])


def _times(dt: float, duration: float) -> np.ndarray:
    return dt * np.arange(1, round(duration / dt) + 1)


@functools.cache
def sensor_events(
    drive: Drive, seed: int, duration: float = DURATION, gnss: bool = True, radar: bool = False
) -> tuple[tuple[float, int, object], ...]:
    """Time-ordered (t, order, sample); a radar scan is ("clone", t) first, then RelativePose."""
    rng = np.random.default_rng(seed)
    events: list[tuple[float, int, object]] = []
    for t in _times(GYRO_DT, duration):
        z = drive.yaw_rate + GYRO_BIAS + rng.normal(0.0, GYRO_SIGMA)
        events.append((t, 0, GyroSample(t, z, GYRO_SIGMA)))
    for t in _times(ODOMETER_DT, duration):
        z = SPEED + rng.normal(0.0, ODOMETER_SIGMA)
        events.append((t, 1, OdometerSample(t, SPEED * t, z, ODOMETER_SIGMA)))
    if gnss:
        for t in _times(GNSS_DT, duration):
            xy = drive.pose(t)[:2] + rng.normal(0.0, GNSS_SIGMA, 2)
            events.append((t, 2, GnssPosition(t, xy[0], xy[1], GNSS_SIGMA**2 * np.eye(2))))
    if radar:
        events.append((0.0, 3, ("clone", 0.0)))
        for t in _times(RADAR_DT, duration):
            t0 = t - RADAR_DT
            d = between(drive.pose(t0), drive.pose(t)) + rng.normal(0.0, RADAR_SIGMAS)
            cov = np.diag(np.square(RADAR_SIGMAS))
            events.append((t, 3, RelativePose(t0, t, d[0], d[1], d[2], cov, 1.0)))
    events.sort(key=lambda e: (e[0], e[1]))
    return tuple(events)


def start_filter(
    drive: Drive, seed: int, initial_sigmas: tuple[float, ...] = INITIAL_SIGMAS
) -> FallbackEkf:
    """A filter whose initial error is drawn from its initial covariance."""
    rng = np.random.default_rng(seed + 1000)
    truth = np.concatenate([drive.pose(0.0), [SPEED, drive.yaw_rate, GYRO_BIAS]])
    sigmas = np.array(initial_sigmas)
    ekf = FallbackEkf()
    ekf.reset(0.0, truth + sigmas * rng.normal(size=N_CORE), np.diag(sigmas**2))
    return ekf


def feed(ekf: FallbackEkf, event: object) -> None:
    match event:
        case GyroSample():
            ekf.process_gyro(event)
        case OdometerSample():
            ekf.process_odometer(event)
        case GnssPosition():
            ekf.process_gnss(event)
        case RelativePose():
            ekf.update_relative(event)
        case ("clone", t):
            ekf.clone(t)


def run(
    ekf: FallbackEkf, drive: Drive, events: tuple[tuple[float, int, object], ...]
) -> tuple[np.ndarray, np.ndarray]:
    """Feed every event; NEES and position error every CHECK_DT seconds."""
    nees, errors = [], []
    next_check = CHECK_DT
    for t, _, event in events:
        feed(ekf, event)
        if t >= next_check - 1e-9:
            truth = drive.pose(t)
            nees.append(ekf.nees(truth))
            errors.append(math.hypot(ekf.x[0] - truth[0], ekf.x[1] - truth[1]))
            next_check += CHECK_DT
    return np.array(nees), np.array(errors)


def numerical_jacobian(f, x: np.ndarray, angle_rows=(), eps: float = 1e-6) -> np.ndarray:
    cols = []
    for i in range(len(x)):
        step = np.zeros(len(x))
        step[i] = eps
        d = f(x + step) - f(x - step)
        for row in angle_rows:
            d[row] = wrap_angle(d[row])
        cols.append(d / (2.0 * eps))
    return np.column_stack(cols)


# --- Jacobians ----------------------------------------------------------------------------------


def test_motion_model_jacobian_matches_numerical_differentiation():
    x = np.array([3.0, -2.0, 3.1, 4.0, 0.3, 0.01])
    _, f = motion_model(x, 0.05)
    numeric = numerical_jacobian(lambda s: motion_model(s, 0.05)[0], x, angle_rows=(IYAW,))
    np.testing.assert_allclose(f, numeric, atol=1e-7)


@pytest.mark.parametrize("yaws", [(0.3, 1.2), (3.1, -3.1), (-3.13, 3.12)])
def test_relative_pose_jacobian_matches_numerical_differentiation(yaws):
    rng = np.random.default_rng(5)
    x = np.zeros(N_AUGMENTED)
    x[:2], x[6:8] = rng.normal(0.0, 10.0, 2), rng.normal(0.0, 10.0, 2)
    x[IYAW], x[8] = yaws
    x[IV : IB + 1] = [5.0, 0.1, 0.01]
    numeric = numerical_jacobian(relative_pose_h, x, angle_rows=(2,))
    np.testing.assert_allclose(relative_pose_jacobian(x), numeric, atol=1e-7)
    # and h itself is the pose of the current in the clone frame
    current = np.array([*x[:2], x[IYAW]])
    clone = x[6:9]
    back = (
        clone[:2]
        + np.array(
            [[math.cos(clone[2]), -math.sin(clone[2])], [math.sin(clone[2]), math.cos(clone[2])]]
        )
        @ relative_pose_h(x)[:2]
    )
    np.testing.assert_allclose(back, current[:2], atol=1e-12)
    assert relative_pose_h(x)[2] == pytest.approx(wrap_angle(yaws[0] - yaws[1]))


def test_gnss_and_landmark_jacobians_match_numerical_differentiation():
    x = np.array([3.0, -2.0, 2.5, 4.0, 0.3, 0.01])
    arm = (1.5, -0.4)
    numeric = numerical_jacobian(lambda s: gnss_h(s, arm), x)
    np.testing.assert_allclose(gnss_jacobian(x, arm), numeric, atol=1e-7)
    landmark = np.array([-4.0, 6.0])
    h, h_l = landmark_jacobians(x, landmark)
    np.testing.assert_allclose(
        h, numerical_jacobian(lambda s: landmark_h(s, landmark), x, (0,)), atol=1e-7
    )
    np.testing.assert_allclose(
        h_l, numerical_jacobian(lambda m: landmark_h(x, m), landmark, (0,)), atol=1e-7
    )


# --- estimation on simulated drives ---------------------------------------------------------------


@pytest.mark.parametrize("yaw_rate", [0.0, TURN_RATE], ids=["straight", "turning"])
def test_bias_and_position_converge_with_gnss(yaw_rate):
    drive = Drive(yaw_rate)
    ekf = start_filter(drive, seed=1)
    _, errors = run(ekf, drive, sensor_events(drive, 1))
    assert ekf.bias == pytest.approx(GYRO_BIAS, abs=0.003)
    assert ekf.yaw_rate == pytest.approx(yaw_rate, abs=0.01)
    assert ekf.speed == pytest.approx(SPEED, abs=0.15)
    last_30s = errors[-round(30.0 / CHECK_DT) :]
    assert np.sqrt(np.mean(last_30s**2)) < 1.0
    assert errors.max(initial=0.0) < 2.0
    assert ekf.stats[Sensor.GNSS].accepted == 60
    assert ekf.stats[Sensor.GNSS].rejected == 0


def test_nees_within_chi_square_bounds_over_seeds():
    """Single-run NEES of every 0.1 s step, pooled over seeds, against the 3-dof 95 % interval.

    Errors are correlated over seconds, so a few short runs pin the fraction down better than
    one long run; a consistent filter gives ~0.95 here.
    """
    drive = Drive(TURN_RATE)
    nees, gnss_nis = [], []
    for seed in range(10):
        ekf = start_filter(drive, seed)
        nees.append(run(ekf, drive, sensor_events(drive, seed, 10.0))[0])
        gnss_nis += [r.nis for r in ekf.stats[Sensor.GNSS].history]
    pooled = np.concatenate(nees)
    lo, hi = chi2.ppf([0.025, 0.975], 3)
    assert np.mean((pooled >= lo) & (pooled <= hi)) >= 0.9
    assert 1.8 < np.mean(pooled) < 4.5
    assert np.mean(gnss_nis) == pytest.approx(2.0, abs=0.6)


def test_gnss_jump_is_gated_and_counted():
    drive = Drive(TURN_RATE)
    ekf = start_filter(drive, seed=2)
    run(ekf, drive, sensor_events(drive, 2, 30.0))
    before = ekf.x.copy()
    truth = drive.pose(30.0)
    jump = GnssPosition(30.0, truth[0] + 30.0, truth[1], GNSS_SIGMA**2 * np.eye(2))
    assert not ekf.process_gnss(jump)
    stats = ekf.stats[Sensor.GNSS]
    assert stats.rejected == 1
    assert stats.last_nis > chi2.ppf(0.999, 2)
    assert stats.history[-1].accepted is False
    np.testing.assert_array_equal(ekf.x, before)
    good = GnssPosition(30.5, *drive.pose(30.5)[:2], GNSS_SIGMA**2 * np.eye(2))
    assert ekf.process_gnss(good)
    assert stats.rejected == 1
    assert stats.last_nis < chi2.ppf(0.99, 2)


def test_radar_cloning_estimates_bias_and_reduces_drift_without_gnss():
    drive = Drive(TURN_RATE)
    final_errors = {}
    for radar in (False, True):
        ekf = start_filter(drive, seed=3, initial_sigmas=KNOWN_POSE_SIGMAS)
        _, errors = run(ekf, drive, sensor_events(drive, 3, 40.0, gnss=False, radar=radar))
        final_errors[radar] = errors[-1]
        if radar:
            assert ekf.bias == pytest.approx(GYRO_BIAS, abs=0.001)
            assert ekf.stats[Sensor.RADAR].accepted == round(40.0 / RADAR_DT)
            assert ekf.stats[Sensor.RADAR].n_skipped == 0
            assert ekf.has_clone and ekf.dim_x == N_AUGMENTED
    assert final_errors[True] < 3.0
    assert final_errors[True] < 0.2 * final_errors[False]


def straight_filter(yaw: float = 0.0) -> FallbackEkf:
    """On a straight line at 5 m/s from the origin, moderately certain."""
    ekf = FallbackEkf()
    ekf.reset(
        0.0,
        np.array([0.0, 0.0, yaw, SPEED, 0.0, 0.0]),
        np.diag([1e-2, 1e-2, 1e-2, 0.1, 1e-2, 1e-4]),
    )
    return ekf


def test_relative_pose_needs_the_matching_clone():
    ekf = straight_filter()
    rel = RelativePose(0.0, 0.25, SPEED * 0.25, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-6]), 1.0)
    assert not ekf.update_relative(rel)  # no clone yet: re-clones at 0.25
    assert ekf.has_clone
    stale_start = RelativePose(0.3, 0.5, 1.0, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-6]), 1.0)
    assert not ekf.update_relative(stale_start)
    invalid = RelativePose(0.5, 0.75, 1.0, 0.0, 0.0, np.eye(3), 0.0, valid=False)
    assert not ekf.update_relative(invalid)
    good = RelativePose(0.75, 1.0, SPEED * 0.25, 0.0, 0.0, np.diag([1e-4, 1e-4, 1e-6]), 1.0)
    assert ekf.update_relative(good)
    skipped = ekf.stats[Sensor.RADAR].skipped
    assert skipped == {
        SkipReason.NO_CLONE: 1,
        SkipReason.CLONE_MISMATCH: 1,
        SkipReason.INVALID: 1,
    }
    assert ekf.stats[Sensor.RADAR].accepted == 1


def test_relative_update_corrects_speed_and_yaw_rate():
    ekf = straight_filter()
    ekf.clone(0.0)
    # truly 10 % faster and turning at 0.2 rad/s over 0.5 s
    dyaw = 0.2 * 0.5
    d = 1.1 * SPEED * 0.5
    rel = RelativePose(
        0.0,
        0.5,
        d * math.cos(dyaw / 2),
        d * math.sin(dyaw / 2),
        dyaw,
        np.diag([1e-6, 1e-6, 1e-8]),
        1.0,
    )
    v0 = ekf.speed
    assert ekf.update_relative(rel)
    assert ekf.yaw_rate > 0.1
    assert ekf.speed > v0 + 0.2
    assert ekf.x[IYAW] == pytest.approx(dyaw, abs=2e-3)
    # the new clone sits on the updated pose and is fully correlated with it
    np.testing.assert_array_equal(ekf.x[6:9], ekf.x[:3])
    np.testing.assert_allclose(ekf.P[6:9, 6:9], ekf.P[:3, :3])
    np.testing.assert_allclose(ekf.P[:3, 6:9], ekf.P[:3, :3])


def test_yaw_wraps_across_pi_in_relative_and_landmark_updates():
    ekf = straight_filter(yaw=math.pi - 0.01)
    ekf.clone(0.0)
    # true heading change +0.03 rad: ends at -pi + 0.02
    dyaw, d = 0.03, SPEED * 0.2
    rel = RelativePose(
        0.0,
        0.2,
        d * math.cos(dyaw / 2),
        d * math.sin(dyaw / 2),
        dyaw,
        np.diag([1e-6, 1e-6, 1e-8]),
        1.0,
    )
    assert ekf.update_relative(rel)
    assert -math.pi < ekf.x[IYAW] <= math.pi
    assert wrap_angle(ekf.x[IYAW] - (-math.pi + 0.02)) == pytest.approx(0.0, abs=1e-3)
    assert ekf.stats[Sensor.RADAR].last_nis < 20.0

    # a landmark behind the car: measured and predicted bearings straddle the +-pi cut
    lm = straight_filter(yaw=math.pi - 0.01)
    true_yaw = -math.pi + 0.01
    landmark = np.array([[10.0, 0.0]])
    bearing = wrap_angle(0.0 - true_yaw)
    assert bearing > 3.0 and landmark_h(lm.x, landmark[0])[0] < -3.0
    obs = LandmarkObservations(
        0.0, np.array([bearing]), np.array([10.0]), np.diag([1e-6, 1e-4])[None]
    )
    assert lm.update_landmarks(obs, landmark, np.diag([1e-4, 1e-4])[None]) == 1
    assert lm.stats[Sensor.LANDMARK].last_nis < 20.0
    assert wrap_angle(lm.x[IYAW] - true_yaw) == pytest.approx(0.0, abs=2e-3)
    assert -math.pi < lm.x[IYAW] <= math.pi


def turning_filter() -> FallbackEkf:
    """Exactly on a 5 m/s, 0.5 rad/s arc from the origin, tight covariance."""
    ekf = FallbackEkf()
    ekf.reset(0.0, np.array([0.0, 0.0, 0.0, SPEED, 0.5, 0.0]), np.diag([1e-4] * 6))
    return ekf


def test_late_clone_and_late_relative_pose_are_shifted_by_own_motion():
    drive = Drive(0.5)
    ekf = turning_filter()
    ekf.predict_to(0.1)
    assert ekf.clone(0.0)  # the scan at 0 is cloned 0.1 s late
    ekf.predict_to(0.7)  # and its successor at 0.5 is processed 0.2 s late
    d = between(drive.pose(0.0), drive.pose(0.5))
    rel = RelativePose(0.0, 0.5, d[0], d[1], d[2], np.diag([1e-4, 1e-4, 1e-6]), 1.0)
    # unshifted, this would be 0.5 s of motion against the filter's 0.6 s: ~0.5 m off
    assert np.linalg.norm(relative_pose_h(ekf.x)[:2] - d[:2]) > 0.4
    assert ekf.update_relative(rel)
    assert ekf.stats[Sensor.RADAR].last_nis < 1e-6
    np.testing.assert_allclose(ekf.x[:3], drive.pose(0.7), atol=1e-4)


def test_late_landmark_observation_is_shifted_by_own_motion():
    drive = Drive(0.5)
    ekf = turning_filter()
    ekf.predict_to(1.0)
    landmark = np.array([[12.0, 7.0]])
    pose = drive.pose(0.8)
    b, r = landmark_h(pose, landmark[0])
    obs = LandmarkObservations(0.8, np.array([b]), np.array([r]), np.diag([1e-6, 1e-4])[None])
    assert ekf.update_landmarks(obs, landmark) == 1
    assert ekf.stats[Sensor.LANDMARK].last_nis < 1e-6


def test_late_gnss_fix_is_shifted_by_own_motion():
    ekf = straight_filter()
    ekf.predict_to(1.0)
    late = GnssPosition(0.7, SPEED * 0.7, 0.0, 0.01 * np.eye(2))  # where the car was at 0.7 s
    assert ekf.process_gnss(late)
    assert ekf.stats[Sensor.GNSS].last_nis < 1e-6
    assert ekf.x[0] == pytest.approx(SPEED * 1.0, abs=1e-9)
    too_late = GnssPosition(0.2, 1.0, 0.0, np.eye(2))
    assert not ekf.process_gnss(too_late)
    assert ekf.stats[Sensor.GNSS].skipped[SkipReason.STALE] == 1


def test_gnss_lever_arm_is_rotated_by_the_heading():
    ekf = straight_filter(yaw=math.pi / 2)
    antenna = GnssPosition(0.0, 0.0, 1.5, 0.01 * np.eye(2))  # 1.5 m ahead of the origin, facing +y
    assert ekf.process_gnss(antenna, lever_arm=(1.5, 0.0))
    assert ekf.stats[Sensor.GNSS].last_nis < 1e-12
    on_params = FallbackEkf(EkfParams(gnss_lever_arm=(1.5, 0.0)))
    on_params.reset(0.0, ekf.x[:N_CORE], np.diag([1e-2, 1e-2, 1e-2, 0.1, 1e-2, 1e-4]))
    assert on_params.process_gnss(antenna)
    assert on_params.stats[Sensor.GNSS].last_nis < 1e-12
    without = straight_filter(yaw=math.pi / 2)
    without.process_gnss(antenna)
    assert without.stats[Sensor.GNSS].last_nis > 50.0


def test_seed_replaces_pose_and_keeps_bias_state():
    drive = Drive(TURN_RATE)
    ekf = start_filter(drive, seed=4)
    run(ekf, drive, sensor_events(drive, 4, 30.0))
    rest = ekf.x[IV:].copy()
    conditional = _conditional_covariance(ekf.P)
    cov = np.diag([0.04, 0.09, 1e-4])
    cov[0, 1] = cov[1, 0] = 0.01
    truth = drive.pose(30.0)
    assert ekf.seed(PoseEstimate(30.0, truth[0] + 0.3, truth[1], truth[2], cov))
    np.testing.assert_allclose(ekf.x[:3], [truth[0] + 0.3, truth[1], truth[2]])
    np.testing.assert_array_equal(ekf.x[IV:], rest)
    np.testing.assert_allclose(ekf.P[:3, :3], cov, atol=1e-15)
    np.testing.assert_allclose(_conditional_covariance(ekf.P), conditional, rtol=1e-6, atol=1e-14)
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0.0)
    # keeps converging afterwards with a seed every second
    for t, _, event in sensor_events(drive, 4, 60.0)[len(sensor_events(drive, 4, 30.0)) :]:
        feed(ekf, event)
        if isinstance(event, GnssPosition):
            p = drive.pose(t)
            ekf.seed(PoseEstimate(t, p[0], p[1], p[2], np.diag([0.01, 0.01, 1e-4])))
    assert ekf.bias == pytest.approx(GYRO_BIAS, abs=0.002)
    assert ekf.stats[Sensor.SEED].accepted == 31


def _conditional_covariance(p: np.ndarray) -> np.ndarray:
    """Covariance of v, yaw rate and bias given the pose."""
    a, b, d = p[:3, :3], p[:3, 3:6], p[3:6, 3:6]
    return d - b.T @ np.linalg.solve(a, b)


def test_late_seed_is_carried_forward():
    ekf = straight_filter()
    ekf.predict_to(1.0)
    assert ekf.seed(PoseEstimate(0.8, 4.0, 1.0, 0.0, np.diag([0.01, 0.01, 1e-4])))
    assert ekf.x[0] == pytest.approx(4.0 + SPEED * 0.2)
    assert ekf.x[1] == pytest.approx(1.0)
    assert not ekf.seed(PoseEstimate(0.1, 0.0, 0.0, 0.0, np.eye(3)))
    assert ekf.stats[Sensor.SEED].skipped[SkipReason.STALE] == 1


def test_seed_moves_a_held_clone_rigidly():
    ekf = straight_filter()
    ekf.clone(0.0)
    ekf.predict_to(0.5)
    rel_before = relative_pose_h(ekf.x)
    relcov_before = _relative_cov(ekf.P)
    assert ekf.seed(PoseEstimate(0.5, 10.0, 5.0, 0.5, np.diag([0.04, 0.04, 1e-3])))
    np.testing.assert_allclose(relative_pose_h(ekf.x), rel_before, atol=1e-12)
    np.testing.assert_allclose(_relative_cov(ekf.P), relcov_before, atol=1e-12)
    assert np.all(np.linalg.eigvalsh(ekf.P) > 0.0)


def _relative_cov(p: np.ndarray) -> np.ndarray:
    d = np.hstack([np.eye(3), np.zeros((3, 3)), -np.eye(3)])
    return d @ p @ d.T


def test_nis_history_is_bounded_and_gyro_updates_count():
    ekf = straight_filter()
    for k in range(1, 700):
        ekf.process_gyro(GyroSample(k * GYRO_DT, 0.0, GYRO_SIGMA))
    stats = ekf.stats[Sensor.GYRO]
    assert stats.accepted + stats.rejected == 699
    assert len(stats.history) == stats.history.maxlen
    assert stats.history[-1].t == pytest.approx(6.99)
    assert stats.last_nis == stats.history[-1].nis
    assert ekf.x[IW] == pytest.approx(0.0, abs=0.01)


@pytest.mark.parametrize("relock_after", [50, None])
def test_gate_relocks_after_consecutive_rejections(relock_after):
    """A sudden yaw-rate step is gated out; only the relock lets the filter follow it."""
    ekf = FallbackEkf(EkfParams(relock_after=relock_after))
    ekf.reset(
        0.0, np.array([0.0, 0.0, 0.0, SPEED, 0.0, 0.0]), np.diag([1.0, 1.0, 0.01, 0.1, 1e-4, 1e-6])
    )
    for k in range(1, 101):
        ekf.process_gyro(GyroSample(k * GYRO_DT, 0.0, GYRO_SIGMA))
    for k in range(101, 201):
        ekf.process_gyro(GyroSample(k * GYRO_DT, 0.5, GYRO_SIGMA))
    stats = ekf.stats[Sensor.GYRO]
    if relock_after is None:
        assert stats.rejected == 100 and stats.forced == 0
        assert ekf.yaw_rate == pytest.approx(0.0, abs=0.01)
    else:
        assert stats.forced >= 1
        assert stats.rejected == relock_after * stats.forced
        assert ekf.yaw_rate == pytest.approx(0.5, abs=0.01)


def _state(ekf: FallbackEkf) -> tuple[np.ndarray, np.ndarray]:
    return ekf.x.copy(), ekf.P.copy()


@pytest.mark.parametrize("dim", [N_CORE, N_AUGMENTED])
def test_predict_and_update_are_filterpys_bit_for_bit(dim):
    """The lean steps do filterpy's arithmetic: the same numbers to the last bit."""
    from filterpy.kalman import ExtendedKalmanFilter

    rng = np.random.default_rng(dim)
    ekf = FallbackEkf()
    ekf.reset(0.0, np.array([1.0, -2.0, 0.4, 5.0, 0.1, 0.01]), np.diag(rng.uniform(0.1, 1, 6)))
    if dim == N_AUGMENTED:
        ekf.clone(0.0)
    for _ in range(5):
        ekf.predict(0.02)
    x, p = _state(ekf)
    # filterpy's own predict with this model's F and Q, then the same symmetrisation
    reference = FallbackEkf()
    reference.x, reference.P = x.copy(), p.copy()
    reference._set_dim(dim)
    reference._dt = 0.02
    reference.Q = np.zeros((dim, dim))
    reference.Q[:N_CORE, :N_CORE] = process_noise(x, 0.02, reference.params, ekf._yaw_accel_noise())
    ExtendedKalmanFilter.predict(reference)
    ekf.predict(0.02)
    np.testing.assert_array_equal(ekf.x, reference.x)
    np.testing.assert_array_equal(ekf.P, 0.5 * (reference.P + reference.P.T))
    for rows in (1, 2, 3):
        h = rng.normal(size=(rows, dim))
        z, hx = rng.normal(size=rows), rng.normal(size=rows)
        r = np.diag(rng.uniform(0.01, 0.1, rows))
        before = _state(ekf)
        ExtendedKalmanFilter.update(ekf, z, lambda _x, h=h: h, lambda _x, hx=hx: hx, R=r)
        expected = _state(ekf)
        ekf.x, ekf.P = before
        ekf._update(z, hx, h, r, np.subtract)
        np.testing.assert_array_equal(ekf.x, expected[0])
        np.testing.assert_array_equal(ekf.P, expected[1])


def test_odometer_variance_carries_correlated_error_at_any_rate():
    p = EkfParams()

    def variances(rate_hz: float) -> list[float]:
        ekf = FallbackEkf(p)
        return [
            ekf._odometer_variance(OdometerSample(k / rate_hz, 0.0, 2.0, 0.02)) for k in range(3)
        ]

    fast, slow = variances(50.0), variances(10.0)
    correlated = (p.odometer_scale_sigma * 2.0) ** 2 * p.odometer_error_time
    assert fast[1] == pytest.approx(0.02**2 + correlated * 50.0)
    # Information per second from the correlated part is the same at 50 Hz and 10 Hz.
    assert 50.0 / (fast[2] - 0.02**2) == pytest.approx(10.0 / (slow[2] - 0.02**2))
    standing = FallbackEkf(p)._odometer_variance(OdometerSample(0.0, 0.0, 0.0, 0.02))
    assert standing == pytest.approx(0.02**2)


def test_a_gyro_bias_step_against_the_radar_widens_the_bias_and_is_followed():
    ekf = straight_filter()
    ekf.P[2, 2] = 0.005**2  # a heading held well, as GNSS and the radar keep it
    step = 0.05  # rad/s of bias from t = 0: far beyond the filter's bias sigma of 0.01
    ekf.clone(0.0)
    cov = np.diag([1e-4, 1e-4, 1e-6])
    yaw_at_detection = None
    for k in range(1, 41):
        t0, t1 = 0.25 * (k - 1), 0.25 * k
        for t in np.arange(t0 + 0.01, t1 + 1e-9, 0.01):
            ekf.process_gyro(GyroSample(float(t), step, 0.002))
            ekf.process_odometer(OdometerSample(float(t), SPEED * t, SPEED, 0.02))
        ekf.update_relative(RelativePose(t0, t1, SPEED * 0.25, 0.0, 0.0, cov, 20.0))
        if ekf.bias_steps and yaw_at_detection is None:
            yaw_at_detection = ekf.pose()
    assert ekf.bias_steps >= 1
    # The heading turned before the step was seen (the truth is 0) is what the radar measured:
    # it is taken back, and its size (~0.02 rad) is owned up to in the variance.
    assert yaw_at_detection is not None and abs(yaw_at_detection.yaw) < 3e-3
    assert np.sqrt(yaw_at_detection.covariance[2, 2]) > 0.01
    assert ekf.bias == pytest.approx(step, abs=0.005)
    assert abs(ekf.pose().yaw) < 0.02


GNSS_RATE_DT = 0.2
RADAR_PAIR_COV = np.diag([1e-4, 1e-4, 1e-6])


def drive_straight(
    ekf: FallbackEkf,
    t0: float,
    t1: float,
    rng: np.random.Generator,
    gnss_offset: tuple[float, float] | None = (0.0, 0.0),
    gnss_sigma: float = 0.5,
    odometer_scale: float = 1.0,
    radar_dt: float = RADAR_DT,
    pair_cov: np.ndarray = RADAR_PAIR_COV,
) -> None:
    """Gyro, odometer, radar pairs (one per radar_dt, exact) and GNSS (None: no fix) along x at
    SPEED from t0 to t1; the odometer reads odometer_scale x the true speed."""
    n = round((t1 - t0) / GYRO_DT)
    for k in range(1, n + 1):
        t = t0 + k * GYRO_DT
        ekf.process_gyro(GyroSample(t, rng.normal(0.0, 0.002), 0.002))
        if k % 2 == 0:
            speed = odometer_scale * SPEED + rng.normal(0.0, 0.02)
            ekf.process_odometer(OdometerSample(t, SPEED * t, speed, 0.02))
        if k % round(radar_dt / GYRO_DT) == 0:
            step = RelativePose(t - radar_dt, t, SPEED * radar_dt, 0.0, 0.0, pair_cov, 20.0)
            if ekf.has_clone:
                ekf.update_relative(step)
            else:
                ekf.clone(t)
        if gnss_offset is not None and k % round(GNSS_RATE_DT / GYRO_DT) == 0:
            xy = np.array([SPEED * t, 0.0]) + gnss_offset + rng.normal(0.0, gnss_sigma, 2)
            ekf.process_gnss(GnssPosition(t, xy[0], xy[1], gnss_sigma**2 * np.eye(2)))


def straight_truth(t: float) -> np.ndarray:
    return np.array([SPEED * t, 0.0, 0.0])


def test_a_gnss_bias_inside_the_reported_sigma_is_held_out_and_owned_up():
    """A 3 m offset reported as 0.9 m (3.3 sigma) passes the per-fix gate fix after fix; the
    mean of the window's innovations does not."""
    rng = np.random.default_rng(5)
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 20.0, rng)
    assert ekf.gnss_biases == 0
    accepted = ekf.stats[Sensor.GNSS].accepted
    drive_straight(ekf, 20.0, 35.0, rng, gnss_offset=(0.0, 3.0), gnss_sigma=0.9)
    assert ekf.gnss_biases >= 1
    assert ekf.stats[Sensor.GNSS].accepted <= accepted + 8  # of 75 fixes
    assert ekf.stats[Sensor.GNSS].skipped[SkipReason.BIASED] >= 30  # the rest fail the gate
    # held-out fixes leave their NIS for the health monitor, as rejected ones do
    recent = [r for r in ekf.stats[Sensor.GNSS].history if r.t > 20.0]
    assert len(recent) == 75 and sum(r.accepted for r in recent) <= 8
    assert np.mean([r.nis for r in recent]) > 5.0
    assert abs(ekf.x[1]) < 1.0  # without the monitor: 4 m
    assert ekf.nees(straight_truth(35.0)) < chi2.ppf(0.975, 3)
    accepted = ekf.stats[Sensor.GNSS].accepted
    drive_straight(ekf, 35.0, 45.0, rng)  # the offset is gone: GNSS comes back
    assert ekf.stats[Sensor.GNSS].accepted >= accepted + 40
    assert ekf.nees(straight_truth(45.0)) < chi2.ppf(0.975, 3)


def test_unbiased_gnss_is_never_held_out():
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 60.0, np.random.default_rng(6))
    assert ekf.gnss_biases == 0
    assert ekf.stats[Sensor.GNSS].n_skipped == 0
    assert ekf.stats[Sensor.GNSS].accepted == 300


def test_a_long_bias_the_receiver_flags_is_held_out_until_it_stops_flagging():
    """90 s of a 3 m offset reported as 0.9 m (nominally 0.5 m). While the filter's own sigma
    grows, the window's mean innovation turns consistent with it: without the receiver's flag the
    biased fixes were readmitted and absorbed (350 of 450, NEES 884), and the clean fixes after it
    were then gated out (68 of 150 accepted, 1.2 m off)."""
    rng = np.random.default_rng(5)
    pair_cov = np.diag([1e-3, 1e-3, 1e-6])
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 20.0, rng, pair_cov=pair_cov)
    before = ekf.stats[Sensor.GNSS].accepted
    biased = {"gnss_offset": (0.0, 3.0), "gnss_sigma": 0.9, "odometer_scale": 1.03}
    drive_straight(ekf, 20.0, 110.0, rng, pair_cov=pair_cov, **biased)
    assert ekf.stats[Sensor.GNSS].accepted <= before + 10  # of 450
    assert ekf.nees(straight_truth(110.0)) < chi2.ppf(0.975, 3)
    before = ekf.stats[Sensor.GNSS].accepted
    drive_straight(ekf, 110.0, 140.0, rng, pair_cov=pair_cov)  # unflagged and unbiased again
    assert ekf.stats[Sensor.GNSS].accepted >= before + 140  # of 150
    assert abs(ekf.x[1]) < 0.2
    assert ekf.nees(straight_truth(140.0)) < chi2.ppf(0.975, 3)


def test_a_gnss_relock_widens_the_covariance_of_a_lost_filter():
    """A filter 4 m off with an on-track covariance gates out every fix; the relock takes the
    filter to be lost and owns the jump (a bare forced update left NEES ~500)."""
    rng = np.random.default_rng(7)
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 20.0, rng)
    ekf.x[1] += 4.0
    drive_straight(ekf, 20.0, 40.0, rng)
    assert ekf.stats[Sensor.GNSS].forced == 1
    assert ekf.stats[Sensor.GNSS].accepted == 150  # 100 before, 50 after the relock
    assert abs(ekf.x[1]) < 0.3
    assert ekf.nees(straight_truth(40.0)) < chi2.ppf(0.975, 3)


def test_a_slipping_odometer_gives_way_to_the_radar():
    """30 % wheel slip, far beyond the modelled 3 % scale error: the radar (one pair a second, as
    the orchard radar) keeps the speed instead of being gated out by an over-trusted odometer."""
    rng = np.random.default_rng(7)
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 10.0, rng, radar_dt=1.0)
    drive_straight(ekf, 10.0, 40.0, rng, odometer_scale=1.3, radar_dt=1.0)
    assert ekf.odometer_slips == 1
    assert ekf.speed == pytest.approx(SPEED, rel=0.03)
    # gated out only while the error had not yet persisted (odometer_slip_persistence, 3 pairs)
    assert ekf.stats[Sensor.RADAR].rejected <= 3
    assert ekf.nees(straight_truth(40.0)) < chi2.ppf(0.975, 3)
    assert abs(ekf.x[0] - SPEED * 40.0) < 0.5
    nominal = ekf.params.odometer_scale_sigma**2
    assert ekf._odometer_scale_var == pytest.approx(0.3**2, rel=0.1)
    drive_straight(ekf, 40.0, 42.0, rng, radar_dt=1.0)  # the wheels grip again
    assert ekf._odometer_scale_var == nominal


def drive_row(
    ekf: FallbackEkf, t0: float, t1: float, rng: np.random.Generator, slip: tuple[float, float]
) -> None:
    """An orchard row without GNSS: 1.5 m/s along x, gyro 100 Hz, odometer 20 Hz reading 30 %
    long within the `slip` window, one exact radar pair a second delivered half a second late
    (when the second scan's revolution ends)."""
    speed = 1.5
    for k in range(round(t0 / GYRO_DT) + 1, round(t1 / GYRO_DT) + 1):
        t = k * GYRO_DT
        ekf.process_gyro(GyroSample(t, rng.normal(0.0, 0.002), 0.002))
        if k % 5 == 0:
            scale = 1.3 if slip[0] <= t < slip[1] else 1.0
            reading = scale * speed + rng.normal(0.0, 0.02)
            ekf.process_odometer(OdometerSample(t, speed * t, reading, 0.02))
        if k % 100 == 50 and t > 1.0:
            pair = RelativePose(t - 1.5, t - 0.5, speed, 0.0, 0.0, np.diag([2e-5, 2e-5, 1e-7]), 20)
            if ekf.has_clone:
                ekf.update_relative(pair)
            else:
                ekf.clone(t - 0.5)


def test_a_short_slip_without_gnss_gives_way_to_the_radar_and_the_covariance_owns_it():
    """A 30 % slip for 1.5 s, shorter than odometer_slip_persistence, on a row without GNSS:
    the radar pair that exposes it is let in with the slipped travel in P (gated out, the
    slipped travel, 0.64 m, stayed in the position with a P that did not hold it: NEES 18)."""
    rng = np.random.default_rng(3)
    ekf = FallbackEkf()
    ekf.reset(
        0.0, np.array([0.0, 0.0, 0.0, 1.5, 0.0, 0.0]), np.diag([1e-3, 1e-3, 1e-5, 0.01, 1e-4, 1e-6])
    )
    drive_row(ekf, 0.0, 40.0, rng, slip=(20.3, 21.8))
    assert ekf.odometer_slips == 0  # too short to be established
    assert ekf.short_slips == 2  # the two pairs the slip covers most of
    assert ekf.stats[Sensor.RADAR].rejected == 0
    assert abs(ekf.x[0] - 60.0) < 0.1
    assert ekf.nees(np.array([60.0, 0.0, 0.0])) < chi2.ppf(0.975, 3)


def test_a_slip_is_kept_through_radar_pairs_too_weak_to_measure_it():
    """Through a turn the radar pairs are too uncertain to measure the wheel's scale error; the
    slip established before stays until a pair agrees with the wheel (the window was reset by the
    gap, and reading that as grip trusted a wheel still 30 % long: wheel_slip NEES 81 %)."""
    rng = np.random.default_rng(7)
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 10.0, rng, radar_dt=1.0)
    drive_straight(ekf, 10.0, 30.0, rng, odometer_scale=1.3, radar_dt=1.0)
    assert ekf.odometer_slips == 1
    weak = np.diag([1.0, 1.0, 1e-4])  # a turn's pairs: 1 m, no scale measurement
    drive_straight(ekf, 30.0, 35.0, rng, odometer_scale=1.3, radar_dt=1.0, pair_cov=weak)
    for t1 in (36.0, 37.0):  # one and two clear pairs after the gap: still slipping
        drive_straight(ekf, t1 - 1.0, t1, rng, odometer_scale=1.3, radar_dt=1.0)
        assert ekf._odometer_scale_var == pytest.approx(0.3**2, rel=0.15)
    assert ekf.odometer_slips == 1  # the same slip, not a new onset
    drive_straight(ekf, 37.0, 39.0, rng, radar_dt=1.0)  # the wheels grip again
    assert ekf._odometer_scale_var == ekf.params.odometer_scale_sigma**2


def test_odometer_travel_integrates_speed_and_restarts_after_a_silence():
    travel = _OdometerTravel(10.0)
    for k in range(26):
        travel.add(0.02 * k, 2.0)
    assert travel.between(0.1, 0.5) == pytest.approx(0.8)
    assert travel.between(0.3, 0.6) == pytest.approx(0.6)  # carried 0.1 s past the last sample
    assert travel.between(-0.1, 0.5) is None
    travel.add(0.5 + 2.0 * MAX_ODOMETER_GAP, 2.0)
    assert travel.between(0.1, 0.5) is None


def test_arc_per_chord_of_a_quarter_circle():
    assert _arc_per_chord(math.pi / 2) == pytest.approx((math.pi / 2) / math.sqrt(2))
    assert _arc_per_chord(0.0) == 1.0


def test_a_turn_on_radar_alone_is_followed_without_the_gyro():
    """No gyro: the radar pairs of a 0.5 rad/s turn, begun at once, must not be gated out."""
    ekf = straight_filter()
    ekf.clone(0.0)
    rate, radius = 0.5, SPEED / 0.5
    for k in range(1, 11):
        turn = rate if k > 2 else 0.0
        for t in np.arange(k - 1 + ODOMETER_DT, k + 1e-9, ODOMETER_DT):
            ekf.process_odometer(OdometerSample(float(t), SPEED * t, SPEED, 0.02))
        step = (
            (radius * math.sin(turn), radius * (1.0 - math.cos(turn)), turn)
            if turn
            else (SPEED, 0.0, 0.0)
        )
        ekf.update_relative(RelativePose(k - 1.0, float(k), *step, RADAR_PAIR_COV, 20.0))
    assert ekf.stats[Sensor.RADAR].rejected <= 1
    assert ekf.yaw_rate == pytest.approx(rate, abs=0.05)
    assert wrap_angle(ekf.pose().yaw - 8 * rate) == pytest.approx(0.0, abs=0.02)


def test_a_bias_step_with_a_slipping_wheel_keeps_the_heading_honest():
    """A 0.01 rad/s gyro bias step together with a 15 % wheel slip (everything_degraded): the
    pairs over the step disagree in translation as well, so whole pairs are gated out while the
    heading turns. The heading that turned before the step was seen must be taken back or owned
    up to: it enters the clone's yaw with the current one (on the current yaw alone the next
    relative update took the variance straight out again: a 6 mrad sigma on a 20 mrad error)."""
    rng = np.random.default_rng(8)
    ekf = straight_filter()
    drive_straight(ekf, 0.0, 30.0, rng, radar_dt=1.0)
    for k in range(1, 21):
        t0, t1 = 30.0 + k - 1, 30.0 + k
        for t in np.arange(t0 + GYRO_DT, t1 + 1e-9, GYRO_DT):
            ekf.process_gyro(GyroSample(float(t), 0.01 + rng.normal(0.0, 0.002), 0.002))
            if round(t / GYRO_DT) % 2 == 0:
                speed = 1.15 * SPEED + rng.normal(0.0, 0.02)
                ekf.process_odometer(OdometerSample(float(t), SPEED * t, speed, 0.02))
        pair_cov = np.diag([1e-4, 1e-4, 0.5e-3**2])
        ekf.update_relative(RelativePose(t0, t1, SPEED, 0.0, 0.0, pair_cov, 20.0))
        if k >= 3:  # the step is seen once two pairs disagree one way
            nees = ekf.nees(straight_truth(t1))
            assert nees < chi2.ppf(0.975, 3), f"t = {t1}: NEES {nees:.1f}"
    assert ekf.bias_steps >= 1
    assert abs(ekf.pose().yaw) < 3e-3  # the radar measured the turn: it is taken back
    assert ekf.bias == pytest.approx(0.01, abs=0.002)


def test_a_late_pair_counts_the_motion_sensors_white_noise_over_its_interval():
    """A pair moved to a later cloning time is in effect compared with the filter's own motion
    over its interval, whose white noise P no longer holds: that noise joins the pair's
    covariance. A pair cloned on time adds nothing (P holds it), nor does a silent gyro."""
    drive = Drive(0.3)

    def driven(duration: float) -> FallbackEkf:
        ekf = FallbackEkf(EkfParams(max_lag=3.0))  # the pipeline's filter takes late pairs
        ekf.reset(0.0, np.array([0.0, 0.0, 0.0, SPEED, 0.3, GYRO_BIAS]), np.diag([1e-4] * 6))
        for _, _, event in sensor_events(drive, 0, duration, gnss=False):
            feed(ekf, event)
        return ekf

    d = between(drive.pose(1.0), drive.pose(1.5))
    pair = RelativePose(1.0, 1.5, d[0], d[1], d[2], np.diag([1e-4, 1e-4, 1e-8]), 1.0)
    late = driven(2.0)
    assert late.clone(1.0)  # at filter time 2.0: the whole interval lies before the cloning
    expected = np.diag([ODOMETER_SIGMA**2 * ODOMETER_DT] * 2 + [GYRO_SIGMA**2 * GYRO_DT]) * 0.5
    np.testing.assert_allclose(late._own_motion_noise(pair, 0, None), expected, rtol=1e-9)
    on_time = driven(1.0)
    assert on_time.clone(1.0)
    np.testing.assert_allclose(on_time._own_motion_noise(pair, 0, None), 0.0)
    late.predict_to(2.0 + 2 * late.params.gyro_silence)  # gyro and odometer silent since 2.0
    assert late.clone(2.5)
    after = RelativePose(2.5, 3.0, d[0], d[1], d[2], pair.covariance, 1.0)
    np.testing.assert_allclose(late._own_motion_noise(after, 0, None), 0.0)


def test_the_radar_clock_takes_each_scans_clone_on_time_for_pairs_that_arrive_late():
    """Scans are published half a revolution after their time. Once the period is known the
    filter clones the pose at each scan time as it passes it, so a late pair is applied between
    two clones taken on time and gives the filter an on-time pipeline would (up to the
    linearisation points): its own motion before the cloning is no longer taken for radar error."""
    drive = Drive(TURN_RATE)
    events = sensor_events(drive, 7, 5.0, gnss=False, radar=True)
    lag, switch = RADAR_DT / 2, 1.0  # pairs come late from the one starting at 1 s

    def late(event: tuple[float, int, object]) -> tuple[float, int, object]:
        t, order, sample = event
        if isinstance(sample, RelativePose) and sample.t0 >= switch:
            return (t + lag, order, sample)
        return event

    end = 5.0 - lag  # both have then seen the same samples and pairs
    on_time = start_filter(drive, 7, KNOWN_POSE_SIGMAS)
    delayed = start_filter(drive, 7, KNOWN_POSE_SIGMAS)
    clones_held = []
    for t, _, sample in events:
        if t <= end:
            feed(on_time, sample)
    for t, _, sample in sorted(map(late, events), key=lambda e: (e[0], e[1])):
        if t > end:
            break
        if isinstance(sample, RelativePose):
            clones_held.append(delayed.dim_x)
        feed(delayed, sample)
    on_time.predict_to(end)
    delayed.predict_to(end)
    # the late pairs: the clone of their start and the clock's clone of their end
    assert set(clones_held[round(switch / RADAR_DT) :]) == {N_CORE + 6}
    assert delayed.stats[Sensor.RADAR].accepted == on_time.stats[Sensor.RADAR].accepted == 19
    np.testing.assert_allclose(delayed.x[:N_CORE], on_time.x[:N_CORE], atol=5e-4)
    np.testing.assert_allclose(
        delayed.P[:N_CORE, :N_CORE], on_time.P[:N_CORE, :N_CORE], rtol=1e-2, atol=1e-7
    )
