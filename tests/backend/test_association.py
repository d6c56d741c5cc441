"""Tree data association on a synthetic orchard: rows 4.5 m apart, trees every 2 m."""

import numpy as np
import pytest

from backend.association import (
    NO_TREE,
    AssociationMethod,
    AssociationParams,
    DataAssociator,
    LandmarkMap,
    association_precision,
    place_observations,
    relative_covariance,
    true_tree_of,
)
from radarslam.types import LandmarkObservations

ROW_SPACING = 4.5
TREE_SPACING = 2.0
SIGMA_BEARING = np.deg2rad(0.5)
SIGMA_RANGE = 0.05
SIGMA_MAP = 0.05
MAX_RANGE = 10.0
FIRST_ID = 100
# between rows 2 and 3, mid-orchard
TRUE_POSE = np.array([30.0, 2.5 * ROW_SPACING, 0.0])
TIGHT_POSE_COV = np.diag([1e-4, 1e-4, 1e-6])
# ~1.2 m along the row: observations land 0.8 m from the next tree, 1.2 m from their own
ALONG_ROW_ERROR = np.array([1.2, 0.0, 0.0])
ALONG_ROW_COV = np.diag([0.7**2, 0.2**2, np.deg2rad(0.5) ** 2])


def orchard(jitter: float = 0.1, missing: float = 0.1, seed: int = 0) -> np.ndarray:
    """Tree centres [n, 2]: 6 rows of 31 trees with planting jitter and dead (missing) trees."""
    rng = np.random.default_rng(seed)
    x, y = np.meshgrid(TREE_SPACING * np.arange(31), ROW_SPACING * np.arange(6))
    trees = np.column_stack([x.ravel(), y.ravel()]) + rng.normal(0.0, jitter, (x.size, 2))
    return trees[rng.random(len(trees)) >= missing]


def landmark_map(trees: np.ndarray, seed: int = 1) -> LandmarkMap:
    rng = np.random.default_rng(seed)
    n = len(trees)
    cov = np.tile(SIGMA_MAP**2 * np.eye(2), (n, 1, 1))
    return LandmarkMap(FIRST_ID + np.arange(n), trees + rng.normal(0.0, SIGMA_MAP, (n, 2)), cov)


def observe(
    points: np.ndarray, pose: np.ndarray = TRUE_POSE, seed: int = 2
) -> tuple[LandmarkObservations, np.ndarray]:
    """Noisy observations of the points within range, and the index of the point each came from."""
    rng = np.random.default_rng(seed)
    d = points - pose[:2]
    r = np.hypot(d[:, 0], d[:, 1])
    seen = np.flatnonzero(r < MAX_RANGE)
    bearing = np.arctan2(d[seen, 1], d[seen, 0]) - pose[2]
    n = len(seen)
    cov = np.tile(np.diag([SIGMA_BEARING**2, SIGMA_RANGE**2]), (n, 1, 1))
    obs = LandmarkObservations(
        0.0,
        bearing + rng.normal(0.0, SIGMA_BEARING, n),
        r[seen] + rng.normal(0.0, SIGMA_RANGE, n),
        cov,
    )
    return obs, seen


def wrong_matches(matches, truth_index: np.ndarray) -> int:
    return sum(lm != FIRST_ID + truth_index[o] for o, lm in matches)


def test_placed_observations_and_their_pose_jacobian():
    pose = np.array([3.0, 1.0, -2.5])
    pts = np.array([[10.0, 4.0], [-3.0, 7.5]])
    obs, _ = observe(pts, pose)
    placed = place_observations(pose, obs)
    np.testing.assert_allclose(placed.xy, pts, atol=0.2)
    eps = 1e-6
    for k in range(3):
        step = np.eye(3)[k] * eps
        diff = place_observations(pose + step, obs).xy - place_observations(pose - step, obs).xy
        np.testing.assert_allclose(placed.h_pose[:, :, k], diff / (2 * eps), atol=1e-6)
    # range variance along the ray, bearing variance r^2 across it
    r = obs.range
    expected = np.column_stack([np.full(2, SIGMA_RANGE**2), SIGMA_BEARING**2 * r**2])
    np.testing.assert_allclose(np.linalg.eigvalsh(placed.measurement_cov), expected, rtol=1e-9)
    yaw_cov = np.diag([0.0, 0.0, 0.01])
    extra = placed.covariance(yaw_cov) - placed.measurement_cov
    np.testing.assert_allclose(np.trace(extra, axis1=1, axis2=2), 0.01 * r**2, rtol=1e-9)


