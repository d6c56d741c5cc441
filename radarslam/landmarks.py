"""`radarslam landmarks`: trees seen in each panoramic scan, scored against the true trees."""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from frontend.landmarks import (
    LandmarkParams,
    cluster_labels,
    extract_landmarks,
    phaser_landmarks,
)
from frontend.peaks import PeakParams
from frontend.phaser import FusedScan, LeverArm, fuse_sweeps, xy_map
from frontend.ppi import CartesianGrid, PpiCache
from radarslam.datasets import open_dataset
from radarslam.datasets.base import DatasetSummary
from radarslam.errors import DatasetError
from radarslam.landmark_eval import (
    DetectionScore,
    ScoreAccumulator,
    Sweep,
    SweepVisibility,
    sweep_of,
    visible_landmarks,
)
from radarslam.simulation import Progress
from radarslam.trajectory import Trajectory2D, interpolate
from radarslam.types import (
    GroundTruthPose,
    GyroSample,
    LandmarkObservations,
    OdometerSample,
    PhaserSweep,
    PolarScan,
    PoseEstimate,
    SceneTruth,
)
from viz.rerun_log import POLAR_DYNAMIC_RANGE_DB, NullSink, Sink, to_u8

# Azimuth beam widths of the supported panoramic radars, told apart by their rays per turn.
K2PI_BEAMWIDTH = math.radians(3.0)
NAVTECH_BEAMWIDTH = math.radians(1.8)
# Calibration (dB of a 1 m^2 point target extrapolated to 1 m along r^-4, and the range below which
# the sensitivity-time control holds it constant), measured on the simulated radars as a corner
# reflector would be on a real one: tests/frontend/test_landmarks.py checks them.
K2PI_ONE_M2_DB, K2PI_STC_RANGE = 96.0, 10.0
NAVTECH_ONE_M2_DB, NAVTECH_STC_RANGE = 104.7, 5.0
MAP_MIN_SIGHTINGS = 3
MAP_MIN_RATE = 0.3
MAP_CLUSTER_RADIUS = 0.7  # m


PHASER_LEVER_ARM: LeverArm = (0.3, 0.0, 0.0)  # PTU in the vehicle frame, as the simulator mounts it
# The 8-element receive array's beam is ~14 degrees at boresight and widens when steered.
PHASER_BEAMWIDTH = math.radians(20.0)
PHASER_PARAMS = LandmarkParams(
    PeakParams(
        PHASER_BEAMWIDTH,
        0.9,
        min_range=1.0,
        max_range=6.0,
        guard=0.6,
        reference=2.0,
        max_bearing=math.radians(120.0),  # beyond, only the weak edge of a steered beam looks
        min_snr_db=6.0,
        peak_window_beams=1.0,
    ),
    range_sigma=0.03,
    bearing_sigma_beams=0.05,
    max_blob_sizes=1.6,
    # It maps orchards at 1-6 m, with no wall to break up; its 20 degree beam places trees 1.5 m
    # apart closer than that (the crowding test cost 1.2 % recall and gained nothing).
    crowd_radius=0.0,
)

# Logged views (display only): a PPI around the landmark window; the phaser stop's XY map.
PPI_PIXELS = 400  # across, both ways
PPI_MARGIN = 1.2  # PPI half-width, in landmark max ranges
# m, robot frame (x_min, x_max, y_min, y_max): the phaser's 6 m landmark range plus the lever arm
PHASER_MAP_EXTENT = (-6.5, 6.5, -6.5, 6.5)
PHASER_MAP_RESOLUTION = 0.05  # m per pixel


def landmark_params_for(scan: PolarScan) -> LandmarkParams:
    """Settings for the radar that took `scan`.

    The sigmas are about 1.5 times the errors measured on simulated orchards
    (benchmarks/landmarks.py), where a trunk is a point scatterer.
    """
    if len(scan.azimuths) <= 360:  # K2Pi: 0.75 m range resolution, zero-padded twice
        peaks = PeakParams(
            K2PI_BEAMWIDTH, point_depth=2.0, min_range=2.0, max_range=25.0, bias_db=6.0,
            one_m2_db=K2PI_ONE_M2_DB, stc_range=K2PI_STC_RANGE,
        )  # fmt: skip
        # Trees 1.5-2.5 m apart in a row share a 3 degree beam beyond ~15 m and merge into one
        # -6 dB blob of two point sizes; walls and cars are wider in azimuth than the beam.
        return LandmarkParams(
            peaks, range_sigma=0.04, bearing_sigma_beams=0.08, max_blob_sizes=2.0,
            max_beam_widths=1.5,
        )  # fmt: skip
    peaks = PeakParams(
        NAVTECH_BEAMWIDTH, point_depth=0.5, min_range=2.0, max_range=25.0,
        one_m2_db=NAVTECH_ONE_M2_DB, stc_range=NAVTECH_STC_RANGE,
    )  # fmt: skip
    return LandmarkParams(peaks, range_sigma=0.04, bearing_sigma_beams=0.15)


