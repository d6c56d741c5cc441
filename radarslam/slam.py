"""`radarslam slam`: reader -> radar front-end (odometry, trees) -> factor graph -> outputs.

`SlamRun` wires one dataset's records through the front-ends into `backend.slam.RadarSlam`;
`run_slam` adds the output folder, the metrics against ground truth and the Ctrl-C handling.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from backend.association import AssociationParams
from backend.graph import Kernel, Mode
from backend.slam import BackendParams, RadarSlam
from frontend.odometry import RadarOdometry
from frontend.postprocess import OnlinePostprocessor
from frontend.rotation import RotationMethod
from fusion.health import Check, Stream
from radarslam.config import Sensor, SlamConfig
from radarslam.datasets import open_dataset
from radarslam.datasets.base import DatasetSummary
from radarslam.errors import DatasetError
from radarslam.landmarks import RADAR_KINDS, LandmarkExtractor, radar_messages
from radarslam.loops import LoopDetector
from radarslam.odometry import params_for
from radarslam.simulation import atomic_output
from radarslam.slam_report import SlamOutcome, TreeMap, counters_dict, slam_metrics, write_outputs
from radarslam.slam_viz import SlamLogger
from radarslam.supervision import SILENT_SCANS, SupervisionRig
from radarslam.trajectory import Trajectory2D
from radarslam.types import (
    FixStatus,
    GnssFix,
    GnssPosition,
    GroundTruthPose,
    GyroSample,
    LandmarkObservations,
    OdometerSample,
    PhaserSweep,
    PolarScan,
    PoseEstimate,
    RelativePose,
    SceneTruth,
)
from sim.geodesy import Datum, geodetic_to_enu
from viz.rerun_log import NullSink, Sink

FILLED_PAIR_INFLATION = 10.0  # covariance of a pair the post-processing filled in
MOVE_SIGMAS = 3.0  # a post-processing move beyond this many sigmas enters the covariance
MAX_PAIR_PERIODS = 2.5  # a radar pair longer than this many scan periods spans a blackout
SCAN_INTERVALS_KEPT = 9  # scan intervals whose median is the scan period (robust to one odd gap)
# m around the latest estimate where loop candidates may lie: the scans the post-processing
# holds back (about 15 m of driving) plus the few metres a place match spans.
LOOP_SEARCH_RADIUS = 25.0
# Which dataset streams (StreamInfo.kind) feed which sensor of the graph: trees come from either
# radar, odometry from the panoramic one only.
STREAM_KINDS = {
    Sensor.RADAR: ("PolarScan",),
    Sensor.LANDMARKS: RADAR_KINDS,
    Sensor.GYRO: ("Imu",),
    Sensor.ODOMETER: ("wheel",),
    Sensor.GNSS: ("NavSatFix",),
}


def available_sensors(summary: DatasetSummary) -> set[Sensor]:
    """The graph inputs a dataset can supply."""
    found = set()
    for sensor, kinds in STREAM_KINDS.items():
        for stream in summary.streams:
            text = f"{stream.name} {stream.kind}"
            if any(k in text for k in kinds) and "ground_truth" not in stream.name:
                found.add(sensor)
    return found


def dataset_sensors(summary: DatasetSummary) -> list[Sensor]:
    """Every graph input the dataset supplies, in `Sensor` order; all of them when it has no
    radar, so that `check_sensors` names the stream that is missing."""
    have = available_sensors(summary)
    return [s for s in Sensor if s in have or Sensor.LANDMARKS not in have]


def phaser_only(summary: DatasetSummary) -> bool:
    """Whether the dataset's radar is the phased-array one (stop-and-go sweeps, no scans)."""
    have = available_sensors(summary)
    return Sensor.LANDMARKS in have and Sensor.RADAR not in have


def check_sensors(summary: DatasetSummary, wanted: list[Sensor]) -> None:
    """A clear error for a dataset without radar, or a requested stream it lacks."""
    have = available_sensors(summary)
    names = ", ".join(s.name for s in summary.streams) or "no streams"
    if Sensor.LANDMARKS not in have:
        raise DatasetError(
            f"{summary.path}: has no panoramic or phased-array radar stream (it has {names})"
        )
    missing = [s.value for s in wanted if s not in have]
    if missing:
        why = ": its phased-array radar gives trees, not odometry" if phaser_only(summary) else ""
        raise DatasetError(
            f"{summary.path}: --sensors asks for {', '.join(missing)}, which it lacks "
            f"(it has {names}){why}"
        )


