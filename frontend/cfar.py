"""Constant false-alarm rate (CFAR) detectors along one axis of an array, and a 2D CA-CFAR.

Cell-averaging CFAR as the UC SmartFarm seed defines it: the cell under test i has `n_guard` guard
cells and `n_ref` reference cells on each side,

    R_low = {X_(i-(Ng+Nr)) .. X_(i-Ng-1)},   R_up = {X_(i+Ng+1) .. X_(i+Ng+Nr)},
    T_i = scale * noise_i + bias,            D_i = X_i >= T_i,

with noise_i the mean of R_low ∪ R_up (CA; the seed uses scale = 1 and an additive bias B), the
greater (GO) or smaller (SO) of the two side means, or the k-th smallest of the 2 Nr reference
cells (OS).

Edges: the seed evaluates only cells with a full window (`Edges.SKIP`: the other cells are never
detections). `Edges.PAD` follows the UC SmartFarm code (`extend_with_means`): before the detector
runs, the array is extended on each side by K = Ng + Nr cells holding the mean of its first K
(respectively last K) cells, so every original cell has a full window; the pad cells themselves are
never reported.

Every detector is O(N) except OS-CFAR, which partitions each window: one running mean of Nr cells
(scipy's `uniform_filter1d`, accumulated in double precision) gives both side means. Float32 input
keeps float32 arithmetic in `ca_cfar` (the data's own precision; half the memory traffic).
"""

from __future__ import annotations

from enum import StrEnum

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.ndimage import uniform_filter1d

# UC SmartFarm defaults for the phased-array range profiles (min-max normalised per steering
# angle, so the bias is in units of the profile's dynamic range).
PHASER_GUARD_CELLS = 5
PHASER_REFERENCE_CELLS = 15
PHASER_BIAS = 0.1

# Order statistic used by OS-CFAR when none is given: 3/4 of the reference cells (Rohling).
DEFAULT_OS_RANK_FRACTION = 0.75


class Edges(StrEnum):
    """What happens to cells without a full reference window."""

    SKIP = "skip"  # never detections (the seed)
    PAD = "pad"  # extend with the mean of the K border cells (the UC SmartFarm code)


class CfarKind(StrEnum):
    """How the reference cells give the noise level."""

    CA = "ca"  # mean of both sides
    GO = "go"  # greatest of the two side means (robust at clutter edges)
    SO = "so"  # smallest of the two side means (resolves close targets)
    OS = "os"  # k-th order statistic of the 2 Nr cells (robust to interfering targets)


