"""Motion sensors with configurable errors: gyro (yaw rate), wheel odometer and GNSS.

Every generator samples the ground-truth trajectory at its own rate, adds its error model and the
injected faults, and returns time-ordered records. Sample times are whole nanoseconds.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from radarslam.types import FixStatus, GnssFix, GroundTruthPose, GyroSample, OdometerSample
from sim.faults import Fault, FaultKind, active_mask, active_value
from sim.geodesy import Datum, enu_to_geodetic
from sim.motion import Trajectory

NS = 1_000_000_000


@dataclass(frozen=True)
class GyroParams:
    rate_hz: float = 100.0
    noise_sigma: float = 0.002  # rad/s white noise per sample
    bias_walk_sigma: float = 2e-5  # rad/s per sqrt(s), bias random walk
    initial_bias: float = 0.0
    scale_error: float = 0.0  # measured = (1 + scale) * true


@dataclass(frozen=True)
class OdometerParams:
    rate_hz: float = 50.0
    noise_sigma: float = 0.02  # m/s white noise on speed
    scale_error: float = 0.01
    slip_events_per_min: float = 0.5
    slip_duration_s: float = 1.5
    slip_ratio: float = 0.2  # measured / true - 1 during a random slip event


@dataclass(frozen=True)
class GnssParams:
    rate_hz: float = 5.0
    noise_sigma: float = 0.5  # m, horizontal per axis
    vertical_sigma: float = 1.0
    multipath_events_per_min: float = 0.3
    multipath_jump_m: tuple[float, float] = (10.0, 50.0)
    multipath_duration_s: float = 4.0
    outage_events_per_min: float = 0.0
    outage_duration_s: float = 20.0
    datum: Datum = field(default_factory=Datum)


def sample_times_ns(duration: float, rate_hz: float) -> np.ndarray:
    period = round(NS / rate_hz)
    return np.arange(0, round(duration * NS) + 1, period, dtype=np.int64)


def random_windows(
    rng, duration: float, per_min: float, length: float
) -> list[tuple[float, float]]:
    """Poisson-distributed event windows."""
    n = rng.poisson(per_min * duration / 60.0)
    starts = np.sort(rng.uniform(0.0, duration, n))
    return [(float(s), float(s) + length) for s in starts]


def _in_windows(t: np.ndarray, windows) -> np.ndarray:
    mask = np.zeros(t.shape, dtype=bool)
    for a, b in windows:
        mask |= (t >= a) & (t < b)
    return mask


def gyro(
    traj: Trajectory, p: GyroParams, faults: list[Fault], rng: np.random.Generator
) -> list[GyroSample]:
    t_ns = sample_times_ns(traj.duration, p.rate_hz)
    t = t_ns / NS
    dt = 1.0 / p.rate_hz
    bias = p.initial_bias + np.cumsum(rng.normal(0.0, p.bias_walk_sigma * np.sqrt(dt), len(t)))
    bias += active_value(faults, FaultKind.GYRO_BIAS_STEP, t)
    rate = (
        (1.0 + p.scale_error) * traj.yaw_rate_at(t) + bias + rng.normal(0.0, p.noise_sigma, len(t))
    )
    keep = ~active_mask(faults, FaultKind.GYRO_DROPOUT, t)
    return [
        GyroSample(float(ti), float(wi), p.noise_sigma)
        for ti, wi in zip(t[keep], rate[keep], strict=True)
    ]


def odometer(
    traj: Trajectory, p: OdometerParams, faults: list[Fault], rng: np.random.Generator
) -> list[OdometerSample]:
    t_ns = sample_times_ns(traj.duration, p.rate_hz)
    t = t_ns / NS
    slip = np.where(
        _in_windows(
            t, random_windows(rng, traj.duration, p.slip_events_per_min, p.slip_duration_s)
        ),
        p.slip_ratio,
        0.0,
    )
    slip += active_value(faults, FaultKind.ODOMETER_SLIP, t)
    speed = (1.0 + p.scale_error) * (1.0 + slip) * traj.speed_at(t) + rng.normal(
        0.0, p.noise_sigma, len(t)
    )
    distance = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]) * np.diff(t))])
    keep = ~active_mask(faults, FaultKind.ODOMETER_DROPOUT, t)
    return [
        OdometerSample(float(ti), float(di), float(vi), p.noise_sigma)
        for ti, di, vi in zip(t[keep], distance[keep], speed[keep], strict=True)
    ]


def gnss(
    traj: Trajectory, p: GnssParams, faults: list[Fault], rng: np.random.Generator
) -> list[GnssFix]:
    t = sample_times_ns(traj.duration, p.rate_hz) / NS
    x, y, _ = traj.pose_at(t)
    n = len(t)
    east = x + rng.normal(0.0, p.noise_sigma, n)
    north = y + rng.normal(0.0, p.noise_sigma, n)
    up = rng.normal(0.0, p.vertical_sigma, n)
    jump = _multipath_offsets(t, p, faults, rng)
    east, north = east + jump[:, 0], north + jump[:, 1]
    magnitude = np.hypot(jump[:, 0], jump[:, 1])
    outage = active_mask(faults, FaultKind.GNSS_OUTAGE, t) | _in_windows(
        t, random_windows(rng, traj.duration, p.outage_events_per_min, p.outage_duration_s)
    )
    lat, lon, alt = enu_to_geodetic(east, north, up, p.datum)
    fixes = []
    for i in range(n):
        if outage[i]:
            fixes.append(GnssFix(float(t[i]), np.nan, np.nan, np.nan, FixStatus.NO_FIX, (0.0,) * 9))
            continue
        # A receiver sees part of its multipath error: status drops and the covariance grows.
        sigma = max(p.noise_sigma, 0.3 * magnitude[i])
        status = FixStatus.FIX if magnitude[i] > 0 else FixStatus.SBAS_FIX
        cov = (
            sigma**2,
            0.0,
            0.0,
            0.0,
            sigma**2,
            0.0,
            0.0,
            0.0,
            (2 * sigma) ** 2 if magnitude[i] else p.vertical_sigma**2,
        )
        fixes.append(GnssFix(float(t[i]), float(lat[i]), float(lon[i]), float(alt[i]), status, cov))
    return fixes


def _multipath_offsets(t: np.ndarray, p: GnssParams, faults: list[Fault], rng) -> np.ndarray:
    """Constant horizontal jumps of tens of metres over random and injected windows."""
    offsets = np.zeros((len(t), 2))
    windows = [
        (a, b, rng.uniform(*p.multipath_jump_m))
        for a, b in random_windows(
            rng, float(t[-1]), p.multipath_events_per_min, p.multipath_duration_s
        )
    ]
    windows += [(f.start, f.end, f.value) for f in faults if f.kind is FaultKind.GNSS_MULTIPATH]
    for a, b, size in windows:
        angle = rng.uniform(0.0, 2 * np.pi)
        mask = (t >= a) & (t < b)
        offsets[mask] += size * np.array([np.cos(angle), np.sin(angle)])
    return offsets


def ground_truth(traj: Trajectory, rate_hz: float = 100.0) -> list[GroundTruthPose]:
    t = sample_times_ns(traj.duration, rate_hz) / NS
    x, y, yaw = traj.pose_at(t)
    v, w = traj.speed_at(t), traj.yaw_rate_at(t)
    wrapped = np.pi - np.mod(np.pi - yaw, 2 * np.pi)
    return [GroundTruthPose(*map(float, row)) for row in zip(t, x, y, wrapped, v, w, strict=True)]
