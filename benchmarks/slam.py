"""SLAM accuracy per sensor combination, on simulated orchard and urban runs with consumer GNSS.

For each (scenario, radar) it simulates one run (GNSS sigma 2 m at 1 Hz, as a consumer receiver)
and runs `radarslam slam` with each sensor combination, printing ATE RMSE (after SE(2)
alignment, of the online output), KITTI drift, tree map RMSE, association precision and the
speed. It also prints the ATE of the GNSS fixes alone, and the ATE with multipath jumps of 30 m
on about 5 % of the fixes against the clean run.

Under each row, the run's time per scan by stage (wall time, exclusive: a stage called from
another counts for itself): bag reading, radar front-end, tree landmarks, loop closures, factor
graph, EKF, health monitor, supervisor, output files, and the rest of the pipeline. The timers
wrap the stages' public methods: about 0.4 us per call, a million calls in a 10-minute run.

    python benchmarks/slam.py [--minutes M] [--radar k2pi|navtech|phaser|all]
                              [--scenario orchard|urban|all] [--combinations "radar only,all"]
                              [--no-multipath] [--cpu]

`--combinations` picks rows by name (Navtech runs are long: a 10-minute bag holds 2400 scans).
`--radar phaser` (not in `all`) runs the phased-array radar, whose stops give trees but no
odometry: its rows are the combinations without radar odometry.
`--cpu` times stages and runs in process CPU time instead of wall time: on a shared machine the
wall clock also counts the time other processes hold the core (the timers then cost about 1 us
a call, not 0.4).
"""

from __future__ import annotations

import os
import sys

# Keep this folder off the import path (its file names shadow the packages).
sys.path = [
    p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))
]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy loads

import argparse  # noqa: E402
import functools  # noqa: E402
import importlib  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from collections import defaultdict  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

import radarslam.slam  # noqa: E402
from radarslam.config import (  # noqa: E402
    RadarKind,
    RadarOptions,
    Sensor,
    SimulationConfig,
    SlamConfig,
)
from radarslam.datasets import open_dataset  # noqa: E402
from radarslam.runtime import keep_freed_memory  # noqa: E402
from radarslam.simulation import simulate  # noqa: E402
from radarslam.slam import GnssConverter, dataset_datum  # noqa: E402
from radarslam.types import GnssFix, GroundTruthPose  # noqa: E402
from sim.scenarios import ScenarioName  # noqa: E402
from sim.sensors import GnssParams  # noqa: E402

RADAR, GYRO, ODOMETER = Sensor.RADAR, Sensor.GYRO, Sensor.ODOMETER
COMBINATIONS = {
    "radar only": [RADAR],
    "radar + GNSS": [RADAR, Sensor.GNSS],  # no wheels, no gyro: a boat, or both failed
    "radar+gyro+odometer": [RADAR, GYRO, ODOMETER],
    "+ landmarks": [RADAR, GYRO, ODOMETER, Sensor.LANDMARKS],
    "+ GNSS (no landmarks)": [RADAR, GYRO, ODOMETER, Sensor.GNSS],
    "all": list(Sensor),
}
PHASER_COMBINATIONS = {
    "gyro+odometer": [GYRO, ODOMETER],
    "+ landmarks": [GYRO, ODOMETER, Sensor.LANDMARKS],
    "+ GNSS (no landmarks)": [GYRO, ODOMETER, Sensor.GNSS],
    "all": [Sensor.LANDMARKS, GYRO, ODOMETER, Sensor.GNSS],
}
CONSUMER_GNSS = GnssParams(rate_hz=1.0, noise_sigma=2.0, multipath_events_per_min=0.0)
# 30 m jumps lasting 4 s, 0.75 per minute: about 5 % of the fixes.
MULTIPATH_GNSS = GnssParams(
    rate_hz=1.0, noise_sigma=2.0, multipath_events_per_min=0.75, multipath_jump_m=(30.0, 30.0)
)