def minmax_normalise(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """(x - min) / (max - min) along `axis`; constant slices become 0."""
    lo = np.min(x, axis=axis, keepdims=True)
    span = np.max(x, axis=axis, keepdims=True) - lo
    safe = np.where(span > 0, span, 1.0)
    return np.where(span > 0, (x - lo) / safe, 0.0)


def pfa_scale(n_cells: int, pfa: float) -> float:
    """Multiplier alpha of the CA noise mean over `n_cells` reference cells that gives false-alarm
    probability `pfa` on exponential (square-law detected Gaussian) noise:
    Pfa = (1 + alpha / N)^(-N)."""
    if not 0.0 < pfa < 1.0:
        raise ValueError(f"false-alarm probability must be in (0, 1), got {pfa}")
    return float(n_cells * (pfa ** (-1.0 / n_cells) - 1.0))


def _check_window(n_guard: int, n_ref: int) -> None:
    if n_guard < 0 or n_ref < 1:
        raise ValueError(f"need n_guard >= 0 and n_ref >= 1, got {n_guard} and {n_ref}")


def extend_with_means(x: np.ndarray, width: int, axis: int = -1) -> np.ndarray:
    """Pad `width` cells on each side of `axis` with the mean of the `width` border cells.

    Float32 stays float32 (the means are taken in float64); anything else becomes float64."""
    x = np.moveaxis(np.asarray(x), axis, -1)
    dtype = np.dtype(_work_dtype(x))
    head = np.mean(x[..., :width], axis=-1, keepdims=True, dtype=np.float64).astype(dtype)
    tail = np.mean(x[..., -width:], axis=-1, keepdims=True, dtype=np.float64).astype(dtype)
    shape = (*x.shape[:-1], width)
    body = x.astype(dtype, copy=False)
    out = np.concatenate([np.broadcast_to(head, shape), body, np.broadcast_to(tail, shape)], -1)
    return np.moveaxis(out, -1, axis)


def _work_dtype(x: np.ndarray) -> type[np.floating]:
    """Float32 data keeps float32 arithmetic (its own precision, half the memory traffic)."""
    return np.float32 if x.dtype == np.float32 else np.float64


def _side_means(x: np.ndarray, n_guard: int, n_ref: int) -> tuple[np.ndarray, np.ndarray]:
    """Means of the lower and upper reference cells of every cell with a full window (last axis):
    cells K .. N-K-1, K = Ng + Nr.

    One running mean over Nr cells serves both sides: cell i's lower cells start at i - K, its
    upper cells at i + Ng + 1. Only windows wholly inside the array are used, so the filter's
    boundary mode never matters."""
    k = n_guard + n_ref
    n = x.shape[-1]
    means = uniform_filter1d(x, n_ref, axis=-1, output=_work_dtype(x))
    c = n_ref // 2  # uniform_filter1d puts a window's mean at its first cell + Nr // 2
    lower = means[..., c : n - 2 * k + c]
    upper = means[..., k + n_guard + 1 + c : n - k + n_guard + 1 + c]
    return lower, upper


def _os_noise(x: np.ndarray, n_guard: int, n_ref: int, rank: int) -> np.ndarray:
    """k-th smallest (1-based `rank`) reference cell of every full window (last axis)."""
    k = n_guard + n_ref
    windows = sliding_window_view(x, 2 * k + 1, axis=-1)
    refs = np.concatenate([windows[..., :n_ref], windows[..., k + n_guard + 1 :]], axis=-1)
    return np.partition(refs, rank - 1, axis=-1)[..., rank - 1]


def _noise_full_windows(
    x: np.ndarray, n_guard: int, n_ref: int, kind: CfarKind, rank: int | None
) -> np.ndarray:
    """Noise level of the cells K .. N-K-1 along the last axis."""
    if kind is CfarKind.OS:
        return _os_noise(x, n_guard, n_ref, _os_rank(n_ref, rank))
    lower, upper = _side_means(x, n_guard, n_ref)
    if kind is CfarKind.CA:
        return 0.5 * (lower + upper)
    pick = np.maximum if kind is CfarKind.GO else np.minimum
    return pick(lower, upper)


def _os_rank(n_ref: int, rank: int | None) -> int:
    if rank is None:
        return max(1, round(DEFAULT_OS_RANK_FRACTION * 2 * n_ref))
    if not 1 <= rank <= 2 * n_ref:
        raise ValueError(f"OS-CFAR rank must be in 1..{2 * n_ref}, got {rank}")
    return rank


def cfar_threshold(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    kind: CfarKind | str = CfarKind.CA,
    bias: float = 0.0,
    scale: float = 1.0,
    rank: int | None = None,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """Threshold T = scale * noise + bias of every cell (float64, shape of x); NaN where the
    window is incomplete and `edges` is skip."""
    _check_window(n_guard, n_ref)
    kind, edges = CfarKind(kind), Edges(edges)
    k = n_guard + n_ref
    xl = np.moveaxis(np.asarray(x, dtype=np.float64), axis, -1)
    n = xl.shape[-1]
    if edges is Edges.PAD:
        noise = _noise_full_windows(extend_with_means(xl, k), n_guard, n_ref, kind, rank)
        return np.moveaxis(scale * noise + bias, -1, axis)
    out = np.full(xl.shape, np.nan)
    if n > 2 * k:
        noise = _noise_full_windows(xl, n_guard, n_ref, kind, rank)
        out[..., k : n - k] = scale * noise + bias
    return np.moveaxis(out, -1, axis)


def cfar(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    kind: CfarKind | str = CfarKind.CA,
    bias: float = 0.0,
    scale: float = 1.0,
    rank: int | None = None,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """Detection mask D = x >= T (bool, shape of x) of any CFAR kind along `axis`."""
    threshold = cfar_threshold(x, n_guard, n_ref, kind, bias, scale, rank, axis, edges)
    with np.errstate(invalid="ignore"):
        return np.asarray(x) >= threshold  # NaN thresholds (skipped edges) compare False


def ca_cfar(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    bias: float,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """The seed's CA-CFAR: X_i >= mean(R_low ∪ R_up) + bias."""
    _check_window(n_guard, n_ref)
    # Fast path of `cfar`: compare only the cells with a full window, in place, no NaN threshold.
    k = n_guard + n_ref
    xl = np.moveaxis(np.asarray(x), axis, -1)
    n = xl.shape[-1]
    if Edges(edges) is Edges.PAD:
        cells, source = slice(0, n), extend_with_means(xl, k)
    else:
        cells, source = slice(k, n - k), xl
    out = np.zeros(xl.shape, dtype=bool)
    if source.shape[-1] > 2 * k:
        lower, upper = _side_means(source, n_guard, n_ref)
        threshold = np.add(lower, upper)
        threshold *= 0.5
        threshold += bias
        np.greater_equal(xl[..., cells], threshold, out=out[..., cells])
    return np.moveaxis(out, -1, axis)


def go_cfar(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    bias: float,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """Greatest-of CFAR: X_i >= max(mean R_low, mean R_up) + bias."""
    return cfar(x, n_guard, n_ref, CfarKind.GO, bias, axis=axis, edges=edges)


def so_cfar(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    bias: float,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """Smallest-of CFAR: X_i >= min(mean R_low, mean R_up) + bias."""
    return cfar(x, n_guard, n_ref, CfarKind.SO, bias, axis=axis, edges=edges)


def os_cfar(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    bias: float,
    rank: int | None = None,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """Ordered-statistic CFAR: X_i >= (rank-th smallest of the 2 Nr reference cells) + bias."""
    return cfar(x, n_guard, n_ref, CfarKind.OS, bias, rank=rank, axis=axis, edges=edges)


def ca_cfar_pfa(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    pfa: float,
    axis: int = -1,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """CA-CFAR on square-law (exponential) noise with design false-alarm probability `pfa`:
    X_i >= alpha * mean, alpha = 2 Nr (Pfa^(-1/(2 Nr)) - 1)."""
    alpha = pfa_scale(2 * n_ref, pfa)
    return cfar(x, n_guard, n_ref, CfarKind.CA, 0.0, alpha, axis=axis, edges=edges)


# --- 2D ---------------------------------------------------------------------------------------


def ring_cells(n_guard: int, n_ref: int) -> int:
    """Reference cells of the 2D square ring: (2K+1)^2 - (2 Ng + 1)^2, K = Ng + Nr."""
    k = n_guard + n_ref
    return (2 * k + 1) ** 2 - (2 * n_guard + 1) ** 2


def _box_sums(table: np.ndarray, half: int, k: int) -> np.ndarray:
    """Sums of the (2 half + 1)^2 boxes centred on cells K .. N-K-1 of both last axes, from a
    summed-area table with a leading zero row and column."""
    rows, cols = table.shape[-2] - 1, table.shape[-1] - 1
    lo_r, hi_r = slice(k - half, rows - k - half), slice(k + half + 1, rows - k + half + 1)
    lo_c, hi_c = slice(k - half, cols - k - half), slice(k + half + 1, cols - k + half + 1)
    return (
        table[..., hi_r, hi_c]
        - table[..., lo_r, hi_c]
        - table[..., hi_r, lo_c]
        + table[..., lo_r, lo_c]
    )


def ca_cfar_2d(
    x: np.ndarray,
    n_guard: int,
    n_ref: int,
    bias: float = 0.0,
    scale: float = 1.0,
    edges: Edges | str = Edges.SKIP,
) -> np.ndarray:
    """CA-CFAR on a map over its last two axes: the reference cells are the square ring between a
    (2 Ng + 1)^2 guard square and a (2K + 1)^2 window. Detection: X >= scale * ring mean + bias.

    `edges` pad extends rows then columns with the border means as in the 1D detector (so corner
    pads hold means of means); skip leaves cells within K of a border undetected. For a design
    Pfa pass scale = pfa_scale(ring_cells(n_guard, n_ref), pfa)."""
    _check_window(n_guard, n_ref)
    edges = Edges(edges)
    k = n_guard + n_ref
    xf = np.asarray(x, dtype=np.float64)
    if edges is Edges.PAD:
        xf = extend_with_means(extend_with_means(xf, k, axis=-2), k, axis=-1)
    rows, cols = xf.shape[-2:]
    if rows <= 2 * k or cols <= 2 * k:
        return np.zeros(np.shape(x), dtype=bool)
    table = np.zeros((*xf.shape[:-2], rows + 1, cols + 1))
    table[..., 1:, 1:] = xf.cumsum(axis=-2).cumsum(axis=-1)
    ring = _box_sums(table, k, k) - _box_sums(table, n_guard, k)
    detected = (
        xf[..., k : rows - k, k : cols - k] >= scale * ring / ring_cells(n_guard, n_ref) + bias
    )
    if edges is Edges.PAD:
        return detected
    out = np.zeros(xf.shape, dtype=bool)
    out[..., k : rows - k, k : cols - k] = detected
    return out