class VelocityTracker:
    """Body velocity (vx, vy, yaw rate) from the latest wheel speed and gyro rate.

    A stream silent for longer than STALE_AFTER no longer describes the motion: de-skewing the
    trees of a turn with a dead odometer's last speed put them metres off (all_but_radar seed 0,
    SLAM ATE 0.12 -> 4.1 m), so a stale component gives way to another source's.
    """

    STALE_AFTER = 0.5  # s

    def __init__(self) -> None:
        self.speed = 0.0
        self.yaw_rate = 0.0
        self._speed_t = -math.inf
        self._rate_t = -math.inf

    def update(self, record: object) -> None:
        if isinstance(record, OdometerSample):
            self.speed, self._speed_t = record.speed, record.t
        elif isinstance(record, GyroSample):
            self.yaw_rate, self._rate_t = record.yaw_rate, record.t

    def at(
        self, t: float, fallback: tuple[float, float, float] = (0.0, 0.0, 0.0)
    ) -> tuple[float, float, float]:
        """The velocity at time t, taking `fallback`'s (vx, vy) and yaw rate where the wheel
        speed or the gyro rate is stale (or never came)."""
        vx, vy = (self.speed, 0.0) if t - self._speed_t <= self.STALE_AFTER else fallback[:2]
        rate = self.yaw_rate if t - self._rate_t <= self.STALE_AFTER else fallback[2]
        return (vx, vy, rate)


class LandmarkExtractor:
    """Turns a time-ordered record stream into tree observations: one per panoramic scan, or
    one per phased-array stop (all sweeps sharing a robot pose id)."""

    def __init__(self) -> None:
        self.velocity = VelocityTracker()
        self.params: LandmarkParams | None = None
        self.sweeps: list[PhaserSweep] = []
        self.last_t = -math.inf
        self.count = 0
        self.last: LandmarkObservations | None = None  # the latest scan's or stop's trees
        self.last_fused: FusedScan | None = None  # the latest phased-array stop, for display

    def push(
        self, record: object, velocity: tuple[float, float, float] | None = None
    ) -> LandmarkObservations | None:
        """`velocity` stands in for the wheel speed or gyro rate where either is stale or absent
        (for example the radar odometry's); without it, a stale one counts as zero."""
        self.velocity.update(record)
        if isinstance(record, PolarScan):
            self._check_order(record.t)
            self.params = self.params or landmark_params_for(record)
            moving = self.velocity.at(record.t, velocity or (0.0, 0.0, 0.0))
            self.last = extract_landmarks(record, self.params, moving)
            return self.last
        if isinstance(record, PhaserSweep):
            done = None
            if self.sweeps and record.robot_pose_id != self.sweeps[-1].robot_pose_id:
                done = self.flush()
            self.sweeps.append(record)
            return done
        return None

    def flush(self) -> LandmarkObservations | None:
        """Observations of the phased-array stop still being collected, if any."""
        if not self.sweeps:
            return None
        fused = self.last_fused = fuse_sweeps(self.sweeps)
        self.sweeps = []
        self._check_order(fused.t)
        self.params = PHASER_PARAMS
        self.last = phaser_landmarks(fused, PHASER_PARAMS, PHASER_LEVER_ARM)
        return self.last

    def _check_order(self, t: float) -> None:
        self.count += 1
        if t <= self.last_t:
            raise DatasetError(f"scan {self.count} at t={t:.6f} s is not after the previous one")
        self.last_t = t


