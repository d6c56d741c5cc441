"""Phased-array front-end: steering, IF range, navigation equations, PTU fusion and the seed's
tree-facing captures reproduced in simulation."""

import numpy as np
import pytest

from frontend.phaser import (
    CN0566,
    FOV_DEG,
    SMARTFARM_CHIRP,
    FusedScan,
    PhasedArray,
    Taper,
    array_factor,
    calibration_from_reference,
    channel_signals,
    detect,
    element_delay,
    element_phase_step,
    fuse_intensities,
    fuse_sweeps,
    fusion_weights,
    global_angles_deg,
    if_frequency_to_range,
    range_to_if_frequency,
    sensor_to_world,
    sensor_to_world_2d,
    steering_from_delay,
    taper_weights,
    xy_map,
)
from radarslam.types import PhaserSweep
from sim.phaser import PhaserParams, PhaserRadar
from sim.phaser import array_factor as sim_array_factor
from sim.scenes import SceneBuilder, add_tree
from tests.conftest import straight

C = 299_792_458.0
PANS = list(range(-90, 91, 15))
STEER = np.arange(-80.0, 81.0)

# --- steering --------------------------------------------------------------------------------


def pattern_db(taper, steer_rad=0.0, calibration=None, response=None, step_deg=0.01):
    theta = np.deg2rad(np.arange(-90.0, 90.0, step_deg))
    af = array_factor(theta, steer_rad, CN0566, taper, calibration, response)[0]
    return theta, 20 * np.log10(np.abs(af) + 1e-300)


def peak_side_lobe_db(db):
    """Highest level outside the main lobe (bounded by the first minimum on each side)."""
    peak = int(np.argmax(db))
    rising_right = np.flatnonzero(np.diff(db[peak:]) > 0)
    rising_left = np.flatnonzero(np.diff(db[: peak + 1][::-1]) > 0)
    hi = peak + (rising_right[0] if len(rising_right) else len(db))
    lo = peak - (rising_left[0] if len(rising_left) else peak + 1)
    outside = np.concatenate([db[: max(lo, 0)], db[hi + 1 :]])
    return outside.max() if outside.size else -np.inf


def test_phase_step_and_delay_relations():
    theta = np.deg2rad(30.0)
    assert element_phase_step(theta) == pytest.approx(2 * np.pi * 10e9 * 0.014 * 0.5 / C)
    dt = element_delay(theta)
    assert dt == pytest.approx(0.014 * 0.5 / C)
    assert element_phase_step(theta) == pytest.approx(2 * np.pi * 10e9 * dt)  # 2π L / λ
    angles = np.deg2rad(np.arange(-80.0, 81.0, 7.0))
    np.testing.assert_allclose(steering_from_delay(element_delay(angles)), angles, atol=1e-12)
    with pytest.raises(ValueError, match="exceeds"):
        steering_from_delay(0.02 / C)


@pytest.mark.parametrize("taper", list(Taper))
@pytest.mark.parametrize("steer_deg", [-60.0, -20.0, 0.0, 35.0, 70.0])
def test_array_factor_peaks_at_the_steering_angle(taper, steer_deg):
    theta, db = pattern_db(taper, np.deg2rad(steer_deg))
    assert np.rad2deg(theta[np.argmax(db)]) == pytest.approx(steer_deg, abs=0.02)
    assert db.max() == pytest.approx(0.0, abs=1e-9)


def test_uniform_array_factor_is_the_simulators():
    p = PhaserParams()
    targets, steer = np.arange(-85.0, 86.0, 5.0), np.array([-40.0, 0.0, 25.0])
    ours = array_factor(np.deg2rad(targets), np.deg2rad(steer), PhasedArray(), Taper.UNIFORM)
    np.testing.assert_allclose(ours, sim_array_factor(targets, steer, p), atol=1e-12)


def test_blackman_taper_lowers_side_lobes():
    uniform = peak_side_lobe_db(pattern_db(Taper.UNIFORM)[1])
    blackman = peak_side_lobe_db(pattern_db(Taper.BLACKMAN)[1])
    assert uniform == pytest.approx(-12.8, abs=0.3)  # 8-element uniform array
    assert blackman < -40.0


