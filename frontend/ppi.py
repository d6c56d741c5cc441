"""Panoramic (PPI) map: polar [ray, bin] to a Cartesian grid, using each ray's real azimuth.

The bilinear interpolation is precomputed once per geometry as a sparse matrix, so converting a
scan is a single sparse mat-vec. Image convention: row 0 is the far forward edge (+x up), column 0
the far left edge (+y to the left), the sensor sits at the centre pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse

from frontend.compiled import compiled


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


def _sorted_ray_position(azimuths: np.ndarray, angles: np.ndarray):
    """Fractional position of each angle among the rays sorted by real azimuth (with wrap-around).

    Returns the sort order, the position (ray order[k] sits at k; -1 is the last ray seen across
    the wrap) and the spacing of the two rays around each angle.
    """
    order = np.argsort(azimuths)
    az = azimuths[order]
    az_ext = np.concatenate([[az[-1] - 2 * np.pi], az, [az[0] + 2 * np.pi]])
    # Fold angles outside the covered span, whatever range (-pi..pi, 0..2 pi) the azimuths use.
    outside = (angles < az_ext[0]) | (angles > az_ext[-1])
    angles = np.where(outside, az[0] + np.mod(angles - az[0], 2 * np.pi), angles)
    j = np.clip(np.searchsorted(az_ext, angles), 1, len(az_ext) - 1)
    spacing = az_ext[j] - az_ext[j - 1]
    w = np.clip((angles - az_ext[j - 1]) / spacing, 0.0, 1.0)
    return order, (j - 2) + w, spacing


def _azimuth_weights(azimuths: np.ndarray, angles: np.ndarray):
    """Neighbouring rays (by real azimuth, with wrap-around) and the weight of the second one."""
    order, pos, _ = _sorted_ray_position(azimuths, angles)
    lo = np.floor(pos).astype(np.int64)
    n = len(order)
    return order[lo % n], order[(lo + 1) % n], pos - lo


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

    With a constant velocity (vx, vy, yaw rate w) in the sensor frame, the sensor at ray time t_i
    sits at (v dt, w dt) relative to the reference, dt = t_i - t_ref; a map pixel q (reference
    frame) is seen by its ray at R(-w dt)(q - v dt) ~ q - v dt - w dt J q. To first order that
    moves the pixel's polar position by dt times a velocity-weighted sum of per-pixel
    coefficients, cached per azimuth set; the polar data are then sampled bilinearly
    (map_coordinates order 1, grid-wrap in azimuth, 0 off the bins). An extra `rotation` phi draws
    every point at R(phi) q, as de-rotation by phi does. All in float32, in one compiled pass
    (numba) over the pixels: 1.5-2x faster than the blocked numpy passes it replaced, with the
    same bits.
    """

    def __init__(self, grid: CartesianGrid, max_range: float):
        self.grid = grid
        x, y = grid.xy()
        r = np.hypot(x, y).ravel()
        self.inside = (r <= max_range) & (r > 0)  # the centre has no direction: always 0
        self.pixels = np.flatnonzero(self.inside)  # where the compiled loop writes, in order
        x32 = x.ravel()[self.inside].astype(np.float32)
        y32 = y.ravel()[self.inside].astype(np.float32)
        self.x, self.y = x32, y32
        self.r0 = np.hypot(x32, y32)
        self.a0 = np.arctan2(y32, x32)
        # r = r0 - dt (vx cos a0 + vy sin a0)
        self.range_per_vx, self.range_per_vy = -x32 / self.r0, -y32 / self.r0
        self._key: bytes | None = None

    def _azimuth_geometry(self, azimuths: np.ndarray) -> None:
        """Per azimuth set: each pixel's sorted-ray position, where its time is read (ray and
        fraction, as np.interp over positions 0..n clamps them) and how motion moves it."""
        key = np.asarray(azimuths, dtype=float).tobytes()
        if key == self._key:
            return
        self.order, pos, spacing = _sorted_ray_position(azimuths, self.a0)
        self.pos0 = pos.astype(np.float32)
        spacing = spacing.astype(np.float32)
        # pos = pos0 + dt (vx y - vy x - w r0^2) / (r0^2 spacing)
        scale = 1.0 / (self.r0**2 * spacing)
        self.pos_per_vx, self.pos_per_vy = self.y * scale, -self.x * scale
        self.pos_per_w = -1.0 / spacing
        clamped = np.clip(self.pos0, 0.0, len(azimuths))
        self.time_ray = np.floor(clamped).astype(np.intp)
        self.time_fraction = clamped - self.time_ray.astype(np.float32)
        # The rays in sorted order, with the last one before them and the first after them.
        self.table_rows = np.concatenate([self.order[-1:], self.order, self.order[:1]])
        self._key = key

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
        dt_ray = (ray_times - t_ref).astype(np.float32)
        if rotation:
            # Rotating the scan moves each ray's data, and its time, to azimuth + phi.
            polar = rotate_polar(polar, azimuths, rotation)
            dt_ray = rotate_polar(dt_ray[:, None], azimuths, rotation)[:, 0]
            c, s = np.cos(rotation), np.sin(rotation)
            velocity = (
                c * velocity[0] - s * velocity[1],
                s * velocity[0] + c * velocity[1],
                velocity[2],
            )
        self._azimuth_geometry(azimuths)
        table = _padded_rows(polar[self.table_rows])
        times = np.append(dt_ray[self.order], dt_ray[self.order[0]])
        slope = np.append(np.diff(times), np.float32(0.0))  # position n reads times[n] exactly
        image = np.zeros(self.grid.n_pixels**2, np.float32)
        vx, vy, w = (np.float32(v) for v in velocity)
        _deskewed_samples(
            self.time_ray, self.time_fraction, times, slope, self.pos0, self.pos_per_vx,
            self.pos_per_vy, self.pos_per_w, self.r0, self.range_per_vx, self.range_per_vy,
            vx, vy, w, np.float32(range_offset), np.float32(range_resolution), table,
            polar.shape[1], self.pixels, image,
        )  # fmt: skip
        return image.reshape(self.grid.n_pixels, self.grid.n_pixels)


