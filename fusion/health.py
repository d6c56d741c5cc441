"""Sensor-health monitoring: liveness, value sanity and innovation consistency per stream.

Every monitored stream (by default radar scans, radar odometry, gyro, odometer and GNSS; any set
of names can be configured) collects *evidence*: a set of active faults, each a `Check` with a
human-readable detail. Evidence comes from

- liveness: a message is LATE when none arrived for `late_periods` median message intervals and
  the stream TIMES OUT after `timeout_s` (per sensor); an optional `min_rate_hz` floor on the
  median rate. Time is data time: the monitor's clock is the latest time it has seen (messages,
  NIS reports, `tick(now)`), never the wall clock, and a silent stream is noticed in `tick`;
- values: non-finite values (NAN) and values identical for `stuck_count` samples in a row (STUCK);
- innovations reported by the EKF or graph (`report_nis`): a single-sample gate at
  `nis_gate_probability` and a windowed test over the last `nis_window` NIS values: their sum is
  compared with the chi-square bound chi2.isf(1 - nis_probability, sum of dof), i.e. the windowed
  mean with chi2.ppf(p, W * dof) / W. A value beyond the gate is judged alone and kept out of the
  window, so one outlier never holds the window above its bound for W samples afterwards;
- GNSS: NO_FIX, a status below `min_fix_status`, a horizontal 1-sigma above
  `max_horizontal_sigma_m`;
- radar odometry: a pair flagged invalid, a mean quality (PSR) over `quality_window` pairs below
  `min_quality`.

The state machine (`HealthState`) has hysteresis:
OK -> DEGRADED on the first bad evidence; DEGRADED -> FAILED when the evidence has stayed bad for
`fail_after_s`, or at once on a timeout; DEGRADED/FAILED -> RECOVERING when the evidence is good
again; RECOVERING -> OK after `recover_after_s` of good evidence; bad evidence in RECOVERING
sends the sensor back to the state it recovered from (a relapse to DEGRADED restarts its fail
clock). Every transition is a `HealthEvent`, stamped with the monitor clock when it was decided.

How the detection-latency targets are met with the defaults:

- GNSS jump within 1 s: a 30 m jump seen with a 1 m sigma gives NIS ~ 900, far beyond the 2-dof
  gate chi2.isf(1e-7, 2) = 32.2 (a 5.7-sigma step), so the first jumped fix is DEGRADED: the
  latency is one fix period (<= 1 s at >= 1 Hz) plus the EKF's reporting delay. The receiver's
  own covariance growing past 5 m is a second, NIS-independent path.
- Radar blackout within 1 s: the median scan interval is tracked, and 1.5 periods without a scan
  mark the stream LATE (DEGRADED); FAILED follows at the 2.5 s timeout. The latency from the
  onset is 0.5-1.5 periods, by where in the revolution the blackout starts: 0.5 s at 1 Hz when it
  starts as a scan is due, up to 1.5 s when it starts just after one was published (0.125-0.375 s
  at 4 Hz). No monitor can do much better: a missing scan shows only once it is overdue.
- Gyro bias step of 0.02 rad/s within 10 s: detected through NIS reported by the EKF. The gyro
  window is 500 samples (5 s at 100 Hz) at p = 1 - 1e-5, whose bound on the mean is 1.29 x dof.
  On chi-square draws (10 seeds) a sustained 50 % NIS increase is caught after 1.5-4.3 s and a
  doubling after 0.9-2.4 s; a 25 % increase sits at the bound (2-14 s). A step large against the
  gyro noise trips the gate at once. The GNSS window is 10 fixes (10 s at 1 Hz, bound
  2.95 x dof) for the position drift a heading bias builds up. With `fusion.ekf.FallbackEkf`
  (5 m/s straight drive, gyro 100 Hz, odometer 50 Hz) the step's EKF gyro NIS barely moves (the
  yaw-rate state absorbs it) and it is the GNSS window that trips, 7.0 s after onset at 1 Hz
  and 5.4 s at 5 Hz: the step is detected in time but blamed on GNSS (see the module notes).
- Single outliers: a value below the gate moves a 500-sample mean by at most 28.4 / 500 = 0.06,
  a fifth of the margin 0.29; the windowed test only runs on a full window, so it never acts as
  a weaker single-sample test at start-up.
- False alarms: the windowed test's marginal false-alarm probability is 1e-5 per evaluation
  (none in 3e5 gyro, 3e5 GNSS and 1e5 radar-odometry chi-square evaluations at the defaults);
  the gate's is 1e-7 per sample.

Notes: NIS evidence lands on the sensor whose innovations it is, which is not always the faulty
one (the gyro bias above); attributing such a fault is the supervisor's job. The radar-odometry
`min_quality` default (8, just above the front-end's invalid threshold of PSR 6) is not yet
calibrated on real PSR distributions.

The core does no I/O; the pipeline feeds time-ordered records and calls `tick` after each one
(or at a fixed rate) so that silent streams are noticed.
"""