@pytest.mark.parametrize("pose_cov", [TIGHT_POSE_COV, np.zeros((3, 3))])
def test_perfect_pose_associates_every_observation(pose_cov):
    trees = orchard()
    obs, truth = observe(trees)
    assert 25 <= len(obs) <= 40
    result = DataAssociator().associate(0, TRUE_POSE, pose_cov, landmark_map(trees), obs)
    assert len(result.matches) == len(obs)
    assert wrong_matches(result.matches, truth) == 0
    assert result.n_gated == len(obs) and result.n_rejected == 0 and result.n_ambiguous == 0
    assert not result.budget_exceeded and result.new_landmarks == []


def test_along_row_pose_error_fools_nearest_neighbour_not_jcbb():
    trees = orchard()
    obs, truth = observe(trees)
    lm_map = landmark_map(trees)
    pose = TRUE_POSE + ALONG_ROW_ERROR

    nn = DataAssociator(AssociationParams(method=AssociationMethod.NEAREST_NEIGHBOUR))
    nn_result = nn.associate(0, pose, ALONG_ROW_COV, lm_map, obs)
    jcbb_result = DataAssociator().associate(0, pose, ALONG_ROW_COV, lm_map, obs)

    # both neighbours along the row pass the individual gate for nearly every observation
    assert jcbb_result.n_ambiguous >= 0.8 * len(obs)
    assert wrong_matches(nn_result.matches, truth) >= 0.6 * len(obs)
    assert wrong_matches(jcbb_result.matches, truth) == 0
    assert len(jcbb_result.matches) >= 0.9 * len(obs)
    assert not jcbb_result.budget_exceeded


def test_perfectly_periodic_rows_are_refused_not_guessed():
    # No gaps, no jitter, half a spacing off: shifting back or forward fits equally well.
    trees = orchard(jitter=0.0, missing=0.0)
    obs, truth = observe(trees)
    pose = TRUE_POSE + np.array([TREE_SPACING / 2, 0.0, 0.0])
    result = DataAssociator().associate(0, pose, ALONG_ROW_COV, landmark_map(trees), obs)
    assert wrong_matches(result.matches, truth) == 0
    assert result.n_contested >= 0.8 * len(obs)


def test_clutter_is_not_matched():
    trees = orchard()
    rng = np.random.default_rng(5)
    clutter = TRUE_POSE[:2] + rng.uniform(-7.0, 7.0, (40, 2))
    far = np.min(np.linalg.norm(clutter[:, None] - trees[None], axis=2), axis=1) > 1.0
    clutter = clutter[far]
    obs, source = observe(np.vstack([trees, clutter]))
    is_clutter = source >= len(trees)
    assert is_clutter.sum() >= 10
    result = DataAssociator().associate(0, TRUE_POSE, TIGHT_POSE_COV, landmark_map(trees), obs)
    matched = np.array([o for o, _ in result.matches])
    assert not np.any(is_clutter[matched])
    # a 99 % gate loses about one true pairing in a hundred (two here, with 5 cm map noise)
    assert len(matched) >= 0.9 * np.sum(~is_clutter)
    assert wrong_matches(result.matches, source) == 0


def near_clutter(trees: np.ndarray, n: int = 60, seed: int = 3) -> np.ndarray:
    """Returns about half a metre from trees: inside the individual gate of a loose pose."""
    rng = np.random.default_rng(seed)
    return trees[rng.choice(len(trees), n, replace=False)] + rng.normal(0.0, 0.5, (n, 2))


def test_near_clutter_needs_the_search_and_a_spent_budget_keeps_the_greedy_start():
    trees = orchard()
    obs, source = observe(np.vstack([trees, near_clutter(trees)]))
    lm_map = landmark_map(trees)
    pose = TRUE_POSE + ALONG_ROW_ERROR
    n_trees = int(np.sum(source < len(trees)))

    full = DataAssociator().associate(0, pose, ALONG_ROW_COV, lm_map, obs)
    assert full.nodes > 50 and not full.budget_exceeded
    spent = DataAssociator(AssociationParams(node_budget=10)).associate(
        0, pose, ALONG_ROW_COV, lm_map, obs
    )
    assert spent.budget_exceeded and spent.nodes == 11
    for result in (full, spent):
        matched = np.array([o for o, _ in result.matches])
        assert np.all(source[matched] < len(trees))  # no clutter
        assert wrong_matches(result.matches, source) == 0
        assert len(matched) >= 0.9 * n_trees


