"""Tree detections scored against the true trees: visibility, matching, precision, recall."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from radarslam.types import SceneTruth
from sim.radar import OCCLUSION_CELLS, OCCLUSION_TOLERANCE, RAY_GROUPS, first_hit_depth
from sim.scenes import Scene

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


@dataclass(frozen=True)
class Sweep:
    """When a panoramic sensor looked where: the centre azimuth (sensor frame) and time of each
    sector of its revolution."""

    azimuth: np.ndarray
    t: np.ndarray


def sweep_of(azimuths: np.ndarray, ray_times: np.ndarray, sectors: int = RAY_GROUPS) -> Sweep:
    """The middle ray of each of `sectors` runs of rays: the simulator casts the shadows of each
    of its RAY_GROUPS runs from there."""
    groups = np.array_split(np.arange(len(azimuths)), min(sectors, len(azimuths)))
    mid = np.array([g[len(g) // 2] for g in groups])
    return Sweep(np.asarray(azimuths)[mid], np.asarray(ray_times)[mid])


class SweepVisibility:
    """Which true landmarks a moving panoramic radar could see, with the simulator's own shadows.

    A revolution takes time (1 s for the K2Pi, 1.5 m of travel in an orchard), so each landmark
    is judged from where the radar was when its beam passed: the sector whose azimuth is nearest
    the landmark's bearing from that sector's pose. Shadows are those the simulator rendered
    (`sim.radar.first_hit_depth`: trunks and walls on 0.25 degree cells, cast from each sector's
    pose); a shadowed trunk returns 15 dB less, as weak as canopy. The exact-disc test of
    `visible_landmarks` disagreed with it for lines of sight grazing a nearer trunk."""

    def __init__(self, truth: SceneTruth):
        m = len(truth.landmark_xy)
        self.truth = truth
        self.occluders = Scene(
            "occluders", np.zeros((0, 2)), np.zeros(0), np.zeros(0, np.uint8), np.zeros((0, 2)),
            truth.landmark_xy, truth.landmark_radius, np.zeros(m, np.uint8), truth.walls,
        )  # fmt: skip

    def visible(
        self,
        poses: np.ndarray,
        azimuths: np.ndarray,
        min_range: float,
        max_range: float,
        max_bearing: float = np.pi,
    ) -> np.ndarray:
        """Indices of the landmarks seen by sectors looking along `azimuths` [S] from `poses`
        [S, 3] (x, y, yaw), inside the range window and |bearing| <= max_bearing."""
        rel = self.truth.landmark_xy[None, :, :] - poses[:, None, :2]
        angle = np.arctan2(rel[..., 1], rel[..., 0])
        bearing = np.angle(np.exp(1j * (angle - poses[:, 2:3])))
        sector = np.argmin(np.abs(np.angle(np.exp(1j * (bearing - azimuths[:, None])))), axis=0)
        dist = np.hypot(rel[..., 0], rel[..., 1])
        parts = []
        for s in np.unique(sector):
            idx = np.flatnonzero(sector == s)
            d, b = dist[s, idx], bearing[s, idx]
            idx = idx[(d >= min_range) & (d <= max_range) & (np.abs(b) <= max_bearing)]
            if len(idx):
                parts.append(
                    idx[self._unshadowed(poses[s, :2], angle[s, idx], dist[s, idx], max_range)]
                )
        return np.sort(np.concatenate(parts)) if parts else np.zeros(0, int)

    def _unshadowed(
        self, origin: np.ndarray, angle: np.ndarray, dist: np.ndarray, max_range: float
    ) -> np.ndarray:
        depth = first_hit_depth(self.occluders, origin, origin, max_range + 1.0)
        cell = ((angle + np.pi) / (2 * np.pi) * OCCLUSION_CELLS).astype(int) % OCCLUSION_CELLS
        return depth[cell] >= dist - OCCLUSION_TOLERANCE
