import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import L, X

from backend.graph import (
    Kernel,
    Mode,
    PoseGraph,
    antenna_position,
    chord_length,
    distance_factor,
    gnss_factor,
    gyro_factor,
    landmark_factor,
    odometry_factor,
    prior_factor,
    robust_noise,
)
from radarslam.types import wrap_angle

ODO_COV = np.diag([0.05**2, 0.02**2, 0.005**2])
TIGHT_PRIOR = (1e-3, 1e-3, 1e-4)
GNSS_COV = 0.5**2 * np.eye(2)


def values_of(poses=(), landmarks=()):
    values = gtsam.Values()
    for i, pose in enumerate(poses):
        values.insert(X(i), gtsam.Pose2(*pose))
    for j, xy in enumerate(landmarks):
        values.insert(L(j), np.asarray(xy, dtype=float))
    return values


def numerical_jacobians(factor, values, step=1e-6):
    """Central differences of the whitened error along each key's tangent (retract)."""
    blocks = []
    for key in factor.keys():
        value = values.atPose2(key) if gtsam.Symbol(key).chr() == ord("x") else None
        dim = 3 if value is not None else 2
        columns = []
        for k in range(dim):
            delta = np.zeros(dim)
            delta[k] = step
            errors = []
            for sign in (1.0, -1.0):
                moved = gtsam.Values(values)
                if value is not None:
                    moved.update(key, value.retract(sign * delta))
                else:
                    moved.update(key, values.atPoint2(key) + sign * delta)
                errors.append(factor.noiseModel().whiten(factor.unwhitenedError(moved)))
            columns.append((errors[0] - errors[1]) / (2 * step))
        blocks.append(np.column_stack(columns))
    return np.hstack(blocks)


def analytic_jacobian(factor, values):
    return factor.linearize(values).jacobian()[0]  # whitened (no robust kernel here)


POSES = [(1.0, 2.0, 0.4), (3.5, 2.7, 1.3)]
LANDMARK = [(6.0, 5.0)]
FACTORS = {
    "odometry": odometry_factor(0, 1, (2.0, 1.0, 0.8), np.eye(3), Kernel.NONE),
    "gyro": gyro_factor(0, 1, 0.7, 0.01),
    "distance": distance_factor(0, 1, 2.4, 1.0, 0.9),
    "gnss": gnss_factor(0, (1.2, 1.8), np.eye(2), kernel=Kernel.NONE),
    "gnss_lever_arm": gnss_factor(1, (3.0, 3.5), np.eye(2), (1.2, -0.4), Kernel.NONE),
    "landmark": landmark_factor(1, 0, 0.3, 4.0, np.eye(2), Kernel.NONE),
}


@pytest.mark.parametrize("name", FACTORS)
def test_factor_jacobians_match_numerical_derivatives(name):
    factor = FACTORS[name]
    values = values_of(POSES, LANDMARK)
    expected = numerical_jacobians(factor, values)
    assert analytic_jacobian(factor, values) == pytest.approx(expected, abs=1e-7)
    assert np.abs(expected).max() > 0.1  # the test point is not degenerate
    if name == "gyro":  # x/y are left free: only the yaw row carries information
        assert np.abs(expected[:2]).max() < 2e-3
        assert expected[2] == pytest.approx([0, 0, -10.0, 0, 0, 10.0], abs=1e-6)


def test_lever_arm_jacobian_against_numerical_derivative_of_antenna_position():
    pose, arm = gtsam.Pose2(2.0, -1.0, 2.5), np.array([0.8, 0.3])
    position, jacobian = antenna_position(pose, arm)
    assert position == pytest.approx(pose.transformFrom(arm))
    numerical = np.column_stack(
        [
            (
                antenna_position(pose.retract(1e-6 * e), arm)[0]
                - antenna_position(pose.retract(-1e-6 * e), arm)[0]
            )
            / 2e-6
            for e in np.eye(3)
        ]
    )
    assert jacobian == pytest.approx(numerical, abs=1e-8)


