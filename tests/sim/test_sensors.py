import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from radarslam.types import FixStatus
from sim import sensors
from sim.faults import FaultKind, FaultSpecError, parse_faults
from sim.geodesy import Datum, enu_to_geodetic, geodetic_to_enu
from sim.motion import MotionParams, MotionSegment, simulate_motion
from tests.conftest import straight


def turning(duration=120.0):
    segs = [MotionSegment(5.0, 2.0, 0.2), MotionSegment(5.0, 4.0, -0.1)]
    return simulate_motion(segs, duration, MotionParams(), np.random.default_rng(0))


def test_gyro_white_noise_matches_sigma():
    traj = turning()
    p = sensors.GyroParams(noise_sigma=0.003, bias_walk_sigma=0.0)
    samples = sensors.gyro(traj, p, [], np.random.default_rng(1))
    t = np.array([s.t for s in samples])
    err = np.array([s.yaw_rate for s in samples]) - traj.yaw_rate_at(t)
    assert len(samples) == pytest.approx(100 * 120, abs=2)
    assert np.std(err) == pytest.approx(0.003, rel=0.04)
    assert abs(np.mean(err)) < 4 * 0.003 / np.sqrt(len(err))


def test_gyro_bias_walk_and_scale_factor():
    traj = turning(600.0)
    p = sensors.GyroParams(noise_sigma=0.0, bias_walk_sigma=1e-4, scale_error=0.0)
    samples = sensors.gyro(traj, p, [], np.random.default_rng(2))
    t = np.array([s.t for s in samples])
    bias = np.array([s.yaw_rate for s in samples]) - traj.yaw_rate_at(t)
    increments = np.diff(bias)
    assert np.std(increments) == pytest.approx(1e-4 * np.sqrt(0.01), rel=0.03)
    scaled = sensors.gyro(
        traj,
        sensors.GyroParams(noise_sigma=0, bias_walk_sigma=0, scale_error=0.05),
        [],
        np.random.default_rng(3),
    )
    ratio = np.array([s.yaw_rate for s in scaled]) / traj.yaw_rate_at(t)
    assert np.median(ratio) == pytest.approx(1.05, abs=1e-9)


def test_gyro_bias_step_fault_adds_its_value_from_its_time():
    traj = straight(1.0, 60.0)
    faults = parse_faults("gyro_bias_step@30:0.02", 60.0)
    p = sensors.GyroParams(noise_sigma=0.0, bias_walk_sigma=0.0)
    s = sensors.gyro(traj, p, faults, np.random.default_rng(4))
    rate = np.array([x.yaw_rate for x in s])
    t = np.array([x.t for x in s])
    assert np.all(rate[t < 30] == 0.0) and np.allclose(rate[t >= 30], 0.02)


def test_odometer_speed_noise_and_scale():
    traj = turning()
    p = sensors.OdometerParams(noise_sigma=0.05, scale_error=0.02, slip_events_per_min=0.0)
    samples = sensors.odometer(traj, p, [], np.random.default_rng(5))
    t = np.array([s.t for s in samples])
    err = np.array([s.speed for s in samples]) - 1.02 * traj.speed_at(t)
    assert np.std(err) == pytest.approx(0.05, rel=0.05)
    assert samples[-1].distance == pytest.approx(1.02 * traj.distance[-1], rel=2e-3)


def test_gnss_noise_outage_and_multipath():
    traj = straight(2.0, 200.0)
    p = sensors.GnssParams(noise_sigma=0.4, multipath_events_per_min=0.0)
    faults = parse_faults("gnss_outage@50-70,gnss_multipath@100-110:30", 200.0)
    fixes = sensors.gnss(traj, p, faults, np.random.default_rng(6))
    t = np.array([f.t for f in fixes])
    e, n, _ = geodetic_to_enu(
        np.array([f.latitude for f in fixes]),
        np.array([f.longitude for f in fixes]),
        np.array([f.altitude for f in fixes]),
        p.datum,
    )
    x, y, _ = traj.pose_at(t)
    err = np.hypot(e - x, n - y)
    outage = (t >= 50) & (t <= 70)
    jump = (t >= 100) & (t <= 110)
    clean = ~outage & ~jump
    assert all(fixes[i].status is FixStatus.NO_FIX for i in np.flatnonzero(outage))
    assert np.isnan(e[outage]).all()
    assert np.std(e[clean] - x[clean]) == pytest.approx(0.4, rel=0.08)
    assert np.median(err[jump]) == pytest.approx(30.0, abs=1.5)
    jump_sigma = np.sqrt(fixes[int(np.flatnonzero(jump)[0])].covariance[0])
    assert jump_sigma > 5 * np.sqrt(fixes[0].covariance[0])


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-20_000, 20_000),
    st.floats(-20_000, 20_000),
    st.floats(-100, 500),
    st.floats(-80, 80),
    st.floats(-179, 179),
)
def test_lat_lon_round_trips_to_enu_within_a_millimetre(e, n, u, lat0, lon0):
    datum = Datum(lat0, lon0, 100.0)
    back = geodetic_to_enu(*enu_to_geodetic(e, n, u, datum), datum)
    assert np.hypot(back[0] - e, back[1] - n) < 1e-3 and abs(back[2] - u) < 1e-3


def test_datum_maps_to_origin_and_north_is_north():
    datum = Datum()
    lat, lon, h = enu_to_geodetic(0.0, 0.0, 0.0, datum)
    assert (lat, lon, h) == pytest.approx(
        (datum.latitude, datum.longitude, datum.altitude), abs=1e-9
    )
    lat_n, _, _ = enu_to_geodetic(0.0, 1000.0, 0.0, datum)
    assert (lat_n - datum.latitude) * 111_000 == pytest.approx(1000.0, rel=0.01)


def test_fault_spec_parses_windows_values_and_open_ends():
    faults = parse_faults(
        "gnss_outage@60-180,radar_blackout@200-230,gyro_bias_step@100:0.02", 300.0
    )
    assert [(f.kind, f.start, f.end) for f in faults] == [
        (FaultKind.GNSS_OUTAGE, 60.0, 180.0),
        (FaultKind.RADAR_BLACKOUT, 200.0, 230.0),
        (FaultKind.GYRO_BIAS_STEP, 100.0, 300.0),
    ]
    assert faults[2].value == 0.02


@pytest.mark.parametrize(
    "spec, token",
    [
        ("gnss_outage@60-180,bogus@1-2", "bogus@1-2"),
        ("gnss_outage", "gnss_outage"),
        ("gnss_outage@x-3", "gnss_outage@x-3"),
        ("radar_blackout@50-20", "radar_blackout@50-20"),
        ("gyro_bias_step@10:abc", "gyro_bias_step@10:abc"),
        ("gnss_outage@500-600", "gnss_outage@500-600"),
    ],
)
def test_bad_fault_token_is_named_in_the_error(spec, token):
    with pytest.raises(FaultSpecError, match=f"'{token}'"):
        parse_faults(spec, 300.0)
