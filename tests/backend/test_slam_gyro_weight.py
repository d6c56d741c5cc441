"""Beside a radar pair that agrees with it, the gyro factor carries the bias error its
neighbours share; beside one that does not, it keeps its own weight."""

from itertools import pairwise

import numpy as np
import pytest

from backend.gyro_bias import GyroBiasParams
from backend.slam import BackendParams, RadarSlam
from radarslam.types import GyroSample, RelativePose

RATE = 4.0  # Hz, a Navtech's scans
COV = np.diag([0.01**2, 0.01**2, 3e-4**2])
OWN = 25 * (0.002 * 0.01) ** 2  # white noise over a 0.25 s link: 25 samples of 0.002 rad/s


def gyro_variances(last_yaw: float, track_gyro_bias: bool = True) -> tuple[list[float], RadarSlam]:
    """Variances of the gyro factors of a 20 s straight drive at 4 Hz; the last pair's radar
    yaw is `last_yaw` (the gyro reads none)."""
    slam = RadarSlam(BackendParams(use_odometer=False, use_gnss=False, use_landmarks=False,
                                   track_gyro_bias=track_gyro_bias))  # fmt: skip
    variances: list[float] = []
    add_gyro = slam.graph.add_gyro
    slam.graph.add_gyro = lambda i, j, dyaw, var, kernel: (  # type: ignore[method-assign]
        variances.append(var),
        add_gyro(i, j, dyaw, var, kernel),
    )
    rng = np.random.default_rng(1)
    for t in np.arange(0.0, 21.0, 0.01):
        slam.add_gyro(GyroSample(float(t), float(rng.normal(0.0, 0.002)), 0.002))
    times = np.arange(0.0, 20.0 + 1e-9, 1.0 / RATE)
    slam.add_scan(0.0, None, None)
    for k, (t0, t1) in enumerate(pairwise(times)):
        yaw = last_yaw if k == len(times) - 2 else 0.0
        pair = RelativePose(float(t0), float(t1), 2.0, 0.0, yaw, COV, 20.0)
        slam.observe_pair(pair)
        slam.add_scan(float(t1), pair, None)
    slam.finish()
    return variances, slam


def test_an_agreeing_pair_adds_the_shared_bias_error():
    variances, slam = gyro_variances(0.0)
    shared = slam.gyro_bias.chain_variance(1.0 / RATE)
    assert shared > 10.0 * OWN
    assert variances[-1] == pytest.approx(OWN + shared, rel=0.3)


def test_a_disagreeing_pair_leaves_the_gyro_its_own_weight():
    agreeing, _ = gyro_variances(0.0)
    disagreeing, _ = gyro_variances(10 * 3e-4)  # 10 sigma of the pair
    assert disagreeing[-1] < 0.1 * agreeing[-1]
    assert disagreeing[-1] == pytest.approx(OWN, rel=0.3)  # with the bias's P dt^2
    assert disagreeing[:-1] == pytest.approx(agreeing[:-1])


def test_an_untracked_bias_shares_nothing_with_the_radar():
    variances, _ = gyro_variances(0.0, track_gyro_bias=False)
    initial = GyroBiasParams().initial_sigma ** 2 * RATE**-2  # compensate's P dt^2, untracked
    assert variances[-1] == pytest.approx(OWN + initial, rel=0.1)