def test_distance_factor_measures_the_chord_of_the_arc():
    # A quarter circle of radius 2 m: 3.14 m of odometer, a chord of 2 sqrt(2).
    assert chord_length(np.pi, np.pi / 2) == pytest.approx(2 * np.sqrt(2))
    factor = distance_factor(0, 1, np.pi, 1e-4, np.pi / 2)
    on_arc = values_of([(0, 0, 0), (2.0, 2.0, np.pi / 2)])
    assert factor.unwhitenedError(on_arc) == pytest.approx([0.0], abs=1e-12)
    off = values_of([(0, 0, 0), (2.0, 2.1, np.pi / 2)])
    assert factor.unwhitenedError(off)[0] == pytest.approx(np.hypot(2, 2.1) - 2 * np.sqrt(2))


def test_covariances_are_read_in_the_world_and_relative_frames():
    # Heading north, a prior that is loose (2 m) along world x: a 2 m error in x costs 1 sigma.
    prior = prior_factor(0, (0.0, 0.0, np.pi / 2), np.diag([4.0, 1.0, 0.01]))
    assert prior.error(values_of([(2.0, 0.0, np.pi / 2)])) == pytest.approx(0.5)
    # Odometry turning left by 90 degrees, loose (0.5 m) along dx of the frame of pose 0.
    odo = odometry_factor(0, 1, (1.0, 0.0, np.pi / 2), np.diag([0.25, 0.01, 1e-4]), Kernel.NONE)
    assert odo.error(values_of([(0, 0, 0), (1.5, 0.0, np.pi / 2)])) == pytest.approx(0.5)


@pytest.mark.parametrize("kernel", list(Kernel))
def test_robust_kernels_cap_the_cost_of_a_large_residual(kernel):
    base = gtsam.noiseModel.Isotropic.Sigma(2, 1.0)
    factor = gtsam.PoseTranslationPrior2D(X(0), np.zeros(2), robust_noise(base, kernel))
    cost = factor.error(values_of([(20.0, 0.0, 0.0)]))
    if kernel is Kernel.NONE:
        assert cost == pytest.approx(200.0)
    else:
        assert cost < 0.2 * 200.0


def square_loop(rng, side=10, yaw_bias=0.01):
    """True poses every metre around a 10 m square and noisy, biased odometry between them."""
    truth, odometry = [(0.0, 0.0, 0.0)], []
    for k in range(4 * side):
        turn = np.pi / 2 if (k + 1) % side == 0 else 0.0
        step = gtsam.Pose2(1.0, 0.0, turn)
        truth.append(gtsam.Pose2(*truth[-1]).compose(step))
        truth[-1] = (truth[-1].x(), truth[-1].y(), truth[-1].theta())
        noise = rng.normal(0.0, np.sqrt(np.diag(ODO_COV)))
        odometry.append((1.0 + noise[0], noise[1], turn + yaw_bias + noise[2]))
    return np.array(truth), odometry


def dead_reckoning(odometry):
    poses = [gtsam.Pose2()]
    for delta in odometry:
        poses.append(poses[-1].compose(gtsam.Pose2(*delta)))
    return [(p.x(), p.y(), p.theta()) for p in poses]


def loop_graph(odometry, mode=Mode.ONLINE, closure=True, kernel=Kernel.HUBER):
    graph = PoseGraph(mode)
    graph.insert_pose(0, (0.0, 0.0, 0.0))
    graph.add_prior(0, (0.0, 0.0, 0.0), TIGHT_PRIOR)
    for i, (delta, pose) in enumerate(zip(odometry, dead_reckoning(odometry)[1:], strict=True)):
        graph.insert_pose(i + 1, pose)
        graph.add_odometry(i, i + 1, delta, ODO_COV, kernel)
        graph.update()
    if closure:  # the last pose is seen again at the start
        graph.add_odometry(len(odometry), 0, (0.0, 0.0, 0.0), 0.01 * ODO_COV, kernel)
        graph.update(extra_iterations=3)
    return graph


