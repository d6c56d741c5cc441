"""`radarslam evaluate`: paper-style robust statistics, KITTI drift, and ATE/RPE through evo."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.stats import kurtosis

from radarslam.datasets import open_dataset
from radarslam.errors import DatasetError
from radarslam.trajectory import Trajectory2D, interpolate, read_tum
from radarslam.types import GroundTruthPose

KITTI_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)
KITTI_STEP = 10  # start a segment every 10 frames, as the KITTI devkit does


@dataclass
class RobustStats:
    """The K2Pi paper's statistics of an error sample (Tables 2-4)."""

    mean: float
    median: float
    iqr: float
    p15_84: float
    kurtosis: float

    @classmethod
    def of(cls, errors: np.ndarray) -> RobustStats:
        q15, q25, q50, q75, q84 = np.percentile(errors, [15, 25, 50, 75, 84])
        kurt = (
            float(kurtosis(errors, fisher=False))
            if len(errors) > 3 and np.std(errors) > 0
            else math.nan
        )
        return cls(float(np.mean(errors)), float(q50), float(q75 - q25), float(q84 - q15), kurt)


@dataclass
class Evaluation:
    n_pairs: int
    rotation: RobustStats  # rad
    dx: RobustStats  # m
    dy: RobustStats  # m
    kitti_translation_pct: float | None
    kitti_rotation_deg_per_100m: float | None
    kitti_segments: int
    ate_rmse_m: float
    rpe_translation_rmse_m: float
    rpe_rotation_rmse_deg: float
    path_length_m: float
    notes: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        return asdict(self)


def load_ground_truth(gt: Path) -> Trajectory2D:
    if gt.is_file() and not gt.suffix == ".mcap":
        return read_tum(gt)
    poses = [r for r in open_dataset(gt).records() if isinstance(r, GroundTruthPose)]
    if len(poses) < 2:
        raise DatasetError(f"{gt}: holds no ground-truth poses")
    arr = np.array([(p.t, p.x, p.y, p.yaw) for p in poses])
    return Trajectory2D(arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3])


def associate(
    est: Trajectory2D, gt: Trajectory2D, tolerance: float = 0.05
) -> tuple[Trajectory2D, Trajectory2D]:
    """Ground truth at the estimate's stamps (interpolated), keeping stamps inside the GT span."""
    inside = (est.t >= gt.t[0] - tolerance) & (est.t <= gt.t[-1] + tolerance)
    if inside.sum() < 2:
        raise DatasetError("the ground truth matches no scan of the estimate (no overlap in time)")
    sel = np.flatnonzero(inside)
    est = Trajectory2D(est.t[sel], est.x[sel], est.y[sel], est.yaw[sel])
    return est, interpolate(gt, np.clip(est.t, gt.t[0], gt.t[-1]))


def kitti_drift(est: Trajectory2D, gt: Trajectory2D) -> tuple[float | None, float | None, int]:
    """Mean translation (%) and rotation (deg/100 m) error over 100..800 m segments.

    For a segment i -> j the error pose is E = dT_gt * dT_est^-1, with dT = T_i^-1 T_j.
    """
    dist = gt.path_length()
    m_gt, m_est = gt.matrices(), est.matrices()
    t_err, r_err = [], []
    for i in range(0, len(gt), KITTI_STEP):
        for length in KITTI_LENGTHS:
            j = int(np.searchsorted(dist, dist[i] + length))
            if j >= len(gt):
                continue
            d_gt = np.linalg.solve(m_gt[i], m_gt[j])
            d_est = np.linalg.solve(m_est[i], m_est[j])
            e = d_gt @ np.linalg.inv(d_est)
            t_err.append(np.hypot(e[0, 2], e[1, 2]) / length)
            r_err.append(abs(math.atan2(e[1, 0], e[0, 0])) / length)
    if not t_err:
        return None, None, 0
    return 100 * float(np.mean(t_err)), float(np.rad2deg(np.mean(r_err)) * 100), len(t_err)


def _evo(traj: Trajectory2D):
    from evo.core.trajectory import PoseTrajectory3D

    poses = []
    for m in traj.matrices():
        se3 = np.eye(4)
        se3[:2, :2], se3[:2, 3] = m[:2, :2], m[:2, 2]
        poses.append(se3)
    return PoseTrajectory3D(poses_se3=poses, timestamps=traj.t)


