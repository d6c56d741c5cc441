"""Quick-look figure: scene, ground-truth trajectory, one polar scan and its Cartesian PPI."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass
class QuickLookData:
    title: str
    landmark_xy: np.ndarray  # (m, 2)
    landmark_kinds: list[str]
    walls: np.ndarray  # (w, 4)
    trajectory_xy: np.ndarray  # (n, 2), may be empty
    scan_pose: tuple[float, float, float] | None  # where the shown scan was taken
    polar_db: np.ndarray | None  # [ray, bin]
    azimuths: np.ndarray | None
    max_range: float
    ppi_db: np.ndarray | None
    ppi_extent: float  # half-width of the PPI image, m
    scan_label: str = "polar scan"  # what the lower-left panel shows
    map_label: str = "Cartesian PPI"  # what the lower-right panel shows


KIND_COLOURS = {"trunk": "tab:green", "pole": "tab:gray", "rock": "tab:brown"}


def save_quicklook(data: QuickLookData, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(13, 11))
    _scene(axes[0, 0], data)
    _trajectory(axes[0, 1], data)
    _polar(axes[1, 0], data)
    _ppi(axes[1, 1], data)
    fig.suptitle(data.title)
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.partial.png")
    fig.savefig(tmp, dpi=90)
    plt.close(fig)
    tmp.replace(path)
    return path


def _draw_scene(ax, data: QuickLookData, size: float) -> None:
    if len(data.walls):
        segs = list(data.walls.reshape(-1, 2, 2))
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(segs, colors="tab:blue", linewidths=0.6, label="walls"))
    kinds = np.array(data.landmark_kinds)
    for kind in sorted(set(data.landmark_kinds)):
        pts = data.landmark_xy[kinds == kind]
        ax.scatter(
            pts[:, 0],
            pts[:, 1],
            s=size,
            color=KIND_COLOURS.get(kind, "tab:olive"),
            label=f"{kind} ({len(pts)})",
        )


def _scene(ax, data: QuickLookData) -> None:
    _draw_scene(ax, data, 4)
    ax.set_title("scene: landmarks and walls (ground truth)")
    _finish_map(ax, data)


def _trajectory(ax, data: QuickLookData) -> None:
    _draw_scene(ax, data, 1)
    if len(data.trajectory_xy):
        xy = data.trajectory_xy
        ax.plot(xy[:, 0], xy[:, 1], color="tab:red", lw=1.2, label="ground truth")
        ax.plot(*xy[0], "o", color="tab:red", label="start")
    if data.scan_pose is not None:
        x, y, yaw = data.scan_pose
        ax.arrow(x, y, 5 * np.cos(yaw), 5 * np.sin(yaw), width=0.8, color="k", label="shown scan")
    ax.set_title("ground-truth trajectory")
    _finish_map(ax, data)


def _finish_map(ax, data: QuickLookData) -> None:
    pts = [p for p in (data.landmark_xy, data.trajectory_xy, data.walls.reshape(-1, 2)) if len(p)]
    if pts:
        allp = np.concatenate(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        ax.set_xlim(lo[0] - 5, hi[0] + 5)
        ax.set_ylim(lo[1] - 5, hi[1] + 5)
    ax.set_aspect("equal")
    ax.set_xlabel("x east [m]")
    ax.set_ylabel("y north [m]")
    ax.legend(loc="upper right", fontsize=7)


def _polar(ax, data: QuickLookData) -> None:
    if data.polar_db is None or data.azimuths is None:
        ax.set_axis_off()
        ax.set_title("no panoramic scan")
        return
    order = np.argsort(data.azimuths)
    im = ax.imshow(
        data.polar_db[order],
        aspect="auto",
        origin="lower",
        cmap="inferno",
        extent=(
            0,
            data.max_range,
            np.rad2deg(data.azimuths[order[0]]),
            np.rad2deg(data.azimuths[order[-1]]),
        ),
    )
    ax.set_xlabel("range [m]")
    ax.set_ylabel("azimuth [deg, CCW from forward]")
    ax.set_title(f"{data.scan_label} [dB]")
    ax.figure.colorbar(im, ax=ax, shrink=0.8)


def _ppi(ax, data: QuickLookData) -> None:
    if data.ppi_db is None:
        ax.set_axis_off()
        return
    e = data.ppi_extent
    im = ax.imshow(data.ppi_db, cmap="inferno", extent=(e, -e, -e, e))
    ax.set_xlabel("y left [m] (sensor frame)")
    ax.set_ylabel("x forward [m]")
    ax.set_title(f"{data.map_label} [dB]")
    ax.figure.colorbar(im, ax=ax, shrink=0.8)
