"""The project's dataset format: a ROS 2 bag (MCAP storage) written and read with rosbags.

Messages are written in log-time order: a scan is logged when its revolution ends, its header
stamp is the scan's reference time. Standard types deserialize with the stock ROS 2 Humble
typestore; the custom types come from the definitions embedded in the file.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from radarslam.datasets import messages as M
from radarslam.datasets.base import DatasetReader, DatasetSummary, StreamInfo, register
from radarslam.errors import DatasetError
from radarslam.types import (
    FixStatus,
    GnssFix,
    GroundTruthPose,
    GyroSample,
    OdometerSample,
    PolarScan,
    Record,
)

SCENARIO_FILE = "scenario.yaml"


class BagWriter:
    """Streams records into a new bag directory; connections are added on first use."""

    def __init__(self, path: Path):
        self.path = path
        self.store = M.typestore()
        self.factory = M.MessageFactory(self.store)
        self.writer = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
        self.connections: dict[str, Any] = {}

    def __enter__(self) -> BagWriter:
        self.writer.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.writer.close()

    def write(self, record: Record, log_time_ns: int) -> None:
        topic = M.TOPIC_OF[type(record)]
        if topic not in self.connections:
            msgtype = self.factory.to_message(record)[0]
            self.connections[topic] = self.writer.add_connection(
                topic, msgtype, typestore=self.store
            )
        self.writer.write(self.connections[topic], log_time_ns, self.serialize(record))

    def serialize(self, record: Record) -> bytes:
        """CDR bytes of the record's message; the high-rate types are packed directly."""
        encode = _FAST_ENCODERS.get(type(record))
        if encode is not None:
            return encode(record)
        msgtype, msg = self.factory.to_message(record)
        return bytes(self.store.serialize_cdr(msg, msgtype))


def _is_bag_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