def test_loop_closure_corrects_the_drift_of_a_square(rng):
    truth, odometry = square_loop(rng)
    drift = np.hypot(*(np.array(dead_reckoning(odometry))[-1, :2] - truth[-1, :2]))
    graph = loop_graph(odometry)
    errors = np.hypot(*(graph.all_poses()[:, :2] - truth[:, :2]).T)
    assert drift > 2.5  # 0.4 rad of accumulated yaw bias
    assert errors[-1] < 0.05
    assert errors.max() < 0.25 * drift
    no_closure = loop_graph(odometry, closure=False)
    assert np.hypot(*(no_closure.all_poses()[-1, :2] - truth[-1, :2])) > 2.5
    # iSAM2 stops short of the optimum under Huber (module notes); LM polishes it to batch's cost
    # (the Huber valley is flat: equal costs, poses up to 0.1 m apart).
    assert graph.optimize_batch() == pytest.approx(
        loop_graph(odometry, Mode.BATCH).optimize_batch(), rel=1e-4
    )


def test_batch_and_online_agree(rng):
    # Least squares: iSAM2 with robust kernels converges less far (see the module notes).
    _, odometry = square_loop(rng)
    online = loop_graph(odometry, kernel=Kernel.NONE)
    batch = loop_graph(odometry, Mode.BATCH, kernel=Kernel.NONE)
    difference = online.all_poses() - batch.all_poses()
    difference[:, 2] = wrap_angle(difference[:, 2])
    assert np.abs(difference).max() < 5e-3  # iSAM2 relinearizes only above 0.1
    expected = batch.marginal_covariance(20)
    assert online.marginal_covariance(20) == pytest.approx(expected, abs=1e-2 * expected.max())
    online.optimize_batch()
    assert online.estimate_pose(25) == pytest.approx(batch.estimate_pose(25), abs=1e-4)
    assert online.all_landmarks() == batch.all_landmarks() == {}


def gnss_on_one_pose(yaw, lever_arm, antenna):
    graph = PoseGraph()
    graph.insert_pose(0, (0.0, 0.0, yaw))
    graph.add_prior(0, (0.0, 0.0, yaw), (100.0, 100.0, 1e-4))  # heading known, position not
    graph.add_gnss(0, antenna, 0.01 * np.eye(2), lever_arm, Kernel.NONE)
    graph.update(extra_iterations=2)
    return graph.estimate_pose(0)


@pytest.mark.parametrize(
    ("yaw", "antenna"), [(0.0, (11.0, 5.5)), (np.pi / 2, (9.5, 6.0)), (np.pi, (9.0, 4.5))]
)
def test_gnss_lever_arm_places_the_pose_behind_the_antenna(yaw, antenna):
    # The antenna is 1 m forward and 0.5 m left of a vehicle standing at (10, 5).
    x, y, _ = gnss_on_one_pose(yaw, (1.0, 0.5), antenna)
    assert (x, y) == pytest.approx((10.0, 5.0), abs=1e-3)
    x0, y0, _ = gnss_on_one_pose(yaw, (0.0, 0.0), antenna)
    assert (x0, y0) == pytest.approx(antenna, abs=1e-3)


def chain_with_gnss(rng, kernel, outlier=30.0, n=20, at=10):
    graph = PoseGraph()
    graph.insert_pose(0, (0.0, 0.0, 0.0))
    graph.add_prior(0, (0.0, 0.0, 0.0), (10.0, 10.0, 0.1))
    for i in range(n):
        fix = np.array([float(i), 0.0]) + rng.normal(0.0, 0.5, 2)
        fix[1] += outlier if i == at else 0.0
        if i:
            graph.insert_pose(i, (float(i), 0.0, 0.0))
            graph.add_odometry(i - 1, i, (1.0, 0.0, 0.0), ODO_COV)
        graph.add_gnss(i, tuple(fix), GNSS_COV, kernel=kernel)
        graph.update()
    graph.update(extra_iterations=5)
    return graph


