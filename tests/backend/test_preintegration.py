import numpy as np
import pytest

from backend.preintegration import (
    SampleGapError,
    StreamBuffer,
    distance_between,
    integrate_yaw,
    still_intervals,
    trapezoid_weights,
)
from radarslam.types import GyroSample, OdometerSample
from sim import sensors
from tests.conftest import straight

SIGMA = 0.002


def irregular_times(rng, start=0.0, end=3.0, mean_dt=0.01):
    """Sample times with jitter of +-40 % around a 100 Hz clock."""
    n = int((end - start) / mean_dt) + 1
    dt = mean_dt * rng.uniform(0.6, 1.4, n)
    return start + np.concatenate([[0.0], np.cumsum(dt[:-1])])


def gyro_samples(times, rate):
    return [GyroSample(float(t), float(rate(t)), SIGMA) for t in times]


def test_constant_rate_on_irregular_timestamps_is_exact(rng):
    samples = gyro_samples(irregular_times(rng), lambda t: 0.3)
    t0, t1 = 0.1234, 2.5678  # both between samples
    dyaw, _ = integrate_yaw(samples, t0, t1)
    assert dyaw == pytest.approx(0.3 * (t1 - t0), abs=1e-12)


def test_linear_ramp_is_integrated_exactly_with_partial_end_intervals(rng):
    times = irregular_times(rng)
    samples = gyro_samples(times, lambda t: 0.1 + 0.4 * t)
    t0, t1 = 0.5 * (times[10] + times[11]), times[200] + 0.3 * (times[201] - times[200])
    dyaw, _ = integrate_yaw(samples, t0, t1)
    assert dyaw == pytest.approx(0.1 * (t1 - t0) + 0.2 * (t1**2 - t0**2), abs=1e-12)


def test_bias_is_removed_over_the_interval_length(rng):
    samples = gyro_samples(irregular_times(rng), lambda t: 0.3 + 0.05)
    dyaw, _ = integrate_yaw(samples, 0.2, 1.7, bias=0.05)
    assert dyaw == pytest.approx(0.3 * 1.5, abs=1e-12)


def test_weights_sum_to_the_interval_and_ignore_samples_outside(rng):
    times = irregular_times(rng)
    weights = trapezoid_weights(times, 0.731, 1.402)
    assert weights.sum() == pytest.approx(1.402 - 0.731, abs=1e-14)
    inside = np.flatnonzero(weights)
    assert times[inside[0]] < 0.731 < times[inside[0] + 1]
    assert times[inside[-1] - 1] < 1.402 < times[inside[-1]]


def test_yaw_variance_matches_monte_carlo_of_the_simulated_gyro():
    traj = straight(2.0, 3.0)
    params = sensors.GyroParams(noise_sigma=SIGMA, bias_walk_sigma=0.0)
    t0, t1 = 0.503, 2.497
    draws = [
        integrate_yaw(sensors.gyro(traj, params, [], np.random.default_rng(s)), t0, t1)
        for s in range(800)
    ]
    increments, variances = np.array(draws).T
    # About SIGMA^2 * dt * T = 8e-8 rad^2 for 100 Hz over 2 s.
    assert variances[0] == pytest.approx(SIGMA**2 * 0.01 * (t1 - t0), rel=0.01)
    assert np.var(increments) == pytest.approx(variances[0], rel=0.15)


def test_bias_walk_adds_its_cubic_drift_term(rng):
    samples = gyro_samples(irregular_times(rng), lambda t: 0.0)
    _, white = integrate_yaw(samples, 0.5, 2.5)
    _, walked = integrate_yaw(samples, 0.5, 2.5, bias_walk_sigma=1e-3)
    assert walked - white == pytest.approx(1e-6 * 8.0 / 3.0, rel=1e-9)


def test_a_gap_longer_than_the_maximum_raises():
    times = np.concatenate([np.arange(0.0, 1.0, 0.01), np.arange(1.3, 2.0, 0.01)])
    samples = gyro_samples(times, lambda t: 0.1)
    with pytest.raises(SampleGapError) as gap:
        integrate_yaw(samples, 0.5, 1.5, max_gap_s=0.1)
    assert gap.value.start == pytest.approx(0.99) and gap.value.end == pytest.approx(1.3)
    assert integrate_yaw(samples, 0.5, 1.5, max_gap_s=0.5)[0] == pytest.approx(0.1)
    assert integrate_yaw(samples, 1.4, 1.9)[0] == pytest.approx(0.05)  # gap outside


def test_interval_ends_beyond_the_samples_hold_only_up_to_the_maximum_gap():
    samples = gyro_samples(np.arange(0.0, 1.0001, 0.01), lambda t: 0.2)
    assert integrate_yaw(samples, 0.5, 1.05, max_gap_s=0.1)[0] == pytest.approx(0.2 * 0.55)
    with pytest.raises(SampleGapError):
        integrate_yaw(samples, 0.5, 1.2, max_gap_s=0.1)
    with pytest.raises(SampleGapError):
        integrate_yaw([], 0.0, 1.0)


def odometer_samples(times, distance, speed, sigma=0.02):
    return [OdometerSample(float(t), float(distance(t)), float(speed(t)), sigma) for t in times]