class PpiView:
    """Cartesian PPI images of panoramic scans, PPI_MARGIN times the landmark range across, for
    display: uint8, the top POLAR_DYNAMIC_RANGE_DB dB, not de-skewed (the trees are).

    Only the range bins it shows are converted. Rays are snapped to a uniform azimuth grid of the
    first scan's ray count (within half a ray step; a slot no ray fell in stays dark), so a real
    sensor's azimuth jitter never rebuilds the cached geometry: each image is one sparse product.
    """

    def __init__(self, max_range: float, pixels: int = PPI_PIXELS):
        self.extent = PPI_MARGIN * max_range  # m from the centre to an edge
        self.cache = PpiCache(CartesianGrid(2.0 * self.extent / pixels, pixels))
        self.n_rays = 0

    def image(self, scan: PolarScan) -> np.ndarray:
        corner = math.sqrt(2.0) * self.extent
        n = int(np.clip((corner - scan.range_offset) / scan.range_resolution + 2, 2, scan.n_bins))
        db = scan.power_db(n)
        peak = float(np.max(db))
        self.n_rays = self.n_rays or len(scan.azimuths)
        slots = np.round(scan.azimuths * (self.n_rays / math.tau)).astype(int) % self.n_rays
        polar = np.full((self.n_rays, n), peak - POLAR_DYNAMIC_RANGE_DB, np.float32)
        polar[slots] = db
        grid = np.arange(self.n_rays) * (math.tau / self.n_rays)
        image = self.cache.get(grid, n, scan.range_resolution, scan.range_offset)(polar)
        return to_u8(image, peak - POLAR_DYNAMIC_RANGE_DB, peak)


class LandmarkViews:
    """The radar images behind the trees, when the sink wants them: a panoramic scan's PPI, or a
    phased-array stop's fused XY map, with the scan's trees drawn on top."""

    def __init__(self, sink: Sink):
        self.sink = sink
        self._ppi: PpiView | None = None

    def ppi(self, k: int, scan: PolarScan, obs: LandmarkObservations) -> None:
        if scan.power is None or not self.sink.wants_images(k):
            return
        if self._ppi is None:
            self._ppi = PpiView(landmark_params_for(scan).peaks.max_range)
        self.sink.log_ppi(self._ppi.image(scan), self._ppi.extent, obs.xy())

    def phaser(self, k: int, fused: FusedScan, obs: LandmarkObservations) -> None:
        if not self.sink.wants_images(k):
            return
        grid = xy_map(fused, PHASER_LEVER_ARM, PHASER_MAP_RESOLUTION, PHASER_MAP_EXTENT)
        self.sink.log_phaser_map(grid.image, PHASER_MAP_EXTENT, obs.xy())


@dataclass
class LandmarkResult:
    observations: list[LandmarkObservations] = field(default_factory=list)
    sweeps: list[Sweep | None] = field(default_factory=list)  # per observation; None: a stop
    params: LandmarkParams | None = None
    truth: SceneTruth | None = None
    ground_truth: Trajectory2D | None = None
    per_scan: DetectionScore | None = None
    map_score: DetectionScore | None = None
    map_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    map_sightings: np.ndarray = field(default_factory=lambda: np.zeros(0, int))

    @property
    def scans(self) -> int:
        return len(self.observations)


def extract_all(
    records: Iterable[object],
    total: int,
    progress: Progress | None = None,
    sink: Sink | None = None,
) -> LandmarkResult:
    """Observations of every scan, plus the truth records needed to score them.

    `sink` (viz.rerun_log) gets each scan and its trees, in the robot frame.
    """
    sink = sink or NullSink()
    views = LandmarkViews(sink)
    extractor = LandmarkExtractor()
    result = LandmarkResult()
    gt: list[GroundTruthPose] = []
    radar = 0
    for record in records:
        if isinstance(record, GroundTruthPose):
            gt.append(record)
        elif isinstance(record, SceneTruth):
            result.truth = record
        obs = extractor.push(record)
        _append(result, obs, record if isinstance(record, PolarScan) else None)
        _log(views, result, record if isinstance(record, PolarScan) else extractor, obs)
        if progress and isinstance(record, PolarScan | PhaserSweep):
            radar += 1
            progress(radar, total)
    last = extractor.flush()
    _append(result, last)
    _log(views, result, extractor, last)
    result.params = extractor.params
    if gt:
        g = np.array([[r.t, r.x, r.y, r.yaw] for r in gt])
        result.ground_truth = Trajectory2D(g[:, 0], g[:, 1], g[:, 2], g[:, 3])
    return result


