"""Radar place recognition: loop-closure candidates from Scan Context descriptors.

Scan Context (Kim & Kim, IROS 2018) adapted to panoramic radar: the scan's intensity above its
noise floor is binned into n_rings range rings x n_sectors azimuth sectors (max or mean per cell)
and normalised to its peak. Retrieval uses the ring key (each ring's mean over sectors, invariant to
yaw) in a cKDTree; candidates are ranked by the column-shift distance, the best circular shift of
sectors between two descriptors, which also gives a yaw guess. Only descriptors are stored, never
scans. The pipeline verifies each candidate by registration before it becomes a loop closure.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from scipy.spatial import cKDTree

from radarslam.types import PolarScan, wrap_angle

STORAGE_DTYPE = np.float16  # descriptors in [0, 1]: 3 significant digits are plenty


class CellStatistic(StrEnum):
    MAX = "max"  # strongest return in the cell (Scan Context's max height)
    MEAN = "mean"  # mean intensity: smoother under speckle, weaker for sparse trees


@dataclass(frozen=True)
class ScanContextParams:
    n_sectors: int = 60  # 6 degree sectors: the resolution of the yaw guess
    n_rings: int = 20
    min_range: float = 2.0  # m: nearer returns are the vehicle and its mounts
    max_range: float = 80.0  # m
    floor_db: float = 6.0  # intensity = dB above (scan median + floor_db), clipped at 0
    statistic: CellStatistic = CellStatistic.MAX

    @property
    def sector_width(self) -> float:
        return 2.0 * np.pi / self.n_sectors


@dataclass(frozen=True)
class ScanContext:
    """A descriptor [n_rings, n_sectors] in [0, 1] (sector k starts at azimuth k * width) and its
    ring key [n_rings]."""

    descriptor: np.ndarray
    ring_key: np.ndarray


@dataclass(frozen=True)
class LoopCandidate:
    """A stored keyframe that may be the same place as the query.

    `yaw_guess` is the query's yaw relative to the keyframe (yaw_query - yaw_keyframe, rad),
    refined between sectors by a parabola through the distance minimum.
    """

    keyframe_id: int
    distance: float
    yaw_guess: float


def _reduce_rows(
    values: np.ndarray, index: np.ndarray, n_groups: int, stat: CellStatistic
) -> np.ndarray:
    """Max or mean of the rows of `values` per group `index` (-1 = dropped); empty groups are 0."""
    order = np.argsort(index, kind="stable")
    order = order[index[order] >= 0]
    out = np.zeros((n_groups, *values.shape[1:]), np.float32)
    if len(order) == 0:
        return out
    ids, starts, counts = np.unique(index[order], return_index=True, return_counts=True)
    rows = values[order]
    if stat is CellStatistic.MAX:
        out[ids] = np.maximum.reduceat(rows, starts, axis=0)
    else:
        out[ids] = np.add.reduceat(rows, starts, axis=0) / counts[:, None]
    return out


def _intensity(scan: PolarScan, floor_db: float) -> np.ndarray:
    """dB above the scan's noise floor (median plus a margin), clipped at 0."""
    db = scan.power_db()
    return np.maximum(db - (np.median(db) + floor_db), 0.0)


def scan_context(scan: PolarScan, params: ScanContextParams | None = None) -> ScanContext:
    """The Scan Context of one panoramic power scan (any encoding, uneven azimuths); beat-signal
    scans need the front-end's range FFT first."""
    p = params or ScanContextParams()
    r = scan.ranges()
    ring = np.floor((r - p.min_range) / (p.max_range - p.min_range) * p.n_rings).astype(int)
    ring = np.minimum(ring, p.n_rings - 1)
    ring[(r < p.min_range) | (r >= p.max_range)] = -1
    sector = np.floor(np.mod(scan.azimuths, 2.0 * np.pi) / p.sector_width).astype(int)
    sector = np.minimum(sector, p.n_sectors - 1)  # mod can round up to exactly 2 pi
    rings = _reduce_rows(_intensity(scan, p.floor_db).T, ring, p.n_rings, p.statistic)
    cells = _reduce_rows(rings.T, sector, p.n_sectors, p.statistic).T
    peak = float(cells.max(initial=0.0))
    descriptor = cells / peak if peak > 0.0 else cells
    return ScanContext(descriptor, descriptor.mean(axis=1))


