"""Simulator speed and memory on one core.

Prints scans per second for `spectrum` K2Pi scans, Navtech scans and `if` K2Pi scans on each scene,
then the peak memory (max RSS) of a streamed 5-minute Navtech simulation run through the CLI.

    python benchmarks/sim.py [--scans N] [--skip-memory]
"""

from __future__ import annotations

import os
import sys

# This file is named like the `sim` package: keep its folder off the import path.
sys.path = [
    p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))
]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy loads

import argparse  # noqa: E402
import resource  # noqa: E402
import subprocess  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from sim.radar import K2PI, NAVTECH, Fidelity, PanoramicRadar  # noqa: E402
from sim.scenarios import BuildContext, ScenarioName, build_scenario  # noqa: E402

CASES = [
    (K2PI, Fidelity.SPECTRUM, 20.0),
    (NAVTECH, Fidelity.SPECTRUM, 5.0),
    (K2PI, Fidelity.IF, 2.0),
]
SCENES = [ScenarioName(name) for name in ("orchard", "exp1", "exp2", "exp3", "exp4", "urban")]


def scans_per_second(params, fidelity, scenario: ScenarioName, n_scans: int) -> float:
    duration = n_scans * params.revolution_s + 5.0
    built = build_scenario(
        scenario,
        duration,
        np.random.default_rng([0, 1]),
        BuildContext(params.range_max + 10, wall_spacing=params.wall_spacing),
    )
    radar = PanoramicRadar(params, built.scene, built.trajectory, seed=0, fidelity=fidelity)
    radar.scan(0)
    start = time.perf_counter()
    for k in range(1, n_scans + 1):
        radar.scan(k)
    return n_scans / (time.perf_counter() - start)


def speed_table(n_scans: int) -> None:
    print(
        f"{'radar':8s} {'fidelity':9s} {'target':>7s}  "
        + "  ".join(f"{s.value:>7s}" for s in SCENES)
    )
    for params, fidelity, target in CASES:
        rates = [scans_per_second(params, fidelity, s, n_scans) for s in SCENES]
        cells = "  ".join(f"{r:7.1f}" for r in rates)
        verdict = "ok" if min(rates) >= target else "BELOW TARGET on some scenes"
        print(f"{params.name:8s} {fidelity.value:9s} {target:7.0f}  {cells}   scans/s  {verdict}")


def navtech_memory(duration: float = 300.0) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "navtech"
        cmd = [sys.executable, "-m", "radarslam", "simulate", "urban", "--radar", "navtech"]
        cmd += ["--out", str(out), "--duration", str(duration)]
        start = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        elapsed = time.perf_counter() - start
        peak_mib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
        size_mib = sum(f.stat().st_size for f in out.iterdir()) / 2**20
    print(f"navtech urban {duration:.0f} s: peak RSS {peak_mib:.0f} MiB (target < 1024), "
          f"bag {size_mib:.0f} MiB, wall time {elapsed:.0f} s")  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=10)
    parser.add_argument("--skip-memory", action="store_true")
    args = parser.parse_args()
    speed_table(args.scans)
    if not args.skip_memory:
        navtech_memory()


if __name__ == "__main__":
    main()