def test_blackman_taper_matches_the_cn0566_gain_codes():
    codes = np.array([8, 34, 84, 127, 127, 84, 34, 8])
    np.testing.assert_allclose(taper_weights(Taper.BLACKMAN, 8) * 127, codes, atol=1.5)
    np.testing.assert_array_equal(taper_weights("uniform", 5), np.ones(5))


def test_calibration_undoes_per_channel_phase_and_gain_errors(rng):
    response = rng.uniform(0.7, 1.3, 8) * np.exp(1j * rng.uniform(-1.0, 1.0, 8))
    _, ideal = pattern_db(Taper.BLACKMAN, np.deg2rad(20.0), step_deg=0.1)
    _, broken = pattern_db(Taper.BLACKMAN, np.deg2rad(20.0), response=response, step_deg=0.1)
    assert peak_side_lobe_db(broken) > peak_side_lobe_db(ideal) + 15  # the error shows
    reference = channel_signals(0.0, CN0566, response)  # a boresight source
    calibration = calibration_from_reference(reference)
    _, fixed = pattern_db(Taper.BLACKMAN, np.deg2rad(20.0), calibration, response, step_deg=0.1)
    np.testing.assert_allclose(fixed, ideal, atol=1e-9)
    np.testing.assert_allclose(calibration * response, np.ones(8), atol=1e-12)


# --- range -----------------------------------------------------------------------------------


def test_if_frequency_to_range_uses_the_smartfarm_constants():
    chirp = SMARTFARM_CHIRP
    assert (chirp.slope_hz_per_s, chirp.f_if_hz, chirp.f_bias_hz) == (1e12, 100e3, 10.76e3)
    assert chirp.range_resolution == pytest.approx(0.3, abs=1e-3)
    assert if_frequency_to_range(110.76e3) == pytest.approx(0.0)
    assert if_frequency_to_range(110.76e3 + 20e3) == pytest.approx(20e3 * C / 2e12)  # ~3 m
    r = np.array([0.5, 2.4, 3.6])
    np.testing.assert_allclose(if_frequency_to_range(range_to_if_frequency(r)), r)


# --- navigation equations --------------------------------------------------------------------


def test_chained_transforms_agree_with_the_closed_form(rng):
    n = 200
    r = rng.uniform(0.5, 15.0, n)
    theta_s = np.deg2rad(rng.uniform(-80, 80, n))
    pan, tilt = np.deg2rad(rng.uniform(-90, 90, n)), np.deg2rad(rng.uniform(-20, 15, n))
    lever = (0.3, -0.1, 0.8)
    for _ in range(5):
        xyz, yaw = rng.uniform(-50, 50, 3), rng.uniform(-np.pi, np.pi)
        chain = sensor_to_world(r, theta_s, pan, tilt, lever, xyz, yaw)
        closed = sensor_to_world_2d(r, theta_s, pan, tilt, lever, xyz, yaw)
        assert chain.shape == closed.shape == (n, 3)
        np.testing.assert_allclose(chain[:, :2], closed[:, :2], atol=1e-9)
        # the 2D map drops the beam height r sin(tilt) of the chain
        np.testing.assert_allclose(chain[:, 2] - r * np.sin(tilt), closed[:, 2], atol=1e-9)


def test_closed_form_known_point():
    # 2 m at steering 30 degrees, pan 60: straight left of the PTU; robot at (1, 2) facing +y
    p = sensor_to_world_2d(
        2.0, np.deg2rad(30), np.deg2rad(60), 0.0, (0.5, 0, 0.2), (1, 2, 0), np.pi / 2
    )
    np.testing.assert_allclose(p, [1 - 2.0, 2 + 0.5, 0.2], atol=1e-12)


# --- fusion ----------------------------------------------------------------------------------


def test_smartfarm_grid_has_341_global_angles():
    alpha = global_angles_deg(PANS, STEER)
    assert len(alpha) == 341
    assert (alpha[0], alpha[-1]) == (-170.0, 170.0)
    np.testing.assert_allclose(np.diff(alpha), 1.0)


def test_fusion_weights():
    w = fusion_weights(np.array([0.0, 40.0, 80.0, 100.0, -20.0]), 0.0, FOV_DEG)
    np.testing.assert_allclose(w, [1.0, 0.5, 0.0, 0.0, 0.75])