PHASER_CONFIRM_SIGHTINGS = 2  # its stops are ~5 m apart and it sees ~6 m: a tree is seen twice


def resolved(cfg: SlamConfig, summary: DatasetSummary) -> SlamConfig:
    """The configuration the run uses; for a phased-array radar, which sweeps only while the
    vehicle stands:
    - no supervisor: it judges the radar by its scan rate and hands the pose to the EKF in its
      silences, and this radar would look silent all the way;
    - a tree becomes a landmark on its second sighting, unless the configuration says otherwise
      (3 sightings made no landmark at all on simulated orchard rows; with 2, all of the
      associations are right in `benchmarks/slam.py --radar phaser`: see the README).
    """
    if not phaser_only(summary):
        return cfg
    association = cfg.association
    if "confirm_sightings" not in association.model_fields_set:
        association = association.model_copy(update={"confirm_sightings": PHASER_CONFIRM_SIGHTINGS})
    return cfg.model_copy(update={"supervised": False, "association": association})


def backend_params(cfg: SlamConfig) -> BackendParams:
    sensors = set(cfg.sensors)
    return BackendParams(
        use_radar=Sensor.RADAR in sensors,
        use_landmarks=Sensor.LANDMARKS in sensors,
        use_gyro=Sensor.GYRO in sensors,
        use_odometer=Sensor.ODOMETER in sensors,
        use_gnss=Sensor.GNSS in sensors,
        mode=Mode(cfg.mode.value),
        odometry_kernel=Kernel(cfg.odometry_kernel.value),
        gnss_kernel=Kernel(cfg.gnss_kernel.value),
        landmark_kernel=Kernel(cfg.landmark_kernel.value),
        gyro_kernel=Kernel(cfg.gyro_kernel.value),
        track_gyro_bias=cfg.track_gyro_bias,
        gnss_lever_arm=cfg.gnss_lever_arm,
        late_buffer_s=cfg.late_buffer_s,
        anchor_min_spread=cfg.anchor_min_spread,
        landmark_sigma=cfg.association.landmark_sigma,
        max_trees=cfg.max_trees,
        max_observations=cfg.association.max_observations,
        association=AssociationParams(
            gate_probability=cfg.association.gate_probability,
            confirm_sightings=cfg.association.confirm_sightings,
            confirm_window=cfg.association.confirm_window,
        ),
    )


def dataset_datum(summary: DatasetSummary) -> Datum | None:
    """The ENU origin a simulated bag was written with (None: use the first fix)."""
    datum = summary.extra.get("config", {}).get("gnss", {}).get("datum")
    return Datum(**datum) if isinstance(datum, dict) else None


@dataclass
class GnssCounters:
    no_fix: int = 0
    invalid: int = 0  # NaN position or covariance
    converted: int = 0


class GnssConverter:
    """NavSatFix -> local ENU position with a 2x2 covariance; bad fixes are counted, not fused."""

    def __init__(self, datum: Datum | None, min_sigma: float):
        self.datum = datum
        self.min_sigma = min_sigma
        self.counters = GnssCounters()

    def convert(self, fix: GnssFix) -> GnssPosition | None:
        if fix.status == FixStatus.NO_FIX:
            self.counters.no_fix += 1
            return None
        cov = np.array(fix.covariance, dtype=float).reshape(3, 3)[:2, :2]
        values = (fix.latitude, fix.longitude, fix.altitude)
        if not (np.all(np.isfinite(values)) and np.all(np.isfinite(cov))):
            self.counters.invalid += 1
            return None
        if self.datum is None:
            self.datum = Datum(fix.latitude, fix.longitude, fix.altitude)
        east, north, _ = (float(v) for v in np.ravel(geodetic_to_enu(*values, self.datum)))
        floor = self.min_sigma**2 * np.eye(2)
        self.counters.converted += 1
        return GnssPosition(fix.t, east, north, np.maximum(cov, 0.0) + floor)