def rotate_polar(polar: np.ndarray, azimuths: np.ndarray, phi: float) -> np.ndarray:
    """Polar data as if every ray had been taken at azimuth + phi (blend of neighbour rays)."""
    rows0, rows1, w = _azimuth_weights(azimuths, np.angle(np.exp(1j * (azimuths - phi))))
    w = w.astype(np.float32)[:, None]
    return ((1 - w) * polar[rows0] + w * polar[rows1]).astype(np.float32)


def _padded_rows(rows: np.ndarray) -> np.ndarray:
    """The rows (the sorted rays with the last before them and the first after) with two spare
    zero bins each: map_coordinates reads past the last bin with weight 0, and a sample off the
    bins is sent to the spares, so it reads 0 from all four bilinear neighbours."""
    n_rows, n_bins = rows.shape
    table = np.zeros((n_rows, n_bins + 2), np.float32)
    table[:, :n_bins] = rows
    return table


@compiled()
def _deskewed_samples(
    time_ray, time_fraction, times, slope, pos0, pos_per_vx, pos_per_vy, pos_per_w, r0,
    range_per_vx, range_per_vy, vx, vy, w, range_offset, range_resolution, table, n_bins, pixels,
    out,
):  # fmt: skip
    """Each pixel's (sorted-ray position, range bin) with the motion applied, sampled as
    map_coordinates(polar, order=1, mode="grid-wrap") would, masked to 0 off the bins; pixel i
    (of those inside the range) goes to out[pixels[i]].

    One pass in float32, in the order of the numpy expressions it replaced (bit-identical).
    """
    n_rays = np.float32(table.shape[0] - 2)
    one, last_bin, spare = np.float32(1.0), np.float32(n_bins - 1), np.float32(n_bins)
    flat, row_step = table.ravel(), n_bins + 2
    stride = np.float32(row_step)  # the index is computed in float32, as numpy did
    for i in range(pixels.size):
        ray = time_ray[i]
        dt = slope[ray] * time_fraction[i] + times[ray]  # np.interp(pos0, 0..n, times)
        pos = (pos_per_vx[i] * vx + pos_per_vy[i] * vy + pos_per_w[i] * w) * dt + pos0[i]
        f = (range_per_vx[i] * vx + range_per_vy[i] * vy) * dt + r0[i] - range_offset
        f /= range_resolution
        if not (f >= 0 and f <= last_bin):
            f = spare  # off the bins (or NaN): the spare zero bins
        if pos <= -one or pos >= n_rays:  # grid-wrap into [-1, n): row 0 is the last ray
            pos = np.mod(pos + one, n_rays) - one
        if not pos >= -one:  # NaN (a NaN ray time or velocity): no sample rather than a wild read
            out[pixels[i]] = np.nan
            continue
        row, col = np.floor(pos), np.floor(f)
        t_row, t_col = pos - row, f - col
        k = int((row + one) * stride + col)  # exact: small integers
        near, far = flat[k], flat[k + row_step]
        near += t_col * (flat[k + 1] - near)
        far += t_col * (flat[k + row_step + 1] - far)
        out[pixels[i]] = (far - near) * t_row + near
