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
