"""`radarslam dropout`: fault scenarios x seeds x estimators, run in parallel, then reported.

The scenario library (`LIBRARY`) maps a name to a function of the run duration that returns a fault
spec in the simulator's syntax (`sim/faults.py`: ``kind@start-end[:value]``, comma-separated).
Faults start a third of the way into the run (`ONSET`) and end by 90 % of it (`LATEST_END`), so
every run shows the approach, the fault and the recovery; a window the run is too short for is
shortened to end there (the resolved specs are written into the report).

`gnss_denied_canopy` is composed from fault windows only (no change to the receiver's settings):
cycles of a 15 s outage followed by 15 s of a biased fix (a 3 m multipath offset, with the
receiver's covariance inflated to sigma 0.9 m and its status lowered), as under orchard canopy.

The `--faults` list: groups separated by ``;``. A group without ``@`` is a comma-separated list
of library names, or ``all`` for the whole library. A group with ``@`` is one custom scenario in
the simulator's syntax (its tokens comma-separated), optionally named ``NAME=SPEC``; unnamed ones
are called ``custom1``, ``custom2``, ...
Example: ``clean,gnss_multipath;mud=odometer_slip@60-90:0.5``.

The unit of work is one (scenario, seed): simulate once into ``DIR/work/<unit>/``, run every
estimator on that bag, write ``DIR/runs/<unit>.json`` atomically and delete the bag. Units run on a
`concurrent.futures.Executor`: local worker processes, or a dask cluster (`--executor
dask://HOST:PORT`; its workers must import radarslam and see DIR). A unit whose future raises (a
lost worker) is submitted again, up to `RETRIES` times; an exception inside a unit (simulation or
an estimator) is recorded in its result instead. `--resume` skips units whose result file exists.

DIR layout: ``sweep.json`` (the options a resume must match), ``runs/``, ``work/`` (units in
progress), ``figures/<scenario>.png``, ``report.md`` and ``report.json`` (see
`radarslam.dropout_report`).

``--rerun RDIR`` also writes one Rerun recording per unit, ``RDIR/<scenario>_seed<k>.rrd`` (or
``--rerun TEMPLATE.rrd`` with ``{scenario}`` and ``{seed}`` in it), made inside the worker: the
ground truth, the supervised output coloured by mode, every other estimator's track, health
transitions and the fault windows as text events (`radarslam.slam_viz.SweepLogger`).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import shutil
import string
import time
import traceback
import uuid
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import (
    BrokenExecutor,
    Executor,
    Future,
    ProcessPoolExecutor,
    as_completed,
)
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from radarslam.config import SimulationConfig
from radarslam.errors import ConfigError, RadarSlamError
from radarslam.output_paths import check_writable
from sim.faults import Fault, FaultKind, FaultSpecError, parse_faults
from sim.scenarios import ScenarioName

ESTIMATORS = ("supervised", "graph", "ekf", "radar_odometry", "dead_reckoning")
DEFAULT_DURATION = 300.0  # s: the 5-minute orchard run
ONSET = 1.0 / 3.0  # fraction of the run at which the faults start
LATEST_END = 0.9  # fraction of the run by which every window has ended
RETRIES = 2  # submissions of a unit after its first, when its worker is lost
TIME_STEP = 0.01  # s: resolution of the generated fault windows
TRACEBACK_FRAMES = 6  # innermost frames kept in a unit's file for a failed step

SWEEP_FILE = "sweep.json"
RUNS_DIR = "runs"
WORK_DIR = "work"
CUSTOM_NAME = re.compile(r"^[A-Za-z0-9_-]+$")
DASK_PREFIX = "dask://"
DASK_CONNECT_TIMEOUT = "10s"
RERUN_FILE = "{scenario}_seed{seed}.rrd"  # per unit, in the --rerun folder
RERUN_FIELDS = {"scenario", "seed"}
RERUN_HELP = (
    "write one Rerun recording per run: a folder (DIR/<scenario>_seed<k>.rrd) or a FILE.rrd "
    "template naming {scenario} and {seed}"
)


class EstimatorRunLike(Protocol):
    """What `radarslam.estimators.EstimatorRun` provides."""

    estimator: str
    t: Any  # [n] s
    error: Any  # [n] m
    modes: list[str]
    events: list[tuple[float, str, str, str, str]]
    nees_in_bounds: float | None  # the EKF's consistency (None for the other estimators)


# ---------------------------------------------------------------------------------------------
# Scenario library


def _time(x: float) -> str:
    return f"{math.floor(x / TIME_STEP + 1e-6) * TIME_STEP:.2f}".rstrip("0").rstrip(".")


def _token(kind: FaultKind, start: float, end: float | None = None, value: float | None = None):
    window = _time(start) if end is None else f"{_time(start)}-{_time(end)}"
    return f"{kind.value}@{window}" + ("" if value is None else f":{value:g}")


def _span(duration: float, length: float) -> tuple[float, float]:
    start = duration * ONSET
    return start, min(start + length, duration * LATEST_END)


def _clean(duration: float) -> str:
    return ""


def _gnss_outage_120s(duration: float) -> str:
    return _token(FaultKind.GNSS_OUTAGE, *_span(duration, 120.0))


MULTIPATH_JUMPS_M = (10.0, 25.0, 40.0, 50.0)
MULTIPATH_LENGTH_S = 5.0


def _gnss_multipath(duration: float) -> str:
    """Jumps of 10-50 m lasting 5 s, spread over the middle of the run."""
    first, last = duration * ONSET, duration * (LATEST_END - 0.1)
    step = (last - first) / len(MULTIPATH_JUMPS_M)
    length = min(MULTIPATH_LENGTH_S, step / 2)  # jumps never overlap
    tokens = []
    for k, jump in enumerate(MULTIPATH_JUMPS_M):
        start = first + k * step
        end = start + length
        tokens.append(_token(FaultKind.GNSS_MULTIPATH, start, end, jump))
    return ",".join(tokens)


CANOPY_LENGTH_S = 150.0
CANOPY_OUTAGE_S = 15.0
CANOPY_DEGRADED_S = 15.0
CANOPY_BIAS_M = 3.0  # the receiver inflates sigma to 0.3 x the offset (0.9 m)


def _gnss_denied_canopy(duration: float) -> str:
    start, end = _span(duration, CANOPY_LENGTH_S)
    tokens = []
    while start < end:
        degraded = min(start + CANOPY_OUTAGE_S, end)
        tokens.append(_token(FaultKind.GNSS_OUTAGE, start, degraded))
        stop = min(degraded + CANOPY_DEGRADED_S, end)
        if stop - degraded >= 2 * TIME_STEP:
            tokens.append(_token(FaultKind.GNSS_MULTIPATH, degraded, stop, CANOPY_BIAS_M))
        start = stop
    return ",".join(tokens)


def _radar_blackout_30s(duration: float) -> str:
    return _token(FaultKind.RADAR_BLACKOUT, *_span(duration, 30.0))


def _radar_degraded(duration: float) -> str:
    return _token(FaultKind.RADAR_DEGRADED, *_span(duration, 90.0), value=15.0)


def _gyro_bias_step(duration: float) -> str:
    return _token(FaultKind.GYRO_BIAS_STEP, duration * ONSET, value=0.02)


def _wheel_slip(duration: float) -> str:
    return _token(FaultKind.ODOMETER_SLIP, *_span(duration, 60.0), value=0.3)


def _odometer_dead(duration: float) -> str:
    return _token(FaultKind.ODOMETER_DROPOUT, duration * ONSET)


def _all_but_radar(duration: float) -> str:
    window = _span(duration, 60.0)
    kinds = (FaultKind.GNSS_OUTAGE, FaultKind.GYRO_DROPOUT, FaultKind.ODOMETER_DROPOUT)
    return ",".join(_token(kind, *window) for kind in kinds)


def _everything_degraded(duration: float) -> str:
    window = _span(duration, 90.0)
    return ",".join(
        [
            _token(FaultKind.GNSS_MULTIPATH, *window, value=CANOPY_BIAS_M),
            _token(FaultKind.RADAR_DEGRADED, *window, value=10.0),
            _token(FaultKind.GYRO_BIAS_STEP, *window, value=0.01),
            _token(FaultKind.ODOMETER_SLIP, *window, value=0.15),
        ]
    )


@dataclass(frozen=True)
class LibraryEntry:
    spec: Callable[[float], str]  # duration (s) -> fault spec
    description: str


LIBRARY: dict[str, LibraryEntry] = {
    "clean": LibraryEntry(_clean, "no injected fault (the reference)"),
    "gnss_outage_120s": LibraryEntry(_gnss_outage_120s, "no GNSS fix for 120 s"),
    "gnss_multipath": LibraryEntry(_gnss_multipath, "GNSS jumps of 10, 25, 40 and 50 m, 5 s each"),
    "gnss_denied_canopy": LibraryEntry(
        _gnss_denied_canopy, "150 s of 15 s outages alternating with 15 s of 3 m-biased fixes"
    ),
    "radar_blackout_30s": LibraryEntry(_radar_blackout_30s, "no radar scan for 30 s"),
    "radar_degraded": LibraryEntry(_radar_degraded, "rain: radar SNR 15 dB lower for 90 s"),
    "gyro_bias_step": LibraryEntry(_gyro_bias_step, "gyro bias steps by 0.02 rad/s, to the end"),
    "wheel_slip": LibraryEntry(_wheel_slip, "mud: odometer reads 30 % long for 60 s"),
    "odometer_dead": LibraryEntry(_odometer_dead, "no odometer sample from onset to the end"),
    "all_but_radar": LibraryEntry(_all_but_radar, "GNSS, gyro and odometer silent for 60 s"),
    "everything_degraded": LibraryEntry(
        _everything_degraded,
        "90 s of 3 m GNSS bias, radar -10 dB, gyro bias 0.01 rad/s, 15 % wheel slip",
    ),
}

FAULTS_HELP = (
    "fault scenarios: groups separated by ';'. A group is 'all' or library names separated by "
    f"commas ({', '.join(LIBRARY)}), or one custom scenario in the simulate --faults syntax, "
    "optionally named NAME=SPEC. Example: 'clean,gnss_multipath; mud=odometer_slip@60-90:0.5'"
)


@dataclass(frozen=True)
class FaultScenario:
    name: str
    spec: str  # resolved for the run's duration
    faults: tuple[Fault, ...]


def _written_window(token: str) -> tuple[float, float | None] | None:
    """(start, end) as written in a fault token (end None: open-ended); None if unreadable."""
    window = token.partition("@")[2].partition(":")[0]
    start, dash, end = window.partition("-")
    try:
        return float(start), float(end) if dash else None
    except ValueError:
        return None  # parse_faults names the problem


def check_spec(name: str, spec: str, duration: float) -> tuple[Fault, ...]:
    """Parse `spec` and insist that every window lies inside [0, duration]."""
    for token in (t.strip() for t in spec.split(",") if t.strip()):
        start, end = _written_window(token) or (0.0, None)
        if start >= duration or (end is not None and end > duration + 1e-9):
            raise ConfigError(f"--faults {name}: '{token}' lies outside the run (0-{duration:g} s)")
    try:
        return tuple(parse_faults(spec, duration))
    except FaultSpecError as exc:
        raise ConfigError(f"--faults {name}: {exc}") from None


def library_scenario(name: str, duration: float) -> FaultScenario:
    if name not in LIBRARY:
        raise ConfigError(f"--faults: unknown scenario '{name}' (known: all, {', '.join(LIBRARY)})")
    spec = LIBRARY[name].spec(duration)
    return FaultScenario(name, spec, check_spec(name, spec, duration))


def _custom_scenario(group: str, index: int, duration: float) -> FaultScenario:
    name, eq, spec = group.partition("=")
    if not eq or "@" in name:
        name, spec = f"custom{index}", group
    name, spec = name.strip(), spec.strip()
    if not CUSTOM_NAME.match(name) or name in LIBRARY or name == "all":
        raise ConfigError(
            f"--faults: bad custom scenario name '{name}' (letters, digits, '_' or '-', "
            "and not a library name)"
        )
    for token in spec.split(","):
        if "@" not in token:
            raise ConfigError(
                f"--faults: '{token.strip()}' is not a fault (kind@start-end[:value]); separate "
                "library names from custom specs with ';'"
            )
    return FaultScenario(name, spec, check_spec(name, spec, duration))


def resolve_scenarios(text: str, duration: float) -> list[FaultScenario]:
    """The `--faults` list as scenarios, in the order given, without duplicates."""
    found: dict[str, FaultScenario] = {}
    customs = 0
    for group in (g.strip() for g in text.split(";")):
        if not group:
            continue
        if "@" in group:
            customs += 1
            chosen = [_custom_scenario(group, customs, duration)]
        else:
            names = [n.strip() for n in group.split(",") if n.strip()]
            names = [m for n in names for m in (LIBRARY if n == "all" else [n])]
            chosen = [library_scenario(n, duration) for n in names]
        for scenario in chosen:
            if found.get(scenario.name, scenario).spec != scenario.spec:
                raise ConfigError(f"--faults: scenario '{scenario.name}' given twice")
            found.setdefault(scenario.name, scenario)
    if not found:
        raise ConfigError("--faults: no scenario given")
    return list(found.values())


def parse_estimators(text: str | None) -> tuple[str, ...]:
    if text is None:
        return ESTIMATORS
    names = [n.strip() for n in text.split(",") if n.strip()]
    unknown = [n for n in names if n not in ESTIMATORS]
    if unknown or not names:
        what = f"unknown estimator '{unknown[0]}'" if unknown else "no estimator given"
        raise ConfigError(f"--estimators: {what} (known: {', '.join(ESTIMATORS)})")
    return tuple(dict.fromkeys(names))


def dask_available() -> bool:
    return importlib.util.find_spec("distributed") is not None


def parse_executor(text: str | None) -> str | None:
    """None for local worker processes, else the dask scheduler address (tcp://HOST:PORT)."""
    if not text:
        return None
    host, colon, port = text.removeprefix(DASK_PREFIX).rpartition(":")
    if not text.startswith(DASK_PREFIX) or not colon or not host or not port.isdigit():
        raise ConfigError(f"--executor: expected dask://HOST:PORT, got '{text}'")
    if not dask_available():
        raise ConfigError(
            f"--executor {text}: dask is not installed (pip install 'radarslam[dask]')"
        )
    return f"tcp://{host}:{port}"


def parse_rerun(text: str | None) -> str | None:
    """The `--rerun` option as an absolute file template with {scenario} and {seed} (workers may
    run in another folder), or None."""
    if not text:
        return None
    if text in ("spawn", "serve"):
        raise ConfigError(f"--rerun {text}: a sweep writes one file per run (give a folder)")
    path = Path(text).expanduser().absolute()
    template = str(path) if text.endswith(".rrd") else str(path / RERUN_FILE)
    try:
        fields = {name for _, name, _, _ in string.Formatter().parse(template) if name is not None}
    except ValueError as exc:
        raise ConfigError(f"--rerun: bad template '{text}': {exc}") from None
    if fields != RERUN_FIELDS:
        raise ConfigError(
            f"--rerun: '{text}' must name each run: give a folder, or a FILE.rrd template with "
            "{scenario} and {seed} and no other field"
        )
    check_writable(Path(template).parent)
    return template


# ---------------------------------------------------------------------------------------------
# The plan


@dataclass(frozen=True)
class Unit:
    scenario: str
    spec: str
    seed: int

    @property
    def key(self) -> str:
        return f"{self.scenario}__seed{self.seed}"


@dataclass(frozen=True)
class UnitJob:
    """Everything a worker needs for one unit (picklable)."""

    unit: Unit
    scene: ScenarioName
    duration: float
    estimators: tuple[str, ...]
    out: Path
    rerun: str | None = None  # recording file template (see `parse_rerun`)


@dataclass(frozen=True)
class SweepPlan:
    scene: ScenarioName
    out: Path
    scenarios: tuple[FaultScenario, ...]
    seeds: int
    duration: float = DEFAULT_DURATION
    estimators: tuple[str, ...] = ESTIMATORS
    workers: int = 2
    dask_address: str | None = None
    resume: bool = False
    force: bool = False
    retries: int = RETRIES
    rerun: str | None = None

    @property
    def units(self) -> list[Unit]:
        return [Unit(s.name, s.spec, k) for s in self.scenarios for k in range(self.seeds)]

    def job(self, unit: Unit) -> UnitJob:
        return UnitJob(unit, self.scene, self.duration, self.estimators, self.out, self.rerun)

    def fixed(self) -> dict[str, Any]:
        """The options every unit of one sweep folder shares."""
        return {
            "scene": self.scene.value,
            "duration": self.duration,
            "estimators": list(self.estimators),
        }


def plan_sweep(
    scene: ScenarioName,
    out: Path,
    faults: str = "all",
    seeds: int = 10,
    duration: float = DEFAULT_DURATION,
    estimators: str | None = None,
    workers: int = 2,
    executor: str | None = None,
    resume: bool = False,
    force: bool = False,
    rerun: str | None = None,
) -> SweepPlan:
    """Check every option before any work starts."""
    if not duration > 0 or not math.isfinite(duration):
        raise ConfigError(f"--duration must be positive, got {duration:g}")
    if seeds < 1 or workers < 1:
        raise ConfigError("--seeds and --workers must be at least 1")
    scenarios = resolve_scenarios(faults, duration)
    for s in scenarios:
        SimulationConfig(scenario=scene, duration=duration, faults=s.spec)
    plan = SweepPlan(
        scene,
        out,
        tuple(scenarios),
        seeds,
        duration,
        parse_estimators(estimators),
        workers,
        parse_executor(executor),
        resume,
        force,
        rerun=parse_rerun(rerun),
    )
    _check_out(plan)
    return plan


def _check_out(plan: SweepPlan) -> None:
    out = plan.out
    if plan.resume and plan.force:
        raise ConfigError("--resume and --force exclude each other")
    if out.exists() and not out.is_dir():
        raise RadarSlamError(f"{out} exists and is not a folder")
    check_writable(out)
    if not out.exists() or not any(out.iterdir()):
        return
    if not (plan.resume or plan.force):
        raise RadarSlamError(f"{out} exists (use --resume to continue its sweep, --force to redo)")
    if plan.resume:
        try:
            fixed = json.loads((out / SWEEP_FILE).read_text())
        except (OSError, ValueError):
            raise RadarSlamError(f"{out} holds no dropout sweep ({SWEEP_FILE} missing)") from None
        for key, value in plan.fixed().items():
            if fixed.get(key) != value:
                raise ConfigError(
                    f"--resume: {out} was swept with {key} {fixed.get(key)}, not {value}"
                )


# ---------------------------------------------------------------------------------------------
# One unit (runs in a worker)


def simulate_bag(cfg: SimulationConfig, out: Path) -> None:
    from radarslam.simulation import simulate

    simulate(cfg, out)


def estimate(bag: Path, estimators: Sequence[str]) -> dict[str, EstimatorRunLike]:
    from radarslam.estimators import run_estimators

    return dict(run_estimators(bag, estimators))


def bag_faults(bag: Path) -> list[dict[str, Any]]:
    """The fault windows the simulator recorded in the bag's scenario.yaml."""
    import yaml

    from radarslam.datasets.rosbag import SCENARIO_FILE

    return list(yaml.safe_load((bag / SCENARIO_FILE).read_text()).get("faults") or [])


def describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def failure(exc: BaseException) -> dict[str, str]:
    """A failed step as recorded in a unit's file: one line, plus the innermost frames."""
    return {"error": describe(exc), "traceback": traceback.format_exc(limit=-TRACEBACK_FRAMES)}


@dataclass(frozen=True)
class Recording:
    """Where and under which name a unit's Rerun recording goes."""

    path: Path
    name: str  # holds the scenario and the seed
    spec: str


def recording_of(job: UnitJob) -> Recording | None:
    if job.rerun is None:
        return None
    unit = job.unit
    path = Path(job.rerun.format(scenario=unit.scenario, seed=unit.seed))
    return Recording(path, f"dropout {unit.scenario} seed{unit.seed}", unit.spec)


def estimate_recorded(
    bag: Path, estimators: Sequence[str], recording: Recording
) -> dict[str, EstimatorRunLike]:
    """`estimate`, also writing the unit's Rerun recording (`radarslam.slam_viz.SweepLogger`)."""
    from radarslam.estimators import run_estimators
    from radarslam.slam_viz import SweepLogger
    from viz.rerun_log import make_sink

    recording.path.parent.mkdir(parents=True, exist_ok=True)
    title = f"{recording.name}: {recording.spec or 'no injected fault'}"
    with make_sink(recording.path, recording_name=recording.name) as sink:
        logger = SweepLogger(sink, title, bag_faults(bag))
        return dict(run_estimators(bag, estimators, _SweepObserver(logger, estimators)))


@dataclass
class _SweepObserver:
    """Samples the estimators' tracks into the recording as the pass goes."""

    logger: Any
    estimators: Sequence[str]

    def after(self, run: Any, local: Any) -> None:
        if self.logger.due(run.now):
            self.logger.sample(run, _tracks(run, local, self.estimators), self._supervised)

    def finished(self, run: Any, local: Any) -> None:
        self.logger.finish(run, _tracks(run, local, self.estimators), self._supervised)

    @property
    def _supervised(self) -> bool:
        return "supervised" in self.estimators


def _tracks(run: Any, local: Any, estimators: Sequence[str]) -> dict[str, tuple[float, float]]:
    """Current positions of the estimators other than the supervised output."""
    found: dict[str, Any] = {}
    if run.backend.estimates:
        found["graph"] = (run.backend.estimates[-1].x, run.backend.estimates[-1].y)
    if local.start is not None:
        ekf = local.ekf.pose()
        found |= {
            "ekf": (ekf.x, ekf.y),
            "radar_odometry": local.radar,
            "dead_reckoning": local.dead,
        }
    return {n: (float(xy[0]), float(xy[1])) for n, xy in found.items() if n in estimators}


Failed = dict[str, str]


def _estimate_all(
    bag: Path, names: Sequence[str], recording: Recording | None = None
) -> dict[str, EstimatorRunLike | Failed]:
    """Runs by estimator, or their failure; a failing call is repeated per estimator (without
    the recording: a failed one keeps its temporary name)."""
    try:
        runs = (
            estimate(bag, names) if recording is None else estimate_recorded(bag, names, recording)
        )
    except Exception as exc:
        if recording is not None:
            return _estimate_all(bag, names)
        if len(names) == 1:
            return {names[0]: failure(exc)}
        return {n: r for name in names for n, r in _estimate_all(bag, [name]).items()}
    return {n: runs.get(n, {"error": "no result returned"}) for n in names}


def _result(run: EstimatorRunLike | Failed, faults: list[dict[str, Any]]) -> dict[str, Any]:
    from radarslam.dropout_report import estimator_result

    if isinstance(run, dict):
        return run
    try:
        return estimator_result(run, faults)
    except Exception as exc:  # malformed output of one estimator
        return failure(exc)


def work_path(out: Path, unit: Unit) -> Path:
    return out / WORK_DIR / unit.key


def run_path(out: Path, unit: Unit) -> Path:
    return out / RUNS_DIR / f"{unit.key}.json"


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def run_unit(job: UnitJob) -> dict[str, Any]:
    """Simulate one (scenario, seed), run the estimators on the bag, write and return the record.

    The work folder exists exactly while the unit runs, so a worker that dies leaves it behind.
    """
    unit, work = job.unit, work_path(job.out, job.unit)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    record: dict[str, Any] = {
        "scenario": unit.scenario,
        "seed": unit.seed,
        "spec": unit.spec,
        "scene": job.scene.value,
        "duration": job.duration,
        "estimators": list(job.estimators),
        "faults": [],
        "error": None,
        "simulate_s": None,
        "estimate_s": None,
        "results": {},
    }
    try:
        start = time.perf_counter()
        cfg = SimulationConfig(
            scenario=job.scene, seed=unit.seed, duration=job.duration, faults=unit.spec
        )
        simulate_bag(cfg, work / "bag")
        record["faults"] = bag_faults(work / "bag")
        record["simulate_s"] = time.perf_counter() - start
        runs = _estimate_all(work / "bag", job.estimators, recording_of(job))
        record["estimate_s"] = time.perf_counter() - start - record["simulate_s"]
        record["results"] = {name: _result(run, record["faults"]) for name, run in runs.items()}
    except Exception as exc:
        record.update(failure(exc))
    finally:
        shutil.rmtree(work, ignore_errors=True)
    write_atomic(run_path(job.out, unit), json.dumps(record))
    return record


def load_record(out: Path, unit: Unit, estimators: Sequence[str]) -> dict[str, Any] | None:
    """A finished unit's record, or None when missing or made for another spec/estimator set."""
    try:
        record = json.loads(run_path(out, unit).read_text())
    except (OSError, ValueError):
        return None
    if record.get("spec") != unit.spec or record.get("estimators") != list(estimators):
        return None
    return record


# ---------------------------------------------------------------------------------------------
# The sweep

Progress = Callable[[int, int, str], None]
ExecutorFactory = Callable[[], Executor]


@dataclass
class SweepResult:
    out: Path
    report: Path
    units: int
    resumed: int  # units found finished in DIR
    failed: int  # units or estimator runs that ended with an error
    lost: dict[str, str] = field(default_factory=dict)  # unit key -> error, after all retries
    seconds: float = 0.0


@contextmanager
def executors(plan: SweepPlan) -> Iterator[ExecutorFactory]:
    """Yields a function making a fresh executor (a broken process pool cannot be reused)."""
    if plan.dask_address is None:
        yield lambda: ProcessPoolExecutor(max_workers=plan.workers)
        return
    from distributed import Client

    try:
        client = Client(plan.dask_address, timeout=DASK_CONNECT_TIMEOUT)
    except (OSError, TimeoutError) as exc:
        raise RadarSlamError(
            f"cannot reach the dask scheduler {plan.dask_address}: {exc}"
        ) from None
    try:
        yield lambda: client.get_executor(pure=False)
    finally:
        client.close()


def _prepare_out(plan: SweepPlan) -> None:
    if plan.force:
        for name in (RUNS_DIR, WORK_DIR, "figures"):
            shutil.rmtree(plan.out / name, ignore_errors=True)
        for name in (SWEEP_FILE, "report.json", "report.md"):
            (plan.out / name).unlink(missing_ok=True)
    (plan.out / RUNS_DIR).mkdir(parents=True, exist_ok=True)
    write_atomic(plan.out / SWEEP_FILE, json.dumps(plan.fixed(), indent=2))


class _Driver:
    """Submits units, collects records, resubmits the units of lost workers.

    A failed future counts as an attempt of its unit, except when a process pool broke before the
    unit had started (its work folder absent) while another unit, which had, was charged.
    """

    def __init__(self, plan: SweepPlan, progress: Progress | None) -> None:
        self.plan = plan
        self.progress = progress
        self.records: dict[Unit, dict[str, Any]] = {}
        self.lost: dict[Unit, str] = {}
        self.attempts: Counter[Unit] = Counter()

    def tick(self, text: str) -> None:
        if self.progress:
            self.progress(len(self.records) + len(self.lost), len(self.plan.units), text)

    def run(self, units: list[Unit], factory: ExecutorFactory) -> None:
        pending = units
        while pending:
            pending = self._round(pending, factory())

    def _round(self, units: list[Unit], executor: Executor) -> list[Unit]:
        futures: dict[Future, Unit] = {}
        unsent: list[Unit] = []
        failures: list[tuple[Unit, Exception, bool]] = []
        try:
            for i, unit in enumerate(units):
                try:
                    futures[executor.submit(run_unit, self.plan.job(unit))] = unit
                except BrokenExecutor:  # a worker already died: the rest wait for the next pool
                    unsent = units[i:]
                    break
            for future in as_completed(futures):
                unit = futures[future]
                try:
                    record = future.result()
                except Exception as exc:
                    failures.append((unit, exc, self._started(unit)))
                    continue
                self._keep(unit, record)
                self.tick(unit.key)
        except BaseException:
            for future in futures:
                future.cancel()
            executor.shutdown(wait=False)
            raise
        executor.shutdown(wait=True)
        return unsent + self._retry(failures)

    def _started(self, unit: Unit) -> bool:
        work = work_path(self.plan.out, unit)
        started = work.exists()
        shutil.rmtree(work, ignore_errors=True)
        return started

    def _retry(self, failures: list[tuple[Unit, Exception, bool]]) -> list[Unit]:
        someone_charged = any(started for _, _, started in failures)
        again = []
        for unit, exc, started in failures:
            if started or not someone_charged or not isinstance(exc, BrokenExecutor):
                self.attempts[unit] += 1
                if self.attempts[unit] > self.plan.retries:
                    self.lost[unit] = describe(exc)
                    self.tick(unit.key)
                    continue
            again.append(unit)
        return again

    def _keep(self, unit: Unit, record: dict[str, Any]) -> None:
        path = run_path(self.plan.out, unit)
        if not path.exists():  # a remote worker that does not share DIR
            write_atomic(path, json.dumps(record))
        self.records[unit] = record


def run_sweep(
    plan: SweepPlan,
    progress: Progress | None = None,
    executor_factory: ExecutorFactory | None = None,
) -> SweepResult:
    """Run every unit not finished yet, then write the report and figures."""
    from radarslam.dropout_report import write_report

    start = time.perf_counter()
    _prepare_out(plan)
    driver = _Driver(plan, progress)
    todo = []
    for unit in plan.units:
        record = load_record(plan.out, unit, plan.estimators) if plan.resume else None
        if record is None:
            todo.append(unit)
        else:
            driver.records[unit] = record
    resumed = len(driver.records)
    driver.tick("")
    if executor_factory is not None:
        driver.run(todo, executor_factory)
    elif todo:
        with executors(plan) as factory:
            driver.run(todo, factory)
    shutil.rmtree(plan.out / WORK_DIR, ignore_errors=True)
    lost = {u.key: text for u, text in driver.lost.items()}
    report, failed = write_report(plan, [driver.records.get(u) for u in plan.units], lost)
    return SweepResult(
        plan.out, report, len(plan.units), resumed, failed, lost, time.perf_counter() - start
    )
