"""`radarslam demo`: the main job end to end on an embedded default, with nothing to download.

It simulates a 5-minute orchard run (K2Pi-like radar, gyro, odometer and GNSS with a one-minute
outage), runs the supervised SLAM with a Rerun recording and figures, compares every estimator
against the ground truth, and prints a short table.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np

from radarslam.config import SimulationConfig, SlamConfig
from radarslam.estimators import ESTIMATORS, run_estimators
from radarslam.simulation import simulate
from radarslam.slam import run_slam
from sim.scenarios import ScenarioName
from viz.rerun_log import make_sink

DEMO_CONFIG = SimulationConfig(
    scenario=ScenarioName.ORCHARD, seed=0, duration=300.0, faults="gnss_outage@120-180"
)

DEMO_IMAGE_EVERY = 5  # radar images every 5th scan: a recording of about 20 MB, not 75


def run_demo(out: Path, progress: Callable[..., None] | None = None) -> list[str]:
    """The demo owns `out` and replaces its own earlier outputs."""
    out.mkdir(parents=True, exist_ok=True)
    bag, slam_dir, rrd = out / "orchard", out / "slam", out / "demo.rrd"
    simulate(DEMO_CONFIG, bag, force=True, progress=_stage(progress, "simulate"))
    with make_sink(rrd, recording_name="radarslam demo", image_every=DEMO_IMAGE_EVERY) as sink:
        outcome = run_slam(bag, slam_dir, SlamConfig(), _stage(progress, "slam"), True, sink)
    runs = run_estimators(bag, ESTIMATORS)
    shutil.copy(slam_dir / "trajectory.png", out / "trajectory.png")
    per_scan_ms = 1e3 * outcome.seconds / max(outcome.scans, 1)
    return [
        *_table(runs),
        "",
        f"supervised SLAM: {outcome.scans} scans, {per_scan_ms:.0f} ms per scan "
        f"({outcome.scans / max(outcome.seconds, 1e-9):.1f} scans/s on one core)",
        f"wrote {bag} (the simulated bag), {slam_dir}/ (trajectory, trees, metrics, figures)"
        f" and {rrd}",
        f"open the recording with:  rerun {rrd}",
    ]


def _table(runs: dict) -> list[str]:
    lines = [f"{'estimator':16s} {'ATE m':>7s} {'max m':>7s} {'final m':>8s}"]
    for name, run in runs.items():
        err = run.error
        ate = math.sqrt(float(np.mean(err**2)))
        lines.append(f"{name:16s} {ate:7.2f} {err.max():7.2f} {err[-1]:8.2f}")
    return lines


def _stage(progress: Callable[..., None] | None, name: str) -> Callable[..., None] | None:
    """The progress callback with the stage's name in front of its text."""
    if progress is None:
        return None

    def update(done: int, total: int, text: str = "") -> None:
        progress(done, total, f"{name} {text}".strip())

    return update
