"""Fault injection: `kind@start-end[:value]` tokens separated by commas.

Example: ``gnss_outage@60-180,radar_blackout@200-230,gyro_bias_step@100:0.02``. A token with a
single time (``gyro_bias_step@100``) lasts until the end of the run.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np


class FaultKind(StrEnum):
    GNSS_OUTAGE = "gnss_outage"  # no fix
    GNSS_MULTIPATH = "gnss_multipath"  # value: jump in metres
    RADAR_BLACKOUT = "radar_blackout"  # no scans published
    RADAR_DEGRADED = "radar_degraded"  # value: SNR loss in dB
    GYRO_BIAS_STEP = "gyro_bias_step"  # value: bias added, rad/s
    GYRO_DROPOUT = "gyro_dropout"  # no gyro samples
    ODOMETER_SLIP = "odometer_slip"  # value: wheel-slip ratio (measured / true - 1)
    ODOMETER_DROPOUT = "odometer_dropout"  # no odometer samples


DEFAULT_VALUES = {
    FaultKind.GNSS_MULTIPATH: 30.0,
    FaultKind.RADAR_DEGRADED: 20.0,
    FaultKind.GYRO_BIAS_STEP: 0.02,
    FaultKind.ODOMETER_SLIP: 0.3,
}


class FaultSpecError(ValueError):
    """A fault token that cannot be parsed; the message names the token."""


@dataclass(frozen=True)
class Fault:
    kind: FaultKind
    start: float
    end: float
    value: float = math.nan

    def active(self, t: np.ndarray | float) -> np.ndarray:
        t = np.asarray(t)
        return (t >= self.start) & (t <= self.end)

    def as_dict(self) -> dict[str, float | str]:
        out: dict[str, float | str] = {
            "kind": self.kind.value,
            "start": self.start,
            "end": self.end,
        }
        if not math.isnan(self.value):
            out["value"] = self.value
        return out


def parse_faults(spec: str | None, duration: float) -> list[Fault]:
    if not spec or not spec.strip():
        return []
    return [_parse_token(token.strip(), duration) for token in spec.split(",")]


def _parse_token(token: str, duration: float) -> Fault:
    def bad(why: str) -> FaultSpecError:
        return FaultSpecError(f"bad fault '{token}': {why}")

    kind_text, at, rest = token.partition("@")
    if not at:
        raise bad("expected kind@start-end[:value]")
    try:
        kind = FaultKind(kind_text)
    except ValueError:
        raise bad(
            f"unknown kind '{kind_text}' (valid: {', '.join(k.value for k in FaultKind)})"
        ) from None
    window, colon, value_text = rest.partition(":")
    start_text, dash, end_text = window.partition("-")
    try:
        start = float(start_text)
        end = float(end_text) if dash else duration
        value = float(value_text) if colon else DEFAULT_VALUES.get(kind, math.nan)
    except ValueError:
        raise bad("times and value must be numbers") from None
    if not all(map(math.isfinite, (start, end))) or not 0.0 <= start < end:
        raise bad("the window must satisfy 0 <= start < end")
    if start >= duration:
        raise bad(f"starts after the end of the run ({duration:g} s)")
    return Fault(kind, start, min(end, duration), value)


def active_mask(faults: list[Fault], kind: FaultKind, t: np.ndarray) -> np.ndarray:
    mask = np.zeros(np.shape(t), dtype=bool)
    for f in faults:
        if f.kind is kind:
            mask |= f.active(t)
    return mask


def active_value(faults: list[Fault], kind: FaultKind, t: np.ndarray) -> np.ndarray:
    """Sum of the values of the faults of `kind` active at each time (0 where none)."""
    total = np.zeros(np.shape(t))
    for f in faults:
        if f.kind is kind:
            total += np.where(f.active(t), f.value, 0.0)
    return total
