"""Loop constraints in the keyframe back-end: a consistent one closes the loop, a wrong one is
gated out."""

import math

import numpy as np
import pytest

from backend.slam import LOOP_GATE, LOOP_GATE_INFLATION, BackendParams, LoopConstraint, RadarSlam
from radarslam.types import RelativePose, between, wrap_angle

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


def full_gate(slam: RadarSlam, loop: LoopConstraint, guess: np.ndarray, pose_cov: np.ndarray):
    """The loop gate written out with both poses' covariances."""
    old = np.array(slam.graph.estimate_pose(loop.i))
    c, s = math.cos(old[2]), math.sin(old[2])
    rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    prior = rotation.T @ (slam.graph.marginal_covariance(loop.i) + pose_cov) @ rotation
    cov = LOOP_GATE_INFLATION * prior + loop.covariance
    error = np.array(loop.delta) - between(old, guess)
    error[2] = wrap_angle(error[2])
    return float(error @ np.linalg.solve(cov, error)) <= LOOP_GATE


def test_the_loop_gate_needs_the_old_pose_marginal_only_for_loops_it_may_reject():
    slam = drive()
    last = slam.estimates[-1]
    guess, pose_cov = np.array([last.x, last.y, last.yaw]), last.covariance + COV
    asked = []
    marginal = slam.graph.marginal_covariance
    slam.graph.marginal_covariance = lambda i=None: asked.append(i) or marginal(i)
    decisions = []
    for dx in np.linspace(-4.0, 4.0, 17):
        for dyaw in (-0.4, 0.0, 0.4):
            loop = LoopConstraint(
                0, STEPS, (float(dx), 0.5, dyaw), np.diag([0.1**2, 0.1**2, 0.01**2])
            )
            before = len(asked)
            decision = slam._loop_consistent(loop, guess, pose_cov)
            skipped = len(asked) == before
            assert decision == full_gate(slam, loop, guess, pose_cov)
            assert decision or not skipped  # a rejection always weighed the old pose
            decisions.append((decision, skipped))
    assert any(d and s for d, s in decisions)  # accepted without the old pose's marginal
    assert any(not d for d, _ in decisions)


def test_a_keyframe_is_due_once_the_streams_pass_its_late_buffer():
    slam = RadarSlam(BackendParams(use_gnss=False, use_landmarks=False, late_buffer_s=0.3))
    assert not slam.due()
    slam.add_scan(1.0, None, None)
    assert not slam.due() and not slam.due(1.29)
    assert slam.due(1.3)
    assert slam.advance(1.29) == [] and len(slam.advance(1.3)) == 1
    assert not slam.due(math.inf)