def test_distance_is_interpolated_at_both_ends(rng):
    times = irregular_times(rng, mean_dt=0.02)
    samples = odometer_samples(times, lambda t: 2.0 * t, lambda t: 2.0)
    assert distance_between(samples, 0.317, 2.291)[0] == pytest.approx(2 * 1.974, abs=1e-12)
    # A non-linear cumulative distance: linear interpolation between the neighbouring samples.
    curved = odometer_samples(times, lambda t: t**2, lambda t: 2 * t)
    expected = np.interp(2.291, times, times**2) - np.interp(0.317, times, times**2)
    assert distance_between(curved, 0.317, 2.291)[0] == pytest.approx(expected, abs=1e-12)
    assert expected != pytest.approx(2.291**2 - 0.317**2, abs=1e-6)


def test_distance_beyond_the_last_sample_is_extrapolated_with_the_speed():
    samples = odometer_samples(np.arange(0.0, 1.0001, 0.02), lambda t: 3.0 * t, lambda t: 3.0)
    assert distance_between(samples, 0.9, 1.05)[0] == pytest.approx(3.0 * 0.15, abs=1e-12)


def test_distance_variance_matches_monte_carlo_of_the_simulated_odometer():
    traj = straight(2.0, 3.0)
    params = sensors.OdometerParams(noise_sigma=0.02, scale_error=0.0, slip_events_per_min=0.0)
    t0, t1 = 0.511, 2.487
    draws = [
        distance_between(sensors.odometer(traj, params, [], np.random.default_rng(s)), t0, t1)
        for s in range(800)
    ]
    distances, variances = np.array(draws).T
    assert np.mean(distances) == pytest.approx(2.0 * (t1 - t0), abs=1e-3)
    assert variances[0] == pytest.approx(0.02**2 * 0.02 * (t1 - t0), rel=0.03)
    assert np.var(distances) == pytest.approx(variances[0], rel=0.15)


def test_scale_sigma_adds_a_relative_distance_error():
    samples = odometer_samples(np.arange(0.0, 3.0, 0.02), lambda t: 2.0 * t, lambda t: 2.0, 0.0)
    distance, variance = distance_between(samples, 0.0, 2.5, scale_sigma=0.01)
    assert distance == pytest.approx(5.0)
    assert variance == pytest.approx((0.01 * 5.0) ** 2)


def test_buffer_inserts_late_samples_in_order_and_drops_too_late_ones():
    buffer: StreamBuffer[GyroSample] = StreamBuffer(buffer_s=0.5)
    for t in (0.0, 0.1, 0.3, 1.0):
        assert buffer.push(GyroSample(t, 0.0, SIGMA))
    assert buffer.push(GyroSample(0.6, 0.0, SIGMA))  # 0.4 s late: inside the buffer
    assert not buffer.push(GyroSample(0.2, 0.0, SIGMA))  # 0.8 s late
    assert not buffer.push(GyroSample(0.6, 1.0, SIGMA))  # duplicate time
    assert [s.t for s in buffer.window(-1.0, 2.0)] == [0.0, 0.1, 0.3, 0.6, 1.0]
    assert buffer.dropped == 2


def test_buffer_window_brackets_the_interval_and_prune_keeps_one_before():
    buffer: StreamBuffer[GyroSample] = StreamBuffer()
    rng = np.random.default_rng(5)
    times = irregular_times(rng)
    shuffled = times.copy()
    for k in range(0, len(times) - 4, 4):  # arrival order scrambled within groups of four
        shuffled[k : k + 4] = rng.permutation(times[k : k + 4])
    for t in shuffled:
        buffer.push(GyroSample(float(t), 0.1 + 0.4 * float(t), SIGMA))
    assert buffer.dropped == 0
    window = buffer.window(1.0, 2.0)
    assert window[0].t < 1.0 < window[1].t and window[-2].t < 2.0 < window[-1].t
    full = gyro_samples(times, lambda t: 0.1 + 0.4 * t)
    assert integrate_yaw(window, 1.0, 2.0) == pytest.approx(integrate_yaw(full, 1.0, 2.0))
    buffer.prune(1.0)
    assert buffer.window(-1.0, 1.5)[0].t == window[0].t
    assert len(buffer) == np.count_nonzero(times > 1.0) + 1


def test_still_intervals_are_runs_of_zero_speed_within_the_noise():
    times = np.arange(0.0, 10.0, 0.02)
    speed = np.where((times > 2.0) & (times < 5.0), 1.0, 0.0)
    speed[np.searchsorted(times, 8.0)] = 0.5  # a nudge splits the second stop
    speed += np.random.default_rng(0).normal(0.0, 0.02, len(times))
    samples = [
        OdometerSample(float(t), 0.0, float(v), 0.02) for t, v in zip(times, speed, strict=True)
    ]
    runs = still_intervals(samples, min_duration=1.0)
    np.testing.assert_allclose(runs, [(0.0, 2.0), (5.0, 7.98), (8.02, 9.98)], atol=1e-9)
    assert still_intervals(samples, min_duration=2.5) == [pytest.approx((5.0, 7.98))]
    gap = samples[:60] + samples[70:100]  # 0.2 s without samples at t = 1.2 s
    assert still_intervals(gap, min_duration=0.5) == [
        pytest.approx((0.0, 1.18)),
        pytest.approx((1.4, 1.98)),
    ]
    assert still_intervals([], min_duration=1.0) == []
