"""Synthetic Cartesian maps of Gaussian blobs at known positions, in the sensor frame."""

import numpy as np

from frontend.ppi import CartesianGrid

GRID = CartesianGrid(0.5, 241)


def world_points(seed: int = 0, n: int = 70) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = rng.uniform(5.0, 50.0, n)
    a = rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a), rng.uniform(1.0, 10.0, n)])


def render(points: np.ndarray, grid: CartesianGrid = GRID, sigma: float = 0.8) -> np.ndarray:
    x, y = grid.xy()
    image = np.zeros(x.shape, np.float32)
    for px, py, w in points:
        image += w * np.exp(-((x - px) ** 2 + (y - py) ** 2) / (2 * sigma**2)).astype(np.float32)
    return image


def seen_from(points: np.ndarray, dx: float, dy: float, yaw: float) -> np.ndarray:
    """The points in the frame of a sensor that moved by (dx, dy) and turned by yaw."""
    c, s = np.cos(yaw), np.sin(yaw)
    rel = points[:, :2] - (dx, dy)
    return np.column_stack(
        [c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1], points[:, 2]]
    )
