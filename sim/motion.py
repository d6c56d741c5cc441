"""Vehicle motion: the circle-arc unicycle of the K2Pi paper (eq. 6), sampled on a fine time grid.

Per step k of length dt the vehicle travels the chord D_k and turns by phi_k:
    x_(k+1) = x_k + D_k cos(psi_k + phi_k / 2 + beta_k),  psi_(k+1) = psi_k + phi_k
beta_k is an optional sideslip angle that decorrelates translation from rotation (zero without
slip).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MotionSegment:
    """Constant speed (m/s) and yaw rate (rad/s) for `duration` seconds."""

    duration: float
    speed: float
    yaw_rate: float = 0.0


@dataclass(frozen=True)
class MotionParams:
    dt: float = 0.01
    smoothing_s: float = 1.0  # box-filter width on speed and yaw rate: finite acceleration
    slip_sigma: float = 0.0  # rad, std of the sideslip angle; 0 disables slip
    slip_correlation_s: float = 2.0


@dataclass
class Trajectory:
    """Ground truth on a uniform grid; yaw is continuous (unwrapped)."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    yaw_rate: np.ndarray
    distance: np.ndarray

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def pose_at(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Interpolated (x, y, continuous yaw) at arbitrary times within the grid."""
        return (
            np.interp(t, self.t, self.x),
            np.interp(t, self.t, self.y),
            np.interp(t, self.t, self.yaw),
        )

    def speed_at(self, t: np.ndarray | float) -> np.ndarray:
        return np.interp(t, self.t, self.speed)

    def yaw_rate_at(self, t: np.ndarray | float) -> np.ndarray:
        return np.interp(t, self.t, self.yaw_rate)

    def xy(self) -> np.ndarray:
        return np.column_stack([self.x, self.y])


def sample_profile(segments: Sequence[MotionSegment], duration: float, dt: float):
    """Speed and yaw rate per step, cycling through the segments until `duration` is filled."""
    n = round(duration / dt)
    lengths = np.array([max(1, round(s.duration / dt)) for s in segments])
    reps = -(-n // int(lengths.sum()))
    speed = np.tile(np.repeat([s.speed for s in segments], lengths), reps)[:n]
    yaw_rate = np.tile(np.repeat([s.yaw_rate for s in segments], lengths), reps)[:n]
    return speed, yaw_rate


def _box_smooth(values: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return values
    padded = np.pad(values, (width // 2, width - 1 - width // 2), mode="edge")
    return np.convolve(padded, np.ones(width) / width, mode="valid")


def _slip_angles(n: int, params: MotionParams, rng: np.random.Generator) -> np.ndarray:
    """First-order Gauss-Markov sideslip with std slip_sigma."""
    if params.slip_sigma <= 0.0:
        return np.zeros(n)
    a = np.exp(-params.dt / params.slip_correlation_s)
    drive = rng.normal(0.0, params.slip_sigma * np.sqrt(1.0 - a * a), n)
    beta = np.empty(n)
    beta[0] = rng.normal(0.0, params.slip_sigma)
    for k in range(1, n):
        beta[k] = a * beta[k - 1] + drive[k]
    return beta


def integrate(
    speed: np.ndarray,
    yaw_rate: np.ndarray,
    params: MotionParams,
    rng: np.random.Generator,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Trajectory:
    """Integrate per-step speed and yaw rate with the circle-arc model."""
    width = max(1, round(params.smoothing_s / params.dt))
    speed = np.maximum(_box_smooth(speed, width), 0.0)
    yaw_rate = _box_smooth(yaw_rate, width)
    chord = speed * params.dt
    phi = yaw_rate * params.dt
    yaw = start[2] + np.concatenate([[0.0], np.cumsum(phi)])
    direction = yaw[:-1] + phi / 2.0 + _slip_angles(len(speed), params, rng)
    x = start[0] + np.concatenate([[0.0], np.cumsum(chord * np.cos(direction))])
    y = start[1] + np.concatenate([[0.0], np.cumsum(chord * np.sin(direction))])
    t = np.arange(len(speed) + 1) * params.dt
    # Grid-point rates: the step's value ahead of each sample (last sample repeats).
    return Trajectory(
        t=t,
        x=x,
        y=y,
        yaw=yaw,
        speed=np.append(speed, speed[-1]),
        yaw_rate=np.append(yaw_rate, yaw_rate[-1]),
        distance=np.concatenate([[0.0], np.cumsum(chord)]),
    )


def simulate_motion(
    segments: Sequence[MotionSegment],
    duration: float,
    params: MotionParams,
    rng: np.random.Generator,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Trajectory:
    speed, yaw_rate = sample_profile(segments, duration, params.dt)
    return integrate(speed, yaw_rate, params, rng, start)
