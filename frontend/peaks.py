"""Compact returns in a polar scan: CFAR-confirmed local maxima, refined and measured.

CA-CFAR along range marks cells above the local background; the local maxima among them that
stand above the thermal noise and, on a calibrated radar, above the return of the weakest trunk
at their range (radar equation, r^-4: canopy and ground clutter are 15-20 dB weaker) are
candidates. Each candidate's position is refined to a fraction of a cell by a parabola through
its neighbours, and its extent is measured where the return falls WIDTH_LEVEL_DB below its peak:
along its ray, along its range bin, and as the connected blob in the plane (a wall seen
obliquely is a slanted ridge, short along both polar axes but long in the plane).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import label, maximum_filter1d

from frontend.cfar import ca_cfar
from radarslam.types import PolarScan, PowerEncoding, wrap_angle

WIDTH_LEVEL_DB = 6.0
SATURATION_MARGIN_DB = 0.5  # within this of the ceiling a return counts as clipped
FLOOR_RAYS = 64  # rays sampled for the noise floor of each range column
# The floor is a low quantile over rays: in an orchard most rays of a far range column cross
# canopy or a trunk, so the median sits 10-15 dB above the noise there.
FLOOR_QUANTILE = 0.25
BLOB_CELLS_PER_DEPTH = 4  # range sampling of the blob, per point-target depth
EXTENT_REACH = 12  # cells followed along each polar axis when measuring a return's width
BLOB_REACH_BEAMS = 4.0  # the blob is followed this many beam widths across the line of sight
BLOB_REACH_DEPTHS = 3.0  # ... and this many point-target depths along it


@dataclass(frozen=True)
class PeakParams:
    """Lengths in metres, angles in radians."""

    beamwidth: float  # azimuth -3 dB beam width
    point_depth: float  # -6 dB depth along range of a point target's return
    min_range: float
    max_range: float
    guard: float = 1.5  # CFAR guard length on each side of the cell under test
    reference: float = 4.0  # CFAR reference length on each side
    bias_db: float = 12.0
    min_snr_db: float = 15.0  # above the mean thermal noise of the range column (`noise_floor`)
    separation: float = 0.6  # along range between two local maxima on one ray
    max_bearing: float = np.pi  # field of view: |azimuth| at most this
    peak_window_beams: float = 0.5  # a peak is the maximum of +- this many beam widths of rays
    # Calibration: dB of a 1 m^2 point target on boresight, extrapolated to 1 m along the radar
    # equation's r^-4 (None: uncalibrated, no RCS test). Below `stc_range` the radar's
    # sensitivity-time control holds a target's power constant.
    one_m2_db: float | None = None
    stc_range: float = 0.0
    min_rcs_db: float = -12.0  # dBsm: a trunk is stronger; canopy and ground clutter are weaker


@dataclass
class PolarImage:
    """The scan's dB power in the columns around the range window."""

    db: np.ndarray  # [ray, column]
    ranges: np.ndarray  # range of each column
    cell: float  # range bin size
    spacing: float  # mean azimuth step between rays
    ceiling_db: float = np.inf  # 8-bit scans clip here: a return at the ceiling may be far stronger


@dataclass
class Peaks:
    """Candidate point targets: refined polar position, ray time, peak dB and extent."""

    range: np.ndarray
    azimuth: np.ndarray
    time: np.ndarray
    db: np.ndarray
    saturated: np.ndarray  # the peak reached the image's ceiling
    azimuth_width: np.ndarray  # rad
    range_width: np.ndarray  # m
    ray: np.ndarray  # peak cell in the PolarImage
    col: np.ndarray

    def __len__(self) -> int:
        return len(self.range)

    def xy(self) -> np.ndarray:
        return np.column_stack(
            [self.range * np.cos(self.azimuth), self.range * np.sin(self.azimuth)]
        )

    def select(self, keep: np.ndarray) -> Peaks:
        return Peaks(**{f.name: getattr(self, f.name)[keep] for f in fields(self)})


def polar_image(scan: PolarScan, p: PeakParams) -> PolarImage:
    ranges = scan.ranges()
    margin = p.guard + p.reference
    cols = np.flatnonzero((ranges >= p.min_range - margin) & (ranges <= p.max_range + margin))
    spacing = float(np.median(np.abs(np.diff(np.unwrap(scan.azimuths)))))
    ceiling = scan.db_range[1] if scan.encoding is PowerEncoding.DB_U8 else np.inf
    return PolarImage(
        _db_columns(scan, cols), ranges[cols], scan.range_resolution, spacing, ceiling
    )


