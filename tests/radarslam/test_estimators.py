"""The dropout estimators' EKF consistency measure."""

import numpy as np
import pytest

from radarslam.estimators import NEES_BOUNDS, nees_in_bounds
from radarslam.trajectory import Trajectory2D
from radarslam.types import PoseEstimate


def _poses(scale: float, n: int = 4000) -> tuple[list[PoseEstimate], Trajectory2D]:
    """Estimates whose errors are drawn with `scale` times the covariance they claim."""
    rng = np.random.default_rng(0)
    t = np.linspace(0.0, 100.0, n)
    gt = Trajectory2D(t, np.cos(t / 10), np.sin(t / 10), t / 10)
    cov = np.diag([0.04, 0.09, 0.01])
    errors = rng.multivariate_normal(np.zeros(3), scale * cov, n)
    poses = [
        PoseEstimate(ti, x + e[0], y + e[1], yaw + e[2], cov)
        for ti, x, y, yaw, e in zip(t, gt.x, gt.y, gt.yaw, errors, strict=True)
    ]
    return poses, gt


def test_a_consistent_filter_is_in_bounds_95_percent_of_the_time():
    assert NEES_BOUNDS == pytest.approx((0.2158, 9.3484), abs=1e-3)
    assert nees_in_bounds(*_poses(1.0)) == pytest.approx(0.95, abs=0.01)


def test_overconfident_and_overcautious_filters_fall_short():
    assert nees_in_bounds(*_poses(4.0)) < 0.75
    assert nees_in_bounds(*_poses(0.05)) < 0.75


def test_poses_outside_the_truth_are_not_counted():
    poses, gt = _poses(1.0, 10)
    late = [PoseEstimate(500.0, 0.0, 0.0, 0.0, np.eye(3))]
    assert nees_in_bounds(late, gt) is None
    assert nees_in_bounds(poses + late, gt) == nees_in_bounds(poses, gt)
