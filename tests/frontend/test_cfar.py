"""CFAR detectors against slow loops written straight from the seed's formulas."""

import numpy as np
import pytest

from frontend.cfar import (
    PHASER_BIAS,
    PHASER_GUARD_CELLS,
    PHASER_REFERENCE_CELLS,
    CfarKind,
    Edges,
    ca_cfar,
    ca_cfar_2d,
    ca_cfar_pfa,
    cfar_threshold,
    extend_with_means,
    go_cfar,
    minmax_normalise,
    os_cfar,
    pfa_scale,
    ring_cells,
    so_cfar,
)

# --- slow references -------------------------------------------------------------------------


def slow_noise_1d(x, ng, nr, kind="ca", rank=None):
    """Noise level per cell of a 1D sequence, NaN without a full window (the seed's index set)."""
    n, k = len(x), ng + nr
    out = np.full(n, np.nan)
    for i in range(k, n - k):
        low = x[i - k : i - ng]  # X_(i-(Ng+Nr)) .. X_(i-Ng-1)
        up = x[i + ng + 1 : i + k + 1]  # X_(i+Ng+1) .. X_(i+Ng+Nr)
        assert len(low) == len(up) == nr
        if kind == "ca":
            out[i] = (low.sum() + up.sum()) / (2 * nr)
        elif kind == "go":
            out[i] = max(low.mean(), up.mean())
        elif kind == "so":
            out[i] = min(low.mean(), up.mean())
        else:
            out[i] = np.sort(np.concatenate([low, up]))[rank - 1]
    return out


def slow_pad_1d(x, k):
    """The UC SmartFarm `extend_with_means`: K copies of the mean of the K border cells."""
    return np.concatenate([np.full(k, x[:k].mean()), x, np.full(k, x[-k:].mean())])


def slow_detect_1d(x, ng, nr, bias, kind="ca", rank=None, edges="skip"):
    k = ng + nr
    if edges == "pad":
        noise = slow_noise_1d(slow_pad_1d(x, k), ng, nr, kind, rank)[k:-k]
    else:
        noise = slow_noise_1d(x, ng, nr, kind, rank)
    return np.array([not np.isnan(t) and xi >= t + bias for xi, t in zip(x, noise, strict=True)])


def slow_detect(x, ng, nr, bias, axis, edges, kind="ca", rank=None):
    moved = np.moveaxis(x, axis, -1)
    out = np.zeros(moved.shape, dtype=bool)
    for idx in np.ndindex(moved.shape[:-1]):
        out[idx] = slow_detect_1d(moved[idx], ng, nr, bias, kind, rank, edges)
    return np.moveaxis(out, -1, axis)


def slow_cfar_2d(x, ng, nr, bias, scale=1.0):
    rows, cols = x.shape
    k = ng + nr
    out = np.zeros(x.shape, dtype=bool)
    for i in range(k, rows - k):
        for j in range(k, cols - k):
            window = x[i - k : i + k + 1, j - k : j + k + 1].copy()
            window[k - ng : k + ng + 1, k - ng : k + ng + 1] = np.nan  # guard square and CUT
            refs = window[~np.isnan(window)]
            assert len(refs) == ring_cells(ng, nr)
            out[i, j] = x[i, j] >= scale * refs.mean() + bias
    return out


# --- CA-CFAR ---------------------------------------------------------------------------------

SHAPES_AXES = [((60,), -1), ((5, 70), -1), ((70, 4), 0), ((3, 50, 2), 1)]


@pytest.mark.parametrize("edges", list(Edges))
@pytest.mark.parametrize(("shape", "axis"), SHAPES_AXES)
def test_ca_cfar_matches_the_seed_loop(rng, shape, axis, edges):
    x = rng.exponential(1.0, shape)
    x[rng.uniform(size=shape) < 0.05] += 6.0  # some targets
    for ng, nr, bias in [(2, 4, 0.5), (0, 1, 0.0), (3, 8, 1.5)]:
        got = ca_cfar(x, ng, nr, bias, axis=axis, edges=edges)
        want = slow_detect(x, ng, nr, bias, axis, edges)
        assert got.dtype == bool and got.shape == x.shape
        np.testing.assert_array_equal(got, want)
        assert want.any() and not want.all()  # the comparison is not vacuous


