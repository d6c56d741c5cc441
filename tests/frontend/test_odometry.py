import numpy as np
import pytest

from frontend.odometry import OdometryParams, RadarOdometry, antenna_direction
from sim.motion import MotionParams, MotionSegment, simulate_motion
from sim.radar import K2PI, NAVTECH, PanoramicRadar
from sim.scenarios import BuildContext, ScenarioName, build_scenario
from sim.scenes import SceneBuilder


def relative_truth(traj, t0, t1):
    x0, y0, a0 = traj.pose_at(t0)
    x1, y1, a1 = traj.pose_at(t1)
    c, s = np.cos(a0), np.sin(a0)
    return c * (x1 - x0) + s * (y1 - y0), -s * (x1 - x0) + c * (y1 - y0), a1 - a0


def run(scene, traj, n_scans, params=K2PI, odometry: OdometryParams | None = None):
    radar = PanoramicRadar(params, scene, traj, seed=5)
    odo = RadarOdometry(odometry)
    out = []
    for k in range(n_scans):
        rel = odo.process(radar.scan(k))
        if rel is not None:
            out.append((rel, relative_truth(traj, rel.t0, rel.t1)))
    return out


@pytest.fixture(scope="module")
def natural_scene():
    return build_scenario(
        ScenarioName.EXP1, 30.0, np.random.default_rng([0, 1]), BuildContext(110.0)
    ).scene


def test_straight_driving(natural_scene):
    start = (10.0, 5.0, 0.4)
    traj = simulate_motion(
        [MotionSegment(8, 2.5)], 8, MotionParams(smoothing_s=0), np.random.default_rng(0), start
    )
    for rel, (dx, dy, dyaw) in run(natural_scene, traj, 6):
        assert rel.valid
        assert rel.dx == pytest.approx(dx, abs=0.15)
        assert rel.dy == pytest.approx(dy, abs=0.1)
        assert rel.dyaw == pytest.approx(dyaw, abs=5e-3)
        assert rel.covariance.shape == (3, 3) and np.all(np.diag(rel.covariance) > 0)


@pytest.mark.parametrize("rate, tolerance", [(-0.3, 8e-3), (0.15, 4e-3)])
def test_turning_in_place_is_undistorted(natural_scene, rate, tolerance):
    motion = [MotionSegment(8, 0.0, rate)]
    traj = simulate_motion(
        motion, 8, MotionParams(smoothing_s=0), np.random.default_rng(0), (10.0, 5.0, 0.0)
    )
    for rel, (_, _, dyaw) in run(natural_scene, traj, 5):
        assert rel.dyaw == pytest.approx(dyaw, abs=tolerance)


def test_featureless_scan_is_flagged_not_zeroed():
    empty = SceneBuilder().build("empty")
    traj = simulate_motion([MotionSegment(5, 1.0)], 5, MotionParams(), np.random.default_rng(0))
    results = run(empty, traj, 3)
    assert results and all(not rel.valid for rel, _ in results)


def test_antenna_direction():
    assert antenna_direction(PanoramicRadar(K2PI, SceneBuilder().build("e"), None, 0).azimuths) == 1  # type: ignore[arg-type]
    assert (
        antenna_direction(PanoramicRadar(NAVTECH, SceneBuilder().build("e"), None, 0).azimuths)
        == -1
    )  # type: ignore[arg-type]


def test_fast_driving_is_recovered_by_the_speed_guesses(natural_scene):
    """At 15 m/s and one revolution per second, a pair without a usable prediction is smeared."""
    start = (10.0, 5.0, 0.3)
    traj = simulate_motion(
        [MotionSegment(6, 15.0, 0.05)],
        6,
        MotionParams(smoothing_s=0),
        np.random.default_rng(0),
        start,
    )
    results = run(natural_scene, traj, 3)
    for rel, (dx, dy, dyaw) in results:
        assert rel.dx == pytest.approx(dx, abs=0.3)
        assert rel.dy == pytest.approx(dy, abs=0.3)
        assert rel.dyaw == pytest.approx(dyaw, abs=0.01)


def test_ring_refinement_improves_the_yaw_while_turning_at_speed(natural_scene):
    traj = simulate_motion(
        [MotionSegment(8, 2.5, -0.2)],
        8,
        MotionParams(smoothing_s=0),
        np.random.default_rng(0),
        (10.0, 5.0, 0.4),
    )
    errors = {}
    for refine in (False, True):
        pairs = run(natural_scene, traj, 6, odometry=OdometryParams(refine_rotation=refine))
        errors[refine] = np.array([rel.dyaw - truth[2] for rel, truth in pairs])
    assert np.max(np.abs(errors[True])) < 1.5e-3
    assert np.mean(np.abs(errors[True])) < 0.85 * np.mean(np.abs(errors[False]))
