"""The project's dataset format: a ROS 2 bag (MCAP storage) written and read with rosbags.

Messages are written in log-time order: a scan is logged when its revolution ends, its header
stamp is the scan's reference time. Standard types deserialize with the stock ROS 2 Humble
typestore; the custom types come from the definitions embedded in the file.
"""

from __future__ import annotations

from collections.abc import Iterator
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
from radarslam.types import PolarScan, Record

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
        msgtype, msg = self.factory.to_message(record)
        if topic not in self.connections:
            self.connections[topic] = self.writer.add_connection(
                topic, msgtype, typestore=self.store
            )
        self.writer.write(
            self.connections[topic], log_time_ns, self.store.serialize_cdr(msg, msgtype)
        )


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
                msg = reader.deserialize(raw, conn.msgtype)
                record = self._convert(conn.topic, conn.msgtype, msg, index)
                if record is not None:
                    yield record
        except DatasetError:
            raise
        except Exception as exc:
            raise DatasetError(f"{self.path}: damaged bag: {exc}") from None
        finally:
            reader.close()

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