def _db_columns(scan: PolarScan, cols: np.ndarray) -> np.ndarray:
    """dB power of some range columns only: converting the whole scan costs more than the rest."""
    assert scan.power is not None
    power = scan.power[:, cols]
    if scan.encoding is PowerEncoding.DB_U8:
        lo, hi = scan.db_range
        lut = np.linspace(lo, hi, 256, dtype=np.float32)
        return lut[power]
    return (10.0 * np.log10(np.maximum(power, 1e-12))).astype(np.float32)


def detect_peaks(scan: PolarScan, image: PolarImage, p: PeakParams) -> Peaks:
    """Local maxima that pass CA-CFAR along range, inside [min_range, max_range]."""
    db, cell = image.db, image.cell
    n_ref = max(1, round(p.reference / cell))
    hits = ca_cfar(db, round(p.guard / cell), n_ref, p.bias_db, axis=1, edges="pad")
    half_rays = max(1, int(p.peak_window_beams * p.beamwidth / image.spacing))
    hits &= db >= _local_max(db, half_rays, round(p.separation / cell))
    hits &= db >= (noise_floor(db) + p.min_snr_db)[None, :]
    hits &= db >= min_power_db(image, p)[None, :]
    hits &= ((image.ranges >= p.min_range) & (image.ranges <= p.max_range))[None, :]
    hits[:, [0, -1]] = False  # the parabola needs both range neighbours
    hits &= (np.abs(scan.azimuths) <= p.max_bearing)[:, None]
    ray, col = np.nonzero(hits)
    return _refined(scan, image, ray, col)


