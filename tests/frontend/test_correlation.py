import numpy as np
import pytest

from frontend.correlation import find_peak, phase_correlate_axis, refine, upsampled_correlation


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


@pytest.mark.parametrize("shift", [3.0, -7.37, 12.505, 0.21])
def test_two_stage_refinement_finds_the_fractional_shift(shift):
    cross = shifted_cross(360, shift)
    coarse = find_peak(np.fft.ifft(cross).real)
    assert refine(cross, coarse, 100).shift[0] == pytest.approx(shift, abs=0.006)


def test_axis_correlation_recovers_a_circular_shift():
    a = np.random.default_rng(0).random((12, 180))
    assert phase_correlate_axis(a, np.roll(a, -9, axis=1), axis=1).shift[0] == pytest.approx(-9.0)
