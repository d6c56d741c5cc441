"""Phase correlation with sub-bin peak refinement and a peak-to-sidelobe quality measure."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS = 1e-12
PSR_EXCLUDE = 2  # bins around the peak left out of the side-lobe statistics
# Added to every frequency's |A B*| before normalising, as a fraction of the mean |A B*|. Pure
# phase correlation gives the empty frequencies of a map (its smooth far range, the band edges)
# full weight although they hold only noise: that made the estimates jump with last-bit changes
# of the maps (a 1e-5 relative perturbation moved rotations by 1e-3 rad), and doubled their error.
WHITENING_FLOOR = 0.1


@dataclass(frozen=True)
class Peak:
    shift: np.ndarray  # sub-bin shift per axis, signed, in bins
    psr: float  # (peak - mean of side lobes) / their std
    # The circular correlation the peak was found in, kept by reference for diagnostics.
    surface: np.ndarray | None = field(default=None, repr=False, compare=False)


def normalised_cross_power(
    a_hat: np.ndarray, b_hat: np.ndarray, floor: float = WHITENING_FLOOR
) -> np.ndarray:
    """A B* / (|A B*| + floor mean|A B*|): the phase of the strong frequencies, with weak ones
    weighted by their magnitude (floor 0 is plain phase correlation)."""
    cross = a_hat * np.conj(b_hat)
    magnitude = np.abs(cross)
    return cross / (magnitude + (floor * float(magnitude.mean()) + EPS))


def parabolic_offset(left: float, centre: float, right: float) -> float:
    """Vertex of the parabola through three samples, relative to the centre one (in [-0.5, 0.5])."""
    denom = left - 2.0 * centre + right
    if abs(denom) < EPS:
        return 0.0
    return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5))


def find_peak(surface: np.ndarray) -> Peak:
    """Peak of a circular correlation surface (any dimension), refined per axis by a parabola."""
    return _refined_peak(surface, _parabola_at)


def interpolated_peak(surface: np.ndarray) -> Peak:
    """Peak of a real circular correlation surface, refined per axis on the band-limited
    interpolation of the line through the integer maximum.

    A parabola through three samples errs by up to 0.1 bin on a phase-correlation peak (too far
    from the integer for a quarter-bin offset, too close for three quarters): 4 cm per Navtech
    pair. The line's DFT gives its continuous interpolation; Newton steps on it from the
    parabola's vertex find the maximum. The DFT is Hann-weighted first, which keeps a symmetric
    peak where it is: whitening gives the maps' finest detail (point targets drawn bilinearly,
    locked to the pixels) full weight, and it pulls the peak toward whole cells (Navtech
    orchard: a forward bias of 3.5 % at 0.96 cells per pair, 2.2 % weighted; -5.6 % and -1.3 %
    at 1.28 cells).
    """
    return _refined_peak(
        surface, lambda line, i: _line_maximum(np.fft.fft(np.roll(line, -i)), _parabola_at(line, i))
    )


def _refined_peak(surface: np.ndarray, offset_of) -> Peak:
    """The integer maximum, each axis refined by `offset_of(line through it, index on line)`."""
    index = np.unravel_index(int(np.argmax(surface)), surface.shape)
    shift = np.empty(surface.ndim)
    for axis, i in enumerate(index):
        line = surface[tuple(slice(None) if ax == axis else j for ax, j in enumerate(index))]
        n = len(line)
        signed = i if i <= n // 2 else i - n
        shift[axis] = signed + offset_of(line, i)
    return Peak(shift, peak_to_sidelobe(surface, index), surface)


def _parabola_at(line: np.ndarray, i: int) -> float:
    return parabolic_offset(float(line[i - 1]), float(line[i]), float(line[(i + 1) % len(line)]))


NEWTON_STEPS = 4  # from the parabola's vertex: converged to ~1e-6 bin after 3


def _line_maximum(line_hat: np.ndarray, start: float) -> float:
    """Offset from bin 0 of the maximum near `start` of the band-limited signal whose DFT is
    `line_hat` (the integer maximum rolled to bin 0); `start` if Newton's steps leave the peak."""
    frequency = np.fft.fftfreq(len(line_hat))
    line_hat = line_hat * np.cos(np.pi * frequency) ** 2  # Hann: 1 at 0, 0 at Nyquist
    w = 2j * np.pi * frequency  # d/dx of exp(2 pi i k x / n), per frequency
    x = start
    for _ in range(NEWTON_STEPS):
        terms = line_hat * np.exp(w * x)
        slope = float((w * terms).sum().real)
        curvature = float((w * w * terms).sum().real)
        if curvature >= 0.0:  # not at a maximum: the surface is flat or noisy here
            return start
        x -= slope / curvature
        if abs(x) > 0.5 + 1e-9:
            return start
    return float(x)