# stage: (module, class, methods); a stage's own time excludes the other stages it calls, but
# loop closures keep the registrations they run (the odometry front-end's) as their own.
STAGES = {
    "front-end": ("frontend.odometry", "RadarOdometry", ["process"]),
    "landmarks": ("radarslam.landmarks", "LandmarkExtractor", ["push"]),
    "loops": ("radarslam.loops", "LoopDetector", ["push"]),
    "back-end": ("backend.slam", "RadarSlam", [
        "add_gyro", "add_odometer", "add_gnss", "add_scan", "add_loop", "observe_pair", "reseed",
        "advance", "due", "finish", "smoothed", "landmark_map", "landmark_covariances",
    ]),
    "EKF": ("fusion.ekf", "FallbackEkf", [
        "process_gyro", "process_odometer", "process_gnss", "clone", "update_relative",
        "update_landmarks", "seed", "predict_to", "pose", "pose_at",
    ]),
    "health": ("fusion.health", "HealthMonitor", [
        "observe", "observe_gyro", "observe_odometer", "observe_gnss", "observe_radar_odometry",
        "observe_scan", "report_nis", "report_check", "tick", "state",
    ]),
    "supervisor": ("radarslam.supervision", "SupervisionRig", [
        "gyro", "odometer", "gnss", "scan", "graph", "tick", "prior_for_graph",
    ]),
    "bag": ("radarslam.datasets.rosbag", "BagDataset", ["summary"]),
}  # fmt: skip
OPAQUE = {"loops"}


