"""Tree landmarks from panoramic scans: peaks, shape tests, motion correction, phased array."""

import numpy as np
import pytest

from frontend.landmarks import (
    LandmarkParams,
    dominant,
    extract_landmarks,
    isolated,
    motion_corrected,
    trees_from_points,
)
from frontend.peaks import (
    SATURATION_MARGIN_DB,
    PeakParams,
    PolarImage,
    _major_length,
    _patches,
    azimuth_between,
    min_power_db,
    noise_floor,
    parabola_vertex,
    polar_image,
)
from radarslam.landmarks import K2PI_ONE_M2_DB, NAVTECH_ONE_M2_DB, landmark_params_for
from sim.radar import K2PI, NAVTECH, PanoramicRadar
from sim.scenes import Kind, SceneBuilder
from tests.conftest import straight

TREES = [(8.0, 3.0), (-6.0, 7.5), (12.0, -9.0), (-15.0, -4.0)]


def scene_with_wall():
    b = SceneBuilder()
    for x, y in TREES:
        b.landmark(x, y, 0.0, 1.0, Kind.TRUNK)
    b.wall((5.0, 15.0), (20.0, 15.0), 2.0)  # 15 m long, seen obliquely
    b.box((-10.0, 14.0), (4.5, 1.8), 0.3, 3.0, Kind.CAR)
    return b.build("trees and a wall")


def matched(observed_xy: np.ndarray, truth: list[tuple[float, float]], tol: float = 0.3):
    d = np.hypot(*(observed_xy[:, None, :] - np.array(truth)[None]).transpose(2, 0, 1))
    return d.min(axis=0) < tol, d.min(axis=1)


def scan_of(params, seed=2):
    return PanoramicRadar(params, scene_with_wall(), straight(0.0, 3.0), seed=seed).scan(0)


@pytest.mark.parametrize("params", [K2PI, NAVTECH], ids=["k2pi", "navtech"])
def test_every_tree_is_found_at_its_position(params):
    scan = scan_of(params)
    obs = extract_landmarks(scan, landmark_params_for(scan))
    found, _ = matched(obs.xy(), TREES)
    assert found.all()
    d = np.hypot(*(obs.xy()[:, None, :] - np.array(TREES)[None]).transpose(2, 0, 1))
    assert np.max(d.min(axis=0)) < 0.1
    assert obs.covariance.shape == (len(obs), 2, 2)


def test_k2pi_walls_cars_and_noise_do_not_become_trees():
    """(A Navtech-like radar resolves an oblique wall into point-like returns: not tested.)"""
    scan = scan_of(K2PI)
    obs = extract_landmarks(scan, landmark_params_for(scan))
    assert len(obs) == len(TREES)


def test_motion_during_the_scan_is_corrected():
    """At 8 m/s a K2Pi revolution spans 8 m; corrected trees land where they are at scan time."""
    speed = 8.0
    radar = PanoramicRadar(K2PI, scene_with_wall(), straight(speed, 4.0), seed=3)
    scan = radar.scan(0)
    params = landmark_params_for(scan)
    x_at_scan = speed * scan.t
    truth = [(x - x_at_scan, y) for x, y in TREES]
    raw = extract_landmarks(scan, params)
    corrected = extract_landmarks(scan, params, velocity=(speed, 0.0, 0.0))
    _, raw_error = matched(raw.xy(), truth, tol=5.0)
    found, error = matched(corrected.xy(), truth)
    assert found.all() and np.max(error) < 0.2
    assert np.max(raw_error) > 1.0


def test_motion_correction_is_the_constant_velocity_arc():
    """A point fixed in the world, seen at t + dt, maps to where it is in the frame at t."""
    v, omega, dt = 3.0, 0.4, np.array([-0.3, 0.2, 0.45])
    world = np.array([5.0, -2.0])
    seen = []
    for d in dt:  # exact arc pose of the sensor at t + d, relative to t
        yaw = omega * d
        pos = np.array([np.sin(yaw), 1 - np.cos(yaw)]) * v / omega
        c, s = np.cos(yaw), np.sin(yaw)
        seen.append(np.array([[c, s], [-s, c]]) @ (world - pos))
    back = motion_corrected(np.array(seen), dt, (v, 0.0, omega))
    assert np.abs(back - world).max() < 2e-3


