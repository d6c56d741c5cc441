"""A radar pair the post-processing moved far beyond the front-end's sigma: the gyro (yaw) or the
odometer (distance) over the same interval decides which pair the keyframe keeps."""

from dataclasses import replace

import numpy as np
import pytest

from backend.slam import BackendParams, RadarSlam
from radarslam.types import GyroSample, OdometerSample, RelativePose

TURN = 0.44  # rad per 1 s scan, a K2Pi headland turn
COV = np.diag([0.01**2, 0.01**2, 0.001**2])  # the front-end's: 1 mrad


def turned_keyframe(
    gyro_rate: float | None, smoothed_yaw: float, use_gyro: bool = True
) -> tuple[float, int]:
    """(yaw, restored count) of the pair the keyframe at t = 2 s keeps, after a front-end pair of
    TURN rad and a post-processed one of `smoothed_yaw` (gyro at `gyro_rate` rad/s, or none)."""
    slam = RadarSlam(BackendParams(use_gyro=use_gyro, use_odometer=False, use_gnss=False,
                                   use_landmarks=False, track_gyro_bias=False))  # fmt: skip
    if gyro_rate is not None:
        for t in np.arange(0.0, 3.0, 0.01):
            slam.add_gyro(GyroSample(float(t), gyro_rate, 0.002))
    straight = RelativePose(0.0, 1.0, 1.0, 0.0, 0.0, COV, 20.0)
    raw = RelativePose(1.0, 2.0, 1.0, 0.2, TURN, COV, 20.0)
    slam.observe_pair(straight)
    slam.observe_pair(raw)
    slam.add_scan(0.0, None, None)
    slam.add_scan(1.0, straight, None)
    slam.add_scan(2.0, replace(raw, dyaw=smoothed_yaw), None)
    slam.finish()
    return float(slam._last.radar.dyaw), slam.counters.radar_pairs_restored  # type: ignore[union-attr]


def test_the_gyro_restores_the_front_ends_yaw():
    yaw, restored = turned_keyframe(TURN, TURN - 0.07)  # the predictor's 70 mrad at a corner
    assert yaw == pytest.approx(TURN) and restored == 1


def test_the_gyro_keeps_a_correction_it_agrees_with():
    yaw, restored = turned_keyframe(TURN - 0.07, TURN - 0.07)
    assert yaw == pytest.approx(TURN - 0.07) and restored == 0


def test_without_the_gyro_or_within_sigma_the_post_processed_yaw_stays():
    assert turned_keyframe(None, TURN - 0.07)[0] == pytest.approx(TURN - 0.07)
    assert turned_keyframe(TURN, TURN - 0.07, use_gyro=False)[0] == pytest.approx(TURN - 0.07)
    assert turned_keyframe(TURN, TURN - 0.002)[0] == pytest.approx(TURN - 0.002)  # 2 sigma


def test_the_whole_front_end_pair_comes_back_not_only_its_yaw():
    slam = RadarSlam(BackendParams(use_odometer=False, use_gnss=False, use_landmarks=False,
                                   track_gyro_bias=False))  # fmt: skip
    for t in np.arange(0.0, 3.0, 0.01):
        slam.add_gyro(GyroSample(float(t), TURN, 0.002))
    raw = RelativePose(1.0, 2.0, 3.3, 1.0, TURN, COV, 20.0)
    slam.observe_pair(raw)
    slam.add_scan(1.0, None, None)
    slam.add_scan(2.0, replace(raw, dx=7.7, dy=0.2, dyaw=0.4 * TURN), None)
    slam.finish()
    kept = slam._last.radar  # type: ignore[union-attr]
    assert (kept.dx, kept.dy, kept.dyaw) == pytest.approx((3.3, 1.0, TURN))


def stepped_keyframe(smoothed_dx: float, odometer_speed: float) -> tuple[float, int]:
    """(dx, restored count) the keyframe at t = 2 s keeps after a straight front-end step of 3.3 m
    post-processed to `smoothed_dx`, with the wheels at `odometer_speed` (no gyro)."""
    slam = RadarSlam(BackendParams(use_gyro=False, use_gnss=False, use_landmarks=False,
                                   track_gyro_bias=False))  # fmt: skip
    for t in np.arange(0.0, 3.0, 0.02):
        slam.add_odometer(OdometerSample(float(t), odometer_speed * t, odometer_speed, 0.02))
    raw = RelativePose(1.0, 2.0, 3.3, 0.0, 0.0, COV, 20.0)
    slam.observe_pair(raw)
    slam.add_scan(1.0, None, None)
    slam.add_scan(2.0, replace(raw, dx=smoothed_dx), None)
    slam.finish()
    return float(slam._last.radar.dx), slam.counters.radar_pairs_restored  # type: ignore[union-attr]


def test_the_odometer_restores_the_front_ends_distance():
    # a street corner: the filter took the neighbours' 7.7 m for a 3.3 m step measured to 1 cm
    assert stepped_keyframe(7.7, 3.3) == (pytest.approx(3.3), 1)


def test_the_odometer_keeps_a_move_it_agrees_with_or_cannot_resolve():
    assert stepped_keyframe(7.7, 7.7) == (pytest.approx(7.7), 0)
    assert stepped_keyframe(3.4, 3.3) == (pytest.approx(3.4), 0)  # 0.1 m: within its sigma


def filled_keyframe(use_odometer: bool) -> tuple[bool, int]:
    """(valid, invalid count) of a post-processing fill the keyframe at t = 2 s is given, with the
    gyro and (or not) the odometer over the interval."""
    slam = RadarSlam(BackendParams(use_odometer=use_odometer, use_gnss=False, use_landmarks=False,
                                   track_gyro_bias=False))  # fmt: skip
    for t in np.arange(0.0, 3.0, 0.01):
        slam.add_gyro(GyroSample(float(t), TURN, 0.002))
        slam.add_odometer(OdometerSample(float(t), 3.3 * t, 3.3, 0.02))
    fill = RelativePose(1.0, 2.0, 3.3, 0.0, 0.0, 10 * COV, 3.0, valid=True, filled=True)
    slam.add_scan(1.0, None, None)
    slam.add_scan(2.0, fill, None)
    slam.finish()
    return slam._last.radar.valid, slam.counters.radar_invalid  # type: ignore[union-attr]


def test_a_filled_pair_gives_way_to_the_wheels_and_gyro():
    assert filled_keyframe(use_odometer=True) == (False, 1)
    assert filled_keyframe(use_odometer=False) == (True, 0)  # the fill is all there is
