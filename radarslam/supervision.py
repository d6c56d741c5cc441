"""Wires the EKF, the health monitor and the supervisor around the factor graph's output.

Every sensor sample goes to the EKF and the health monitor (the EKF's innovations feed the
monitor's NIS windows); every graph estimate goes through the supervisor, which decides the
output pose. While the radar is silent the graph makes no keyframes, so the supervisor still
outputs the EKF pose at the radar's usual scan times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fusion.ekf import EkfParams, FallbackEkf
from fusion.ekf import Sensor as EkfSensor
from fusion.health import HealthEvent, HealthMonitor, Stream
from fusion.supervisor import SupervisedPose, Supervisor
from radarslam.types import (
    GnssFix,
    GnssPosition,
    GyroSample,
    OdometerSample,
    PoseEstimate,
    RelativePose,
)

EKF_LAG_S = 6.0  # s of own motion the EKF keeps to place late estimates
EKF_BLOCK_S = 0.1  # gyro and wheel rates reach the EKF as 0.1 s means
SILENT_SCANS = 1.5  # scan periods without a keyframe before the supervisor outputs on its own
HEALTH_STREAM = {
    EkfSensor.GYRO: Stream.GYRO,
    EkfSensor.ODOMETER: Stream.ODOMETER,
    EkfSensor.GNSS: Stream.GNSS,
    EkfSensor.RADAR: Stream.RADAR_ODOMETRY,
}


@dataclass
class SupervisionRig:
    # The graph's estimates arrive up to the post-processing lag late: the EKF keeps that long.
    ekf: FallbackEkf = field(default_factory=lambda: FallbackEkf(EkfParams(max_lag=EKF_LAG_S)))
    health: HealthMonitor = field(default_factory=HealthMonitor)
    outputs: list[SupervisedPose] = field(default_factory=list)
    scan_period: float | None = None
    _last_scan: float | None = None

    def __post_init__(self) -> None:
        self.supervisor = Supervisor(self.ekf, self.health)
        self._gyro = RateBlock("yaw_rate")
        self._wheels = RateBlock("speed")

    @property
    def events(self) -> list[HealthEvent]:
        return self.health.events

    def gyro(self, sample: GyroSample) -> None:
        self.health.observe_gyro(sample)
        block = self._gyro.add(sample)
        if block is not None and self.ekf.t is not None:
            self.ekf.process_gyro(GyroSample(block[0], block[1], block[2]))
            self._report(EkfSensor.GYRO, block[0])

    def odometer(self, sample: OdometerSample) -> None:
        self.health.observe_odometer(sample)
        block = self._wheels.add(sample)
        if block is not None and self.ekf.t is not None:
            self.ekf.process_odometer(OdometerSample(block[0], sample.distance, block[1], block[2]))
            self._report(EkfSensor.ODOMETER, block[0])

    def gnss(self, fix: GnssFix, east_north_cov: tuple[float, float, object] | None) -> None:
        self.health.observe_gnss(fix)
        if self.ekf.t is not None and east_north_cov is not None:
            east, north, cov = east_north_cov
            self.ekf.process_gnss(GnssPosition(fix.t, east, north, cov))  # type: ignore[arg-type]
            self._report(EkfSensor.GNSS, fix.t)

    def scan(self, t: float, rel: RelativePose | None, arrival: float | None = None) -> None:
        """A scan at time t; its silence is judged from when it `arrival`ed (a revolution is
        published when it ends, half a revolution after its mean time)."""
        self.health.observe_scan(t if arrival is None else max(t, arrival))
        if self._last_scan is not None and self.scan_period is None:
            self.scan_period = t - self._last_scan
        self._last_scan = t
        if rel is not None:
            self.health.observe_radar_odometry(rel)
        if self.ekf.t is None:
            return
        if rel is not None and rel.valid and self.ekf.has_clone:
            self.ekf.update_relative(rel)
            self._report(EkfSensor.RADAR, t)
        else:
            self.ekf.clone(t)

    def graph(self, estimates: list[PoseEstimate]) -> None:
        for est in estimates:
            out = self.supervisor.on_graph_estimate(est)
            if not self.outputs or out.pose.t > self.outputs[-1].pose.t:
                self.outputs.append(out)  # an EKF pose already given for this time is not repeated

    def tick(self, now: float) -> None:
        """Judge silent sensors; while the radar is silent, output the EKF pose per scan period."""
        self.health.tick(now)
        period, last_scan = self.scan_period, self._last_scan
        if period is None or last_scan is None or not self.outputs or self.ekf.t is None:
            return
        # Keyframes come out up to a revolution after their time: silence is judged from the
        # last scan, then the EKF pose goes out once per scan period.
        silent = now - last_scan > SILENT_SCANS * period
        while silent and now >= self.outputs[-1].pose.t + period:
            self.outputs.append(self.supervisor.fallback(self.outputs[-1].pose.t + period))

    def graph_failed(self) -> None:
        self.supervisor.graph_failed = True

    def prior_for_graph(self, t: float) -> PoseEstimate | None:
        return self.supervisor.prior_for_graph(t)

    def _report(self, sensor: EkfSensor, t: float) -> None:
        """The innovation of the update just made (accepted or gated out) to the monitor."""
        history = self.ekf.stats[sensor].history
        if history and history[-1].t == t and math.isfinite(history[-1].nis):
            record = history[-1]
            self.health.report_nis(HEALTH_STREAM[sensor], t, float(record.nis), int(record.dof))


class RateBlock:
    """Averages a rate over EKF_BLOCK_S: the EKF gets a tenth of the samples, with the noise of
    their mean (sigma / sqrt(n)), which is what costs the time at 100 Hz."""

    def __init__(self, field: str):
        self.field = field
        self.values: list[float] = []
        self.sigmas: list[float] = []
        self.start: float | None = None

    def add(self, sample) -> tuple[float, float, float] | None:
        """(t, mean rate, sigma of the mean) when a block is complete."""
        self.start = sample.t if self.start is None else self.start
        self.values.append(float(getattr(sample, self.field)))
        self.sigmas.append(float(sample.sigma))
        if sample.t - self.start < EKF_BLOCK_S:
            return None
        # np.mean's own sum and division, without its per-call overhead (same values).
        n = len(self.values)
        mean_square = float(np.add.reduce(np.square(np.array(self.sigmas)))) / n
        block = (
            sample.t,
            float(np.add.reduce(np.array(self.values))) / n,
            math.sqrt(mean_square / n),
        )
        self.values, self.sigmas, self.start = [], [], None
        return block
