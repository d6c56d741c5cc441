"""The SLAM back-end: radar-scan keyframes in a factor graph with gyro, odometer, GNSS and trees.

`RadarSlam` is a pure core (no I/O): the pipeline feeds it time-ordered sensor samples and, per
radar scan, the front-end's relative pose and tree observations. A keyframe is added to the graph
once the sensor streams have passed its time by `late_buffer_s`, so samples that arrive a little
late still land in the right interval; older ones are dropped and counted.

With GNSS, the graph lives in the local ENU frame. Its first pose is anchored once the GNSS track
is long enough to fix the heading: until then keyframes are dead-reckoned and held back, then the
held trajectory is fitted to its fixes (a planar rigid transform) and everything enters the graph.
Without GNSS the first pose is the origin.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from backend.association import AssociationParams, DataAssociator, LandmarkMap
from backend.graph import Kernel, Mode, PoseGraph
from backend.preintegration import SampleGapError, StreamBuffer, distance_between, integrate_yaw
from radarslam.types import (
    GyroSample,
    LandmarkObservations,
    OdometerSample,
    PoseEstimate,
    RelativePose,
    wrap_angle,
)

GYRO_BIAS_SIGMA = 1e-3  # rad/s: the graph estimates no bias, so its yaw factors allow for one
ODOMETER_SCALE_SIGMA = 0.02  # relative distance error (scale error and mild slip)
STILL_DISTANCE = 0.05  # m between keyframes below which the vehicle counts as standing
STILL_SIGMA = 0.02  # m: how still "standing" is
WEAK_MOTION_SIGMAS = (2.0, 1.0, 0.5)  # keeps the graph connected when no sensor links two scans
FIRST_POSE_SIGMAS = (1e-3, 1e-3, 1e-3)
BATCH_POSE_VARIANCES = (0.25, 0.25, 0.01)  # pose uncertainty assumed for association in batch
MAX_HELD_KEYFRAMES = 300  # keyframes waiting for a GNSS anchor before giving up on GNSS
MIN_ANCHOR_FIXES = 5
SHIFT_ERROR = 0.1  # relative error of moving a fix to its keyframe's time along the heading
LANDMARK_RADIUS = 60.0  # m: the trees near the vehicle take part in the association


@dataclass(frozen=True)
class GnssPosition:
    """A fix in the local ENU frame with its 2x2 covariance over (east, north)."""

    t: float
    east: float
    north: float
    covariance: np.ndarray


@dataclass(frozen=True)
class BackendParams:
    use_radar: bool = True
    use_landmarks: bool = True
    use_gyro: bool = True
    use_odometer: bool = True
    use_gnss: bool = True
    mode: Mode = Mode.ONLINE
    odometry_kernel: Kernel = Kernel.HUBER
    gnss_kernel: Kernel = Kernel.CAUCHY
    landmark_kernel: Kernel = Kernel.CAUCHY
    gnss_lever_arm: tuple[float, float] = (0.0, 0.0)
    late_buffer_s: float = 0.3
    anchor_min_spread: float = 10.0
    landmark_sigma: float = 0.15
    association: AssociationParams = field(default_factory=AssociationParams)


@dataclass
class Keyframe:
    index: int
    t: float
    radar: RelativePose | None  # from the previous keyframe
    trees: LandmarkObservations | None
    motion: np.ndarray = field(default_factory=lambda: np.zeros(3))  # best (dx, dy, dyaw) guess
    fixes: list[GnssPosition] = field(default_factory=list)


@dataclass
class Counters:
    keyframes: int = 0
    radar_invalid: int = 0
    weak_links: int = 0
    sensor_gaps: int = 0
    gnss_used: int = 0
    gnss_unanchored: int = 0
    landmark_factors: int = 0
    landmarks: int = 0


class RadarSlam:
    def __init__(self, params: BackendParams):
        self.p = params
        self.graph = PoseGraph(params.mode)
        self.gyro: StreamBuffer[GyroSample] = StreamBuffer(params.late_buffer_s)
        self.odometer: StreamBuffer[OdometerSample] = StreamBuffer(params.late_buffer_s)
        self.associator = DataAssociator(params.association)
        self.counters = Counters()
        self.now = -math.inf
        self._pending: deque[Keyframe] = deque()
        self._held: list[Keyframe] = []  # waiting for the GNSS anchor
        self._anchored = not params.use_gnss
        self._local: dict[int, np.ndarray] = {}  # dead-reckoned poses while unanchored
        self._fixes: deque[GnssPosition] = deque()
        self._last: Keyframe | None = None
        self._recent: deque[Keyframe] = deque(maxlen=params.association.confirm_window + 1)
        self._landmark_sightings: dict[int, int] = {}
        self._landmark_xy: dict[int, np.ndarray] = {}
        self.associations: list[tuple[int, int, int]] = []  # (keyframe, observation, landmark)
        self.observed: dict[int, LandmarkObservations] = {}  # trees of keyframes in the graph
        self.estimates: list[PoseEstimate] = []  # the online output, one per keyframe

    # --- input ---------------------------------------------------------------------------------

    def add_gyro(self, sample: GyroSample) -> None:
        self.gyro.push(sample)
        self.now = max(self.now, sample.t)

    def add_odometer(self, sample: OdometerSample) -> None:
        self.odometer.push(sample)
        self.now = max(self.now, sample.t)

    def add_gnss(self, fix: GnssPosition) -> None:
        self._fixes.append(fix)
        self.now = max(self.now, fix.t)

    def add_scan(
        self, t: float, radar: RelativePose | None, trees: LandmarkObservations | None
    ) -> list[PoseEstimate]:
        """A radar scan at time t becomes a keyframe; returns the poses finalised so far."""
        index = self.counters.keyframes
        self.counters.keyframes += 1
        self._pending.append(Keyframe(index, t, radar, trees))
        self.now = max(self.now, t)
        return self.advance()

    def advance(self, now: float | None = None) -> list[PoseEstimate]:
        """Finalise the keyframes the sensor streams have passed by `late_buffer_s`."""
        now = self.now if now is None else now
        out: list[PoseEstimate] = []
        while self._pending and self._pending[0].t + self.p.late_buffer_s <= now:
            out += self._finalise(self._pending.popleft())
        return out

    def finish(self) -> list[PoseEstimate]:
        out = self.advance(math.inf)
        if self._held:
            out += self._anchor(force=True)
        return out

    # --- keyframes -----------------------------------------------------------------------------

    def _finalise(self, kf: Keyframe) -> list[PoseEstimate]:
        self._attach_fixes(kf)
        prev, self._last = self._last, kf
        if prev is not None:
            kf.motion = self._motion(prev, kf)
        if not self._anchored:
            self._local[kf.index] = self._dead_reckoned(prev, kf)
            self._held.append(kf)
            return self._anchor()
        return [self._commit(prev, kf, self._predicted(prev, kf))]

    def _commit(self, prev: Keyframe | None, kf: Keyframe, guess: np.ndarray) -> PoseEstimate:
        self.graph.insert_pose(kf.index, tuple(guess))
        if prev is None:
            self.graph.add_prior(kf.index, tuple(guess), FIRST_POSE_SIGMAS)
        else:
            self._add_motion_factors(prev, kf)
        self._add_gnss_factors(kf, float(guess[2]))
        if self.p.use_landmarks and kf.trees is not None and len(kf.trees):
            self._add_trees(kf, guess, self._predicted_covariance(kf))
        self._recent.append(kf)
        self.graph.update()
        return self._estimate(kf, guess)

    def _estimate(self, kf: Keyframe, guess: np.ndarray) -> PoseEstimate:
        """Online: the iSAM2 estimate and marginal. Batch: the guess (solved at the end)."""
        if self.p.mode is Mode.ONLINE:
            pose = np.array(self.graph.estimate_pose(kf.index))
            cov = self.graph.marginal_covariance(kf.index)
        else:
            pose, cov = guess, np.full((3, 3), np.nan)
        est = PoseEstimate(kf.t, float(pose[0]), float(pose[1]), float(pose[2]), cov)
        self.estimates.append(est)
        return est

    def _predicted(self, prev: Keyframe | None, kf: Keyframe) -> np.ndarray:
        if prev is None or not self.estimates:
            return np.zeros(3)
        last = self.estimates[-1]
        return compose(np.array([last.x, last.y, last.yaw]), kf.motion)

    def _dead_reckoned(self, prev: Keyframe | None, kf: Keyframe) -> np.ndarray:
        return np.zeros(3) if prev is None else compose(self._local[prev.index], kf.motion)

    # --- motion factors ------------------------------------------------------------------------

    def _motion(self, prev: Keyframe, kf: Keyframe) -> np.ndarray:
        """Best guess of the motion prev -> kf: radar, else gyro and odometer, else standing."""
        radar = kf.radar
        if radar is not None and radar.valid and self.p.use_radar:
            return np.array([radar.dx, radar.dy, radar.dyaw])
        dyaw = self._yaw_increment(prev, kf)
        distance = self._distance(prev, kf)
        turn = dyaw[0] if dyaw is not None else 0.0
        if distance is None:
            return np.array([0.0, 0.0, turn])
        return np.array([distance[0] * math.cos(turn / 2), distance[0] * math.sin(turn / 2), turn])

    def _add_motion_factors(self, prev: Keyframe, kf: Keyframe) -> None:
        i, j = prev.index, kf.index
        links = 0
        radar = kf.radar
        if self.p.use_radar and radar is not None:
            if radar.valid:
                delta = (radar.dx, radar.dy, radar.dyaw)
                self.graph.add_odometry(i, j, delta, radar.covariance, self.p.odometry_kernel)
                links += 1
            else:
                self.counters.radar_invalid += 1
        dyaw = self._yaw_increment(prev, kf) if self.p.use_gyro else None
        if dyaw is not None:
            self.graph.add_gyro(i, j, dyaw[0], dyaw[1])
        distance = self._distance(prev, kf) if self.p.use_odometer else None
        if distance is not None:
            links += self._add_distance(i, j, distance, dyaw[0] if dyaw is not None else 0.0)
        if links == 0:  # only a yaw (or nothing) ties j to i: keep the graph well posed
            cov = np.diag(np.square(WEAK_MOTION_SIGMAS))
            self.graph.add_odometry(i, j, tuple(kf.motion), cov, Kernel.NONE)
            self.counters.weak_links += 1

    def _add_distance(self, i: int, j: int, distance: tuple[float, float], dyaw: float) -> int:
        d, var = distance
        if d < STILL_DISTANCE:  # a range factor is singular at zero: pin the position instead
            cov = np.diag([STILL_SIGMA**2, STILL_SIGMA**2, 1e6])
            self.graph.add_odometry(i, j, (0.0, 0.0, 0.0), cov, Kernel.NONE)
        else:
            self.graph.add_odometer_distance(i, j, d, var, dyaw, self.p.odometry_kernel)
        return 1

    def _yaw_increment(self, prev: Keyframe, kf: Keyframe) -> tuple[float, float] | None:
        samples = self.gyro.window(prev.t, kf.t)
        if len(samples) < 2:
            return None
        try:
            dyaw, var = integrate_yaw(samples, prev.t, kf.t)
        except SampleGapError:
            self.counters.sensor_gaps += 1
            return None
        return dyaw, var + (GYRO_BIAS_SIGMA * (kf.t - prev.t)) ** 2

    def _distance(self, prev: Keyframe, kf: Keyframe) -> tuple[float, float] | None:
        samples = self.odometer.window(prev.t, kf.t)
        if len(samples) < 2:
            return None
        try:
            return distance_between(samples, prev.t, kf.t, ODOMETER_SCALE_SIGMA)
        except SampleGapError:
            self.counters.sensor_gaps += 1
            return None

    # --- GNSS ----------------------------------------------------------------------------------

    def _attach_fixes(self, kf: Keyframe) -> None:
        """Fixes nearer to this keyframe's time than to the next one's belong to it."""
        half = self._half_interval(kf)
        while self._fixes and self._fixes[0].t <= kf.t + half:
            fix = self._fixes.popleft()
            if self.p.use_gnss and fix.t >= kf.t - half:
                kf.fixes.append(fix)

    def _half_interval(self, kf: Keyframe) -> float:
        if self._pending:
            return 0.5 * (self._pending[0].t - kf.t)
        return self.p.late_buffer_s

    def _add_gnss_factors(self, kf: Keyframe, heading: float) -> None:
        """Each fix, moved to the keyframe's time along the vehicle's heading."""
        speed = self._speed(kf)
        for fix in kf.fixes:
            shift = speed * (kf.t - fix.t)
            east_north = (
                fix.east + shift * math.cos(heading),
                fix.north + shift * math.sin(heading),
            )
            cov = fix.covariance + np.eye(2) * (SHIFT_ERROR * shift) ** 2
            self.graph.add_gnss(
                kf.index, east_north, cov, self.p.gnss_lever_arm, self.p.gnss_kernel
            )
            self.counters.gnss_used += 1

    def _speed(self, kf: Keyframe) -> float:
        window = self.odometer.window(kf.t, kf.t)
        if window:
            return float(np.mean([s.speed for s in window]))
        return 0.0

    def _anchor(self, force: bool = False) -> list[PoseEstimate]:
        """Fit the held dead-reckoned keyframes to their fixes, then commit them all."""
        pairs = [(self._local[k.index], f) for k in self._held for f in k.fixes]
        fit = anchor_transform(pairs, self.p.anchor_min_spread)
        if fit is None and not force and len(self._held) < MAX_HELD_KEYFRAMES:
            return []
        if fit is None:  # no usable GNSS track: carry on in the local frame, without GNSS
            fit = np.zeros(3)
            self.counters.gnss_unanchored += sum(len(k.fixes) for k in self._held)
            self.p = _without_gnss(self.p)
            for k in self._held:
                k.fixes = []
        held, self._held, self._anchored = self._held, [], True
        out, prev = [], None
        for kf in held:
            out.append(self._commit(prev, kf, compose(fit, self._local.pop(kf.index))))
            prev = kf
        return out

    # --- trees ---------------------------------------------------------------------------------

    def _add_trees(self, kf: Keyframe, guess: np.ndarray, pose_cov: np.ndarray) -> None:
        assert kf.trees is not None
        nearby = self._landmark_map(guess)
        result = self.associator.associate(kf.index, guess, pose_cov, nearby, kf.trees)
        for obs, landmark in result.matches:
            self._add_tree_factor(kf, obs, landmark)
        for new in result.new_landmarks:
            landmark = self.counters.landmarks
            self.counters.landmarks += 1
            self.graph.insert_landmark(landmark, new.xy)
            self._landmark_xy[landmark] = np.asarray(new.xy, dtype=float)
            for keyframe, obs in new.sightings:
                self._add_tree_factor(self._keyframe(keyframe, kf), obs, landmark)

    def _keyframe(self, index: int, current: Keyframe) -> Keyframe:
        if index == current.index:
            return current
        return next(k for k in self._recent if k.index == index)

    def _add_tree_factor(self, kf: Keyframe, obs: int, landmark: int) -> None:
        assert kf.trees is not None
        t = kf.trees
        self.graph.add_landmark(
            kf.index, landmark, float(t.bearing[obs]), float(t.range[obs]), t.covariance[obs],
            self.p.landmark_kernel,
        )  # fmt: skip
        self._landmark_sightings[landmark] = self._landmark_sightings.get(landmark, 0) + 1
        self.associations.append((kf.index, obs, landmark))
        self.observed[kf.index] = t
        self.counters.landmark_factors += 1

    def _predicted_covariance(self, kf: Keyframe) -> np.ndarray:
        """The last keyframe's marginal plus this step's motion noise (online); a fixed guess
        in batch mode, where no marginal is computed while the graph grows."""
        last = self.estimates[-1].covariance if self.estimates else np.full((3, 3), np.nan)
        if not np.all(np.isfinite(last)):
            last = np.diag(BATCH_POSE_VARIANCES)
        radar = kf.radar
        if radar is not None and radar.valid:
            return last + radar.covariance
        return last + np.diag(np.square(WEAK_MOTION_SIGMAS))

    def _landmark_map(self, guess: np.ndarray) -> LandmarkMap:
        """Trees within LANDMARK_RADIUS of the vehicle, at their current estimates."""
        ids = [
            j
            for j, xy in self._landmark_xy.items()
            if np.hypot(*(xy - guess[:2])) < LANDMARK_RADIUS
        ]
        if not ids:
            return LandmarkMap.empty()
        if self.p.mode is Mode.ONLINE:
            for j in ids:
                if self.graph.has_landmark(j):
                    self._landmark_xy[j] = self.graph.estimate_landmark(j)
        xy = np.array([self._landmark_xy[j] for j in ids])
        n = np.array([self._landmark_sightings.get(j, 1) for j in ids])
        sigma = self.p.landmark_sigma / np.sqrt(np.minimum(n, 10))
        return LandmarkMap(np.array(ids), xy, sigma[:, None, None] ** 2 * np.eye(2)[None])

    # --- results -------------------------------------------------------------------------------

    def smoothed(self) -> tuple[np.ndarray, np.ndarray]:
        """Times [n] and final estimates [n, 3] of every keyframe (batch: solves now)."""
        return np.array([e.t for e in self.estimates]), self.graph.all_poses()

    def landmark_covariances(self, ids: np.ndarray) -> np.ndarray:
        """[m, 2, 2] marginal covariances of the landmarks `ids` (world frame)."""
        return np.array([self.graph.landmark_covariance(int(j)) for j in ids]).reshape(-1, 2, 2)

    def landmark_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmark ids [m], positions [m, 2] and sighting counts [m]."""
        landmarks = self.graph.all_landmarks()
        ids = np.array(sorted(landmarks), dtype=int)
        xy = np.array([landmarks[j] for j in ids]).reshape(-1, 2)
        counts = np.array([self._landmark_sightings.get(j, 0) for j in ids], dtype=int)
        return ids, xy, counts


def compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array(
        [
            pose[0] + c * delta[0] - s * delta[1],
            pose[1] + s * delta[0] + c * delta[1],
            float(wrap_angle(pose[2] + delta[2])),
        ]
    )


def anchor_transform(
    pairs: list[tuple[np.ndarray, GnssPosition]], min_spread: float
) -> np.ndarray | None:
    """The planar rigid transform (x, y, yaw) taking local poses onto their GNSS fixes.

    None until the fixes span `min_spread` metres (the heading is not observable before).
    """
    if len(pairs) < MIN_ANCHOR_FIXES:
        return None
    local = np.array([p[:2] for p, _ in pairs])
    enu = np.array([[f.east, f.north] for _, f in pairs])
    if np.ptp(local, axis=0).max() < min_spread or np.ptp(enu, axis=0).max() < min_spread:
        return None
    lm, em = local.mean(axis=0), enu.mean(axis=0)
    h = (local - lm).T @ (enu - em)
    theta = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(theta), math.sin(theta)
    offset = em - np.array([[c, -s], [s, c]]) @ lm
    return np.array([offset[0], offset[1], theta])


def _without_gnss(p: BackendParams) -> BackendParams:
    from dataclasses import replace

    return replace(p, use_gnss=False)
