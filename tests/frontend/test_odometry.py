import numpy as np
import pytest

from frontend.odometry import (
    OdometryParams,
    RadarOdometry,
    _velocity,
    antenna_direction,
    pool_range,
)
from frontend.rotation import RotationMethod
from frontend.translation import SubCell
from radarslam.odometry import params_for
from radarslam.types import PolarScan, PowerEncoding, RelativePose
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


def test_pool_range_averages_bins_and_moves_the_first_centre():
    level = np.arange(2 * 10, dtype=np.float32).reshape(2, 10)
    pooled, dr, offset = pool_range(level, 0.05, 0.025, 3)
    np.testing.assert_allclose(pooled, [[1, 4, 7], [11, 14, 17]])  # the 10th bin is dropped
    assert dr == pytest.approx(0.15) and offset == pytest.approx(0.075)  # centre of bins 0-2


def u8_scan(codes: np.ndarray, dr: float = 0.0438) -> PolarScan:
    n_rays = codes.shape[0]
    return PolarScan(
        t=0.0,
        azimuths=np.linspace(0, 2 * np.pi, n_rays, endpoint=False),
        ray_times=np.linspace(0, 0.25, n_rays),
        range_resolution=dr,
        range_offset=dr / 2,
        power=codes,
        encoding=PowerEncoding.DB_U8,
        db_range=(-5.0, 65.0),
    )


def test_byte_scans_give_the_float_intensity_pooled_to_the_map_cell():
    """The sparse byte path must equal the dB table, masked, cropped and pooled by hand."""
    codes = np.random.default_rng(3).integers(0, 120, (40, 3768)).astype(np.uint8)
    scan = u8_scan(codes)
    odo = RadarOdometry(OdometryParams(cell_size=0.39, max_range=100.0))
    level, dr, offset = odo.intensity(scan)
    db = -5.0 + codes.astype(np.float64) * 70.0 / 255.0
    floor = np.median(db[:, ::7]) + odo.p.floor_db
    want = np.clip(db - floor, 0.0, None)
    want[:, scan.range_offset + 0.0438 * np.arange(3768) < odo.p.min_range] = 0.0
    want, want_dr, want_offset = pool_range(want.astype(np.float32), 0.0438, 0.0219, 8)
    assert dr == pytest.approx(want_dr) and offset == pytest.approx(want_offset)
    reach_bins = (1.1 * 100.0 + 0.39 - 0.0219) / 0.0438
    assert level.shape == (40, int((np.ceil(reach_bins) + 2) // 8))  # what the map can see
    np.testing.assert_allclose(level, want[:, : level.shape[1]], atol=1e-4)


def test_pooled_maps_refine_the_translation_band_limited_and_bin_maps_by_parabola():
    navtech = params_for(u8_scan(np.zeros((40, 3768), np.uint8)), RotationMethod.RADON)
    assert navtech.cell_size > 0.3 and navtech.subcell is SubCell.BAND_LIMITED
    assert not navtech.refine_points  # its point targets are no finer than the pooled bins
    k2pi = u8_scan(np.zeros((360, 267), np.uint8), dr=K2PI.range_resolution)
    assert params_for(k2pi, RotationMethod.RADON).subcell is SubCell.PARABOLA
    assert params_for(k2pi, RotationMethod.RADON).refine_points
    along = {
        s: RadarOdometry(OdometryParams(subcell=s))._covariance(20, 100)[0, 0] for s in SubCell
    }
    assert along[SubCell.BAND_LIMITED] > 4 * along[SubCell.PARABOLA]  # (9.8 / 4.3)^2 cells


def pair(t0: float, t1: float, dx: float, dyaw: float, valid: bool = True) -> RelativePose:
    return RelativePose(t0, t1, dx, 0.0, dyaw, np.eye(3), 10.0, valid)


def test_the_next_scan_is_deskewed_with_the_motion_extrapolated_from_two_consecutive_pairs():
    odo = RadarOdometry()
    odo.velocity = odo._predicted(pair(0.0, 0.25, 0.5, 0.025))
    assert odo.velocity == pytest.approx((2.0, 0.0, 0.10))  # one pair: its own velocity
    odo.velocity = odo._predicted(pair(0.25, 0.5, 0.75, 0.0625))  # braking or a turn's ramp
    assert odo.velocity == pytest.approx((4.0, 0.0, 0.40))
    odo.velocity = odo._predicted(pair(0.75, 1.0, 0.75, 0.0625))  # a gap: no trend across it
    assert odo.velocity == pytest.approx((3.0, 0.0, 0.25))
    odo.reset()
    assert odo.velocity == (0.0, 0.0, 0.0) and odo.previous is None
    assert odo._predicted(pair(5.0, 5.25, 0.25, 0.0)) == pytest.approx((1.0, 0.0, 0.0))


def test_pairs_a_revolution_of_a_second_long_are_not_extrapolated():
    odo = RadarOdometry()
    odo._predicted(pair(0.0, 1.0, 2.0, 0.10))
    assert odo._predicted(pair(1.0, 2.0, 3.0, 0.25)) == pytest.approx((3.0, 0.0, 0.25))


class CountingRedraws(RadarOdometry):
    redraws = 0

    def _redraw_and_register(self, *args):
        self.redraws += 1
        return super()._redraw_and_register(*args)


class HoldingTheLastVelocity(CountingRedraws):
    def _predicted(self, rel):
        return _velocity(rel)


def test_a_turn_ramp_is_deskewed_again_less_often_with_the_extrapolated_motion(natural_scene):
    ramp = [MotionSegment(3.0, 8.0), MotionSegment(6.0, 8.0, 0.8)]  # 0.4 rad/s^2 over 2 s
    traj = simulate_motion(ramp, 9.0, MotionParams(smoothing_s=2.0), np.random.default_rng(0))
    radar = PanoramicRadar(NAVTECH, natural_scene, traj, seed=5)
    scans = [radar.scan(k) for k in range(4, 24)]  # 1-6 s: the whole ramp
    redraws = {}
    for kind in (CountingRedraws, HoldingTheLastVelocity):
        odo = kind(params_for(scans[0], RotationMethod.RADON))
        pairs = [odo.process(scan) for scan in scans]
        assert all(p.valid for p in pairs[1:])
        redraws[kind] = odo.redraws
    assert redraws[CountingRedraws] < redraws[HoldingTheLastVelocity]
