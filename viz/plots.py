"""Report figures (matplotlib, no display): trajectory and tree map, error against time, and the
K2Pi paper's histograms of the scan-to-scan errors in phi, dx and dy."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

MODE_COLOURS = {"GRAPH": "tab:blue", "EKF": "tab:orange", "DEAD_RECKONING": "tab:red"}


def _figure(rows: int = 1, cols: int = 1, size=(8.0, 6.0)):
    """A figure and its axes grid, without pyplot (whose import costs about a second)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=size)
    return fig, fig.subplots(rows, cols, squeeze=False)


def trajectory_figure(
    path: Path,
    estimate: np.ndarray,
    truth: np.ndarray | None,
    trees: np.ndarray | None = None,
    true_trees: np.ndarray | None = None,
    modes: Sequence[str] = (),
) -> Path:
    """Estimated path [n, 2] (coloured by supervisor mode) over the truth and the tree maps."""
    fig, axes = _figure()
    ax = axes[0, 0]
    if true_trees is not None and len(true_trees):
        ax.scatter(*true_trees.T, s=6, c="0.75", label="true trees")
    if trees is not None and len(trees):
        ax.scatter(*trees.T, s=8, marker="x", c="tab:green", label="mapped trees")
    if truth is not None:
        ax.plot(*truth.T, c="k", lw=1.0, label="ground truth")
    _modes_path(ax, estimate, modes)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.legend(loc="best", fontsize=8)
    return _save(fig, path)


def _modes_path(ax, xy: np.ndarray, modes: Sequence[str]) -> None:
    if not len(modes):
        ax.plot(*xy.T, c="tab:blue", lw=1.2, label="estimate")
        return
    if len(xy) < 2:
        return
    labelled: set[str] = set()
    # One line per run of a mode (a line per segment made this figure take seconds).
    changes = [k for k in range(2, len(xy)) if modes[k] != modes[k - 1]]
    for start, end in zip([1, *changes], [*changes, len(xy)], strict=True):
        mode = modes[start]
        label = None if mode in labelled else f"estimate ({mode})"
        labelled.add(mode)
        ax.plot(*xy[start - 1 : end].T, c=MODE_COLOURS.get(mode, "0.5"), lw=1.4, label=label)


def error_figure(
    path: Path,
    errors: Mapping[str, tuple[np.ndarray, np.ndarray]],
    windows: Sequence[tuple[float, float, str]] = (),
) -> Path:
    """Position error against time per estimator, fault windows shaded."""
    fig, axes = _figure(size=(9.0, 4.5))
    ax = axes[0, 0]
    for start, end, label in windows:
        ax.axvspan(start, end, color="0.9")
        ax.text(start, 0.98, label, transform=ax.get_xaxis_transform(), fontsize=7, va="top")
    for name, (t, err) in errors.items():
        ax.plot(t, err, lw=1.0, label=name)
    ax.set_yscale("symlog", linthresh=0.1)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def histogram_figure(path: Path, errors: np.ndarray) -> Path:
    """The paper's per-pair error histograms: phi (deg), dx and dy (m); errors [n, 3]."""
    fig, axes = _figure(1, 3, size=(11.0, 3.5))
    names = ("phi (deg)", "dx (m)", "dy (m)")
    values = (np.degrees(errors[:, 2]), errors[:, 0], errors[:, 1])
    for ax, name, v in zip(axes[0], names, values, strict=True):
        lo, hi = np.percentile(v, [1, 99]) if len(v) else (0.0, 1.0)
        ax.hist(
            v, bins=50, range=(lo, hi) if hi > lo else None, color="tab:blue", histtype="stepfilled"
        )
        iqr = np.subtract(*np.percentile(v, [75, 25])) if len(v) else 0.0
        ax.set_title(f"{name}: median {np.median(v):.3g}, iqr {iqr:.3g}", fontsize=9)
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path
