"""SLAM accuracy per sensor combination, on simulated orchard and urban runs with consumer GNSS.

For each (scenario, radar) it simulates one run (GNSS sigma 2 m at 1 Hz, as a consumer receiver)
and runs `radarslam slam` with each sensor combination, printing ATE RMSE (after SE(2)
alignment, of the online output), KITTI drift, tree map RMSE, association precision and the
speed. It also prints the ATE of the GNSS fixes alone, and the ATE with multipath jumps of 30 m
on about 5 % of the fixes against the clean run.

    python benchmarks/slam.py [--minutes M] [--radar k2pi|navtech|all]
                              [--scenario orchard|urban|all]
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
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from radarslam.config import (  # noqa: E402
    RadarKind,
    RadarOptions,
    Sensor,
    SimulationConfig,
    SlamConfig,
)
from radarslam.datasets import open_dataset  # noqa: E402
from radarslam.simulation import simulate  # noqa: E402
from radarslam.slam import GnssConverter, dataset_datum, run_slam  # noqa: E402
from radarslam.types import GnssFix, GroundTruthPose  # noqa: E402
from sim.scenarios import ScenarioName  # noqa: E402
from sim.sensors import GnssParams  # noqa: E402

RADAR, GYRO, ODOMETER = Sensor.RADAR, Sensor.GYRO, Sensor.ODOMETER
COMBINATIONS = {
    "radar only": [RADAR],
    "radar+gyro+odometer": [RADAR, GYRO, ODOMETER],
    "+ landmarks": [RADAR, GYRO, ODOMETER, Sensor.LANDMARKS],
    "+ GNSS (no landmarks)": [RADAR, GYRO, ODOMETER, Sensor.GNSS],
    "all": list(Sensor),
}
CONSUMER_GNSS = GnssParams(rate_hz=1.0, noise_sigma=2.0, multipath_events_per_min=0.0)
# 30 m jumps lasting 4 s, 0.75 per minute: about 5 % of the fixes.
MULTIPATH_GNSS = GnssParams(
    rate_hz=1.0, noise_sigma=2.0, multipath_events_per_min=0.75, multipath_jump_m=(30.0, 30.0)
)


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
    start = time.perf_counter()
    out = run_slam(bag, folder / "out", SlamConfig(sensors=sensors), force=True)
    return out.metrics or {}, time.perf_counter() - start, out.scans


def fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


def table(scenario: ScenarioName, radar: RadarKind, minutes: float) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        bag = simulated(folder, scenario, radar, minutes, CONSUMER_GNSS)
        print(f"\n{scenario.value} / {radar.value}, {minutes:g} min, GNSS 2 m at 1 Hz")
        print(f"  GNSS alone: ATE {gnss_alone_ate(bag):.2f} m")
        print(f"  {'sensors':24s} {'ATE m':>7s} {'smooth':>7s} {'KITTI %':>8s} {'deg/100m':>9s} "
              f"{'map m':>7s} {'assoc':>7s} {'scans/s':>8s} {'x real time':>11s}")  # fmt: skip
        ate = {}
        for name, sensors in COMBINATIONS.items():
            m, seconds, scans = run(bag, sensors, folder)
            ate[name] = m.get("ate_rmse")
            print(
                f"  {name:24s} {fmt(m.get('ate_rmse'), '7.3f')} "
                f"{fmt(m.get('ate_rmse_smoothed'), '7.3f')} "
                f"{fmt(m.get('kitti_t_pct'), '8.2f')} {fmt(m.get('kitti_r_deg_per_100m'), '9.2f')} "
                f"{fmt(m.get('map_rmse'), '7.3f')} {fmt(m.get('association_precision'), '7.2%')} "
                f"{scans / seconds:8.1f} {60 * minutes / seconds:11.1f}"
            )
        jumpy = simulated(folder, scenario, radar, minutes, MULTIPATH_GNSS)
        m, _, _ = run(jumpy, COMBINATIONS["all"], folder)
        clean = ate["all"]
        if clean and m.get("ate_rmse") is not None:
            rise = 100 * (m["ate_rmse"] / clean - 1)
            print(
                f"  all, 30 m multipath on ~5 % of fixes: ATE {m['ate_rmse']:.3f} m ({rise:+.0f} %)"
            )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--radar", default="all", choices=["all", "k2pi", "navtech"])
    parser.add_argument("--scenario", default="all", choices=["all", "orchard", "urban"])
    args = parser.parse_args()
    radars = [RadarKind.K2PI, RadarKind.NAVTECH] if args.radar == "all" else [RadarKind(args.radar)]
    scenarios = (
        [ScenarioName.ORCHARD, ScenarioName.URBAN]
        if args.scenario == "all"
        else [ScenarioName(args.scenario)]
    )
    for scenario in scenarios:
        for radar in radars:
            table(scenario, radar, args.minutes)


if __name__ == "__main__":
    main()
