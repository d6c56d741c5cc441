"""Front-end speed per scan pair on one core, at K2Pi size and at Navtech size.

Times map + rotation + translation for each method (without de-skew, and `radon` with it), and
prints the speed ratio of `radon` over `radon-explicit` in the same run with their angle difference.
The mean is over the pairs after the first: the first has no motion prediction to de-skew with, so
it tries a few speeds (printed apart). The urban drive turns and accelerates, so the mean includes
the pairs de-skewed twice because the prediction was off. Each drive is timed `--repeats` times
and the fastest mean is reported, the others after it: this machine is a shared VM, where a
single drive's mean can come out 40 % slow.

    python benchmarks/frontend.py [--pairs N] [--cpu] [--repeats R]
"""

from __future__ import annotations

import os
import sys

# This file is named like the `frontend` package: keep its folder off the import path.
sys.path = [
    p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))
]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core, before numpy loads

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from frontend.odometry import RadarOdometry  # noqa: E402
from frontend.rotation import RotationMethod  # noqa: E402
from radarslam.odometry import params_for  # noqa: E402
from radarslam.runtime import keep_freed_memory  # noqa: E402
from sim.radar import K2PI, NAVTECH, PanoramicRadar  # noqa: E402
from sim.scenarios import BuildContext, ScenarioName, build_scenario  # noqa: E402


def scans(params, n: int):
    ctx = BuildContext(params.range_max + 10, wall_spacing=params.wall_spacing)
    built = build_scenario(
        ScenarioName.URBAN, (n + 2) * params.revolution_s + 2, np.random.default_rng([0, 1]), ctx
    )
    radar = PanoramicRadar(params, built.scene, built.trajectory, seed=0)
    return [radar.scan(k) for k in range(n + 1)]


def time_pairs(
    data, method: RotationMethod, deskew: bool = False, clock=time.perf_counter, repeats: int = 1
) -> tuple[np.ndarray, list[float], int]:
    """Seconds of each pair on `clock` (a row per repeat of the drive), the yaws, the map size."""
    rows = []
    for _ in range(repeats):
        odo = RadarOdometry(params_for(data[0], method, deskew))
        odo.process(data[0])
        yaws, seconds = [], []
        for scan in data[1:]:
            start = clock()
            rel = odo.process(scan)
            seconds.append(clock() - start)
            assert rel is not None
            yaws.append(rel.dyaw)
        rows.append(seconds)
    return np.array(rows), yaws, odo.p.n_pixels


def rate(seconds: np.ndarray) -> str:
    """The mean over the pairs after the first, in ms and Hz, of the fastest repeat (the others
    after it), and the first pair's time."""
    means = np.mean(seconds[:, 1:], axis=1) if seconds.shape[1] > 1 else seconds[:, 0]
    order = np.argsort(means)
    best, first = float(means[order[0]]), float(seconds[order[0], 0])
    others = "".join(f", {1000 * means[i]:.1f}" for i in order[1:])
    spread = f" (repeats: {1000 * best:.1f}{others})" if len(means) > 1 else ""
    return (
        f"{1000 * best:7.1f} ms/pair {1 / best:6.1f} Hz   first pair {1000 * first:5.0f} ms{spread}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=30)
    parser.add_argument("--explicit-pairs", type=int, default=2, help="radon-explicit is slow")
    parser.add_argument(
        "--cpu", action="store_true", help="process CPU time instead of wall time (busy machine)"
    )
    parser.add_argument(
        "--repeats", type=int, default=3, help="drives timed per method; the fastest is reported"
    )
    args = parser.parse_args()
    clock = time.process_time if args.cpu else time.perf_counter
    heap = "freed memory reused" if keep_freed_memory() else "default allocator"  # as the CLI
    print(f"{'CPU' if args.cpu else 'wall'} time per scan pair, one core ({heap})")
    for params in (K2PI, NAVTECH):
        data = scans(params, args.pairs)
        shape = data[0].power.shape
        timed = {"clock": clock, "repeats": args.repeats}
        fast, fast_yaw, n_px = time_pairs(data, RotationMethod.RADON, **timed)
        fm, _, _ = time_pairs(data, RotationMethod.FOURIER_MELLIN, **timed)
        deskewed, _, _ = time_pairs(data, RotationMethod.RADON, deskew=True, **timed)
        slow, slow_yaw, _ = time_pairs(
            data[: args.explicit_pairs + 1], RotationMethod.RADON_EXPLICIT, clock=clock
        )
        diff = np.max(np.abs(np.array(fast_yaw[: len(slow_yaw)]) - np.array(slow_yaw)))
        print(f"{params.name}: polar {shape[0]}x{shape[1]}, Cartesian {n_px}x{n_px}")
        print(f"  radon           {rate(fast)}")
        print(f"  radon + de-skew {rate(deskewed)} (default)")
        print(f"  fourier-mellin  {rate(fm)}")
        print(f"  radon-explicit  {rate(slow)}")
        speedup = np.min(np.mean(slow, axis=1)) / np.min(np.mean(fast[:, : slow.shape[1]], axis=1))
        ratio = f"radon is {speedup:.0f}x faster than radon-explicit"
        print(f"  {ratio}; angle difference {diff:.2e} rad")


if __name__ == "__main__":
    main()
