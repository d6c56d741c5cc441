"""The post-processing's filtered pairs carry how far it moved them."""

import numpy as np
import pytest

from radarslam.slam import FILLED_PAIR_INFLATION, HeldScan, PairSmoother
from radarslam.types import RelativePose

COV = np.diag([1e-4, 1e-4, 1e-6])


def smoothed(
    dx: list[float], valid: list[bool], dy: list[float] | None = None
) -> list[RelativePose]:
    smoother = PairSmoother(enabled=True)
    out: list[HeldScan] = []
    dy = dy or [0.0] * len(dx)
    for k, (d, side, ok) in enumerate(zip(dx, dy, valid, strict=True)):
        pair = RelativePose(float(k), float(k + 1), d, side, 0.0, COV, 20.0 if ok else 1.0, ok)
        out += smoother.push(HeldScan(float(k + 1), pair, None))
    out += smoother.flush()
    return [held.radar for held in out if held.radar is not None]


def test_a_pair_the_filter_moves_is_as_uncertain_as_the_move():
    # A 3 m jump in a steady 5 m per scan: the median filter puts it back at 5 m.
    pairs = smoothed([5.0] * 4 + [8.0] + [5.0] * 5, [True] * 10)
    moved = pairs[4]
    assert moved.dx == pytest.approx(5.0)
    assert moved.covariance[0, 0] == pytest.approx(COV[0, 0] + 9.0)
    assert moved.covariance[2, 2] == pytest.approx(COV[2, 2])
    assert all(np.array_equal(p.covariance, COV) for k, p in enumerate(pairs) if k != 4)


def test_a_filled_pair_is_as_uncertain_as_its_gap_to_the_flagged_measurement():
    pairs = smoothed([5.0] * 4 + [6.0] + [5.0] * 5, [True] * 4 + [False] + [True] * 5)
    filled = pairs[4]
    assert filled.filled and filled.dx == pytest.approx(5.0)
    assert filled.covariance[0, 0] == pytest.approx(FILLED_PAIR_INFLATION * COV[0, 0] + 1.0)


@pytest.mark.parametrize(("side", "inflated"), [(0.02, False), (0.1, True)])
def test_only_a_move_beyond_three_sigma_enters_the_covariance(side, inflated):
    # Driving straight, dy = dx tan(phi / 2) = 0 replaces a sideways step short of slip (0.15 m).
    pairs = smoothed([5.0] * 10, [True] * 10, [0.0] * 4 + [side] + [0.0] * 5)
    assert pairs[4].dy == pytest.approx(0.0)
    expected = COV[1, 1] + (side**2 if inflated else 0.0)  # sigma 1 cm
    assert pairs[4].covariance[1, 1] == pytest.approx(expected)
