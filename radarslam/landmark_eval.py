"""Tree detections scored against the true trees: visibility, matching, precision, recall."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from radarslam.types import SceneTruth

MATCH_TOLERANCE = 0.75  # m; trees stand at least ~1.5 m apart


def visible_landmarks(
    truth: SceneTruth,
    pose: np.ndarray,
    min_range: float,
    max_range: float,
    max_bearing: float = np.pi,
) -> np.ndarray:
    """True landmarks in the sensor's field of view whose centre no nearer disc or wall hides.

    `pose` is the sensor's (x, y, yaw); the field of view is the range window and |bearing| at
    most `max_bearing`.
    """
    origin = pose[:2]
    rel = truth.landmark_xy - origin
    dist = np.hypot(rel[:, 0], rel[:, 1])
    bearing = np.abs(np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - pose[2]))))
    idx = np.flatnonzero((dist >= min_range) & (dist <= max_range) & (bearing <= max_bearing))
    if len(idx) == 0:
        return idx
    return idx[
        _unoccluded_by_discs(truth, rel, dist, idx) & _unoccluded_by_walls(truth, origin, idx)
    ]


def _unoccluded_by_discs(
    truth: SceneTruth, rel: np.ndarray, dist: np.ndarray, idx: np.ndarray
) -> np.ndarray:
    near = np.flatnonzero(dist <= dist[idx].max())
    angle = np.arctan2(rel[:, 1], rel[:, 0])
    half = np.arcsin(np.clip(truth.landmark_radius[near] / np.maximum(dist[near], 1e-6), 0, 1))
    gap = np.abs(np.angle(np.exp(1j * (angle[idx][:, None] - angle[near][None, :]))))
    blocks = (gap < half[None, :]) & (dist[near][None, :] < dist[idx][:, None])
    blocks &= near[None, :] != idx[:, None]
    return ~blocks.any(axis=1)


def _unoccluded_by_walls(truth: SceneTruth, origin: np.ndarray, idx: np.ndarray) -> np.ndarray:
    if len(truth.walls) == 0:
        return np.ones(len(idx), dtype=bool)
    a, b = truth.walls[:, :2], truth.walls[:, 2:]
    p = truth.landmark_xy[idx]

    def side(u: np.ndarray, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        return np.sign(
            (v[..., 0] - u[..., 0]) * (w[..., 1] - u[..., 1])
            - (v[..., 1] - u[..., 1]) * (w[..., 0] - u[..., 0])
        )

    o = np.broadcast_to(origin, p.shape)[:, None, :]
    pt = p[:, None, :]
    crosses = (side(o, pt, a[None]) != side(o, pt, b[None])) & (
        side(a[None], b[None], o) != side(a[None], b[None], pt)
    )
    return ~crosses.any(axis=1)


def match_to_truth(
    world_xy: np.ndarray, true_xy: np.ndarray, tolerance: float = MATCH_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matches (detection index, true index) closer than `tolerance`."""
    if len(world_xy) == 0 or len(true_xy) == 0:
        return np.zeros(0, int), np.zeros(0, int)
    d = np.hypot(*(world_xy[:, None, :] - true_xy[None, :, :]).transpose(2, 0, 1))
    rows, cols = linear_sum_assignment(np.where(d <= tolerance, d, 1e6))
    ok = d[rows, cols] <= tolerance
    return rows[ok], cols[ok]


@dataclass
class DetectionScore:
    """Precision, recall and centre RMSE of tree detections (per scan, or of a map)."""

    detections: int
    true_positives: int
    visible: int
    visible_found: int
    rmse_m: float

    @property
    def precision(self) -> float:
        return self.true_positives / self.detections if self.detections else float("nan")

    @property
    def recall(self) -> float:
        return self.visible_found / self.visible if self.visible else float("nan")

    def as_dict(self) -> dict:
        return asdict(self) | {"precision": self.precision, "recall": self.recall}


class ScoreAccumulator:
    """Sums detection outcomes over scans."""

    def __init__(self) -> None:
        self.detections = self.true_positives = self.visible = self.visible_found = 0
        self.squared_errors: list[np.ndarray] = []

    def add(self, world_xy: np.ndarray, truth_xy: np.ndarray, visible: np.ndarray) -> None:
        """`visible` indexes the true landmarks that should have been seen."""
        det, true = match_to_truth(world_xy, truth_xy)
        self.detections += len(world_xy)
        self.true_positives += len(det)
        self.visible += len(visible)
        self.visible_found += int(np.isin(visible, true).sum())
        self.squared_errors.append(np.sum((world_xy[det] - truth_xy[true]) ** 2, axis=1))

    def score(self) -> DetectionScore:
        err = np.concatenate(self.squared_errors) if self.squared_errors else np.zeros(0)
        rmse = float(np.sqrt(err.mean())) if len(err) else float("nan")
        return DetectionScore(
            self.detections, self.true_positives, self.visible, self.visible_found, rmse
        )
