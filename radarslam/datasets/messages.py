"""ROS 2 message definitions of the project's bags and conversions between messages and records.

Standard messages carry the motion sensors (sensor_msgs/Imu, nav_msgs/Odometry,
sensor_msgs/NavSatFix). Two custom messages are embedded in every bag: radarslam_msgs/msg/PolarScan
and radarslam_msgs/msg/SceneTruth. The phased-array sweeps use the UC SmartFarm
radar_msgs/msg/RadarData.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from radarslam.errors import DatasetError
from radarslam.types import (
    FixStatus,
    FmcwParams,
    GnssFix,
    GroundTruthPose,
    GyroSample,
    OdometerSample,
    PhaserSweep,
    PolarScan,
    PowerEncoding,
    SceneTruth,
)

NS = 1_000_000_000

POLAR_SCAN = "radarslam_msgs/msg/PolarScan"
POLAR_SCAN_MSG = """\
# One revolution of a panoramic radar. header.stamp is the scan reference time (mean ray time).
std_msgs/Header header
float64[] azimuths          # rad, sensor frame, counter-clockwise from forward, one per ray
float64[] ray_times         # s, absolute time of each ray
float64 range_resolution    # m per bin
float64 range_offset        # m, range of bin 0
uint32 rows                 # rays
uint32 cols                 # bins (power) or samples (beat)
string encoding             # linear | db_u8 | beat
float64 db_min              # db_u8: value 0 maps to db_min, 255 to db_max
float64 db_max
float32[] power             # encoding linear: power [ray, bin] row-major, noise-floor units
uint8[] power_u8            # encoding db_u8
float32[] beat              # encoding beat: IF samples [ray, sample] row-major
float64 carrier_hz          # beat: chirp parameters
float64 bandwidth_hz
float64 ramp_s
float64 sample_rate_hz
float64 f_bias_hz
"""

SCENE_TRUTH = "radarslam_msgs/msg/SceneTruth"
SCENE_TRUTH_MSG = """\
# Simulation ground truth: point landmarks (world frame, m) and wall segments.
std_msgs/Header header
uint32[] ids
float64[] x
float64[] y
float64[] radius
string[] kinds
float64[] walls             # x0 y0 x1 y1 per wall, row-major
"""

RADAR_DATA = "radar_msgs/msg/RadarData"
RADAR_DATA_MSG = """\
std_msgs/Header header
# Dimensions
uint32 rows
uint32 cols
string dtype
# Radar data
float64[] data_real
float64[] data_imag
# Pan and tilt of the radar sensor in degrees
int32 pan_deg
int32 tilt_deg
# Robot pose
uint32 robot_pose_id
"""

# RadarData has no steering or range fields: sweeps follow the CN0566 convention of the UC SmartFarm
# system, rows = steering angles evenly spaced from -80 to +80 degrees, 0.3 m range bins.
PHASER_STEER_RANGE_DEG = (-80.0, 80.0)
PHASER_RANGE_RESOLUTION = 299_792_458.0 / (2 * 500e6)

IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"

TOPICS = {
    "/radar/polar": POLAR_SCAN,
    "/radar/phaser": RADAR_DATA,
    "/imu": IMU,
    "/wheel_odom": ODOMETRY,
    "/gnss/fix": NAVSATFIX,
    "/ground_truth/pose": ODOMETRY,
    "/ground_truth/landmarks": SCENE_TRUTH,
}
TOPIC_OF = {
    PolarScan: "/radar/polar",
    PhaserSweep: "/radar/phaser",
    GyroSample: "/imu",
    OdometerSample: "/wheel_odom",
    GnssFix: "/gnss/fix",
    GroundTruthPose: "/ground_truth/pose",
    SceneTruth: "/ground_truth/landmarks",
}


def typestore() -> Typestore:
    store = get_typestore(Stores.ROS2_HUMBLE)
    for text, name in (
        (POLAR_SCAN_MSG, POLAR_SCAN),
        (SCENE_TRUTH_MSG, SCENE_TRUTH),
        (RADAR_DATA_MSG, RADAR_DATA),
    ):
        store.register(get_types_from_msg(text, name))
    return store


def to_ns(t: float) -> int:
    return round(t * NS)


def from_stamp(stamp: Any) -> float:
    return (stamp.sec * NS + stamp.nanosec) / NS


class MessageFactory:
    """Builds typed messages from records with one typestore."""

    def __init__(self, store: Typestore):
        self.store = store
        self.types = store.types

    def header(self, t: float, frame: str) -> Any:
        ns = to_ns(t)
        stamp = self.types["builtin_interfaces/msg/Time"](sec=ns // NS, nanosec=ns % NS)
        return self.types["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def to_message(self, record: Any) -> tuple[str, Any]:
        """(msgtype, message) for a record."""
        builder: Any = {
            PolarScan: self._polar,
            PhaserSweep: self._phaser,
            GyroSample: self._imu,
            OdometerSample: self._wheel,
            GnssFix: self._fix,
            GroundTruthPose: self._truth_pose,
            SceneTruth: self._scene,
        }[type(record)]
        return builder(record)

    def _polar(self, s: PolarScan) -> tuple[str, Any]:
        empty_f = np.zeros(0, np.float32)
        data = s.power if s.power is not None else s.beat
        assert data is not None
        encoding = "beat" if s.beat is not None else s.encoding.value
        f = s.fmcw or FmcwParams(0.0, 0.0, 0.0, 0.0)
        msg = self.types[POLAR_SCAN](
            header=self.header(s.t, "radar"),
            azimuths=np.asarray(s.azimuths, np.float64),
            ray_times=np.asarray(s.ray_times, np.float64),
            range_resolution=float(s.range_resolution),
            range_offset=float(s.range_offset),
            rows=data.shape[0],
            cols=data.shape[1],
            encoding=encoding,
            db_min=float(s.db_range[0]),
            db_max=float(s.db_range[1]),
            power=data.ravel().astype(np.float32) if encoding == "linear" else empty_f,
            power_u8=data.ravel().astype(np.uint8)
            if encoding == "db_u8"
            else np.zeros(0, np.uint8),
            beat=data.ravel().astype(np.float32) if encoding == "beat" else empty_f,
            carrier_hz=f.carrier_hz,
            bandwidth_hz=f.bandwidth_hz,
            ramp_s=f.ramp_s,
            sample_rate_hz=f.sample_rate_hz,
            f_bias_hz=f.f_bias_hz,
        )
        return POLAR_SCAN, msg

    def _phaser(self, s: PhaserSweep) -> tuple[str, Any]:
        msg = self.types[RADAR_DATA](
            header=self.header(s.t, "phaser"),
            rows=s.data.shape[0],
            cols=s.data.shape[1],
            dtype="complex128",
            data_real=np.ascontiguousarray(s.data.real).ravel(),
            data_imag=np.ascontiguousarray(s.data.imag).ravel(),
            pan_deg=int(s.pan_deg),
            tilt_deg=int(s.tilt_deg),
            robot_pose_id=int(s.robot_pose_id),
        )
        return RADAR_DATA, msg

    def _vector3(self, x=0.0, y=0.0, z=0.0) -> Any:
        return self.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)

    def _quat_yaw(self, yaw: float) -> Any:
        return self.types["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        )

    def _imu(self, g: GyroSample) -> tuple[str, Any]:
        unknown = np.array([-1.0] + [0.0] * 8)
        msg = self.types[IMU](
            header=self.header(g.t, "imu"),
            orientation=self.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            orientation_covariance=unknown,
            angular_velocity=self._vector3(z=g.yaw_rate),
            angular_velocity_covariance=np.array([0.0] * 8 + [g.sigma**2]),
            linear_acceleration=self._vector3(),
            linear_acceleration_covariance=unknown.copy(),
        )
        return IMU, msg

    def _odometry(self, t, frame, x, y, yaw, vx, wz, pose_cov, twist_cov) -> Any:
        T = self.types
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0), orientation=self._quat_yaw(yaw)
        )
        twist = T["geometry_msgs/msg/Twist"](
            linear=self._vector3(x=vx), angular=self._vector3(z=wz)
        )
        return T[ODOMETRY](
            header=self.header(t, frame),
            child_frame_id="base_link",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=pose_cov),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=twist_cov),
        )

    def _wheel(self, o: OdometerSample) -> tuple[str, Any]:
        # pose.position.x carries the cumulative travelled distance, twist.linear.x the speed.
        twist_cov = np.zeros(36)
        twist_cov[0] = o.sigma**2
        return ODOMETRY, self._odometry(
            o.t, "odom_distance", o.distance, 0.0, 0.0, o.speed, 0.0, np.zeros(36), twist_cov
        )

    def _truth_pose(self, g: GroundTruthPose) -> tuple[str, Any]:
        return ODOMETRY, self._odometry(
            g.t, "world", g.x, g.y, g.yaw, g.v, g.yaw_rate, np.zeros(36), np.zeros(36)
        )

    def _fix(self, f: GnssFix) -> tuple[str, Any]:
        T = self.types
        status = T["sensor_msgs/msg/NavSatStatus"](status=int(f.status), service=1)
        msg = T[NAVSATFIX](
            header=self.header(f.t, "gnss"),
            status=status,
            latitude=f.latitude,
            longitude=f.longitude,
            altitude=f.altitude,
            position_covariance=np.array(f.covariance, dtype=np.float64),
            position_covariance_type=0 if f.status is FixStatus.NO_FIX else 2,
        )
        return NAVSATFIX, msg

    def _scene(self, s: SceneTruth) -> tuple[str, Any]:
        msg = self.types[SCENE_TRUTH](
            header=self.header(s.t, "world"),
            ids=np.asarray(s.landmark_ids, np.uint32),
            x=np.ascontiguousarray(s.landmark_xy[:, 0], np.float64),
            y=np.ascontiguousarray(s.landmark_xy[:, 1], np.float64),
            radius=np.asarray(s.landmark_radius, np.float64),
            kinds=list(s.landmark_kinds),
            walls=np.asarray(s.walls, np.float64).ravel(),
        )
        return SCENE_TRUTH, msg


# --- messages to records ---------------------------------------------------------------------


def polar_from_message(m: Any) -> PolarScan:
    shape = (int(m.rows), int(m.cols))
    common: dict[str, Any] = dict(
        t=from_stamp(m.header.stamp),
        azimuths=np.array(m.azimuths),
        ray_times=np.array(m.ray_times),
        range_resolution=float(m.range_resolution),
        range_offset=float(m.range_offset),
    )
    if m.encoding == "beat":
        fmcw = FmcwParams(m.carrier_hz, m.bandwidth_hz, m.ramp_s, m.sample_rate_hz, m.f_bias_hz)
        return PolarScan(**common, beat=np.array(m.beat).reshape(shape), fmcw=fmcw)
    if m.encoding == PowerEncoding.DB_U8.value:
        return PolarScan(
            **common,
            power=np.array(m.power_u8).reshape(shape),
            encoding=PowerEncoding.DB_U8,
            db_range=(float(m.db_min), float(m.db_max)),
        )
    if m.encoding == PowerEncoding.LINEAR.value:
        return PolarScan(**common, power=np.array(m.power).reshape(shape))
    raise ValueError(f"unknown PolarScan encoding '{m.encoding}'")


REAL_DTYPES = ("float64", "float32")
COMPLEX_DTYPES = ("complex128", "complex64")


def _radar_data_problem(m: Any, real: np.ndarray, imag: np.ndarray) -> str | None:
    rows, cols = int(m.rows), int(m.cols)
    known = REAL_DTYPES + COMPLEX_DTYPES
    if m.dtype not in known:
        return f"unknown dtype '{m.dtype}' (expected one of {', '.join(known)})"
    if rows * cols == 0 or real.size != rows * cols or imag.size != rows * cols:
        return (
            f"rows x cols = {rows} x {cols} = {rows * cols} values, but data_real has "
            f"{real.size} and data_imag {imag.size}"
        )
    if not (np.all(np.isfinite(real)) and np.all(np.isfinite(imag))):
        return "the sweep holds NaN or infinite values"
    return None


def phaser_from_message(m: Any, index: int | None = None) -> PhaserSweep:
    """A RadarData message as a sweep; a bad message raises DatasetError naming its `index`.

    `dtype` is the numpy name of the sender's matrix; real dtypes may leave data_imag empty.
    """
    real = np.asarray(m.data_real, dtype=np.float64)
    imag = np.asarray(m.data_imag, dtype=np.float64)
    if m.dtype in REAL_DTYPES and imag.size == 0:
        imag = np.zeros_like(real)
    problem = _radar_data_problem(m, real, imag)
    if problem is not None:
        where = "RadarData message" if index is None else f"RadarData message {index}"
        raise DatasetError(f"{where}: {problem}")
    shape = (int(m.rows), int(m.cols))
    data = real.reshape(shape) + 1j * imag.reshape(shape)
    steering = np.linspace(*PHASER_STEER_RANGE_DEG, shape[0])
    return PhaserSweep(
        from_stamp(m.header.stamp),
        data,
        steering,
        int(m.pan_deg),
        int(m.tilt_deg),
        int(m.robot_pose_id),
        PHASER_RANGE_RESOLUTION,
    )


def _yaw(q: Any) -> float:
    return 2.0 * math.atan2(q.z, q.w)


def gyro_from_message(m: Any) -> GyroSample:
    return GyroSample(
        from_stamp(m.header.stamp),
        float(m.angular_velocity.z),
        math.sqrt(max(m.angular_velocity_covariance[8], 0.0)),
    )


def odometry_from_message(m: Any, truth: bool) -> OdometerSample | GroundTruthPose:
    t = from_stamp(m.header.stamp)
    pos, tw = m.pose.pose.position, m.twist.twist
    if truth:
        yaw = math.remainder(_yaw(m.pose.pose.orientation), 2 * math.pi)
        return GroundTruthPose(
            t, float(pos.x), float(pos.y), yaw, float(tw.linear.x), float(tw.angular.z)
        )
    return OdometerSample(
        t, float(pos.x), float(tw.linear.x), math.sqrt(max(m.twist.covariance[0], 0.0))
    )


def fix_from_message(m: Any) -> GnssFix:
    return GnssFix(
        from_stamp(m.header.stamp),
        float(m.latitude),
        float(m.longitude),
        float(m.altitude),
        FixStatus(int(m.status.status)),
        tuple(float(c) for c in m.position_covariance),
    )


def scene_from_message(m: Any) -> SceneTruth:
    return SceneTruth(
        np.array(m.ids),
        np.column_stack([m.x, m.y]).reshape(-1, 2),
        np.array(m.radius),
        list(m.kinds),
        np.array(m.walls).reshape(-1, 4),
        from_stamp(m.header.stamp),
    )
