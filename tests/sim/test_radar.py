import numpy as np
import pytest

from frontend.fmcw import range_profile
from radarslam.types import PowerEncoding, Window
from sim.radar import K2PI, NAVTECH, C, Fidelity, PanoramicRadar
from sim.scenes import Kind, SceneBuilder
from tests.conftest import point_scene, straight


def boresight_ray(scan, azimuth: float = 0.0) -> int:
    return int(np.argmin(np.abs(np.angle(np.exp(1j * (scan.azimuths - azimuth))))))


@pytest.mark.parametrize("target_range", [12.3, 47.9, 83.1])
def test_point_target_lands_in_bin_r_over_dr_spectrum(target_range):
    radar = PanoramicRadar(K2PI, point_scene([(target_range, 0.0)]), straight(0.0, 3.0), seed=1)
    scan = radar.scan(0)
    profile = scan.power[boresight_ray(scan)]
    assert abs(int(np.argmax(profile)) - target_range / scan.range_resolution) <= 0.5


@pytest.mark.parametrize("target_range", [12.3, 47.9, 83.1])
def test_point_target_lands_in_bin_r_over_dr_if(target_range):
    radar = PanoramicRadar(
        K2PI, point_scene([(target_range, 0.0)]), straight(0.0, 3.0), seed=1, fidelity=Fidelity.IF
    )
    scan = radar.scan(0)
    profile = range_profile(
        scan.beat[boresight_ray(scan)][None, :], Window.HANN, zero_pad=K2PI.zero_pad
    )[0]
    assert abs(int(np.argmax(profile)) - target_range / K2PI.range_resolution) <= 0.5


def test_beat_frequency_is_2_df_fm_r_over_c():
    target_range = 37.0
    radar = PanoramicRadar(
        K2PI,
        point_scene([(target_range, 0.0)], rcs=10.0),
        straight(0.0, 3.0),
        seed=2,
        fidelity=Fidelity.IF,
    )
    scan = radar.scan(0)
    beat = scan.beat[boresight_ray(scan)]
    fs = scan.fmcw.sample_rate_hz
    n_fft = 64 * len(beat)
    spectrum = np.abs(np.fft.rfft(beat * np.hanning(len(beat)), n_fft))
    measured = np.argmax(spectrum) * fs / n_fft
    expected = 2 * K2PI.bandwidth_hz * (1.0 / K2PI.ramp_s) * target_range / C
    assert measured == pytest.approx(expected, abs=fs / n_fft)


def test_spectrum_and_if_agree_on_peak_power():
    scene = point_scene([(30.0, 0.0)], rcs=5.0)
    spectrum = PanoramicRadar(K2PI, scene, straight(0.0, 3.0), seed=3).scan(0)
    beat = PanoramicRadar(K2PI, scene, straight(0.0, 3.0), seed=3, fidelity=Fidelity.IF).scan(0)
    ray = boresight_ray(spectrum)
    p_if = range_profile(beat.beat[ray][None, :], K2PI.window, K2PI.zero_pad)[0]
    assert 10 * np.log10(p_if.max() / spectrum.power[ray].max()) == pytest.approx(0.0, abs=1.5)


def test_each_ray_origin_moves_with_the_vehicle():
    speed = 10.0
    radar = PanoramicRadar(
        K2PI, point_scene([(60.0, 0.0), (-60.0, 0.0)]), straight(speed, 4.0), seed=4
    )
    t, x, y, _yaw = radar.ray_poses(1)
    np.testing.assert_allclose(x, speed * t, atol=1e-9)
    np.testing.assert_allclose(y, 0.0, atol=1e-12)
    scan = radar.scan(1)
    dr = scan.range_resolution
    for azimuth, target_x in ((0.0, 60.0), (np.pi, -60.0)):
        i = boresight_ray(scan, azimuth)
        expected_range = abs(target_x - speed * scan.ray_times[i])
        assert abs(np.argmax(scan.power[i]) - expected_range / dr) <= 0.5