def _unit_columns(descriptor: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    norms = np.linalg.norm(descriptor, axis=0)
    valid = norms > 0.0
    return np.divide(descriptor, norms, out=np.zeros_like(descriptor), where=valid), valid


def shift_distances(query: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Scan Context distance for every circular sector shift s (query column j against candidate
    column j + s): 1 - mean cosine similarity over the columns occupied in both."""
    q, q_valid = _unit_columns(np.asarray(query, np.float32))
    c, c_valid = _unit_columns(np.asarray(candidate, np.float32))
    n = q.shape[1]
    shifted = (np.arange(n)[:, None] + np.arange(n)[None, :]) % n  # [shift, column]
    similarity = np.einsum("rj,rsj->s", q, c[:, shifted])
    overlap = (q_valid[None, :] & c_valid[shifted]).sum(axis=1)
    return np.where(overlap > 0, 1.0 - similarity / np.maximum(overlap, 1), 1.0)


def column_shift_distance(query: np.ndarray, candidate: np.ndarray) -> tuple[float, float]:
    """Best-shift distance and the query's yaw relative to the candidate (rad)."""
    d = shift_distances(query, candidate)
    n = len(d)
    best = int(np.argmin(d))
    before, after = d[(best - 1) % n], d[(best + 1) % n]
    curvature = before - 2.0 * d[best] + after
    offset = 0.5 * (before - after) / curvature if curvature > 0.0 else 0.0
    yaw = wrap_angle((best + float(np.clip(offset, -0.5, 0.5))) * 2.0 * np.pi / n)
    return float(d[best]), float(yaw)


class PlaceRecognizer:
    """Keyframe descriptors and loop-closure retrieval.

    `distance_threshold`: candidates farther than this (column-shift distance) are not returned;
    on synthetic scatterer fields the same place scores ~0.1 (0.2 at 2 m offset), unrelated
    places ~0.4 (non-negative descriptors never decorrelate fully).
    `n_candidates`: nearest ring keys verified per query.
    `exclude_recent`: the most recent keyframes that cannot be loops (consecutive scans look alike).
    `exclude_distance`: also exclude keyframes added within this travelled distance (m) of the
    query, when travelled distances are given.
    """

    def __init__(
        self,
        params: ScanContextParams | None = None,
        distance_threshold: float = 0.25,
        n_candidates: int = 10,
        exclude_recent: int = 50,
        exclude_distance: float = 0.0,
    ):
        self.params = params or ScanContextParams()
        self.distance_threshold = distance_threshold
        self.n_candidates = n_candidates
        self.exclude_recent = exclude_recent
        self.exclude_distance = exclude_distance
        self._ids: list[int] = []
        self._travelled: list[float] = []
        self._descriptors: list[np.ndarray] = []
        self._ring_keys: list[np.ndarray] = []
        self._tree: cKDTree | None = None
        self._tree_size = 0

    def __len__(self) -> int:
        return len(self._ids)

    def describe(self, scan: PolarScan) -> ScanContext:
        return scan_context(scan, self.params)

    def add(self, keyframe_id: int, scan: PolarScan, travelled: float = 0.0) -> None:
        """Store the descriptor; `travelled` is the odometer distance (non-decreasing)."""
        self.add_context(keyframe_id, self.describe(scan), travelled)

    def add_context(self, keyframe_id: int, context: ScanContext, travelled: float = 0.0) -> None:
        if self._travelled and travelled < self._travelled[-1]:
            raise ValueError("travelled distance must not decrease between keyframes")
        self._ids.append(keyframe_id)
        self._travelled.append(travelled)
        self._descriptors.append(context.descriptor.astype(STORAGE_DTYPE))
        self._ring_keys.append(context.ring_key.astype(np.float32))

    def query(
        self, scan: PolarScan, exclude_recent: int | None = None, travelled: float | None = None
    ) -> list[LoopCandidate]:
        """Loop candidates for a scan, best first (the scan is not stored)."""
        return self.query_context(self.describe(scan), exclude_recent, travelled)

    def query_context(
        self,
        context: ScanContext,
        exclude_recent: int | None = None,
        travelled: float | None = None,
    ) -> list[LoopCandidate]:
        eligible = self._eligible(exclude_recent, travelled)
        if eligible == 0:
            return []
        tree = self._tree_over(eligible)
        k = min(self.n_candidates, eligible)
        _, found = tree.query(context.ring_key, k=k)
        candidates = [self._verify(context, int(i)) for i in np.atleast_1d(found)]
        kept = [c for c in candidates if c.distance <= self.distance_threshold]
        return sorted(kept, key=lambda c: c.distance)

    def _eligible(self, exclude_recent: int | None, travelled: float | None) -> int:
        """Stored keyframes that may be loops: a prefix, since both exclusions cut the newest."""
        recent = self.exclude_recent if exclude_recent is None else exclude_recent
        cut = max(len(self._ids) - recent, 0)
        if travelled is not None and self.exclude_distance > 0.0:
            limit = travelled - self.exclude_distance
            cut = min(cut, int(np.searchsorted(self._travelled, limit, side="right")))
        return cut

    def _tree_over(self, n: int) -> cKDTree:
        # Rebuilt when the eligible prefix changes: O(n log n) on small ring keys.
        if self._tree is None or self._tree_size != n:
            self._tree = cKDTree(np.array(self._ring_keys[:n]))
            self._tree_size = n
        return self._tree

    def _verify(self, context: ScanContext, index: int) -> LoopCandidate:
        stored = self._descriptors[index].astype(np.float32)
        distance, yaw = column_shift_distance(context.descriptor, stored)
        return LoopCandidate(self._ids[index], distance, yaw)
