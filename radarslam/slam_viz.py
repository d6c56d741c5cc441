"""What a SLAM run shows in Rerun: poses by mode, truth, GNSS, trees, the radar scan, health.

`SlamLogger` is called once per radar scan with the run's state; with the do-nothing sink it
costs almost nothing, so the pipeline never branches on whether a viewer is attached.
"""

from __future__ import annotations

import math

import numpy as np

from radarslam.types import PolarScan
from viz.rerun_log import Sink

HEALTH_CODES = {"ok": 0, "recovering": 1, "degraded": 2, "failed": 3}
MAP_EVERY = 10  # scans between redraws of the tree map
MAX_SCAN_BINS = 4_000_000  # cells per polar scan image: larger scans are logged every few scans


class SlamLogger:
    def __init__(self, sink: Sink):
        self.sink = sink
        self.poses_logged = 0
        self.events_logged = 0
        self.fixes_logged = 0

    def after_scan(self, run, scan: PolarScan) -> None:  # run: radarslam.slam.SlamRun
        self.sink.set_time(scan=run.scans - 1, sensor_time=scan.t)
        self._poses(run)
        truth = run.truth.at(scan.t)
        if truth is not None:
            self.sink.log_ground_truth(*truth)
        self._scan_image(run, scan)
        self._trees(run)
        self._health(run)
        self.sink.log_update_time(run.backend.graph.last_update_seconds)

    def finish(self, run) -> None:
        """The poses the end of the run released (the post-processing lag)."""
        self._poses(run)

    def gnss(self, east: float, north: float, accepted: bool) -> None:
        self.sink.log_gnss(east, north, accepted)

    def _poses(self, run) -> None:
        poses, modes = run.output()
        for k in range(self.poses_logged, len(poses)):
            pose = poses[k]
            self.sink.log_pose(pose, modes[k] if modes else "GRAPH")
            truth = run.truth.at(pose.t)
            if truth is not None and not run.live.absolute:
                continue  # a local frame: the error series needs the alignment the metrics do
            if truth is not None:
                yaw = math.degrees(math.remainder(pose.yaw - truth[2], math.tau))
                self.sink.log_errors(float(np.hypot(pose.x - truth[0], pose.y - truth[1])), yaw)
        self.poses_logged = len(poses)

    def _scan_image(self, run, scan: PolarScan) -> None:
        size = scan.power.size if scan.power is not None else 0
        if size and (run.scans - 1) % max(1, size // MAX_SCAN_BINS + 1) == 0:
            self.sink.log_polar_scan(scan)

    def _trees(self, run) -> None:
        b = run.backend
        kf = b.observed.get(b.counters.keyframes - 1)
        if kf is not None and b.estimates:
            self.sink.log_observations(b.estimates[-1], kf)
        xy = b.recent_landmarks()
        if (run.scans - 1) % MAP_EVERY == 0 and len(xy):
            cov = np.repeat((b.p.landmark_sigma**2 * np.eye(2))[None], len(xy), axis=0)
            self.sink.log_tree_map(xy, cov)

    def _health(self, run) -> None:
        if run.rig is None:
            return
        for sensor, stats in run.rig.ekf.stats.items():
            if stats.history and math.isfinite(stats.history[-1].nis):
                self.sink.log_nis(str(sensor), float(stats.history[-1].nis))
        events = run.rig.events
        for e in events[self.events_logged :]:
            level = "WARN" if str(e.new_state) in ("degraded", "failed") else "INFO"
            self.sink.log_event(f"{e.sensor}: {e.old_state} -> {e.new_state} ({e.reason})", level)
            self.sink.log_health(str(e.sensor), HEALTH_CODES.get(str(e.new_state), -1))
        self.events_logged = len(events)
