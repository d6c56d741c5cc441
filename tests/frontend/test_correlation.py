import numpy as np
import pytest

from frontend.correlation import (
    find_peak,
    interpolated_peak,
    phase_correlate_axis,
    refine,
    upsampled_correlation,
)


def shifted_cross(n: int, shift: float) -> np.ndarray:
    """The normalised cross-power of a signal and its copy delayed by a fractional `shift`."""
    return np.exp(-2j * np.pi * np.fft.fftfreq(n) * shift)


def test_upsampled_correlation_is_the_inverse_dft_on_a_fine_grid():
    rng = np.random.default_rng(3)
    cross = rng.normal(size=64) + 1j * rng.normal(size=64)
    fine = upsampled_correlation(cross, np.array([5.0]), 8, span=0.5)
    s = 5.0 + np.arange(-4, 5) / 8
    k = np.fft.fftfreq(64) * 64
    expected = (np.exp(2j * np.pi * np.outer(s, k) / 64) @ cross).real
    np.testing.assert_allclose(fine, expected, rtol=1e-9, atol=1e-9)


def test_upsampled_correlation_of_a_band_limited_line_skips_only_its_empty_harmonics():
    rng = np.random.default_rng(4)
    cross = np.zeros(720, complex)
    cross[1:181] = rng.normal(size=180) + 1j * rng.normal(size=180)
    cross[-180:] = np.conj(cross[1:181][::-1])
    fine = upsampled_correlation(cross, np.array([-40.0]), 1000, span=0.03)
    s = -40.0 + np.arange(-30, 31) / 1000
    k = np.fft.fftfreq(720) * 720
    expected = (np.exp(2j * np.pi * np.outer(s, k) / 720) @ cross).real
    np.testing.assert_allclose(fine, expected, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("shift", [3.0, -7.37, 12.505, 0.21])
def test_two_stage_refinement_finds_the_fractional_shift(shift):
    cross = shifted_cross(360, shift)
    coarse = find_peak(np.fft.ifft(cross).real)
    assert refine(cross, coarse, 100).shift[0] == pytest.approx(shift, abs=0.006)


def test_axis_correlation_recovers_a_circular_shift():
    a = np.random.default_rng(0).random((12, 180))
    assert phase_correlate_axis(a, np.roll(a, -9, axis=1), axis=1).shift[0] == pytest.approx(-9.0)


def windowed_peak_surface(n: int, shift: tuple[float, float]) -> np.ndarray:
    """A smooth (Hann-weighted) phase-correlation peak at a fractional 2D shift."""
    k0, k1 = np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n), indexing="ij")
    weight = np.cos(np.pi * k0) ** 2 * np.cos(np.pi * k1) ** 2
    return np.fft.ifft2(weight * np.exp(-2j * np.pi * (k0 * shift[0] + k1 * shift[1]))).real


@pytest.mark.parametrize("shift", [(3.25, -1.7), (-6.6, 0.4), (0.3, -0.75), (10.8, 2.2)])
def test_interpolated_peak_is_exact_where_a_parabola_is_not(shift):
    surface = windowed_peak_surface(128, shift)
    np.testing.assert_allclose(interpolated_peak(surface).shift, shift, atol=1e-4)
    assert np.abs(find_peak(surface).shift - shift).min() > 0.04  # both axes off by 0.04-0.05


def test_interpolated_peak_keeps_the_psr_and_wraps_negative_shifts():
    surface = windowed_peak_surface(64, (-2.4, -30.6))
    peak, coarse = interpolated_peak(surface), find_peak(surface)
    assert peak.psr == coarse.psr
    np.testing.assert_allclose(peak.shift, (-2.4, -30.6), atol=1e-4)
