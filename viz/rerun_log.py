"""Rerun logging layer: the only module that imports rerun, and only lazily (inside methods).

The pipeline talks to a `Sink`; `NullSink` stands in when visualisation is off, so the pipeline
never branches on it. `RerunSink` owns one `rerun.RecordingStream` (never the global one), so
several named recordings (one per run, e.g. in a dropout sweep) can coexist in one process.

Timelines: `scan` (sequence), `sensor_time` (duration, s) and, for real data, `wall` (timestamp).

World entities are logged in the world frame (metres, REP-103: x east/forward, y north/left, yaw
counter-clockwise). Rerun's 2D views always draw +y downwards (view coordinates have no effect on
2D views, rerun issue #1387), which would show the world mirrored. So `world` carries a static
`Transform3D(scale=WORLD_VIEW_SCALE)` (y -> -y) and the world view looks from the root `/`: the
2D visualisers apply the transform, the map reads x right, y up, turns counter-clockwise, and the
logged (hovered) coordinates stay the world's own.

Radar images are in pixel coordinates, drawn like the `frontend.ppi` maps: forward up, left to the
left, the sensor at the centre (the phased-array XY map and the translation correlation surface
are turned to match).

Growing histories (trajectories, GNSS fixes) are logged in pieces of at most `PIECE_POINTS`
points: a finished piece is logged once under `{path}/{k:05d}` and the open piece is re-sent under
`path`, so each call costs O(PIECE_POINTS) rather than O(run length).
"""

from __future__ import annotations

import math
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, Self

import numpy as np

from radarslam.types import LandmarkObservations, PolarScan, PoseEstimate

if TYPE_CHECKING:
    import rerun.blueprint as rrb

# Timelines.
TIMELINE_SCAN = "scan"
TIMELINE_SENSOR = "sensor_time"
TIMELINE_WALL = "wall"
# Sensor times after 2000-01-01 are UNIX times of a real recording (the simulator starts at 0 s):
# they also go on the `wall` timeline.
EPOCH_2000 = 946684800.0

# Entity paths.
WORLD = "world"
VEHICLE = "world/vehicle"
VEHICLE_COVARIANCE = "world/vehicle/covariance"
TRAJECTORY_ESTIMATE = "world/trajectory/estimate"
TRAJECTORY_GROUND_TRUTH = "world/trajectory/ground_truth"
GROUND_TRUTH_VEHICLE = "world/ground_truth"
GNSS_ACCEPTED = "world/gnss/accepted"
GNSS_REJECTED = "world/gnss/rejected"
TREES = "world/map/trees"
TREE_COVARIANCE = "world/map/covariance"
OBSERVATIONS = "world/observations"
ASSOCIATIONS = "world/observations/associations"
LOOPS = "world/loops"
EVENTS = "events"
RADAR_POLAR = "radar/polar"
RADAR_PPI = "radar/ppi"
RADAR_PPI_IMAGE = "radar/ppi/image"
RADAR_PPI_DETECTIONS = "radar/ppi/detections"
RADAR_PHASER = "radar/phaser"
RADAR_PHASER_IMAGE = "radar/phaser/image"
RADAR_PHASER_DETECTIONS = "radar/phaser/detections"
CORRELATION_ROTATION = "radar/correlation/rotation"
CORRELATION_TRANSLATION = "radar/correlation/translation"
CORRELATION_TRANSLATION_IMAGE = "radar/correlation/translation/image"
CORRELATION_TRANSLATION_PEAK = "radar/correlation/translation/peak"
ESTIMATORS = "world/estimators"
SERIES = "series"
SERIES_PSR = "series/odometry/psr"
SERIES_POSITION_ERROR = "series/errors/position"
SERIES_YAW_ERROR = "series/errors/yaw"
SERIES_NIS = "series/nis"
SERIES_HEALTH = "series/health"
SERIES_UPDATE_TIME = "series/timing/update"

# The world view's flip of y (see the module docstring).
WORLD_VIEW_SCALE = (1.0, -1.0, 1.0)

