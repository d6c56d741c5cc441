"""What `radarslam slam` writes: trajectory, tree map, resolved config, metrics and a summary."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import yaml

from backend.association import association_precision, true_tree_of
from radarslam.config import SlamConfig
from radarslam.evaluation import apply_se2, evaluate_trajectories, se2_fit
from radarslam.landmark_eval import match_to_truth
from radarslam.trajectory import Trajectory2D, interpolate, write_tum
from radarslam.types import LandmarkObservations, PoseEstimate, RelativePose, SceneTruth

TREE_TOLERANCE = 0.5  # m: an observation placed with the true pose comes from the nearest tree


@dataclass
class TreeMap:
    ids: np.ndarray
    xy: np.ndarray  # [m, 2] in the graph's frame
    covariance: np.ndarray  # [m, 2, 2]
    sightings: np.ndarray


@dataclass
class SlamOutcome:
    """Everything a finished (or interrupted) run leaves behind."""

    estimates: list[PoseEstimate]  # online output, one per keyframe
    smoothed: Trajectory2D  # final graph estimate of every keyframe
    trees: TreeMap
    counters: dict[str, int]
    scans: int
    seconds: float
    partial: bool
    metrics: dict | None = None
    modes: list[str] = field(default_factory=list)  # supervised: the mode of each output pose
    events: list = field(default_factory=list)  # supervised: health transitions
    graph_estimates: list[PoseEstimate] = field(default_factory=list)  # the graph's own output
    ground_truth: Trajectory2D | None = None
    true_trees: np.ndarray | None = None
    pairs: list[RelativePose] = field(default_factory=list)  # radar odometry, valid pairs
    loops: list[tuple[float, float, tuple[float, float, float]]] = field(default_factory=list)


def trajectory_of(estimates: list[PoseEstimate]) -> Trajectory2D:
    a = np.array([[e.t, e.x, e.y, e.yaw] for e in estimates]).reshape(-1, 4)
    return Trajectory2D(a[:, 0], a[:, 1], a[:, 2], a[:, 3])


def slam_metrics(
    outcome: SlamOutcome,
    gt: Trajectory2D,
    scene: SceneTruth | None,
    associations: list[tuple[int, int, int]],
    observations: dict[int, LandmarkObservations],
) -> dict:
    """ATE/RPE/KITTI of the output, map RMSE and association precision against the truth."""
    est = trajectory_of(outcome.estimates)
    ev = evaluate_trajectories(est, gt)
    smoothed = evaluate_trajectories(outcome.smoothed, gt)
    metrics = {
        "ate_rmse": ev.ate_rmse_m,
        "ate_rmse_unaligned": _unaligned_ate(est, gt),
        "ate_rmse_smoothed": smoothed.ate_rmse_m,
        "rpe": {
            "translation_rmse": ev.rpe_translation_rmse_m,
            "rotation_rmse_deg": ev.rpe_rotation_rmse_deg,
        },
        "kitti_t_pct": ev.kitti_translation_pct,
        "kitti_r_deg_per_100m": ev.kitti_rotation_deg_per_100m,
        "path_length_m": ev.path_length_m,
        "map_rmse": None,
        "map_matched": None,
        "association_precision": None,
        "loop_precision": loop_precision(outcome.loops, gt),
    }
    if scene is not None and len(outcome.trees.ids):
        metrics.update(_map_metrics(outcome, gt, scene))
        metrics.update(_association_metrics(associations, observations, gt, scene))
    return metrics


LOOP_TOLERANCE = (1.0, np.deg2rad(2.0))  # m, rad: a loop factor this close to the truth is right


def loop_precision(
    loops: list[tuple[float, float, tuple[float, float, float]]], gt: Trajectory2D
) -> float | None:
    """Share of loop factors within LOOP_TOLERANCE of the true relative pose (None: no loop)."""
    if not loops:
        return None
    right = 0
    for ti, tj, delta in loops:
        a = interpolate(gt, np.clip([ti, tj], gt.t[0], gt.t[-1]))
        c, s = np.cos(a.yaw[0]), np.sin(a.yaw[0])
        dx, dy = a.x[1] - a.x[0], a.y[1] - a.y[0]
        true = (c * dx + s * dy, -s * dx + c * dy, a.yaw[1] - a.yaw[0])
        position = np.hypot(delta[0] - true[0], delta[1] - true[1])
        yaw = abs(np.angle(np.exp(1j * (delta[2] - true[2]))))
        right += position <= LOOP_TOLERANCE[0] and yaw <= LOOP_TOLERANCE[1]
    return right / len(loops)


def _unaligned_ate(est: Trajectory2D, gt: Trajectory2D) -> float:
    truth = interpolate(gt, np.clip(est.t, gt.t[0], gt.t[-1]))
    return float(np.sqrt(np.mean((est.x - truth.x) ** 2 + (est.y - truth.y) ** 2)))


def _map_metrics(outcome: SlamOutcome, gt: Trajectory2D, scene: SceneTruth) -> dict:
    """Tree map RMSE after moving the map with the smoothed trajectory's fit to the truth."""
    est = outcome.smoothed
    truth = interpolate(gt, np.clip(est.t, gt.t[0], gt.t[-1]))
    theta, pm, qm = se2_fit(np.column_stack([est.x, est.y]), np.column_stack([truth.x, truth.y]))
    trees = apply_se2(outcome.trees.xy, theta, pm, qm)
    det, true = match_to_truth(trees, scene.landmark_xy)
    err = np.hypot(*(trees[det] - scene.landmark_xy[true]).T)
    return {
        "map_rmse": float(np.sqrt(np.mean(err**2))) if len(err) else None,
        "map_matched": len(det) / len(trees),
    }


