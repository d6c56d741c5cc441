"""The radar-odometry covariance: its model (cells and bins over PSR, inflated when a pair's peaks
fall below the run's usual level) and its honesty on a simulated drive against the truth."""

import numpy as np
import pytest

from frontend.odometry import OdometryParams, RadarOdometry
from sim.motion import MotionParams, MotionSegment, simulate_motion
from sim.radar import K2PI, PanoramicRadar
from sim.scenarios import BuildContext, ScenarioName, build_scenario

BIN = np.pi / OdometryParams().n_theta
USUAL = (20.0, 220.0)  # K2Pi rotation and translation PSRs on a straight orchard drive
K2PI_MAP = OdometryParams(cell_size=K2PI.range_resolution)  # the cell the pipeline picks


def sigmas(odo: RadarOdometry, rot_psr: float, trans_psr: float) -> np.ndarray:
    return np.sqrt(np.diag(odo._covariance(rot_psr, trans_psr)))


def test_core_sigmas_are_cells_and_bins_over_the_psr():
    odo = RadarOdometry(K2PI_MAP)
    cell = odo.p.cell_size
    first = sigmas(odo, *USUAL)  # no history yet: the core alone
    along, across = RadarOdometry.CORE_CELLS[odo.p.subcell]
    expected = [
        along * cell / USUAL[1],
        across * cell / USUAL[1],
        RadarOdometry.YAW_BINS * BIN / USUAL[0],
    ]
    np.testing.assert_allclose(first, expected)
    # K2Pi orchard pairs err by ~0.007 m (dx), 0.005 m (dy) and 0.4 mrad at these PSRs
    assert first[0] == pytest.approx(0.0075, rel=0.2) and first[2] == pytest.approx(4e-4, rel=0.2)
    sharper = sigmas(RadarOdometry(K2PI_MAP), 2 * USUAL[0], 2 * USUAL[1])
    np.testing.assert_allclose(sharper, first / 2)


def test_a_pair_weaker_than_the_usual_ones_is_inflated_up_to_the_cap():
    odo = RadarOdometry()
    for _ in range(RadarOdometry.REFERENCE_PAIRS):
        core = sigmas(odo, *USUAL)
    assert sigmas(odo, *USUAL) == pytest.approx(core)  # at the usual level: the core
    slight = sigmas(odo, 0.95 * USUAL[0], USUAL[1]) / (core / 0.95 * np.array([1, 1, 1 / 0.95]))
    assert np.all(slight < 1.05)  # 5 % below the usual rotation PSR: hardly inflated
    # the translation PSR 40 % down, as in a headland turn: the sigmas grow by the cap
    turn = sigmas(odo, USUAL[0], 0.6 * USUAL[1])
    np.testing.assert_allclose(turn[:2], core[:2] / 0.6 * RadarOdometry.MAX_INFLATION)
    np.testing.assert_allclose(turn[2], core[2] * RadarOdometry.MAX_INFLATION)
    assert RadarOdometry.MAX_INFLATION > 3.0


def test_an_invalid_pair_is_inflated_to_the_cap():
    """A pair below min_psr (used only filled in from its neighbours) gets the capped tail."""
    odo = RadarOdometry()
    for _ in range(RadarOdometry.REFERENCE_PAIRS):
        sigmas(odo, *USUAL)
    weak = (0.25 * USUAL[0], 0.25 * USUAL[1])  # rotation PSR 5, below min_psr
    core = sigmas(RadarOdometry(), *weak)
    np.testing.assert_allclose(sigmas(odo, *weak), core * RadarOdometry.MAX_INFLATION)


def test_the_usual_level_follows_valid_registrations_only():
    odo = RadarOdometry()
    for _ in range(10):
        sigmas(odo, *USUAL)
    for _ in range(3 * RadarOdometry.REFERENCE_PAIRS):
        sigmas(odo, 4.0, 60.0)  # below min_psr: flagged invalid, kept out of the level
    core = sigmas(RadarOdometry(), *USUAL)
    assert sigmas(odo, *USUAL) == pytest.approx(core)
    for _ in range(RadarOdometry.REFERENCE_PAIRS):
        sigmas(odo, 10.0, 110.0)  # a sparser scene, for long enough: its level is the usual one
    assert sigmas(odo, 10.0, 110.0) == pytest.approx(sigmas(RadarOdometry(), 10.0, 110.0))


@pytest.fixture(scope="module")
def orchard_drive():
    """(normalised errors [n, 3], sigmas [n, 3], truth's turn [n]) of the valid pairs of a K2Pi
    drive through the simulated orchard: straight, a headland-like turn, straight."""
    scene = build_scenario(
        ScenarioName.ORCHARD, 30.0, np.random.default_rng([0, 1]), BuildContext(110.0)
    ).scene
    segments = [MotionSegment(7, 1.5), MotionSegment(5, 1.0, 0.35), MotionSegment(6, 1.5)]
    traj = simulate_motion(segments, 18, MotionParams(), np.random.default_rng(0), (10, 5, 0.4))
    radar = PanoramicRadar(K2PI, scene, traj, seed=5)
    odo = RadarOdometry(K2PI_MAP)
    z, sd, turning = [], [], []
    for k in range(18):
        rel = odo.process(radar.scan(k))
        if rel is None or not rel.valid:
            continue
        (x0, y0, a0), (x1, y1, a1) = traj.pose_at(rel.t0), traj.pose_at(rel.t1)
        c, s = np.cos(a0), np.sin(a0)
        truth = (c * (x1 - x0) + s * (y1 - y0), -s * (x1 - x0) + c * (y1 - y0), a1 - a0)
        error = np.array([rel.dx, rel.dy, rel.dyaw]) - truth
        error[2] = np.angle(np.exp(1j * error[2]))
        sd.append(np.sqrt(np.diag(rel.covariance)))
        z.append(error / sd[-1])
        turning.append(abs(truth[2]))
    return np.array(z), np.array(sd), np.array(turning)


def test_straight_pairs_are_neither_over_nor_under_confident(orchard_drive):
    z, _, turn = orchard_drive
    straight = z[turn < 0.005]
    assert len(straight) >= 8  # nine pairs: the band allows for the sampling spread
    rms = np.sqrt(np.mean(straight**2, axis=0))
    # the former model (one bin / cell at PSR 6) gave a yaw rms of ~0.2 here
    assert np.all((rms > 0.5) & (rms < 2.2)), rms


def test_turning_pairs_are_inflated_to_their_errors(orchard_drive):
    z, sd, turn = orchard_drive
    turning, straight = turn > 0.05, turn < 0.005
    assert turning.sum() >= 3
    assert np.all(np.median(sd[turning], axis=0) > 3.0 * np.median(sd[straight], axis=0))
    # the core alone (no inflation) puts the turn's errors at 10-20 sigma
    rms = np.sqrt(np.mean(z**2, axis=0))
    assert np.all(rms < 2.5), rms