# Supervisor modes and their trajectory colours (RGB).
Colour = tuple[int, int, int]
MODE_COLOURS: dict[str, Colour] = {
    "GRAPH": (40, 150, 255),
    "EKF": (255, 165, 0),
    "DEAD_RECKONING": (230, 50, 50),
}
UNKNOWN_MODE_COLOUR: Colour = (160, 160, 160)
GROUND_TRUTH_COLOUR: Colour = (60, 200, 60)
GNSS_ACCEPTED_COLOUR: Colour = (0, 200, 200)
GNSS_REJECTED_COLOUR: Colour = (220, 0, 220)
TREE_COLOUR: Colour = (30, 120, 30)
OBSERVATION_COLOUR: Colour = (255, 220, 0)
ASSOCIATION_COLOUR: Colour = (230, 230, 230)
LOOP_COLOUR: Colour = (255, 0, 128)
DETECTION_COLOUR: Colour = (255, 40, 40)
PEAK_COLOUR: Colour = (255, 40, 40)
# The other estimators of a dropout sweep, apart from the mode-coloured supervised output.
TRACK_COLOURS: dict[str, Colour] = {
    "graph": (150, 110, 255),
    "ekf": (255, 215, 140),
    "radar_odometry": (220, 120, 220),
    "dead_reckoning": (150, 90, 40),
}

# Drawing sizes (world entities in metres, radar entities in pixels).
ARROW_LENGTH_M = 2.0
LINE_RADIUS_M = 0.08
POINT_RADIUS_M = 0.25
DETECTION_RADIUS_PX = 2.0
COVARIANCE_SIGMA = 2.0
ELLIPSE_VERTICES = 33  # closed outline: the last vertex repeats the first

PIECE_POINTS = 256
POLAR_DYNAMIC_RANGE_DB = 60.0
POLAR_MAX_BINS = 1024
U8_MAX = 255.0

TEXT_LOG_LEVELS = ("TRACE", "DEBUG", "INFO", "WARN", "ERROR", "CRITICAL")
SPAWN = "spawn"
SERVE = "serve"
RRD_SUFFIX = ".rrd"
# s a viewer or a served connection gets to take the last data at the end: a viewer that died
# (no display) would otherwise hold the finished run forever.
NETWORK_FLUSH_S = 10.0


class Sink(Protocol):
    """What the odometry/SLAM pipeline calls; every argument is a plain number, array or record."""

    def set_time(self, scan: int, sensor_time: float, wall: float | None = None) -> None: ...
    def wants_images(self, scan: int) -> bool: ...
    def log_pose(self, pose: PoseEstimate, mode: str) -> None: ...
    def log_ground_truth(self, x: float, y: float, yaw: float) -> None: ...
    def log_track(self, name: str, x: float, y: float) -> None: ...
    def log_gnss(self, east: float, north: float, accepted: bool) -> None: ...
    def log_tree_map(self, xy: np.ndarray, covariance: np.ndarray) -> None: ...
    def log_observations(
        self, pose: PoseEstimate, obs: LandmarkObservations, matched_xy: np.ndarray | None = None
    ) -> None: ...
    def log_loop_closure(self, a_xy: np.ndarray, b_xy: np.ndarray) -> None: ...
    def log_event(self, text: str, level: str = "INFO") -> None: ...
    def log_polar_scan(self, scan: PolarScan) -> None: ...
    def log_ppi(
        self, image: np.ndarray, extent_m: float, detections_xy: np.ndarray | None = None
    ) -> None: ...
    def log_phaser_map(
        self,
        image: np.ndarray,
        extent: tuple[float, float, float, float],
        detections_xy: np.ndarray | None = None,
    ) -> None: ...
    def log_correlation(
        self,
        rotation_curve: np.ndarray,
        translation_surface: np.ndarray,
        rotation_angles: np.ndarray | None = None,
        translation_peak: tuple[float, float] | None = None,
    ) -> None: ...
    def log_pair_quality(self, rotation_psr: float, translation_psr: float) -> None: ...
    def log_errors(self, position_error: float, yaw_error: float) -> None: ...
    def log_nis(self, sensor: str, value: float) -> None: ...
    def log_health(self, sensor: str, state_code: int) -> None: ...
    def log_update_time(self, seconds: float) -> None: ...
    def close(self) -> None: ...
    def __enter__(self) -> Self: ...
    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class NullSink:
    """The sink used when visualisation is off: accepts every call and does nothing."""

    def set_time(self, scan: int, sensor_time: float, wall: float | None = None) -> None:
        pass

    def wants_images(self, scan: int) -> bool:
        """Never: nobody would see them, so the caller skips the work of making them."""
        return False

    def log_pose(self, pose: PoseEstimate, mode: str) -> None:
        pass

    def log_ground_truth(self, x: float, y: float, yaw: float) -> None:
        pass

    def log_track(self, name: str, x: float, y: float) -> None:
        pass

    def log_gnss(self, east: float, north: float, accepted: bool) -> None:
        pass

    def log_tree_map(self, xy: np.ndarray, covariance: np.ndarray) -> None:
        pass

    def log_observations(
        self, pose: PoseEstimate, obs: LandmarkObservations, matched_xy: np.ndarray | None = None
    ) -> None:
        pass

    def log_loop_closure(self, a_xy: np.ndarray, b_xy: np.ndarray) -> None:
        pass

    def log_event(self, text: str, level: str = "INFO") -> None:
        pass

    def log_polar_scan(self, scan: PolarScan) -> None:
        pass

    def log_ppi(
        self, image: np.ndarray, extent_m: float, detections_xy: np.ndarray | None = None
    ) -> None:
        pass

    def log_phaser_map(
        self,
        image: np.ndarray,
        extent: tuple[float, float, float, float],
        detections_xy: np.ndarray | None = None,
    ) -> None:
        pass

    def log_correlation(
        self,
        rotation_curve: np.ndarray,
        translation_surface: np.ndarray,
        rotation_angles: np.ndarray | None = None,
        translation_peak: tuple[float, float] | None = None,
    ) -> None:
        pass

    def log_pair_quality(self, rotation_psr: float, translation_psr: float) -> None:
        pass

    def log_errors(self, position_error: float, yaw_error: float) -> None:
        pass

    def log_nis(self, sensor: str, value: float) -> None:
        pass

    def log_health(self, sensor: str, state_code: int) -> None:
        pass

    def log_update_time(self, seconds: float) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


