"""The thin GTSAM layer: keyframe poses and landmarks, solved online (iSAM2) or in batch (LM).

This is the only module of the project that imports gtsam. Poses are Pose2 keys X(i), landmarks
Point2 keys L(j). Every covariance crossing this API is in the world frame over (x, y, yaw) for
poses, in the frame of pose i over (dx, dy, dyaw) for relative poses, (east, north) for GNSS and
(bearing, range) for landmarks; conversion to gtsam's body-frame tangent spaces happens here.

Factors and initial values added with `add_*` / `insert_*` are pending until `update()` commits
them; the accessors see committed factors only, in both modes, so a pipeline does not branch on
the mode. BATCH re-solves the whole graph on the first read after a commit: read it at the end.

iSAM2 re-weights a robust kernel only when it relinearizes the factor, so with HUBER/CAUCHY it can
stop short of the batch optimum: a 40 m square loop with 0.4 rad of drift closed under Huber ends
19 % above the LM cost with the partial relinearization check (4 % with the full check), while
plain least squares matches LM. `optimize_batch()` polishes the online estimate when that matters.
"""

from __future__ import annotations

import time
from enum import StrEnum
from functools import partial
from typing import Any

import gtsam
import numpy as np
import scipy.sparse as sparse
from gtsam.symbol_shorthand import L, X
from scipy.sparse.linalg import splu

from radarslam.types import frame_rotation

# A gyro constrains only the yaw of a relative pose: x/y get a sigma that carries no information.
GYRO_FREE_SIGMA_M = 1e3
RELINEARIZE_THRESHOLD = 0.1
RELINEARIZE_SKIP = 1  # measured: skip 10 is no faster here, with relinearization spikes at p95
# Check relinearization only in the re-eliminated part of the tree: 3x faster at 10k keyframes in
# benchmarks/backend.py with the same accuracy (a far-away variable may relinearize late).
PARTIAL_RELINEARIZATION_CHECK = True
LM_MAX_ITERATIONS = 100
POSE_DIM, POINT_DIM = 3, 2
_LANDMARK_KEY_0 = L(0)  # L(j) = _LANDMARK_KEY_0 + j: keys of many landmarks without a call each
_SYMBOL_CHR_SHIFT = 56  # a gtsam Symbol keeps its character in the top byte
_COVARIANCE_CHUNK = 256  # landmarks per block of right-hand sides in `joint_landmark_marginals`


class Kernel(StrEnum):
    """Robust M-estimators applied to the whitened residual."""

    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"
    DCS = "dcs"
    GEMAN_MCCLURE = "geman_mcclure"
    TUKEY = "tukey"


# Tuning constants in units of the residual's sigma. Huber, Cauchy and Tukey use the classic
# values with 95 % asymptotic efficiency on Gaussian data; DCS uses Phi = 1 (Agarwal et al. 2013)
# and Geman-McClure c = 1, the values those papers and GTSAM's examples use.
KERNEL_PARAMETERS = {
    Kernel.HUBER: 1.345,
    Kernel.CAUCHY: 2.3849,
    Kernel.DCS: 1.0,
    Kernel.GEMAN_MCCLURE: 1.0,
    Kernel.TUKEY: 4.6851,
}

_ESTIMATORS: dict[Kernel, Any] = {
    Kernel.HUBER: gtsam.noiseModel.mEstimator.Huber,
    Kernel.CAUCHY: gtsam.noiseModel.mEstimator.Cauchy,
    Kernel.DCS: gtsam.noiseModel.mEstimator.DCS,
    Kernel.GEMAN_MCCLURE: gtsam.noiseModel.mEstimator.GemanMcClure,
    Kernel.TUKEY: gtsam.noiseModel.mEstimator.Tukey,
}


class Mode(StrEnum):
    ONLINE = "online"  # iSAM2: every update() solves incrementally
    BATCH = "batch"  # Levenberg-Marquardt over the whole graph when an estimate is read


class Factorization(StrEnum):
    CHOLESKY = "CHOLESKY"  # measured 5x faster than QR in benchmarks/backend.py
    QR = "QR"


Pose = tuple[float, float, float]