def _association_metrics(
    associations: list[tuple[int, int, int]],
    observations: dict[int, LandmarkObservations],
    gt: Trajectory2D,
    scene: SceneTruth,
) -> dict:
    rows = [(k, i, j) for k, i, j in associations if k in observations]
    if not rows:
        return {}
    times = np.array([observations[k].t for k, _, _ in rows])
    poses = interpolate(gt, np.clip(times, gt.t[0], gt.t[-1]))
    xy = np.array([observations[k].xy()[i] for k, i, _ in rows])
    c, s = np.cos(poses.yaw), np.sin(poses.yaw)
    world = np.column_stack(
        [poses.x + c * xy[:, 0] - s * xy[:, 1], poses.y + s * xy[:, 0] + c * xy[:, 1]]
    )
    true_ids = true_tree_of(world, scene.landmark_xy, TREE_TOLERANCE)
    result = association_precision(np.array([j for _, _, j in rows]), true_ids)
    return {
        "association_precision": result.precision,
        "landmark_purity": result.landmark_purity,
        "split_trees": result.split_trees,
    }


def write_outputs(folder: Path, outcome: SlamOutcome, cfg: SlamConfig, dataset: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    write_tum(folder / "trajectory.tum", trajectory_of(outcome.estimates))
    if outcome.modes:
        write_modes(folder / "modes.csv", outcome)
        write_events(folder / "health_events.csv", outcome.events)
        write_tum(folder / "trajectory_graph.tum", trajectory_of(outcome.graph_estimates))
    if cfg.mode.value == "online":
        write_tum(folder / "trajectory_smoothed.tum", outcome.smoothed)
    write_tree_map(folder / "landmarks.csv", outcome.trees)
    config = {"dataset": str(dataset), "slam": cfg.model_dump(mode="json")}
    (folder / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    if outcome.metrics is not None:
        (folder / "metrics.json").write_text(json.dumps(outcome.metrics, indent=2))
    (folder / "summary.txt").write_text(format_summary(outcome, cfg, dataset) + "\n")
    if outcome.ground_truth is not None and len(outcome.estimates) >= 2:
        write_figures(folder, outcome, outcome.ground_truth)


def write_figures(folder: Path, outcome: SlamOutcome, gt: Trajectory2D) -> list[Path]:
    """trajectory.png (with the tree maps), errors.png and, with radar pairs, histograms.png."""
    from viz.plots import error_figure, histogram_figure, trajectory_figure

    est = trajectory_of(outcome.estimates)
    xy = np.column_stack([est.x, est.y])
    truth = interpolate(gt, np.clip(est.t, gt.t[0], gt.t[-1]))
    absolute = outcome.metrics is not None and outcome.metrics["ate_rmse_unaligned"] < 2 * (
        outcome.metrics["ate_rmse"] + 1.0
    )
    if not absolute:  # a local frame: show it fitted to the truth, as the ATE does
        theta, pm, qm = se2_fit(xy, np.column_stack([truth.x, truth.y]))
        xy = apply_se2(xy, theta, pm, qm)
    written = [
        trajectory_figure(
            folder / "trajectory.png", xy, np.column_stack([gt.x, gt.y]),
            outcome.trees.xy if absolute else None, outcome.true_trees, outcome.modes,
        ),
        error_figure(
            folder / "errors.png",
            {"output": (est.t, np.hypot(xy[:, 0] - truth.x, xy[:, 1] - truth.y))},
        ),
    ]  # fmt: skip
    if outcome.pairs:
        written.append(histogram_figure(folder / "histograms.png", pair_errors(outcome.pairs, gt)))
    return written


def pair_errors(pairs: list[RelativePose], gt: Trajectory2D) -> np.ndarray:
    """Radar odometry errors (dx, dy, dyaw) of each pair against the true relative pose."""
    if not pairs:
        return np.zeros((0, 3))
    # Both ends of every pair in one interpolation: (t0, t1) interleaved, so that each pair is a
    # consecutive couple of poses.
    ends = np.clip([t for p in pairs for t in (p.t0, p.t1)], gt.t[0], gt.t[-1])
    truth = interpolate(gt, ends).relative()[::2]
    err = np.array([(p.dx, p.dy, p.dyaw) for p in pairs]) - truth
    err[:, 2] = np.angle(np.exp(1j * err[:, 2]))
    return err


def write_modes(path: Path, outcome: SlamOutcome) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "mode"])
        for est, mode in zip(outcome.estimates, outcome.modes, strict=True):
            w.writerow([f"{est.t:.6f}", mode])


