"""ESPRIT high-resolution spectra: discrete, nearly noise-free target lists from a beat signal.

The beat signal of one ramp is a sum of real sinusoids. Its Hankel matrix has a signal subspace of
dimension 2K (each real sinusoid is two complex exponentials); the model order comes from the MDL
criterion on the singular values, the frequencies from the rotational invariance of the subspace
(least-squares ESPRIT), and the amplitudes from a least-squares Vandermonde fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SpectralLine:
    frequency: float  # cycles per sample, in (0, 0.5)
    amplitude: float  # of the real sinusoid
    damping: float  # |z|; 1 for a pure tone

    def bin(self, n_samples: int, zero_pad: int = 1) -> float:
        """Position in the bins of an FFT of length n_samples * zero_pad."""
        return self.frequency * n_samples * zero_pad


def mdl_order(singular_values: np.ndarray, n_snapshots: int, max_order: int) -> int:
    """Number of signal components by Rissanen's minimum description length (Wax & Kailath)."""
    eig = np.maximum(singular_values**2 / n_snapshots, 1e-300)
    p = len(eig)
    best, best_k = np.inf, 0
    for k in range(0, min(max_order, p - 1) + 1):
        tail = eig[k:]
        ratio = np.exp(np.mean(np.log(tail))) / np.mean(tail)
        mdl = -(p - k) * n_snapshots * np.log(ratio) + 0.5 * k * (2 * p - k) * np.log(n_snapshots)
        if mdl < best:
            best, best_k = mdl, k
    return best_k


def esprit(
    signal: np.ndarray, max_targets: int = 16, order: int | None = None
) -> list[SpectralLine]:
    """Spectral lines of a real signal, strongest first.

    `order` fixes the number of real sinusoids; by default MDL chooses it (up to `max_targets`).
    """
    x = np.asarray(signal, dtype=float)
    n = len(x)
    rows = n // 2
    hankel = np.lib.stride_tricks.sliding_window_view(x, n - rows + 1)[:rows]
    u, s, _ = np.linalg.svd(hankel, full_matrices=False)
    dim = 2 * order if order is not None else mdl_order(s, hankel.shape[1], 2 * max_targets)
    if dim == 0:
        return []
    signal_space = u[:, :dim]
    rotation = np.linalg.lstsq(signal_space[:-1], signal_space[1:], rcond=None)[0]
    z = np.linalg.eigvals(rotation)
    z = z[np.angle(z) > 0]  # one of each conjugate pair
    vandermonde = np.exp(np.outer(np.arange(n), np.log(z.astype(complex))))
    basis = np.hstack([vandermonde.real, -vandermonde.imag])
    coef = np.linalg.lstsq(basis, x, rcond=None)[0]
    amplitude = np.hypot(coef[: len(z)], coef[len(z) :])
    lines = [
        SpectralLine(float(np.angle(zi) / (2 * np.pi)), float(a), float(abs(zi)))
        for zi, a in zip(z, amplitude, strict=True)
    ]
    return sorted(lines, key=lambda line: -line.amplitude)


def esprit_profile(
    beat: np.ndarray, n_bins: int, zero_pad: int, max_targets: int = 16
) -> np.ndarray:
    """A range profile made of Diracs: each line's power split linearly between its two bins.

    Power is the sinusoid's SNR against unit-variance noise, A^2 N / 4, like `range_profile` peaks.
    """
    n = beat.shape[-1]
    profile = np.zeros((beat.shape[0], n_bins), np.float32)
    for ray, row in enumerate(np.atleast_2d(beat)):
        for line in esprit(row, max_targets):
            position = line.bin(n, zero_pad)
            lo = int(np.floor(position))
            w = position - lo
            power = line.amplitude**2 * n / 4.0
            for b, share in ((lo, 1 - w), (lo + 1, w)):
                if 0 <= b < n_bins:
                    profile[ray, b] += power * share
    return profile
