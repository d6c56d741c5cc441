"""The supervisor: which estimate the vehicle gets, the factor graph's or the EKF's.

Normal operation outputs the graph estimate and seeds the EKF with it, so that a handover does
not jump. When the graph's inputs degrade (the radar is not OK, or the graph failed or diverged
from the EKF), the EKF carries the pose; with neither radar nor GNSS healthy the EKF has only the
gyro and the wheels, which is dead reckoning. Once the radar is healthy again the EKF's pose and
covariance go back to the graph as a prior (`prior_for_graph`), then the graph takes over.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from fusion.ekf import FallbackEkf
from fusion.ekf import Sensor as EkfSensor
from fusion.health import HealthMonitor, HealthState, Stream
from radarslam.types import PoseEstimate

DIVERGENCE_GATE = 50.0  # Mahalanobis^2 (3 dof) between graph and EKF poses beyond which the graph
# is not trusted: far above chance, well below what a wrong data association does


GNSS_RECENT_S = 5.0  # an EKF without an accepted fix for this long is dead reckoning


class OutputMode(StrEnum):
    GRAPH = "GRAPH"
    EKF = "EKF"
    DEAD_RECKONING = "DEAD_RECKONING"


@dataclass
class SupervisedPose:
    pose: PoseEstimate
    mode: OutputMode


class Supervisor:
    def __init__(self, ekf: FallbackEkf, health: HealthMonitor):
        self.ekf = ekf
        self.health = health
        self.graph_failed = False
        self.mode = OutputMode.GRAPH
        self.handbacks = 0
        self._needs_prior = False

    def radar_ok(self) -> bool:
        return self.health.state(Stream.RADAR) is HealthState.OK

    def gnss_ok(self) -> bool:
        return self.health.state(Stream.GNSS) is HealthState.OK

    def on_graph_estimate(self, est: PoseEstimate) -> SupervisedPose:
        """A new keyframe estimate of the graph: output it, or the EKF's pose instead."""
        if self.radar_ok() and not self.graph_failed and not self._diverged(est):
            self.mode = OutputMode.GRAPH
            self.ekf.seed(est)
            return SupervisedPose(est, self.mode)
        return self.fallback(est.t)

    def fallback(self, t: float) -> SupervisedPose:
        """The EKF pose at time t (no graph estimate, or one that is not trusted)."""
        self.ekf.predict_to(max(t, self.ekf.t if self.ekf.t is not None else t))
        self.mode = OutputMode.EKF if self._gnss_feeds_ekf(t) else OutputMode.DEAD_RECKONING
        self._needs_prior = True
        return SupervisedPose(self.ekf.pose(), self.mode)

    def _gnss_feeds_ekf(self, t: float) -> bool:
        """The EKF still has an absolute reference: a GNSS fix it accepted recently."""
        history = self.ekf.stats[EkfSensor.GNSS].history
        recent = [r for r in history if r.accepted]
        return bool(recent) and t - recent[-1].t <= GNSS_RECENT_S

    def prior_for_graph(self, t: float) -> PoseEstimate | None:
        """Once the radar is back after a fallback: the EKF pose at keyframe time t to re-seed
        the graph with."""
        if not self._needs_prior or not self.radar_ok() or self.graph_failed:
            return None
        prior = self.ekf.pose_at(t)
        if prior is not None:
            self._needs_prior = False
            self.handbacks += 1
        return prior

    def _diverged(self, est: PoseEstimate) -> bool:
        """The graph's new pose is far off the EKF's prediction for the same time."""
        if self.ekf.t is None or self.mode is not OutputMode.GRAPH or est.t < self.ekf.t:
            return False
        self.ekf.predict_to(est.t)
        ekf = self.ekf.pose()
        d = np.array([est.x - ekf.x, est.y - ekf.y, math.remainder(est.yaw - ekf.yaw, math.tau)])
        cov = np.asarray(est.covariance) + ekf.covariance
        if not np.all(np.isfinite(cov)):
            return False
        return float(d @ np.linalg.solve(cov, d)) > DIVERGENCE_GATE
