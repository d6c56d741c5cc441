import numpy as np
import pytest

from frontend.ppi import rotate_polar
from frontend.rotation import radial_taper
from frontend.translation import TranslationCorrelator
from tests.frontend.synthetic import GRID, render, seen_from, world_points


def scene_map(dx: float, dy: float, seed: int = 0) -> np.ndarray:
    return render(seen_from(world_points(seed), dx, dy, 0.0))


@pytest.mark.parametrize("dx, dy", [(2.0, 0.0), (3.3, -0.4), (-1.2, 0.75)])
def test_recovers_the_motion_in_the_previous_frame(dx, dy):
    before, after = scene_map(0.0, 0.0), scene_map(dx, dy)
    correlator = TranslationCorrelator(radial_taper(GRID.n_pixels), GRID.cell_size)
    est = correlator.estimate(correlator.spectrum(before), after)
    assert est.dx == pytest.approx(dx, abs=0.15)
    assert est.dy == pytest.approx(dy, abs=0.15)
    assert est.psr > 10


def test_rotate_polar_moves_rays_by_phi():
    polar = np.random.default_rng(1).uniform(0, 1, (360, 50)).astype(np.float32)
    az = np.arange(360) * 2 * np.pi / 360
    step = 2 * np.pi / 360
    np.testing.assert_allclose(
        rotate_polar(polar, az, 3 * step), np.roll(polar, 3, axis=0), atol=1e-5
    )
    half = rotate_polar(polar, az, 0.5 * step)
    np.testing.assert_allclose(half, 0.5 * (polar + np.roll(polar, 1, axis=0)), atol=1e-5)
