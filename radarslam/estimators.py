"""The estimators a dropout sweep compares, all run in one pass over a simulated bag.

- `supervised`: the SLAM output (graph, with the EKF carrying the pose when inputs degrade);
- `graph`: the factor graph alone; while it makes no keyframes (radar silent) its last pose holds;
- `ekf`: the EKF alone, on gyro, odometer, GNSS and radar odometry;
- `radar_odometry`: the radar front-end's relative poses chained (constant velocity when a pair
  fails);
- `dead_reckoning`: gyro yaw rate and wheel speed integrated.

Every estimator is sampled at the supervised output times. Estimators that live in a local frame
(EKF, radar odometry, dead reckoning, and the graph when GNSS never anchored it) start from the
true first pose, so that their errors are in the truth frame too.

The EKF's consistency is the share of its recorded poses whose NEES against the truth lies inside
the two-sided 95 % chi-square interval (3 dof): a consistent filter has about 95 %.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.stats import chi2

from fusion.ekf import FallbackEkf, pose_nees
from radarslam.config import SlamConfig
from radarslam.datasets import open_dataset
from radarslam.slam import SlamRun
from radarslam.trajectory import Trajectory2D, interpolate
from radarslam.types import (
    GnssFix,
    GnssPosition,
    GroundTruthPose,
    GyroSample,
    OdometerSample,
    PolarScan,
    PoseEstimate,
    compose,
)

ESTIMATORS = ("supervised", "graph", "ekf", "radar_odometry", "dead_reckoning")
EKF_START_SIGMAS = (1.0, 1.0, 0.05)  # m, m, rad around the true first pose
RECORD_PERIOD = 0.05  # s between recorded poses of the side estimators
NEES_BOUNDS = tuple(float(b) for b in chi2.ppf([0.025, 0.975], 3))  # 95 %, (x, y, yaw)


@dataclass
class EstimatorRun:
    estimator: str
    t: np.ndarray  # [n] output pose times (s)
    error: np.ndarray  # [n] position error vs ground truth (m), in the truth frame
    modes: list[str]  # [n] GRAPH / EKF / DEAD_RECKONING per output pose ("" if n/a)
    events: list[tuple[float, str, str, str, str]]  # health transitions
    nees_in_bounds: float | None = None  # EKF only: share of poses with a consistent NEES


@dataclass
class LocalTracks:
    """The estimators that run beside the SLAM pass, each sampled on request."""

    start: GroundTruthPose | None = None
    ekf: FallbackEkf = field(default_factory=FallbackEkf)
    dead: np.ndarray = field(default_factory=lambda: np.zeros(3))
    dead_t: float | None = None
    speed: float = 0.0
    yaw_rate: float = 0.0
    radar: np.ndarray = field(default_factory=lambda: np.zeros(3))
    radar_step: np.ndarray = field(default_factory=lambda: np.zeros(3))
    samples: dict[str, list[tuple[float, float, float]]] = field(default_factory=dict)
    ekf_poses: list[PoseEstimate] = field(default_factory=list)
    last_record: float | None = None

    def begin(self, truth: GroundTruthPose) -> None:
        self.start = truth
        pose = np.array([truth.x, truth.y, truth.yaw])
        self.dead, self.radar = pose.copy(), pose.copy()
        self.dead_t = truth.t
        cov = np.diag(np.square([*EKF_START_SIGMAS, 1.0, 0.1, 0.01]))
        self.ekf.reset(truth.t, np.array([*pose, 0.0, 0.0, 0.0]), cov)

    def feed(self, record: object, enu: tuple[float, float, np.ndarray] | None) -> None:
        if self.start is None:
            return
        if isinstance(record, GyroSample):
            self._integrate(record.t)
            self.yaw_rate = record.yaw_rate
            self.ekf.process_gyro(record)
        elif isinstance(record, OdometerSample):
            self._integrate(record.t)
            self.speed = record.speed
            self.ekf.process_odometer(record)
        elif isinstance(record, GnssFix) and enu is not None:
            self.ekf.process_gnss(GnssPosition(record.t, enu[0], enu[1], enu[2]))

    def radar_pair(self, t: float, rel) -> None:
        if self.start is None:
            return
        if rel is not None and rel.valid:
            self.radar_step = np.array([rel.dx, rel.dy, rel.dyaw])
            if self.ekf.has_clone:
                self.ekf.update_relative(rel)
            else:
                self.ekf.clone(t)
        else:
            self.ekf.clone(t)
        self.radar = compose(self.radar, self.radar_step)

    def _integrate(self, t: float) -> None:
        if self.dead_t is None or t <= self.dead_t:
            return
        dt = t - self.dead_t
        yaw = self.dead[2] + 0.5 * self.yaw_rate * dt
        self.dead = self.dead + np.array(
            [self.speed * dt * math.cos(yaw), self.speed * dt * math.sin(yaw), self.yaw_rate * dt]
        )
        self.dead_t = t

    def record(self, now: float) -> None:
        """Keep each estimator's pose every RECORD_PERIOD of data time (sampled at the end)."""
        if self.start is None or (
            self.last_record is not None and now < self.last_record + RECORD_PERIOD
        ):
            return
        self.last_record = now
        ekf = self.ekf.pose()
        self.ekf_poses.append(ekf)
        for name, (x, y) in (
            ("ekf", (ekf.x, ekf.y)),
            ("radar_odometry", self.radar[:2]),
            ("dead_reckoning", self.dead[:2]),
        ):
            self.samples.setdefault(name, []).append((now, float(x), float(y)))

    def at(self, name: str, t: np.ndarray) -> np.ndarray:
        """[n, 3] (t, x, y) of estimator `name` at times t, interpolated from its record."""
        rows = np.array(self.samples.get(name, [(0.0, np.nan, np.nan)]))
        return np.column_stack(
            [t, np.interp(t, rows[:, 0], rows[:, 1]), np.interp(t, rows[:, 0], rows[:, 2])]
        )


