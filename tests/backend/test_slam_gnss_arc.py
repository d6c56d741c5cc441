"""A fix between keyframes is moved to the keyframe along the arc the vehicle drove, not along
its heading."""

import math

import numpy as np
import pytest

from backend.graph import along_arc
from backend.slam import BackendParams, Keyframe, RadarSlam
from radarslam.types import GnssPosition, compose, inverse

SPEED, RATE = 4.0, 0.5  # m/s, rad/s: a street corner
KEYFRAME = (20.0, -3.0, 0.7)  # the keyframe at t = 1 s, world frame


def on_circle(t: float) -> np.ndarray:
    """The pose t seconds into the turn, relative to its start (heading +x)."""
    radius = SPEED / RATE
    yaw = RATE * t
    return np.array([radius * math.sin(yaw), radius * (1.0 - math.cos(yaw)), yaw])


def world(t: float) -> np.ndarray:
    """The vehicle's world pose at time t, on the turn through KEYFRAME at t = 1 s."""
    start = compose(KEYFRAME, inverse(on_circle(1.0)))
    return compose(start, on_circle(t))


def test_along_arc_splits_a_motion_into_equal_arcs():
    motion = on_circle(1.0)
    half = along_arc(tuple(motion), 0.5)
    assert half == pytest.approx(on_circle(0.5))
    assert compose(half, half) == pytest.approx(motion)
    assert along_arc(tuple(motion), -1.0) == pytest.approx(inverse(motion))


@pytest.mark.parametrize("t", [0.4, 1.5])
@pytest.mark.parametrize("lever_arm", [(0.0, 0.0), (1.0, 0.5)])
def test_a_fix_off_the_keyframe_time_is_moved_along_the_arc(t, lever_arm):
    slam = RadarSlam(BackendParams(gnss_lever_arm=lever_arm))
    prev, kf = Keyframe(0, 0.0, None, None), Keyframe(1, 1.0, None, None)
    kf.motion = on_circle(1.0)
    antenna = compose(world(t), (*lever_arm, 0.0))  # where the antenna truly was at the fix
    fix = GnssPosition(t, float(antenna[0]), float(antenna[1]), np.eye(2))
    moved, arm, shift = slam._fix_at_keyframe(prev, kf, fix, KEYFRAME[2])
    # The keyframe's pose, with that lever arm, puts the antenna on the moved fix.
    assert compose(KEYFRAME, (*arm, 0.0))[:2] == pytest.approx(moved, abs=1e-9)
    assert shift == pytest.approx(np.hypot(*(world(t) - world(1.0))[:2]))
    if not any(lever_arm):
        assert not arm.any()  # the built-in factor
        # Moved along the keyframe's heading instead, it lands this far outside the turn:
        c, s = math.cos(KEYFRAME[2]), math.sin(KEYFRAME[2])
        straight = antenna[:2] + SPEED * (1.0 - t) * np.array([c, s])
        assert np.hypot(*(straight - moved)) > 0.1
