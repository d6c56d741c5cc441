"""A gap in a sensor's samples between two keyframes is counted once."""

import numpy as np

from backend.slam import BackendParams, RadarSlam
from radarslam.types import GyroSample, OdometerSample


def test_a_gyro_gap_between_two_keyframes_counts_once():
    # Wheels and gyro only (the radar is silent); the gyro misses 2.2-2.8 s.
    slam = RadarSlam(BackendParams(use_gnss=False, use_landmarks=False))
    for t in np.arange(0.0, 6.0, 0.01):
        if not 2.2 <= t <= 2.8:
            slam.add_gyro(GyroSample(float(t), 0.0, 0.002))
    for t in np.arange(0.0, 6.0, 0.02):
        slam.add_odometer(OdometerSample(float(t), 2.0 * float(t), 2.0, 0.02))
    for t in range(6):
        slam.add_scan(float(t), None, None)
    slam.finish()
    assert slam.counters.sensor_gaps == 1  # the interval 2 s -> 3 s, once