def test_parabola_vertex_recovers_sub_cell_offsets():
    true = np.array([-0.3, 0.0, 0.2, 0.45])
    left, centre, right = (-((k - true) ** 2) for k in (-1.0, 0.0, 1.0))
    assert np.allclose(parabola_vertex(left, centre, right), true)
    flat = parabola_vertex(np.ones(1), np.ones(1), np.ones(1))
    assert flat[0] == 0.0


def test_azimuth_between_uses_the_real_ray_azimuths():
    azimuths = np.array([0.0, 0.1, 0.3, -0.2])  # uneven, wrapping
    got = azimuth_between(azimuths, np.array([1, 1, 3]), np.array([0.5, -0.5, 0.5]))
    assert np.allclose(got, [0.2, 0.05, -0.1])


def test_dominance_drops_canopy_beside_a_stronger_trunk_but_keeps_neighbour_trees():
    params = landmark_params_for_k2pi()
    xy = np.array([[10.0, 0.0], [10.8, 0.4], [12.0, 0.0], [10.1, 0.1]])
    db = np.array([50.0, 40.0, 48.0, 50.0])  # canopy 10 dB down; a tie on a saturated plateau
    assert dominant(xy, db, params.dominance).tolist() == [True, False, True, False]


def test_point_clusters_become_trees_at_their_weighted_centre():
    params = landmark_params_for_k2pi()
    rng = np.random.default_rng(0)
    tree = np.array([4.0, 2.0])
    blob = tree + rng.normal(0, 0.1, (30, 2))
    wall = np.column_stack([np.linspace(-5, 5, 60), np.full(60, -4.0)])
    obs = trees_from_points(1.0, np.vstack([blob, wall]), np.ones(90), params)
    assert len(obs) == 1
    assert np.hypot(*(obs.xy()[0] - tree)) < 0.05


def landmark_params_for_k2pi() -> LandmarkParams:
    return LandmarkParams(PeakParams(np.radians(3.0), 2.0, 2.0, 25.0), range_sigma=0.04)


@pytest.mark.parametrize(
    ("params", "one_m2_db"),
    [(K2PI, K2PI_ONE_M2_DB), (NAVTECH, NAVTECH_ONE_M2_DB)],
    ids=["k2pi", "navtech"],
)
def test_calibration_is_the_power_of_a_one_square_metre_trunk(params, one_m2_db):
    """Peak dB + 40 log10 r of 1 m^2 trunks beyond the STC range (median over speckle)."""
    b = SceneBuilder()
    ranges = 11.0 + 0.55 * np.arange(24)
    angles = 0.1 + np.arange(24) * 2 * np.pi / 24
    for r, a in zip(ranges, angles, strict=True):
        b.landmark(r * np.cos(a), r * np.sin(a), 0.0, 1.0, Kind.TRUNK)
    readings = []
    for seed in range(2):
        scan = PanoramicRadar(params, b.build("reflectors"), straight(0.0, 2.0), seed=seed).scan(0)
        image = polar_image(scan, landmark_params_for(scan).peaks)
        for r, a in zip(ranges, angles, strict=True):
            ray = np.argmin(np.abs(np.angle(np.exp(1j * (scan.azimuths - a)))))
            col = np.argmin(np.abs(image.ranges - r))
            patch = image.db[np.arange(ray - 2, ray + 3) % len(scan.azimuths), col - 3 : col + 4]
            readings.append(patch.max() + 40 * np.log10(r))
    assert np.median(readings) == pytest.approx(one_m2_db, abs=1.5)