@dataclass
class Truth:
    """Ground truth gathered from the stream (simulated datasets)."""

    poses: list[GroundTruthPose] = field(default_factory=list)
    scene: SceneTruth | None = None

    def at(self, t: float) -> np.ndarray | None:
        """Interpolated (x, y, yaw) at time t, if t lies inside the poses seen so far."""
        if len(self.poses) < 2 or not self.poses[0].t <= t <= self.poses[-1].t:
            return None
        k = _bisect(self.poses, t)
        a, b = self.poses[k - 1], self.poses[k]
        w = (t - a.t) / (b.t - a.t) if b.t > a.t else 0.0
        yaw = a.yaw + w * math.remainder(b.yaw - a.yaw, 2 * math.pi)
        return np.array([a.x + w * (b.x - a.x), a.y + w * (b.y - a.y), yaw])


def _bisect(poses: list[GroundTruthPose], t: float) -> int:
    lo, hi = 1, len(poses) - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if poses[mid].t < t:
            lo = mid + 1
        else:
            hi = mid
    return lo


class LiveError:
    """Running position error of the online output against ground truth (for the progress bar).

    Without GNSS the graph's frame starts at the first pose, so the truth is moved into it.
    """

    def __init__(self, absolute: bool):
        self.absolute = absolute
        self.offset: np.ndarray | None = None
        self.sum_sq = 0.0
        self.n = 0

    def add(self, est: PoseEstimate, truth: np.ndarray | None) -> None:
        if truth is None:
            return
        if self.offset is None:
            self.offset = np.zeros(3) if self.absolute else truth
        local = _relative(self.offset, truth)
        self.sum_sq += (est.x - local[0]) ** 2 + (est.y - local[1]) ** 2
        self.n += 1

    @property
    def rmse(self) -> float | None:
        return math.sqrt(self.sum_sq / self.n) if self.n else None


def _relative(origin: np.ndarray, pose: np.ndarray) -> np.ndarray:
    c, s = math.cos(origin[2]), math.sin(origin[2])
    dx, dy = pose[0] - origin[0], pose[1] - origin[1]
    return np.array(
        [c * dx + s * dy, -s * dx + c * dy, math.remainder(pose[2] - origin[2], 2 * math.pi)]
    )


@dataclass
class HeldScan:
    """A scan waiting for its radar pair to come out of the post-processing."""

    t: float
    radar: RelativePose | None
    trees: LandmarkObservations | None
    prior: PoseEstimate | None = None


class PairSmoother:
    """The paper's post-processing of the radar pairs (median filters, outlier rejection,
    dy = dx tan(phi / 2)), online: each scan reaches the graph ONLINE_LAG scans late, with its
    filtered pair. A pair the front-end flagged keeps an inflated covariance; a pair across a
    radar gap is not filtered (its neighbours say nothing about it).

    A pair the filter moved beyond its own spread is as uncertain as the move: its variance grows
    by the move's square. At a K2Pi street corner the vehicle slows, and the median took a true
    3.3 m step for an outlier and made it 5.6 m at a 5 mm sigma; a fill from straight neighbours
    across a corner missed half a radian at 0.08 rad. Without a gyro, a graph that believed them
    turned away from the GNSS and gated out its fixes (10-minute city drive, radar + GNSS: 21.9 m
    ATE, now 1.3 m).
    """

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.stream = OnlinePostprocessor()
        self.held: deque[HeldScan] = deque()

    def push(self, scan: HeldScan) -> list[HeldScan]:
        rel = scan.radar
        if not self.enabled:
            return [scan]
        if rel is None or (not rel.valid and rel.quality < 0):  # the start, or a gap: start over
            return [*self.flush(), scan]
        self.held.append(scan)
        return self._release(self.stream.push(rel.dx, rel.dy, rel.dyaw, rel.valid))

    def flush(self) -> list[HeldScan]:
        out = self._release(self.stream.flush())
        self.stream = OnlinePostprocessor()
        return out

    def _release(self, rows: list[tuple[float, float, float]]) -> list[HeldScan]:
        out = []
        for dx, dy, dyaw in rows:
            scan = self.held.popleft()
            rel = scan.radar
            assert rel is not None
            cov = rel.covariance if rel.valid else FILLED_PAIR_INFLATION * rel.covariance
            cov = cov + np.diag(_unexplained(rel, (dx, dy, dyaw), cov) ** 2)
            scan.radar = replace(
                rel, dx=dx, dy=dy, dyaw=dyaw, covariance=cov, valid=True, filled=not rel.valid
            )
            out.append(scan)
        return out