def sighting(seed: int, points: np.ndarray) -> LandmarkObservations:
    return observe(points, seed=seed)[0]


def test_new_landmark_confirmed_after_three_sightings_not_two():
    new_trees = TRUE_POSE[:2] + np.array([[5.0, 2.0], [-3.0, -2.5]])
    associator = DataAssociator(AssociationParams(confirm_sightings=3, confirm_window=5))
    empty = LandmarkMap.empty()
    for keyframe in range(2):
        result = associator.associate(
            keyframe, TRUE_POSE, TIGHT_POSE_COV, empty, sighting(keyframe, new_trees)
        )
        assert result.new_landmarks == [] and result.matches == []
    assert associator.n_tentative == 2
    result = associator.associate(2, TRUE_POSE, TIGHT_POSE_COV, empty, sighting(2, new_trees))
    assert len(result.new_landmarks) == 2
    for landmark in result.new_landmarks:
        k = int(np.argmin(np.linalg.norm(new_trees - landmark.xy, axis=1)))
        np.testing.assert_allclose(landmark.xy, new_trees[k], atol=0.15)
        assert [kf for kf, _ in landmark.sightings] == [0, 1, 2]
        assert {o for _, o in landmark.sightings} == {k}
    assert associator.n_tentative == 0


def test_tentatives_expire_and_inconsistent_sightings_never_confirm():
    tree = TRUE_POSE[:2] + np.array([[6.0, 1.0]])
    associator = DataAssociator(AssociationParams(confirm_sightings=3, confirm_window=5))
    empty = LandmarkMap.empty()
    for keyframe in (0, 1, 5):  # the third sighting comes after the window
        result = associator.associate(
            keyframe, TRUE_POSE, TIGHT_POSE_COV, empty, sighting(keyframe, tree)
        )
        assert result.new_landmarks == []
    assert associator.n_tentative == 1  # the old track was dropped, a new one started

    jumping = DataAssociator()
    for keyframe in range(4):  # 3 m further along the row every keyframe
        moved = tree + np.array([3.0 * keyframe, 0.0])
        result = jumping.associate(
            keyframe, TRUE_POSE, TIGHT_POSE_COV, empty, sighting(keyframe, moved)
        )
        assert result.new_landmarks == []


def test_relative_covariance_swings_later_positions_with_an_early_yaw_error():
    yaw_var = 1e-4
    steps = [(np.array([0.0, 0.0, 0.0]), np.zeros((3, 3)))]
    for k in (1, 2):  # 1 m steps along x, each with a yaw error only
        steps.append((np.array([float(k), 0.0, 0.0]), np.diag([0.0, 0.0, yaw_var])))
    cov = relative_covariance(steps)
    # the first step's yaw error swings the second 1 m step sideways
    np.testing.assert_allclose(cov, [[0, 0, 0], [0, yaw_var, yaw_var], [0, yaw_var, 2 * yaw_var]])
    # a step's own noise is in the frame of the pose it starts from: heading +y swaps x and y
    turned = [(np.array([0.0, 0.0, np.pi / 2]), np.zeros((3, 3))),
              (np.array([0.0, 1.0, np.pi / 2]), np.diag([0.04, 0.01, 0.0]))]  # fmt: skip
    np.testing.assert_allclose(relative_covariance(turned), np.diag([0.01, 0.04, 0.0]), atol=1e-12)
    assert np.all(relative_covariance(steps[:1]) == 0.0)


def drive_past(associator: DataAssociator, point_at, pose_cov: np.ndarray, record: bool) -> int:
    """Drives 2 m a keyframe along +x, sighting point_at(pose); returns landmarks confirmed."""
    confirmed = 0
    for k in range(5):
        pose = np.array([2.0 * k, 0.0, 0.0])
        if record:
            step = None if k == 0 else np.diag([1e-4, 1e-4, 1e-6])
            associator.record_motion(k, pose, step)
        obs, _ = observe(point_at(pose)[None], pose, seed=k)
        confirmed += len(
            associator.associate(k, pose, pose_cov, LandmarkMap.empty(), obs).new_landmarks
        )
    return confirmed


