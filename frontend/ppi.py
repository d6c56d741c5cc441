"""Panoramic (PPI) map: polar [ray, bin] to a Cartesian grid, using each ray's real azimuth.

The bilinear interpolation is precomputed once per geometry as a sparse matrix, so converting a
scan is a single sparse mat-vec. Image convention: row 0 is the far forward edge (+x up), column 0
the far left edge (+y to the left), the sensor sits at the centre pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse


@dataclass(frozen=True)
class CartesianGrid:
    cell_size: float  # m per pixel
    n_pixels: int  # image is n_pixels x n_pixels

    @property
    def center(self) -> float:
        return (self.n_pixels - 1) / 2.0

    def xy(self) -> tuple[np.ndarray, np.ndarray]:
        """x (forward) and y (left) of every pixel centre."""
        idx = np.arange(self.n_pixels)
        x = (self.center - idx)[:, None] * self.cell_size
        y = (self.center - idx)[None, :] * self.cell_size
        return np.broadcast_to(x, (self.n_pixels,) * 2), np.broadcast_to(y, (self.n_pixels,) * 2)


class PolarToCartesian:
    """Precomputed polar-to-Cartesian resampling for one scan geometry."""

    def __init__(
        self,
        azimuths: np.ndarray,
        n_bins: int,
        range_resolution: float,
        grid: CartesianGrid,
        range_offset: float = 0.0,
    ):
        self.grid = grid
        self.shape = (len(azimuths), n_bins)
        self.key = geometry_key(azimuths, n_bins, range_resolution, range_offset)
        x, y = grid.xy()
        rows0, rows1, w_az = _azimuth_weights(
            np.asarray(azimuths, dtype=float), np.arctan2(y, x).ravel()
        )
        f = (np.hypot(x, y).ravel() - range_offset) / range_resolution
        b0 = np.floor(f).astype(np.int64)
        w_r = f - b0
        inside = (f >= 0) & (b0 + 1 < n_bins)
        pix = np.flatnonzero(inside)
        b0, w_r, rows0, rows1, w_az = b0[pix], w_r[pix], rows0[pix], rows1[pix], w_az[pix]
        cols = np.concatenate(
            [
                rows0 * n_bins + b0,
                rows0 * n_bins + b0 + 1,
                rows1 * n_bins + b0,
                rows1 * n_bins + b0 + 1,
            ]
        )
        vals = np.concatenate(
            [(1 - w_az) * (1 - w_r), (1 - w_az) * w_r, w_az * (1 - w_r), w_az * w_r]
        )
        self.matrix = sparse.csr_matrix(
            (vals.astype(np.float32), (np.tile(pix, 4), cols)),
            shape=(grid.n_pixels**2, n_bins * len(azimuths)),
        )

    def __call__(self, polar: np.ndarray) -> np.ndarray:
        if polar.shape != self.shape:
            raise ValueError(f"polar data {polar.shape} does not match the geometry {self.shape}")
        flat = np.ascontiguousarray(polar, dtype=np.float32).ravel()
        return (self.matrix @ flat).reshape(self.grid.n_pixels, self.grid.n_pixels)


def geometry_key(
    azimuths: np.ndarray, n_bins: int, range_resolution: float, range_offset: float
) -> tuple:
    return (
        np.asarray(azimuths, dtype=float).tobytes(),
        n_bins,
        float(range_resolution),
        float(range_offset),
    )


def _azimuth_weights(azimuths: np.ndarray, angles: np.ndarray):
    """Neighbouring rays (by real azimuth, with wrap-around) and the weight of the second one."""
    order = np.argsort(azimuths)
    az = azimuths[order]
    az_ext = np.concatenate([[az[-1] - 2 * np.pi], az, [az[0] + 2 * np.pi]])
    idx_ext = np.concatenate([[order[-1]], order, [order[0]]])
    j = np.clip(np.searchsorted(az_ext, angles), 1, len(az_ext) - 1)
    w = (angles - az_ext[j - 1]) / (az_ext[j] - az_ext[j - 1])
    return idx_ext[j - 1], idx_ext[j], np.clip(w, 0.0, 1.0)


class PpiCache:
    """Keeps one PolarToCartesian per geometry, so every scan of a sensor reuses it."""

    def __init__(self, grid: CartesianGrid, max_entries: int = 4):
        self.grid = grid
        self.max_entries = max_entries
        self._cache: dict[tuple, PolarToCartesian] = {}

    def get(
        self, azimuths, n_bins: int, range_resolution: float, range_offset: float = 0.0
    ) -> PolarToCartesian:
        key = geometry_key(azimuths, n_bins, range_resolution, range_offset)
        if key not in self._cache:
            if len(self._cache) >= self.max_entries:
                self._cache.pop(next(iter(self._cache)))
            self._cache[key] = PolarToCartesian(
                azimuths, n_bins, range_resolution, self.grid, range_offset
            )
        return self._cache[key]


class DeskewingResampler:
    """Polar to Cartesian at one reference time, each ray moved by the vehicle motion at its time.

    With a constant velocity (vx, vy, yaw rate) in the sensor frame, the sensor at ray time t_i sits
    at (v dt, w dt) relative to the reference, dt = t_i - t_ref; a map pixel q (reference frame) is
    therefore seen by its ray at R(-w dt)(q - v dt). An extra `rotation` phi draws every point at
    R(phi) q, as de-rotation by phi does. Computed per scan, so slower than PolarToCartesian.
    """

    def __init__(self, grid: CartesianGrid, max_range: float):
        self.grid = grid
        x, y = grid.xy()
        inside = np.hypot(x, y).ravel() <= max_range
        self.pixels = np.flatnonzero(inside)
        self.x, self.y = x.ravel()[inside], y.ravel()[inside]

    def __call__(
        self,
        polar: np.ndarray,
        azimuths: np.ndarray,
        ray_times: np.ndarray,
        t_ref: float,
        range_resolution: float,
        range_offset: float,
        velocity: tuple[float, float, float],
        rotation: float = 0.0,
    ) -> np.ndarray:
        vx, vy, w = velocity
        c, s = np.cos(rotation), np.sin(rotation)
        qx, qy = c * self.x + s * self.y, -s * self.x + c * self.y
        dt = _ray_time_at(azimuths, ray_times, np.arctan2(qy, qx)) - t_ref
        px, py = qx - vx * dt, qy - vy * dt
        cw, sw = np.cos(w * dt), np.sin(w * dt)
        rx, ry = cw * px + sw * py, -sw * px + cw * py
        rows0, rows1, w_az = _azimuth_weights(azimuths, np.arctan2(ry, rx))
        f = (np.hypot(rx, ry) - range_offset) / range_resolution
        b0 = np.floor(f).astype(np.int64)
        ok = (f >= 0) & (b0 + 1 < polar.shape[1])
        b0, w_r = np.where(ok, b0, 0), np.where(ok, f - b0, 0.0)
        value = (1 - w_az) * ((1 - w_r) * polar[rows0, b0] + w_r * polar[rows0, b0 + 1])
        value += w_az * ((1 - w_r) * polar[rows1, b0] + w_r * polar[rows1, b0 + 1])
        image = np.zeros(self.grid.n_pixels**2, np.float32)
        image[self.pixels] = np.where(ok, value, 0.0)
        return image.reshape(self.grid.n_pixels, self.grid.n_pixels)


def _ray_time_at(azimuths: np.ndarray, ray_times: np.ndarray, angles: np.ndarray) -> np.ndarray:
    order = np.argsort(azimuths)
    az = azimuths[order]
    az_ext = np.concatenate([[az[-1] - 2 * np.pi], az, [az[0] + 2 * np.pi]])
    t = ray_times[order]
    return np.interp(angles, az_ext, np.concatenate([[t[-1]], t, [t[0]]]))