def test_a_30_m_gnss_outlier_is_rejected_by_cauchy_but_not_by_least_squares():
    pulled = chain_with_gnss(np.random.default_rng(3), Kernel.NONE).estimate_pose(10)
    robust = chain_with_gnss(np.random.default_rng(3), Kernel.CAUCHY).estimate_pose(10)
    clean = chain_with_gnss(np.random.default_rng(3), Kernel.NONE, 0.0).estimate_pose(10)
    clean_robust = chain_with_gnss(np.random.default_rng(3), Kernel.CAUCHY, 0.0).estimate_pose(10)
    assert pulled[1] - clean[1] > 3.0  # least squares: 4.7 m towards the outlier
    assert abs(robust[1] - clean_robust[1]) < 0.1
    assert np.hypot(robust[0] - 10.0, robust[1]) < 0.1


def test_landmark_factors_triangulate_a_landmark():
    landmark = np.array([5.0, 3.0])
    graph = PoseGraph()
    cov = np.diag([0.01**2, 0.05**2])
    for i, pose in enumerate([(0.0, 0.0, 0.0), (4.0, 0.0, 0.5), (8.0, 1.0, 2.0)]):
        graph.insert_pose(i, pose)
        graph.add_prior(i, pose, TIGHT_PRIOR)
        offset = gtsam.Pose2(*pose).transformTo(landmark)
        bearing, distance = np.arctan2(offset[1], offset[0]), np.hypot(*offset)
        graph.add_landmark(i, 0, bearing, distance, cov, Kernel.NONE)
    graph.insert_landmark(0, (6.0, 1.5))
    graph.update(extra_iterations=3)
    assert graph.estimate_landmark(0) == pytest.approx(landmark, abs=1e-4)
    assert graph.all_landmarks()[0] == pytest.approx(landmark, abs=1e-4)


def north_chain(n=10):
    """Driving north: odometry noise 0.05 m along travel (dx), 0.02 m across."""
    graph = PoseGraph()
    heading = np.pi / 2
    graph.insert_pose(0, (0.0, 0.0, heading))
    graph.add_prior(0, (0.0, 0.0, heading), (0.1, 0.1, 1e-6))
    tight_yaw = np.diag([0.05**2, 0.02**2, 1e-12])
    for i in range(1, n + 1):
        graph.insert_pose(i, (0.0, float(i), heading))
        graph.add_odometry(i - 1, i, (1.0, 0.0, 0.0), tight_yaw, Kernel.NONE)
        graph.update()
    return graph


def test_marginal_covariance_is_in_the_world_frame_and_shrinks_with_gnss():
    graph = north_chain()
    cov = graph.marginal_covariance()
    # World y is the travel direction: prior 0.1^2 plus ten odometry steps of 0.05^2.
    assert cov[1, 1] == pytest.approx(0.01 + 10 * 0.05**2, rel=1e-3)
    assert cov[0, 0] == pytest.approx(0.01 + 10 * 0.02**2, rel=1e-3)
    assert cov == pytest.approx(cov.T, abs=1e-12)
    assert np.linalg.eigvalsh(cov).min() > 0
    graph.add_gnss(10, (0.0, 10.0), GNSS_COV, kernel=Kernel.NONE)
    graph.update()
    shrunk = graph.marginal_covariance(10)
    assert shrunk[1, 1] == pytest.approx(1 / (1 / (0.01 + 10 * 0.05**2) + 1 / 0.25), rel=1e-3)
    assert np.all(np.linalg.eigvalsh(cov[:2, :2] - shrunk[:2, :2]) > 0)


