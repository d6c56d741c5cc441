import numpy as np
import pytest
from scipy.ndimage import map_coordinates

from frontend.rotation import (
    RingCorrelator,
    RotationEstimator,
    RotationMethod,
    _bilinear_zero_padded,
    _wrapped_bilinear,
    radial_taper,
)
from tests.frontend.synthetic import GRID, render, seen_from, world_points


def maps_for_yaw(yaw: float, seed: int = 0):
    """The previous map, and the map after the vehicle turns by `yaw` (the scene turns by -yaw)."""
    points = world_points(seed)
    return render(points), render(seen_from(points, 0.0, 0.0, yaw))


@pytest.mark.parametrize("method", list(RotationMethod))
@pytest.mark.parametrize("yaw", [0.0123, -0.2, 0.6])
def test_recovers_the_vehicle_yaw(method, yaw):
    est = RotationEstimator(method, GRID.n_pixels)
    before, after = maps_for_yaw(yaw)
    r = est.estimate(est.signature(before), est.signature(after))
    tolerance = 3e-3 if method is RotationMethod.RADON else 6e-3
    assert r.angle == pytest.approx(yaw, abs=tolerance)
    assert r.psr > 10


def test_sub_bin_refinement_beats_the_theta_grid():
    est = RotationEstimator(RotationMethod.RADON, GRID.n_pixels)
    errors = []
    for i, yaw in enumerate(np.linspace(0.001, 0.02, 7)):
        before, after = maps_for_yaw(yaw, seed=i)
        errors.append(est.estimate(est.signature(before), est.signature(after)).angle - yaw)
    bin_width = np.pi / 360
    assert np.max(np.abs(errors)) < 0.5 * bin_width
    assert np.median(np.abs(errors)) < 0.15 * bin_width


def test_fast_and_explicit_radon_agree():
    before, after = maps_for_yaw(0.137, seed=3)
    fast = RotationEstimator(RotationMethod.RADON, GRID.n_pixels)
    slow = RotationEstimator(RotationMethod.RADON_EXPLICIT, GRID.n_pixels)
    a = fast.estimate(fast.signature(before), fast.signature(after)).angle
    b = slow.estimate(slow.signature(before), slow.signature(after)).angle
    assert a == pytest.approx(b, abs=3e-3)


def test_angle_is_restricted_to_half_a_turn():
    """The semi-symmetry of the Radon transform folds a 2 rad turn onto 2 - pi."""
    est = RotationEstimator(RotationMethod.RADON, GRID.n_pixels)
    before, after = maps_for_yaw(2.0, seed=4)
    angle = est.estimate(est.signature(before), est.signature(after)).angle
    assert angle == pytest.approx(2.0 - np.pi, abs=6e-3)


def test_translation_does_not_change_the_signature():
    est = RotationEstimator(RotationMethod.RADON, GRID.n_pixels)
    before, _ = maps_for_yaw(0.0, seed=5)
    shifted = np.roll(np.roll(before, 7, axis=0), -4, axis=1)
    r = est.estimate(est.signature(before), est.signature(shifted))
    assert r.angle == pytest.approx(0.0, abs=2e-3)


def test_radial_taper_is_rotation_symmetric_and_zero_at_the_edge():
    w = radial_taper(101)
    np.testing.assert_allclose(w, w.T)
    np.testing.assert_allclose(w, w[::-1, :])
    assert w[50, 50] == 1.0 and w[0, 0] == 0.0 and w[50, 0] == 0.0


def test_wrong_map_size_is_rejected():
    with pytest.raises(ValueError, match="does not match"):
        RotationEstimator(RotationMethod.RADON, 64).signature(np.zeros((65, 65)))


@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("yaw", [0.3, -0.3, 0.05])
def test_undistort_yaw_inverts_the_revolution_stretch(direction, yaw):
    from frontend.odometry import undistort_yaw

    map_yaw = yaw / (1 + direction * yaw / (2 * np.pi))
    assert undistort_yaw(map_yaw, direction) == pytest.approx(yaw, rel=1e-12)


