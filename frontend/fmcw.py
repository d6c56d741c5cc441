"""FMCW beat signal to range-power profile: windowed, zero-padded FFT per ray.

Power is normalised by sum(w^2), so white noise of unit variance gives a mean of 1 per bin
whatever the window; a sinusoid then peaks at SNR * (sum w)^2 / (N sum w^2) (the window's
coherent-gain loss).
Range of bin j: r = (f_j - f_bias) c / (2 S), with S the chirp slope.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import get_window

from radarslam.types import FmcwParams, Window

C = 299_792_458.0


def range_profile(beat: np.ndarray, window: Window = Window.HANN, zero_pad: int = 2) -> np.ndarray:
    """Power spectrum of each row of real beat samples [ray, sample] -> [ray, bin] (positive
    bins)."""
    n = beat.shape[-1]
    w = get_window(window.scipy_name, n, fftbins=False).astype(np.float32)
    spectrum = np.fft.rfft(beat * w, n=n * zero_pad, axis=-1)
    power = (spectrum.real**2 + spectrum.imag**2) / np.float32(np.sum(w**2))
    return power.astype(np.float32)


def bin_ranges(fmcw: FmcwParams, n_samples: int, zero_pad: int, n_bins: int) -> np.ndarray:
    """Range of each FFT bin: r = (f_b - f_bias) c / (2 S)."""
    f = np.arange(n_bins) * fmcw.sample_rate_hz / (n_samples * zero_pad)
    return (f - fmcw.f_bias_hz) * C / (2.0 * fmcw.slope_hz_per_s)


def beat_to_power(
    beat: np.ndarray,
    fmcw: FmcwParams,
    range_max: float,
    window: Window = Window.HANN,
    zero_pad: int = 2,
) -> tuple[np.ndarray, float]:
    """Range profile up to `range_max`, with its bin size in metres (bin 0 at zero range)."""
    power = range_profile(beat, window, zero_pad)
    ranges = bin_ranges(fmcw, beat.shape[-1], zero_pad, power.shape[-1])
    keep = ranges <= range_max
    return power[:, keep], float(ranges[1] - ranges[0])
