"""Trees in the graph: which observations are associated, and how many of the matches it keeps."""

from dataclasses import replace

import numpy as np

from backend.slam import BackendParams, RadarSlam
from radarslam.types import LandmarkObservations, RelativePose

STEP = 1.0  # m along x per 1 s scan
COV = np.diag([0.01**2, 0.01**2, 0.001**2])
TREES = np.column_stack([np.arange(6.0, 14.0), np.full(8, 7.0)])  # world, beyond the clutter
# Wall and car returns by the road: nearer than every tree, and riding along with the vehicle.
CLUTTER = np.column_stack([np.tile([1.5, -1.5], 6), np.repeat(np.linspace(2.0, 3.0, 6), 2)])


def drive(max_observations: int, max_trees: int, scans: int = 8) -> RadarSlam:
    params = BackendParams(use_gyro=False, use_odometer=False, use_gnss=False)
    slam = RadarSlam(replace(params, max_trees=max_trees, max_observations=max_observations))
    for k in range(scans):
        pair = RelativePose(k - 1.0, float(k), STEP, 0.0, 0.0, COV, 20.0) if k else None
        slam.add_scan(float(k), pair, seen_from(np.array([k * STEP, 0.0])))
    slam.finish()
    return slam


def seen_from(position: np.ndarray) -> LandmarkObservations:
    xy = np.concatenate([CLUTTER, TREES - position])
    cov = np.tile(np.diag([np.deg2rad(0.3) ** 2, 0.04**2]), (len(xy), 1, 1))
    return LandmarkObservations(0.0, np.arctan2(xy[:, 1], xy[:, 0]), np.hypot(*xy.T), cov)


def factors_by_keyframe(slam: RadarSlam) -> np.ndarray:
    return np.bincount([k for k, _, _ in slam.associations], minlength=slam.counters.keyframes)


def test_clutter_nearer_than_the_trees_does_not_crowd_them_out():
    slam = drive(max_observations=20, max_trees=10)
    assert slam.counters.landmarks == len(TREES)  # the clutter slides, so it never confirms
    assert factors_by_keyframe(slam)[3:].tolist() == [len(TREES)] * 5
    # Capping the observations as the matches are capped: only clutter is ever considered.
    assert drive(max_observations=12, max_trees=10).counters.landmarks == 0


def test_the_graph_keeps_the_nearest_matches():
    slam = drive(max_observations=20, max_trees=3, scans=11)  # ends beside the 5th tree
    assert factors_by_keyframe(slam)[4:].tolist() == [3] * 7  # confirmed at 2: 3 sightings
    last = slam.counters.keyframes - 1
    ranges = [slam.observed[last].range[o] for k, o, _ in slam.associations if k == last]
    tree_ranges = np.sort(np.hypot(*(TREES - [last * STEP, 0.0]).T))
    np.testing.assert_allclose(np.sort(ranges), tree_ranges[:3])