def noise_floor(db: np.ndarray) -> np.ndarray:
    """Mean thermal noise (dB) of each range column, from a low quantile over a sample of rays.

    Square-law detected Gaussian noise is exponential: its q-quantile lies -10 log10(-ln(1 - q))
    dB (5.4 dB for q = 1/4) below its mean. Clutter in a share c < 1 - q of the rays only moves
    it to the noise's q / (1 - c) quantile (c = 1/2: 3.8 dB up), where the median breaks down."""
    sample = db[:: max(1, len(db) // FLOOR_RAYS)]
    quantile = np.quantile(sample, FLOOR_QUANTILE, axis=0)
    return quantile - 10.0 * np.log10(-np.log1p(-FLOOR_QUANTILE))


def min_power_db(image: PolarImage, p: PeakParams) -> np.ndarray:
    """Weakest dB a trunk of `min_rcs_db` gives in each range column (radar equation, r^-4);
    -inf when uncalibrated. Never above the ceiling: a clipped return may be far stronger."""
    if p.one_m2_db is None:
        return np.full(len(image.ranges), -np.inf)
    r = np.maximum(image.ranges, max(p.stc_range, 1e-3))
    level = p.one_m2_db + p.min_rcs_db - 40.0 * np.log10(r)
    return np.minimum(level, image.ceiling_db - SATURATION_MARGIN_DB)


def _refined(scan: PolarScan, image: PolarImage, ray: np.ndarray, col: np.ndarray) -> Peaks:
    db = image.db
    before, after = (ray - 1) % db.shape[0], (ray + 1) % db.shape[0]
    peak = db[ray, col]
    d_bin = parabola_vertex(db[ray, col - 1], peak, db[ray, col + 1])
    d_ray = parabola_vertex(db[before, col], peak, db[after, col])
    return Peaks(
        range=image.ranges[col] + d_bin * image.cell,
        azimuth=azimuth_between(scan.azimuths, ray, d_ray),
        time=scan.ray_times[ray],
        db=peak,
        saturated=peak >= image.ceiling_db - SATURATION_MARGIN_DB,
        azimuth_width=_run_length(db, ray, col, axis=0) * image.spacing,
        range_width=_run_length(db, ray, col, axis=1) * image.cell,
        ray=ray,
        col=col,
    )


def _local_max(db: np.ndarray, half_rays: int, half_bins: int) -> np.ndarray:
    """Maximum over (2 half_rays + 1) x (2 half_bins + 1) cells, wrapping around in azimuth."""
    along_range = maximum_filter1d(db, 2 * max(1, half_bins) + 1, axis=1, mode="nearest")
    out = along_range.copy()
    for shift in range(1, half_rays + 1):
        np.maximum(out, np.roll(along_range, shift, axis=0), out=out)
        np.maximum(out, np.roll(along_range, -shift, axis=0), out=out)
    return out


def parabola_vertex(left: np.ndarray, centre: np.ndarray, right: np.ndarray) -> np.ndarray:
    """Offset of the vertex of the parabola through three equally spaced samples, in cells."""
    curvature = left - 2 * centre + right
    peaked = curvature < 0
    offset = 0.5 * (left - right) / np.where(peaked, curvature, -1.0)
    return np.clip(np.where(peaked, offset, 0.0), -0.5, 0.5)


def azimuth_between(azimuths: np.ndarray, ray: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """Azimuth a fraction of a ray away from `ray`, using the real (uneven) ray azimuths."""
    step = np.where(offset >= 0, 1, -1)
    neighbour = azimuths[(ray + step) % len(azimuths)]
    delta = np.angle(np.exp(1j * (neighbour - azimuths[ray])))
    return np.asarray(wrap_angle(azimuths[ray] + np.abs(offset) * delta), dtype=float)


def _run_length(db: np.ndarray, ray: np.ndarray, col: np.ndarray, axis: int) -> np.ndarray:
    """Cells in the contiguous run through each peak that stays within WIDTH_LEVEL_DB of it."""
    steps = np.arange(1, EXTENT_REACH + 1)
    level = (db[ray, col] - WIDTH_LEVEL_DB)[:, None]
    total = np.ones(len(ray))
    for sign in (-1, 1):
        if axis == 0:
            profile = db[(ray[:, None] + sign * steps) % db.shape[0], col[:, None]]
        else:
            profile = db[ray[:, None], np.clip(col[:, None] + sign * steps, 0, db.shape[1] - 1)]
        total += np.cumprod(profile >= level, axis=1).sum(axis=1)
    return total


def blob_length(
    image: PolarImage, peaks: Peaks, p: PeakParams, level_db: float = WIDTH_LEVEL_DB
) -> np.ndarray:
    """Length (4 std along the major axis, m) of the connected -6 dB region of each peak."""
    step = max(1, int(p.point_depth / image.cell / BLOB_CELLS_PER_DEPTH))
    half_rays = int(np.ceil(BLOB_REACH_BEAMS * p.beamwidth / image.spacing))
    half_bins = int(np.ceil(BLOB_REACH_DEPTHS * p.point_depth / (image.cell * step)))
    d_ray = np.arange(-half_rays, half_rays + 1)
    d_bin = step * np.arange(-half_bins, half_bins + 1)
    patches = _patches(image.db, peaks.ray, peaks.col, half_rays, half_bins, step)
    above = patches >= (peaks.db - level_db)[:, None, None]
    # One labelling for all patches: the structure joins cells within a patch, never across.
    structure = np.zeros((3, 3, 3), dtype=bool)
    structure[1] = [[0, 1, 0], [1, 1, 1], [0, 1, 0]]
    labels, _ = label(above, structure=structure)
    blob = labels == labels[:, half_rays, half_bins][:, None, None]
    return _major_length(blob, d_bin * image.cell, d_ray * image.spacing, peaks.range)


def _patches(
    db: np.ndarray, rays: np.ndarray, cols: np.ndarray, half_rays: int, half_bins: int, step: int
) -> np.ndarray:
    """[peak, ray, bin] cells db[(ray + i) % n_rays, clip(col + step j)], |i| <= half_rays,
    |j| <= half_bins: windows of the image padded once (wrapped in azimuth, edge in range),
    rather than a gather of every cell."""
    n_rays, n_cols = db.shape
    reach = half_bins * step
    padded = db[np.arange(-half_rays, n_rays + half_rays) % n_rays][
        :, np.clip(np.arange(-reach, n_cols + reach), 0, n_cols - 1)
    ]
    windows = sliding_window_view(padded, (2 * half_rays + 1, 2 * reach + 1))
    return windows[rays, cols][:, :, ::step]


def _major_length(mask: np.ndarray, u: np.ndarray, w: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """4 standard deviations along the major axis of the points (u[b], scale[p] * w[r]) where
    mask[p, r, b], per patch p.

    The coordinates are separable (u along range, w across it, scaled by the patch's range), so
    the moments are two small matrix products: per ray the cells and the sums of u and u^2,
    then those weighted by 1, w and w^2 over the rays.
    """
    along = mask @ np.stack([np.ones_like(u), u, u * u], axis=1)  # [p, r, (1, u, u^2)]
    moments = np.swapaxes(along, 1, 2) @ np.stack([np.ones_like(w), w, w * w], axis=1)
    n = np.maximum(moments[:, 0, 0], 1.0)  # [p, (1, u, u^2), (1, w, w^2)] / n: the means
    mu, mw = moments[:, 1, 0] / n, moments[:, 0, 1] / n
    suu = moments[:, 2, 0] / n - mu**2
    svv = scale**2 * (moments[:, 0, 2] / n - mw**2)
    suv = scale * (moments[:, 1, 1] / n - mu * mw)
    major = 0.5 * (suu + svv) + np.sqrt(0.25 * (suu - svv) ** 2 + suv**2)
    return 4.0 * np.sqrt(np.maximum(major, 0.0))
