"""Loop constraints in the keyframe back-end: a consistent one closes the loop, a wrong one is
gated out."""

import math

import numpy as np
import pytest

from backend.slam import BackendParams, LoopConstraint, RadarSlam
from radarslam.types import RelativePose, between

STEPS = 40  # keyframes round a circle of 40 m circumference
YAW_ERROR = 0.006  # rad per step of radar yaw error: about 14 degrees of drift round the loop
COV = np.diag([0.05**2, 0.05**2, 0.01**2])


def drive(loop_delta=None) -> RadarSlam:
    slam = RadarSlam(BackendParams(use_gyro=False, use_odometer=False, use_gnss=False,
                                   use_landmarks=False))  # fmt: skip
    turn = 2 * math.pi / STEPS
    step = (2 * math.sin(turn / 2) / turn, 0.0, turn)  # chord of a unit arc
    slam.add_scan(0.0, None, None)
    for k in range(1, STEPS + 1):
        if k == STEPS and loop_delta is not None:
            slam.add_loop(LoopConstraint(0, STEPS, loop_delta, np.diag([0.1**2, 0.1**2, 0.01**2])))
        rel = _pair(k, step)
        slam.add_scan(float(k), rel, None)
    slam.finish()
    return slam


def _pair(k, step):
    return RelativePose(k - 1.0, float(k), step[0], step[1], step[2] + YAW_ERROR, COV, 20.0)


def final_error(slam: RadarSlam) -> float:
    last = slam.estimates[-1]
    return float(np.hypot(last.x, last.y))


def test_a_true_loop_pulls_the_last_pose_home():
    drifted = drive()
    closed = drive((0.0, 0.0, 0.0))
    assert final_error(drifted) > 1.0
    assert closed.counters.loop_closures == 1 and closed.counters.loops_rejected == 0
    assert final_error(closed) < 0.25 * final_error(drifted)


def test_a_contradicting_loop_is_rejected():
    slam = drive((30.0, -20.0, 2.0))
    assert slam.counters.loop_closures == 0 and slam.counters.loops_rejected == 1
    assert final_error(slam) == pytest.approx(final_error(drive()), rel=1e-6)


def test_between_inverts_compose():
    a, b = np.array([1.0, 2.0, 0.5]), np.array([-3.0, 4.0, -2.9])
    d = between(a, b)
    c, s = math.cos(a[2]), math.sin(a[2])
    assert a[0] + c * d[0] - s * d[1] == pytest.approx(b[0])
    assert a[1] + s * d[0] + c * d[1] == pytest.approx(b[1])
    assert math.isclose(math.remainder(a[2] + d[2] - b[2], 2 * math.pi), 0.0, abs_tol=1e-12)