def peak_to_sidelobe(surface: np.ndarray, index: tuple) -> float:
    mask = np.ones(surface.shape, dtype=bool)
    window = tuple(
        np.arange(i - PSR_EXCLUDE, i + PSR_EXCLUDE + 1) % n
        for i, n in zip(index, surface.shape, strict=True)
    )
    mask[np.ix_(*window)] = False
    side = surface[mask]
    if not side.size:
        return 0.0
    spread = max(float(np.std(side)), 1e-6 * abs(float(surface[index])), EPS)
    return float((surface[index] - np.mean(side)) / spread)


def upsampled_correlation(
    cross: np.ndarray, centre: np.ndarray, factor: int, span: float = 1.0
) -> np.ndarray:
    """Inverse DFT of `cross` evaluated on a grid of step 1/factor within +-span bins of `centre`.

    This is the matrix-product DFT refinement of Guizar-Sicairos et al. (also used by skimage).
    """
    half = round(span * factor)
    out = cross
    for axis, n in enumerate(cross.shape):
        k = np.fft.fftfreq(n) * n
        if cross.ndim == 1:  # band-limited lines (rings, signatures): only their harmonics count
            used = np.flatnonzero(cross)
            k, out = k[used], cross[used]
        # Rows exp(2 pi i (centre + j / factor) k / n), j = -half..half, as running products
        # of the first row and the step: a complex exponential per column, not per entry.
        first, step = np.exp(
            2j * np.pi * np.outer([centre[axis] - half / factor, 1 / factor], k) / n
        )
        kernel = np.empty((2 * half + 1, len(k)), complex)
        kernel[0], kernel[1:] = first, step
        kernel = np.cumprod(kernel, axis=0)
        out = np.tensordot(kernel, out, axes=([1], [axis]))
        out = np.moveaxis(out, 0, axis)
    return out.real


def refine(cross: np.ndarray, coarse: Peak, factor: int) -> Peak:
    """Sub-bin shift from the upsampled correlation around the coarse peak: first on a grid of
    about 1/sqrt(factor) bin over +-1 bin, then of 1/factor around that maximum (a fraction of
    the DFT evaluations of one fine grid over +-1 bin)."""
    centre = np.round(coarse.shift)
    span = 1.0
    for step in (max(round(np.sqrt(factor)), 1), factor):
        fine = upsampled_correlation(cross, centre, step, span)
        best = np.array(np.unravel_index(int(np.argmax(fine)), fine.shape))
        centre = centre + (best - (fine.shape[0] - 1) // 2) / step
        span = 1.0 / step
    return Peak(centre, coarse.psr, coarse.surface)


def phase_correlate_axis(a: np.ndarray, b: np.ndarray, axis: int = -1, upsample: int = 100) -> Peak:
    """Circular shift s along `axis` such that b(x) ~ a(x - s), summing evidence over other axes."""
    a_hat = np.fft.fft(a, axis=axis)
    b_hat = np.fft.fft(b, axis=axis)
    cross = normalised_cross_power(b_hat, a_hat)
    summed = cross.sum(axis=tuple(ax for ax in range(a.ndim) if ax != axis % a.ndim))
    return refine(summed, find_peak(np.fft.ifft(summed).real), upsample)


def phase_correlate_2d(a: np.ndarray, b: np.ndarray, upsample: int = 20) -> Peak:
    """Shift (rows, cols) such that b(x) ~ a(x - s)."""
    cross = normalised_cross_power(np.fft.fft2(b), np.fft.fft2(a))
    return refine(cross, find_peak(np.fft.ifft2(cross).real), upsample)
