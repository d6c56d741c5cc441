"""Loop closures: Scan Context candidates verified by registration, turned by the yaw guess."""

from dataclasses import replace

import numpy as np
import pytest

from frontend.rotation import RotationMethod
from radarslam.config import LoopClosureConfig
from radarslam.loops import LoopDetector, compact
from radarslam.odometry import params_for
from radarslam.slam_report import loop_precision
from radarslam.trajectory import Trajectory2D
from radarslam.types import between
from tests.backend.test_place_recognition import render, scatterers

PLACE = (0.0, 0.0, 0.3)
RETURN = (1.5, -2.0, 0.3 + np.pi - 0.2)  # back at the place after a U-turn
ELSEWHERE = (150.0, 150.0, 0.0)


def scan_at(world, pose, t: float, seed: int):
    scan = render(world, pose, seed=seed)
    return replace(scan, t=t, ray_times=scan.ray_times + t)


@pytest.fixture(scope="module")
def world():
    return scatterers(seed=3)


def detector(world, **cfg):
    scan = scan_at(world, PLACE, 0.0, 0)
    cfg = {"place_every": 1, "exclude_recent": 1, **cfg}
    return LoopDetector(LoopClosureConfig(**cfg), params_for(scan, RotationMethod.RADON, False))


def test_a_return_after_a_u_turn_closes_a_loop_with_the_true_relative_pose(world):
    loops = detector(world)
    assert loops.push(0, scan_at(world, PLACE, 0.0, 0), 0.0) is None
    assert loops.push(1, scan_at(world, ELSEWHERE, 10.0, 1), 200.0) is None
    loop = loops.push(2, scan_at(world, RETURN, 20.0, 2), 400.0)
    assert loop is not None and (loop.i, loop.j) == (0, 2)
    true = between(np.array(PLACE), np.array(RETURN))
    assert loop.delta[0] == pytest.approx(true[0], abs=0.3)
    assert loop.delta[1] == pytest.approx(true[1], abs=0.3)
    assert np.angle(np.exp(1j * (loop.delta[2] - true[2]))) == pytest.approx(0.0, abs=0.02)
    assert np.all(np.linalg.eigvalsh(loop.covariance) > 0)
    assert loops.counters.places == 3 and loops.counters.loops_verified == 1


def test_implausible_candidates_are_not_registered(world):
    loops = detector(world)
    loops.push(0, scan_at(world, PLACE, 0.0, 0), 0.0)
    loops.push(1, scan_at(world, ELSEWHERE, 10.0, 1), 200.0)
    assert loops.push(2, scan_at(world, RETURN, 20.0, 2), 400.0, lambda k: False) is None
    assert loops.counters.loop_candidates == 0 and loops.counters.loops_verified == 0


def test_places_are_only_every_nth_keyframe_and_a_high_bar_rejects(world):
    loops = detector(world, place_every=2, min_quality=1e6)
    for k, (pose, t) in enumerate([(PLACE, 0.0), (ELSEWHERE, 5.0), (ELSEWHERE, 10.0)]):
        loops.push(k, scan_at(world, pose, t, k), 0.0)
    assert loops.counters.places == 2
    assert loops.push(4, scan_at(world, RETURN, 20.0, 4), 0.0) is None
    assert loops.counters.loop_candidates >= 1 and loops.counters.loops_verified == 0


def test_compact_scans_keep_the_db_within_quantisation(world):
    scan = scan_at(world, PLACE, 0.0, 0)
    small = compact(scan, params_for(scan, RotationMethod.RADON, False))
    assert small.power.dtype == np.uint8 and small.power.nbytes * 4 == scan.power.nbytes
    db, back = scan.power_db(), small.power_db()
    kept = db >= small.db_range[0]
    assert np.max(np.abs(db[kept] - back[kept])) <= 80.0 / 255 / 2 + 1e-4


def test_loop_precision_against_the_truth():
    t = np.linspace(0.0, 100.0, 101)
    gt = Trajectory2D(t, np.cos(t / 20), np.sin(t / 20), t / 20 + np.pi / 2)
    a, b = (10.0, 70.0)
    pa = np.array([np.cos(a / 20), np.sin(a / 20), a / 20 + np.pi / 2])
    pb = np.array([np.cos(b / 20), np.sin(b / 20), b / 20 + np.pi / 2])
    true = tuple(between(pa, pb))
    wrong = (true[0] + 1.5, true[1], true[2])
    assert loop_precision([], gt) is None
    assert loop_precision([(a, b, true)], gt) == pytest.approx(1.0)
    assert loop_precision([(a, b, true), (a, b, wrong)], gt) == pytest.approx(0.5)