# ---------------------------------------------------------------------------------------------
# Pure geometry and image helpers (no rerun).


def covariance_axes(
    covariance: np.ndarray, n_sigma: float = COVARIANCE_SIGMA
) -> tuple[np.ndarray, np.ndarray]:
    """Half-axes [m, 2] (major first) and rotation [m] (rad, of the major axis) of the n-sigma
    ellipses of 2x2 covariances [m, 2, 2]."""
    eigenvalues, eigenvectors = np.linalg.eigh(np.asarray(covariance, dtype=float))
    half = n_sigma * np.sqrt(np.maximum(eigenvalues[:, ::-1], 0.0))
    major = eigenvectors[:, :, 1]
    return half, np.arctan2(major[:, 1], major[:, 0])


def ellipse_outlines(
    centres: np.ndarray, covariance: np.ndarray, n_sigma: float = COVARIANCE_SIGMA
) -> np.ndarray:
    """Closed outlines [m, ELLIPSE_VERTICES, 2] of the n-sigma covariance ellipses."""
    half, angle = covariance_axes(covariance, n_sigma)
    t = np.linspace(0.0, 2.0 * np.pi, ELLIPSE_VERTICES)
    local = half[:, None, :] * np.stack([np.cos(t), np.sin(t)], axis=-1)[None]
    c, s = np.cos(angle)[:, None], np.sin(angle)[:, None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.asarray(centres, dtype=float)[:, None, :] + np.stack([x, y], axis=-1)


def robot_to_world(pose: PoseEstimate, xy: np.ndarray) -> np.ndarray:
    """Points [n, 2] in the robot frame to the world frame."""
    c, s = np.cos(pose.yaw), np.sin(pose.yaw)
    rotation = np.array([[c, -s], [s, c]])
    return np.asarray(xy, dtype=float).reshape(-1, 2) @ rotation.T + (pose.x, pose.y)


def heading_vector(yaw: float, length: float = ARROW_LENGTH_M) -> np.ndarray:
    return length * np.array([[np.cos(yaw), np.sin(yaw)]])


def split_by_tag(xy: np.ndarray, tags: list[str]) -> list[tuple[np.ndarray, str]]:
    """Split a polyline into runs of segments with the same tag; segment j (points j, j+1) takes
    the tag of its end point j+1 (the mode that produced it)."""
    segment_tags = tags[1:]
    if not segment_tags:
        return []
    changes = [j for j in range(1, len(segment_tags)) if segment_tags[j] != segment_tags[j - 1]]
    starts = [0, *changes]
    ends = [*starts[1:], len(segment_tags)]
    return [(xy[s : e + 1], segment_tags[s]) for s, e in zip(starts, ends, strict=True)]


def mode_colour(mode: str) -> Colour:
    return MODE_COLOURS.get(str(mode).upper(), UNKNOWN_MODE_COLOUR)


def to_u8(image: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Linearly scale an image onto 0..255 (default: its finite min..max); uint8 passes through."""
    if image.dtype == np.uint8:
        return image
    a = np.asarray(image, dtype=np.float32)
    finite = a[np.isfinite(a)]
    if finite.size == 0:
        return np.zeros(a.shape, dtype=np.uint8)
    lo = float(finite.min()) if lo is None else lo
    hi = float(finite.max()) if hi is None else hi
    scale = U8_MAX / (hi - lo) if hi > lo else 0.0
    scaled = (np.nan_to_num(a, nan=lo, posinf=hi, neginf=lo) - lo) * scale
    return np.clip(scaled, 0.0, U8_MAX).astype(np.uint8)


def pool_columns(image: np.ndarray, max_columns: int) -> np.ndarray:
    """Max-pool columns by an integer factor so at most about `max_columns` remain (keeps peaks)."""
    factor = -(-image.shape[1] // max_columns)
    if factor <= 1:
        return image
    width = image.shape[1] // factor * factor
    return image[:, :width].reshape(image.shape[0], -1, factor).max(axis=2)


def polar_image(scan: PolarScan) -> np.ndarray:
    """The scan as uint8 [ray, bin]: dB, the top POLAR_DYNAMIC_RANGE_DB below the peak."""
    if scan.power is None:
        raise ValueError("log_polar_scan needs a power scan (this one holds beat signals)")
    db = pool_columns(scan.power_db(), POLAR_MAX_BINS)
    peak = float(np.max(db)) if db.size else 0.0
    return to_u8(db, peak - POLAR_DYNAMIC_RANGE_DB, peak)


def ppi_pixels(xy: np.ndarray, shape: tuple[int, ...], extent_m: float) -> np.ndarray:
    """Sensor-frame points [n, 2] (x forward, y left, m) to (column, row) image coordinates of a
    PPI image (frontend.ppi convention: row 0 is the far forward edge, column 0 the far left
    edge, sensor at the centre); `extent_m` is the half-width from the centre to an edge."""
    rows, cols = shape[0], shape[1]
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    u = cols / 2.0 - xy[:, 1] * cols / (2.0 * extent_m)
    v = rows / 2.0 - xy[:, 0] * rows / (2.0 * extent_m)
    return np.column_stack([u, v])


def xy_map_view(image: np.ndarray) -> np.ndarray:
    """A `frontend.phaser.XYMap` image (row = y ascending, column = x ascending) turned to the
    PPI orientation: forward (+x) up, left (+y) to the left."""
    return np.asarray(image).T[::-1, ::-1]


def xy_map_pixels(
    xy: np.ndarray, shape: tuple[int, ...], extent: tuple[float, float, float, float]
) -> np.ndarray:
    """Robot-frame points [n, 2] to (column, row) coordinates of `xy_map_view` of an XY map of
    `extent` (x_min, x_max, y_min, y_max); `shape` is the turned image's."""
    x_min, x_max, y_min, y_max = extent
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    u = (y_max - xy[:, 1]) * shape[1] / (y_max - y_min)
    v = (x_max - xy[:, 0]) * shape[0] / (x_max - x_min)
    return np.column_stack([u, v])


def surface_pixels(shift: tuple[float, float], shape: tuple[int, ...]) -> np.ndarray:
    """A shift (dx, dy) in cells to (column, row) coordinates of a centred correlation surface
    (`frontend.translation.centred_surface`: zero at the centre pixel, +dx up, +dy left)."""
    return np.array([[shape[1] / 2.0 - shift[1], shape[0] / 2.0 - shift[0]]])


def entity_name(name: str) -> str:
    """A sensor name made safe as one entity-path part."""
    return re.sub(r"[^A-Za-z0-9_-]", "_", str(name)) or "_"


@dataclass
class _Piecewise:
    """A growing point history logged in pieces of at most `PIECE_POINTS` points (see module doc).

    `continuous` histories are line strips: a new piece starts at the last point of the previous
    one so the line has no gap.
    """

    path: str
    continuous: bool
    xy: list[tuple[float, float]] = field(default_factory=list)
    tags: list[str] = field(default_factory=list)
    finished: int = 0

    def add(self, x: float, y: float, tag: str = "") -> list[tuple[str, np.ndarray, list[str]]]:
        """Append a point; return the (entity path, points, tags) batches to log now."""
        self.xy.append((float(x), float(y)))
        self.tags.append(tag)
        if len(self.xy) < PIECE_POINTS:
            return [(self.path, np.array(self.xy), list(self.tags))]
        piece = (f"{self.path}/{self.finished:05d}", np.array(self.xy), list(self.tags))
        self.finished += 1
        keep = 1 if self.continuous else 0
        self.xy, self.tags = self.xy[len(self.xy) - keep :], self.tags[len(self.tags) - keep :]
        return [piece, (self.path, np.array(self.xy).reshape(-1, 2), list(self.tags))]


# ---------------------------------------------------------------------------------------------
# Blueprint and the Rerun sink.


def default_blueprint() -> rrb.Blueprint:
    """World view large on the left; beside it the radar images (PPI with trees, polar scan,
    phaser map) above the last pair's correlations; time series and events below."""
    import rerun.blueprint as rrb

    images = rrb.Tabs(
        rrb.Spatial2DView(origin=RADAR_PPI, name="PPI + trees"),
        rrb.Spatial2DView(origin=RADAR_POLAR, name="polar scan"),
        rrb.Spatial2DView(origin=RADAR_PHASER, name="phaser map + trees"),
    )
    correlations = rrb.Horizontal(
        rrb.BarChartView(origin=CORRELATION_ROTATION, name="rotation correlation [deg]"),
        rrb.Spatial2DView(origin=CORRELATION_TRANSLATION, name="translation correlation"),
    )
    radar = rrb.Vertical(images, correlations, row_shares=[2.0, 1.0])
    # Seen from the root, so the y flip logged at `world` applies (see the module docstring).
    world = rrb.Spatial2DView(origin="/", contents=f"/{WORLD}/**", name="world (y up)")
    top = rrb.Horizontal(world, radar, column_shares=[2.0, 1.0])
    series = rrb.Horizontal(
        rrb.TimeSeriesView(origin=SERIES_POSITION_ERROR, name="position error [m]"),
        rrb.TimeSeriesView(origin=SERIES_YAW_ERROR, name="yaw error [deg]"),
        rrb.TimeSeriesView(origin=SERIES_NIS, name="NIS"),
        rrb.TimeSeriesView(origin=SERIES_HEALTH, name="sensor health"),
        rrb.TimeSeriesView(origin=SERIES_PSR, name="pair PSR"),
        rrb.TimeSeriesView(origin=SERIES_UPDATE_TIME, name="update time [s]"),
        rrb.TextLogView(origin=EVENTS, name="events"),
    )
    return rrb.Blueprint(
        rrb.Vertical(top, series, row_shares=[3.0, 1.0]), rrb.TimePanel(timeline=TIMELINE_SCAN)
    )


class RerunSink:
    """Logs to its own `rerun.RecordingStream`; attach an output with `save`, `spawn` or `serve`
    (or use `make_sink`). Call `close()` (or use it as a context manager) to finish the output."""

    def __init__(self, app_id: str, recording_name: str, image_every: int = 1) -> None:
        import rerun as rr

        if image_every < 1:
            raise ValueError(f"image_every must be at least 1, got {image_every}")
        self._rr = rr
        self.recording = rr.RecordingStream(app_id)
        self.recording.send_recording_name(recording_name)
        self._log(WORLD, rr.Transform3D(scale=WORLD_VIEW_SCALE), static=True)
        self.image_every = image_every
        self.url: str | None = None
        self._partial: Path | None = None
        self._final: Path | None = None
        self._styled: set[str] = set()
        self._estimate = _Piecewise(TRAJECTORY_ESTIMATE, continuous=True)
        self._ground_truth = _Piecewise(TRAJECTORY_GROUND_TRUTH, continuous=True)
        self._gnss = {
            True: _Piecewise(GNSS_ACCEPTED, continuous=False),
            False: _Piecewise(GNSS_REJECTED, continuous=False),
        }
        self._loops: list[np.ndarray] = []
        self._tracks: dict[str, _Piecewise] = {}

    # -- outputs ------------------------------------------------------------------------------

    def save(self, path: str | Path) -> None:
        """Write an .rrd file, no viewer; it is written under a temporary name and renamed to
        `path` on `close()` (not when the `with` block raised), so a crashed run never leaves a
        complete-looking file."""
        self._final = Path(path)
        self._partial = self._final.with_name(f".{self._final.name}.partial")
        self._final.parent.mkdir(parents=True, exist_ok=True)
        self.recording.save(self._partial, default_blueprint=default_blueprint())

    def spawn(self) -> None:
        """Start a Rerun viewer process and stream to it: the viewer that came with rerun-sdk
        (beside this Python, which need not be on PATH: a venv that is not activated), else the
        `rerun` on PATH. RuntimeError when there is none."""
        from rerun.sinks import spawn

        if sys.platform.startswith("linux") and not (
            os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
        ):
            raise RuntimeError("no display to open a viewer on (DISPLAY and WAYLAND_DISPLAY unset)")
        beside = Path(sys.executable).with_name("rerun")
        spawn(
            executable_path=str(beside) if beside.is_file() else None,
            default_blueprint=default_blueprint(),
            recording=self.recording,
        )

    def serve(self, grpc_port: int | None = None) -> str:
        """Serve the recording over gRPC (for a headless robot); return the URL to connect to."""
        self.url = self.recording.serve_grpc(
            grpc_port=grpc_port, default_blueprint=default_blueprint()
        )
        return self.url

    def close(self) -> None:
        """Flush, finish the output (the .rrd footer) and move a saved file to its final name."""
        self._finish(rename=True)

    def _finish(self, rename: bool) -> None:
        try:
            self.recording.flush(timeout_sec=math.inf if self._final else NETWORK_FLUSH_S)
        except RuntimeError as exc:
            print(f"rerun: the viewer did not take the last data ({exc})", file=sys.stderr)
        self.recording.disconnect()
        if rename and self._partial is not None and self._final is not None:
            self._partial.replace(self._final)
        self._partial = None

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        """Like `close()`, but a file whose run raised keeps its temporary name."""
        self._finish(rename=exc_type is None)

    # -- time ---------------------------------------------------------------------------------

    def set_time(self, scan: int, sensor_time: float, wall: float | None = None) -> None:
        """Set the `scan` and `sensor_time` timelines (and `wall`, UNIX seconds, for real data)."""
        self.recording.set_time(TIMELINE_SCAN, sequence=int(scan))
        self.recording.set_time(TIMELINE_SENSOR, duration=float(sensor_time))
        if wall is None and sensor_time > EPOCH_2000:
            wall = sensor_time
        if wall is not None:
            self.recording.set_time(TIMELINE_WALL, timestamp=float(wall))

    def wants_images(self, scan: int) -> bool:
        """Whether radar images (scan, PPI, phaser map, correlations) are logged for `scan`:
        every `image_every`-th scan, so a caller can skip making the others."""
        return int(scan) % self.image_every == 0

    # -- world --------------------------------------------------------------------------------

    def log_pose(self, pose: PoseEstimate, mode: str) -> None:
        """Current pose as an arrow with its 2-sigma position ellipse; the estimated trajectory,
        coloured per supervisor mode (GRAPH / EKF / DEAD_RECKONING)."""
        rr, colour = self._rr, mode_colour(mode)
        origin = np.array([[pose.x, pose.y]])
        arrow = rr.Arrows2D(vectors=heading_vector(pose.yaw), origins=origin, colors=[colour])
        self._log(VEHICLE, arrow)
        outline = ellipse_outlines(origin, np.asarray(pose.covariance)[None, :2, :2])
        self._log(VEHICLE_COVARIANCE, rr.LineStrips2D(outline, colors=[colour]))
        for path, xy, tags in self._estimate.add(pose.x, pose.y, str(mode).upper()):
            runs = split_by_tag(xy, tags)
            strips = [run for run, _ in runs]
            colours = [mode_colour(tag) for _, tag in runs]
            self._log(path, rr.LineStrips2D(strips, colors=colours, radii=LINE_RADIUS_M))

    def log_ground_truth(self, x: float, y: float, yaw: float) -> None:
        """True pose as an arrow and the true trajectory."""
        rr = self._rr
        arrow = rr.Arrows2D(
            vectors=heading_vector(yaw), origins=[[x, y]], colors=[GROUND_TRUTH_COLOUR]
        )
        self._log(GROUND_TRUTH_VEHICLE, arrow)
        for path, xy, _ in self._ground_truth.add(x, y):
            strip = rr.LineStrips2D([xy], colors=[GROUND_TRUTH_COLOUR], radii=LINE_RADIUS_M)
            self._log(path, strip)

    def log_track(self, name: str, x: float, y: float) -> None:
        """One more point of another estimator's trajectory, under `world/estimators/<name>`."""
        track = self._tracks.setdefault(
            name, _Piecewise(f"{ESTIMATORS}/{entity_name(name)}", continuous=True)
        )
        colour = TRACK_COLOURS.get(name)
        for path, xy, _ in track.add(x, y):
            colours = None if colour is None else [colour]
            self._log(path, self._rr.LineStrips2D([xy], colors=colours, radii=LINE_RADIUS_M))

    def log_gnss(self, east: float, north: float, accepted: bool) -> None:
        """A GNSS fix (local ENU, m); accepted and gated-out fixes in separate colours."""
        path_colour = GNSS_ACCEPTED_COLOUR if accepted else GNSS_REJECTED_COLOUR
        for path, xy, _ in self._gnss[bool(accepted)].add(east, north):
            points = self._rr.Points2D(xy, colors=[path_colour], radii=POINT_RADIUS_M)
            self._log(path, points)

    def log_tree_map(self, xy: np.ndarray, covariance: np.ndarray) -> None:
        """Map trees [m, 2] with their 2-sigma position ellipses from covariances [m, 2, 2]."""
        rr = self._rr
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        self._log(TREES, rr.Points2D(xy, colors=[TREE_COLOUR], radii=POINT_RADIUS_M))
        outlines = ellipse_outlines(xy, np.asarray(covariance).reshape(-1, 2, 2))
        self._log(TREE_COVARIANCE, rr.LineStrips2D(outlines, colors=[TREE_COLOUR]))

    def log_observations(
        self, pose: PoseEstimate, obs: LandmarkObservations, matched_xy: np.ndarray | None = None
    ) -> None:
        """The scan's tree observations placed in the world with `pose`, and association lines
        to `matched_xy` [n, 2] (world map positions aligned with `obs`; NaN rows = unmatched)."""
        rr = self._rr
        seen = robot_to_world(pose, obs.xy())
        points = rr.Points2D(seen, colors=[OBSERVATION_COLOUR], radii=POINT_RADIUS_M)
        self._log(OBSERVATIONS, points)
        lines = np.empty((0, 2, 2))
        if matched_xy is not None:
            matched = np.asarray(matched_xy, dtype=float).reshape(-1, 2)
            lines = np.stack([seen, matched], axis=1)
            lines = lines[np.all(np.isfinite(lines), axis=(1, 2))]
        self._log(ASSOCIATIONS, rr.LineStrips2D(lines, colors=[ASSOCIATION_COLOUR]))

    def log_loop_closure(self, a_xy: np.ndarray, b_xy: np.ndarray) -> None:
        """A loop closure between two world positions; all loops so far stay on screen."""
        segment = np.stack([np.ravel(a_xy)[:2], np.ravel(b_xy)[:2]]).astype(float)
        self._loops.append(segment)
        strips = self._rr.LineStrips2D(self._loops, colors=[LOOP_COLOUR], radii=LINE_RADIUS_M)
        self._log(LOOPS, strips)

    def log_event(self, text: str, level: str = "INFO") -> None:
        """A text event (fault windows, health transitions); level is a TextLog level name."""
        name = str(level).upper()
        if name not in TEXT_LOG_LEVELS:
            raise ValueError(f"unknown event level {level!r}: expected one of {TEXT_LOG_LEVELS}")
        self._log(EVENTS, self._rr.TextLog(text, level=name))

    # -- radar --------------------------------------------------------------------------------

    def log_polar_scan(self, scan: PolarScan) -> None:
        """The polar scan as a uint8 dB image [ray, bin] (bins max-pooled to POLAR_MAX_BINS)."""
        self._log(RADAR_POLAR, self._rr.Image(polar_image(scan)))

    def log_ppi(
        self, image: np.ndarray, extent_m: float, detections_xy: np.ndarray | None = None
    ) -> None:
        """Cartesian PPI [H, W] (frontend.ppi orientation, half-width `extent_m`) with detections
        [n, 2] (sensor frame, m) drawn on top in the image's pixel coordinates."""
        rr = self._rr
        self._log(RADAR_PPI_IMAGE, rr.Image(to_u8(np.asarray(image))))
        xy = np.empty((0, 2)) if detections_xy is None else np.asarray(detections_xy)
        pixels = ppi_pixels(xy, np.shape(image), extent_m)
        points = rr.Points2D(pixels, colors=[DETECTION_COLOUR], radii=DETECTION_RADIUS_PX)
        self._log(RADAR_PPI_DETECTIONS, points)

    def log_phaser_map(
        self,
        image: np.ndarray,
        extent: tuple[float, float, float, float],
        detections_xy: np.ndarray | None = None,
    ) -> None:
        """A phased-array XY map (`frontend.phaser.XYMap.image` over `extent` = x_min, x_max,
        y_min, y_max, robot frame), min-max scaled and turned forward-up like the PPI, with
        detections [n, 2] (robot frame, m) drawn on top in its pixel coordinates."""
        rr = self._rr
        view = xy_map_view(image)
        self._log(RADAR_PHASER_IMAGE, rr.Image(to_u8(np.ascontiguousarray(view))))
        xy = np.empty((0, 2)) if detections_xy is None else np.asarray(detections_xy)
        pixels = xy_map_pixels(xy, view.shape, extent)
        points = rr.Points2D(pixels, colors=[DETECTION_COLOUR], radii=DETECTION_RADIUS_PX)
        self._log(RADAR_PHASER_DETECTIONS, points)

    def log_correlation(
        self,
        rotation_curve: np.ndarray,
        translation_surface: np.ndarray,
        rotation_angles: np.ndarray | None = None,
        translation_peak: tuple[float, float] | None = None,
    ) -> None:
        """The rotation correlation as a bar chart over `rotation_angles` (degrees, if given),
        the translation correlation surface as an image (a centred one, see `surface_pixels`)
        and, if given, the estimated shift (dx, dy in surface cells) as a point on it."""
        rr = self._rr
        curve = np.asarray(rotation_curve, dtype=float).ravel()
        abscissa = None if rotation_angles is None else np.asarray(rotation_angles, dtype=float)
        self._log(CORRELATION_ROTATION, rr.BarChart(curve, abscissa=abscissa))
        surface = np.asarray(translation_surface)
        self._log(CORRELATION_TRANSLATION_IMAGE, rr.Image(to_u8(surface)))
        if translation_peak is not None:
            pixels = surface_pixels(translation_peak, surface.shape)
            peak = rr.Points2D(pixels, colors=[PEAK_COLOUR], radii=DETECTION_RADIUS_PX)
            self._log(CORRELATION_TRANSLATION_PEAK, peak)

    def log_pair_quality(self, rotation_psr: float, translation_psr: float) -> None:
        """Peak-to-sidelobe ratios of a pair's rotation and translation correlations (the pair is
        flagged invalid when the weaker falls below the front-end's minimum)."""
        self._scalar(f"{SERIES_PSR}/rotation", rotation_psr, "rotation PSR")
        self._scalar(f"{SERIES_PSR}/translation", translation_psr, "translation PSR")

    # -- time series --------------------------------------------------------------------------

    def log_errors(self, position_error: float, yaw_error: float) -> None:
        """Position (m) and yaw (rad, drawn in degrees) error against ground truth."""
        self._scalar(SERIES_POSITION_ERROR, position_error, "position error [m]")
        self._scalar(SERIES_YAW_ERROR, np.degrees(yaw_error), "yaw error [deg]")

    def log_nis(self, sensor: str, value: float) -> None:
        """Normalised innovation squared of one sensor's update."""
        self._scalar(f"{SERIES_NIS}/{entity_name(sensor)}", value, str(sensor))

    def log_health(self, sensor: str, state_code: int) -> None:
        """A sensor's health state as an integer code (drawn as steps)."""
        path = f"{SERIES_HEALTH}/{entity_name(sensor)}"
        self._scalar(path, int(state_code), str(sensor), step=True)

    def log_update_time(self, seconds: float) -> None:
        """Wall-clock time of one back-end update (s)."""
        self._scalar(SERIES_UPDATE_TIME, seconds, "update time [s]")

    # -- internals ----------------------------------------------------------------------------

    def _log(self, path: str, archetype: Any, static: bool = False) -> None:
        self.recording.log(path, archetype, static=static)

    def _scalar(self, path: str, value: float, name: str, step: bool = False) -> None:
        if path not in self._styled:
            mode = self._rr.components.InterpolationMode.StepAfter if step else None
            self._log(path, self._rr.SeriesLines(names=name, interpolation_mode=mode), static=True)
            self._styled.add(path)
        self._log(path, self._rr.Scalars(float(value)))


def make_sink(
    target: str | Path | None,
    app_id: str = "radarslam",
    recording_name: str = "radarslam",
    *,
    grpc_port: int | None = None,
    image_every: int = 1,
) -> Sink:
    """The sink for a `--rerun` option: None → NullSink; a path ending in .rrd → a file written
    without a viewer; "spawn" → a viewer process; "serve" → a gRPC server (URL printed to stderr
    and kept in `sink.url`). Anything else raises ValueError. Radar images are logged every
    `image_every` scans (see `RerunSink.wants_images`)."""
    if target is None:
        return NullSink()
    text = str(target)
    if text not in (SPAWN, SERVE) and not text.endswith(RRD_SUFFIX):
        raise ValueError(
            f"unknown rerun target {text!r}: expected a path ending in {RRD_SUFFIX}, "
            f"{SPAWN!r} or {SERVE!r}"
        )
    sink = RerunSink(app_id, recording_name, image_every)
    if text == SPAWN:
        sink.spawn()
    elif text == SERVE:
        print(f"rerun: connect a viewer to {sink.serve(grpc_port)}", file=sys.stderr)
    else:
        sink.save(text)
    return sink
