"""Phase correlation must not amplify noise in the frequencies a map leaves empty."""

import numpy as np
import pytest

import frontend.correlation as correlation
from frontend.rotation import RotationEstimator, RotationMethod, radial_taper
from frontend.translation import TranslationCorrelator
from tests.frontend.synthetic import GRID, render, seen_from, world_points

YAW, DX, DY = 0.07, 1.3, -0.4


def jitter(image: np.ndarray, seed: int) -> np.ndarray:
    """The map with a 1e-5 relative perturbation, far below any real change."""
    noise = np.random.default_rng(seed).standard_normal(image.shape)
    return (image * (1.0 + 1e-5 * noise)).astype(np.float32)


def estimates(before: np.ndarray, after: np.ndarray) -> tuple[float, float, float]:
    rotation = RotationEstimator(RotationMethod.RADON, GRID.n_pixels)
    yaw = rotation.estimate(rotation.signature(before), rotation.signature(after)).angle
    correlator = TranslationCorrelator(radial_taper(GRID.n_pixels), GRID.cell_size)
    moved = render(seen_from(world_points(), DX, DY, 0.0))
    shift = correlator.estimate(correlator.spectrum(before), moved)
    return yaw, shift.dx, shift.dy


def sensitivity() -> float:
    """The largest change of (yaw, dx, dy) over a few 1e-5 perturbations of the previous map."""
    points = world_points()
    before, after = render(points), render(seen_from(points, 0.0, 0.0, YAW))
    base = np.array(estimates(before, after))
    return max(
        float(np.max(np.abs(np.array(estimates(jitter(before, s), after)) - base)))
        for s in range(3)
    )


def test_tiny_map_changes_leave_the_motion_unchanged():
    assert sensitivity() < 1e-5


def test_plain_phase_correlation_is_the_sensitive_one(monkeypatch):
    plain = correlation.normalised_cross_power
    monkeypatch.setattr(
        "frontend.correlation.normalised_cross_power", lambda a, b: plain(a, b, floor=0.0)
    )
    monkeypatch.setattr(
        "frontend.translation.normalised_cross_power", lambda a, b: plain(a, b, floor=0.0)
    )
    assert sensitivity() > 1e-4


def test_floor_keeps_the_motion():
    points = world_points()
    yaw, dx, dy = estimates(render(points), render(seen_from(points, 0.0, 0.0, YAW)))
    assert yaw == pytest.approx(YAW, abs=3e-3)
    assert (dx, dy) == pytest.approx((DX, DY), abs=0.1)
