"""`radarslam odometry`: radar-only motion from any dataset's panoramic scans, written as TUM."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from frontend.odometry import ROTATION_MAP_PIXELS, OdometryParams, RadarOdometry
from frontend.postprocess import Mode, OnlinePostprocessor, postprocess
from frontend.rotation import RotationMethod, correlation_curve
from frontend.translation import SubCell, centred_surface
from radarslam.datasets import open_dataset
from radarslam.errors import DatasetError
from radarslam.simulation import Progress
from radarslam.trajectory import Trajectory2D, compose, write_tum
from radarslam.types import PolarScan, PoseEstimate, RelativePose
from viz.rerun_log import NullSink, Sink

DEFAULT_MAX_RANGE = 100.0
CORRELATION_HALF = 64  # cells each side of zero shift logged of the translation surface (129^2)


@dataclass
class OdometryResult:
    trajectory: Trajectory2D
    pairs: list[RelativePose]
    n_invalid: int


def params_for(scan: PolarScan, method: RotationMethod, deskew: bool = True) -> OdometryParams:
    """Map cell from the sensor: the range bin, unless that makes a map much larger than the ~512
    pixels the correlations need; then ~512 pixels, drawn from range bins averaged to the cell."""
    max_range = min(DEFAULT_MAX_RANGE, scan.range_offset + scan.range_resolution * _n_bins(scan))
    cell = scan.range_resolution
    subcell, refine_points = SubCell.PARABOLA, True
    if 2 * max_range / cell > 1.5 * ROTATION_MAP_PIXELS:
        cell = 2 * max_range / (ROTATION_MAP_PIXELS - 1)
        # Bins averaged to a coarser cell draw point targets sharper than a cell: a parabola's
        # pull toward whole cells is then a bias of 2-6 % of dx (Navtech). Where the cell is the
        # bin (K2Pi), its smaller spread keeps the EKF consistent (canopy NEES in bounds 97 %,
        # 89 % band-limited) and the drift is the same.
        subcell = SubCell.BAND_LIMITED
        # Point targets are found on the averaged bins, so they are no finer in range than the
        # map: no Navtech fit pinned the yaw better than the correlations (0 kept of 1,068 pairs
        # on simulated orchard, urban, natural and parking drives; K2Pi keeps 123 of 150).
        refine_points = False
    return OdometryParams(
        method=method, cell_size=cell, max_range=max_range, deskew=deskew, subcell=subcell,
        refine_points=refine_points,
    )  # fmt: skip


def _n_bins(scan: PolarScan) -> int:
    if scan.power is not None:
        return scan.n_bins
    assert scan.beat is not None
    return scan.beat.shape[1] // 2


def scans_of(path: Path):
    reader = open_dataset(path)
    summary = reader.summary()
    total = next((s.count for s in summary.streams if "PolarScan" in s.kind), 0)
    if total == 0:
        raise DatasetError(f"{path}: holds no panoramic radar scans")
    scans = (r for r in reader.records() if isinstance(r, PolarScan))
    return total, scans


def run_odometry(
    path: Path,
    out: Path,
    method: RotationMethod,
    mode: Mode,
    progress: Progress | None = None,
    deskew: bool = True,
    sink: Sink | None = None,
) -> OdometryResult:
    """`sink` (viz.rerun_log) gets each scan and the raw chained pose (before post-processing)."""
    total, scans = scans_of(path)
    sink = sink or NullSink()
    pose = np.zeros(3)
    odo: RadarOdometry | None = None
    times: list[float] = []
    pairs: list[RelativePose] = []
    for k, scan in enumerate(scans, start=1):
        if times and scan.t <= times[-1]:
            raise DatasetError(
                f"{path}: scan {k} at t={scan.t:.6f} s is not after the previous one"
            )
        odo = odo or RadarOdometry(params_for(scan, method, deskew))
        rel = odo.process(scan)
        times.append(scan.t)
        if rel is not None:
            pairs.append(rel)
            step = compose(np.array([[rel.dx, rel.dy, rel.dyaw]]), np.zeros(2), tuple(pose))
            pose = np.array([step.x[-1], step.y[-1], step.yaw[-1]])
        _log_scan(sink, k - 1, scan, pose)
        log_pair(sink, k - 1, odo, rel)
        if progress:
            progress(k, total)
    if not pairs:
        raise DatasetError(f"{path}: needs at least two scans for odometry")
    motion = filtered_motion(pairs, mode)
    traj = compose(motion, np.array(times))
    write_tum(out, traj)
    return OdometryResult(traj, pairs, sum(not p.valid for p in pairs))


def _log_scan(sink: Sink, k: int, scan: PolarScan, pose: np.ndarray) -> None:
    sink.set_time(scan=k, sensor_time=scan.t)
    if scan.power is not None and sink.wants_images(k):  # beat scans have no image to show
        sink.log_polar_scan(scan)
    cov = np.full((3, 3), np.nan)
    sink.log_pose(PoseEstimate(scan.t, float(pose[0]), float(pose[1]), float(pose[2]), cov), "")


def log_pair(sink: Sink, k: int, odo: RadarOdometry, rel: RelativePose | None) -> None:
    """Why scan k's pair passed or failed: the PSRs and (as images) the correlations behind it,
    the translation surface cropped to CORRELATION_HALF cells around zero shift."""
    found = odo.diagnostics(rel) if rel is not None else None
    if found is None:
        return
    rotation, translation = found.rotation, found.translation
    sink.log_pair_quality(rotation.psr, translation.psr)
    if rotation.correlation is None or translation.surface is None or not sink.wants_images(k):
        return
    angles, curve = correlation_curve(rotation.correlation)
    surface = centred_surface(translation.surface, CORRELATION_HALF)
    peak = (translation.dx / found.cell_size, translation.dy / found.cell_size)
    sink.log_correlation(curve, surface, angles, peak)


def filtered_motion(pairs: list[RelativePose], mode: Mode) -> np.ndarray:
    if mode is Mode.ONLINE:
        stream = OnlinePostprocessor()
        rows = [row for p in pairs for row in stream.push(p.dx, p.dy, p.dyaw, p.valid)]
        return np.array(rows + stream.flush())
    dx, dy, dyaw = (np.array([getattr(p, f) for p in pairs]) for f in ("dx", "dy", "dyaw"))
    valid = np.array([p.valid for p in pairs])
    return np.column_stack(postprocess(dx, dy, dyaw, valid))