def _log(
    views: LandmarkViews,
    result: LandmarkResult,
    source: PolarScan | LandmarkExtractor,
    obs: LandmarkObservations | None,
) -> None:
    """A scan's trees in the robot frame and its images; `source` is the panoramic scan, or the
    extractor holding the phased-array stop just fused."""
    if obs is None:
        return
    k, sink = result.scans - 1, views.sink
    sink.set_time(scan=k, sensor_time=obs.t)
    sink.log_observations(PoseEstimate(obs.t, 0.0, 0.0, 0.0, np.full((3, 3), np.nan)), obs)
    if isinstance(source, PolarScan):
        if sink.wants_images(k):
            sink.log_polar_scan(source)
        views.ppi(k, source, obs)
    elif source.last_fused is not None:
        views.phaser(k, source.last_fused, obs)


def _append(
    result: LandmarkResult, obs: LandmarkObservations | None, scan: PolarScan | None = None
) -> None:
    if obs is not None:
        result.observations.append(obs)
        result.sweeps.append(sweep_of(scan.azimuths, scan.ray_times) if scan else None)


def world_positions(obs: LandmarkObservations, pose: np.ndarray) -> np.ndarray:
    c, s = np.cos(pose[2]), np.sin(pose[2])
    xy = obs.xy()
    return np.column_stack(
        [pose[0] + c * xy[:, 0] - s * xy[:, 1], pose[1] + s * xy[:, 0] + c * xy[:, 1]]
    )


def score(result: LandmarkResult) -> None:
    """Per-scan and map scores against the true trees, using ground-truth poses."""
    assert result.truth is not None and result.ground_truth is not None
    assert result.params is not None
    params = result.params
    truth, gt = result.truth, result.ground_truth
    at_scans = interpolate(gt, np.array([o.t for o in result.observations]))
    poses = np.column_stack([at_scans.x, at_scans.y, at_scans.yaw])
    per_scan, seen = ScoreAccumulator(), np.zeros(len(truth.landmark_xy), int)
    sweeps = SweepVisibility(truth)
    view = (params.peaks.min_range, params.peaks.max_range, params.peaks.max_bearing)
    world = []
    for obs, pose, sweep in zip(result.observations, poses, result.sweeps, strict=True):
        xy = world_positions(obs, pose)
        near = np.flatnonzero(
            np.hypot(*(truth.landmark_xy - pose[:2]).T) <= params.peaks.max_range + 2
        )
        visible = visible_from(sweeps, gt, pose, sweep, view)
        per_scan.add(xy, truth.landmark_xy[near], np.flatnonzero(np.isin(near, visible)))
        seen[visible] += 1
        world.append(xy)
    result.per_scan = per_scan.score()
    # A phased-array stop sees a tree once or twice; a panoramic radar sees it many times.
    min_sightings = 1 if params is PHASER_PARAMS else MAP_MIN_SIGHTINGS
    result.map_xy, result.map_sightings = aggregate_map(
        np.concatenate(world), poses, view, min_sightings
    )
    mapped = ScoreAccumulator()
    mapped.add(result.map_xy, truth.landmark_xy, np.flatnonzero(seen >= min_sightings))
    result.map_score = mapped.score()


def visible_from(
    sweeps: SweepVisibility,
    gt: Trajectory2D,
    pose: np.ndarray,
    sweep: Sweep | None,
    view: tuple[float, float, float],
) -> np.ndarray:
    """True trees the sensor could see: a panoramic scan's from the poses at which its beam
    swept them (the vehicle moves during a revolution); a phased-array stop's from `pose`."""
    if sweep is None:
        return visible_landmarks(sweeps.truth, pose, *view)
    at = interpolate(gt, sweep.t)
    return sweeps.visible(np.column_stack([at.x, at.y, at.yaw]), sweep.azimuth, *view)


