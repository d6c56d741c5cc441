"""RadarData (UC SmartFarm) messages to PhaserSweep records, including bad input."""

from types import SimpleNamespace

import numpy as np
import pytest

from radarslam.datasets.messages import MessageFactory, phaser_from_message, typestore
from radarslam.errors import DatasetError
from radarslam.types import PhaserSweep


def radar_data(rows=3, cols=4, dtype="complex128", real=None, imag=None):
    n = rows * cols
    return SimpleNamespace(
        header=SimpleNamespace(stamp=SimpleNamespace(sec=12, nanosec=500_000_000)),
        rows=rows,
        cols=cols,
        dtype=dtype,
        data_real=np.arange(n, dtype=float) if real is None else np.asarray(real, dtype=float),
        data_imag=-np.arange(n, dtype=float) if imag is None else np.asarray(imag, dtype=float),
        pan_deg=-15,
        tilt_deg=5,
        robot_pose_id=2,
    )


def test_good_message_becomes_a_sweep():
    s = phaser_from_message(radar_data(), index=7)
    assert s.data.shape == (3, 4)
    assert s.data[1, 2] == 6 - 6j
    assert (s.t, s.pan_deg, s.tilt_deg, s.robot_pose_id) == (12.5, -15, 5, 2)
    np.testing.assert_allclose(s.steering_deg, [-80.0, 0.0, 80.0])


def test_real_dtype_may_leave_the_imaginary_part_empty():
    s = phaser_from_message(radar_data(dtype="float64", imag=[]))
    np.testing.assert_array_equal(s.data.imag, 0.0)
    np.testing.assert_array_equal(s.data.real.ravel(), np.arange(12))


def test_factory_round_trip_still_works():
    sweep = PhaserSweep(
        1.25, np.arange(6).reshape(2, 3) * (1 + 2j), np.array([-80, 80]), 30, 0, 4, 0.3
    )
    _, msg = MessageFactory(typestore()).to_message(sweep)
    back = phaser_from_message(msg)
    np.testing.assert_array_equal(back.data, sweep.data)
    assert (back.pan_deg, back.robot_pose_id) == (30, 4)


@pytest.mark.parametrize(
    ("message", "reason"),
    [
        (radar_data(real=np.arange(11.0)), r"3 x 4 = 12 values, but data_real has 11"),
        (radar_data(imag=np.arange(13.0)), r"data_imag 13"),
        (radar_data(rows=4, cols=4, real=range(12), imag=range(12)), r"4 x 4 = 16 values"),
        (radar_data(rows=0, cols=4, real=[], imag=[]), r"0 x 4 = 0 values"),
        (radar_data(dtype="int16"), r"unknown dtype 'int16'"),
        (radar_data(dtype=""), r"unknown dtype ''"),
        (radar_data(real=[0, 1, np.nan, *range(9)]), r"NaN or infinite"),
        (radar_data(imag=[np.inf, *range(11)]), r"NaN or infinite"),
    ],
)
def test_bad_message_is_a_dataset_error_naming_its_index(message, reason):
    with pytest.raises(DatasetError, match=r"^RadarData message 41: .*" + reason):
        phaser_from_message(message, index=41)


def test_bad_message_without_index_still_explains():
    with pytest.raises(DatasetError, match=r"^RadarData message: unknown dtype"):
        phaser_from_message(radar_data(dtype="complex256"))
