"""iSAM2 update time per keyframe on a synthetic orchard run, at 1k, 5k and 10k keyframes.

A unicycle drives a lawnmower path through the alleys of an orchard (trees every 2 m along rows
4.5 m apart) and back again, so later passes re-observe old trees. Each keyframe adds noisy radar
odometry, a gyro yaw increment, an odometer distance and bearing-range observations of the trees
within 15 m (known association, optionally only the nearest few); every 10th keyframe a GNSS fix
with an antenna lever arm. Printed per milestone: mean and p95 of `PoseGraph.update()` over the
last 500 updates before it, and the position error of the online estimate. Targets at 10k
keyframes: mean <= 5 ms, p95 <= 20 ms.

    python benchmarks/backend.py [--keyframes 10000] [--max-landmarks 8] [--skip 1] [--quick]
"""

from __future__ import annotations

import os
import sys

# benchmarks/ holds files named like the packages (backend.py, sim.py): keep it off the path.
sys.path = [
    p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))
]
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from dataclasses import dataclass  # noqa: E402

import numpy as np  # noqa: E402

from backend.graph import Factorization, Kernel, PoseGraph  # noqa: E402

TREE_SPACING_M = 2.0
ROW_SPACING_M = 4.5
ROW_LENGTH_M = 100.0
N_ROWS = 13  # 12 alleys
SPEED = 1.5  # m/s
KEYFRAME_DT = 0.25  # s: a 4 Hz radar
SENSOR_RANGE_M = 15.0
GNSS_EVERY = 10
LEVER_ARM = (0.6, 0.0)  # antenna ahead of the origin: the custom factor path

ODOMETRY_SIGMAS = np.array([0.03, 0.02, 0.004])  # dx, dy [m], dyaw [rad] per keyframe
GYRO_SIGMA = 0.002  # rad per keyframe
DISTANCE_SIGMA = 0.01  # m per keyframe
BEARING_SIGMA, RANGE_SIGMA = 0.01, 0.10  # rad, m
GNSS_SIGMA = 0.5  # m
MILESTONES = (1000, 5000, 10000)
WINDOW = 500


@dataclass
class Run:
    truth: np.ndarray  # [n, 3] keyframe poses
    trees: np.ndarray  # [m, 2]


def orchard() -> np.ndarray:
    x = np.arange(0.0, ROW_LENGTH_M + 1e-9, TREE_SPACING_M)
    y = np.arange(N_ROWS) * ROW_SPACING_M
    return np.array([(xi, yi) for yi in y for xi in x])


def lawnmower_segments() -> list[tuple[float, float]]:
    """(arc length, heading change) of one closed lap: up through every alley, then home.

    The alleys alternate east and west, joined by half turns; from the top alley (heading west)
    a wide half turn through the western headland leads back into the first alley heading east,
    so the lap repeats exactly and later laps re-observe the same trees.
    """
    n_alleys = N_ROWS - 1
    segments: list[tuple[float, float]] = []
    for k in range(n_alleys):
        segments.append((ROW_LENGTH_M, 0.0))
        if k < n_alleys - 1:
            side = 1.0 if k % 2 == 0 else -1.0  # left at the east end, right at the west end
            segments.append((np.pi * ROW_SPACING_M / 2, side * np.pi))
    home_radius = (n_alleys - 1) * ROW_SPACING_M / 2
    segments.append((np.pi * home_radius, np.pi))
    return segments


def yaw_rates(n: int) -> np.ndarray:
    """Per-keyframe yaw rate along the laps (each turn's angle kept exact on the keyframe grid)."""
    rates = []
    for length, angle in lawnmower_segments():
        steps = max(1, round(length / (SPEED * KEYFRAME_DT)))
        rates.append(np.full(steps, angle / (steps * KEYFRAME_DT)))
    return np.resize(np.concatenate(rates), n)


def drive(n_keyframes: int) -> np.ndarray:
    """Exact unicycle integration, sampled every KEYFRAME_DT."""
    poses = np.zeros((n_keyframes, 3))
    poses[0] = (0.0, 0.5 * ROW_SPACING_M, 0.0)
    for k, w in enumerate(yaw_rates(n_keyframes - 1)):
        x, y, yaw = poses[k]
        dyaw = w * KEYFRAME_DT
        chord = SPEED * KEYFRAME_DT * np.sinc(dyaw / (2 * np.pi))
        heading = yaw + dyaw / 2
        poses[k + 1] = (x + chord * np.cos(heading), y + chord * np.sin(heading), yaw + dyaw)
    return poses


def relative(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, b[2] - a[2]])


def compose(a: np.ndarray, d: np.ndarray) -> np.ndarray:
    c, s = np.cos(a[2]), np.sin(a[2])
    return np.array([a[0] + c * d[0] - s * d[1], a[1] + s * d[0] + c * d[1], a[2] + d[2]])


def observations(pose, trees, max_landmarks, rng):
    offset = trees - pose[:2]
    distance = np.hypot(offset[:, 0], offset[:, 1])
    seen = np.flatnonzero(distance < SENSOR_RANGE_M)
    seen = seen[np.argsort(distance[seen])][:max_landmarks]
    bearing = np.arctan2(offset[seen, 1], offset[seen, 0]) - pose[2]
    bearing += rng.normal(0.0, BEARING_SIGMA, len(seen))
    ranges = distance[seen] + rng.normal(0.0, RANGE_SIGMA, len(seen))
    return seen, bearing, ranges


