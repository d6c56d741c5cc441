import numpy as np
import pytest

from frontend.esprit import esprit, esprit_profile, mdl_order
from frontend.fmcw import range_profile
from radarslam.types import Window

N = 256


def tones(bins, amplitudes, noise=0.01, seed=0):
    t = np.arange(N)
    rng = np.random.default_rng(seed)
    x = sum(
        a * np.cos(2 * np.pi * f * t / N + rng.uniform(0, 6))
        for f, a in zip(bins, amplitudes, strict=True)
    )
    return x + noise * rng.standard_normal(N)


@pytest.mark.parametrize("f1, f2", [(40.2, 40.9), (80.1, 80.75), (20.3, 21.0), (60.5, 61.1)])
def test_two_targets_closer_than_one_fft_bin_are_resolved(f1, f2):
    x = tones([f1, f2], [1.0, 0.8])
    lines = esprit(x)
    assert len(lines) == 2
    found = sorted(line.bin(N) for line in lines)
    assert found == pytest.approx([f1, f2], abs=0.1)
    # The windowed FFT cannot: one peak only between them.
    p = range_profile(x[None, :], Window.HANN, zero_pad=8)[0]
    peaks = [
        k
        for k in range(1, len(p) - 1)
        if p[k] > p[k - 1] and p[k] > p[k + 1] and p[k] > 0.1 * p.max()
    ]
    assert len([k for k in peaks if 8 * (f1 - 1) < k < 8 * (f2 + 1)]) == 1


def test_mdl_picks_the_number_of_sinusoids_and_amplitudes_follow():
    x = tones([12.3, 50.7, 90.1], [1.0, 0.5, 0.25], noise=0.02, seed=1)
    lines = esprit(x)
    assert len(lines) == 3
    assert [line.amplitude for line in lines] == pytest.approx([1.0, 0.5, 0.25], abs=0.03)


def test_noise_alone_has_no_lines():
    assert esprit(np.random.default_rng(2).standard_normal(N)) == []
    u = np.linalg.svd(np.random.default_rng(3).standard_normal((64, 64)), compute_uv=False)
    assert mdl_order(u, 64, 10) == 0


def test_profile_is_made_of_diracs_at_the_target_bins():
    x = tones([30.25], [0.5], noise=0.05)
    profile = esprit_profile(x[None, :], n_bins=2 * N // 2, zero_pad=2)
    nonzero = np.flatnonzero(profile[0])
    assert list(nonzero) == [60, 61]
    assert profile[0].sum() == pytest.approx(0.25 * N / 4, rel=0.05)
