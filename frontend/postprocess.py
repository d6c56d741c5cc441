"""Robust post-processing of per-pair motion estimates, with the K2Pi paper's constants as defaults.

Rotation: a median filter of order 5; where |median - psi_k| >= 0.05 rad, psi_k is replaced by the
mean of the filtered neighbours k-2, k-1, k+1, k+2; a quadratic predictor fitted on those four
neighbours then replaces values that still disagree with it by more than the same threshold.
Neither replaces a measured value that is a genuine rate change rather than an outlier: one that
lies between its two neighbours (the onset or end of a turn, passing through the pair) or that
agrees within the threshold with a neighbour (a turn plateau of two pairs or more). Both filters
are blind to this: across a turn edge the median of five is a partial-turn pair and the predictor
fitted across the step lands halfway, and both replaced accurate turn-edge rates (K2Pi orchard
U-turns: +-0.07 rad moved a pair or two away from the turn, 90-degree street corners of two pairs
cut by half). An isolated outlier has no such neighbour and is still replaced.
Translation: dx outliers against a median filter of order 5 are replaced by the moving average of
the filtered neighbours; dy follows the circle-arc model dy = dx tan(phi / 2) (eq. 7) unless the
measured dy departs from it (slip), where the measured dy is filtered like dx.

`offline` uses centred windows over the whole sequence. `online` is causal with a declared lag of
4 pairs: the median at k + 2 that the predictor of pair k needs depends on pair k + 4, so pair k is
final once pair k + 4 has arrived. Both modes give the same values; online delivers them 4 pairs
late.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

ONLINE_LAG = 4  # pairs: median window (2) + predictor neighbours (2)


class Mode(StrEnum):
    OFFLINE = "offline"
    ONLINE = "online"


@dataclass(frozen=True)
class PostprocessParams:
    order: int = 5
    rotation_threshold: float = 0.05  # rad
    dx_threshold: float = 0.3  # m: a dx this far from its median is an error
    slip_threshold: float = 0.15  # m: measured dy this far from the model means slip


def _neighbour_mean(values: np.ndarray) -> np.ndarray:
    """Mean of k-2, k-1, k+1, k+2 (whatever of them exists)."""
    n = len(values)
    out = np.empty(n)
    for k in range(n):
        idx = [j for j in (k - 2, k - 1, k + 1, k + 2) if 0 <= j < n]
        out[k] = np.mean(values[idx]) if idx else values[k]
    return out


def _quadratic_prediction(values: np.ndarray) -> np.ndarray:
    n = len(values)
    out = values.copy()
    for k in range(n):
        idx = [j for j in (k - 2, k - 1, k + 1, k + 2) if 0 <= j < n]
        if len(idx) == 4:
            out[k] = np.polyval(np.polyfit(np.array(idx) - k, values[idx], 2), 0.0)
    return out


def _rate_changes(values: np.ndarray, threshold: float) -> np.ndarray:
    """Values that lie between their two neighbours, or within `threshold` of one of them."""
    out = np.zeros(len(values), bool)
    close = np.abs(np.diff(values)) < threshold
    out[:-1] |= close
    out[1:] |= close
    before, here, after = values[:-2], values[1:-1], values[2:]
    out[1:-1] |= (np.minimum(before, after) <= here) & (here <= np.maximum(before, after))
    return out


def _median(values: np.ndarray, order: int) -> np.ndarray:
    from scipy.ndimage import median_filter  # imported here: about 0.4 s, which every CLI call paid

    return median_filter(values, size=order, mode="nearest")


def filter_rotation(psi: np.ndarray, p: PostprocessParams) -> np.ndarray:
    if len(psi) < 3:
        return psi.copy()
    thr = p.rotation_threshold
    median = _median(psi, p.order)
    outlier = (np.abs(median - psi) >= thr) & ~_rate_changes(psi, thr)
    phi = np.where(outlier, _neighbour_mean(median), psi)
    predicted = _quadratic_prediction(phi)
    outlier = (np.abs(predicted - phi) >= thr) & ~_rate_changes(phi, thr)
    return np.where(outlier, predicted, phi)


def _filter_outliers(values: np.ndarray, threshold: float, order: int) -> np.ndarray:
    if len(values) < 3:
        return values.copy()
    median = _median(values, order)
    return np.where(np.abs(values - median) >= threshold, _neighbour_mean(median), values)


def postprocess(
    dx: np.ndarray,
    dy: np.ndarray,
    dyaw: np.ndarray,
    valid: np.ndarray,
    p: PostprocessParams | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Filtered (dx, dy, dyaw). Invalid pairs are filled from their neighbours before filtering."""
    p = p or PostprocessParams()
    dx, dy, dyaw = (_fill_invalid(v, valid) for v in (dx, dy, dyaw))
    phi = filter_rotation(dyaw, p)
    dx_f = _filter_outliers(dx, p.dx_threshold, p.order)
    model = dx_f * np.tan(phi / 2.0)
    slip = np.abs(dy - model) >= p.slip_threshold
    dy_f = np.where(slip, _filter_outliers(dy, p.dx_threshold, p.order), model)
    return dx_f, dy_f, phi


def _fill_invalid(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Linear interpolation over invalid pairs (constant at the ends); all-invalid stays as is."""
    if valid.all() or not valid.any():
        return values.astype(float).copy()
    k = np.arange(len(values))
    return np.interp(k, k[valid], values[valid])


class OnlinePostprocessor:
    """Streams filtered motion with a fixed lag: push raw pairs, receive finished ones."""

    def __init__(self, p: PostprocessParams | None = None, lag: int = ONLINE_LAG):
        self.p = p or PostprocessParams()
        self.lag = lag
        self.raw: list[tuple[float, float, float, bool]] = []
        self.emitted = 0

    def push(
        self, dx: float, dy: float, dyaw: float, valid: bool
    ) -> list[tuple[float, float, float]]:
        self.raw.append((dx, dy, dyaw, valid))
        ready = len(self.raw) - self.lag
        return self._emit(ready)

    def flush(self) -> list[tuple[float, float, float]]:
        return self._emit(len(self.raw))

    def _emit(self, upto: int) -> list[tuple[float, float, float]]:
        out = []
        for k in range(self.emitted, upto):
            lo, hi = max(0, k - 2 * self.lag), min(len(self.raw), k + self.lag + 1)
            window = np.array(self.raw[lo:hi], dtype=float)
            dx, dy, dyaw = postprocess(
                window[:, 0], window[:, 1], window[:, 2], window[:, 3] > 0.5, self.p
            )
            out.append((float(dx[k - lo]), float(dy[k - lo]), float(dyaw[k - lo])))
        self.emitted = max(self.emitted, upto)
        return out