def test_skip_never_detects_cells_without_a_full_window(rng):
    x = np.full(40, 100.0)
    x[::2] = 0.0
    d = ca_cfar(x, 2, 3, 0.0, edges=Edges.SKIP)
    assert not d[:5].any() and not d[-5:].any()
    # odd cells (100) see references 0, 100, 0 on each side: mean 33; even cells (0) are never
    assert d[5:-5:2].all() and not d[6:-5:2].any()


def test_pad_uses_the_mean_of_the_border_cells():
    x = np.zeros(30)
    x[0] = 9.0  # a target in the first cell: K = 5 pad cells of mean(x[:5]) = 1.8
    assert extend_with_means(x, 5)[:5] == pytest.approx([1.8] * 5)
    assert ca_cfar(x, 1, 4, 0.0, edges="pad")[0]
    assert not ca_cfar(x, 1, 4, 0.0, edges="skip")[0]


def test_too_short_for_any_window_detects_nothing():
    assert not ca_cfar(np.arange(10.0), 2, 3, 0.0).any()


def test_float32_input_uses_exact_accumulation(rng):
    x = rng.exponential(1.0, (20, 500)).astype(np.float32)
    x[:, 250] = 1e6  # a strong target must not spoil the cumulative sums
    got = ca_cfar(x, 5, 15, 0.1)
    np.testing.assert_array_equal(got, slow_detect(x.astype(np.float64), 5, 15, 0.1, -1, "skip"))


def test_bad_window_is_a_value_error():
    with pytest.raises(ValueError, match="n_ref"):
        ca_cfar(np.zeros(50), 2, 0, 0.0)


# --- GO / SO / OS ----------------------------------------------------------------------------


@pytest.mark.parametrize("edges", list(Edges))
@pytest.mark.parametrize(("shape", "axis"), SHAPES_AXES)
def test_go_so_os_match_slow_loops(rng, shape, axis, edges):
    x = rng.exponential(1.0, shape)
    x[rng.uniform(size=shape) < 0.05] += 5.0
    ng, nr, bias = 2, 5, 0.3
    np.testing.assert_array_equal(
        go_cfar(x, ng, nr, bias, axis, edges), slow_detect(x, ng, nr, bias, axis, edges, "go")
    )
    np.testing.assert_array_equal(
        so_cfar(x, ng, nr, bias, axis, edges), slow_detect(x, ng, nr, bias, axis, edges, "so")
    )
    for rank in (1, 7, 10):
        np.testing.assert_array_equal(
            os_cfar(x, ng, nr, bias, rank, axis, edges),
            slow_detect(x, ng, nr, bias, axis, edges, "os", rank),
        )


def test_os_default_rank_is_three_quarters_of_the_reference_cells(rng):
    x = rng.exponential(1.0, 80)
    got = cfar_threshold(x, 2, 8, CfarKind.OS)
    np.testing.assert_allclose(got, slow_noise_1d(x, 2, 8, "os", rank=12), equal_nan=True)


def test_go_keeps_the_edge_of_a_clutter_step_that_so_and_ca_detect():
    x = np.concatenate([np.full(30, 1.0), np.full(30, 10.0)])
    cell = 30  # first clutter cell: lower mean 1, upper mean 10
    assert so_cfar(x, 1, 5, 0.5)[cell] and ca_cfar(x, 1, 5, 0.5)[cell]
    assert not go_cfar(x, 1, 5, 0.5)[cell]


# --- false-alarm probability -----------------------------------------------------------------


def test_pfa_scale_formula():
    assert pfa_scale(30, 1e-3) == pytest.approx(30 * (1e-3 ** (-1 / 30) - 1))
    # Pfa = (1 + alpha / N)^-N inverts it
    assert (1 + pfa_scale(24, 1e-2) / 24) ** -24 == pytest.approx(1e-2)
    with pytest.raises(ValueError, match="false-alarm"):
        pfa_scale(10, 1.5)