def rings_about_previous_sensor(dx: float, dy: float, yaw: float, seed: int, miss=(0.0, 0.0)):
    """Ring spectra of the previous map and of the current one about the previous sensor (which
    sits at R(-yaw)(-d) in the current frame), that place missed by `miss` metres."""
    points = world_points(seed)
    before, after = render(points), render(seen_from(points, dx, dy, yaw))
    c, s = np.cos(yaw), np.sin(yaw)
    origin = (-(c * dx + s * dy) + miss[0], s * dx - c * dy + miss[1])
    rings = RingCorrelator(GRID.n_pixels, GRID.cell_size)
    return rings, rings.rings(before), rings.rings(after, origin)


@pytest.mark.parametrize("dx, dy, yaw", [(1.3, -0.4, 0.0123), (3.0, 0.5, -0.2), (0.0, 0.0, 0.6)])
def test_rings_give_the_yaw_of_translated_maps_finer_than_the_signature(dx, dy, yaw):
    rings, before, after = rings_about_previous_sensor(dx, dy, yaw, seed=7)
    r = rings.estimate(before, after)
    assert r.angle == pytest.approx(yaw, abs=2e-4)  # the signature is off by 3e-4..6e-4 here
    assert r.psr > 20


def test_rings_about_the_wrong_place_have_no_clear_peak():
    """What the odometry's fallback relies on: a wrong translation gives a weak ring peak."""
    rings, before, after = rings_about_previous_sensor(2.0, 1.0, 0.004, seed=8, miss=(8.0, -6.0))
    assert rings.estimate(before, after).psr < 6.0


def test_rings_off_the_map_are_zero():
    rings = RingCorrelator(GRID.n_pixels, GRID.cell_size)
    far = rings.rings(np.ones((GRID.n_pixels, GRID.n_pixels), np.float32), (1e3, 0.0))
    assert not np.any(far)


def test_signature_from_a_given_spectrum_is_the_same():
    """The front-end passes the translation spectrum (same map, same taper) to save an FFT."""
    from scipy import fft as sfft

    est = RotationEstimator(RotationMethod.RADON, 64)
    image = np.random.default_rng(2).random((64, 64)).astype(np.float32)
    spectrum = sfft.rfft2(image * est.taper)
    np.testing.assert_array_equal(est.signature(image, spectrum), est.signature(image))
    assert not np.allclose(est.signature(image, spectrum[::-1]), est.signature(image))


def test_the_signature_resampling_is_map_coordinates_with_grid_wrap():
    rng = np.random.default_rng(2)
    image = rng.random((16, 9)).astype(np.float32)
    rows, cols = rng.uniform(-20, 20, (3, 50)), rng.uniform(-2, 11, (3, 50))  # wraps both ways
    sampled = (_wrapped_bilinear(image.shape, rows, cols) @ image.ravel()).reshape(rows.shape)
    expected = map_coordinates(image, [rows, cols], order=1, mode="grid-wrap")
    np.testing.assert_allclose(sampled, expected, rtol=1e-6, atol=1e-6)


def test_off_centre_ring_samples_are_bilinear_with_zeros_beyond_the_map():
    rng = np.random.default_rng(3)
    image = rng.random((20, 24)).astype(np.float32)
    rows, cols = rng.uniform(-5, 25, (4, 60)), rng.uniform(-5, 29, (4, 60))  # some far off
    shift = (1.3, -2.7)
    sampled = _bilinear_zero_padded(image, rows, cols, shift)
    coords = [rows - shift[0], cols - shift[1]]
    expected = map_coordinates(image, coords, order=1, mode="grid-constant", cval=0.0)
    assert sampled.shape == rows.shape and np.count_nonzero(expected == 0) > 10
    np.testing.assert_allclose(sampled, expected, rtol=1e-5, atol=1e-5)
