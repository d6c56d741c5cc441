import numpy as np
import pytest

from radarslam.slam_report import pair_errors
from radarslam.trajectory import Trajectory2D
from radarslam.types import RelativePose


def test_pair_errors_are_the_offsets_from_the_true_relative_poses():
    """On a circle of radius 10 m at 0.1 rad/s, the true motion over dt is a chord."""
    t = np.linspace(0.0, 100.0, 2001)
    yaw = 0.1 * t
    gt = Trajectory2D(t, 10 * np.sin(yaw), 10 * (1 - np.cos(yaw)), np.angle(np.exp(1j * yaw)))
    offsets = np.array([[0.1, -0.2, 0.01], [0.0, 0.05, -0.02], [-0.3, 0.0, 0.0]])
    pairs = []
    for (t0, t1), off in zip([(5.0, 6.0), (40.0, 41.5), (62.0, 63.0)], offsets, strict=True):
        dyaw = 0.1 * (t1 - t0)
        chord = 2 * 10 * np.sin(dyaw / 2)
        true = np.array([chord * np.cos(dyaw / 2), chord * np.sin(dyaw / 2), dyaw])
        pairs.append(RelativePose(t0, t1, *(true + off), np.eye(3), 10.0, True))
    np.testing.assert_allclose(pair_errors(pairs, gt), offsets, atol=2e-4)
    assert pair_errors([], gt).shape == (0, 3)


def test_pair_errors_wrap_the_yaw():
    t = np.array([0.0, 1.0])
    gt = Trajectory2D(t, np.zeros(2), np.zeros(2), np.array([3.1, -3.1]))  # turned +0.083 rad
    pair = RelativePose(0.0, 1.0, 0.0, 0.0, 2 * np.pi - 0.1, np.eye(3), 10.0, True)  # unwrapped
    assert pair_errors([pair], gt)[0, 2] == pytest.approx(-0.1 - (2 * np.pi - 6.2), abs=1e-9)