def test_tracks_are_gated_on_the_drift_since_they_began_not_the_absolute_pose_error():
    # A wall's reflection sits where the beam meets the wall square on: it slides along with
    # the vehicle, 0.5 m a keyframe here. Lost in a 2 m pose error it passes for a tree;
    # against the few millimetres the odometry drifted since the first sighting it does not.
    lost = np.diag([2.0**2, 2.0**2, np.deg2rad(2.0) ** 2])

    def wall(pose):
        return np.array([0.25 * pose[0], 6.0])

    def tree(pose):
        return np.array([4.0, 6.0])

    assert drive_past(DataAssociator(), wall, lost, record=False) == 1
    assert drive_past(DataAssociator(), wall, lost, record=True) == 0
    assert drive_past(DataAssociator(), tree, lost, record=True) == 1


def test_observations_near_a_landmark_do_not_start_tracks():
    trees = orchard()
    obs, _ = observe(trees)
    associator = DataAssociator()
    associator.associate(0, TRUE_POSE, TIGHT_POSE_COV, landmark_map(trees), obs)
    assert associator.n_tentative == 0


def test_true_tree_of_uses_tolerance():
    trees = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 4.5]])
    points = np.array([[0.1, 0.1], [1.9, -0.2], [1.0, 0.0], [0.0, 4.0]])
    np.testing.assert_array_equal(true_tree_of(points, trees, 0.5), [0, 1, NO_TREE, 2])
    ids = np.array([7, 8, 9])
    np.testing.assert_array_equal(true_tree_of(points, trees, 0.3, ids), [7, 8, NO_TREE, NO_TREE])


def test_association_precision_numbers():
    # landmark 1: trees 5, 5, 5, 6 -> 3 consistent; landmark 2: tree 7 twice and clutter once;
    # landmark 3: tree 6 once (tree 6 is split over landmarks 1 and 3).
    landmarks = [1, 1, 1, 1, 2, 2, 2, 3]
    trees = [5, 5, 5, 6, 7, 7, NO_TREE, 6]
    p = association_precision(np.array(landmarks), np.array(trees))
    assert p.precision == pytest.approx(6 / 8)
    assert p.landmark_purity == pytest.approx(1 / 3)
    assert (p.n_associations, p.n_landmarks, p.split_trees) == (8, 3, 1)


def test_association_precision_rejects_mismatched_lengths():
    with pytest.raises(ValueError, match="one true tree id"):
        association_precision(np.array([1, 2]), np.array([1]))


def test_driving_along_a_row_builds_a_clean_map():
    """The pipeline's loop in miniature: associate, add confirmed trees, score against truth."""
    rng = np.random.default_rng(4)
    trees = orchard()
    associator = DataAssociator()
    ids: list[int] = []
    xy: list[np.ndarray] = []
    landmark_of, tree_of, seen = [], [], set()
    drift = np.zeros(3)
    pose_cov = np.diag([0.3**2, 0.2**2, 0.01**2])
    for keyframe in range(40):
        true_pose = np.array([5.0 + keyframe, TRUE_POSE[1], 0.0])
        drift += rng.normal(0.0, [0.05, 0.02, 0.002])
        obs, source = observe(trees, true_pose, seed=keyframe)
        seen |= set(source.tolist())
        cov = np.tile(2 * SIGMA_MAP**2 * np.eye(2), (len(ids), 1, 1))
        lm_map = LandmarkMap(np.array(ids, int), np.array(xy).reshape(-1, 2), cov)
        result = associator.associate(keyframe, true_pose + drift, pose_cov, lm_map, obs)
        landmark_of += [lm for _, lm in result.matches]
        tree_of += [int(source[o]) for o, _ in result.matches]
        for new in result.new_landmarks:
            ids.append(len(ids))
            xy.append(new.xy)
    mapped = true_tree_of(np.array(xy), trees, tolerance=1.0)
    assert np.all(mapped != NO_TREE) and len(set(mapped.tolist())) == len(mapped)  # no duplicates
    assert len(ids) >= 0.9 * len(seen)
    score = association_precision(np.array(landmark_of), np.array(tree_of))
    assert score.n_associations > 5 * len(ids)  # each tree is re-identified ~10 times
    assert (score.precision, score.landmark_purity, score.split_trees) == (1.0, 1.0, 0)