from __future__ import annotations

import itertools
import math
import statistics
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from functools import lru_cache

import numpy as np
from scipy.stats import chi2

from radarslam.types import FixStatus, GnssFix, GyroSample, OdometerSample, RelativePose

TIME_EPS = 1e-9  # s: slack on time comparisons, so that a gap of exactly the limit is not over it
IDLE_MARGIN = 1e-6  # s: judging is skipped until this long before a silence or state deadline
RATE_SAMPLES = 21  # message times kept for the median interval (20 intervals)
RATE_REFRESH = 10  # messages between refreshes of the median interval
MIN_RATE_INTERVALS = 3  # intervals needed before the rate-based checks (late, min rate) run
LATE_PERIODS = 3.0  # median intervals of silence that make a stream late
NIS_PROBABILITY = 1.0 - 1e-5  # windowed NIS test: false-alarm probability per evaluation
NIS_GATE_PROBABILITY = 1.0 - 1e-7  # single-sample gate: 5.3 sigma (1 dof) .. 5.7 sigma (2 dof)
MAX_TRANSITIONS = 3  # per evaluation: OK -> DEGRADED -> FAILED with fail_after_s = 0


class HealthState(StrEnum):
    OK = "ok"
    DEGRADED = "degraded"
    FAILED = "failed"
    RECOVERING = "recovering"


class Stream(StrEnum):
    """The streams with default parameters; the monitor accepts any other name too."""

    RADAR = "radar"  # raw scans: liveness only
    RADAR_ODOMETRY = "radar_odometry"
    GYRO = "gyro"
    ODOMETER = "odometer"
    GNSS = "gnss"


class Check(StrEnum):
    """Kinds of bad evidence; a sensor's reasons are keyed by these."""

    TIMEOUT = "timeout"
    LATE = "late"
    RATE = "rate"
    NAN = "nan"
    STUCK = "stuck"
    NIS = "nis"
    NO_FIX = "no_fix"
    FIX_STATUS = "fix_status"
    COVARIANCE = "covariance"
    INVALID = "invalid"
    QUALITY = "quality"
    BIAS = "bias"  # reported by an outside detector, e.g. the back-end's gyro bias tracker


@dataclass(frozen=True)
class SensorHealthParams:
    """Detection and hysteresis settings of one stream.

    Disabled by their defaults: `min_rate_hz` (0), `stuck_count` (0), `max_horizontal_sigma_m`
    (inf), `min_quality` (0); `nis_gate_probability = 1` disables the single-sample gate and
    `late_periods = inf` the late check.
    """

    timeout_s: float = 1.0
    late_periods: float = LATE_PERIODS
    min_rate_hz: float = 0.0
    stuck_count: int = 0
    nis_window: int = 20
    nis_probability: float = NIS_PROBABILITY
    nis_gate_probability: float = NIS_GATE_PROBABILITY
    fail_after_s: float = 2.0
    recover_after_s: float = 3.0
    max_horizontal_sigma_m: float = math.inf  # GNSS
    min_fix_status: FixStatus = FixStatus.FIX  # GNSS: a lower status (but a fix) is degraded
    quality_window: int = 5  # radar odometry
    min_quality: float = 0.0  # radar odometry: mean PSR over the window below this is degraded

    def __post_init__(self) -> None:
        problems = [
            ("timeout_s must be > 0", self.timeout_s > 0),
            ("late_periods must be > 0", self.late_periods > 0),
            ("min_rate_hz must be >= 0", self.min_rate_hz >= 0),
            ("stuck_count must be 0 (off) or >= 2", self.stuck_count == 0 or self.stuck_count >= 2),
            ("nis_window must be >= 1", self.nis_window >= 1),
            ("nis_probability must be in (0, 1)", 0 < self.nis_probability < 1),
            ("nis_gate_probability must be in (0, 1]", 0 < self.nis_gate_probability <= 1),
            ("fail_after_s must be >= 0", self.fail_after_s >= 0),
            ("recover_after_s must be >= 0", self.recover_after_s >= 0),
            ("max_horizontal_sigma_m must be > 0", self.max_horizontal_sigma_m > 0),
            ("quality_window must be >= 1", self.quality_window >= 1),
        ]
        bad = [why for why, ok in problems if not ok]
        if bad:
            raise ValueError("; ".join(bad))