class Slam:
    """Feeds a PoseGraph keyframe by keyframe the way a pipeline would."""

    def __init__(self, graph: PoseGraph, run: Run, max_landmarks: int, seed: int) -> None:
        self.graph, self.run, self.max_landmarks = graph, run, max_landmarks
        self.rng = np.random.default_rng(seed)
        self.odometry_cov = np.diag(ODOMETRY_SIGMAS**2)
        self.landmark_cov = np.diag([BEARING_SIGMA**2, RANGE_SIGMA**2])
        self.guess = run.truth[0].copy()
        start = tuple(run.truth[0])
        graph.insert_pose(0, start)
        graph.add_prior(0, start, (0.1, 0.1, 0.01))
        self.add_landmarks(0)
        graph.update()

    def keyframe(self, k: int) -> float:
        truth, graph = self.run.truth, self.graph
        true_delta = relative(truth[k - 1], truth[k])
        delta = true_delta + self.rng.normal(0.0, ODOMETRY_SIGMAS)
        self.guess = compose(np.array(graph.estimate_pose(k - 1)), delta)
        graph.insert_pose(k, tuple(self.guess))
        graph.add_odometry(k - 1, k, tuple(delta), self.odometry_cov)
        dyaw = true_delta[2] + self.rng.normal(0.0, GYRO_SIGMA)
        graph.add_gyro(k - 1, k, dyaw, GYRO_SIGMA**2)
        arc = SPEED * KEYFRAME_DT + self.rng.normal(0.0, DISTANCE_SIGMA)
        graph.add_odometer_distance(k - 1, k, arc, DISTANCE_SIGMA**2, dyaw)
        if k % GNSS_EVERY == 0:
            self.add_gnss(k)
        self.add_landmarks(k)
        graph.update()
        return graph.last_update_seconds

    def add_gnss(self, k: int) -> None:
        x, y, yaw = self.run.truth[k]
        lx, ly = LEVER_ARM
        antenna = np.array([x + np.cos(yaw) * lx - np.sin(yaw) * ly, y + np.sin(yaw) * lx])
        antenna += self.rng.normal(0.0, GNSS_SIGMA, 2)
        cov = GNSS_SIGMA**2 * np.eye(2)
        self.graph.add_gnss(k, (antenna[0], antenna[1]), cov, LEVER_ARM, Kernel.CAUCHY)

    def add_landmarks(self, k: int) -> None:
        ids, bearings, ranges = observations(
            self.run.truth[k], self.run.trees, self.max_landmarks, self.rng
        )
        for j, b, r in zip(ids, bearings, ranges, strict=True):
            j = int(j)
            if not self.graph.has_landmark(j):
                heading = self.guess[2] + b
                xy = self.guess[:2] + r * np.array([np.cos(heading), np.sin(heading)])
                self.graph.insert_landmark(j, xy)
            self.graph.add_landmark(k, j, float(b), float(r), self.landmark_cov)


def position_rmse(graph: PoseGraph, truth: np.ndarray) -> float:
    estimate = graph.all_poses()
    error = estimate[:, :2] - truth[: len(estimate), :2]
    return float(np.sqrt(np.mean(np.sum(error**2, axis=1))))


def make_graph(args) -> PoseGraph:
    return PoseGraph(
        relinearize_skip=args.skip,
        relinearize_threshold=args.threshold,
        factorization=Factorization(args.factorization),
        partial_relinearization_check=not args.full_check,
    )


def print_header(args, n_trees: int) -> None:
    check = "full" if args.full_check else "partial"
    print(
        f"{n_trees} trees, at most {args.max_landmarks} per keyframe; iSAM2 skip={args.skip}, "
        f"threshold={args.threshold}, {check} relinearization check, {args.factorization}"
    )
    print(
        f"{'keyframes':>9} {'mean ms':>8} {'p95 ms':>7} {'max ms':>7} {'rmse m':>7} {'wall s':>7}"
    )


def print_row(n: int, update_ms: np.ndarray, rmse: float, wall: float) -> None:
    mean, p95 = update_ms.mean(), np.percentile(update_ms, 95)
    print(f"{n:>9} {mean:>8.2f} {p95:>7.2f} {update_ms.max():>7.1f} {rmse:>7.3f} {wall:>7.1f}")


def benchmark(args) -> None:
    milestones = [m for m in MILESTONES if m <= args.keyframes] or [args.keyframes]
    run = Run(drive(milestones[-1]), orchard())
    graph = make_graph(args)
    slam = Slam(graph, run, args.max_landmarks, args.seed)
    update_ms = np.zeros(milestones[-1])
    print_header(args, len(run.trees))
    start = time.perf_counter()
    for k in range(1, milestones[-1]):
        update_ms[k] = 1e3 * slam.keyframe(k)
        if k + 1 in milestones:
            window = update_ms[max(1, k + 1 - WINDOW) : k + 1]
            rmse = position_rmse(graph, run.truth)
            print_row(k + 1, window, rmse, time.perf_counter() - start)
            sys.stdout.flush()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--keyframes", type=int, default=MILESTONES[-1])
    parser.add_argument("--max-landmarks", type=int, default=8, help="nearest trees per keyframe")
    parser.add_argument("--skip", type=int, default=1, help="iSAM2 relinearizeSkip")
    parser.add_argument("--threshold", type=float, default=0.1, help="relinearize threshold")
    parser.add_argument(
        "--factorization",
        choices=[f.value for f in Factorization],
        default=Factorization.CHOLESKY.value,
    )
    parser.add_argument("--full-check", action="store_true", help="check every variable")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="1000 keyframes only")
    args = parser.parse_args()
    if args.quick:
        args.keyframes = MILESTONES[0]
    benchmark(args)


if __name__ == "__main__":
    main()
