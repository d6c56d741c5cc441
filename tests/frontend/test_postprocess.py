import numpy as np
import pytest

from frontend.postprocess import (
    OnlinePostprocessor,
    PostprocessParams,
    filter_rotation,
    postprocess,
)


def smooth_motion(n=40, seed=0):
    rng = np.random.default_rng(seed)
    dyaw = 0.03 * np.sin(np.arange(n) / 6)
    dx = 3 + 0.02 * rng.standard_normal(n)
    return dx, dx * np.tan(dyaw / 2), dyaw


def test_rotation_outlier_replaced_by_filtered_neighbours():
    _, _, dyaw = smooth_motion()
    noisy = dyaw.copy()
    noisy[17] += 0.4
    out = filter_rotation(noisy, PostprocessParams())
    assert out[17] == pytest.approx(dyaw[17], abs=3e-3)
    np.testing.assert_allclose(np.delete(out, 17), np.delete(dyaw, 17), atol=2e-3)


def test_dx_outlier_and_dy_from_the_circle_arc_model():
    dx, dy, dyaw = smooth_motion()
    noisy_dx, noisy_dy = dx.copy(), dy + np.random.default_rng(1).normal(0, 0.02, len(dy))
    noisy_dx[9] = 9.0
    fdx, fdy, _ = postprocess(noisy_dx, noisy_dy, dyaw, np.ones(len(dx), bool))
    assert fdx[9] == pytest.approx(3.0, abs=0.05)
    np.testing.assert_allclose(fdy, fdx * np.tan(dyaw / 2), atol=1e-3)
    assert np.std(fdy - dy) < 0.5 * np.std(noisy_dy - dy)


def test_slip_keeps_the_measured_lateral_motion():
    dx, dy, dyaw = smooth_motion()
    slip = dy.copy()
    slip[20:26] += 0.8  # sideways slide the arc model cannot explain
    _, fdy, _ = postprocess(dx, slip, dyaw, np.ones(len(dx), bool))
    np.testing.assert_allclose(fdy[21:25], slip[21:25], atol=0.05)


def test_invalid_pairs_are_filled_from_neighbours():
    dx, dy, dyaw = smooth_motion()
    valid = np.ones(len(dx), bool)
    valid[12] = False
    broken = dx.copy()
    broken[12] = 0.0
    fdx, _, _ = postprocess(broken, dy, dyaw, valid)
    assert fdx[12] == pytest.approx(3.0, abs=0.1)


def test_online_equals_offline_with_the_declared_lag():
    dx, dy, dyaw = smooth_motion(seed=3)
    dyaw[15] += 0.3
    valid = np.ones(len(dx), bool)
    offline = np.column_stack(postprocess(dx, dy, dyaw, valid))
    stream, rows, lags = OnlinePostprocessor(), [], []
    for k in range(len(dx)):
        new = stream.push(dx[k], dy[k], dyaw[k], True)
        rows += new
        lags += [k - (len(rows) - 1)] if new else []
    rows += stream.flush()
    np.testing.assert_allclose(np.array(rows), offline, atol=1e-12)
    assert set(lags) == {stream.lag}


def uturn(onset: float = 0.3, end: float = 0.75, rate: float = 0.4444, n: int = 30, seed: int = 0):
    """Per-pair yaw of a straight, a U-turn at `rate` per pair starting `onset` of a pair before
    the first full pair and ending `end` of a pair after the last one, and a straight again."""
    truth = np.zeros(n)
    truth[10] = onset * rate
    truth[11:17] = rate
    truth[17] = end * rate
    noisy = truth + np.random.default_rng(seed).normal(0, 1e-3, n)
    return truth, noisy


def test_turn_edges_are_not_smeared_into_the_straights():
    # Each filter alone replaced an edge: the predictor fitted across the step lands halfway
    # (+-0.07 rad a pair before and after the turn), the median of five picks a partial pair.
    truth, noisy = uturn()
    out = filter_rotation(noisy, PostprocessParams())
    np.testing.assert_allclose(out, noisy, atol=1e-12)
    assert np.max(np.abs(np.cumsum(out - truth))) < 0.01


def test_uturn_with_invalid_edge_pairs_keeps_its_rotation():
    truth, noisy = uturn(onset=0.5, end=0.5)
    valid = np.ones(len(truth), bool)
    valid[[10, 17]] = False
    noisy[[10, 17]] = [0.9, -0.3]  # what a failed registration may return
    dx = np.full(len(truth), 1.5)
    _, _, out = postprocess(dx, dx * np.tan(noisy / 2), noisy, valid)
    assert np.sum(out) == pytest.approx(np.sum(truth), abs=0.01)
    assert np.max(np.abs(np.cumsum(out - truth))) < 0.01


def test_short_turn_of_two_pairs_is_kept():
    # A 90-degree street corner at speed: two full pairs and partial ones on either side; the
    # median of five made it half a turn.
    truth = np.zeros(20)
    truth[8:12] = [0.2, 0.6, 0.6, 0.17]
    noisy = truth + np.random.default_rng(2).normal(0, 1e-3, len(truth))
    out = filter_rotation(noisy, PostprocessParams())
    assert np.sum(out) == pytest.approx(np.sum(truth), abs=0.01)


def test_outlier_inside_a_turn_is_still_replaced():
    truth, noisy = uturn()
    noisy[13] += 0.15
    out = filter_rotation(noisy, PostprocessParams())
    assert out[13] == pytest.approx(truth[13], abs=5e-3)
    np.testing.assert_allclose(np.delete(out, 13), np.delete(noisy, 13), atol=1e-12)


def test_online_keeps_turn_edges_like_offline():
    truth, noisy = uturn(onset=0.5, end=0.5)
    valid = np.ones(len(truth), bool)
    valid[[10, 17]] = False
    dx = np.full(len(truth), 1.5)
    offline = np.column_stack(postprocess(dx, dx * np.tan(noisy / 2), noisy, valid))
    stream = OnlinePostprocessor()
    rows = [r for k in range(len(dx)) for r in stream.push(dx[k], 0.0, noisy[k], bool(valid[k]))]
    rows += stream.flush()
    np.testing.assert_allclose(np.array(rows)[:, 2], offline[:, 2], atol=1e-12)