_STREAM_DEFAULTS: dict[Stream, SensorHealthParams] = {
    # 1-4 Hz panoramic radar: late after 1.5 periods (0.375 s at 4 Hz), failed after 2.5 s.
    # A radar's revolutions are regular: 1.5 periods of silence is already a missing scan.
    Stream.RADAR: SensorHealthParams(
        timeout_s=2.5, late_periods=1.5, fail_after_s=2.0, recover_after_s=3.0
    ),
    # One pose per scan pair; stuck off (a standing vehicle may give exact zeros). The min_quality
    # sits just above the front-end's default invalid threshold (PSR 6).
    Stream.RADAR_ODOMETRY: SensorHealthParams(
        timeout_s=2.5, nis_window=10, fail_after_s=2.0, recover_after_s=3.0, min_quality=8.0
    ),
    # 100 Hz: 0.1 s timeout; 500 NIS samples = 5 s.
    Stream.GYRO: SensorHealthParams(
        timeout_s=0.1, stuck_count=50, nis_window=500, fail_after_s=1.0, recover_after_s=2.0
    ),
    # 50 Hz; stuck off: a standing vehicle's encoder repeats its distance and zero speed exactly.
    Stream.ODOMETER: SensorHealthParams(
        timeout_s=0.2, nis_window=250, fail_after_s=1.0, recover_after_s=2.0
    ),
    # 1-10 Hz; stuck off: receivers in static hold repeat their position exactly.
    Stream.GNSS: SensorHealthParams(
        timeout_s=2.5,
        nis_window=10,
        fail_after_s=3.0,
        recover_after_s=5.0,
        max_horizontal_sigma_m=5.0,
    ),
}


def default_params(streams: Iterable[str] = tuple(Stream)) -> dict[str, SensorHealthParams]:
    """Default parameters for the named streams (all five by default)."""
    out: dict[str, SensorHealthParams] = {}
    for name in streams:
        try:
            stream = Stream(name)
        except ValueError:
            known = ", ".join(s.value for s in Stream)
            raise ValueError(
                f"no default health parameters for {name!r} (known: {known})"
            ) from None
        out[stream.value] = _STREAM_DEFAULTS[stream]
    return out


@dataclass(frozen=True)
class HealthEvent:
    """A state transition, stamped with the monitor clock (data time) when it was decided."""

    t: float
    sensor: str
    old_state: HealthState
    new_state: HealthState
    reason: str


@dataclass(frozen=True)
class SensorStatus:
    """A snapshot of one sensor: state, when it was entered, rate and NIS figures, reasons."""

    sensor: str
    state: HealthState
    since: float
    last_t: float | None
    rate_hz: float  # from the median of the recent message intervals; nan until known
    nis_mean: float  # windowed mean NIS; nan before any report
    nis_bound: float  # the windowed mean's current chi-square bound
    reasons: tuple[str, ...]  # active bad evidence, "check: detail"


@lru_cache(maxsize=4096)
def chi2_upper(probability: float, dof: int) -> float:
    """The value a chi-square variable with `dof` degrees of freedom stays below with `probability`.

    1 gives inf (a disabled gate).
    """
    return float(chi2.isf(1.0 - probability, dof))


def horizontal_sigma(covariance: tuple[float, ...]) -> float:
    """1-sigma semi-major axis (m) of the east-north block; 0 for an unknown (all-zero) one."""
    c = np.asarray(covariance, dtype=float)
    if not np.all(np.isfinite(c)):
        return math.inf
    east_north = np.array([[c[0], c[1]], [c[3], c[4]]])
    return float(np.sqrt(max(np.linalg.eigvalsh(east_north)[-1], 0.0)))


Values = tuple[float, ...]  # a message's checked values (plain floats: per-sample numpy is slow)


def _values(values: np.ndarray | float | None) -> Values | None:
    return None if values is None else tuple(np.atleast_1d(np.asarray(values, float)).tolist())


