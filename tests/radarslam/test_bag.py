import dataclasses
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from radarslam.config import RadarKind, RadarOptions, SimulationConfig
from radarslam.datasets import open_dataset
from radarslam.datasets.rosbag import BagWriter
from radarslam.errors import DatasetError
from radarslam.simulation import simulate
from radarslam.types import PolarScan
from sim.radar import Fidelity
from sim.scenarios import ScenarioName


def short(scenario=ScenarioName.EXP1, **radar) -> SimulationConfig:
    return SimulationConfig(
        scenario=scenario,
        seed=3,
        duration=6.0,
        faults="gnss_outage@2-3",
        radar=RadarOptions(**radar),
    )


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bag") / "run"
    simulate(short(), out)
    return out


def records_of(path):
    return list(open_dataset(path).records())


def assert_same(a, b):
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and np.array_equal(
                va, vb, equal_nan=va.dtype.kind == "f"
            ), f.name
        elif isinstance(va, float) and np.isnan(va):
            assert np.isnan(vb)
        elif f.name == "yaw":
            assert va == pytest.approx(vb, abs=1e-12)  # stored as a quaternion
        else:
            assert va == vb, f.name


@pytest.mark.parametrize("radar", [{}, {"fidelity": Fidelity.IF}, {"kind": RadarKind.NAVTECH}])
def test_round_trip_preserves_values_exactly(tmp_path, radar):
    from radarslam.simulation import build, radar_records, sensor_records

    cfg = short(**radar).model_copy(update={"duration": 3.0})
    scenario, faults = build(cfg)
    originals = [r for _, r in sensor_records(cfg, scenario, faults)]
    _, scans = radar_records(cfg, scenario, faults)
    originals += [s for _, s in scans]
    with BagWriter(tmp_path / "rt") as w:
        for i, r in enumerate(sorted(originals, key=lambda r: r.t)):
            w.write(r, i)
    back = records_of(tmp_path / "rt")
    assert len(back) == len(originals)
    for a, b in zip(sorted(originals, key=lambda r: r.t), back, strict=True):
        assert_same(a, b)


def test_same_seed_gives_identical_bags(tmp_path, bag):
    again = tmp_path / "run"
    simulate(short(), again)
    assert (again / "run.mcap").read_bytes() == (bag / "run.mcap").read_bytes()
    other = tmp_path / "other" / "run"
    simulate(short().model_copy(update={"seed": 4}), other)
    assert (other / "run.mcap").read_bytes() != (bag / "run.mcap").read_bytes()


def test_plain_rosbags_reads_standard_types_with_the_stock_typestore(bag):
    stock = get_typestore(Stores.ROS2_HUMBLE)
    with Reader(bag) as reader:
        conns = {c.topic: c for c in reader.connections}
        assert {"/radar/polar", "/imu", "/wheel_odom", "/gnss/fix", "/ground_truth/pose"} <= set(
            conns
        )
        for conn, _, raw in reader.messages(connections=[conns["/imu"], conns["/gnss/fix"]]):
            msg = stock.deserialize_cdr(raw, conn.msgtype)
            assert np.isfinite(msg.header.stamp.sec)
    with AnyReader(
        [bag], default_typestore=stock
    ) as reader:  # custom types from the embedded definitions
        conn = next(c for c in reader.connections if c.topic == "/radar/polar")
        _, _, raw = next(reader.messages(connections=[conn]))
        msg = reader.deserialize(raw, conn.msgtype)
        assert msg.rows == 360 and len(msg.power) == msg.rows * msg.cols


def test_records_are_time_ordered_and_typed(bag):
    records = records_of(bag)
    scans = [r for r in records if isinstance(r, PolarScan)]
    assert len(scans) == 6
    assert np.all(np.diff([s.t for s in scans]) > 0)
    assert all(np.all(np.diff(s.ray_times) > 0) for s in scans)


def test_scenario_file_records_the_fault_windows(bag):
    extra = open_dataset(bag).summary().extra
    assert extra["faults"] == [{"kind": "gnss_outage", "start": 2.0, "end": 3.0}]


def test_nan_in_a_bag_scan_is_a_dataset_error(tmp_path, bag):
    scan = next(r for r in records_of(bag) if isinstance(r, PolarScan))
    scan.power[3, 7] = np.nan
    with BagWriter(tmp_path / "nan") as w:
        w.write(scan, 1)
    with pytest.raises(DatasetError, match="NaN"):
        records_of(tmp_path / "nan")


@pytest.mark.parametrize("field", ["ray_times", "azimuths"])
def test_a_nan_ray_time_or_azimuth_in_a_bag_scan_is_a_dataset_error(tmp_path, bag, field):
    scan = next(r for r in records_of(bag) if isinstance(r, PolarScan))
    getattr(scan, field)[5] = np.nan
    with BagWriter(tmp_path / "nan") as w:
        w.write(scan, 1)
    with pytest.raises(DatasetError, match="NaN or infinite ray times or azimuths"):
        records_of(tmp_path / "nan")


