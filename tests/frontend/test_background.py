import numpy as np
import pytest

from frontend.background import (
    BackgroundLearner,
    load_background,
    mean_background,
    save_background,
    subtract_background,
)
from radarslam.types import PhaserSweep


def sweep(data) -> PhaserSweep:
    data = np.asarray(data, dtype=complex)
    return PhaserSweep(0.0, data, np.linspace(-80, 80, data.shape[0]), 0, 0, 0, 0.3)


def test_mean_of_captures_is_per_steering_angle_and_bin():
    captures = np.array([[[1, 2, 3], [4, 5, 6]], [[3, 2, 1], [0, 5, 10]]], dtype=float)
    np.testing.assert_allclose(mean_background(captures), [[2, 2, 2], [2, 5, 8]])


def test_mean_uses_magnitudes_of_complex_captures():
    captures = np.array([[[3 + 4j, -2.0]], [[0 - 1j, 4.0]]])  # |.| = 5, 2 and 1, 4
    np.testing.assert_allclose(mean_background(captures), [[3.0, 3.0]])


def test_subtract_gives_raw_magnitude_minus_background():
    data = np.array([[3 + 4j, 1.0], [0.0, -2j]])
    bg = np.array([[1.0, 0.5], [0.25, 3.0]])
    np.testing.assert_allclose(subtract_background(data, bg), [[4.0, 0.5], [-0.25, -1.0]])


def test_subtract_rejects_a_background_of_another_shape():
    with pytest.raises(ValueError, match=r"\(2, 3\) does not match sweeps \(2, 4\)"):
        subtract_background(np.ones((2, 4)), np.ones((2, 3)))


def test_file_round_trip(tmp_path):
    bg = np.arange(12.0).reshape(3, 4)
    save_background(tmp_path / "bg.npy", bg)
    np.testing.assert_array_equal(load_background(tmp_path / "bg.npy", (3, 4)), bg)
    np.testing.assert_array_equal(load_background(tmp_path / "bg.npy"), bg)


def test_load_rejects_a_wrong_shape_clearly(tmp_path):
    np.save(tmp_path / "bg.npy", np.ones((161, 50)))
    with pytest.raises(ValueError, match=r"bg.npy: background shape \(161, 50\) does not match"):
        load_background(tmp_path / "bg.npy", (161, 51))
    np.save(tmp_path / "flat.npy", np.ones(51))
    with pytest.raises(ValueError, match=r"must be \[steer, bin\], got shape \(51,\)"):
        load_background(tmp_path / "flat.npy")


def test_load_rejects_nan(tmp_path):
    np.save(tmp_path / "bg.npy", np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match="finite"):
        load_background(tmp_path / "bg.npy")


def test_learner_builds_from_the_first_n_sweeps_then_subtracts():
    learner = BackgroundLearner(2)
    assert learner.process(sweep([[1.0, 2.0], [3.0, 4.0]])) is None
    assert not learner.ready
    assert learner.process(sweep([[3.0, 2.0], [1.0, 8.0]])) is None
    assert learner.ready
    np.testing.assert_allclose(learner.background, [[2.0, 2.0], [2.0, 6.0]])
    out = learner.process(sweep([[2.0, 5.0], [0.0, 6j]]))
    assert out is not None
    np.testing.assert_allclose(out, [[0.0, 3.0], [-2.0, 0.0]])
    # later sweeps never change the background
    learner.process(sweep([[100.0, 100.0], [100.0, 100.0]]))
    np.testing.assert_allclose(learner.background, [[2.0, 2.0], [2.0, 6.0]])


def test_learner_background_before_ready_is_an_error():
    learner = BackgroundLearner(3)
    learner.process(sweep(np.ones((2, 2))))
    with pytest.raises(ValueError, match="1 of 3"):
        _ = learner.background


def test_learner_rejects_sweeps_of_another_shape():
    learner = BackgroundLearner(2)
    learner.process(sweep(np.ones((2, 3))))
    with pytest.raises(ValueError, match="does not match"):
        learner.process(sweep(np.ones((2, 4))))


def test_learner_suppresses_a_fixed_leakage_pattern(rng):
    leakage = np.zeros((9, 30))
    leakage[:, 2] = 50.0  # coupling at short range on every steering angle
    target = np.zeros((9, 30))
    target[4, 20] = 10.0
    learner = BackgroundLearner(8)
    for _ in range(8):
        learner.process(sweep(leakage + rng.normal(0, 0.1, leakage.shape)))
    out = learner.process(sweep(leakage + target))
    assert out is not None
    assert np.unravel_index(np.argmax(out), out.shape) == (4, 20)
    assert np.abs(out[:, 2]).max() < 0.5
