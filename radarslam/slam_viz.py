"""What a SLAM run shows in Rerun: poses by mode, truth, GNSS, trees, the radar views, health.

`SlamLogger` is called once per radar scan with the run's state; with the do-nothing sink it
costs almost nothing (it asks `sink.wants_images` before making any image), so the pipeline never
branches on whether a viewer is attached. `SweepLogger` records one run of a dropout sweep.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

import numpy as np

from radarslam.landmarks import LandmarkViews
from radarslam.odometry import log_pair
from radarslam.types import PolarScan
from viz.rerun_log import Sink

HEALTH_CODES = {"ok": 0, "recovering": 1, "degraded": 2, "failed": 3}
MAP_EVERY = 10  # scans between redraws of the tree map
MAX_SCAN_BINS = 4_000_000  # cells per polar scan image: larger scans are logged every few scans
SWEEP_PERIOD = 0.25  # s of data time between the samples of a dropout-sweep recording


class SlamLogger:
    def __init__(self, sink: Sink, faults: Iterable[Mapping] = ()):
        self.sink = sink
        self.faults = fault_events(faults)  # a simulated bag's fault windows, as text events
        self.views = LandmarkViews(sink)
        self.poses_logged = 0
        self.events_logged = 0
        self.fixes_logged = 0
        self.loops_logged = 0

    def after_scan(self, run, scan: PolarScan) -> None:  # run: radarslam.slam.SlamRun
        self.after_keyframe(run, scan.t, scan)

    def after_keyframe(self, run, t: float, scan: PolarScan | None = None) -> None:
        """What keyframe `run.scans - 1` (at time t) changed; with its panoramic scan, if any."""
        k = run.scans - 1
        self._fault_events(k, until=t)
        self.sink.set_time(scan=k, sensor_time=t)
        self.poses(run)
        truth = run.truth.at(t)
        if truth is not None:
            self.sink.log_ground_truth(*truth)
        if scan is not None:
            self._radar(run, scan, k)
        self._trees(run)
        self._loops(run)
        self.health(run)
        self.sink.log_update_time(run.backend.graph.last_update_seconds)

    def _loops(self, run) -> None:
        """Each new loop factor as a line between its two keyframes' current estimates."""
        b = run.backend
        for loop in b.loops[self.loops_logged :]:
            a, c = b.graph.estimate_pose(loop.i), b.graph.estimate_pose(loop.j)
            self.sink.log_loop_closure(np.array(a[:2]), np.array(c[:2]))
        self.loops_logged = len(b.loops)

    def finish(self, run) -> None:
        """The poses the end of the run released (the post-processing lag)."""
        self.poses(run)
        self._fault_events(max(run.scans - 1, 0), until=math.inf)

    def _fault_events(self, k: int, until: float) -> None:
        while self.faults and self.faults[0][0] <= until:
            t, text, level = self.faults.pop(0)
            self.sink.set_time(scan=k, sensor_time=t)
            self.sink.log_event(text, level)

    def gnss(self, east: float, north: float, accepted: bool) -> None:
        self.sink.log_gnss(east, north, accepted)

    def poses(self, run) -> None:
        """The output poses not logged yet, coloured by mode, with their error to the truth."""
        poses, modes = run.output()
        for k in range(self.poses_logged, len(poses)):
            pose = poses[k]
            self.sink.log_pose(pose, modes[k] if modes else "GRAPH")
            truth = run.truth.at(pose.t)
            if truth is not None and not run.live.absolute:
                continue  # a local frame: the error series needs the alignment the metrics do
            if truth is not None:
                yaw = math.remainder(pose.yaw - truth[2], math.tau)
                self.sink.log_errors(float(np.hypot(pose.x - truth[0], pose.y - truth[1])), yaw)
        self.poses_logged = len(poses)

    def _radar(self, run, scan: PolarScan, k: int) -> None:
        """The polar scan, the pair's correlations and the PPI with this scan's trees."""
        size = scan.power.size if scan.power is not None else 0
        if size and k % max(1, size // MAX_SCAN_BINS + 1) == 0 and self.sink.wants_images(k):
            self.sink.log_polar_scan(scan)
        if run.odometry is not None:
            log_pair(self.sink, k, run.odometry, run.last_pair)
        trees = run.trees.last
        if trees is not None and trees.t == scan.t:  # landmarks are on
            self.views.ppi(k, scan, trees)

    def _trees(self, run) -> None:
        b = run.backend
        kf = b.observed.get(b.counters.keyframes - 1)
        if kf is not None and b.estimates:
            self.sink.log_observations(b.estimates[-1], kf)
        xy = b.recent_landmarks()
        if (run.scans - 1) % MAP_EVERY == 0 and len(xy):
            cov = np.repeat((b.p.landmark_sigma**2 * np.eye(2))[None], len(xy), axis=0)
            self.sink.log_tree_map(xy, cov)

    def health(self, run) -> None:
        """The EKF's latest NIS per sensor and the health transitions not logged yet."""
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


def fault_events(faults: Iterable[Mapping]) -> list[tuple[float, str, str]]:
    """(time, text, level) of the start and end of each fault window (as in a bag's
    scenario.yaml: kind, start, end and an optional value), in time order."""
    events = []
    for f in faults:
        value = f" value {f['value']:g}" if f.get("value") is not None else ""
        end = f.get("end")
        window = f"{f['start']:g}-{end:g} s" if end is not None else f"from {f['start']:g} s"
        events.append((float(f["start"]), f"fault {f['kind']} starts ({window}{value})", "WARN"))
        if end is not None:
            events.append((float(end), f"fault {f['kind']} ends", "INFO"))
    return sorted(events)


class SweepLogger:
    """One dropout-sweep run: the truth, the supervised output coloured by mode, every other
    estimator's track (`world/estimators/<name>`), health transitions, and the fault windows as
    text events at their times. Sampled every SWEEP_PERIOD of data time, so the recording goes on
    through a radar blackout."""

    def __init__(self, sink: Sink, title: str, faults: Iterable[Mapping]):
        self.sink = sink
        self.slam = SlamLogger(sink)
        self.title = title
        self.faults = fault_events(faults)
        self.next_t = -math.inf

    def due(self, now: float) -> bool:
        return math.isfinite(now) and now >= self.next_t

    def sample(self, run, tracks: Mapping[str, tuple[float, float]], supervised: bool) -> None:
        """Log the state at `run.now`; `tracks`: the other estimators' current positions."""
        if self.next_t == -math.inf:
            self._event(run, 0.0, self.title)
        self.next_t = run.now + SWEEP_PERIOD
        self._faults(run, until=run.now)
        self.sink.set_time(scan=max(run.scans - 1, 0), sensor_time=run.now)
        if supervised:
            self.slam.poses(run)
        truth = run.truth.at(run.now)
        if truth is not None:
            self.sink.log_ground_truth(*truth)
        for name, (x, y) in tracks.items():
            self.sink.log_track(name, x, y)
        self.slam.health(run)

    def finish(self, run, tracks: Mapping[str, tuple[float, float]], supervised: bool) -> None:
        """The last state, and the fault events the data ended before."""
        self.sample(run, tracks, supervised)
        self._faults(run, until=math.inf)

    def _faults(self, run, until: float) -> None:
        while self.faults and self.faults[0][0] <= until:
            t, text, level = self.faults.pop(0)
            self._event(run, t, text, level)

    def _event(self, run, t: float, text: str, level: str = "INFO") -> None:
        self.sink.set_time(scan=max(run.scans - 1, 0), sensor_time=t)
        self.sink.log_event(text, level)
