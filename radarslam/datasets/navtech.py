"""Readers for public Navtech radar datasets: Oxford Radar RobotCar, MulRan, Boreas and RADIATE.

Each converts to the project's conventions at the reader: azimuth counter-clockwise from forward
(the sensors turn clockwise, so azimuths decrease with ray index), x forward, y left, yaw
counter-clockwise. Every file is validated: a bad PNG, a wrong width, all-zero encoder bytes,
non-increasing times, or ground truth that lines up with no scan gives one clear error.

Oxford-layout PNG (also MulRan and Boreas): one row per azimuth; columns 0-7 an int64 little-endian
timestamp, 8-9 a uint16 encoder count (angle = count / 5600 * 2 pi, clockwise from forward), 10 a
valid flag (255), then the power bins (uint8, taken as 0.5 dB per count).
"""

from __future__ import annotations

import io
import itertools
import re
from abc import abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from radarslam.datasets.base import DatasetReader, DatasetSummary, StreamInfo, register
from radarslam.errors import DatasetError
from radarslam.trajectory import Trajectory2D, compose, interpolate
from radarslam.types import GroundTruthPose, PolarScan, PowerEncoding, Record

META_COLUMNS = 11
ENCODER_COUNTS = 5600
DB_PER_COUNT = 0.5
NAVTECH_DB_RANGE = (0.0, 255 * DB_PER_COUNT)


@dataclass(frozen=True)
class PngLayout:
    n_bins: int
    bin_size: float
    time_scale: float  # seconds per timestamp unit


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def read_png(path: Path) -> np.ndarray:
    from skimage.io import imread

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise DatasetError(f"{path}: cannot read PNG ({exc.strerror})") from None
    if not data.startswith(PNG_MAGIC):
        raise DatasetError(f"{path}: cannot read PNG (not a PNG file)")
    try:
        image = imread(io.BytesIO(data))  # from memory: a failed decode leaves no open file
    except Exception as exc:  # the decoders raise many types for a damaged file
        raise DatasetError(f"{path}: cannot read PNG ({exc})") from None
    if image.dtype != np.uint8 or image.ndim != 2:
        raise DatasetError(
            f"{path}: expected an 8-bit greyscale PNG, got {image.dtype} {image.shape}"
        )
    return image


def parse_oxford_png(path: Path, layout: PngLayout, stamp: float) -> PolarScan:
    image = read_png(path)
    width = META_COLUMNS + layout.n_bins
    if image.shape[1] != width:
        raise DatasetError(
            f"{path}: {image.shape[1]} columns, expected {width} (11 + {layout.n_bins} bins)"
        )
    meta = np.ascontiguousarray(image[:, :META_COLUMNS])
    if not np.any(meta[:, 8:10]):
        raise DatasetError(f"{path}: all azimuth encoder bytes are zero")
    times = meta[:, :8].view("<i8").ravel() * layout.time_scale
    if np.any(np.diff(times) <= 0):
        raise DatasetError(f"{path}: azimuth timestamps are not increasing")
    counts = meta[:, 8:10].view("<u2").ravel().astype(float)
    valid = meta[:, 10] == 255
    if not valid.any():
        raise DatasetError(f"{path}: no row is flagged valid")
    azimuths = np.angle(np.exp(-1j * counts / ENCODER_COUNTS * 2 * np.pi))  # clockwise -> CCW
    return PolarScan(
        t=stamp, azimuths=azimuths[valid], ray_times=times[valid], range_resolution=layout.bin_size,
        range_offset=0.5 * layout.bin_size, power=np.ascontiguousarray(image[valid, META_COLUMNS:]),
        encoding=PowerEncoding.DB_U8, db_range=NAVTECH_DB_RANGE,
    )  # fmt: skip


def stamped_files(folder: Path, scale: float) -> list[tuple[float, Path]]:
    files = []
    for f in folder.glob("*.png"):
        if not re.fullmatch(r"\d+", f.stem):
            raise DatasetError(f"{f}: file name is not a timestamp")
        files.append((int(f.stem) * scale, f))
    files.sort()
    if not files:
        raise DatasetError(f"{folder}: no radar PNG files")
    return files