def test_ekf_reseed_prior_round_trips_its_world_covariance():
    cov = np.array([[0.5, 0.1, 0.01], [0.1, 0.2, -0.02], [0.01, -0.02, 0.05]])
    graph = PoseGraph()
    graph.insert_pose(0, (3.0, 4.0, 2.2))
    graph.add_pose_prior_covariance(0, (3.0, 4.0, 2.2), cov)
    graph.update()
    assert graph.marginal_covariance(0) == pytest.approx(cov, rel=1e-6)


def test_gyro_and_distance_factors_recover_a_turning_pose():
    graph = PoseGraph()
    graph.insert_pose(0, (0.0, 0.0, 0.0))
    graph.add_prior(0, (0.0, 0.0, 0.0), TIGHT_PRIOR)
    graph.insert_pose(1, (1.8, 1.5, 0.5))
    # Pi/2 along a 2 m radius circle to (2, 2). A fix pins the pose to the line x = y only (tight
    # across it, 100 m along it); the chord of the odometer's arc places it on the line.
    along = np.array([1.0, 1.0]) / np.sqrt(2)
    across = np.array([1.0, -1.0]) / np.sqrt(2)
    line_cov = 1e4 * np.outer(along, along) + 1e-6 * np.outer(across, across)
    graph.add_gnss(1, (0.0, 0.0), line_cov, kernel=Kernel.NONE)
    graph.add_gyro(0, 1, np.pi / 2, 1e-6)
    graph.add_odometer_distance(0, 1, np.pi, 1e-6, dyaw=np.pi / 2)
    graph.update(extra_iterations=5)
    x, y, yaw = graph.estimate_pose(1)
    assert (x, y) == pytest.approx((2.0, 2.0), abs=1e-3)  # the arc itself would give 2.22
    assert wrap_angle(yaw - np.pi / 2) == pytest.approx(0.0, abs=1e-3)


def test_pending_factors_are_invisible_until_update():
    graph = PoseGraph(Mode.BATCH)
    graph.insert_pose(0, (1.0, 2.0, 0.0))
    graph.add_prior(0, (1.0, 2.0, 0.0), TIGHT_PRIOR)
    assert graph.has_pose(0)
    with pytest.raises(KeyError):
        graph.estimate_pose(0)
    graph.update()
    assert graph.estimate_pose(0) == pytest.approx((1.0, 2.0, 0.0))
    assert graph.pose_ids() == [0]
    assert graph.last_update_seconds >= 0.0


def _anchored_start(yaw_sigma: float) -> None:
    """The first GNSS-anchored pose, then a 4 Hz radar pair and gyro increment (a Navtech run's
    numbers: a stiff relative yaw against a loose absolute one)."""
    from backend.graph import Kernel, PoseGraph

    graph = PoseGraph()
    start = (-3.95, 2.17, -0.0167)
    graph.insert_pose(0, start)
    graph.add_prior(0, start, (10.0, 10.0, yaw_sigma))
    graph.add_gnss(0, (-2.45, 1.93), np.eye(2) * 4.0)
    graph.update()
    graph.insert_pose(1, (-3.55, 2.16, -0.0167))
    cov = np.diag(np.square([0.0019, 0.0019, 0.00118]))
    graph.add_odometry(0, 1, (0.3954, 0.0, 0.00026), cov, Kernel.HUBER)
    graph.add_gyro(0, 1, -7.5e-5, 2.3e-4**2)
    graph.update()


def test_anchored_first_pose_keeps_the_system_solvable():
    from backend.slam import ANCHORED_POSE_SIGMAS

    _anchored_start(ANCHORED_POSE_SIGMAS[2])  # no "indeterminate linear system"
    with pytest.raises(RuntimeError, match="Indeterminate"):
        _anchored_start(1.0)  # the old 1 rad: Cholesky gives up on a 2e7 stiffness ratio