class PassObserver(Protocol):
    """Looks on during `run_estimators`' pass, e.g. to write a Rerun recording."""

    def after(self, run: SlamRun, local: LocalTracks) -> None: ...

    def finished(self, run: SlamRun, local: LocalTracks) -> None: ...


def run_estimators(
    bag: Path, estimators: Sequence[str], observer: PassObserver | None = None
) -> dict[str, EstimatorRun]:
    """One pass over `bag` for every estimator asked for (see the module docstring)."""
    reader = open_dataset(bag)
    run = SlamRun(SlamConfig(), reader.summary())
    local = LocalTracks()
    for record in reader.records():
        if isinstance(record, GroundTruthPose) and local.start is None:
            local.begin(record)
        run.push(record)
        _feed_local(run, local, record)
        local.record(run.now)
        if observer is not None:
            observer.after(run, local)
    run.finish()
    if observer is not None:
        observer.finished(run, local)
    return _errors(run, local, estimators)


def _feed_local(run: SlamRun, local: LocalTracks, record: object) -> None:
    enu = None
    if isinstance(record, GnssFix) and run.last_gnss is not None and run.last_gnss.t == record.t:
        position = run.last_gnss
        enu = (position.east, position.north, position.covariance)
    local.feed(record, enu)
    if isinstance(record, PolarScan):
        local.radar_pair(record.t, run.last_pair)


def _errors(run: SlamRun, local: LocalTracks, estimators: Sequence[str]) -> dict[str, EstimatorRun]:
    gt = run.ground_truth()
    assert gt is not None and run.rig is not None and local.start is not None
    outputs = run.rig.outputs
    t = np.array([o.pose.t for o in outputs])
    modes = [o.mode.value for o in outputs]
    events = [
        (e.t, str(e.sensor), str(e.old_state), str(e.new_state), e.reason) for e in run.rig.events
    ]
    frame = None if run.backend.p.use_gnss else local.start
    tracks = {
        "supervised": np.array([[o.pose.t, o.pose.x, o.pose.y] for o in outputs]),
        "graph": _held(run, t),
        **{name: local.at(name, t) for name in ("ekf", "radar_odometry", "dead_reckoning")},
    }
    result = {}
    for name in estimators:
        xy = tracks[name]
        moved = frame is not None and name in ("supervised", "graph")
        err = _error(gt, xy, local.start if moved else None)
        result[name] = EstimatorRun(
            name, t, err, modes if name == "supervised" else [""] * len(t), events
        )
    if "ekf" in result:
        result["ekf"].nees_in_bounds = nees_in_bounds(local.ekf_poses, gt)
    return result


def nees_in_bounds(poses: Sequence[PoseEstimate], gt: Trajectory2D) -> float | None:
    """Share of `poses` (within the truth's span) whose NEES is inside NEES_BOUNDS."""
    inside = [p for p in poses if gt.t[0] <= p.t <= gt.t[-1]]
    if not inside:
        return None
    truth = interpolate(gt, np.array([p.t for p in inside]))
    rows = zip(inside, truth.x, truth.y, truth.yaw, strict=True)
    nees = np.array([pose_nees(p, (x, y, yaw)) for p, x, y, yaw in rows])
    return float(np.mean((nees >= NEES_BOUNDS[0]) & (nees <= NEES_BOUNDS[1])))


def _held(run: SlamRun, t: np.ndarray) -> np.ndarray:
    """The graph's own estimates, holding the last one until the next keyframe."""
    est = run.backend.estimates
    times = np.array([e.t for e in est])
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(est) - 1)
    return np.array([[ti, est[i].x, est[i].y] for ti, i in zip(t, k, strict=True)])


def _error(gt: Trajectory2D, xy: np.ndarray, start: GroundTruthPose | None) -> np.ndarray:
    """Position error at each sample; `start` moves a frame anchored at the origin onto it."""
    x, y = xy[:, 1], xy[:, 2]
    if start is not None:
        c, s = math.cos(start.yaw), math.sin(start.yaw)
        x, y = start.x + c * x - s * y, start.y + s * x + c * y
    truth = interpolate(gt, np.clip(xy[:, 0], gt.t[0], gt.t[-1]))
    return np.hypot(x - truth.x, y - truth.y)