def _unexplained(
    raw: RelativePose, filtered: tuple[float, float, float], cov: np.ndarray
) -> np.ndarray:
    """Per component, the filter's move from `raw` where it exceeds MOVE_SIGMAS of `cov`, else 0.
    Beyond the pair's own spread one of the two values is wrong; inside it the move is noise and
    the covariance stays (inflated by every move, radar only in the orchard went 2.16 -> 2.44 m)."""
    move = np.array([filtered[0] - raw.dx, filtered[1] - raw.dy, filtered[2] - raw.dyaw])
    move[2] = math.remainder(move[2], math.tau)
    return np.where(np.abs(move) > MOVE_SIGMAS * np.sqrt(np.diag(cov)), move, 0.0)


class SlamRun:
    """One dataset through the front-ends, the back-end and (by default) the supervisor."""

    def __init__(self, cfg: SlamConfig, summary: DatasetSummary):
        self.cfg = cfg
        self.sensors = set(cfg.sensors)
        self.phaser = phaser_only(summary)  # keyframes at its stops, not at scans
        self.backend = RadarSlam(backend_params(cfg))
        self.smoother = PairSmoother(cfg.radar_postprocess and Sensor.RADAR in cfg.sensors)
        self.graph_alive = True
        self.rig = SupervisionRig() if cfg.supervised else None
        self.gnss = GnssConverter(dataset_datum(summary), cfg.gnss_min_sigma)
        self.trees = LandmarkExtractor()
        self.odometry: RadarOdometry | None = None
        self.loops: LoopDetector | None = None
        self.travelled = 0.0  # m, summed over the valid radar pairs
        self.last_radar: RelativePose | None = None  # the latest valid pair
        self.last_pair: RelativePose | None = None  # the latest scan's pair, valid or not
        self.last_gnss: GnssPosition | None = None  # the latest fix in ENU
        self.pairs: list[RelativePose] = []  # valid radar odometry pairs, for the report
        self.truth = Truth()
        self.live = LiveError(absolute=Sensor.GNSS in self.sensors)
        self.scans = 0  # keyframes: panoramic scans, or the stops of the phased-array radar
        self.radar_messages = 0
        self.last_scan_t = -math.inf
        self.scan_period: float | None = None  # s, the median of the latest scan intervals
        self._scan_intervals: deque[float] = deque(maxlen=SCAN_INTERVALS_KEPT)
        self.now = -math.inf
        self._output_poses: list[PoseEstimate] = []  # `output()` so far
        self._output_modes: list[str] = []

    def push(self, record: object) -> None:
        t = getattr(record, "t", None)
        self.now = max(self.now, t) if isinstance(t, float) else self.now
        if isinstance(record, PolarScan):
            self._scan(record)
        elif isinstance(record, PhaserSweep):
            if self.phaser:
                self.radar_messages += 1
                self._stop(self.trees.push(record))
        else:
            self._sample(record)
            self._release_if_radar_silent()
            if self.backend.due():  # else the step would finalise nothing (most samples)
                self._graph(self.backend.advance)
        if self.rig is not None:
            self.rig.tick(self.now)

    def _release_if_radar_silent(self) -> None:
        """Scans the post-processing holds go to the graph once the radar has been silent for
        SILENT_SCANS periods (as the supervisor judges it): the scans that would release them may
        not come for a while, and their poses would come out after the EKF's for later times."""
        period = self.scan_period
        if not self.smoother.held or period is None:
            return
        if self.now - self.last_scan_t > SILENT_SCANS * period:
            for held in self.smoother.flush():
                self._submit(held)

    def _sample(self, record: object) -> None:
        rig, sensors = self.rig, self.sensors
        if isinstance(record, GyroSample):
            self.backend.add_gyro(record)
            if rig is not None and Sensor.GYRO in sensors:
                rig.gyro(record)
        elif isinstance(record, OdometerSample):
            self.backend.add_odometer(record)
            if rig is not None and Sensor.ODOMETER in sensors:
                rig.odometer(record)
        elif isinstance(record, GnssFix):
            self._gnss(record)
        elif isinstance(record, GroundTruthPose):
            self.truth.poses.append(record)
        elif isinstance(record, SceneTruth):
            self.truth.scene = record
        self.trees.velocity.update(record)

    def _gnss(self, fix: GnssFix) -> None:
        position = self.last_gnss = self.gnss.convert(fix)
        if position is not None:
            self.backend.add_gnss(position)
        if self.rig is not None and Sensor.GNSS in self.sensors:
            enu = None if position is None else (position.east, position.north, position.covariance)
            self.rig.gnss(fix, enu)

    def _scan(self, scan: PolarScan) -> None:
        if scan.t <= self.last_scan_t:
            raise DatasetError(
                f"scan {self.scans + 1} at t={scan.t:.6f} s is not after the previous one"
            )
        self.scans += 1
        self.radar_messages += 1
        if math.isfinite(self.last_scan_t):
            self._scan_intervals.append(scan.t - self.last_scan_t)
            self.scan_period = float(np.median(self._scan_intervals))
        rel = self.last_pair = self._radar_pair(scan)
        self.last_scan_t = scan.t
        self._close_loops(scan)
        trees = None
        if Sensor.LANDMARKS in self.sensors:
            trees = self.trees.push(scan, self._radar_velocity())
        prior = None
        if self.rig is not None:
            self.rig.scan(scan.t, rel if Sensor.RADAR in self.sensors else None, self.now)
            prior = self.rig.prior_for_graph(scan.t)
        for held in self.smoother.push(HeldScan(scan.t, rel, trees, prior)):
            self._submit(held)

    def _stop(self, trees: LandmarkObservations | None) -> None:
        """A stop of the phased-array radar, once its sweeps are fused: a keyframe with its trees
        (the vehicle stands while it sweeps), tied to the last by the gyro and wheels."""
        if trees is None:
            return
        self.scans += 1
        self.last_scan_t = trees.t
        self._submit(HeldScan(trees.t, None, trees if Sensor.LANDMARKS in self.sensors else None))

    def _submit(self, held: HeldScan) -> None:
        if held.prior is not None:
            self.backend.reseed(held.prior)
        self._graph(lambda: self.backend.add_scan(held.t, held.radar, held.trees))

    def _radar_pair(self, scan: PolarScan) -> RelativePose | None:
        """The front-end's pair; one that spans a radar gap is not trusted."""
        if self.odometry is None:
            self.odometry = RadarOdometry(params_for(scan, RotationMethod.RADON, self.cfg.deskew))
        rel = self.odometry.process(scan)
        period = self.rig.scan_period if self.rig is not None else None
        if rel is not None and period and rel.t1 - rel.t0 > MAX_PAIR_PERIODS * period:
            rel = replace(rel, valid=False, quality=-1.0)  # quality < 0 marks a radar gap
        if rel is not None and rel.valid:
            self.last_radar = rel
            self.pairs.append(rel)
            self.travelled += math.hypot(rel.dx, rel.dy)
            self._check_gyro_bias(rel)
        return rel

    def _close_loops(self, scan: PolarScan) -> None:
        """Place recognition on this scan, whose keyframe index is its position in the run."""
        if not self.cfg.loop_closure.enabled or Sensor.RADAR not in self.sensors:
            return
        if self.loops is None:
            assert self.odometry is not None
            self.loops = LoopDetector(self.cfg.loop_closure, self.odometry.p)
        loop = self.loops.push(
            self.scans - 1,
            scan,
            self.travelled,
            lambda k: self.backend.near_latest(k, LOOP_SEARCH_RADIUS),
        )
        if loop is not None:
            self.backend.add_loop(loop)

    def _check_gyro_bias(self, rel: RelativePose) -> None:
        """The back-end's gyro bias check, ahead of the keyframe; a step is gyro health evidence."""
        check = self.backend.observe_pair(rel)
        if check is not None and self.rig is not None and Sensor.GYRO in self.sensors:
            self.rig.health.report_check(Stream.GYRO, check.t, Check.BIAS, check.detail)

    def _graph(self, step: Callable[[], list[PoseEstimate]]) -> None:
        """One back-end step; a failing solve hands the pose to the EKF for the rest of the run."""
        if not self.graph_alive:
            return
        try:
            estimates = step()
        except RuntimeError:
            if self.rig is None:
                raise
            self.graph_alive = False
            self.rig.graph_failed()
            return
        if self.rig is not None:
            self.rig.graph(estimates)
        for est in estimates:
            self.live.add(est, self.truth.at(est.t))

    def _radar_velocity(self) -> tuple[float, float, float]:
        rel = self.last_radar
        if rel is None or rel.t1 <= rel.t0:
            return (0.0, 0.0, 0.0)
        dt = rel.t1 - rel.t0
        return (rel.dx / dt, rel.dy / dt, rel.dyaw / dt)

    def finish(self) -> None:
        self._stop(self.trees.flush())  # the phased-array radar's last stop, if any
        for held in self.smoother.flush():
            self._submit(held)
        self._graph(self.backend.finish)

    def output(self) -> tuple[list[PoseEstimate], list[str]]:
        """The poses the vehicle got and, supervised, the mode of each."""
        if self.rig is None:
            return list(self.backend.estimates), []
        # The rig only appends outputs: unpack the new ones (the logger asks after every scan).
        new = self.rig.outputs[len(self._output_poses) :]
        self._output_poses += [o.pose for o in new]
        self._output_modes += [o.mode.value for o in new]
        return list(self._output_poses), list(self._output_modes)

    def outcome(self, seconds: float, partial: bool) -> SlamOutcome:
        b = self.backend
        estimates, modes = self.output()
        times, poses = b.smoothed() if b.estimates else (np.zeros(0), np.zeros((0, 3)))
        smoothed = Trajectory2D(times, poses[:, 0], poses[:, 1], poses[:, 2])
        ids, xy, sightings = b.landmark_map()
        trees = TreeMap(ids, xy, b.landmark_covariances(ids), sightings)
        outcome = SlamOutcome(
            estimates, smoothed, trees, self._counters(), self.scans, seconds, partial,
            modes=modes, events=list(self.rig.events) if self.rig else [],
            graph_estimates=list(b.estimates),
        )  # fmt: skip
        gt = self.ground_truth()
        outcome.ground_truth, outcome.pairs, outcome.loops = gt, self.pairs, b.closed_loops()
        if self.truth.scene is not None:
            outcome.true_trees = self.truth.scene.landmark_xy
        if gt is not None and len(estimates) >= 2 and len(b.estimates) >= 2:
            outcome.metrics = slam_metrics(
                outcome, gt, self.truth.scene, b.associations, b.observed
            )
        return outcome

    def _counters(self) -> dict[str, int]:
        b = self.backend
        counters = counters_dict(b.counters, self.gnss.counters)
        if self.loops is not None:
            counters |= counters_dict(self.loops.counters)
        counters |= {"gyro_late": b.gyro.dropped, "odometer_late": b.odometer.dropped}
        counters["graph_failed"] = int(not self.graph_alive)
        return counters

    def ground_truth(self) -> Trajectory2D | None:
        if len(self.truth.poses) < 2:
            return None
        g = np.array([[p.t, p.x, p.y, p.yaw] for p in self.truth.poses])
        return Trajectory2D(g[:, 0], g[:, 1], g[:, 2], g[:, 3])


