"""Shared fakes: hand-made scenes and trajectories with known geometry."""

from __future__ import annotations

import numpy as np
import pytest

from sim.motion import MotionParams, MotionSegment, simulate_motion
from sim.scenes import Kind, SceneBuilder


def point_scene(points, rcs: float = 1.0, kind: Kind = Kind.POLE):
    """Isolated point scatterers (as landmarks without an occluding radius)."""
    b = SceneBuilder()
    for x, y in points:
        b.landmark(x, y, 0.0, rcs, kind)
    return b.build("points")


def straight(speed: float, duration: float, yaw: float = 0.0):
    params = MotionParams(dt=0.01, smoothing_s=0.0)
    return simulate_motion(
        [MotionSegment(duration, speed)], duration, params, np.random.default_rng(0), (0, 0, yaw)
    )


@pytest.fixture
def rng():
    return np.random.default_rng(1234)