@pytest.mark.parametrize("pfa", [1e-2, 1e-3])
def test_measured_false_alarm_rate_matches_design(pfa):
    noise = np.random.default_rng(1).exponential(2.5, (100, 2100))  # any noise power
    ng, nr = 2, 12
    d = ca_cfar_pfa(noise, ng, nr, pfa)
    cells = noise.shape[0] * (noise.shape[1] - 2 * (ng + nr))
    sigma = np.sqrt(pfa * (1 - pfa) / cells)
    assert cells > 2e5
    assert abs(d.sum() / cells - pfa) < 3 * sigma


def test_pfa_detector_finds_a_strong_target():
    x = np.random.default_rng(3).exponential(1.0, 400)
    x[200] = 50.0
    assert ca_cfar_pfa(x, 2, 12, 1e-3)[200]


# --- 2D --------------------------------------------------------------------------------------


def test_ring_cells():
    assert ring_cells(1, 2) == 7**2 - 3**2
    assert ring_cells(0, 1) == 8


@pytest.mark.parametrize(("ng", "nr", "bias", "scale"), [(1, 2, 0.2, 1.0), (0, 1, 0.0, 2.0)])
def test_ca_cfar_2d_matches_slow_loop(rng, ng, nr, bias, scale):
    x = rng.exponential(1.0, (23, 19))
    x[rng.uniform(size=x.shape) < 0.05] += 6.0
    got = ca_cfar_2d(x, ng, nr, bias, scale)
    want = slow_cfar_2d(x, ng, nr, bias, scale)
    np.testing.assert_array_equal(got, want)
    assert want.any()


def test_ca_cfar_2d_pad_is_the_1d_extension_on_both_axes(rng):
    x = rng.exponential(1.0, (15, 17))
    x[0, 0] = 40.0  # a corner target is only testable with padding
    k = 3
    padded = extend_with_means(extend_with_means(x, k, axis=0), k, axis=1)
    want = slow_cfar_2d(padded, 1, 2, 0.0)[k:-k, k:-k]
    got = ca_cfar_2d(x, 1, 2, 0.0, edges="pad")
    np.testing.assert_array_equal(got, want)
    assert got[0, 0] and not ca_cfar_2d(x, 1, 2, 0.0)[0, 0]


def test_ca_cfar_2d_works_on_a_stack_of_maps(rng):
    x = rng.exponential(1.0, (3, 20, 20))
    got = ca_cfar_2d(x, 1, 2, 0.5)
    for i in range(3):
        np.testing.assert_array_equal(got[i], slow_cfar_2d(x[i], 1, 2, 0.5))


# --- helpers ---------------------------------------------------------------------------------


def test_minmax_normalise_per_row():
    x = np.array([[1.0, 3.0, 2.0], [5.0, 5.0, 5.0], [-2.0, 0.0, 2.0]])
    want = np.array([[0.0, 1.0, 0.5], [0.0, 0.0, 0.0], [0.0, 0.5, 1.0]])
    np.testing.assert_allclose(minmax_normalise(x, axis=1), want)
    np.testing.assert_allclose(minmax_normalise(x, axis=0)[:, 0], [3 / 7, 1, 0])


def test_phaser_defaults_are_the_smartfarm_values():
    assert (PHASER_GUARD_CELLS, PHASER_REFERENCE_CELLS, PHASER_BIAS) == (5, 15, 0.1)


def test_float32_padding_stays_float32_and_detects_as_in_float64(rng):
    x = rng.exponential(1.0, (20, 300)).astype(np.float32)
    x[:, [0, 150, 299]] = 40.0  # targets at both borders need the pad
    padded = extend_with_means(x, 7, axis=1)
    assert padded.dtype == np.float32 and padded.shape == (20, 314)
    np.testing.assert_allclose(padded[:, 0], x[:, :7].mean(axis=1, dtype=np.float64), rtol=1e-6)
    got = ca_cfar(x, 2, 5, 0.3, axis=1, edges="pad")
    want = slow_detect(x.astype(np.float64), 2, 5, 0.3, 1, "pad")
    np.testing.assert_array_equal(got, want)
    assert got[:, 0].all() and got[:, 299].all()