class NavtechFolder(DatasetReader):
    """Shared logic: a sorted list of (stamp, file) and optional ground truth at scan times."""

    @abstractmethod
    def scan_files(self) -> list[tuple[float, Path]]:
        """(stamp, file) of every scan, sorted by time."""

    @abstractmethod
    def parse(self, path: Path, stamp: float) -> PolarScan:
        """One validated scan."""

    def ground_truth(self) -> Trajectory2D | None:
        return None

    def records(self) -> Iterator[Record]:
        files = self.scan_files()
        gt = self.ground_truth()
        if gt is not None:
            yield from _truth_records(gt, np.array([s for s, _ in files]), self.path)
        for stamp, path in files:
            yield self.parse(path, stamp)

    def summary(self) -> DatasetSummary:
        files = self.scan_files()
        stamps = np.array([s for s, _ in files])
        duration = float(stamps[-1] - stamps[0]) if len(stamps) > 1 else 0.0
        first = self.parse(files[0][1], files[0][0])
        streams = [
            StreamInfo(
                "radar",
                "PolarScan (PNG)",
                len(files),
                (len(files) - 1) / duration if duration else 0.0,
            )
        ]
        gt = self.ground_truth()
        if gt is not None:
            streams.append(StreamInfo("ground truth", "poses", len(gt), 0.0))
        assert first.power is not None
        radar: dict[str, object] = {
            "rays per scan": len(first.azimuths),
            "range bins": first.power.shape[1],
            "range resolution": f"{first.range_resolution:.5f} m",
            "max range": f"{first.ranges()[-1]:.1f} m",
        }
        return DatasetSummary(
            self.path, self.format_name, duration, float(stamps[0]), streams, radar, gt is not None
        )


def _truth_records(gt: Trajectory2D, stamps: np.ndarray, path: Path) -> Iterator[GroundTruthPose]:
    inside = (stamps >= gt.t[0] - 1e-6) & (stamps <= gt.t[-1] + 1e-6)
    if not inside.any():
        raise DatasetError(f"{path}: the ground truth matches no scan (times do not overlap)")
    at = interpolate(gt, np.clip(stamps[inside], gt.t[0], gt.t[-1]))
    for t, x, y, yaw in zip(at.t, at.x, at.y, at.yaw, strict=True):
        yield GroundTruthPose(float(t), float(x), float(y), float(yaw))


class OxfordPngFolder(NavtechFolder):
    """A folder of Oxford-layout PNGs named by their timestamp."""

    scan_dir: ClassVar[str]
    LAYOUT: ClassVar[PngLayout]

    def scan_files(self) -> list[tuple[float, Path]]:
        return stamped_files(self.path / self.scan_dir, self.LAYOUT.time_scale)

    def parse(self, path: Path, stamp: float) -> PolarScan:
        return parse_oxford_png(path, self.LAYOUT, stamp)


@register
class OxfordRadar(OxfordPngFolder):
    """Oxford Radar RobotCar: radar/<us>.png, radar.timestamps, gt/radar_odometry.csv."""

    format_name = "oxford-radar-robotcar"
    scan_dir = "radar"
    LAYOUT = PngLayout(3768, 0.0432, 1e-6)

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "radar").is_dir() and (path / "radar.timestamps").is_file()

    def ground_truth(self) -> Trajectory2D | None:
        csv = self.path / "gt" / "radar_odometry.csv"
        return oxford_odometry(csv) if csv.is_file() else None


def oxford_odometry(csv: Path) -> Trajectory2D:
    """Chain relative rows (source in destination's frame, x fwd, y right, z down) into poses."""
    try:
        rows = np.genfromtxt(csv, delimiter=",", names=True, dtype=float)
        rows = np.atleast_1d(rows)
        dest = rows["destination_radar_timestamp"]
        src = rows["source_radar_timestamp"]
        rel = np.column_stack([rows["x"], -rows["y"], -rows["yaw"]])  # to y left, yaw CCW
    except (ValueError, KeyError) as exc:
        raise DatasetError(f"{csv}: not an Oxford radar odometry file ({exc})") from None
    order = np.argsort(src)
    if np.any(np.abs(dest[order][1:] - src[order][:-1]) > 0):
        raise DatasetError(
            f"{csv}: rows do not chain (each destination must be the previous source)"
        )
    stamps = np.concatenate([[dest[order][0]], src[order]]) * 1e-6
    return compose(rel[order], stamps)