def trees_along_a_drive(mode=Mode.ONLINE):
    """Eight poses along a gentle curve with odometry, two GNSS fixes and six trees, each seen
    from up to four poses (Cauchy kernels, as the back-end uses them)."""
    trees = np.array([[2.0, 3.0], [4.0, -2.5], [6.0, 3.5], [8.5, -3.0], [11.0, 2.5], [13.0, -2.0]])
    poses = [(1.8 * i, 0.2 * i, 0.05 * i) for i in range(8)]
    graph = PoseGraph(mode)
    graph.insert_pose(0, poses[0])
    graph.add_prior(0, poses[0], (0.1, 0.1, 0.01))
    bearing_range = np.diag([0.01**2, 0.05**2])
    for i, pose in enumerate(poses):
        if i:
            graph.insert_pose(i, pose)
            delta = gtsam.Pose2(*poses[i - 1]).between(gtsam.Pose2(*pose))
            graph.add_odometry(i - 1, i, (delta.x(), delta.y(), delta.theta()), ODO_COV)
        if i in (3, 7):
            graph.add_gnss(i, pose[:2], GNSS_COV)
        for j, tree in enumerate(trees):
            offset = gtsam.Pose2(*pose).transformTo(tree)
            if not 0.0 < np.hypot(*offset) < 6.0:
                continue
            if not graph.has_landmark(j):
                graph.insert_landmark(j, tree + 0.2)
            graph.add_landmark(i, j, np.arctan2(offset[1], offset[0]), np.hypot(*offset),
                               bearing_range)  # fmt: skip
        graph.update()
    return graph


@pytest.mark.parametrize("mode", list(Mode))
def test_landmark_covariances_at_once_are_each_landmarks_marginal(mode):
    graph = trees_along_a_drive(mode)
    ids = sorted(graph.all_landmarks())
    assert len(ids) == 6
    one_by_one = np.array([graph.landmark_covariance(j) for j in ids])
    together = graph.landmark_covariances(ids)
    assert together == pytest.approx(one_by_one, rel=1e-8, abs=1e-14)
    picked = graph.landmark_covariances([ids[4], ids[1]])  # any subset, in the order asked
    assert picked == pytest.approx(one_by_one[[4, 1]], rel=1e-8, abs=1e-14)
    assert graph.landmark_covariances([]).shape == (0, 2, 2)
    with pytest.raises(KeyError):
        graph.landmark_covariances([ids[0], 99])


def test_landmark_covariances_fall_back_to_each_landmark_when_the_joint_solve_fails(monkeypatch):
    graph = trees_along_a_drive()
    ids = sorted(graph.all_landmarks())
    expected = np.array([graph.landmark_covariance(j) for j in ids])

    def singular(*_):
        raise RuntimeError("Factor is exactly singular")

    monkeypatch.setattr("backend.graph.joint_landmark_marginals", singular)
    assert np.array_equal(graph.landmark_covariances(ids), expected)


def test_landmark_estimates_at_once_are_each_landmarks_estimate():
    graph = trees_along_a_drive()
    ids = np.array(sorted(graph.all_landmarks()))
    expected = np.array([graph.estimate_landmark(int(j)) for j in ids])
    assert np.array_equal(graph.estimate_landmarks(ids), expected)
    assert np.array_equal(graph.estimate_landmarks(ids[::-2]), expected[::-2])
    with pytest.raises(KeyError):
        graph.estimate_landmarks(np.array([0, 99]))


def test_extra_iterations_stop_early_only_where_the_rest_change_nothing(rng):
    _, odometry = square_loop(rng)
    graph = loop_graph(odometry, closure=False)
    reference = loop_graph(odometry, closure=False)
    for g in (graph, reference):
        g.add_odometry(len(odometry), 0, (0.0, 0.0, 0.0), 0.01 * ODO_COV, Kernel.HUBER)
    graph.update(extra_iterations=8)
    reference.update()
    for _ in range(8):  # every step, as without the early stop
        reference._isam.update()
    assert np.array_equal(graph.all_poses(), reference.all_poses())
    assert np.array_equal(graph.marginal_covariance(10), reference.marginal_covariance(10))