def write_events(path: Path, events: list) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t", "sensor", "from", "to", "reason"])
        for e in events:
            w.writerow([f"{e.t:.6f}", e.sensor, e.old_state, e.new_state, e.reason])


def write_tree_map(path: Path, trees: TreeMap) -> None:
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "x", "y", "var_x", "var_y", "cov_xy", "sightings"])
        for j, (x, y), cov, n in zip(
            trees.ids, trees.xy, trees.covariance, trees.sightings, strict=True
        ):
            w.writerow(
                [
                    int(j),
                    f"{x:.4f}",
                    f"{y:.4f}",
                    f"{cov[0, 0]:.6f}",
                    f"{cov[1, 1]:.6f}",
                    f"{cov[0, 1]:.6f}",
                    int(n),
                ]
            )


def format_summary(outcome: SlamOutcome, cfg: SlamConfig, dataset: Path) -> str:
    state = "PARTIAL (interrupted): the trajectory ends early" if outcome.partial else "complete"
    rate = outcome.scans / outcome.seconds if outcome.seconds > 0 else float("nan")
    lines = [
        f"radarslam slam: {state}",
        f"dataset:   {dataset}",
        f"sensors:   {', '.join(s.value for s in cfg.sensors)}   mode: {cfg.mode.value}",
        f"scans:     {outcome.scans} in {outcome.seconds:.1f} s ({rate:.1f} scans/s)",
        f"keyframes: {len(outcome.estimates)}   trees mapped: {len(outcome.trees.ids)}",
        "counters:  " + ", ".join(f"{k} {v}" for k, v in outcome.counters.items()),
    ]
    m = outcome.metrics
    if m is not None:
        lines.append(
            f"ATE RMSE:  {m['ate_rmse']:.3f} m (aligned), {m['ate_rmse_unaligned']:.3f} m "
            f"(as estimated), {m['ate_rmse_smoothed']:.3f} m (smoothed)"
        )
        if m["kitti_t_pct"] is not None:
            lines.append(
                f"KITTI:     {m['kitti_t_pct']:.2f} %  {m['kitti_r_deg_per_100m']:.2f} deg/100 m"
            )
        if m["map_rmse"] is not None:
            lines.append(
                f"tree map:  RMSE {m['map_rmse']:.3f} m, "
                f"{m['map_matched']:.0%} matched to true trees"
            )
        if m["association_precision"] is not None:
            lines.append(f"tree association precision: {m['association_precision']:.2%}")
    return "\n".join(lines)


def counters_dict(*parts: object) -> dict[str, int]:
    out: dict[str, int] = {}
    for part in parts:
        out.update({k: int(v) for k, v in asdict(part).items()})  # type: ignore[call-overload]
    return out
