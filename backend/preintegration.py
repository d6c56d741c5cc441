"""Between-keyframe integration of the gyro yaw rate and the wheel odometer distance.

Both sensors are integrated as piecewise-linear signals through their samples, with the exact
sample timestamps (irregular spacing, interval ends between samples), so the result does not depend
on how many samples fall in the interval. Outside the samples the nearest value is held for at most
`max_gap_s`; a gap longer than that inside or at the ends of [t0, t1] raises `SampleGapError`
instead of being bridged silently.

Noise model (matches sim/sensors.py): every sample's rate (gyro yaw rate in rad/s, odometer speed
in m/s) carries independent white noise of standard deviation `sigma`. Both increments are linear
combinations sum_k c_k * rate_k of the samples (the trapezoid weights c_k, in seconds), hence

    var = sum_k (c_k * sigma_k)^2        (about sigma^2 * dt * T for a rate 1/dt over T seconds)

plus optional terms for what the white model leaves out: a gyro bias random walk (rad/s/sqrt(s)) and
an odometer scale error (relative). The simulator's odometer also has a 1 % scale error and wheel
slip, which dominate the white term; pass `scale_sigma` to account for them.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from typing import Generic, Protocol, TypeVar

import numpy as np

from radarslam.types import GyroSample, OdometerSample

DEFAULT_MAX_GAP_S = 0.1  # 10 missing gyro samples at 100 Hz, 5 odometer samples at 50 Hz
PATH_STEP_S = 0.05  # integration step of `wheel_path`
DEFAULT_BUFFER_S = 0.5  # how late a sample may arrive behind the newest one and still be used


class SampleGapError(ValueError):
    """The samples do not cover [t0, t1] without a gap longer than the allowed maximum."""

    def __init__(self, start: float, end: float, max_gap_s: float) -> None:
        super().__init__(f"no samples from t={start:.3f} to t={end:.3f} s (> {max_gap_s} s)")
        self.start, self.end = start, end


def trapezoid_weights(
    times: np.ndarray, t0: float, t1: float, max_gap_s: float = DEFAULT_MAX_GAP_S
) -> np.ndarray:
    """Weights c (seconds) with integral_t0^t1 f(t) dt = c @ f(times) for piecewise-linear f.

    `times` is strictly increasing; f is held constant beyond the first and last sample.
    """
    _check_coverage(times, t0, t1, max_gap_s)
    a, b = times[:-1], times[1:]
    lo, hi = np.clip(t0, a, b), np.clip(t1, a, b)
    length = b - a
    # Integral of the falling and rising halves of the hat functions over each clipped segment.
    rising = ((hi - a) ** 2 - (lo - a) ** 2) / (2.0 * length)
    falling = (hi - lo) - rising
    weights = np.zeros(len(times))
    weights[:-1] += falling
    weights[1:] += rising
    weights[0] += max(0.0, min(t1, times[0]) - t0)  # hold before the first sample
    weights[-1] += max(0.0, t1 - max(t0, times[-1]))  # hold after the last sample
    return weights


def _check_coverage(times: np.ndarray, t0: float, t1: float, max_gap_s: float) -> None:
    if t1 < t0:
        raise ValueError(f"interval end {t1} before its start {t0}")
    if len(times) == 0:
        raise SampleGapError(t0, t1, max_gap_s)
    if times[0] - t0 > max_gap_s:
        raise SampleGapError(t0, float(times[0]), max_gap_s)
    if t1 - times[-1] > max_gap_s:
        raise SampleGapError(float(times[-1]), t1, max_gap_s)
    gaps = np.diff(times)
    if np.any(gaps <= 0.0):
        raise ValueError("sample times must be strictly increasing")
    overlapping = (times[1:] > t0) & (times[:-1] < t1)
    too_long = np.flatnonzero(overlapping & (gaps > max_gap_s))
    if too_long.size:
        k = too_long[0]
        raise SampleGapError(float(times[k]), float(times[k + 1]), max_gap_s)


def integrate_yaw(
    samples: Sequence[GyroSample],
    t0: float,
    t1: float,
    bias: float = 0.0,
    bias_walk_sigma: float = 0.0,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> tuple[float, float]:
    """Yaw increment (rad) from t0 to t1 and its variance (rad^2).

    `samples` are time-ordered (a `StreamBuffer.window`); `bias` (rad/s) is subtracted from the
    rate. `bias_walk_sigma` adds the drift of an unmodelled bias random walk, sigma^2 T^3 / 3.
    """
    times = np.array([s.t for s in samples])
    weights = trapezoid_weights(times, t0, t1, max_gap_s)
    rates = np.array([s.yaw_rate for s in samples])
    sigmas = np.array([s.sigma for s in samples])
    duration = t1 - t0
    increment = float(weights @ rates) - bias * duration
    variance = float(np.sum((weights * sigmas) ** 2)) + bias_walk_sigma**2 * duration**3 / 3.0
    return increment, variance


def still_intervals(
    samples: Sequence[OdometerSample],
    min_duration: float,
    sigmas: float = 4.0,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> list[tuple[float, float]]:
    """(t0, t1) runs of consecutive odometer samples whose speed is within `sigmas` of its noise
    of zero, at least `min_duration` long and without a gap longer than `max_gap_s`."""
    times = np.array([s.t for s in samples])
    still = np.array([abs(s.speed) <= sigmas * s.sigma for s in samples], dtype=bool)
    # A segment ends at a moving sample (which is a segment of its own) or at a gap.
    breaks = ~still[1:] | ~still[:-1] | (np.diff(times) > max_gap_s)
    segments = np.split(np.arange(len(times)), np.flatnonzero(breaks) + 1)
    return [
        (float(times[g[0]]), float(times[g[-1]]))
        for g in segments
        if len(g) and still[g[0]] and times[g[-1]] - times[g[0]] >= min_duration
    ]


def distance_between(
    samples: Sequence[OdometerSample],
    t0: float,
    t1: float,
    scale_sigma: float = 0.0,
    max_gap_s: float = DEFAULT_MAX_GAP_S,
) -> tuple[float, float]:
    """Travelled distance (m) from t0 to t1 and its variance (m^2).

    The cumulative distance is interpolated linearly at t0 and t1 (and extrapolated with the speed
    for at most `max_gap_s` beyond the samples). `scale_sigma` is a relative error: it adds
    (scale_sigma * distance)^2.
    """
    times = np.array([s.t for s in samples])
    _check_coverage(times, t0, t1, max_gap_s)
    distance = _distance_at(samples, times, t1) - _distance_at(samples, times, t0)
    sigmas = np.array([s.sigma for s in samples])
    weights = _speed_weights(times, t0, t1)
    variance = float(np.sum((weights * sigmas) ** 2)) + (scale_sigma * distance) ** 2
    return distance, variance


def _distance_at(samples: Sequence[OdometerSample], times: np.ndarray, t: float) -> float:
    if t <= times[0]:
        return samples[0].distance - samples[0].speed * (times[0] - t)
    if t >= times[-1]:
        return samples[-1].distance + samples[-1].speed * (t - times[-1])
    distances = np.array([s.distance for s in samples])
    return float(np.interp(t, times, distances))


def _speed_weights(times: np.ndarray, t0: float, t1: float) -> np.ndarray:
    """Weights of the speed samples in the interpolated distance increment.

    The odometer's distance over a segment is the trapezoid (v_k + v_k+1) / 2 * dt_k; interpolating
    at t0 and t1 takes the overlapped fraction f_k of the segment, so sample k weighs
    (f_k-1 dt_k-1 + f_k dt_k) / 2. Extrapolated ends weigh fully on the end sample.
    """
    a, b = times[:-1], times[1:]
    overlap = np.maximum(0.0, np.minimum(t1, b) - np.maximum(t0, a))
    weights = np.zeros(len(times))
    weights[:-1] += 0.5 * overlap
    weights[1:] += 0.5 * overlap
    weights[0] += max(0.0, min(t1, times[0]) - t0)
    weights[-1] += max(0.0, t1 - max(t0, times[-1]))
    return weights


class Timed(Protocol):
    @property
    def t(self) -> float: ...


S = TypeVar("S", bound=Timed)


class StreamBuffer(Generic[S]):
    """Time-ordered samples of one sensor, tolerant of samples arriving up to `buffer_s` late.

    A sample older than `buffer_s` behind the newest one, or with the same time as a held one,
    is dropped and counted in `dropped`.
    """

    def __init__(self, buffer_s: float = DEFAULT_BUFFER_S) -> None:
        self.buffer_s = buffer_s
        self.dropped = 0
        self._samples: list[S] = []
        self._times: list[float] = []

    def __len__(self) -> int:
        return len(self._samples)

    @property
    def newest_t(self) -> float | None:
        return self._times[-1] if self._times else None

    def push(self, sample: S) -> bool:
        """Insert `sample` in time order; False if it was dropped."""
        newest = self.newest_t
        if newest is not None and sample.t < newest - self.buffer_s:
            self.dropped += 1
            return False
        k = bisect.bisect_left(self._times, sample.t)
        if k < len(self._times) and self._times[k] == sample.t:
            self.dropped += 1
            return False
        self._times.insert(k, sample.t)
        self._samples.insert(k, sample)
        return True

    def prune(self, before_t: float) -> None:
        """Discard samples older than `before_t`, keeping the last one at or before it."""
        k = bisect.bisect_right(self._times, before_t) - 1
        if k > 0:
            del self._times[:k], self._samples[:k]

    def window(self, t0: float, t1: float) -> list[S]:
        """The samples needed to integrate [t0, t1]: those inside plus one either side."""
        first = max(bisect.bisect_right(self._times, t0) - 1, 0)
        last = bisect.bisect_left(self._times, t1) + 1
        return self._samples[first:last]


def wheel_path(
    gyro: Sequence[GyroSample],
    odometer: Sequence[OdometerSample],
    t0: float,
    t1: float,
    bias: float = 0.0,
) -> np.ndarray:
    """Relative pose (dx, dy, dyaw) of t1 in the frame of t0, driven along the wheels' path.

    The heading follows the integrated yaw rate, the distance the interpolated odometer; unlike
    a single arc this holds for any path (a straight drive, then a U-turn).
    """
    steps = np.linspace(t0, t1, max(2, int(np.ceil((t1 - t0) / PATH_STEP_S)) + 1))
    g_t = np.array([s.t for s in gyro])
    rate = np.interp(steps, g_t, np.array([s.yaw_rate for s in gyro])) - bias
    o_t = np.array([s.t for s in odometer])
    dist = np.interp(steps, o_t, np.array([s.distance for s in odometer]))
    dt = np.diff(steps)
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * dt)])
    mid = 0.5 * (yaw[1:] + yaw[:-1])
    ds = np.diff(dist)
    return np.array([np.sum(ds * np.cos(mid)), np.sum(ds * np.sin(mid)), yaw[-1]])
