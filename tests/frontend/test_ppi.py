import numpy as np
import pytest

from frontend.ppi import CartesianGrid, PolarToCartesian, PpiCache


def polar_with_point(azimuths, n_bins, dr, azimuth, rng_m):
    polar = np.zeros((len(azimuths), n_bins), np.float32)
    i = int(np.argmin(np.abs(np.angle(np.exp(1j * (azimuths - azimuth))))))
    polar[i, round(rng_m / dr)] = 1.0
    return polar, azimuths[i], round(rng_m / dr) * dr


@pytest.mark.parametrize("azimuth", [0.0, 0.7, 2.0, -2.5, np.pi])
def test_point_maps_to_x_forward_y_left(azimuth):
    az = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    grid = CartesianGrid(0.25, 401)
    polar, a, r = polar_with_point(az, 200, 0.25, azimuth, 30.0)
    image = PolarToCartesian(az, 200, 0.25, grid)(polar)
    row, col = np.unravel_index(np.argmax(image), image.shape)
    x, y = grid.xy()
    assert x[row, col] == pytest.approx(r * np.cos(a), abs=0.6)
    assert y[row, col] == pytest.approx(r * np.sin(a), abs=0.6)


def test_azimuths_given_on_zero_to_two_pi():
    """A target at -100 deg, with azimuths numbered 0..2 pi rather than -pi..pi."""
    az = np.arange(360) * 2 * np.pi / 360
    polar, _, _ = polar_with_point(az, 100, 0.5, np.deg2rad(-100.0), 30.0)
    grid = CartesianGrid(0.5, 161)
    image = PolarToCartesian(az, 100, 0.5, grid)(polar)
    row, col = np.unravel_index(np.argmax(image), image.shape)
    x, y = grid.xy()
    assert np.rad2deg(np.arctan2(y[row, col], x[row, col])) == pytest.approx(-100.0, abs=1.0)


def test_uses_each_rays_real_azimuth():
    """Rays bunched unevenly: a target in the ray at 100 deg must appear at 100 deg, not at index
    spacing."""
    az = np.deg2rad(np.concatenate([np.arange(0, 90, 0.5), np.arange(90, 360, 1.5)]))
    az = np.angle(np.exp(1j * az))
    polar, _a, _r = polar_with_point(az, 100, 0.5, np.deg2rad(100.0), 40.0)
    grid = CartesianGrid(0.5, 201)
    image = PolarToCartesian(az, 100, 0.5, grid)(polar)
    row, col = np.unravel_index(np.argmax(image), image.shape)
    x, y = grid.xy()
    assert np.rad2deg(np.arctan2(y[row, col], x[row, col])) == pytest.approx(100.0, abs=1.0)


def test_constant_polar_map_gives_constant_disc():
    az = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    grid = CartesianGrid(0.5, 101)
    image = PolarToCartesian(az, 100, 0.5, grid)(np.ones((400, 100), np.float32))
    x, y = grid.xy()
    inside = np.hypot(x, y) < 49.0
    np.testing.assert_allclose(image[inside], 1.0, rtol=1e-5)
    assert np.all(image[np.hypot(x, y) > 50.0] == 0.0)


def test_cache_reuses_one_resampler_per_geometry():
    cache = PpiCache(CartesianGrid(1.0, 51))
    az = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    assert cache.get(az, 30, 1.0) is cache.get(az.copy(), 30, 1.0)
    assert cache.get(az, 30, 1.0) is not cache.get(az + 0.01, 30, 1.0)


def test_wrong_shape_is_rejected():
    az = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    with pytest.raises(ValueError, match="does not match"):
        PolarToCartesian(az, 30, 1.0, CartesianGrid(1.0, 51))(np.zeros((90, 31)))