def se2_fit(p: np.ndarray, q: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Rotation angle and centroids of the planar rigid fit of points p [n, 2] onto q [n, 2].

    Closed-form least squares (Kabsch/Umeyama in 2D): q ~ R(theta) (p - p_mean) + q_mean.
    """
    pm, qm = p.mean(axis=0), q.mean(axis=0)
    h = (p - pm).T @ (q - qm)
    return math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1]), pm, qm


def apply_se2(points: np.ndarray, theta: float, pm: np.ndarray, qm: np.ndarray) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return (points - pm) @ np.array([[c, s], [-s, c]]) + qm


def align_se2(est: Trajectory2D, gt: Trajectory2D) -> Trajectory2D:
    """The estimate moved by the planar rigid transform that best fits it to the ground truth.

    Unlike evo's 3D alignment it is well defined for a straight drive too.
    """
    p = np.column_stack([est.x, est.y])
    theta, pm, qm = se2_fit(p, np.column_stack([gt.x, gt.y]))
    moved = apply_se2(p, theta, pm, qm)
    return Trajectory2D(est.t, moved[:, 0], moved[:, 1], np.angle(np.exp(1j * (est.yaw + theta))))


def ate_rpe(est: Trajectory2D, gt: Trajectory2D) -> tuple[float, float, float]:
    """ATE RMSE after SE(2) alignment, and RPE RMSE between consecutive scans (evo)."""
    from evo.core import metrics

    ref = _evo(gt)
    ape = metrics.APE(metrics.PoseRelation.translation_part)
    ape.process_data((ref, _evo(align_se2(est, gt))))
    return ape.get_statistic(metrics.StatisticsType.rmse), *_rpe(ref, _evo(est))


def _rpe(ref, traj) -> tuple[float, float]:
    from evo.core import metrics

    rpe_t = metrics.RPE(
        metrics.PoseRelation.translation_part, delta=1, delta_unit=metrics.Unit.frames
    )
    rpe_t.process_data((ref, traj))
    rpe_r = metrics.RPE(
        metrics.PoseRelation.rotation_angle_deg, delta=1, delta_unit=metrics.Unit.frames
    )
    rpe_r.process_data((ref, traj))
    stat = metrics.StatisticsType.rmse
    return rpe_t.get_statistic(stat), rpe_r.get_statistic(stat)


def evaluate(est_path: Path, gt_path: Path) -> Evaluation:
    return evaluate_trajectories(read_tum(est_path), load_ground_truth(gt_path))


def evaluate_trajectories(est: Trajectory2D, gt: Trajectory2D) -> Evaluation:
    est, gt = associate(est, gt)
    rel_est, rel_gt = est.relative(), gt.relative()
    err = rel_est - rel_gt
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    kt, kr, n_seg = kitti_drift(est, gt)
    ate, rpe_t, rpe_r = ate_rpe(est, gt)
    length = float(gt.path_length()[-1])
    notes = [] if n_seg else [f"path of {length:.0f} m is shorter than the 100 m KITTI segments"]
    return Evaluation(
        len(err), RobustStats.of(err[:, 2]), RobustStats.of(err[:, 0]), RobustStats.of(err[:, 1]),
        kt, kr, n_seg, ate, rpe_t, rpe_r, length, notes,
    )  # fmt: skip


def format_evaluation(e: Evaluation) -> str:
    rows = [
        ("m", "mean"),
        ("M", "median"),
        ("iqr", "iqr"),
        ("p15-84", "p15_84"),
        ("kurtosis", "kurtosis"),
    ]
    lines = [
        f"{e.n_pairs} scan pairs, path {e.path_length_m:.1f} m",
        "",
        f"{'':10s}{'phi [rad]':>14s}{'dx [m]':>14s}{'dy [m]':>14s}",
    ]
    for label, key in rows:
        vals = [getattr(s, key) for s in (e.rotation, e.dx, e.dy)]
        lines.append(f"{label:10s}" + "".join(f"{v:14.3e}" for v in vals))
    lines.append("")
    if e.kitti_translation_pct is not None:
        lines.append(
            f"KITTI drift: {e.kitti_translation_pct:.3f} % translation, "
            f"{e.kitti_rotation_deg_per_100m:.4f} deg/100 m rotation ({e.kitti_segments} segments)"
        )
    lines.append(f"ATE RMSE (SE(2)-aligned): {e.ate_rmse_m:.3f} m")
    lines.append(
        f"RPE RMSE per scan: {e.rpe_translation_rmse_m:.4f} m, {e.rpe_rotation_rmse_deg:.4f} deg"
    )
    lines += [f"note: {n}" for n in e.notes]
    return "\n".join(lines)