def slow_fusion(pans, steer, intensities, alpha, fov=FOV_DEG):
    """C(α, r) straight from the seed's formula, with linear interpolation in steering."""
    out = np.zeros((len(alpha), intensities[0].shape[1]))
    for k, a in enumerate(alpha):
        num, den, vals = 0.0, 0.0, []
        for pan, intensity in zip(pans, intensities, strict=True):
            local = a - pan
            if abs(local) > fov / 2 + 1e-9 or not steer[0] - 1e-9 <= local <= steer[-1] + 1e-9:
                continue
            row = np.array([np.interp(local, steer, intensity[:, j]) for j in range(out.shape[1])])
            w = max(0.0, 1 - abs(local) / (fov / 2))
            num, den = num + w * row, den + w
            vals.append(row)
        if den > 0:
            out[k] = num / den
        elif vals:
            out[k] = np.mean(vals, axis=0)
    return out


@pytest.mark.parametrize("steer_step", [1.0, 2.0])
def test_fusion_matches_the_seed_formula(rng, steer_step):
    steer = np.arange(-80.0, 81.0, steer_step)
    intensities = [rng.uniform(0, 1, (len(steer), 6)) for _ in PANS]
    alpha, fused = fuse_intensities(PANS, steer, intensities)
    np.testing.assert_allclose(fused, slow_fusion(PANS, steer, intensities, alpha), atol=1e-12)
    if steer_step == 2.0:
        assert np.any(alpha % 2 == 1)  # odd pans add odd angles: the even pans interpolate


def test_fusion_of_constant_sweeps_is_their_weighted_mean():
    intensities = [np.full((len(STEER), 3), float(q)) for q in range(len(PANS))]
    alpha, fused = fuse_intensities(PANS, STEER, intensities)
    at = {a: fused[i, 0] for i, a in enumerate(alpha)}
    # α = 0 is seen by pans -75..75 (q = 1..11) with weights 1 - |pan| / 80, symmetric about q = 6
    assert at[0.0] == pytest.approx(6.0)
    # α = 170 only by the 90-degree sweep (q = 12) at its edge: weight 0, value kept as is
    assert at[170.0] == pytest.approx(12.0)
    # α = 100: pans 30..90 (q = 8..12)
    pans = np.array([30, 45, 60, 75, 90])
    w = 1 - np.abs(100 - pans) / 80
    assert at[100.0] == pytest.approx(np.dot(w, np.arange(8, 13)) / w.sum())


def make_sweep(pan, tilt, data, pose=0, t=0.0):
    return PhaserSweep(t, data, STEER, pan, tilt, pose, 0.3)


def test_fuse_sweeps_averages_tilts_or_selects_one(rng):
    a = {pan: rng.uniform(0, 1, (len(STEER), 8)) for pan in PANS}
    b = {pan: rng.uniform(0, 1, (len(STEER), 8)) for pan in PANS}
    sweeps = [make_sweep(p, -10, a[p], t=1.0) for p in PANS]
    sweeps += [make_sweep(p, 10, -1j * b[p], t=2.0) for p in PANS]  # |data| is the intensity
    averaged = fuse_sweeps(sweeps)
    _, want = fuse_intensities(PANS, STEER, [(a[p] + b[p]) / 2 for p in PANS])
    np.testing.assert_allclose(averaged.intensity, want, atol=1e-12)
    assert averaged.elevation == pytest.approx(np.deg2rad(10.0))
    assert averaged.t == 2.0 and averaged.robot_pose_id == 0
    assert averaged.azimuth[0] == pytest.approx(np.deg2rad(-170.0))
    np.testing.assert_allclose(averaged.ranges[:3], [0.0, 0.3, 0.6])
    low = fuse_sweeps(sweeps, tilt_deg=-10)
    np.testing.assert_allclose(low.intensity, fuse_intensities(PANS, STEER, list(a.values()))[1])
    assert low.elevation == pytest.approx(np.deg2rad(-10.0))


def test_fuse_sweeps_subtracts_a_background():
    bg = np.full((len(STEER), 4), 2.0)
    sweeps = [make_sweep(p, 0, np.full((len(STEER), 4), 5.0 + 0j)) for p in PANS]
    np.testing.assert_allclose(fuse_sweeps(sweeps, background=bg).intensity, 3.0)