Progress = Callable[[int, int, str], None]


def run_slam(
    path: Path,
    out: Path,
    cfg: SlamConfig,
    progress: Progress | None = None,
    force: bool = False,
    sink: Sink | None = None,
) -> SlamOutcome:
    """The whole job; a Ctrl-C stops reading and writes what there is, marked partial.

    `sink` (a `viz.rerun_log` sink) receives what the run does, scan by scan.
    """
    reader = open_dataset(path)
    summary = reader.summary()
    check_sensors(summary, cfg.sensors)
    cfg = resolved(cfg, summary)
    total = radar_messages(summary)
    faults = summary.extra.get("faults") or []
    logger = SlamLogger(sink or NullSink(), faults)
    with atomic_output(out, force) as folder:
        run = SlamRun(cfg, summary)
        start, partial = time.perf_counter(), False
        try:
            for record in reader.records():
                keyframes = run.scans
                run.push(record)
                _log(logger, run, record, run.scans > keyframes)
                if progress and isinstance(record, PolarScan | PhaserSweep):
                    progress(run.radar_messages, total, _live_text(run))
            run.finish()
        except KeyboardInterrupt:
            partial = True
        logger.finish(run)
        outcome = run.outcome(time.perf_counter() - start, partial)
        write_outputs(folder, outcome, cfg, path)
    return outcome


def _log(logger: SlamLogger, run: SlamRun, record: object, new_keyframe: bool) -> None:
    if isinstance(record, PolarScan):
        logger.after_scan(run, record)
    elif isinstance(record, PhaserSweep) and new_keyframe:  # a stop of the phased-array radar
        logger.after_keyframe(run, run.last_scan_t)
    elif isinstance(record, GnssFix) and run.last_gnss is not None and run.last_gnss.t == record.t:
        logger.gnss(run.last_gnss.east, run.last_gnss.north, accepted=True)


def _live_text(run: SlamRun) -> str:
    rmse = run.live.rmse
    return "" if rmse is None else f"ATE {rmse:.2f} m"
