import numpy as np
import pytest

from backend.gyro_bias import GyroBiasParams, GyroBiasTracker

GYRO_VAR = 2e-4**2  # rad^2 over 1 s: 0.002 rad/s per sample at 100 Hz
RADAR_VAR = 3e-3**2  # rad^2 per pair


def feed(tracker, bias_of_t, turn_of_t, n, rng, start=0.0, radar_outliers=()):
    """n one-second pairs; the gyro reads turn + bias, the radar reads turn (plus outliers)."""
    checks = []
    for k in range(n):
        t0, t1 = start + k, start + k + 1.0
        turn = turn_of_t(t0)
        gyro = turn + bias_of_t(t0) + rng.normal(0, np.sqrt(GYRO_VAR))
        radar = (
            turn
            + rng.normal(0, np.sqrt(RADAR_VAR))
            + (radar_outliers[k] if k < len(radar_outliers) else 0.0)
        )
        checks.append(tracker.observe(t0, t1, (gyro, GYRO_VAR), (radar, RADAR_VAR)))
    return checks


def test_converges_to_a_constant_bias():
    rng = np.random.default_rng(0)
    tracker = GyroBiasTracker()
    feed(tracker, lambda t: 2e-3, lambda t: 0.1 * np.sin(t / 10), 200, rng)
    assert tracker.bias == pytest.approx(2e-3, abs=5e-4)
    assert tracker.steps == 0
    assert np.sqrt(tracker.variance) < 1e-3


def test_a_step_is_found_within_the_run_and_followed():
    rng = np.random.default_rng(1)
    tracker = GyroBiasTracker()
    bias = lambda t: 0.0 if t < 60 else 0.02  # noqa: E731
    checks = feed(tracker, bias, lambda t: 0.05, 100, rng)
    steps = [c for c in checks if c.step is not None]
    assert len(steps) == 1 and tracker.steps == 1
    assert 60 < steps[0].t <= 60 + GyroBiasParams().step_run + 1
    assert steps[0].step == pytest.approx(0.02, abs=3e-3)
    assert "bias step" in steps[0].detail
    assert tracker.bias == pytest.approx(0.02, abs=1e-3)
    # Intervals before the onset keep the old bias; later ones get the new one.
    assert tracker.bias_at(59.5) == pytest.approx(0.0, abs=1e-3)
    assert tracker.bias_at(61.0) == pytest.approx(0.02, abs=1e-3)
    dyaw, var = tracker.compensate(80.0, 81.0, 0.07, GYRO_VAR)
    assert dyaw == pytest.approx(0.05, abs=1e-3) and var > GYRO_VAR


def test_erratic_radar_outliers_are_not_a_step():
    rng = np.random.default_rng(2)
    tracker = GyroBiasTracker()
    feed(tracker, lambda t: 0.0, lambda t: 0.0, 60, rng)
    outliers = [0.05, -0.04, 0.08, -0.06, 0.03, -0.07]  # a misjudged U-turn
    checks = feed(
        tracker, lambda t: 0.0, lambda t: 0.3, 6, rng, start=60.0, radar_outliers=outliers
    )
    assert all(c.step is None for c in checks)
    assert all(c.nis > 10 for c in checks)
    assert tracker.steps == 0 and abs(tracker.bias) < 1e-3


def test_out_of_order_and_empty_intervals_are_ignored():
    tracker = GyroBiasTracker()
    assert tracker.observe(1.0, 2.0, (0.0, GYRO_VAR), (0.0, RADAR_VAR)) is not None
    assert tracker.observe(0.5, 1.5, (0.0, GYRO_VAR), (0.0, RADAR_VAR)) is None
    assert tracker.observe(3.0, 3.0, (0.0, GYRO_VAR), (0.0, RADAR_VAR)) is None


def test_standstills_give_the_bias_but_a_turn_on_the_spot_is_not_taken():
    rng = np.random.default_rng(3)
    tracker = GyroBiasTracker()
    bias, still_s = 1.5e-3, 25.0
    for k in range(4):  # stops of 25 s, 5 s apart
        t0 = 30.0 * k
        yaw = bias * still_s + rng.normal(0, np.sqrt(GYRO_VAR * still_s))
        assert tracker.observe_still(t0, t0 + still_s, (yaw, GYRO_VAR * still_s))
    assert tracker.bias == pytest.approx(bias, abs=1e-4)
    assert np.sqrt(tracker.variance) < 1e-4
    # skid steering: 90 degrees on the spot in 10 s, wheels still
    assert not tracker.observe_still(130.0, 140.0, (np.pi / 2, GYRO_VAR * 10.0))
    assert tracker.bias == pytest.approx(bias, abs=1e-4) and tracker.steps == 0
    assert not tracker.observe_still(100.0, 125.0, (0.0, GYRO_VAR))  # older than the last one


def chain_errors(runs=40, rate=4.0, settle=200.0, window=100.0, seed=0):
    """Yaw errors of chains of bias-compensated gyro increments over `window` seconds, with the
    tracker following a walking bias against a radar; and the chains' variances as modelled:
    per link, and with the links' shared bias error."""
    rng = np.random.default_rng(seed)
    walk, dt = GyroBiasParams().walk_sigma, 1.0 / rate
    gyro_var, radar_var = (1e-4) ** 2, (3e-4) ** 2  # per 0.25 s, as a 4 Hz radar and gyro
    errors, per_link, chained = [], [], []
    for _ in range(runs):
        tracker, bias, error = GyroBiasTracker(), 1e-3, 0.0
        link_var = chain_var = 0.0
        for k in range(int((settle + window) * rate)):
            t0 = k * dt
            bias += rng.normal(0.0, walk * np.sqrt(dt))
            gyro = bias * dt + rng.normal(0.0, np.sqrt(gyro_var))
            radar = rng.normal(0.0, np.sqrt(radar_var))
            tracker.observe(t0, t0 + dt, (gyro, gyro_var), (radar, radar_var))
            if t0 >= settle:  # the chain: compensated with the bias as tracked so far
                value, var = tracker.compensate(t0, t0 + dt, gyro, gyro_var)
                error += value
                link_var += var
                chain_var += var + tracker.chain_variance(dt)
        errors.append(error)
        per_link.append(link_var)
        chained.append(chain_var)
    return np.var(errors), np.mean(per_link), np.mean(chained)


def test_a_chain_of_increments_shares_the_bias_error():
    actual, per_link, chained = chain_errors()
    assert per_link < 0.2 * actual  # independent links: several times too confident
    assert 0.5 * actual < chained < 2.0 * actual


def test_the_shared_bias_error_vanishes_for_links_longer_than_its_correlation():
    tracker = GyroBiasTracker()
    tracker.variance = 1e-8  # tau = P / q = 4 s with the default walk
    assert tracker.chain_variance(0.25) == pytest.approx((8.0 - 0.25) * 1e-8 * 0.25)
    assert tracker.chain_variance(30.0) == 0.0  # a stop-to-stop link: P dt^2 already covers it