def test_fuse_sweeps_rejects_bad_input():
    data = np.ones((len(STEER), 4))
    with pytest.raises(ValueError, match="poses"):
        fuse_sweeps([make_sweep(0, 0, data, pose=0), make_sweep(15, 0, data, pose=1)])
    with pytest.raises(ValueError, match="no sweep at tilt 5"):
        fuse_sweeps([make_sweep(0, 0, data)], tilt_deg=5)
    with pytest.raises(ValueError, match="no sweeps"):
        fuse_sweeps([])
    with pytest.raises(ValueError, match="shape"):
        fuse_sweeps([make_sweep(0, 0, data), make_sweep(15, 0, np.ones((len(STEER), 5)))])


# --- outputs ---------------------------------------------------------------------------------


def point_scan(azimuth_deg, range_m, n_bins=40, dr=0.3):
    alpha = np.arange(-170.0, 171.0)
    intensity = np.random.default_rng(0).uniform(0, 0.01, (len(alpha), n_bins))
    intensity[np.searchsorted(alpha, azimuth_deg), round(range_m / dr)] = 1.0
    return FusedScan(np.deg2rad(alpha), dr * np.arange(n_bins), intensity, 0.0, 0, 0.0)


def test_detect_returns_robot_frame_points_strongest_first():
    scan = point_scan(30.0, 3.0)
    det = detect(scan, lever_arm=(0.3, 0.1, 0.5))
    assert len(det) > 0
    assert np.all(np.diff(det.intensity) <= 0)
    assert det.range[0] == pytest.approx(3.0)
    assert np.rad2deg(det.azimuth[0]) == pytest.approx(30.0)
    assert (det.x[0], det.y[0]) == pytest.approx((0.3 + 3 * np.cos(np.pi / 6), 0.1 + 1.5))


def test_xy_map_puts_a_point_at_its_robot_frame_position():
    scan = point_scan(-60.0, 4.5)
    m = xy_map(scan, lever_arm=(0.3, 0.0, 0.0), resolution=0.05, extent=(-2, 6, -6, 2))
    assert m.image.shape == (160, 160)
    i, j = np.unravel_index(np.argmax(m.image), m.image.shape)
    want = (0.3 + 4.5 * np.cos(np.deg2rad(-60)), 4.5 * np.sin(np.deg2rad(-60)))
    assert (m.x_centres()[j], m.y_centres()[i]) == pytest.approx(want, abs=0.05)
    assert m.image.max() > 0.5  # bilinear samples of a one-cell target at pixel centres
    # behind the robot (|α| > 170 degrees) and beyond the last bin the map is empty
    assert m.image[np.ix_(np.abs(m.y_centres()) < 0.1, m.x_centres() < -1.0)].max() == 0.0


# --- the seed's tree-facing captures, in simulation -------------------------------------------


@pytest.mark.parametrize("tree_range", [2.4, 3.0, 3.6])
def test_a_tree_in_front_is_detected_at_its_range(tree_range):
    p = PhaserParams()  # SmartFarm sweep: steering -80..80/1, pans -90..90/15, tilts -5..5/5
    lever = (p.mount_offset[0], p.mount_offset[1], 0.0)
    builder = SceneBuilder()
    add_tree(builder, np.random.default_rng(11), lever[0] + tree_range, 0.0, canopy=3)
    radar = PhaserRadar(p, builder.build("one tree"), straight(0.0, 30.0), seed=4)
    sweeps = [radar.sweep(*s) for s in radar.schedule() if s[1] == 0]
    assert len(sweeps) == len(p.pans) * len(p.tilts)
    scan = fuse_sweeps(sweeps)
    assert scan.intensity.shape == (341, p.n_bins)
    det = detect(scan, lever)
    assert abs(det.range[0] - tree_range) < 0.15
    assert abs(np.rad2deg(det.azimuth[0])) <= 1.0
    ground = tree_range * np.cos(scan.elevation)
    assert (det.x[0], det.y[0]) == pytest.approx((lever[0] + ground, 0.0), abs=0.1)
