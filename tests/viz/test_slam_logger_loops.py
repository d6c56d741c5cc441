"""The SLAM logger draws each loop factor once, between its keyframes' current estimates."""

from types import SimpleNamespace

import numpy as np

from backend.slam import LoopConstraint
from radarslam.slam_viz import SlamLogger
from viz.rerun_log import NullSink


class LoopSink(NullSink):
    def __init__(self):
        self.lines = []

    def log_loop_closure(self, a_xy, b_xy):
        self.lines.append((tuple(a_xy), tuple(b_xy)))


def test_each_loop_is_logged_once():
    poses = {0: (0.0, 0.0, 0.0), 7: (1.0, 4.5, 3.1), 9: (2.0, 4.4, 3.1)}
    graph = SimpleNamespace(estimate_pose=lambda i: poses[i])
    backend = SimpleNamespace(graph=graph, loops=[LoopConstraint(0, 7, (1, 4.5, 3.1), np.eye(3))])
    run = SimpleNamespace(backend=backend)
    sink = LoopSink()
    logger = SlamLogger(sink)
    logger._loops(run)
    logger._loops(run)
    backend.loops.append(LoopConstraint(0, 9, (2, 4.4, 3.1), np.eye(3)))
    logger._loops(run)
    assert sink.lines == [((0.0, 0.0), (1.0, 4.5)), ((0.0, 0.0), (2.0, 4.4))]


class TimeSink(NullSink):
    def __init__(self):
        self.times = []

    def set_time(self, scan, sensor_time, wall=None):
        self.times.append((scan, sensor_time))


def test_real_recordings_also_get_the_wall_timeline(tmp_path):
    from rerun.chunk import RrdReader

    from viz.rerun_log import make_sink

    timelines = {}
    for name, t in (("real", 1.7e9), ("simulated", 12.5)):
        path = tmp_path / f"{name}.rrd"
        with make_sink(path) as sink:
            sink.set_time(0, t)
            sink.log_ground_truth(0.0, 0.0, 0.0)
        chunks = RrdReader(path).store().stream().to_chunks()
        timelines[name] = {n for c in chunks for n in c.timeline_names}
    assert "wall" in timelines["real"] and "wall" not in timelines["simulated"]


class EventSink(TimeSink):
    def __init__(self):
        super().__init__()
        self.events = []

    def log_event(self, text, level="INFO"):
        self.events.append((self.times[-1][1], text, level))


def test_fault_windows_become_text_events_as_the_run_passes_them(monkeypatch):
    for name in ("poses", "_radar", "_trees", "_loops", "health"):
        monkeypatch.setattr(SlamLogger, name, lambda self, *args: None)
    graph = SimpleNamespace(last_update_seconds=0.0)
    run = SimpleNamespace(
        scans=1, truth=SimpleNamespace(at=lambda t: None), backend=SimpleNamespace(graph=graph)
    )
    sink = EventSink()
    logger = SlamLogger(sink, faults=[{"kind": "radar_blackout", "start": 3.0, "end": 8.0}])
    logger.after_scan(run, SimpleNamespace(t=2.0))
    assert sink.events == []
    logger.after_scan(run, SimpleNamespace(t=5.0))
    assert len(sink.events) == 1 and sink.events[0][0] == 3.0 and sink.events[0][2] == "WARN"
    assert "radar_blackout starts" in sink.events[0][1]
    logger.finish(run)
    assert sink.events[-1][:2] == (8.0, "fault radar_blackout ends")
