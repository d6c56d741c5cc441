"""Fixes that fail the gate for 20 s mean the prediction is off: from then on every fix is
taken until one passes again. A multipath jump of a few seconds stays out."""

import numpy as np
import pytest

from backend.slam import GNSS_RELOCK_S, BackendParams, RadarSlam
from radarslam.types import GnssPosition, RelativePose

SPEED = 5.0  # m/s, one radar scan a second, driving east
COV = np.diag([0.01**2, 0.01**2, 1e-4**2])


def rejected_fixes(jump_from: float, jump_to: float, duration: float = 120.0) -> RadarSlam:
    """Fixes 30 m north of the road between `jump_from` and `jump_to` (s)."""
    slam = RadarSlam(BackendParams(use_gyro=False, use_odometer=False, use_landmarks=False))
    slam.add_scan(0.0, None, None)
    for t in np.arange(1.0, duration + 1e-9, 1.0):
        north = 30.0 if jump_from <= t < jump_to else 0.0
        slam.add_gnss(GnssPosition(float(t), SPEED * float(t), north, 0.25 * np.eye(2)))
        pair = RelativePose(float(t - 1.0), float(t), SPEED, 0.0, 0.0, COV, 20.0)
        slam.add_scan(float(t), pair, None)
    slam.finish()
    return slam


def test_a_five_second_jump_is_rejected():
    slam = rejected_fixes(60.0, 65.0)
    assert slam.counters.gnss_rejected == 5
    assert slam.estimates[-1].y == pytest.approx(0.0, abs=0.5)


def test_a_lasting_disagreement_is_taken_after_the_relock_time():
    slam = rejected_fixes(60.0, 1e9)
    assert slam.counters.gnss_rejected == pytest.approx(GNSS_RELOCK_S, abs=1)
    assert slam.counters.gnss_used >= 119 - GNSS_RELOCK_S - 1
