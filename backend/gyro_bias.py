"""The gyro bias, tracked against the radar's yaw, and bias steps found by their consistency.

Each radar pair compares two yaw increments over the same interval: the gyro's, which carries
the bias times the interval, and the radar's, which does not. A scalar Kalman filter with a random
walk follows the bias from those differences. A difference beyond the chi-square gate is not
used; `step_run` gated differences in a row that imply the same bias rate (within 3 sigma of
their mean) are a bias step, not radar outliers. Then the filter restarts from a wide bias
variance and takes those differences in, so the step is followed at once.

Radar outliers (a U-turn the front-end misjudges) are erratic, so they do not pass the
consistency test, and the gyro keeps its weight exactly when the radar is wrong; a robust gyro
kernel would discount it then.

Where the wheels stand still the yaw increment is zero (unless the vehicle turns on the spot,
which the gate rejects): `observe_still` takes the gyro's increment there as the bias. Without
it, the phased-array radar's keyframes, 30 s apart at its stops, had a gyro yaw sigma of 8.5
degrees (the switch-on bias sigma times 30 s), which let its few trees turn the path.

Since the bias follows the radar, the compensated gyro's yaw over a long chain of keyframes is
the radar's again: `chain_variance` is what the graph's gyro factors add for the bias error they
share, so that the radar's long-term yaw is not counted twice.

The pipeline feeds pairs as they arrive, ahead of the post-processing lag, so the keyframes of a
step's first pairs are already compensated with the new bias when they enter the graph.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.stats import chi2


@dataclass(frozen=True)
class GyroBiasParams:
    initial_sigma: float = 5e-3  # rad/s: an uncalibrated MEMS gyro at switch-on
    walk_sigma: float = 5e-5  # rad/s per sqrt(s): slow drift (in-run bias stability)
    gate_probability: float = 0.999  # differences beyond chi2.ppf(p, 1) are not used
    step_run: int = 3  # gated differences in a row that show a step
    step_sigma: float = 0.05  # rad/s: how far a bias may have stepped


@dataclass(frozen=True)
class BiasCheck:
    """One radar-gyro comparison: its NIS against the bias so far, and a step if one was found."""

    t: float
    nis: float
    step: float | None  # rad/s, the bias change a step made

    @property
    def detail(self) -> str | None:
        """Health evidence: a description of the step, or None when the gyro agrees."""
        if self.step is None:
            return None
        return f"bias step of {self.step:+.4f} rad/s against the radar yaw"


@dataclass(frozen=True)
class _Difference:
    t0: float
    t1: float
    value: float  # rad: gyro yaw increment minus radar yaw increment
    variance: float  # rad^2: of gyro and radar together

    @property
    def dt(self) -> float:
        return self.t1 - self.t0


class GyroBiasTracker:
    def __init__(self, params: GyroBiasParams | None = None) -> None:
        self.p = params or GyroBiasParams()
        self.bias = 0.0
        self.variance = self.p.initial_sigma**2
        self.steps = 0
        self._t: float | None = None
        self._gate = float(chi2.ppf(self.p.gate_probability, 1))
        self._gated: deque[_Difference] = deque(maxlen=self.p.step_run)
        # Bias segments: a step's onset starts a new one, and older intervals keep the old bias.
        self._onsets: list[float] = []
        self._before: list[float] = []

    @property
    def observed_until(self) -> float:
        """The end of the latest interval taken in; `observe_still` ignores any before it."""
        return -math.inf if self._t is None else self._t

    def bias_at(self, t: float) -> float:
        """The bias for a yaw interval ending at t: the current one unless a later step began."""
        k = bisect.bisect_left(self._onsets, t)
        return self._before[k] if k < len(self._onsets) else self.bias

    def compensate(self, t0: float, t1: float, dyaw: float, variance: float) -> tuple[float, float]:
        """A gyro yaw increment with the bias removed, and its variance with the bias's added."""
        dt = t1 - t0
        return dyaw - self.bias_at(t1) * dt, variance + self.variance * dt * dt

    def chain_variance(self, dt: float) -> float:
        """What the bias adds, beyond `compensate`'s, to a yaw increment dt long that is one
        link of a chain (the graph's gyro factors between keyframes).

        The tracked bias's error is shared by the links it spans: it decorrelates over
        tau = P / q (P its variance, q the walk's; the tracker's time constant at steady state),
        so a chain's yaw variance grows by 2 P tau per second, not by P dt^2 per link (16x more
        over 100 s at 4 Hz: tests/backend/test_gyro_bias.py). Counted per link, the Navtech's
        graph held its heading too tightly: the 0.1 mrad/s the bias lagged became half a degree
        of heading that the GNSS fixes could not pull back for minutes.
        """
        tau = self.variance / self.p.walk_sigma**2
        return max(0.0, 2.0 * tau - dt) * self.variance * dt

    def observe(
        self, t0: float, t1: float, gyro: tuple[float, float], radar: tuple[float, float]
    ) -> BiasCheck | None:
        """Gyro and radar yaw increments (value, variance) over [t0, t1]."""
        d = self._difference(t0, t1, gyro[0] - radar[0], gyro[1] + radar[1])
        if d is None:
            return None
        nis = self._nis(d)
        if nis <= self._gate:
            self._gated.clear()
            self._update(d)
            return BiasCheck(t1, nis, None)
        self._gated.append(d)
        if len(self._gated) == self.p.step_run and self._consistent():
            return BiasCheck(t1, nis, self._restart())
        return BiasCheck(t1, nis, None)

    def observe_still(self, t0: float, t1: float, gyro: tuple[float, float]) -> bool:
        """A gyro yaw increment (value, variance) over [t0, t1] while the wheels stood still:
        unless the vehicle turned on the spot, it is the bias times the interval. Gated as in
        `observe`, but never part of a step: a skid-steered vehicle turning on the spot has still
        wheels too. An interval ending before the last one observed is ignored (with the radar
        running, its pairs came first). Returns whether the bias took it."""
        d = self._difference(t0, t1, *gyro)
        if d is None or self._nis(d) > self._gate:
            return False
        self._update(d)
        return True

    def _difference(
        self, t0: float, t1: float, value: float, variance: float
    ) -> _Difference | None:
        """The difference over [t0, t1], with the bias predicted to t1; None for an empty
        interval or one ending before the last observed."""
        if t1 <= t0 or t1 <= self.observed_until:
            return None
        self._predict(t1)
        return _Difference(t0, t1, value, variance)

    def _nis(self, d: _Difference) -> float:
        innovation, s = self._innovation(d)
        return innovation * innovation / s

    def _predict(self, t: float) -> None:
        if self._t is not None:
            self.variance += self.p.walk_sigma**2 * (t - self._t)
        self._t = t

    def _innovation(self, d: _Difference) -> tuple[float, float]:
        return d.value - self.bias * d.dt, self.variance * d.dt**2 + d.variance

    def _update(self, d: _Difference) -> None:
        innovation, s = self._innovation(d)
        gain = self.variance * d.dt / s
        self.bias += gain * innovation
        self.variance *= 1.0 - gain * d.dt

    def _consistent(self) -> bool:
        rates = np.array([d.value / d.dt for d in self._gated])
        sigmas = np.array([math.sqrt(d.variance) / d.dt for d in self._gated])
        same_sign = bool(np.all(np.sign(rates - self.bias) == np.sign(rates[0] - self.bias)))
        return same_sign and bool(np.all(np.abs(rates - rates.mean()) <= 3.0 * sigmas))

    def _restart(self) -> float:
        """Re-estimate the bias from the step's differences; the change it made (rad/s)."""
        old = self.bias
        self._onsets.append(self._gated[0].t0)
        self._before.append(old)
        self.variance = self.p.step_sigma**2
        for d in self._gated:
            self._update(d)
        self._gated.clear()
        self.steps += 1
        return self.bias - old
