"""Radar odometry accuracy on the simulator, side by side with the K2Pi paper.

Prints the paper's Tables 2-4 statistics (iqr of the per-pair errors of phi, dx, dy) for exp1-exp4
next to ours, the KITTI drift on a 10-minute Navtech urban drive and on the orchard, and the error
against speed from 1 to 15 m/s on the K2Pi (one revolution per second).

    python benchmarks/odometry.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

# benchmarks/ holds files named like the packages (sim.py, frontend.py): keep it off the path.
sys.path = [
    p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))
]
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from frontend.odometry import RadarOdometry  # noqa: E402
from frontend.postprocess import Mode  # noqa: E402
from frontend.rotation import RotationMethod  # noqa: E402
from radarslam.config import RadarKind, RadarOptions, SimulationConfig  # noqa: E402
from radarslam.evaluation import Evaluation, evaluate_trajectories  # noqa: E402
from radarslam.odometry import filtered_motion, params_for  # noqa: E402
from radarslam.simulation import build, radar_records  # noqa: E402
from radarslam.trajectory import Trajectory2D, compose  # noqa: E402
from sim.motion import MotionParams, MotionSegment, simulate_motion  # noqa: E402
from sim.radar import K2PI, PanoramicRadar  # noqa: E402
from sim.scenarios import ScenarioName  # noqa: E402

PAPER_IQR = {  # rotation [rad], dx [m], dy [m]; None where the paper's value is undefined
    "exp1": (0.024, 0.23, 7.4e-3),
    "exp2": (1.16e-4, None, None),
    "exp3": (0.026, 0.24, 1.9e-3),
    "exp4": (0.039, 0.29, 3.8e-3),
}


def estimate(scans, method=RotationMethod.RADON, mode=Mode.OFFLINE, with_invalid=False):
    odo, pairs, times = None, [], []
    for scan in scans:
        odo = odo or RadarOdometry(params_for(scan, method))
        rel = odo.process(scan)
        times.append(scan.t)
        if rel is not None:
            pairs.append(rel)
    traj = compose(filtered_motion(pairs, mode), np.array(times))
    return (traj, sum(not p.valid for p in pairs)) if with_invalid else traj


def truth_at(traj, t) -> Trajectory2D:
    x, y, yaw = traj.pose_at(t)
    return Trajectory2D(np.asarray(t), x, y, yaw)


def run_scenario(
    scenario: ScenarioName, radar: RadarKind, duration: float | None = None
) -> Evaluation:
    cfg = SimulationConfig(
        scenario=scenario, seed=1, duration=duration, radar=RadarOptions(kind=radar)
    )
    built, faults = build(cfg)
    _, stream = radar_records(cfg, built, faults)
    scans = [s for _, s in stream]
    est = estimate(scans)
    return evaluate_trajectories(est, truth_at(built.trajectory, est.t))


def paper_table(quick: bool) -> None:
    print("Per-pair error iqr, K2Pi simulator vs the paper (ratio = paper / ours, > 1 is better)")
    head = "".join(f"{c + ' paper':>10s}{'ours':>10s}{'ratio':>7s}" for c in ("phi", "dx", "dy"))
    print(f"{'':6s}{head}  scans")
    for name, paper in PAPER_IQR.items():
        e = run_scenario(ScenarioName(name), RadarKind.K2PI, 30.0 if quick else None)
        ours = (e.rotation.iqr, e.dx.iqr, e.dy.iqr)
        cells = ""
        for p, o in zip(paper, ours, strict=True):
            ratio = f"{p / o:7.1f}" if p is not None and o > 0 else f"{'':>7s}"
            cells += f"{(f'{p:.2e}' if p is not None else 'undef'):>10s}{o:10.2e}{ratio}"
        print(f"{name:6s}{cells}  {e.n_pairs + 1}")


def drift_lines(quick: bool) -> None:
    runs = [
        (ScenarioName.URBAN, RadarKind.NAVTECH, 60.0 if quick else 600.0),
        (ScenarioName.ORCHARD, RadarKind.K2PI, 60.0 if quick else None),
    ]
    for scenario, radar, duration in runs:
        start = time.perf_counter()
        e = run_scenario(scenario, radar, duration)
        kitti = "path too short"
        if e.kitti_translation_pct is not None:
            kitti = (
                f"{e.kitti_translation_pct:.2f} % / {e.kitti_rotation_deg_per_100m:.3f} deg/100 m"
            )
        took = time.perf_counter() - start
        print(
            f"{scenario.value} {radar.value}: {e.path_length_m:.0f} m, KITTI drift {kitti}, "
            f"ATE {e.ate_rmse_m:.2f} m ({took:.0f} s)"
        )


def speed_sweep(quick: bool) -> None:
    from sim.scenarios import BuildContext, build_scenario

    print("Error against speed, K2Pi at 1 rev/s, natural scene, gentle turn (0.05 rad/s)")
    print(f"{'speed':>6s}{'phi iqr':>10s}{'dx iqr':>9s}{'dx med':>9s}{'dy iqr':>9s}{'invalid':>9s}")
    scene = build_scenario(
        ScenarioName.EXP1, 200.0, np.random.default_rng([1, 1]), BuildContext(110.0)
    ).scene
    for v in (1, 3, 5, 8, 10, 15) if quick else range(1, 16):
        n = 20 if quick else 40
        start = (scene.xy[:, 0].mean(), scene.xy[:, 1].mean(), 0.3)
        plan = [MotionSegment(n + 2, float(v), 0.05)]
        traj = simulate_motion(plan, n + 2, MotionParams(), np.random.default_rng(v), start)
        radar = PanoramicRadar(K2PI, scene, traj, seed=v)
        scans = [radar.scan(k) for k in range(n)]
        est, invalid = estimate(scans, with_invalid=True)
        e = evaluate_trajectories(est, truth_at(traj, est.t))
        print(
            f"{v:6d}{e.rotation.iqr:10.2e}{e.dx.iqr:9.3f}{e.dx.median:9.3f}{e.dy.iqr:9.3f}{invalid:9d}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="short runs (30-60 s) for a smoke check"
    )
    args = parser.parse_args()
    paper_table(args.quick)
    print()
    speed_sweep(args.quick)
    print()
    drift_lines(args.quick)


if __name__ == "__main__":
    main()
