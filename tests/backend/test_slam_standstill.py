"""Stop-and-go without radar (the phased-array radar's platform): the standstills give the bias."""

import numpy as np
import pytest

from backend.slam import BackendParams, RadarSlam
from radarslam.types import GyroSample, OdometerSample

BIAS = 2e-3  # rad/s
STOP_S, DRIVE_S, SPEED = 25.0, 5.0, 1.0  # straight ahead, 5 m between stops


def stop_and_go(track_gyro_bias: bool, stops: int = 6) -> RadarSlam:
    slam = RadarSlam(BackendParams(use_radar=False, use_gnss=False, use_landmarks=False,
                                   track_gyro_bias=track_gyro_bias))  # fmt: skip
    rng = np.random.default_rng(0)
    period = STOP_S + DRIVE_S
    for t in np.arange(0.0, stops * period, 0.01):
        slam.add_gyro(GyroSample(float(t), BIAS + rng.normal(0.0, 0.002), 0.002))
        if round(t * 100) % 2 == 0:  # 50 Hz
            moving = t % period >= STOP_S
            laps, into = divmod(t, period)
            distance = SPEED * (laps * DRIVE_S + max(0.0, into - STOP_S))
            slam.add_odometer(OdometerSample(float(t), distance, SPEED * moving, 0.02))
        if round(t * 100) % round(period * 100) == round(STOP_S / 2 * 100):  # mid-stop
            slam.add_scan(float(t), None, None)
    slam.finish()
    return slam


def test_standstills_pin_the_gyro_bias_and_the_heading():
    slam = stop_and_go(track_gyro_bias=True)
    assert slam.counters.gyro_still_updates >= 5
    assert slam.gyro_bias.bias == pytest.approx(BIAS, abs=1e-4)
    final_yaw = slam.estimates[-1].yaw
    assert abs(final_yaw) < np.deg2rad(0.2)  # straight ahead all the way
    assert np.sqrt(slam.estimates[-1].covariance[2, 2]) < np.deg2rad(1.0)
    # Without: the bias turns the path by BIAS * 150 s = 17 degrees, with a sigma to match.
    blind = stop_and_go(track_gyro_bias=False)
    assert blind.counters.gyro_still_updates == 0
    assert abs(blind.estimates[-1].yaw) > np.deg2rad(10.0)
