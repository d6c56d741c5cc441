"""Health monitor: liveness, stuck/NaN values, NIS windows, GNSS, radar odometry, hysteresis."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.stats import chi2

from fusion.health import (
    Check,
    HealthEvent,
    HealthMonitor,
    HealthState,
    SensorHealthParams,
    Stream,
    chi2_upper,
    default_params,
    horizontal_sigma,
)
from radarslam.types import FixStatus, GnssFix, GyroSample, OdometerSample, RelativePose

OK, DEGRADED, FAILED, RECOVERING = (
    HealthState.OK,
    HealthState.DEGRADED,
    HealthState.FAILED,
    HealthState.RECOVERING,
)
GNSS_COV = (0.25, 0.0, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0, 1.0)  # 0.5 m horizontal sigma


def fix(t: float, status: FixStatus = FixStatus.FIX, cov=GNSS_COV) -> GnssFix:
    if status is FixStatus.NO_FIX:
        return GnssFix(t, math.nan, math.nan, math.nan, status, (0.0,) * 9)
    return GnssFix(t, 49.0 + 1e-6 * t, 8.0 + 1e-6 * t, 100.0, status, cov)


def pair(t1: float, quality: float = 20.0, valid: bool = True, dx: float = 1.0) -> RelativePose:
    return RelativePose(t1 - 0.25, t1, dx + 1e-3 * t1, 0.0, 0.001, np.eye(3) * 1e-4, quality, valid)


def transitions(monitor: HealthMonitor, sensor: str) -> list[tuple[HealthState, HealthState]]:
    return [(e.old_state, e.new_state) for e in monitor.events if e.sensor == sensor]


def first_event(monitor: HealthMonitor, sensor: str, state: HealthState) -> HealthEvent:
    return next(e for e in monitor.events if e.sensor == sensor and e.new_state is state)


# --- parameters ----------------------------------------------------------------------------------


def test_default_streams_and_timeouts():
    params = default_params()
    assert set(params) == {s.value for s in Stream}
    assert params["gyro"].timeout_s == 0.1
    assert params["odometer"].timeout_s == 0.2
    assert params["gnss"].timeout_s == 2.5
    assert params["radar"].timeout_s == 2.5
    assert HealthMonitor().sensors == tuple(s.value for s in Stream)


def test_bad_names_and_params_are_rejected():
    with pytest.raises(ValueError, match="lidar"):
        default_params(["gyro", "lidar"])
    with pytest.raises(ValueError, match="nis_probability"):
        SensorHealthParams(nis_probability=1.0)
    with pytest.raises(ValueError, match="stuck_count"):
        SensorHealthParams(stuck_count=1)
    monitor = HealthMonitor(default_params(["gyro"]))
    with pytest.raises(KeyError, match="gnss"):
        monitor.observe_gnss(fix(0.0))
    with pytest.raises(ValueError, match="dof"):
        monitor.report_nis("gyro", 0.0, 1.0, dof=0)


def test_chi2_bound_and_horizontal_sigma():
    assert chi2_upper(0.99, 2) == pytest.approx(chi2.ppf(0.99, 2))
    assert math.isinf(chi2_upper(1.0, 2))
    assert horizontal_sigma((4.0, 0, 0, 0, 1.0, 0, 0, 0, 9.0)) == pytest.approx(2.0)
    assert horizontal_sigma((0.0,) * 9) == 0.0


# --- liveness ------------------------------------------------------------------------------------


def test_per_sensor_timeouts_fail_at_their_own_time():
    """Gyro (100 Hz, 0.1 s) and odometer (50 Hz, 0.2 s) both go silent after t = 1 s."""
    monitor = HealthMonitor(default_params(["gyro", "odometer"]))
    for k in range(1, 101):
        t = k / 100
        monitor.observe_gyro(GyroSample(t, 0.01 * math.sin(t * k), 0.002))
        if k % 2 == 0:
            monitor.observe_odometer(OdometerSample(t, 5.0 * t, 5.0 + 0.01 * math.cos(k), 0.02))
        monitor.tick(t)
    assert monitor.events == []
    for k in range(101, 131):
        monitor.tick(k / 100)
        if k == 115:
            assert monitor.state("gyro") is FAILED
            assert monitor.state("odometer") is DEGRADED  # late (3 periods) but not timed out
    gyro_failed = first_event(monitor, "gyro", FAILED)
    odometer_failed = first_event(monitor, "odometer", FAILED)
    assert gyro_failed.t == pytest.approx(1.11)  # first tick with a gap over 0.1 s
    assert odometer_failed.t == pytest.approx(1.21)
    assert "timeout" in gyro_failed.reason and "0.1 s" in gyro_failed.reason
    # late first: three median periods of silence make the stream DEGRADED before the timeout
    assert first_event(monitor, "gyro", DEGRADED).t == pytest.approx(1.04)
    assert first_event(monitor, "odometer", DEGRADED).t == pytest.approx(1.07)


def test_a_stream_never_heard_times_out_from_the_monitor_start():
    monitor = HealthMonitor(default_params(["gyro", "gnss"]))
    for k in range(0, 300):
        monitor.observe_gyro(GyroSample(10.0 + k / 100, 0.001 * math.sin(k), 0.002))
        monitor.tick()
    failed = first_event(monitor, "gnss", FAILED)
    assert failed.t == pytest.approx(12.51)
    assert monitor.state("gyro") is OK


def test_radar_blackout_is_degraded_within_one_second_and_fails_at_the_timeout():
    monitor = HealthMonitor(default_params(["radar"]))
    scans = [k * 0.25 for k in range(41)]  # 4 Hz up to t = 10 s, then a blackout
    for t in scans:
        monitor.observe_scan(t)
        monitor.tick(t)
    for k in range(1, 80):
        monitor.tick(10.0 + k * 0.05)
    degraded = first_event(monitor, "radar", DEGRADED)
    onset = 10.25  # the first missing scan
    assert degraded.t - onset <= 1.0
    assert degraded.t == pytest.approx(10.4)  # first tick after 1.5 periods (0.375 s) of silence
    assert "late" in degraded.reason
    assert first_event(monitor, "radar", FAILED).t == pytest.approx(12.4)  # degraded for 2 s
    assert monitor.status("radar").rate_hz == pytest.approx(4.0)


def test_a_sustained_rate_drop_is_degraded_when_a_floor_is_set():
    monitor = HealthMonitor({"radar": SensorHealthParams(timeout_s=2.5, min_rate_hz=2.0)})
    times = [k * 0.25 for k in range(40)] + [10.0 + k for k in range(1, 16)]
    for t in times:
        monitor.observe_scan(t)
    degraded = first_event(monitor, "radar", DEGRADED)
    # the median of 20 intervals passes 0.5 s when 10 of them are 1 s: (0.25 + 1) / 2 -> 1.6 Hz
    assert degraded.t == 20.0 and "rate 1.60 Hz below 2 Hz" in degraded.reason


# --- values --------------------------------------------------------------------------------------


def test_stuck_gyro_is_degraded_on_the_fiftieth_identical_sample():
    monitor = HealthMonitor(default_params(["gyro"]))
    for k in range(1, 11):
        monitor.observe_gyro(GyroSample(k / 100, 0.001 * k, 0.002))
    for k in range(11, 60):  # 49 identical samples
        monitor.observe_gyro(GyroSample(k / 100, 0.0125, 0.002))
    assert monitor.state("gyro") is OK
    monitor.observe_gyro(GyroSample(0.60, 0.0125, 0.002))  # the 50th
    event = monitor.drain_events()[-1]
    assert (event.new_state, event.t) == (DEGRADED, pytest.approx(0.60))
    assert "stuck" in event.reason and "50 samples" in event.reason
    monitor.observe_gyro(GyroSample(0.61, 0.0126, 0.002))
    assert monitor.state("gyro") is RECOVERING


def test_nan_values_are_degraded_with_a_reason():
    monitor = HealthMonitor(default_params(["gyro", "odometer"]))
    monitor.observe_gyro(GyroSample(0.01, 0.001, 0.002))
    monitor.observe_gyro(GyroSample(0.02, math.nan, 0.002))
    monitor.observe("odometer", 0.02, np.array([1.0, math.inf]))
    events = monitor.drain_events()
    assert [(e.sensor, e.new_state) for e in events] == [
        ("gyro", DEGRADED),
        ("odometer", DEGRADED),
    ]
    assert all("nan: non-finite value" in e.reason for e in events)
    assert monitor.status("gyro").reasons == ("nan: non-finite value [nan]",)


# --- innovations ---------------------------------------------------------------------------------


def feed_gyro_nis(monitor: HealthMonitor, nis: np.ndarray, t0: float) -> float:
    t = t0
    for k, value in enumerate(nis):
        t = t0 + k / 100
        monitor.observe_gyro(GyroSample(t, 1e-3 * math.sin(t * 7.0), 0.002))
        monitor.report_nis("gyro", t, float(value), dof=1)
    return t


def test_chi2_nis_stays_ok_and_a_gnss_jump_trips_on_its_first_fix():
    rng = np.random.default_rng(7)
    gyro = HealthMonitor(default_params(["gyro"]))
    feed_gyro_nis(gyro, rng.chisquare(1, 2000), 0.01)
    assert gyro.events == []
    monitor = HealthMonitor(default_params(["gnss"]))
    for k, value in enumerate(rng.chisquare(2, 2000)):
        t = k * 0.2
        monitor.observe_gnss(fix(t))
        monitor.report_nis("gnss", t, float(value), dof=2)
    assert monitor.events == []
    # the windowed mean's bound is chi2.ppf(p, W * dof) / W
    assert monitor.status("gnss").nis_bound == pytest.approx(chi2.ppf(1 - 1e-5, 20) / 10)
    t_jump = 400.0
    monitor.observe_gnss(fix(t_jump))
    monitor.report_nis("gnss", t_jump, 900.0, dof=2)  # a 30 m jump seen with a 1 m sigma
    (event,) = monitor.drain_events()
    assert (event.sensor, event.new_state, event.t) == ("gnss", DEGRADED, t_jump)
    assert "nis" in event.reason and "gate" in event.reason


def test_the_windowed_nis_false_alarm_rate_is_low():
    """Per-evaluation false-alarm rate of the windowed test at the GNSS defaults (p = 1 - 1e-5)."""
    rng = np.random.default_rng(11)
    params = replace(default_params(["gnss"])["gnss"], timeout_s=1e9)
    monitor = HealthMonitor({"gnss": params})
    values = rng.chisquare(2, 30_000)
    alarms = 0
    for k, value in enumerate(values):
        monitor.report_nis("gnss", k * 0.2, float(value), dof=2)
        alarms += any(r.startswith(f"{Check.NIS}:") for r in monitor.status("gnss").reasons)
    assert alarms / len(values) <= 1e-4


def test_a_sustained_moderate_nis_rise_is_caught_within_ten_seconds_but_single_outliers_are_not():
    rng = np.random.default_rng(5)
    monitor = HealthMonitor(default_params(["gyro"]))
    quiet = rng.chisquare(1, 3000)
    quiet[::250] = 25.0  # single outliers just under the 1-dof gate (28.4), 2.5 s apart
    t = feed_gyro_nis(monitor, quiet, 0.01)
    assert monitor.events == []
    onset = t + 0.01
    feed_gyro_nis(monitor, 1.5 * rng.chisquare(1, 1000), onset)  # NIS mean up by 50 %
    degraded = first_event(monitor, "gyro", DEGRADED)
    assert onset < degraded.t < onset + 10.0
    assert "mean NIS" in degraded.reason


def test_an_outlier_beyond_the_gate_does_not_hold_the_window_bad():
    rng = np.random.default_rng(2)
    monitor = HealthMonitor(default_params(["gnss"]))
    for k, value in enumerate(rng.chisquare(2, 20)):
        monitor.observe_gnss(fix(float(k)))
        monitor.report_nis("gnss", float(k), float(value), dof=2)
    monitor.report_nis("gnss", 20.0, 900.0, dof=2)
    assert monitor.state("gnss") is DEGRADED
    monitor.observe_gnss(fix(21.0))
    monitor.report_nis("gnss", 21.0, 2.0, dof=2)
    assert monitor.state("gnss") is RECOVERING  # the 900 never entered the window


# --- GNSS ----------------------------------------------------------------------------------------


def test_gnss_no_fix_fails_after_fail_after_s_and_recovers_after_recover_after_s():
    monitor = HealthMonitor(default_params(["gnss"]))  # fail after 3 s, recover after 5 s
    for t in range(0, 40):
        monitor.observe_gnss(fix(float(t), FixStatus.NO_FIX if 10 <= t < 20 else FixStatus.FIX))
        monitor.tick(float(t))
        if t == 24:
            assert monitor.state("gnss") is RECOVERING  # 4 s of good fixes are not enough
    events = monitor.events
    assert [(e.t, e.old_state, e.new_state) for e in events] == [
        (10.0, OK, DEGRADED),
        (13.0, DEGRADED, FAILED),
        (20.0, FAILED, RECOVERING),
        (25.0, RECOVERING, OK),
    ]
    assert "no_fix" in events[0].reason
    assert events[1].reason.startswith("bad for 3.00 s")
    assert events[3].reason == "good for 5.00 s"
    assert monitor.drain_events() == events and monitor.drain_events() == []


def test_a_relapse_while_recovering_returns_to_failed():
    monitor = HealthMonitor(default_params(["gnss"]))
    statuses = [FixStatus.FIX] * 5 + [FixStatus.NO_FIX] * 4 + [FixStatus.FIX] * 2
    statuses += [FixStatus.NO_FIX] + [FixStatus.FIX] * 6
    for t, status in enumerate(statuses):
        monitor.observe_gnss(fix(float(t), status))
    assert transitions(monitor, "gnss") == [
        (OK, DEGRADED),
        (DEGRADED, FAILED),
        (FAILED, RECOVERING),
        (RECOVERING, FAILED),
        (FAILED, RECOVERING),
        (RECOVERING, OK),
    ]
    relapse = monitor.events[3]
    assert relapse.t == 11.0 and relapse.reason.startswith("relapse: no_fix")


def test_gnss_covariance_and_fix_status_degrade():
    params = default_params(["gnss"])["gnss"]
    monitor = HealthMonitor({"gnss": params})
    monitor.observe_gnss(fix(0.0))
    big = (64.0, 0.0, 0.0, 0.0, 64.0, 0.0, 0.0, 0.0, 100.0)  # 8 m > 5 m
    monitor.observe_gnss(fix(1.0, cov=big))
    (event,) = monitor.drain_events()
    assert event.new_state is DEGRADED and "horizontal sigma 8.00 m" in event.reason
    strict = HealthMonitor({"gnss": SensorHealthParams(min_fix_status=FixStatus.SBAS_FIX)})
    strict.observe_gnss(fix(0.0, FixStatus.SBAS_FIX))
    assert strict.state("gnss") is OK
    strict.observe_gnss(fix(1.0, FixStatus.FIX))
    assert strict.state("gnss") is DEGRADED
    assert "status FIX below SBAS_FIX" in strict.events[-1].reason


# --- radar odometry ------------------------------------------------------------------------------


def test_radar_odometry_invalid_pair_degrades_and_valid_pairs_recover():
    monitor = HealthMonitor(default_params(["radar_odometry"]))  # recover after 3 s
    for k in range(1, 9):
        monitor.observe_radar_odometry(pair(0.25 * k))
    monitor.observe_radar_odometry(pair(2.25, quality=3.0, valid=False))
    (event,) = monitor.drain_events()
    assert (event.new_state, event.t) == (DEGRADED, 2.25)
    assert "invalid" in event.reason and "2.000-2.250" in event.reason
    for k in range(10, 30):
        monitor.observe_radar_odometry(pair(0.25 * k))
    assert transitions(monitor, "radar_odometry")[1:] == [(DEGRADED, RECOVERING), (RECOVERING, OK)]
    assert first_event(monitor, "radar_odometry", OK).t == pytest.approx(2.5 + 3.0)


def test_radar_odometry_low_quality_over_the_window_degrades():
    monitor = HealthMonitor(default_params(["radar_odometry"]))  # mean of 5 below 8
    for k, quality in enumerate([20.0, 20.0, 20.0, 7.0, 20.0, 20.0], start=1):
        monitor.observe_radar_odometry(pair(0.25 * k, quality))
    assert monitor.events == []  # one weak pair does not pull the mean under 8
    for k in range(7, 12):
        monitor.observe_radar_odometry(pair(0.25 * k, quality=7.0))
    degraded = first_event(monitor, "radar_odometry", DEGRADED)
    assert degraded.t == pytest.approx(0.25 * 11)  # (20, 7, 7, 7, 7) = 9.6 passes; five 7s do not
    assert "mean quality 7.00 over 5 pairs below 8" in degraded.reason


def test_outside_evidence_degrades_and_clears():
    monitor = HealthMonitor({"gyro": SensorHealthParams(timeout_s=10.0, recover_after_s=1.0)})
    monitor.report_check("gyro", 1.0, Check.BIAS, "bias step of +0.0200 rad/s")
    assert monitor.state("gyro") is HealthState.DEGRADED
    assert "bias step" in monitor.events[-1].reason
    monitor.report_check("gyro", 1.5, Check.BIAS, None)
    assert monitor.state("gyro") is HealthState.RECOVERING
    monitor.tick(2.6)
    assert monitor.state("gyro") is HealthState.OK


# --- ticks that skip idle sensors ----------------------------------------------------------------


def random_feed(seed: int, duration: float = 60.0):
    """Jittered messages with outages, NaN and stuck values, NIS spikes, invalid pairs and bad
    fixes, and ticks in between: (time, method, arguments), time-ordered."""
    rng = np.random.default_rng(seed)

    def times(period: float) -> np.ndarray:
        t = np.arange(0.0, duration, period) + rng.uniform(
            0.0, 0.5 * period, int(duration / period)
        )
        lo, hi = np.sort(rng.uniform(0.0, duration, 2))
        return t[(t < lo) | (t > hi) | (hi - lo > 0.2 * duration)]  # an outage, unless long

    feed = []
    for t in times(0.01):
        rate = math.nan if rng.random() < 0.002 else 0.1 + 1e-3 * rng.normal()
        feed.append((t, "observe_gyro", (GyroSample(t, rate, 0.005),)))
        if rng.random() < 0.1:
            feed.append((t, "report_nis", (Stream.GYRO, t, float(rng.chisquare(1) * 3), 1)))
    for t in times(0.02):
        feed.append((t, "observe_odometer", (OdometerSample(t, 0.0, 0.0, 0.05),)))  # stuck
    for t in times(1.0):
        status = FixStatus.NO_FIX if rng.random() < 0.1 else FixStatus.FIX
        feed.append((t, "observe_gnss", (fix(t, status),)))
    for t in times(0.5):
        quality = float(rng.uniform(2.0, 30.0))
        feed.append((t, "observe_scan", (t,)))
        feed.append((t, "observe_radar_odometry", (pair(t, quality, quality > 6.0),)))
    feed += [(t, "tick", (t,)) for t in np.sort(rng.uniform(0.0, duration, 6000))]
    return sorted(feed, key=lambda item: item[0])


@pytest.mark.parametrize("seed", range(4))
def test_skipping_idle_sensors_changes_no_event_or_status(seed):
    skipping, judging_all = HealthMonitor(), HealthMonitor()
    for s in judging_all._sensors.values():
        s.idle_until = lambda start: -math.inf  # judge every sensor on every call
    for _, method, args in random_feed(seed):
        for monitor in (skipping, judging_all):
            getattr(monitor, method)(*args)
        if method == "tick" and seed % 2:
            for name in skipping.sensors:  # repr: nan figures compare equal
                assert repr(skipping.status(name)) == repr(judging_all.status(name))
    assert skipping.events == judging_all.events
    assert len(skipping.events) > 20
    for name in skipping.sensors:
        assert repr(skipping.status(name)) == repr(judging_all.status(name))


def test_a_timed_out_sensor_reports_the_gap_of_the_latest_tick():
    monitor = HealthMonitor()
    monitor.observe_gyro(GyroSample(0.0, 0.1, 0.005))
    for t in np.arange(0.01, 3.0, 0.01):
        monitor.tick(float(t))
    reasons = monitor.status(Stream.GYRO).reasons
    assert monitor.state(Stream.GYRO) is FAILED
    assert reasons == ("timeout: no message for 2.990 s (timeout 0.1 s)",)
