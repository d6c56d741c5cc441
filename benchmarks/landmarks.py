"""Tree landmark accuracy on simulated orchards and false alarms in a city, plus CFAR speed.

Accuracy: simulates each (scenario, radar) run into a temporary bag and scores the trees found in
every scan against the true trees, with ground-truth poses, as `radarslam landmarks` does.
Per scan: of the trees the sensor could see (in range, field of view, not hidden behind a trunk or
wall). Map: the trees seen consistently over the run (see radarslam/landmarks.py).
Speed: CA-CFAR on a 400 x 3768 float32 polar scan, and landmark extraction per Navtech scan, on
one core.

    python benchmarks/landmarks.py [--quick]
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

from frontend.cfar import ca_cfar  # noqa: E402
from frontend.landmarks import extract_landmarks  # noqa: E402
from radarslam.config import RadarKind, RadarOptions, SimulationConfig  # noqa: E402
from radarslam.datasets import open_dataset  # noqa: E402
from radarslam.landmarks import landmark_params_for, run_landmarks  # noqa: E402
from radarslam.simulation import simulate  # noqa: E402
from radarslam.types import PolarScan  # noqa: E402
from sim.scenarios import ScenarioName  # noqa: E402

RUNS = [  # scenario, radar, seconds (quick seconds)
    (ScenarioName.ORCHARD, RadarKind.K2PI, 300, 60),
    (ScenarioName.ORCHARD, RadarKind.NAVTECH, 120, 20),
    (ScenarioName.ORCHARD, RadarKind.PHASER, 900, 300),
    (ScenarioName.URBAN, RadarKind.K2PI, 300, 60),
    (ScenarioName.URBAN, RadarKind.NAVTECH, 120, 20),
]


def accuracy(quick: bool) -> None:
    head = f"{'scenario':9s} {'radar':8s} {'scans':>5s}"
    cols = "precision recall  RMSE m"
    print(f"{head}  per scan: {cols}   map: {cols}   false/scan")
    for scenario, radar, seconds, quick_seconds in RUNS:
        with tempfile.TemporaryDirectory() as tmp:
            bag = Path(tmp) / "bag"
            cfg = SimulationConfig(
                scenario=scenario,
                seed=11,
                duration=quick_seconds if quick else seconds,
                radar=RadarOptions(kind=radar),
            )
            simulate(cfg, bag)
            result = run_landmarks(bag, Path(tmp) / "trees.csv")
        s, m = result.per_scan, result.map_score
        assert s is not None and m is not None
        false = (s.detections - s.true_positives) / max(result.scans, 1)
        print(
            f"{scenario.value:9s} {radar.value:8s} {result.scans:5d}  "
            f"          {s.precision:8.1%} {s.recall:6.1%} {s.rmse_m:8.3f}"
            f"        {m.precision:8.1%} {m.recall:6.1%} {m.rmse_m:8.3f}   {false:9.2f}"
        )


def timings_ms(fn, repeats: int) -> tuple[float, float]:
    """(best, median) wall time of `repeats` calls: the best is the least disturbed by other work
    on the machine."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * float(np.min(times)), 1e3 * float(np.median(times))


def speed() -> None:
    x = np.random.default_rng(0).exponential(1.0, (400, 3768)).astype(np.float32)
    for edges in ("skip", "pad"):
        best, median = timings_ms(lambda e=edges: ca_cfar(x, 20, 60, 1.0, axis=1, edges=e), 20)
        print(
            f"CA-CFAR 400 x 3768 float32, edges={edges}: best {best:.1f} ms, "
            f"median {median:.1f} ms of 20 (target <= 10)"
        )
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bag"
        cfg = SimulationConfig(
            scenario=ScenarioName.ORCHARD, seed=3, duration=3.0,
            radar=RadarOptions(kind=RadarKind.NAVTECH),
        )  # fmt: skip
        simulate(cfg, bag)
        scans = [r for r in open_dataset(bag).records() if isinstance(r, PolarScan)]
    params = landmark_params_for(scans[0])
    velocity = (1.5, 0.0, 0.0)
    per_scan = [timings_ms(lambda s=s: extract_landmarks(s, params, velocity), 3)[0] for s in scans]
    print(
        f"landmarks per Navtech orchard scan (best of 3 each): {np.median(per_scan):.1f} ms "
        f"median, {np.max(per_scan):.1f} ms max over {len(scans)} scans (target <= 20)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter runs")
    args = parser.parse_args()
    speed()
    accuracy(args.quick)


if __name__ == "__main__":
    main()
