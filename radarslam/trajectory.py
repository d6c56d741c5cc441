"""2D trajectories: SE(2) composition and TUM files (`t x y z qx qy qz qw`, z = 0)."""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from radarslam.errors import DatasetError


@dataclass
class Trajectory2D:
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray

    def __len__(self) -> int:
        return len(self.t)

    def relative(self) -> np.ndarray:
        """(dx, dy, dyaw) of each consecutive pair, in the frame of the earlier pose."""
        c, s = np.cos(self.yaw[:-1]), np.sin(self.yaw[:-1])
        ddx, ddy = np.diff(self.x), np.diff(self.y)
        dyaw = np.angle(np.exp(1j * np.diff(self.yaw)))
        return np.column_stack([c * ddx + s * ddy, -s * ddx + c * ddy, dyaw])

    def path_length(self) -> np.ndarray:
        return np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(self.x), np.diff(self.y)))])

    def matrices(self) -> np.ndarray:
        """(n, 3, 3) homogeneous SE(2) matrices."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        m = np.zeros((len(self), 3, 3))
        m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c
        m[:, 0, 2], m[:, 1, 2], m[:, 2, 2] = self.x, self.y, 1.0
        return m


def compose(relative: np.ndarray, t: np.ndarray, start=(0.0, 0.0, 0.0)) -> Trajectory2D:
    """Chain relative motions (dx, dy, dyaw per step) from `start` into poses stamped `t`."""
    x, y, yaw = [start[0]], [start[1]], [start[2]]
    for dx, dy, dyaw in relative:
        c, s = math.cos(yaw[-1]), math.sin(yaw[-1])
        x.append(x[-1] + c * dx - s * dy)
        y.append(y[-1] + s * dx + c * dy)
        yaw.append(math.remainder(yaw[-1] + dyaw, 2 * math.pi))
    return Trajectory2D(np.asarray(t, float), np.array(x), np.array(y), np.array(yaw))


def write_tum(path: Path, traj: Trajectory2D) -> None:
    """Written under a temporary name and renamed, so a partial file never looks complete."""
    tmp = path.with_name(f".{path.name}.partial")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(tmp, "w") as f:
        for t, x, y, yaw in zip(traj.t, traj.x, traj.y, traj.yaw, strict=True):
            f.write(
                f"{t:.9f} {x:.6f} {y:.6f} 0 0 0 {math.sin(yaw / 2):.9f} {math.cos(yaw / 2):.9f}\n"
            )
    os.replace(tmp, path)


def read_tum(path: Path) -> Trajectory2D:
    try:
        rows = [
            line.split()
            for line in path.read_text().splitlines()
            if line.strip() and not line.startswith("#")
        ]
        data = np.array(rows, dtype=float)
    except (OSError, ValueError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not a TUM trajectory ({exc})") from None
    if data.ndim != 2 or data.shape[1] != 8 or len(data) < 2:
        raise DatasetError(f"{path}: a TUM trajectory needs at least two lines of 8 numbers")
    if not np.all(np.isfinite(data)):
        raise DatasetError(f"{path}: NaN or infinite values")
    if np.any(np.diff(data[:, 0]) <= 0):
        raise DatasetError(f"{path}: timestamps are not increasing")
    qx, qy, qz, qw = data[:, 4], data[:, 5], data[:, 6], data[:, 7]
    yaw = np.arctan2(2 * (qw * qz + qx * qy), 1 - 2 * (qy**2 + qz**2))
    return Trajectory2D(data[:, 0], data[:, 1], data[:, 2], yaw)


def interpolate(traj: Trajectory2D, t: np.ndarray) -> Trajectory2D:
    """Poses at times `t` (inside the trajectory's span), linear in position and unwrapped yaw."""
    yaw = np.unwrap(traj.yaw)
    return Trajectory2D(
        np.asarray(t, float), np.interp(t, traj.t, traj.x), np.interp(t, traj.t, traj.y),
        np.angle(np.exp(1j * np.interp(t, traj.t, yaw))),
    )  # fmt: skip
