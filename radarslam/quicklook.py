"""Gathers what the quick-look figure shows, from a simulation run or from any dataset."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from frontend.fmcw import beat_to_power
from frontend.phaser import FusedScan, fuse_sweeps, xy_map
from frontend.ppi import CartesianGrid, PolarToCartesian
from radarslam.datasets.base import DatasetReader
from radarslam.landmarks import PHASER_LEVER_ARM, PHASER_MAP_EXTENT, PHASER_MAP_RESOLUTION
from radarslam.types import GroundTruthPose, PhaserSweep, PolarScan, SceneTruth
from viz.quicklook import QuickLookData, save_quicklook

PPI_PIXELS = 501


def scan_power_db(scan: PolarScan) -> tuple[np.ndarray, float]:
    """Power in dB and bin size; beat-signal scans go through the FMCW range FFT first."""
    if scan.beat is not None:
        assert scan.fmcw is not None
        power, dr = beat_to_power(scan.beat, scan.fmcw, range_max=100.0)
        return 10 * np.log10(np.maximum(power, 1e-3)), dr
    return scan.power_db(), scan.range_resolution


def max_pool_bins(polar: np.ndarray, dr: float, cell: float) -> tuple[np.ndarray, float]:
    """Keep the strongest bin per pixel-sized group, so thin returns survive a coarse display."""
    factor = max(1, int(cell / dr))
    n = polar.shape[1] // factor * factor
    return polar[:, :n].reshape(polar.shape[0], -1, factor).max(axis=2), dr * factor


def quicklook_data(
    title: str,
    truth: SceneTruth | None,
    trajectory: np.ndarray,
    scan: PolarScan | None,
    scan_pose=None,
) -> QuickLookData:
    polar_db = ppi = None
    max_range = extent = 0.0
    if scan is not None:
        polar_db, dr = scan_power_db(scan)
        max_range = scan.range_offset + dr * polar_db.shape[1]
        extent = max_range
        grid = CartesianGrid(2 * max_range / PPI_PIXELS, PPI_PIXELS)
        pooled, pooled_dr = max_pool_bins(polar_db, dr, grid.cell_size)
        to_map = PolarToCartesian(
            scan.azimuths, pooled.shape[1], pooled_dr, grid, scan.range_offset
        )
        ppi = to_map(pooled)
    empty = np.zeros((0, 2))
    return QuickLookData(
        title=title,
        landmark_xy=truth.landmark_xy if truth else empty,
        landmark_kinds=truth.landmark_kinds if truth else [],
        walls=truth.walls if truth else np.zeros((0, 4)),
        trajectory_xy=trajectory,
        scan_pose=scan_pose,
        polar_db=polar_db,
        azimuths=scan.azimuths if scan is not None else None,
        max_range=max_range,
        ppi_db=ppi,
        ppi_extent=extent,
    )


def phaser_quicklook_data(
    title: str, truth: SceneTruth | None, trajectory: np.ndarray, fused: FusedScan, pose=None
) -> QuickLookData:
    """The same figure for the phased-array radar: one stop's fused sweeps (dB below their
    peak) against global azimuth, and their XY map in the robot frame."""
    data = quicklook_data(title, truth, trajectory, None, pose)
    peak = max(float(fused.intensity.max()), 1e-12)
    grid = xy_map(fused, PHASER_LEVER_ARM, PHASER_MAP_RESOLUTION, PHASER_MAP_EXTENT)
    xy = grid.image.T[::-1, ::-1]  # rows +x (forward) down to -x, columns +y (left) to -y
    data.polar_db = 20 * np.log10(np.maximum(fused.intensity, 1e-6 * peak) / peak)
    data.azimuths = fused.azimuth
    data.max_range = float(fused.ranges[-1] + fused.range_resolution)
    data.ppi_db = 20 * np.log10(np.maximum(xy, 1e-6 * peak) / peak)
    data.ppi_extent = PHASER_MAP_EXTENT[1]
    data.scan_label = f"phased-array stop {fused.robot_pose_id}, fused sweeps"
    data.map_label = "XY map"
    return data


def quicklook_from_dataset(reader: DatasetReader, out: Path) -> Path:
    """One pass over the dataset: ground truth, the scene and the middle panoramic scan (or the
    phased-array radar's stop in the middle of its sweeps)."""
    summary = reader.summary()
    n_scans = next((s.count for s in summary.streams if s.name == "/radar/polar"), 0)
    n_sweeps = next((s.count for s in summary.streams if s.name == "/radar/phaser"), 0)
    truth, poses, scan, k = None, [], None, 0
    stop: list[PhaserSweep] = []  # the sweeps of the latest phased-array stop, up to the middle
    sweeps_seen, middle_found = 0, False
    for record in reader.records():
        if isinstance(record, SceneTruth):
            truth = record
        elif isinstance(record, GroundTruthPose):
            poses.append((record.t, record.x, record.y, record.yaw))
        elif isinstance(record, PolarScan):
            k += 1
            if k == max(1, n_scans // 2):
                scan = record
        elif isinstance(record, PhaserSweep):
            if stop and stop[0].robot_pose_id == record.robot_pose_id:
                stop.append(record)
            elif not middle_found:
                stop = [record]
            sweeps_seen += 1
            middle_found = middle_found or sweeps_seen >= max(1, n_sweeps // 2)
    traj = np.array(poses).reshape(-1, 4)
    fused = fuse_sweeps(stop) if scan is None and stop else None
    t = scan.t if scan is not None else fused.t if fused is not None else None
    pose = None
    if t is not None and len(traj):
        traj[:, 3] = np.unwrap(traj[:, 3])
        pose = tuple(float(np.interp(t, traj[:, 0], traj[:, i])) for i in (1, 2, 3))
    name = str(reader.path.name)
    if fused is not None:
        return save_quicklook(phaser_quicklook_data(name, truth, traj[:, 1:3], fused, pose), out)
    return save_quicklook(quicklook_data(name, truth, traj[:, 1:3], scan, pose), out)