def aggregate_map(
    world_xy: np.ndarray,
    poses: np.ndarray,
    view: tuple[float, float, float],
    min_sightings: int = MAP_MIN_SIGHTINGS,
) -> tuple[np.ndarray, np.ndarray]:
    """Map trees: clusters of world-frame sightings, with their mean position and count.

    A tree is kept when it was seen at least `min_sightings` times and in at least
    MAP_MIN_RATE of the scans taken from `poses` [n, 3] that had it in `view` (min range, max
    range, max |bearing|); canopy and clutter show up only now and then.
    """
    if len(world_xy) == 0:
        return np.zeros((0, 2)), np.zeros(0, int)
    k, labels = cluster_labels(world_xy, MAP_CLUSTER_RADIUS)
    count = np.bincount(labels, minlength=k)
    sums = np.column_stack([np.bincount(labels, world_xy[:, i], k) for i in (0, 1)])
    centre = sums / count[:, None]
    rel = centre[:, None, :] - poses[None, :, :2]
    dist = np.hypot(rel[..., 0], rel[..., 1])
    bearing = np.abs(np.angle(np.exp(1j * (np.arctan2(rel[..., 1], rel[..., 0]) - poses[:, 2]))))
    in_view = ((dist >= view[0]) & (dist <= view[1]) & (bearing <= view[2])).sum(axis=1)
    keep = (count >= min_sightings) & (count >= MAP_MIN_RATE * in_view)
    return centre[keep], count[keep]


RADAR_KINDS = ("PolarScan", "RadarData")  # panoramic scans, phased-array sweeps (StreamInfo.kind)


def radar_messages(summary: DatasetSummary) -> int:
    """Scans and sweeps of every radar stream: what a run's progress counts."""
    return sum(s.count for s in summary.streams if any(k in s.kind for k in RADAR_KINDS))


def run_landmarks(
    path: Path, out: Path, progress: Progress | None = None, sink: Sink | None = None
) -> LandmarkResult:
    reader = open_dataset(path)
    summary = reader.summary()
    total = radar_messages(summary)
    if total == 0:
        names = ", ".join(s.name for s in summary.streams) or "nothing"
        raise DatasetError(f"{path}: holds no radar scans (it has {names})")
    result = extract_all(reader.records(), total, progress, sink)
    write_observations(out, result.observations)
    if result.truth is not None and result.ground_truth is not None and result.observations:
        score(result)
        write_map(map_path(out), result)
    return result


def map_path(out: Path) -> Path:
    return out.with_name(out.stem + "_map.csv")


def write_observations(out: Path, observations: list[LandmarkObservations]) -> None:
    """Robot-frame trees per scan; written to a temporary name, then renamed."""
    tmp = out.with_name(out.name + ".partial")
    out.parent.mkdir(parents=True, exist_ok=True)
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["scan", "t", "bearing", "range", "x", "y", "sigma_bearing", "sigma_range"])
        for k, obs in enumerate(observations):
            xy = obs.xy()
            for i in range(len(obs)):
                sb, sr = np.sqrt(np.diag(obs.covariance[i]))
                w.writerow(
                    [
                        k,
                        f"{obs.t:.6f}",
                        f"{obs.bearing[i]:.6f}",
                        f"{obs.range[i]:.4f}",
                        f"{xy[i, 0]:.4f}",
                        f"{xy[i, 1]:.4f}",
                        f"{sb:.6f}",
                        f"{sr:.4f}",
                    ]
                )
    tmp.replace(out)


def write_map(out: Path, result: LandmarkResult) -> None:
    tmp = out.with_name(out.name + ".partial")
    with tmp.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["x", "y", "sightings"])
        for (x, y), n in zip(result.map_xy, result.map_sightings, strict=True):
            w.writerow([f"{x:.4f}", f"{y:.4f}", int(n)])
    tmp.replace(out)


def format_scores(result: LandmarkResult) -> str:
    lines = [f"{result.scans} scans, {sum(len(o) for o in result.observations)} tree observations"]
    for name, s in (("per scan", result.per_scan), ("map", result.map_score)):
        if s is not None:
            lines.append(
                f"{name:9s} precision {s.precision:6.1%}  recall {s.recall:6.1%}  "
                f"RMSE {s.rmse_m:.3f} m  ({s.true_positives}/{s.detections} detections, "
                f"{s.visible_found}/{s.visible} visible trees)"
            )
    if result.per_scan is not None and result.scans:
        false = result.per_scan.detections - result.per_scan.true_positives
        lines.append(f"false alarms per scan: {false / result.scans:.2f}")
    return "\n".join(lines)


def scores_json(result: LandmarkResult) -> str:
    return json.dumps(
        {
            "scans": result.scans,
            "per_scan": result.per_scan.as_dict() if result.per_scan else None,
            "map": result.map_score.as_dict() if result.map_score else None,
        },
        indent=2,
    )
