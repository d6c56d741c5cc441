"""Tree landmarks: compact radar returns as bearing-range observations in the robot frame.

Panoramic scans: compact peaks (`frontend.peaks`) that are neither an azimuth side lobe of a
stronger return, nor canopy or ground clutter beside a stronger trunk, nor one of a crowd of
similar peaks closer together than trunks stand (the point-like returns of a wall or car).
Every ray of a panoramic scan is taken at its own time, so each tree is moved to the scan's
reference time with the vehicle's velocity.

Phased array: the fused polar map of one stop (`frontend.phaser.fuse_sweeps`) goes through the
same peak finder, with every "ray" a global steering angle; the trees are then moved from the PTU
frame into the robot frame with the lever arm.

Point lists (for example CFAR detections of an XY map): nearby detections are joined into
clusters; compact clusters give a tree at their power-weighted centroid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from frontend.peaks import (
    PeakParams,
    Peaks,
    blob_length,
    detect_peaks,
    polar_image,
)
from frontend.phaser import FusedScan, LeverArm
from radarslam.types import LandmarkObservations, PolarScan, wrap_angle

MAIN_LOBE_DB = 10.0  # point lists: cells this far below their cluster's peak are side lobes


@dataclass(frozen=True)
class LandmarkParams:
    """Lengths in metres, angles in radians."""

    peaks: PeakParams
    range_sigma: float  # std of a tree centre along range
    bearing_sigma_beams: float = 0.12  # std of the refined bearing, in beam widths
    max_beam_widths: float = 2.5  # -6 dB azimuth extent of a compact return, in beam widths
    max_blob_sizes: float = 1.25  # blob length of a compact return, in point-target sizes
    blob_level_db: float = 6.0  # the blob is the connected region this far below the peak
    # (radius, margin dB): a peak this much weaker than another within the radius is dropped.
    # Equal maxima closer than trunks stand are one saturated plateau; canopy lies within ~1.3 m
    # of its trunk; ground clutter beside a trunk is far weaker than it.
    dominance: tuple[tuple[float, float], ...] = ((0.6, 0.0), (1.3, 3.0), (3.0, 15.0))
    # Trunks stand further apart than this: a peak with a rival at most this many dB weaker
    # this close is one of the point-like returns an extended wall or car breaks into.
    crowd_radius: float = 1.3
    crowd_margin_db: float = 3.0
    sidelobe_beams: float = 10.0  # azimuth side lobes of a strong return reach this far
    sidelobe_margin_db: float = 15.0
    cluster_radius: float = 0.6  # point lists only
    min_cells: int = 2  # point lists only

    @property
    def beamwidth(self) -> float:
        return self.peaks.beamwidth


def extract_landmarks(
    scan: PolarScan, p: LandmarkParams, velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> LandmarkObservations:
    """Tree observations of one panoramic scan, corrected for motion during the revolution.

    `velocity` is the body velocity (vx, vy, yaw rate) during the scan.
    """
    image = polar_image(scan, p.peaks)
    peaks = detect_peaks(scan, image, p.peaks)
    xy = motion_corrected(peaks.xy(), peaks.time - scan.t, velocity)
    keep = narrow(peaks, p) & above_sidelobes(peaks, p) & dominant(xy, peaks.db, p.dominance)
    kept = np.flatnonzero(keep)
    keep[kept] = isolated(xy[kept], peaks.db[kept], p.crowd_radius, p.crowd_margin_db)
    peaks, xy = peaks.select(keep), xy[keep]
    point_size = np.maximum(p.peaks.point_depth, peaks.range * p.beamwidth)
    compact = blob_length(image, peaks, p.peaks, p.blob_level_db) <= p.max_blob_sizes * point_size
    return observations(scan.t, xy[compact], p)


def phaser_landmarks(
    fused: FusedScan, p: LandmarkParams, lever_arm: LeverArm
) -> LandmarkObservations:
    """Tree observations in the robot frame from the fused map of one phased-array stop."""
    scan = fused_as_polar(fused)
    trees = extract_landmarks(scan, p).xy() * np.cos(fused.elevation)  # ground range
    trees += np.asarray(lever_arm[:2])
    return observations(fused.t, trees, p)


def fused_as_polar(fused: FusedScan) -> PolarScan:
    """The fused map as a stationary polar scan: one ray per global angle, power |I|^2."""
    n = len(fused.azimuth)
    power = np.square(np.maximum(fused.intensity, 0.0)).astype(np.float32) + np.float32(1e-12)
    return PolarScan(
        t=fused.t,
        azimuths=fused.azimuth,
        ray_times=np.full(n, fused.t),
        range_resolution=fused.range_resolution,
        range_offset=float(fused.ranges[0]),
        power=power,
    )


def narrow(peaks: Peaks, p: LandmarkParams) -> np.ndarray:
    """No wider than the beam in azimuth and no deeper than a point target in range."""
    return (peaks.azimuth_width <= p.max_beam_widths * p.beamwidth) & (
        peaks.range_width <= p.peaks.point_depth
    )


def above_sidelobes(peaks: Peaks, p: LandmarkParams) -> np.ndarray:
    """Peaks that are not an azimuth side lobe of a much stronger return at the same range.

    A clipped return's true strength is unknown, so it outranks every unclipped one.
    """
    keep = np.ones(len(peaks), dtype=bool)
    if len(peaks) < 2:
        return keep
    pairs = cKDTree(peaks.range[:, None]).query_pairs(p.peaks.point_depth, output_type="ndarray")
    if len(pairs) == 0:
        return keep
    a, b = pairs[:, 0], pairs[:, 1]
    gap = np.abs(np.angle(np.exp(1j * (peaks.azimuth[a] - peaks.azimuth[b]))))
    a, b = a[gap <= p.sidelobe_beams * p.beamwidth], b[gap <= p.sidelobe_beams * p.beamwidth]
    diff, sat = peaks.db[a] - peaks.db[b], peaks.saturated
    keep[b[(diff >= p.sidelobe_margin_db) | (sat[a] & ~sat[b])]] = False
    keep[a[(-diff >= p.sidelobe_margin_db) | (sat[b] & ~sat[a])]] = False
    return keep


def dominant(xy: np.ndarray, db: np.ndarray, rules: tuple[tuple[float, float], ...]) -> np.ndarray:
    """Peaks with no much stronger peak close by (rules as `LandmarkParams.dominance`)."""
    keep = np.ones(len(xy), dtype=bool)
    pairs = cKDTree(xy).query_pairs(max(r for r, _ in rules), output_type="ndarray")
    if len(pairs) == 0:
        return keep
    a, b = pairs[:, 0], pairs[:, 1]
    diff = db[a] - db[b]
    dist = np.hypot(*(xy[a] - xy[b]).T)
    for radius, margin in rules:
        inside = dist <= radius
        keep[b[inside & (diff >= margin)]] = False  # ties drop the later peak
        keep[a[inside & (-diff >= max(margin, np.finfo(float).tiny))]] = False
    return keep


def isolated(xy: np.ndarray, db: np.ndarray, radius: float, margin_db: float) -> np.ndarray:
    """Peaks with no other peak within `radius` that is at most `margin_db` weaker (or stronger)."""
    keep = np.ones(len(xy), dtype=bool)
    pairs = cKDTree(xy).query_pairs(radius, output_type="ndarray")
    if len(pairs) == 0:
        return keep
    a, b = pairs[:, 0], pairs[:, 1]
    diff = db[a] - db[b]
    keep[a[diff <= margin_db]] = False  # b is a rival of a
    keep[b[-diff <= margin_db]] = False
    return keep


def motion_corrected(
    xy: np.ndarray, dt: np.ndarray, velocity: tuple[float, float, float]
) -> np.ndarray:
    """Points seen at times t + dt, moved into the sensor frame at time t.

    The sensor pose at t + dt relative to t is the constant-velocity arc, to first order in the
    heading change.
    """
    vx, vy, omega = velocity
    yaw = omega * dt
    c, s = np.cos(yaw), np.sin(yaw)
    half_c, half_s = np.cos(yaw / 2.0), np.sin(yaw / 2.0)
    tx = (half_c * vx - half_s * vy) * dt
    ty = (half_s * vx + half_c * vy) * dt
    return np.column_stack([c * xy[:, 0] - s * xy[:, 1] + tx, s * xy[:, 0] + c * xy[:, 1] + ty])


def observations(t: float, centres: np.ndarray, p: LandmarkParams) -> LandmarkObservations:
    """Tree centres [n, 2] in the robot frame as bearing-range observations."""
    n = len(centres)
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = (p.bearing_sigma_beams * p.beamwidth) ** 2
    cov[:, 1, 1] = p.range_sigma**2
    bearing = np.asarray(wrap_angle(np.arctan2(centres[:, 1], centres[:, 0])), dtype=float)
    return LandmarkObservations(t, bearing.reshape(n), np.hypot(*centres.T).reshape(n), cov)


def cluster_labels(xy: np.ndarray, radius: float) -> tuple[int, np.ndarray]:
    """Connected components of the graph joining points closer than `radius`."""
    n = len(xy)
    pairs = cKDTree(xy).query_pairs(radius, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    n_clusters, labels = connected_components(graph, directed=False)
    return int(n_clusters), labels


def trees_from_points(
    t: float, xy: np.ndarray, weight: np.ndarray, p: LandmarkParams
) -> LandmarkObservations:
    """Cluster detections [n, 2] (robot frame at time t, linear power `weight`) into trees."""
    if len(xy) == 0:
        return observations(t, np.zeros((0, 2)), p)
    k, labels = cluster_labels(xy, p.cluster_radius)
    peak = np.zeros(k)
    np.maximum.at(peak, labels, weight)
    main = weight >= peak[labels] * 10 ** (-MAIN_LOBE_DB / 10)
    xy, weight, labels = xy[main], weight[main], labels[main]
    w_sum = np.bincount(labels, weight, k)
    sums = np.column_stack([np.bincount(labels, weight * xy[:, i], k) for i in (0, 1)])
    centre = sums / w_sum[:, None]
    spread = np.sqrt(np.bincount(labels, weight * np.sum((xy - centre[labels]) ** 2, 1), k) / w_sum)
    dist = np.hypot(centre[:, 0], centre[:, 1])
    point_size = np.maximum(p.peaks.point_depth, dist * p.beamwidth)
    keep = (np.bincount(labels, minlength=k) >= p.min_cells) & (spread <= point_size)
    keep &= (dist >= p.peaks.min_range) & (dist <= p.peaks.max_range)
    return observations(t, centre[keep], p)