def test_target_behind_a_trunk_is_attenuated():
    b = SceneBuilder()
    b.landmark(20.0, 0.0, 0.3, 1.0, Kind.TRUNK)
    b.landmark(40.0, 0.0, 0.0, 1.0, Kind.POLE)
    b.landmark(0.0, 40.0, 0.0, 1.0, Kind.POLE)  # same range, not hidden
    radar = PanoramicRadar(K2PI, b.build("occl"), straight(0.0, 3.0), seed=5)
    scan = radar.scan(0)
    hidden_bin = round(40.0 / scan.range_resolution)
    hidden = scan.power[boresight_ray(scan, 0.0), hidden_bin - 1 : hidden_bin + 2].max()
    visible = scan.power[boresight_ray(scan, np.pi / 2), hidden_bin - 1 : hidden_bin + 2].max()
    assert 10 * np.log10(visible / hidden) > K2PI.occlusion_db - 6


def test_beam_pattern_two_way_half_power_width():
    """Rays 1.5 deg (half the 3 dB beamwidth) off a target see it 6 dB (two-way) below boresight."""
    radar = PanoramicRadar(K2PI, point_scene([(50.0, 0.0)], rcs=50.0), straight(0.0, 3.0), seed=6)
    gains = []
    for k in range(6):
        scan = radar.scan(k)
        b = round(50.0 / scan.range_resolution)
        gains.append(
            np.interp(
                np.deg2rad([-1.5, 0.0, 1.5]),
                scan.azimuths[np.argsort(scan.azimuths)],
                scan.power[np.argsort(scan.azimuths), b],
            )
        )
    g = np.mean(gains, axis=0)
    assert 10 * np.log10(g[1] / g[0]) == pytest.approx(6.0, abs=1.5)
    assert 10 * np.log10(g[1] / g[2]) == pytest.approx(6.0, abs=1.5)


def test_navtech_scan_is_log_compressed_uint8_of_the_real_size():
    radar = PanoramicRadar(NAVTECH, point_scene([(30.0, 5.0)]), straight(1.0, 1.0), seed=7)
    scan = radar.scan(0)
    assert scan.power.dtype == np.uint8 and scan.power.shape == (400, 3768)
    assert scan.encoding is PowerEncoding.DB_U8
    assert scan.power.nbytes == pytest.approx(1.5e6, rel=0.01)
    assert np.all(np.diff(np.unwrap(scan.azimuths)) < 0)  # clockwise like the real sensor


def test_azimuths_are_uneven_but_fixed_per_sensor():
    radar = PanoramicRadar(K2PI, point_scene([(30.0, 0.0)]), straight(0.0, 3.0), seed=8)
    a0, a1 = radar.scan(0).azimuths, radar.scan(1).azimuths
    np.testing.assert_array_equal(a0, a1)
    assert np.std(np.diff(np.unwrap(a0))) > 1e-4


def test_same_seed_same_scan_and_different_seed_differs():
    scene, traj = point_scene([(30.0, 0.0), (10, 10)]), straight(2.0, 3.0)
    a = PanoramicRadar(K2PI, scene, traj, seed=9).scan(1).power
    b = PanoramicRadar(K2PI, scene, traj, seed=9).scan(1).power
    c = PanoramicRadar(K2PI, scene, traj, seed=10).scan(1).power
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_doppler_shifts_range_by_rdot_fc_t_over_b():
    from dataclasses import replace

    speed = 10.0
    params = replace(K2PI, doppler=True)
    radar = PanoramicRadar(
        params, point_scene([(90.0, 0.0)], rcs=100.0), straight(speed, 4.0), seed=11
    )
    scan = radar.scan(1)
    i = boresight_ray(scan)
    true_range = 90.0 - speed * scan.ray_times[i]
    shift = (
        -speed * K2PI.carrier_hz * K2PI.ramp_s / K2PI.bandwidth_hz
    )  # approaching: appears closer
    assert abs(np.argmax(scan.power[i]) - (true_range + shift) / scan.range_resolution) <= 0.5
    assert abs(shift) > 2 * scan.range_resolution  # the test would notice a missing shift


def test_multipath_ghost_appears_at_twice_the_range():
    from dataclasses import replace

    scene = point_scene([(20.0, 0.0)], rcs=50.0)
    plain = PanoramicRadar(K2PI, scene, straight(0.0, 3.0), seed=12).scan(0)
    ghosty = PanoramicRadar(replace(K2PI, ghost_db=-20.0), scene, straight(0.0, 3.0), seed=12).scan(
        0
    )
    i = boresight_ray(plain)
    b = round(40.0 / plain.range_resolution)
    gain = ghosty.power[i, b - 1 : b + 2].max() / plain.power[i, b - 1 : b + 2].max()
    assert 10 * np.log10(gain) > 10.0