def test_noise_floor_is_the_mean_noise_and_survives_clutter_in_most_rays():
    rng = np.random.default_rng(5)
    power = rng.exponential(4.0, (400, 30))  # mean noise 6.02 dB
    error = noise_floor(10 * np.log10(power)) - 10 * np.log10(4.0)
    assert abs(error.mean()) < 0.5 and np.abs(error).max() < 3.0  # 1 dB scatter: 64 rays
    power[: 400 * 6 // 10] += 1e3  # 60 % of the rays cross clutter at every range
    db = 10 * np.log10(power)
    # the 1/4 quantile becomes the noise's 0.25 / 0.4 quantile: 5.3 dB up, far from the clutter
    raised = noise_floor(db) - 10 * np.log10(4.0)
    assert 3.5 < raised.mean() < 7.0 and raised.max() < 10.0
    assert np.all(np.median(db, axis=0) > 25.0)  # the median sits on the clutter


def test_weakest_trunk_power_follows_the_radar_equation_and_never_exceeds_the_ceiling():
    p = PeakParams(0.05, 2.0, 2.0, 25.0, one_m2_db=96.0, stc_range=10.0, min_rcs_db=-12.0)
    ranges = np.array([2.0, 5.0, 10.0, 20.0])
    image = PolarImage(np.zeros((1, 4), np.float32), ranges, 0.4, 0.02)
    want = 84.0 - 40 * np.log10([10.0, 10.0, 10.0, 20.0])  # constant below the STC range
    np.testing.assert_allclose(min_power_db(image, p), want)
    image.ceiling_db = 40.0
    assert np.all(min_power_db(image, p) <= 40.0 - SATURATION_MARGIN_DB)
    uncalibrated = PeakParams(0.05, 2.0, 2.0, 25.0)
    assert np.all(min_power_db(image, uncalibrated) == -np.inf)


def test_crowded_peaks_are_dropped_but_trees_apart_and_weak_neighbours_are_not_rivals():
    xy = np.array([[10.0, 0.0], [10.8, 0.0], [20.0, 0.0], [21.6, 0.0], [30.0, 0.0], [30.9, 0.0]])
    db = np.array([40.0, 38.0, 40.0, 40.0, 45.0, 30.0])
    # a wall's two similar returns 0.8 m apart; two trees 1.6 m apart; a trunk and 15 dB weaker
    assert isolated(xy, db, 1.3, 3.0).tolist() == [False, False, True, True, True, False]


def test_k2pi_wall_and_car_returns_in_the_test_scene_are_rejected_by_shape():
    scan = scan_of(K2PI, seed=4)
    params = landmark_params_for(scan)
    assert params.peaks.one_m2_db is not None
    found, _ = matched(extract_landmarks(scan, params).xy(), TREES)
    assert found.all() and len(extract_landmarks(scan, params)) == len(TREES)


@pytest.mark.parametrize("step", [1, 3])
def test_blob_patches_wrap_in_azimuth_and_hold_the_edge_in_range(step):
    rng = np.random.default_rng(5)
    db = rng.normal(size=(40, 30)).astype(np.float32)
    rays, cols = np.array([0, 1, 39, 20, 5]), np.array([0, 29, 15, 2, 27])
    half_rays, half_bins = 4, 3
    got = _patches(db, rays, cols, half_rays, half_bins, step)
    d_ray, d_bin = np.arange(-half_rays, half_rays + 1), step * np.arange(-half_bins, half_bins + 1)
    for k, (r, c) in enumerate(zip(rays, cols, strict=True)):
        expected = db[(r + d_ray) % 40][:, np.clip(c + d_bin, 0, 29)]
        assert np.array_equal(got[k], expected)


def test_blob_length_is_four_sigma_along_the_major_axis_of_its_cells():
    rng = np.random.default_rng(6)
    mask = rng.random((5, 9, 11)) < 0.4
    mask[2] = False  # an empty patch has length 0
    u, w, scale = np.linspace(-2.0, 2.0, 11), np.linspace(-0.2, 0.2, 9), rng.uniform(3, 20, 5)
    got = _major_length(mask, u, w, scale)
    for k in range(5):
        r, b = np.nonzero(mask[k])
        if not len(r):
            assert got[k] == 0.0
            continue
        points = np.column_stack([u[b], scale[k] * w[r]])
        major = np.linalg.eigvalsh(np.cov(points.T, bias=True))[-1]
        assert got[k] == pytest.approx(4.0 * np.sqrt(major), rel=1e-9)