def _finite(values: Values) -> bool:
    return all(map(math.isfinite, values))


def _nan_detail(values: Values | None) -> str | None:
    if values is None or _finite(values):
        return None
    return f"non-finite value {list(values)}"


class _Liveness:
    """Message times: last time and the median interval of the recent ones."""

    def __init__(self) -> None:
        self.last_t: float | None = None
        self.interval = math.nan
        self._times: deque[float] = deque(maxlen=RATE_SAMPLES)
        self._count = 0

    def add(self, t: float) -> None:
        if self.last_t is not None and t <= self.last_t + TIME_EPS:
            return  # a duplicate or out-of-order stamp says nothing about the rate
        self.last_t = t
        self._times.append(t)
        self._count += 1
        # The median interval moves slowly: refreshing it every few messages is enough.
        if len(self._times) > MIN_RATE_INTERVALS and (
            math.isnan(self.interval) or self._count % RATE_REFRESH == 0
        ):
            # The same value as np.median(np.diff(times)), without numpy's per-call cost.
            self.interval = statistics.median([b - a for a, b in itertools.pairwise(self._times)])

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.interval

    def silence(self, now: float, start: float, p: SensorHealthParams) -> dict[Check, str | None]:
        """TIMEOUT and LATE details for the gap since the last message (or the monitor start)."""
        gap = now - (self.last_t if self.last_t is not None else start)
        if gap > p.timeout_s + TIME_EPS:
            timeout = f"no message for {gap:.3f} s (timeout {p.timeout_s:g} s)"
            return {Check.TIMEOUT: timeout, Check.LATE: None}
        late_after = p.late_periods * self.interval  # nan (never late) until the rate is known
        late = None
        if gap > late_after + TIME_EPS:
            late = (
                f"no message for {gap:.3f} s ({p.late_periods:g} x {self.interval:.3f} s periods)"
            )
        return {Check.TIMEOUT: None, Check.LATE: late}

    def quiet_until(self, start: float, p: SensorHealthParams) -> float:
        """A time before which `silence` surely finds neither a timeout nor a late message."""
        late = p.late_periods * self.interval  # nan: never late
        limit = p.timeout_s if math.isnan(late) else min(p.timeout_s, late)
        return (self.last_t if self.last_t is not None else start) + limit - IDLE_MARGIN

    def rate_detail(self, min_rate_hz: float) -> str | None:
        if min_rate_hz > 0 and self.rate_hz < min_rate_hz:
            return f"rate {self.rate_hz:.2f} Hz below {min_rate_hz:g} Hz"
        return None


class _StuckDetector:
    """Counts consecutive identical samples."""

    def __init__(self, count: int) -> None:
        self.count = count
        self.run = 0
        self._last: Values | None = None

    def add(self, values: Values | None) -> str | None:
        if self.count == 0 or values is None or not _finite(values):
            self.run, self._last = 0, None
            return None
        if values == self._last:
            self.run += 1
        else:
            self.run, self._last = 1, values
        if self.run < self.count:
            return None
        return f"value {list(values)} identical for {self.run} samples"


class _NisWindow:
    """Single-sample gate plus a windowed chi-square test on the sum of the gated NIS values.

    Running sums keep each update O(1): the gyro reports a NIS a hundred times a second.
    """

    def __init__(self, p: SensorHealthParams) -> None:
        self.p = p
        self._values: deque[tuple[float, int]] = deque()
        self._sum = 0.0
        self._dof = 0

    def add(self, nis: float, dof: int) -> str | None:
        gate = chi2_upper(self.p.nis_gate_probability, dof)
        if nis > gate:
            return f"NIS {nis:.1f} beyond the single-sample gate {gate:.1f} ({dof} dof)"
        self._values.append((nis, dof))
        self._sum, self._dof = self._sum + nis, self._dof + dof
        if len(self._values) > self.p.nis_window:
            old, old_dof = self._values.popleft()
            self._sum, self._dof = self._sum - old, self._dof - old_dof
        if len(self._values) < self.p.nis_window or self.mean <= self.bound:
            return None
        n = len(self._values)
        return f"mean NIS {self.mean:.2f} over {n} samples above the bound {self.bound:.2f}"

    @property
    def mean(self) -> float:
        return self._sum / len(self._values) if self._values else math.nan

    @property
    def bound(self) -> float:
        if not self._values:
            return math.nan
        return chi2_upper(self.p.nis_probability, self._dof) / len(self._values)