def robust_noise(base, kernel: Kernel, parameter: float | None = None):
    """`base` wrapped in the M-estimator `kernel` (default tuning from KERNEL_PARAMETERS)."""
    if kernel is Kernel.NONE:
        return base
    k = KERNEL_PARAMETERS[kernel] if parameter is None else parameter
    return gtsam.noiseModel.Robust.Create(_ESTIMATORS[kernel].Create(k), base)


def tangent_covariance(covariance: np.ndarray, yaw: float) -> np.ndarray:
    """A covariance over (x, y, yaw) in the outer frame as one over the Pose2 tangent at `yaw`."""
    r = frame_rotation(yaw)
    return r.T @ np.asarray(covariance, dtype=float) @ r


def world_covariance(covariance: np.ndarray, yaw: float) -> np.ndarray:
    """Inverse of `tangent_covariance`."""
    r = frame_rotation(yaw)
    return r @ np.asarray(covariance, dtype=float) @ r.T


def antenna_position(pose: gtsam.Pose2, lever_arm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World position of a body-frame point p + R(yaw) l, and its 2x3 Jacobian on the tangent."""
    rotation = pose.rotation().matrix()
    position = pose.translation() + rotation @ lever_arm
    # d/dxi of (t R Exp(xi)) applied to l: [R, R * (-l_y, l_x)].
    d_yaw = rotation @ np.array([-lever_arm[1], lever_arm[0]])
    return position, np.column_stack([rotation, d_yaw])


def _antenna_error(measured: np.ndarray, lever_arm: np.ndarray, factor, values, jacobians):
    position, jacobian = antenna_position(values.atPose2(factor.keys()[0]), lever_arm)
    if jacobians is not None:
        jacobians[0] = jacobian
    return position - measured


def along_arc(motion: Pose, fraction: float) -> np.ndarray:
    """The pose `fraction` of the way along `motion` taken as one constant twist (a circular arc);
    negative fractions go back from its start, fractions above 1 past its end."""
    twist = gtsam.Pose2.Logmap(gtsam.Pose2(*motion))
    pose = gtsam.Pose2.Expmap(fraction * twist)
    return np.array([pose.x(), pose.y(), pose.theta()])


def chord_length(arc_length: float, dyaw: float) -> float:
    """Straight-line distance between the ends of a circular arc turning by `dyaw`."""
    half = 0.5 * dyaw
    return arc_length * float(np.sinc(half / np.pi))  # np.sinc(x) = sin(pi x) / (pi x)


def _gaussian(covariance: np.ndarray, kernel: Kernel = Kernel.NONE):
    return robust_noise(gtsam.noiseModel.Gaussian.Covariance(np.asarray(covariance, float)), kernel)


def prior_factor(i: int, pose: Pose, covariance: np.ndarray):
    """PriorFactorPose2 from a world-frame covariance over (x, y, yaw)."""
    noise = _gaussian(tangent_covariance(covariance, pose[2]))
    return gtsam.PriorFactorPose2(X(i), gtsam.Pose2(*pose), noise)


def odometry_factor(
    i: int, j: int, delta: Pose, covariance: np.ndarray, kernel: Kernel = Kernel.HUBER
):
    """BetweenFactorPose2 from a covariance over (dx, dy, dyaw) in the frame of pose i."""
    noise = _gaussian(tangent_covariance(covariance, delta[2]), kernel)
    return gtsam.BetweenFactorPose2(X(i), X(j), gtsam.Pose2(*delta), noise)


def gyro_factor(i: int, j: int, dyaw: float, variance: float, kernel: Kernel = Kernel.NONE):
    """A Between factor that leaves x/y free (faster in iSAM2 than a Python custom factor)."""
    sigmas = np.array([GYRO_FREE_SIGMA_M, GYRO_FREE_SIGMA_M, np.sqrt(variance)])
    noise = robust_noise(gtsam.noiseModel.Diagonal.Sigmas(sigmas), kernel)
    return gtsam.BetweenFactorPose2(X(i), X(j), gtsam.Pose2(0.0, 0.0, dyaw), noise)


def distance_factor(
    i: int, j: int, distance: float, variance: float, dyaw: float, kernel: Kernel = Kernel.NONE
):
    """Odometer distance as a RangeFactorPose2 between the pose origins.

    The odometer measures arc length; the heading change `dyaw` shortens it to the chord of a
    circular arc. The range is not differentiable at zero: at standstill add a zero-motion
    odometry factor instead.
    """
    noise = robust_noise(gtsam.noiseModel.Isotropic.Sigma(1, np.sqrt(variance)), kernel)
    return gtsam.RangeFactorPose2(X(i), X(j), chord_length(distance, dyaw), noise)


def gnss_factor(
    i: int,
    east_north: tuple[float, float],
    covariance: np.ndarray,
    lever_arm: tuple[float, float] = (0.0, 0.0),
    kernel: Kernel = Kernel.CAUCHY,
):
    """World-frame antenna position; PoseTranslationPrior2D unless the lever arm is non-zero."""
    noise = _gaussian(covariance, kernel)
    measured = np.asarray(east_north, dtype=float)
    arm = np.asarray(lever_arm, dtype=float)
    if not arm.any():
        return gtsam.PoseTranslationPrior2D(X(i), measured, noise)
    return gtsam.CustomFactor(noise, [X(i)], partial(_antenna_error, measured, arm))


def landmark_factor(
    i: int,
    j: int,
    bearing: float,
    range_m: float,
    covariance: np.ndarray,
    kernel: Kernel = Kernel.CAUCHY,
):
    """BearingRangeFactor2D with a covariance over (bearing, range)."""
    noise = _gaussian(covariance, kernel)
    return gtsam.BearingRangeFactor2D(X(i), L(j), gtsam.Rot2.fromAngle(bearing), range_m, noise)


def joint_landmark_marginals(graph, values, landmarks: list[int]) -> np.ndarray:
    """[m, 2, 2] marginal covariances of `landmarks` in `graph` linearized at `values`.

    The numbers gtsam's per-key `marginalCovariance` gives on that linearization (iSAM2 keeps its
    Bayes tree at its linearization point), from one sparse factorization instead of a walk up
    the Bayes tree per landmark. Ordered landmarks first, the information matrix is
    H = [[A, B], [B^T, C]] with A block-diagonal (trees meet poses only, never each other); the
    marginal of landmark l is A_l^-1 + W_l S^-1 W_l^T, where W = A^-1 B and S = C - B^T W is the
    poses' marginal information (sparse). Memory is O(poses x chunk), never dense in the map.
    """
    keys = np.array(sorted(graph.keys()), dtype=np.uint64)  # sparseJacobian_'s column order
    kinds = keys >> np.uint64(_SYMBOL_CHR_SHIFT)
    points = keys[kinds == ord("l")]
    if np.any(kinds[len(points) :] != ord("x")):
        raise ValueError("the graph holds keys other than poses X(i) and landmarks L(j)")
    wanted = _LANDMARK_KEY_0 + np.asarray(landmarks, dtype=np.uint64).reshape(-1)
    index = np.minimum(np.searchsorted(points, wanted), max(len(points) - 1, 0))
    if len(wanted) and (len(points) == 0 or np.any(points[index] != wanted)):
        raise KeyError("a landmark is not in the graph")
    if len(wanted) == 0:
        return np.zeros((0, POINT_DIM, POINT_DIM))
    m = POINT_DIM * len(points)
    info = _information(graph.linearize(values), m + POSE_DIM * (len(keys) - len(points)))
    a_inv = np.linalg.inv(_diagonal_blocks_2x2(info[:m, :m]))
    b = info[:m, m:]
    w = (sparse.block_diag(list(a_inv), format="csr") @ b).tocsr()  # [2 landmarks, pose dims]
    schur = (info[m:, m:] - (b.T @ w)).tocsc()
    # Symmetric: a fill-reducing ordering of S + S^T and diagonal pivots.
    symmetric = {"SymmetricMode": True}
    factor = splu(schur, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=symmetric)
    out = a_inv[index]
    for start in range(0, len(index), _COVARIANCE_CHUNK):
        chunk = index[start : start + _COVARIANCE_CHUNK]
        k = len(chunk)
        w_chunk = w[(POINT_DIM * chunk[:, None] + np.arange(POINT_DIM)).ravel()]
        z = factor.solve(w_chunk.T.toarray())  # S^-1 W^T
        blocks = np.asarray(w_chunk @ z).reshape(k, POINT_DIM, k, POINT_DIM)
        out[start : start + k] += blocks[np.arange(k), :, np.arange(k), :]
    return out


def _information(linear, n: int) -> sparse.csc_matrix:
    """J^T J of a linearized graph, columns in sorted key order (the right-hand side dropped)."""
    rows, cols, entries = linear.sparseJacobian_()  # 1-based; column n + 1 is the rhs
    cols = cols.astype(np.int64) - 1
    inside = cols < n
    jac = sparse.csc_matrix(
        (entries[inside], (rows[inside].astype(np.int64) - 1, cols[inside])),
        shape=(int(rows.max(initial=0)), n),
    )
    return (jac.T @ jac).tocsc()


def _diagonal_blocks_2x2(matrix: sparse.spmatrix) -> np.ndarray:
    """[n, 2, 2] diagonal blocks of a block-diagonal [2n, 2n] sparse matrix."""
    diagonal, above, below = matrix.diagonal(0), matrix.diagonal(1), matrix.diagonal(-1)
    blocks = np.empty((len(diagonal) // 2, 2, 2))
    blocks[:, 0, 0], blocks[:, 1, 1] = diagonal[0::2], diagonal[1::2]
    blocks[:, 0, 1], blocks[:, 1, 0] = above[0::2], below[0::2]
    rebuilt = sparse.block_diag(list(blocks), format="csr")
    if abs(matrix - rebuilt).sum() != 0.0:
        raise ValueError("landmarks share a factor: their information is not block-diagonal")
    return blocks


def _isam_params(threshold: float, skip: int, factorization: Factorization, partial_check: bool):
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(threshold)
    params.relinearizeSkip = skip
    params.setFactorization(factorization.value)
    params.enablePartialRelinearizationCheck = partial_check
    return params


class PoseGraph:
    """Keyframe poses X(i) and landmarks L(j) with the factors the radar SLAM back-end uses."""

    def __init__(
        self,
        mode: Mode = Mode.ONLINE,
        relinearize_threshold: float = RELINEARIZE_THRESHOLD,
        relinearize_skip: int = RELINEARIZE_SKIP,
        factorization: Factorization = Factorization.CHOLESKY,
        partial_relinearization_check: bool = PARTIAL_RELINEARIZATION_CHECK,
    ) -> None:
        self.mode = mode
        self.last_update_seconds = 0.0
        self.last_reeliminated = 0  # iSAM2 variables re-eliminated / relinearized in update()
        self.last_relinearized = 0
        params = _isam_params(
            relinearize_threshold, relinearize_skip, factorization, partial_relinearization_check
        )
        self._isam = gtsam.ISAM2(params)
        self._relinearize_skip = relinearize_skip
        self._pending = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._pending_poses: set[int] = set()
        self._pending_landmarks: set[int] = set()
        self._poses: set[int] = set()
        self._landmarks: set[int] = set()
        self._graph = gtsam.NonlinearFactorGraph()  # batch mode: all committed factors
        self._initial = gtsam.Values()  # batch mode: all committed initial values
        self._batch: gtsam.Values | None = None  # the last LM solution while still current
        self._marginals: gtsam.Marginals | None = None

    # --- factors -------------------------------------------------------------------------------

    def add_prior(self, i: int, pose: Pose, sigmas: tuple[float, float, float]) -> None:
        """Prior on pose i; `sigmas` over (x, y, yaw) in the world frame."""
        self._pending.add(prior_factor(i, pose, np.diag(np.square(sigmas))))

    def add_pose_prior_covariance(self, i: int, pose: Pose, covariance: np.ndarray) -> None:
        """Prior on pose i with a full world-frame covariance (e.g. to re-seed from the EKF)."""
        self._pending.add(prior_factor(i, pose, covariance))

    def add_odometry(
        self, i: int, j: int, delta: Pose, covariance: np.ndarray, kernel: Kernel = Kernel.HUBER
    ) -> None:
        """Relative pose (dx, dy, dyaw) of j in the frame of i with its 3x3 covariance there."""
        self._pending.add(odometry_factor(i, j, delta, covariance, kernel))

    def add_gyro(
        self, i: int, j: int, dyaw: float, variance: float, kernel: Kernel = Kernel.NONE
    ) -> None:
        """Yaw increment (rad) from pose i to pose j with its variance."""
        self._pending.add(gyro_factor(i, j, dyaw, variance, kernel))

    def add_odometer_distance(
        self,
        i: int,
        j: int,
        distance: float,
        variance: float,
        dyaw: float = 0.0,
        kernel: Kernel = Kernel.NONE,
    ) -> None:
        """Travelled distance from i to j; `dyaw` (e.g. from the gyro) for the arc-to-chord step."""
        self._pending.add(distance_factor(i, j, distance, variance, dyaw, kernel))

    def add_gnss(
        self,
        i: int,
        east_north: tuple[float, float],
        covariance: np.ndarray,
        lever_arm: tuple[float, float] = (0.0, 0.0),
        kernel: Kernel = Kernel.CAUCHY,
    ) -> None:
        """World-frame antenna position; `lever_arm` is the antenna in the body frame."""
        self._pending.add(gnss_factor(i, east_north, covariance, lever_arm, kernel))

    def add_landmark(
        self,
        i: int,
        j: int,
        bearing: float,
        range_m: float,
        covariance: np.ndarray,
        kernel: Kernel = Kernel.CAUCHY,
    ) -> None:
        """Landmark j seen from pose i; `covariance` over (bearing, range)."""
        self._pending.add(landmark_factor(i, j, bearing, range_m, covariance, kernel))

    # --- initial values ------------------------------------------------------------------------

    def insert_pose(self, i: int, pose: Pose) -> None:
        self._pending_values.insert(X(i), gtsam.Pose2(*pose))
        self._pending_poses.add(i)

    def insert_landmark(self, j: int, xy: tuple[float, float] | np.ndarray) -> None:
        self._pending_values.insert(L(j), np.asarray(xy, dtype=float))
        self._pending_landmarks.add(j)

    def has_pose(self, i: int) -> bool:
        return i in self._poses or i in self._pending_poses

    def has_landmark(self, j: int) -> bool:
        return j in self._landmarks or j in self._pending_landmarks

    # --- solving -------------------------------------------------------------------------------

    def update(self, extra_iterations: int = 0) -> None:
        """Commit the pending factors and values (ONLINE: one iSAM2 step, timed)."""
        start = time.perf_counter()
        if self.mode is Mode.ONLINE:
            result = self._isam.update(self._pending, self._pending_values)
            for _ in range(extra_iterations):
                result = self._isam.update()
                # Checking every step, a step that relinearized nothing changed nothing, and the
                # next one would find the same: the rest are no-ops (about 1 ms each).
                if self._relinearize_skip == 1 and result.getVariablesRelinearized() == 0:
                    break
            self.last_reeliminated = result.getVariablesReeliminated()
            self.last_relinearized = result.getVariablesRelinearized()
        else:
            self._graph.push_back(self._pending)
            self._initial.insert(self._pending_values)
        self.last_update_seconds = time.perf_counter() - start
        if self._pending.size() or self._pending_values.size():
            self._batch, self._marginals = None, None
        self._poses |= self._pending_poses
        self._landmarks |= self._pending_landmarks
        self._pending = gtsam.NonlinearFactorGraph()
        self._pending_values = gtsam.Values()
        self._pending_poses, self._pending_landmarks = set(), set()

    def optimize_batch(self) -> float:
        """Levenberg-Marquardt over every committed factor; returns the final graph error.

        In ONLINE mode it starts from the iSAM2 estimate and the accessors return its result
        until the next update() commits something (iSAM2 then carries on from its own state).
        """
        graph, initial = self._committed()
        params = gtsam.LevenbergMarquardtParams()
        params.setMaxIterations(LM_MAX_ITERATIONS)
        self._batch = gtsam.LevenbergMarquardtOptimizer(graph, initial, params).optimize()
        self._marginals = None
        return float(graph.error(self._batch))

    def _committed(self):
        if self.mode is Mode.ONLINE:
            return self._isam.getFactorsUnsafe(), self._isam.calculateEstimate()
        return self._graph, self._initial

    def _solution(self):
        """A current LM solution (solved now in BATCH mode if stale), else None: read iSAM2."""
        if self._batch is None and self.mode is Mode.BATCH:
            self.optimize_batch()
        return self._batch

    def _values(self):
        solution = self._solution()
        return self._isam.calculateEstimate() if solution is None else solution

    # --- accessors -----------------------------------------------------------------------------

    def estimate_pose(self, i: int) -> Pose:
        self._require_pose(i)
        solution = self._solution()
        if solution is None:
            pose = self._isam.calculateEstimatePose2(X(i))
        else:
            pose = solution.atPose2(X(i))
        return (pose.x(), pose.y(), pose.theta())

    def estimate_landmark(self, j: int) -> np.ndarray:
        if j not in self._landmarks:
            raise KeyError(f"landmark {j} is not in the committed graph")
        solution = self._solution()
        if solution is None:
            return np.asarray(self._isam.calculateEstimatePoint2(L(j)))
        return np.asarray(solution.atPoint2(L(j)))

    def marginal_covariance(self, i: int | None = None) -> np.ndarray:
        """3x3 world-frame covariance over (x, y, yaw) of pose i (default: the latest pose)."""
        if i is None:
            i = max(self._poses, default=-1)
        self._require_pose(i)
        solution = self._solution()
        if solution is None:
            tangent = self._isam.marginalCovariance(X(i))
        else:
            if self._marginals is None:
                self._marginals = gtsam.Marginals(self._committed()[0], solution)
            tangent = self._marginals.marginalCovariance(X(i))
        return world_covariance(tangent, self.estimate_pose(i)[2])

    def landmark_covariance(self, j: int) -> np.ndarray:
        """2x2 world-frame marginal covariance of landmark j."""
        if j not in self._landmarks:
            raise KeyError(f"landmark {j} is not in the committed graph")
        solution = self._solution()
        if solution is None:
            return np.asarray(self._isam.marginalCovariance(L(j)))
        if self._marginals is None:
            self._marginals = gtsam.Marginals(self._committed()[0], solution)
        return np.asarray(self._marginals.marginalCovariance(L(j)))

    def landmark_covariances(self, js) -> np.ndarray:
        """[m, 2, 2] world-frame marginal covariances of the landmarks `js`: `landmark_covariance`
        of each, from one sparse factorization of the committed graph."""
        js = [int(j) for j in js]
        for j in js:
            if j not in self._landmarks:
                raise KeyError(f"landmark {j} is not in the committed graph")
        if not js:
            return np.zeros((0, POINT_DIM, POINT_DIM))
        solution = self._solution()
        try:
            if solution is None:  # iSAM2's marginals are those of its linearization point
                graph, values = self._isam.getFactorsUnsafe(), self._isam.getLinearizationPoint()
            else:
                graph, values = self._committed()[0], solution
            return joint_landmark_marginals(graph, values, js)
        except (RuntimeError, ValueError):  # e.g. the factors of a failed update: key by key
            return np.array([self.landmark_covariance(j) for j in js]).reshape(-1, 2, 2)

    def estimate_landmarks(self, js: np.ndarray) -> np.ndarray:
        """[m, 2] world positions of the landmarks `js` (`estimate_landmark` of each)."""
        js = np.asarray(js, dtype=np.int64).reshape(-1)
        missing = [j for j in js.tolist() if j not in self._landmarks]
        if missing:
            raise KeyError(f"landmark {missing[0]} is not in the committed graph")
        solution = self._solution()
        at = self._isam.calculateEstimatePoint2 if solution is None else solution.atPoint2
        keys = (js + _LANDMARK_KEY_0).tolist()
        return np.array([at(k) for k in keys], dtype=float).reshape(-1, POINT_DIM)

    def all_poses(self) -> np.ndarray:
        """[n, 3] (x, y, yaw) of every committed pose, in increasing pose index."""
        poses = gtsam.utilities.extractPose2(self._values())
        return np.asarray(poses, dtype=float).reshape(-1, 3)

    def pose_ids(self) -> list[int]:
        return sorted(self._poses)

    def all_landmarks(self) -> dict[int, np.ndarray]:
        """Landmark id -> world (x, y) of every committed landmark."""
        values = self._values()
        return {j: np.asarray(values.atPoint2(L(j))) for j in sorted(self._landmarks)}

    def _require_pose(self, i: int) -> None:
        if i not in self._poses:
            raise KeyError(f"pose {i} is not in the committed graph")
