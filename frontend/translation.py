"""Translation between two maps once rotation is removed: windowed phase correlation, sub-pixel.

The current scan is de-rotated in polar form (each ray moved to azimuth + phi), so the cached
polar-to-Cartesian geometry is reused; its map M then satisfies M(q) = P_k(q + d), d = (dx, dy) in
the frame of scan k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from frontend.correlation import phase_correlate_2d


@dataclass(frozen=True)
class TranslationEstimate:
    dx: float  # m, longitudinal, frame of the previous scan
    dy: float  # m, lateral
    psr: float


def rotate_polar(polar: np.ndarray, azimuths: np.ndarray, phi: float) -> np.ndarray:
    """Polar data as if every ray had been taken at azimuth + phi (blend of neighbour rays)."""
    order = np.argsort(azimuths)
    az = np.unwrap(azimuths[order])
    source = np.mod(azimuths[order] - phi - az[0], 2 * np.pi) + az[0]
    ext_az = np.concatenate([az, [az[0] + 2 * np.pi]])
    pos = np.interp(source, ext_az, np.arange(len(az) + 1))
    lo = np.floor(pos).astype(int)
    w = (pos - lo).astype(np.float32)[:, None]
    rows = order[lo % len(az)], order[(lo + 1) % len(az)]
    out = np.empty_like(polar, dtype=np.float32)
    out[order] = (1 - w) * polar[rows[0]] + w * polar[rows[1]]
    return out


def estimate_translation(
    previous: np.ndarray, derotated: np.ndarray, cell_size: float, taper: np.ndarray
) -> TranslationEstimate:
    """d such that derotated(q) = previous(q + d); image rows are -x, columns -y."""
    peak = phase_correlate_2d(previous * taper, derotated * taper)
    return TranslationEstimate(
        float(peak.shift[0] * cell_size), float(peak.shift[1] * cell_size), peak.psr
    )
