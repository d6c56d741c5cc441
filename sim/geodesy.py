"""WGS84 geodetic <-> local ENU, exact to well below a millimetre at vehicle scales.

The local frame is East-North-Up at a datum (lat0, lon0, h0): simulator x points east, y north.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)


@dataclass(frozen=True)
class Datum:
    """Origin of the local ENU frame. The default sits in an orchard near Santiago, Chile."""

    latitude: float = -33.4986
    longitude: float = -70.6110
    altitude: float = 600.0


def geodetic_to_ecef(lat_deg, lon_deg, h):
    lat, lon = np.deg2rad(lat_deg), np.deg2rad(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return (
        (n + h) * np.cos(lat) * np.cos(lon),
        (n + h) * np.cos(lat) * np.sin(lon),
        (n * (1.0 - WGS84_E2) + h) * np.sin(lat),
    )


def ecef_to_geodetic(x, y, z, iterations: int = 6):
    """Iterative latitude (converges to ~1e-12 rad in a few steps near the surface)."""
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1.0 - WGS84_E2))
    h = np.zeros_like(p)
    for _ in range(iterations):
        n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1.0 - WGS84_E2 * n / (n + h)))
    return np.rad2deg(lat), np.rad2deg(lon), h


def _rotation(datum: Datum) -> np.ndarray:
    lat, lon = np.deg2rad(datum.latitude), np.deg2rad(datum.longitude)
    sl, cl, so, co = np.sin(lat), np.cos(lat), np.sin(lon), np.cos(lon)
    return np.array([[-so, co, 0.0], [-sl * co, -sl * so, cl], [cl * co, cl * so, sl]])


def enu_to_geodetic(east, north, up, datum: Datum):
    origin = np.array(geodetic_to_ecef(datum.latitude, datum.longitude, datum.altitude))
    enu = np.stack(np.broadcast_arrays(east, north, up)).astype(float)
    ecef = _rotation(datum).T @ enu.reshape(3, -1) + origin[:, None]
    lat, lon, h = ecef_to_geodetic(*ecef)
    shape = np.shape(enu[0])
    return lat.reshape(shape), lon.reshape(shape), h.reshape(shape)


def geodetic_to_enu(lat_deg, lon_deg, h, datum: Datum):
    origin = np.array(geodetic_to_ecef(datum.latitude, datum.longitude, datum.altitude))
    ecef = np.stack(np.broadcast_arrays(*geodetic_to_ecef(lat_deg, lon_deg, h))).astype(float)
    enu = _rotation(datum) @ (ecef.reshape(3, -1) - origin[:, None])
    shape = np.shape(ecef[0])
    return enu[0].reshape(shape), enu[1].reshape(shape), enu[2].reshape(shape)