@register
class MulRan(OxfordPngFolder):
    """MulRan: polar_oxford_form/<ns>.png (3360 bins of 0.05952 m), global_pose.csv (t_ns, 3x4)."""

    format_name = "mulran"
    scan_dir = "polar_oxford_form"
    LAYOUT = PngLayout(3360, 0.05952, 1e-9)

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "polar_oxford_form").is_dir()

    def ground_truth(self) -> Trajectory2D | None:
        csv = self.path / "global_pose.csv"
        if not csv.is_file():
            return None
        try:
            data = np.atleast_2d(np.loadtxt(csv, delimiter=","))
        except ValueError as exc:
            raise DatasetError(f"{csv}: not a MulRan pose file ({exc})") from None
        if data.shape[1] != 13:
            raise DatasetError(
                f"{csv}: expected 13 columns (t_ns and a row-major 3x4), got {data.shape[1]}"
            )
        data = data[np.argsort(data[:, 0])]
        yaw = np.arctan2(data[:, 5], data[:, 1])  # R[1,0], R[0,0]
        return Trajectory2D(
            data[:, 0] * 1e-9, data[:, 4] - data[0, 4], data[:, 8] - data[0, 8], yaw
        )


BOREAS_NEW_RESOLUTION_AFTER = 1632182400.0  # s: sequences after this use 0.04381 m bins


@register
class Boreas(OxfordPngFolder):
    """Boreas: radar/<us>.png stamped at the middle azimuth, applanix/radar_poses.csv."""

    format_name = "boreas"
    scan_dir = "radar"
    LAYOUT = PngLayout(0, 0.0596, 1e-6)  # bins and their size vary by sequence; see parse

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "radar").is_dir() and (path / "applanix").is_dir()

    def parse(self, path: Path, stamp: float) -> PolarScan:
        bin_size = 0.04381 if stamp > BOREAS_NEW_RESOLUTION_AFTER else 0.0596
        image_width = read_png(path).shape[1]
        return parse_oxford_png(path, PngLayout(image_width - META_COLUMNS, bin_size, 1e-6), stamp)

    def ground_truth(self) -> Trajectory2D | None:
        csv = self.path / "applanix" / "radar_poses.csv"
        if not csv.is_file():
            return None
        try:
            data = np.atleast_2d(np.genfromtxt(csv, delimiter=",", skip_header=1))
        except ValueError as exc:
            raise DatasetError(f"{csv}: not a Boreas pose file ({exc})") from None
        if data.ndim != 2 or data.shape[1] < 10:
            raise DatasetError(f"{csv}: expected t, x, y, z, vx, vy, vz, roll, pitch, yaw columns")
        data = data[np.argsort(data[:, 0])]
        return Trajectory2D(
            data[:, 0] * 1e-6, data[:, 1] - data[0, 1], data[:, 2] - data[0, 2], data[:, 9]
        )


@register
class Radiate(NavtechFolder):
    """RADIATE: Navtech_Polar/*.png (576 range x 400 azimuth, no metadata) and Navtech_Polar.txt."""

    format_name = "radiate"
    N_BINS, N_AZIMUTHS, BIN_SIZE, REVOLUTION = 576, 400, 0.175, 0.25

    @classmethod
    def detect(cls, path: Path) -> bool:
        return (path / "Navtech_Polar").is_dir() and (path / "Navtech_Polar.txt").is_file()

    def scan_files(self) -> list[tuple[float, Path]]:
        stamps = []
        for line in (self.path / "Navtech_Polar.txt").read_text().splitlines():
            m = re.search(r"Frame:\s*(\d+)\s+Time:\s*([\d.]+)", line)
            if m:
                stamps.append((int(m.group(1)), float(m.group(2))))
        files = sorted((self.path / "Navtech_Polar").glob("*.png"))
        if not files or len(stamps) < len(files):
            raise DatasetError(
                f"{self.path}: {len(files)} scans but {len(stamps)} timestamps in Navtech_Polar.txt"
            )
        times = [t for _, t in sorted(stamps)][: len(files)]
        if any(b <= a for a, b in itertools.pairwise(times)):
            raise DatasetError(f"{self.path}: Navtech_Polar.txt times are not increasing")
        return list(zip(times, files, strict=True))

    def parse(self, path: Path, stamp: float) -> PolarScan:
        image = read_png(path)
        if image.shape != (self.N_BINS, self.N_AZIMUTHS):
            raise DatasetError(
                f"{path}: shape {image.shape}, expected {(self.N_BINS, self.N_AZIMUTHS)}"
            )
        k = np.arange(self.N_AZIMUTHS)
        azimuths = np.angle(np.exp(-1j * 2 * np.pi * k / self.N_AZIMUTHS))
        ray_times = stamp + self.REVOLUTION * k / self.N_AZIMUTHS
        return PolarScan(
            t=stamp, azimuths=azimuths, ray_times=ray_times, range_resolution=self.BIN_SIZE,
            range_offset=0.5 * self.BIN_SIZE, power=np.ascontiguousarray(image.T),
            encoding=PowerEncoding.DB_U8, db_range=NAVTECH_DB_RANGE,
        )  # fmt: skip
