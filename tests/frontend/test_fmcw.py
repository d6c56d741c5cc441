import numpy as np
import pytest

from frontend.fmcw import bin_ranges, range_profile
from radarslam.types import FmcwParams, Window

SEED_SIDE_LOBES_DB = {
    Window.RECT: -13.3,
    Window.HANN: -31.5,
    Window.HAMMING: -42.7,
    Window.BLACKMAN: -58.0,
}


def tone(n=256, cycles=40.0):
    return np.cos(2 * np.pi * cycles * np.arange(n) / n)[None, :]


def lobes(window: Window):
    """First side-lobe level (dB) and null-to-null main-lobe width (native bins), finely padded
    FFT."""
    pad = 64
    p = range_profile(tone(), window, zero_pad=pad)[0]
    peak = int(np.argmax(p))
    db = 10 * np.log10(p / p[peak])
    right = db[peak:]
    first_null = int(np.argmax(np.diff(right) > 0))
    side = right[first_null:][: 2 * pad].max()
    width = 2 * first_null / pad
    return side, width


@pytest.mark.parametrize("window", list(Window))
def test_first_side_lobe_matches_the_seed_table(window):
    side, _ = lobes(window)
    assert side == pytest.approx(SEED_SIDE_LOBES_DB[window], abs=0.7)


def test_main_lobe_widens_rect_hann_hamming_blackman():
    w = {win: lobes(win)[1] for win in Window}
    assert w[Window.RECT] < w[Window.HANN] < w[Window.BLACKMAN]
    assert w[Window.HAMMING] == pytest.approx(w[Window.HANN], rel=0.05)
    # The seed table: 2/T, 4/T, 4/T and 6/T.
    assert [w[k] for k in Window] == pytest.approx([2.0, 4.0, 4.0, 6.0], abs=0.1)


def test_unit_noise_gives_unit_mean_power_for_every_window():
    noise = np.random.default_rng(0).standard_normal((400, 512))
    for window in Window:
        assert range_profile(noise, window)[:, 5:-5].mean() == pytest.approx(1.0, rel=0.02)


def test_range_axis_uses_bias_and_slope():
    f = FmcwParams(24e9, 200e6, 1e-3, 512e3, f_bias_hz=2e3)
    r = bin_ranges(f, 512, 2, 10)
    slope = 200e6 / 1e-3
    assert r[3] == pytest.approx((3 * 512e3 / 1024 - 2e3) * 299_792_458.0 / (2 * slope))
