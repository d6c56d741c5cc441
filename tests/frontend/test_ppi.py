import numpy as np
import pytest

from frontend.ppi import CartesianGrid, DeskewingResampler, PolarToCartesian, PpiCache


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


def reference_deskew(resampler, polar, azimuths, ray_times, t_ref, dr, offset, velocity, rotation):
    """The de-skew written with np.interp and map_coordinates, as DeskewingResampler did before
    it gathered from cached indices."""
    from scipy.ndimage import map_coordinates

    from frontend.ppi import _sorted_ray_position, rotate_polar

    dt_ray = (ray_times - t_ref).astype(np.float32)
    if rotation:
        polar = rotate_polar(polar, azimuths, rotation)
        dt_ray = rotate_polar(dt_ray[:, None], azimuths, rotation)[:, 0]
        c, s = np.cos(rotation), np.sin(rotation)
        velocity = (
            c * velocity[0] - s * velocity[1],
            s * velocity[0] + c * velocity[1],
            velocity[2],
        )
    x, y = (v.ravel()[resampler.inside].astype(np.float32) for v in resampler.grid.xy())
    r0, a0 = np.hypot(x, y), np.arctan2(y, x)
    order, pos, spacing = _sorted_ray_position(azimuths, a0)
    pos0, spacing = pos.astype(np.float32), spacing.astype(np.float32)
    n = len(azimuths)
    dt = np.interp(pos0, np.arange(n + 1), np.append(dt_ray[order], dt_ray[order[0]]))
    vx, vy, w = velocity
    dx = -vx * dt + w * dt * y
    dy = -vy * dt - w * dt * x
    r = r0 + (x * dx + y * dy) / r0
    pos = pos0 + (x * dy - y * dx) / (r0**2 * spacing)
    f = (r - offset) / dr
    sampled = map_coordinates(polar[order], np.stack([pos, f]), order=1, mode="grid-wrap")
    image = np.zeros(resampler.grid.n_pixels**2, np.float32)
    image[resampler.inside] = np.where((f >= 0) & (f <= polar.shape[1] - 1), sampled, 0.0)
    return image.reshape(resampler.grid.n_pixels, resampler.grid.n_pixels)


@pytest.mark.parametrize("seed", range(6))
def test_deskewing_gives_the_interp_and_map_coordinates_maps(seed):
    """The float32 gathers against the float64 library calls, to float32 rounding of positions."""
    rng = np.random.default_rng(seed)
    n_rays, n_bins = int(rng.integers(40, 200)), int(rng.integers(20, 80))
    azimuths = np.sort(rng.uniform(-np.pi, np.pi, n_rays))
    if seed % 2:
        azimuths = np.linspace(2 * np.pi, 0, n_rays, endpoint=False)  # clockwise, 0..2 pi
    grid = CartesianGrid(float(rng.uniform(0.3, 1.0)), int(rng.integers(30, 90)))  # odd or even
    resampler = DeskewingResampler(grid, float(rng.uniform(10.0, 40.0)))
    polar = rng.random((n_rays, n_bins)).astype(np.float32)
    polar[rng.random(polar.shape) < 0.5] = -0.0  # zeros of either sign, as clipped dB give
    polar[rng.random(polar.shape) < 0.3] = 0.0
    ray_times = 7.0 + np.sort(rng.uniform(0.0, 1.0, n_rays))
    for rotation in (0.0, float(rng.normal(0.0, 0.3))):
        velocity = tuple(rng.normal(0.0, [8.0, 2.0, 0.8]))
        args = (polar, azimuths, ray_times, 7.5, float(rng.uniform(0.2, 0.6)), 0.4, velocity)
        with np.errstate(invalid="ignore", divide="ignore"):  # the centre pixel of odd grids
            expected = reference_deskew(resampler, *args, rotation)
        got = resampler(*args, rotation)
        np.testing.assert_allclose(got, expected, rtol=0.0, atol=1e-4)  # data in [0, 1]


def test_deskewing_at_rest_matches_the_plain_map():
    az = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    grid = CartesianGrid(0.5, 161)
    polar = np.random.default_rng(0).random((360, 80)).astype(np.float32)
    times = np.linspace(0.0, 1.0, 360)
    still = DeskewingResampler(grid, 40.0)(polar, az, times, 0.5, 0.5, 0.0, (0.0, 0.0, 0.0))
    plain = PolarToCartesian(az, 80, 0.5, grid)(polar)
    x, y = grid.xy()
    inside = (np.hypot(x, y) > 1.0) & (np.hypot(x, y) < 39.0)  # the edges are drawn differently
    np.testing.assert_allclose(still[inside], plain[inside], atol=1e-4)  # float32 geometry


def test_deskewing_puts_a_return_where_the_target_is_at_the_reference_time():
    """Driving forward at 10 m/s, a target is seen from up to 5 m behind or ahead of where the
    sensor is at the reference time: the de-skewed map shows it at its reference-frame place."""
    az = np.linspace(-np.pi, np.pi, 720, endpoint=False)
    times = np.linspace(0.0, 1.0, 720)
    target = np.array([20.0, 22.0])  # in the frame at t_ref = 0.5
    sensor_x = 10.0 * (times - 0.5)  # sensor position along x at each ray's time
    seen = np.arctan2(target[1], target[0] - sensor_x)  # bearing of the target from there
    ray = int(np.argmin(np.abs(np.angle(np.exp(1j * (az - seen))))))
    polar = np.zeros((720, 200), np.float32)
    polar[ray, round(np.hypot(target[0] - sensor_x[ray], target[1]) / 0.25)] = 1.0
    grid = CartesianGrid(0.25, 321)
    image = DeskewingResampler(grid, 40.0)(polar, az, times, 0.5, 0.25, 0.0, (10.0, 0.0, 0.0))
    row, col = np.unravel_index(np.argmax(image), image.shape)
    x, y = grid.xy()
    assert np.hypot(x[row, col] - target[0], y[row, col] - target[1]) < 0.4
    assert abs(sensor_x[ray]) > 1.0  # the raw return was drawn more than a metre off


def test_a_nan_ray_time_leaves_its_pixels_nan_instead_of_reading_outside_the_scan():
    az = np.linspace(-np.pi, np.pi, 360, endpoint=False)
    times = np.linspace(0.0, 1.0, 360)
    times[100] = np.nan
    polar = np.ones((360, 80), np.float32)
    grid = CartesianGrid(0.5, 161)
    image = DeskewingResampler(grid, 40.0)(polar, az, times, 0.5, 0.5, 0.0, (5.0, 1.0, 0.3))
    nan = np.isnan(image)
    assert 0 < nan.sum() < 0.05 * image.size  # about the pixels timed by that ray
    assert np.all(image[~nan] <= 1.0 + 1e-5)