@register
class BagDataset(DatasetReader):
    """A ROS 2 bag with the project's topics (or the UC SmartFarm RadarData message)."""

    format_name = "ros2-bag"

    def __init__(self, path: Path):
        super().__init__(path.parent if path.suffix == ".mcap" else path)

    @classmethod
    def detect(cls, path: Path) -> bool:
        return _is_bag_dir(path) or (path.suffix == ".mcap" and _is_bag_dir(path.parent))

    def _open(self) -> AnyReader:
        try:
            reader = AnyReader([self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as exc:  # rosbags raises several unrelated types for a damaged bag
            raise DatasetError(f"{self.path}: cannot open bag: {exc}") from None
        return reader

    def records(self, topics: set[str] | None = None) -> Iterator[Record]:
        reader = self._open()
        try:
            conns = [c for c in reader.connections if topics is None or c.topic in topics]
            counts: dict[str, int] = {}
            for conn, _, raw in reader.messages(connections=conns):
                index = counts[conn.topic] = counts.get(conn.topic, -1) + 1
                record = self._record(reader, conn, raw, index)
                if record is not None:
                    yield record
        except DatasetError:
            raise
        except Exception as exc:
            raise DatasetError(f"{self.path}: damaged bag: {exc}") from None
        finally:
            reader.close()

    def _record(self, reader: AnyReader, conn: Any, raw: bytes, index: int) -> Record | None:
        fast = _FAST_DECODERS.get(conn.msgtype) if raw[:2] == _CDR_LE else None
        if fast is not None:
            return fast(raw, conn.topic)
        msg = reader.deserialize(raw, conn.msgtype)
        return self._convert(conn.topic, conn.msgtype, msg, index)

    def _convert(self, topic: str, msgtype: str, msg: Any, index: int) -> Record | None:
        if msgtype == M.POLAR_SCAN:
            return _checked(M.polar_from_message(msg))
        if msgtype == M.RADAR_DATA:
            return M.phaser_from_message(msg, index)
        if msgtype == M.IMU:
            return M.gyro_from_message(msg)
        if msgtype == M.ODOMETRY:
            return M.odometry_from_message(msg, truth=topic.startswith("/ground_truth"))
        if msgtype == M.NAVSATFIX:
            return M.fix_from_message(msg)
        if msgtype == M.SCENE_TRUTH:
            return M.scene_from_message(msg)
        return None

    def first(self, topic: str) -> Record | None:
        return next(iter(self.records({topic})), None)

    def scenario(self) -> dict[str, Any]:
        path = self.path / SCENARIO_FILE
        return yaml.safe_load(path.read_text()) if path.is_file() else {}

    def summary(self) -> DatasetSummary:
        reader = self._open()
        try:
            start, end = reader.start_time / M.NS, reader.end_time / M.NS
            duration = max(end - start, 0.0)
            streams = [
                StreamInfo(
                    c.topic, c.msgtype, c.msgcount, c.msgcount / duration if duration > 0 else 0.0
                )
                for c in sorted(reader.connections, key=lambda c: c.topic)
            ]
        finally:
            reader.close()
        topics = {s.name for s in streams}
        radar = _radar_geometry(self.first("/radar/polar")) if "/radar/polar" in topics else {}
        if "/radar/phaser" in topics:
            radar.update(_phaser_geometry(self.first("/radar/phaser")))
        return DatasetSummary(
            self.path,
            self.format_name,
            duration,
            start,
            streams,
            radar,
            ground_truth="/ground_truth/pose" in topics,
            extra=self.scenario(),
        )


def _checked(scan: PolarScan) -> PolarScan:
    data = scan.power if scan.power is not None else scan.beat
    if data is not None and data.dtype.kind == "f" and not np.all(np.isfinite(data)):
        raise DatasetError(f"scan at t={scan.t:.3f} s holds NaN or infinite values")
    if not (np.all(np.isfinite(scan.ray_times)) and np.all(np.isfinite(scan.azimuths))):
        raise DatasetError(f"scan at t={scan.t:.3f} s has NaN or infinite ray times or azimuths")
    if len(scan.ray_times) > 1 and np.any(np.diff(scan.ray_times) <= 0):
        raise DatasetError(f"scan at t={scan.t:.3f} s has non-increasing ray times")
    return scan


def _radar_geometry(scan: Any) -> dict[str, object]:
    if not isinstance(scan, PolarScan):
        return {}
    data = scan.power if scan.power is not None else scan.beat
    assert data is not None
    period = (
        float(scan.ray_times[-1] - scan.ray_times[0])
        * len(scan.ray_times)
        / max(len(scan.ray_times) - 1, 1)
    )
    out: dict[str, object] = {
        "rays per scan": len(scan.azimuths),
        "revolution": f"{period:.3f} s",
        "storage": "beat signal" if scan.beat is not None else scan.encoding.value,
    }
    if scan.beat is not None and scan.fmcw is not None:
        out["samples per ramp"] = data.shape[1]
        out["bandwidth"] = f"{scan.fmcw.bandwidth_hz / 1e6:.0f} MHz"
        out["carrier"] = f"{scan.fmcw.carrier_hz / 1e9:.3f} GHz"
    else:
        out["range bins"] = data.shape[1]
        out["range resolution"] = f"{scan.range_resolution:.4f} m"
        out["max range"] = f"{scan.range_offset + scan.range_resolution * data.shape[1]:.1f} m"
    return out


def _phaser_geometry(sweep: Any) -> dict[str, object]:
    if sweep is None:
        return {}
    return {
        "phaser steering angles": sweep.data.shape[0],
        "phaser range bins": sweep.data.shape[1],
        "phaser range resolution": f"{sweep.range_resolution:.2f} m",
    }


# --- direct decoding of the high-rate standard messages -----------------------------------------
# Imu, Odometry and NavSatFix are most of a bag's messages; generic deserialisation builds a
# nested message object for each only to read a few fields. These read those fields from the
# little-endian CDR bytes (fields aligned to their size from the payload start, after the 4-byte
# encapsulation header) and give the same records, value for value, as the `messages` converters.

_CDR_LE = b"\x00\x01"  # encapsulation header of little-endian plain CDR
_PAYLOAD = 4  # bytes of CDR encapsulation header
_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: sec, nanosec
_U32 = struct.Struct("<I")
_IMU = struct.Struct("<120xd64xd")  # angular_velocity.z, angular_velocity_covariance[8]
_IMU_SIZE = 296  # quaternion, 3 x (vector3 + 9 covariances) after the header
_ODOMETRY = struct.Struct("<3d16x2d288xd32xdd")  # x y z, q.z q.w, twist x, angular z, cov[0]
_ODOMETRY_SIZE = 680  # pose (7 doubles) + 36 covariances, twist (6 doubles) + 36 covariances
_I8 = struct.Struct("<b")
_FIX = struct.Struct("<12d")  # latitude, longitude, altitude, position_covariance[9]
_FIX_SIZE = 97  # 12 doubles and the covariance type (uint8)


def _align(pos: int, size: int) -> int:
    return pos + (-(pos - _PAYLOAD) % size)


def _after_string(raw: bytes, pos: int) -> int:
    """The position after a CDR string at pos (uint32 length with the NUL, then the bytes)."""
    pos = _align(pos, 4)
    return pos + 4 + _U32.unpack_from(raw, pos)[0]


def _header(raw: bytes) -> tuple[float, int]:
    """std_msgs/Header: the stamp in seconds and the position after the frame id."""
    sec, nanosec = _STAMP.unpack_from(raw, _PAYLOAD)
    return (sec * M.NS + nanosec) / M.NS, _after_string(raw, _PAYLOAD + 8)


def _body(raw: bytes, pos: int, size: int) -> int:
    """Start of a message's fixed-size, 8-aligned body; checks the message ends with it."""
    pos = _align(pos, 8)
    if not 0 <= len(raw) - (pos + size) <= 3:  # as rosbags: at most 3 bytes of padding
        raise ValueError(f"a CDR message of {len(raw)} bytes does not match its type")
    return pos


def _imu(raw: bytes, topic: str) -> GyroSample:
    t, pos = _header(raw)
    rate, variance = _IMU.unpack_from(raw, _body(raw, pos, _IMU_SIZE))
    return GyroSample(t, rate, math.sqrt(max(variance, 0.0)))


def _odometry(raw: bytes, topic: str) -> OdometerSample | GroundTruthPose:
    t, pos = _header(raw)
    pos = _body(raw, _after_string(raw, pos), _ODOMETRY_SIZE)  # after child_frame_id
    x, y, _, qz, qw, v, yaw_rate, variance = _ODOMETRY.unpack_from(raw, pos)
    if topic.startswith("/ground_truth"):
        yaw = math.remainder(2.0 * math.atan2(qz, qw), 2 * math.pi)
        return GroundTruthPose(t, x, y, yaw, v, yaw_rate)
    return OdometerSample(t, x, v, math.sqrt(max(variance, 0.0)))


def _fix(raw: bytes, topic: str) -> GnssFix:
    t, pos = _header(raw)
    (status,) = _I8.unpack_from(raw, pos)  # NavSatStatus: int8 status, uint16 service
    body = _body(raw, _align(pos + 1, 2) + 2, _FIX_SIZE)
    lat, lon, alt, *cov = _FIX.unpack_from(raw, body)
    return GnssFix(t, lat, lon, alt, FixStatus(status), tuple(cov))


_FAST_DECODERS: dict[str, Callable[[bytes, str], Record]] = {
    M.IMU: _imu,
    M.ODOMETRY: _odometry,
    M.NAVSATFIX: _fix,
}


# The writer's side: the same layouts packed straight from the records, byte for byte what
# rosbags serializes from the `messages` builders (tests compare them); about 30 % of the time a
# simulation takes went into building and serializing these messages.
_IMU_BODY = struct.Struct("<37d")
_ODOMETRY_BODY = struct.Struct("<85d")
_NO_COVARIANCE = (-1.0,) + (0.0,) * 8  # sensor_msgs/Imu: element 0 = -1, not provided
_ZEROS_8, _ZEROS_35 = (0.0,) * 8, (0.0,) * 35


def _put_string(out: bytearray, text: str) -> None:
    out += bytes(-(len(out) - _PAYLOAD) % 4)
    data = text.encode() + b"\x00"
    out += _U32.pack(len(data)) + data


def _cdr_header(t: float, frame: str) -> bytearray:
    ns = M.to_ns(t)
    out = bytearray(_CDR_LE + b"\x00\x00")
    out += _STAMP.pack(ns // M.NS, ns % M.NS)
    _put_string(out, frame)
    return out


def _pad8(out: bytearray) -> bytearray:
    out += bytes(-(len(out) - _PAYLOAD) % 8)
    return out


def _imu_cdr(g: GyroSample) -> bytes:
    body = _IMU_BODY.pack(
        0.0, 0.0, 0.0, 1.0, *_NO_COVARIANCE,  # orientation: not measured
        0.0, 0.0, g.yaw_rate, *_ZEROS_8, g.sigma**2,
        0.0, 0.0, 0.0, *_NO_COVARIANCE,
    )  # fmt: skip
    return bytes(_pad8(_cdr_header(g.t, "imu")) + body)


def _odometry_cdr(
    t: float, frame: str, xy_yaw: tuple[float, float, float], vx: float, wz: float, var_vx: float
) -> bytes:
    out = _cdr_header(t, frame)
    _put_string(out, "base_link")
    x, y, yaw = xy_yaw
    body = _ODOMETRY_BODY.pack(
        x, y, 0.0, 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2), *_ZEROS_35, 0.0,
        vx, 0.0, 0.0, 0.0, 0.0, wz, var_vx, *_ZEROS_35,
    )  # fmt: skip
    return bytes(_pad8(out) + body)


def _wheel_cdr(o: OdometerSample) -> bytes:
    return _odometry_cdr(o.t, "odom_distance", (o.distance, 0.0, 0.0), o.speed, 0.0, o.sigma**2)


def _truth_cdr(g: GroundTruthPose) -> bytes:
    return _odometry_cdr(g.t, "world", (g.x, g.y, g.yaw), g.v, g.yaw_rate, 0.0)


_FAST_ENCODERS: dict[type, Callable[[Any], bytes]] = {
    GyroSample: _imu_cdr,
    OdometerSample: _wheel_cdr,
    GroundTruthPose: _truth_cdr,
}