class _QualityWindow:
    def __init__(self, p: SensorHealthParams) -> None:
        self.min_quality = p.min_quality
        self._values: deque[float] = deque(maxlen=p.quality_window)

    def add(self, quality: float) -> str | None:
        self._values.append(quality if math.isfinite(quality) else 0.0)
        mean = sum(self._values) / len(self._values)
        if mean >= self.min_quality:
            return None
        n = len(self._values)
        return f"mean quality {mean:.2f} over {n} pairs below {self.min_quality:g}"


def _why(faults: Mapping[Check, str]) -> str:
    """A transition's reason: the active evidence (built only when a transition happens)."""
    return "; ".join(f"{k}: {v}" for k, v in faults.items())


@dataclass
class _Machine:
    """The hysteretic state machine; `since` is when the current state was entered."""

    state: HealthState = HealthState.OK
    since: float = math.nan
    came_from: HealthState = HealthState.DEGRADED  # where a relapse in RECOVERING goes back to

    def step(
        self, faults: Mapping[Check, str], now: float, p: SensorHealthParams
    ) -> tuple[HealthState, str] | None:
        """The next state and its reason, or None when the state stays."""
        if faults:
            return self._when_bad(faults, now, p)
        return self._when_good(now, p)

    def _when_bad(
        self, faults: Mapping[Check, str], now: float, p: SensorHealthParams
    ) -> tuple[HealthState, str] | None:
        if Check.TIMEOUT in faults and self.state is not HealthState.FAILED:
            return HealthState.FAILED, _why(faults)
        if self.state is HealthState.OK:
            return HealthState.DEGRADED, _why(faults)
        if self.state is HealthState.RECOVERING:
            return self.came_from, f"relapse: {_why(faults)}"
        if self.state is HealthState.DEGRADED and now - self.since >= p.fail_after_s - TIME_EPS:
            return HealthState.FAILED, f"bad for {now - self.since:.2f} s: {_why(faults)}"
        return None

    def _when_good(self, now: float, p: SensorHealthParams) -> tuple[HealthState, str] | None:
        if self.state in (HealthState.DEGRADED, HealthState.FAILED):
            return HealthState.RECOVERING, "evidence good again"
        if (
            self.state is HealthState.RECOVERING
            and now - self.since >= p.recover_after_s - TIME_EPS
        ):
            return HealthState.OK, f"good for {now - self.since:.2f} s"
        return None

    def enter(self, state: HealthState, now: float) -> None:
        if state is HealthState.RECOVERING:
            self.came_from = self.state
        self.state, self.since = state, now


@dataclass
class _Sensor:
    """Everything the monitor keeps about one stream."""

    params: SensorHealthParams
    live: _Liveness = field(default_factory=_Liveness)
    machine: _Machine = field(default_factory=_Machine)
    faults: dict[Check, str] = field(default_factory=dict)
    until: float = -math.inf  # ticks before then need not judge it (see idle_until)
    judged_at: float = -math.inf

    def __post_init__(self) -> None:
        self.stuck = _StuckDetector(self.params.stuck_count)
        self.nis = _NisWindow(self.params)
        self.quality = _QualityWindow(self.params)

    def judge(self, checks: Mapping[Check, str | None]) -> None:
        """Set the checks that carry a detail, clear those that carry None."""
        for check, detail in checks.items():
            if detail is None:
                self.faults.pop(check, None)
            else:
                self.faults[check] = detail

    def on_message(self, t: float, values: Values | None) -> None:
        self.live.add(t)
        nan, stuck = _nan_detail(values), self.stuck.add(values)
        rate = self.live.rate_detail(self.params.min_rate_hz)
        if self.faults or nan or stuck or rate:  # else there is nothing to set or clear
            self.judge({Check.NAN: nan, Check.STUCK: stuck, Check.RATE: rate})

    def idle_until(self, start: float) -> float:
        """A time before which a tick's judgement of this sensor changes nothing (-inf: none),
        as long as no evidence comes: no silence evidence appears and no state's timer runs out.
        A timed-out (so FAILED) sensor stays as it is until evidence comes, but for the gap in
        its timeout detail, which `HealthMonitor.status` brings up to date."""
        m, p = self.machine, self.params
        if Check.TIMEOUT in self.faults and m.state is HealthState.FAILED:
            return math.inf
        if Check.TIMEOUT in self.faults or Check.LATE in self.faults:
            return -math.inf
        if bool(self.faults) != (m.state in (HealthState.DEGRADED, HealthState.FAILED)):
            return -math.inf  # a transition is due
        until = self.live.quiet_until(start, p)
        if m.state is HealthState.DEGRADED:
            until = min(until, m.since + p.fail_after_s - TIME_EPS - IDLE_MARGIN)
        elif m.state is HealthState.RECOVERING:
            until = min(until, m.since + p.recover_after_s - TIME_EPS - IDLE_MARGIN)
        return until