def test_not_a_dataset(tmp_path):
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(DatasetError, match="not a supported dataset"):
        open_dataset(tmp_path / "x.txt")
    with pytest.raises(DatasetError, match="no such file"):
        open_dataset(tmp_path / "missing")


def test_corrupt_bag_is_a_dataset_error(tmp_path, bag):
    import shutil

    broken = tmp_path / "broken"
    shutil.copytree(bag, broken)
    mcap = broken / "run.mcap"
    mcap.write_bytes(mcap.read_bytes()[:100_000])
    with pytest.raises(DatasetError):
        records_of(broken)


def test_phaser_bag_holds_radardata_sweeps(tmp_path):
    from radarslam.types import PhaserSweep

    cfg = SimulationConfig(
        scenario=ScenarioName.ORCHARD, duration=45.0, radar=RadarOptions(kind=RadarKind.PHASER)
    )
    small = cfg.model_copy(
        update={
            "radar": RadarOptions(
                kind=RadarKind.PHASER,
                phaser=dataclasses.replace(
                    cfg.radar.phaser, pan_deg=(-30, 30, 15), tilt_deg=(0, 0, 5)
                ),
            )
        }
    )
    simulate(small, tmp_path / "ph")
    sweeps = [r for r in records_of(tmp_path / "ph") if isinstance(r, PhaserSweep)]
    assert len(sweeps) >= 5 and {s.pan_deg for s in sweeps} == {-30, -15, 0, 15, 30}
    assert sweeps[0].data.shape == (161, small.radar.phaser.n_bins) and sweeps[0].robot_pose_id == 0


def standard_messages():
    """Imu, Odometry and NavSatFix messages with frame ids of every length mod 8 (alignment)."""
    from radarslam.datasets import messages as M
    from radarslam.types import FixStatus, GnssFix, GroundTruthPose, GyroSample, OdometerSample

    store = M.typestore()
    factory = M.MessageFactory(store)
    records = [
        GyroSample(12.345678912, -0.0312, 0.004),
        OdometerSample(13.5, 42.25, 3.75, 0.05),
        GroundTruthPose(14.0, 1.5, -2.25, 3.0, 4.5, -0.125),
        GnssFix(15.25, 49.01, 8.4, 112.5, FixStatus.SBAS_FIX, tuple(0.1 * i for i in range(9))),
        GnssFix(16.0, np.nan, np.nan, np.nan, FixStatus.NO_FIX, (0.0,) * 9),
    ]
    for length in range(8):
        for record in records:
            msgtype, msg = factory.to_message(record)
            msg = dataclasses.replace(msg, header=factory.header(record.t, "f" * length))
            if msgtype == M.ODOMETRY:
                msg = dataclasses.replace(msg, child_frame_id="c" * (7 - length))
            topic = "/ground_truth/pose" if isinstance(record, GroundTruthPose) else "/x"
            yield topic, msgtype, bytes(store.serialize_cdr(msg, msgtype)), store


def test_direct_decoding_gives_the_records_of_generic_deserialisation():
    from radarslam.datasets.rosbag import _FAST_DECODERS, BagDataset

    reader = BagDataset(Path("."))
    for topic, msgtype, raw, store in standard_messages():
        generic = reader._convert(topic, msgtype, store.deserialize_cdr(raw, msgtype), 0)
        assert repr(_FAST_DECODERS[msgtype](raw, topic)) == repr(generic)  # repr: nan == nan


def test_direct_decoding_rejects_a_message_of_the_wrong_size():
    from radarslam.datasets.rosbag import _FAST_DECODERS

    for topic, msgtype, raw, _ in standard_messages():
        with pytest.raises(ValueError, match="does not match"):
            _FAST_DECODERS[msgtype](raw[:-8], topic)
        with pytest.raises(ValueError, match="does not match"):
            _FAST_DECODERS[msgtype](raw + bytes(8), topic)


def test_direct_encoding_gives_the_bytes_rosbags_serialises():
    from radarslam.datasets import messages as M
    from radarslam.datasets.rosbag import _FAST_ENCODERS
    from radarslam.types import GroundTruthPose, GyroSample, OdometerSample

    store = M.typestore()
    factory = M.MessageFactory(store)
    rng = np.random.default_rng(5)
    for _ in range(20):
        t, a, b, c = rng.uniform(0.0, 2e9), *rng.normal(0.0, 10.0, 3)
        for record in (
            GyroSample(t, a, abs(b)),
            OdometerSample(t, abs(a), b, abs(c)),
            GroundTruthPose(t, a, b, float(np.angle(np.exp(1j * c))), abs(a), b),
        ):
            msgtype, msg = factory.to_message(record)
            expected = bytes(store.serialize_cdr(msg, msgtype))
            assert _FAST_ENCODERS[type(record)](record) == expected