class StageTimer:
    """Exclusive wall time per stage, from wrappers installed on the stages' classes."""

    def __init__(self, clock=time.perf_counter) -> None:
        self.clock = clock
        self.seconds: dict[str, float] = defaultdict(float)
        self._inner: list[float] = []  # time spent in nested stages, per open call
        self._opaque = 0

    def install(self) -> None:
        for stage, (module, name, methods) in STAGES.items():
            try:
                cls = getattr(importlib.import_module(module), name)
            except (ImportError, AttributeError):
                continue  # a stage this version of the pipeline does not have
            for method in methods:
                if hasattr(cls, method):
                    setattr(cls, method, self._timed(stage, getattr(cls, method)))
        reader = importlib.import_module("radarslam.datasets.rosbag").BagDataset
        reader.records = self._timed_iterator("bag", reader.records)
        radarslam.slam.write_outputs = self._timed("outputs", radarslam.slam.write_outputs)

    def reset(self) -> None:
        self.seconds.clear()

    def _timed(self, stage: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            if self._opaque:
                return fn(*args, **kwargs)
            self._opaque += stage in OPAQUE
            self._inner.append(0.0)
            start = self.clock()
            try:
                return fn(*args, **kwargs)
            finally:
                elapsed = self.clock() - start
                self.seconds[stage] += elapsed - self._inner.pop()
                if self._inner:
                    self._inner[-1] += elapsed
                self._opaque -= stage in OPAQUE

        return timed

    def _timed_iterator(self, stage: str, fn):
        @functools.wraps(fn)
        def timed(*args, **kwargs):
            items = iter(fn(*args, **kwargs))
            step = self._timed(stage, lambda: next(items, StopIteration))
            while (item := step()) is not StopIteration:
                yield item

        return timed

    def line(self, total: float, scans: int) -> str:
        parts = sorted(self.seconds.items(), key=lambda kv: -kv[1])
        other = total - sum(self.seconds.values())
        cells = [f"{name} {1000 * s / scans:.1f}" for name, s in parts if s > 0]
        unit = "CPU ms/scan" if self.clock is time.process_time else "ms/scan"
        return f"{unit}: " + ", ".join([*cells, f"other {1000 * other / scans:.1f}"])


TIMER = StageTimer()


def simulated(folder: Path, scenario: ScenarioName, radar: RadarKind, minutes: float, gnss):
    bag = folder / f"{scenario.value}-{radar.value}-{id(gnss)}"
    cfg = SimulationConfig(
        scenario=scenario, seed=21, duration=60.0 * minutes,
        radar=RadarOptions(kind=radar), gnss=gnss,
    )  # fmt: skip
    simulate(cfg, bag)
    return bag


def gnss_alone_ate(bag: Path) -> float:
    """RMSE of the raw fixes (in the local ENU frame) against the true positions."""
    reader = open_dataset(bag)
    converter = GnssConverter(dataset_datum(reader.summary()), 0.0)
    fixes, truth = [], []
    for r in reader.records():
        if isinstance(r, GnssFix) and (p := converter.convert(r)) is not None:
            fixes.append((p.t, p.east, p.north))
        elif isinstance(r, GroundTruthPose):
            truth.append((r.t, r.x, r.y))
    f, g = np.array(fixes), np.array(truth)
    gx, gy = np.interp(f[:, 0], g[:, 0], g[:, 1]), np.interp(f[:, 0], g[:, 0], g[:, 2])
    return float(np.sqrt(np.mean((f[:, 1] - gx) ** 2 + (f[:, 2] - gy) ** 2)))


def run(bag: Path, sensors: list[Sensor], folder: Path) -> tuple[dict, float, int]:
    TIMER.reset()
    start = TIMER.clock()
    out = radarslam.slam.run_slam(bag, folder / "out", SlamConfig(sensors=sensors), force=True)
    return out.metrics or {}, TIMER.clock() - start, out.scans


def fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(
    scenario: ScenarioName,
    radar: RadarKind,
    minutes: float,
    combinations: list[str],
    multipath: bool = True,
) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bag = simulated(folder, scenario, radar, minutes, CONSUMER_GNSS)
        print(f"\n{scenario.value} / {radar.value}, {minutes:g} min, GNSS 2 m at 1 Hz")
        print(f"  GNSS alone: ATE {gnss_alone_ate(bag):.2f} m")
        print(f"  {'sensors':24s} {'ATE m':>7s} {'smooth':>7s} {'KITTI %':>8s} {'deg/100m':>9s} "
              f"{'map m':>7s} {'assoc':>7s} {'scans/s':>8s} {'x real time':>11s}")  # fmt: skip
        ate = {}
        rows = rows_for(radar)
        for name in combinations:
            m, seconds, scans = run(bag, rows[name], folder)
            ate[name] = m.get("ate_rmse")
            print(
                f"  {name:24s} {fmt(m.get('ate_rmse'), '7.3f')} "
                f"{fmt(m.get('ate_rmse_smoothed'), '7.3f')} "
                f"{fmt(m.get('kitti_t_pct'), '8.2f')} {fmt(m.get('kitti_r_deg_per_100m'), '9.2f')} "
                f"{fmt(m.get('map_rmse'), '7.3f')} {fmt(m.get('association_precision'), '7.2%')} "
                f"{scans / seconds:8.1f} {60 * minutes / seconds:11.1f}"
            )
            print(f"      {TIMER.line(seconds, scans)}")
        if not multipath or "all" not in ate:
            return
        jumpy = simulated(folder, scenario, radar, minutes, MULTIPATH_GNSS)
        m, _, _ = run(jumpy, rows["all"], folder)
        clean = ate["all"]
        if clean and m.get("ate_rmse") is not None:
            rise = 100 * (m["ate_rmse"] / clean - 1)
            print(
                f"  all, 30 m multipath on ~5 % of fixes: ATE {m['ate_rmse']:.3f} m ({rise:+.0f} %)"
            )


def rows_for(radar: RadarKind) -> dict[str, list[Sensor]]:
    return PHASER_COMBINATIONS if radar is RadarKind.PHASER else COMBINATIONS


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--radar", default="all", choices=["all", "k2pi", "navtech", "phaser"])
    parser.add_argument("--scenario", default="all", choices=["all", "orchard", "urban"])
    parser.add_argument("--combinations", help="rows, by name, comma-separated (default: all)")
    parser.add_argument("--no-multipath", action="store_true", help="skip the multipath run")
    parser.add_argument("--cpu", action="store_true", help="time in process CPU time, not wall")
    args = parser.parse_args()
    keep_freed_memory()  # as the CLI does
    radars = [RadarKind.K2PI, RadarKind.NAVTECH] if args.radar == "all" else [RadarKind(args.radar)]
    known = rows_for(radars[0])
    combinations = [c.strip() for c in (args.combinations or ",".join(known)).split(",")]
    unknown = [c for c in combinations if c not in known]
    if unknown:
        parser.error(f"unknown combination {unknown[0]!r}; known: {', '.join(known)}")
    if args.cpu:
        TIMER.clock = time.process_time
    TIMER.install()
    scenarios = (
        [ScenarioName.ORCHARD, ScenarioName.URBAN]
        if args.scenario == "all"
        else [ScenarioName(args.scenario)]
    )
    for scenario in scenarios:
        for radar in radars:
            table(scenario, radar, args.minutes, combinations, not args.no_multipath)


if __name__ == "__main__":
    main()