def _gnss_checks(fix: GnssFix, p: SensorHealthParams) -> dict[Check, str | None]:
    if fix.status == FixStatus.NO_FIX:
        return {
            Check.NO_FIX: "receiver reports no fix",
            Check.FIX_STATUS: None,
            Check.COVARIANCE: None,
        }
    status = None
    if fix.status < p.min_fix_status:
        status = f"status {FixStatus(fix.status).name} below {p.min_fix_status.name}"
    sigma = horizontal_sigma(fix.covariance)
    covariance = None
    if sigma > p.max_horizontal_sigma_m:
        covariance = f"horizontal sigma {sigma:.2f} m above {p.max_horizontal_sigma_m:g} m"
    return {Check.NO_FIX: None, Check.FIX_STATUS: status, Check.COVARIANCE: covariance}


class HealthMonitor:
    """Health of a configurable set of named streams, fed with data-time stamped messages.

    `params` maps sensor names to their settings (default: `default_params()` for all five
    streams). Feed messages with `observe` or the typed helpers, innovations with `report_nis`,
    and call `tick(now)` to judge silent streams. Unknown sensor names raise KeyError.
    """

    def __init__(self, params: Mapping[str, SensorHealthParams] | None = None) -> None:
        chosen = default_params() if params is None else params
        if not chosen:
            raise ValueError("a health monitor needs at least one sensor")
        self._sensors = {str(name): _Sensor(p) for name, p in chosen.items()}
        self._clock: float | None = None
        self._start = math.nan
        self._events: list[HealthEvent] = []
        self._drained = 0
        self._ticked_at: float | None = None  # the clock at the latest tick

    # --- queries -------------------------------------------------------------------------------

    @property
    def sensors(self) -> tuple[str, ...]:
        return tuple(self._sensors)

    @property
    def clock(self) -> float | None:
        """The latest data time seen; None before the first message."""
        return self._clock

    def params(self, sensor: str) -> SensorHealthParams:
        return self._sensor(sensor).params

    def state(self, sensor: str) -> HealthState:
        return self._sensor(sensor).machine.state

    def status(self, sensor: str) -> SensorStatus:
        s = self._sensor(sensor)
        if (
            Check.TIMEOUT in s.faults
            and self._ticked_at is not None
            and s.judged_at < self._ticked_at
        ):
            s.judge(s.live.silence(self._ticked_at, self._start, s.params))  # as the ticks left it
        return SensorStatus(
            sensor=str(sensor),
            state=s.machine.state,
            since=s.machine.since,
            last_t=s.live.last_t,
            rate_hz=s.live.rate_hz,
            nis_mean=s.nis.mean,
            nis_bound=s.nis.bound,
            reasons=tuple(f"{k}: {v}" for k, v in s.faults.items()),
        )

    @property
    def events(self) -> list[HealthEvent]:
        """Every transition so far, oldest first (a copy)."""
        return list(self._events)

    def drain_events(self) -> list[HealthEvent]:
        """The transitions since the previous call."""
        new = self._events[self._drained :]
        self._drained = len(self._events)
        return new

    # --- feeding -------------------------------------------------------------------------------

    def observe(self, sensor: str, t: float, values: np.ndarray | float | None = None) -> None:
        """A message of `sensor` at data time `t`; `values` are checked for NaN and stuck output
        (None for messages without values to check, like radar scans)."""
        self._receive(sensor, t, _values(values), {})

    def observe_gyro(self, sample: GyroSample, sensor: str = Stream.GYRO) -> None:
        self._receive(sensor, sample.t, (float(sample.yaw_rate),), {})

    def observe_odometer(self, sample: OdometerSample, sensor: str = Stream.ODOMETER) -> None:
        self._receive(sensor, sample.t, (float(sample.distance), float(sample.speed)), {})

    def observe_gnss(self, fix: GnssFix, sensor: str = Stream.GNSS) -> None:
        """A fix: NO_FIX, a low status and a large horizontal sigma are bad evidence."""
        checks = _gnss_checks(fix, self._sensor(sensor).params)
        values = None
        if fix.status != FixStatus.NO_FIX:
            values = (float(fix.latitude), float(fix.longitude), float(fix.altitude))
        self._receive(sensor, fix.t, values, checks)

    def observe_radar_odometry(
        self, pose: RelativePose, sensor: str = Stream.RADAR_ODOMETRY
    ) -> None:
        """A scan pair, stamped at its later scan; invalid pairs and low mean quality are bad."""
        invalid = None
        if not pose.valid:
            invalid = f"pair {pose.t0:.3f}-{pose.t1:.3f} s invalid (quality {pose.quality:.2f})"
        checks = {
            Check.INVALID: invalid,
            Check.QUALITY: self._sensor(sensor).quality.add(pose.quality),
        }
        values = (float(pose.dx), float(pose.dy), float(pose.dyaw)) if pose.valid else None
        self._receive(sensor, pose.t1, values, checks)

    def observe_scan(self, t: float, sensor: str = Stream.RADAR) -> None:
        self.observe(sensor, t)

    def report_nis(self, sensor: str, t: float, nis: float, dof: int = 1) -> None:
        """The normalised innovation squared of one update of `sensor` (by the EKF or graph)."""
        if dof < 1 or not math.isfinite(nis) or nis < 0:
            raise ValueError(f"NIS must be finite and >= 0 with dof >= 1, got {nis} with {dof}")
        s = self._sensor(sensor)
        now = self._advance(t)
        s.judge({Check.NIS: s.nis.add(float(nis), int(dof))})
        self._evaluate(str(sensor), s, now)

    def report_check(self, sensor: str, t: float, check: Check, detail: str | None) -> None:
        """Evidence from a detector outside the monitor: a detail sets `check`, None clears it."""
        s = self._sensor(sensor)
        now = self._advance(t)
        s.judge({check: detail})
        self._evaluate(str(sensor), s, now)

    def tick(self, now: float | None = None) -> None:
        """Advance the clock to `now` (if later) and judge every sensor, silent ones included
        (skipping those whose judgement cannot change before a deadline, see `idle_until`)."""
        if now is not None:
            self._advance(now)
        if self._clock is None:
            return
        self._ticked_at = self._clock
        for name, s in self._sensors.items():
            if self._clock >= s.until:  # else judging it would change nothing (most ticks)
                self._judge(name, s, self._clock)

    # --- internals -----------------------------------------------------------------------------

    def _sensor(self, sensor: str) -> _Sensor:
        try:
            return self._sensors[str(sensor)]
        except KeyError:
            raise KeyError(f"sensor {sensor!r} is not monitored (have {self.sensors})") from None

    def _advance(self, t: float) -> float:
        if not math.isfinite(t):
            raise ValueError(f"a message time must be finite, got {t}")
        if self._clock is None:
            self._start = t
            for s in self._sensors.values():
                s.machine.since = t
        self._clock = t if self._clock is None else max(self._clock, t)
        return self._clock

    def _receive(
        self,
        sensor: str,
        t: float,
        values: Values | None,
        checks: Mapping[Check, str | None],
    ) -> None:
        s = self._sensor(sensor)
        now = self._advance(t)
        s.on_message(t, values)
        if checks:
            s.judge(checks)
        self._evaluate(str(sensor), s, now)

    def _evaluate(self, name: str, s: _Sensor, now: float) -> None:
        """Judge a sensor after new evidence, unless that cannot change anything (a standing
        timeout always can: a message ends it)."""
        until = s.idle_until(self._start)
        if Check.TIMEOUT in s.faults or now >= until:
            self._judge(name, s, now)
        else:
            s.until = until  # the message may have moved it (a new rate)

    def _judge(self, name: str, s: _Sensor, now: float) -> None:
        self._transitions(name, s, now)
        s.judged_at, s.until = now, s.idle_until(self._start)

    def _transitions(self, name: str, s: _Sensor, now: float) -> None:
        """Silence evidence, then the state machine's transitions (as many as it takes)."""
        s.judge(s.live.silence(now, self._start, s.params))
        for _ in range(MAX_TRANSITIONS):
            step = s.machine.step(s.faults, now, s.params)
            if step is None:
                return
            new, reason = step
            self._events.append(HealthEvent(now, name, s.machine.state, new, reason))
            s.machine.enter(new, now)
