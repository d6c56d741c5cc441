"""The velocity the tree extractor de-skews with: wheel speed and gyro rate while they are fresh,
another source's where either has gone quiet."""

import pytest

from radarslam.landmarks import VelocityTracker
from radarslam.types import GyroSample, OdometerSample

RADAR = (1.5, 0.2, -0.3)  # vx, vy, yaw rate from the radar odometry


@pytest.fixture
def tracker() -> VelocityTracker:
    v = VelocityTracker()
    v.update(OdometerSample(t=10.0, distance=0.0, speed=2.0, sigma=0.01))
    v.update(GyroSample(t=10.0, yaw_rate=0.1, sigma=0.01))
    return v


def test_fresh_samples_give_the_wheel_and_gyro_velocity(tracker):
    assert tracker.at(10.0 + 0.5 * VelocityTracker.STALE_AFTER, RADAR) == (2.0, 0.0, 0.1)


def test_a_dead_odometer_gives_way_to_the_fallback_speed_only(tracker):
    tracker.update(GyroSample(t=12.0, yaw_rate=0.4, sigma=0.01))
    assert tracker.at(12.0, RADAR) == (1.5, 0.2, 0.4)


def test_a_dead_gyro_gives_way_to_the_fallback_rate_only(tracker):
    tracker.update(OdometerSample(t=12.0, distance=4.0, speed=3.0, sigma=0.01))
    assert tracker.at(12.0, RADAR) == (3.0, 0.0, -0.3)


def test_without_any_samples_or_fallback_the_velocity_is_zero():
    assert VelocityTracker().at(5.0) == (0.0, 0.0, 0.0)
    assert VelocityTracker().at(5.0, RADAR) == RADAR
