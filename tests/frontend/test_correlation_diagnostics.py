"""The correlations the front-end exposes for display: the rotation curve in degrees, the centred
translation surface and the odometry's record of the registration behind each pair."""

from dataclasses import replace

import numpy as np
import pytest

from frontend.odometry import RadarOdometry
from frontend.rotation import RotationEstimator, RotationMethod, correlation_curve, radial_taper
from frontend.translation import TranslationCorrelator, centred_surface
from sim.motion import MotionParams, MotionSegment, simulate_motion
from sim.radar import K2PI, PanoramicRadar
from tests.conftest import point_scene
from tests.frontend.synthetic import GRID, render, seen_from, world_points


@pytest.mark.parametrize(
    ("method", "yaw"),
    [
        (RotationMethod.RADON, 0.2),
        (RotationMethod.RADON, -0.6),
        (RotationMethod.RADON_EXPLICIT, -0.6),
        (RotationMethod.FOURIER_MELLIN, 0.2),
    ],
)
def test_rotation_curve_peaks_at_the_estimated_yaw_in_degrees(method, yaw):
    est = RotationEstimator(method, GRID.n_pixels)
    points = world_points(1)
    before, after = render(points), render(seen_from(points, 0.0, 0.0, yaw))
    rotation = est.estimate(est.signature(before), est.signature(after))
    assert rotation.correlation is not None
    angles, curve = correlation_curve(rotation.correlation)
    assert len(angles) == est.grid.n_theta and np.all(np.diff(angles) > 0)
    assert angles[0] == -90.0 and angles[-1] < 90.0
    bin_deg = 180.0 / est.grid.n_theta
    assert angles[np.argmax(curve)] == pytest.approx(np.degrees(rotation.angle), abs=bin_deg)


def test_curve_angles_follow_the_estimator_sign():
    """A peak at circular bin 3 is a map shift of +3 bins, a yaw of -3 bins."""
    correlation = np.zeros(360)
    correlation[3] = 1.0
    angles, curve = correlation_curve(correlation)
    assert angles[np.argmax(curve)] == pytest.approx(-1.5)


def test_centred_surface_puts_zero_shift_in_the_middle_forward_up_left_left():
    surface = np.zeros((40, 40))
    surface[3, 40 - 2] = 1.0  # a shift of dx = +3, dy = -2 cells
    crop = centred_surface(surface, 5)
    assert crop.shape == (11, 11)
    row, col = np.unravel_index(np.argmax(crop), crop.shape)
    assert (row, col) == (5 - 3, 5 + 2)  # forward is up, left is left
    assert centred_surface(surface, 64).shape == (39, 39)  # no shift twice


def test_translation_surface_peak_is_the_estimated_shift():
    points = world_points(2)
    before, after = render(points), render(seen_from(points, 2.0, -1.0, 0.0))
    correlator = TranslationCorrelator(radial_taper(GRID.n_pixels), GRID.cell_size)
    est = correlator.estimate(correlator.spectrum(before), after)
    assert est.surface is not None and est.surface.shape == before.shape
    crop = centred_surface(est.surface, 20)
    row, col = np.unravel_index(np.argmax(crop), crop.shape)
    assert (20 - row, 20 - col) == (round(est.dx / GRID.cell_size), round(est.dy / GRID.cell_size))


def test_odometry_keeps_the_registration_behind_each_pair():
    scene = point_scene([(8.0 * np.cos(a), 8.0 * np.sin(a)) for a in np.linspace(0, 6, 12)])
    traj = simulate_motion(
        [MotionSegment(2.0, 2.0)], 2.0, MotionParams(smoothing_s=0), np.random.default_rng(0)
    )
    radar = PanoramicRadar(K2PI, scene, traj, seed=1)
    odo = RadarOdometry()
    assert odo.process(radar.scan(0)) is None
    for k in (1, 2):
        rel = odo.process(radar.scan(k))
        assert rel is not None
        found = odo.diagnostics(rel)
        assert found is not None and found.pair.t1 == rel.t1
        assert min(found.rotation.psr, found.translation.psr) == pytest.approx(rel.quality)
        # The pair starts from the correlation's shift; point targets refine it within a cell.
        assert abs(found.translation.dx - rel.dx) < odo.p.cell_size
        # A copy flagged invalid afterwards (as the SLAM does across a radar gap) still matches.
        assert odo.diagnostics(replace(rel, valid=False, quality=-1.0)) is found
    assert odo.diagnostics(replace(rel, dx=rel.dx + 1.0)) is None
