"""A fix between keyframes is placed where the antenna was at the fix's time, along the arc the
vehicle drove, not along the keyframe's heading."""

import math

import numpy as np
import pytest

from backend.graph import along_arc
from backend.slam import BackendParams, Keyframe, RadarSlam
from radarslam.types import compose, inverse

SPEED, RATE = 4.0, 0.5  # m/s, rad/s: a street corner


def on_circle(t: float) -> np.ndarray:
    """The pose after t seconds of the turn (starting at the origin, heading east)."""
    radius = SPEED / RATE
    yaw = RATE * t
    return np.array([radius * math.sin(yaw), radius * (1.0 - math.cos(yaw)), yaw])


def test_along_arc_splits_a_motion_into_equal_arcs():
    motion = on_circle(1.0)
    half = along_arc(tuple(motion), 0.5)
    assert half == pytest.approx(on_circle(0.5))
    assert compose(half, half) == pytest.approx(motion)
    assert along_arc(tuple(motion), -1.0) == pytest.approx(inverse(motion))


@pytest.mark.parametrize("t", [0.4, 1.5])
@pytest.mark.parametrize("lever_arm", [(0.0, 0.0), (1.0, 0.5)])
def test_a_fix_off_the_keyframe_time_is_on_the_arc(t, lever_arm):
    slam = RadarSlam(BackendParams(gnss_lever_arm=lever_arm))
    prev, kf = Keyframe(0, 0.0, None, None), Keyframe(1, 1.0, None, None)
    kf.motion = on_circle(1.0)
    arm, shift = slam._antenna_at(prev, kf, t)
    antenna = compose(on_circle(t), (*lever_arm, 0.0))  # where it truly was, world frame
    expected = compose(inverse(on_circle(1.0)), antenna)[:2]
    assert arm == pytest.approx(expected, abs=1e-9)
    assert shift == pytest.approx(np.hypot(*compose(inverse(on_circle(1.0)), on_circle(t))[:2]))
    # Moved along the keyframe's heading instead, it would land this far outside the turn:
    straight = np.array([SPEED * (t - 1.0), 0.0]) + np.array(lever_arm)
    assert np.hypot(*(straight - expected)) > 0.1
