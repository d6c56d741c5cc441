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
from dataclasses import dataclass, field, replace

import numpy as np

from backend.association import AssociationParams, DataAssociator, LandmarkMap
from backend.graph import Kernel, Mode, PoseGraph, along_arc, chord_length
from backend.gyro_bias import BiasCheck, GyroBiasParams, GyroBiasTracker
from backend.preintegration import (
    SampleGapError,
    StreamBuffer,
    distance_between,
    integrate_yaw,
    still_intervals,
    wheel_path,
)
from radarslam.types import (
    GnssPosition,
    GyroSample,
    LandmarkObservations,
    OdometerSample,
    PoseEstimate,
    RelativePose,
    between,
    compose,
    frame_rotation,
    wrap_angle,
)

ODOMETER_SCALE_SIGMA = 0.02  # relative distance error (scale error and mild slip)
STILL_DISTANCE = 0.05  # m between keyframes below which the vehicle counts as standing
STILL_SIGMA = 0.02  # m: how still "standing" is
STILL_MIN_S = 2.0  # s: the shortest standstill whose gyro yaw updates the bias
WHEEL_FREE_YAW_VAR = 1e6  # rad^2: a standing factor leaves the heading to the other sensors
LATERAL_SLIP = 0.05  # sideways slip per metre driven, for wheel-only motion
LATERAL_SIGMA = 0.02  # m
# Constant velocity, when no sensor links two scans: loose, but not so loose that the solve is
# ill-conditioned next to the radar's mm-level factors.
WEAK_MOTION_SIGMAS = (0.5, 0.5, 0.2)
FIRST_POSE_SIGMAS = (1e-3, 1e-3, 1e-3)
# The anchor fit only seeds the frame, loosely; but a yaw sigma of 1 rad under the stiff relative
# yaw of a 4 Hz radar and gyro (2e-4 rad per keyframe) made iSAM2's Cholesky call the system
# indeterminate. 0.3 rad is still several times the heading error of a fit over the held fixes.
ANCHORED_POSE_SIGMAS = (10.0, 10.0, 0.3)
BATCH_POSE_VARIANCES = (0.25, 0.25, 0.01)  # pose uncertainty assumed for association in batch
MAX_HELD_KEYFRAMES = 300  # keyframes waiting for a GNSS anchor before giving up on GNSS
MIN_ANCHOR_FIXES = 5
RANSAC_TRIALS = 100
SHIFT_ERROR = 0.1  # relative error of moving a fix to its keyframe's time along the arc
RESEED_INFLATION = 4.0
GNSS_GATE = 13.8  # chi-square, 2 dof, p = 0.999
GYRO_AGREEMENT_GATE = 3.84  # chi-square, 1 dof, p = 0.95: a pair's radar and gyro yaw agree
MAX_FIX_AGE = 1.5  # s: older fixes are not attached to a keyframe
GNSS_RELOCK_S = 20.0  # s of fixes failing the gate after which they are taken (robustly)
NOMINAL_GNSS_FIXES = 30  # recent fixes that tell the receiver's usual covariance
TRUSTED_COV_RATIO = 4.0  # the anchor uses fixes with at most this much inflated covariance
ANCHOR_RESIDUAL_SIGMA = 1.0  # m: dead reckoning error allowed in the anchor fit's gate
LANDMARK_RADIUS = 60.0  # m: the trees near the vehicle take part in the association
LOOP_GATE = 16.27  # chi-square, 3 dof, p = 0.999: a loop against the predicted relative pose
LOOP_ITERATIONS = 5
# The radar's PSR-based covariances are optimistic: the gate doubles the pose sigmas. On a 5-minute
# simulated orchard, radar only, that let 4 of 5 verified loops in (all right; ATE 11.4 -> 6.2 m),
# 1x only 1, and 16x a wrong one too.
LOOP_GATE_INFLATION = 4.0
# The pipeline's post-processing of the radar pairs (radarslam.slam.PairSmoother: median filter
# and quadratic predictor on the yaw) replaces a yaw that departs from its neighbours' trend by
# 0.05 rad. At the corners of a headland turn (0.44 rad per K2Pi scan) that trend is wrong: a yaw
# measured to 1 mrad became 70 mrad off, 10-80 sigma of the front-end's covariance. Where the
# post-processing moved a pair's yaw by more than TRUSTED_MOVE_SIGMAS of its own sigma, the gyro
# over the same interval decides between the two pairs; where it moved the distance by more than
# that many sigmas of the odometer and the pair, the odometer does. The whole pair goes back, not
# only its yaw: at a K2Pi street corner the filter took a 3.3 m step measured to 5 mm to 7.7 m,
# and the graph followed it over the wheels (its track jumped 4.3 m there and kept the jump).
# RAW_PAIRS_KEPT front-end pairs are kept for this (the post-processing lag is 4 pairs).
TRUSTED_MOVE_SIGMAS = 3.0
RAW_PAIRS_KEPT = 64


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
    # Bias steps are followed by `gyro_bias`; a robust gyro kernel would discount the gyro exactly
    # when the radar is wrong (U-turns): radar+gyro+odometer ATE 1.4 m plain, 4.3 m Huber.
    gyro_kernel: Kernel = Kernel.NONE
    loop_kernel: Kernel = Kernel.CAUCHY
    track_gyro_bias: bool = True
    gyro_bias: GyroBiasParams = field(default_factory=GyroBiasParams)
    gnss_lever_arm: tuple[float, float] = (0.0, 0.0)
    late_buffer_s: float = 0.3
    anchor_min_spread: float = 10.0
    landmark_sigma: float = 0.15
    max_trees: int = 10  # nearest matched trees per keyframe in the graph (iSAM2 cost grows fast)
    max_observations: int = 20  # nearest observed trees per keyframe that are associated
    association: AssociationParams = field(default_factory=AssociationParams)


@dataclass
class Keyframe:
    index: int
    t: float
    radar: RelativePose | None  # from the previous keyframe
    trees: LandmarkObservations | None
    motion: np.ndarray = field(default_factory=lambda: np.zeros(3))  # best (dx, dy, dyaw) guess
    fixes: list[GnssPosition] = field(default_factory=list)


@dataclass(frozen=True)
class LoopConstraint:
    """A verified place match: pose j in the frame of the older keyframe i."""

    i: int
    j: int
    delta: tuple[float, float, float]  # (dx, dy, dyaw)
    covariance: np.ndarray  # 3x3 over (dx, dy, dyaw) in the frame of i


@dataclass
class Counters:
    keyframes: int = 0
    radar_invalid: int = 0
    weak_links: int = 0
    sensor_gaps: int = 0
    gnss_used: int = 0
    gnss_unanchored: int = 0
    gnss_late: int = 0
    gnss_rejected: int = 0
    landmark_factors: int = 0
    landmarks: int = 0
    gyro_bias_steps: int = 0
    loop_closures: int = 0
    loops_rejected: int = 0  # verified matches the predicted relative pose contradicts
    radar_pairs_restored: int = 0  # front-end pairs the gyro or odometer preferred (_refereed_pair)
    gyro_still_updates: int = 0  # standstills whose gyro yaw updated the bias


class RadarSlam:
    def __init__(self, params: BackendParams):
        self.p = params
        self.graph = PoseGraph(params.mode)
        self.gyro: StreamBuffer[GyroSample] = StreamBuffer(params.late_buffer_s)
        self.odometer: StreamBuffer[OdometerSample] = StreamBuffer(params.late_buffer_s)
        self.associator = DataAssociator(params.association)
        self.gyro_bias = GyroBiasTracker(params.gyro_bias)
        self.counters = Counters()
        self.now = -math.inf
        self._pending: deque[Keyframe] = deque()
        self._reseed: PoseEstimate | None = None
        self._times: dict[int, float] = {}  # keyframe times by index
        self._held: list[Keyframe] = []  # waiting for the GNSS anchor
        self._anchored = not params.use_gnss
        self._local: dict[int, np.ndarray] = {}  # dead-reckoned poses while unanchored
        self._fixes: deque[GnssPosition] = deque()
        self._gnss_covs: deque[np.ndarray] = deque(maxlen=NOMINAL_GNSS_FIXES)
        self._rejecting_since: float | None = None  # the first fix of a run the gate failed
        self._raw_pairs: dict[tuple[float, float], RelativePose] = {}  # as the front-end made them
        self._last: Keyframe | None = None
        self._recent: deque[Keyframe] = deque(maxlen=params.association.confirm_window + 1)
        # By landmark id (ids count up from 0): sightings, and the position as last refreshed
        # for the association.
        self._landmark_sightings = np.zeros(0, dtype=int)
        self._landmark_xy = np.zeros((0, 2))
        self.associations: list[tuple[int, int, int]] = []  # (keyframe, observation, landmark)
        self._loops: list[LoopConstraint] = []  # waiting for their newer keyframe
        self.loops: list[LoopConstraint] = []  # in the graph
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
        self._gnss_covs.append(fix.covariance)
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

    def observe_pair(self, radar: RelativePose) -> BiasCheck | None:
        """A radar pair as it arrives (ahead of the keyframes): checks the gyro bias against it,
        and is kept for `_refereed_pair`."""
        if radar.valid:
            self._raw_pairs[(radar.t0, radar.t1)] = radar
            while len(self._raw_pairs) > RAW_PAIRS_KEPT:
                del self._raw_pairs[next(iter(self._raw_pairs))]
        if not (self.p.track_gyro_bias and self.p.use_gyro and self.p.use_radar and radar.valid):
            return None
        samples = self.gyro.window(radar.t0, radar.t1)
        if len(samples) < 2 or samples[-1].t < radar.t1:
            return None
        try:
            gyro = integrate_yaw(samples, radar.t0, radar.t1)
        except SampleGapError:
            return None
        check = self.gyro_bias.observe(
            radar.t0, radar.t1, gyro, (radar.dyaw, float(radar.covariance[2, 2]))
        )
        self.counters.gyro_bias_steps = self.gyro_bias.steps
        return check

    def near_latest(self, i: int, radius: float) -> bool:
        """Whether keyframe i may lie within `radius` (m, plus 3 sigma) of the latest estimate;
        True when either is not known yet."""
        if not self.estimates or not self.graph.has_pose(i):
            return True
        last = self.estimates[-1]
        sigma = math.sqrt(max(float(np.trace(last.covariance[:2, :2])), 0.0))
        if not math.isfinite(sigma):
            return True
        x, y, _ = self.graph.estimate_pose(i)
        return math.hypot(x - last.x, y - last.y) <= radius + 3.0 * sigma

    def add_loop(self, loop: LoopConstraint) -> None:
        """A loop closure; it enters the graph with keyframe j, if the prediction agrees."""
        self._loops.append(loop)

    def reseed(self, prior: PoseEstimate) -> None:
        """The next keyframe starts at `prior` (the EKF's pose after a fallback), as a prior."""
        self._reseed = prior

    def advance(self, now: float | None = None) -> list[PoseEstimate]:
        """Finalise the keyframes the sensor streams have passed by `late_buffer_s`."""
        now = self.now if now is None else now
        out: list[PoseEstimate] = []
        while self.due(now):
            out += self._finalise(self._pending.popleft())
        return out

    def due(self, now: float | None = None) -> bool:
        """Whether `advance(now)` has a keyframe to finalise (a cheap check per sample)."""
        now = self.now if now is None else now
        return bool(self._pending) and self._pending[0].t + self.p.late_buffer_s <= now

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
            self._observe_standstill(prev, kf)
            kf.radar = self._refereed_pair(prev, kf)
            kf.motion = self._motion(prev, kf)
        if not self._anchored:
            self._local[kf.index] = self._dead_reckoned(prev, kf)
            self._held.append(kf)
            return self._anchor()
        guess = self._predicted(prev, kf)
        if self._reseed is not None and prev is not None:
            prior, self._reseed = self._reseed, None
            guess = np.array([prior.x, prior.y, prior.yaw])
            # The EKF ran on the same gyro and wheels: inflate its covariance against counting
            # them twice.
            self.graph.add_pose_prior_covariance(
                kf.index, tuple(guess), RESEED_INFLATION * prior.covariance
            )
            return [self._commit(prev, kf, guess, reseeded=True)]
        return [self._commit(prev, kf, guess)]

    def _commit(
        self, prev: Keyframe | None, kf: Keyframe, guess: np.ndarray, reseeded: bool = False
    ) -> PoseEstimate:
        self.graph.insert_pose(kf.index, tuple(guess))
        self._times[kf.index] = kf.t
        step_cov = None
        if prev is None:
            # Without GNSS the first pose defines the frame; with it, the fixes do.
            sigmas = ANCHORED_POSE_SIGMAS if self.p.use_gnss else FIRST_POSE_SIGMAS
            self.graph.add_prior(kf.index, tuple(guess), sigmas)
        else:
            step_cov = self._add_motion_factors(prev, kf)
        self.associator.record_motion(kf.index, guess, None if reseeded else step_cov)
        pose_cov = self._predicted_covariance(kf)
        self._add_gnss_factors(prev, kf, guess, pose_cov)
        if self.p.use_landmarks and kf.trees is not None and len(kf.trees):
            self._add_trees(kf, guess, pose_cov)
        closed = self._add_loops(kf, guess, pose_cov)
        self._recent.append(kf)
        # A loop's residual is the whole drift: a robust kernel weighs it down at first, so
        # iSAM2 gets a few more relinearizing steps to pull the loop in.
        self.graph.update(LOOP_ITERATIONS if closed else 0)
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
        """Best guess of the motion prev -> kf from the sensors in use: radar, else gyro and
        odometer, else the previous motion (constant velocity)."""
        radar = kf.radar
        if radar is not None and radar.valid and self.p.use_radar:
            return np.array([radar.dx, radar.dy, radar.dyaw])
        # The motion factors count the gaps, from the same intervals.
        dyaw = self._yaw_increment(prev, kf, count_gap=False) if self.p.use_gyro else None
        distance = self._distance(prev, kf, count_gap=False) if self.p.use_odometer else None
        if dyaw is None and distance is None:
            return prev.motion.copy()
        turn = dyaw[0] if dyaw is not None else float(prev.motion[2])
        if distance is None:
            return np.array([prev.motion[0], prev.motion[1], turn])
        if dyaw is not None:
            gyro, wheels = self.gyro.window(prev.t, kf.t), self.odometer.window(prev.t, kf.t)
            return wheel_path(gyro, wheels, prev.t, kf.t, self.gyro_bias.bias_at(kf.t))
        return np.array([distance[0] * math.cos(turn / 2), distance[0] * math.sin(turn / 2), turn])

    def _add_motion_factors(self, prev: Keyframe, kf: Keyframe) -> np.ndarray:
        """The factors between two keyframes; returns the covariance of the one that carries the
        whole relative pose (radar, wheels or constant velocity)."""
        i, j = prev.index, kf.index
        radar = kf.radar if self.p.use_radar else None
        if radar is not None and not radar.valid:
            self.counters.radar_invalid += 1
            radar = None
        if radar is not None:
            delta = (radar.dx, radar.dy, radar.dyaw)
            self.graph.add_odometry(i, j, delta, radar.covariance, self.p.odometry_kernel)
        dyaw = self._yaw_increment(prev, kf) if self.p.use_gyro else None
        distance = self._distance(prev, kf) if self.p.use_odometer else None
        if distance is not None and distance[0] < STILL_DISTANCE:
            # Standing: a range factor is singular at zero, so pin the position instead.
            cov = np.diag([STILL_SIGMA**2, STILL_SIGMA**2, WHEEL_FREE_YAW_VAR])
            self.graph.add_odometry(i, j, (0.0, 0.0, 0.0), cov, Kernel.NONE)
            distance = None
        if radar is None and distance is not None:
            return self._add_wheel_motion(i, j, kf, distance, dyaw)
        if dyaw is not None:
            shared = self._shared_bias_variance(prev, kf, radar, dyaw)
            self.graph.add_gyro(i, j, dyaw[0], dyaw[1] + shared, self.p.gyro_kernel)
        if distance is not None:
            turn = dyaw[0] if dyaw is not None else float(kf.motion[2])
            self.graph.add_odometer_distance(i, j, *distance, turn, self.p.odometry_kernel)
        if radar is not None:
            return radar.covariance
        # Nothing fixes the position of j: constant velocity, loosely.
        cov = np.diag(np.square(WEAK_MOTION_SIGMAS))
        if dyaw is not None:
            cov[2, 2] = dyaw[1]
        self.graph.add_odometry(i, j, tuple(kf.motion), cov, Kernel.NONE)
        self.counters.weak_links += 1
        return cov

    def _shared_bias_variance(
        self, prev: Keyframe, kf: Keyframe, radar: RelativePose | None, gyro: tuple[float, float]
    ) -> float:
        """The gyro factor's share of the bias error its neighbours carry too, beside a radar
        pair that agrees with it (`GyroBiasTracker.chain_variance`).

        The bias is tracked against the radar's yaw, so over a chain the gyro's yaw is the
        radar's again. Where the pair disagrees beyond the gate the gyro keeps its weight: the
        K2Pi's city pairs, 0.23 mrad by their covariance, have a heavy tail (3.7 mrad rms), and
        a gyro weighed below them everywhere let it turn the path (10-minute drive without GNSS:
        0.74 -> 1.04 m; 0.90 m with this gate, 0.96 m with a p = 0.999 one). Alone, the gyro is
        the yaw and its weight matters less; a bias not tracked is not the radar's.
        """
        if radar is None or not self.p.track_gyro_bias:
            return 0.0
        miss = math.remainder(radar.dyaw - gyro[0], math.tau)
        if miss * miss > GYRO_AGREEMENT_GATE * (float(radar.covariance[2, 2]) + gyro[1]):
            return 0.0
        return self.gyro_bias.chain_variance(kf.t - prev.t)

    def _add_wheel_motion(
        self,
        i: int,
        j: int,
        kf: Keyframe,
        distance: tuple[float, float],
        dyaw: tuple[float, float] | None,
    ) -> np.ndarray:
        """Without radar, the wheels and gyro give the whole relative pose: distance along the
        chord, a small lateral slip, and the yaw; a range factor alone would leave the heading
        of the step free."""
        yaw_var = dyaw[1] if dyaw is not None else WEAK_MOTION_SIGMAS[2] ** 2
        # Sideways: slip, plus the heading error swinging the path (half the distance, on average).
        lateral = (
            LATERAL_SLIP * distance[0] + LATERAL_SIGMA + 0.5 * math.sqrt(yaw_var) * distance[0]
        )
        cov = np.diag([distance[1], lateral**2, yaw_var])
        self.graph.add_odometry(i, j, tuple(kf.motion), cov, self.p.odometry_kernel)
        return cov

    def _refereed_pair(self, prev: Keyframe, kf: Keyframe) -> RelativePose | None:
        """The keyframe's radar pair, or the front-end's own if the post-processing moved it
        beyond TRUSTED_MOVE_SIGMAS and the gyro or the odometer agrees with the front-end's.

        A pair the post-processing filled in over one the front-end flagged gives way to the
        wheels and gyro where they measured the interval: at a K2Pi street corner the fill,
        interpolated from its straight neighbours, had no sideways step (0.3 m rms against the
        truth), and the graph kept it (benchmarks/slam.py, K2Pi urban: all 1.32 -> 0.60 m ATE;
        orchard: + landmarks 0.063 -> 0.033 m)."""
        radar = kf.radar
        raw = None if radar is None else self._raw_pairs.pop((radar.t0, radar.t1), None)
        if radar is not None and radar.filled and self._wheels_cover(prev, kf):
            return replace(radar, valid=False)
        if radar is None or raw is None:
            return radar
        if self._gyro_prefers(prev, kf, radar, raw) or self._odometer_prefers(prev, kf, radar, raw):
            self.counters.radar_pairs_restored += 1
            return raw
        return radar

    def _wheels_cover(self, prev: Keyframe, kf: Keyframe) -> bool:
        """Whether the gyro and the odometer both measured the interval prev -> kf."""
        if not (self.p.use_gyro and self.p.use_odometer):
            return False
        turn = self._yaw_increment(prev, kf, count_gap=False)
        return turn is not None and self._distance(prev, kf, count_gap=False) is not None

    def _gyro_prefers(
        self, prev: Keyframe, kf: Keyframe, radar: RelativePose, raw: RelativePose
    ) -> bool:
        """Whether the gyro's turn is nearer the front-end's yaw, moved beyond its sigmas."""
        sigma = math.sqrt(float(np.asarray(raw.covariance)[2, 2]))
        moved = abs(math.remainder(radar.dyaw - raw.dyaw, math.tau)) > TRUSTED_MOVE_SIGMAS * sigma
        if not (moved and self.p.use_gyro):
            return False
        gyro = self._yaw_increment(prev, kf, count_gap=False)
        if gyro is None:
            return False
        turn = gyro[0]
        return abs(math.remainder(raw.dyaw - turn, math.tau)) < abs(
            math.remainder(radar.dyaw - turn, math.tau)
        )

    def _odometer_prefers(
        self, prev: Keyframe, kf: Keyframe, radar: RelativePose, raw: RelativePose
    ) -> bool:
        """Whether the odometer's distance is nearer the front-end's, moved beyond the sigmas of
        both (a move the odometer cannot resolve is left to the post-processing)."""
        distance = self._distance(prev, kf, count_gap=False) if self.p.use_odometer else None
        if distance is None:
            return False
        raw_step, step = math.hypot(raw.dx, raw.dy), math.hypot(radar.dx, radar.dy)
        sigma = math.sqrt(distance[1] + float(np.max(np.diag(raw.covariance)[:2])))
        if abs(step - raw_step) <= TRUSTED_MOVE_SIGMAS * sigma:
            return False
        chord = chord_length(distance[0], raw.dyaw)
        return abs(raw_step - chord) < abs(step - chord)

    def _yaw_increment(
        self, prev: Keyframe, kf: Keyframe, count_gap: bool = True
    ) -> tuple[float, float] | None:
        try:
            return self._gyro_turn(prev, kf)
        except SampleGapError:
            self.counters.sensor_gaps += count_gap
            return None

    def _observe_standstill(self, prev: Keyframe, kf: Keyframe) -> None:
        """Zero-rate updates of the gyro bias where the wheels stood still between keyframes."""
        if not (self.p.use_gyro and self.p.use_odometer and self.p.track_gyro_bias):
            return
        if kf.t <= self.gyro_bias.observed_until:  # the radar's pairs came first: none is taken
            return
        for t0, t1 in still_intervals(self.odometer.window(prev.t, kf.t), STILL_MIN_S):
            samples = self.gyro.window(t0, t1)
            if len(samples) < 2:
                continue
            try:
                turn = integrate_yaw(samples, t0, t1)
            except SampleGapError:
                continue
            self.counters.gyro_still_updates += self.gyro_bias.observe_still(t0, t1, turn)

    def _gyro_turn(self, prev: Keyframe, kf: Keyframe) -> tuple[float, float] | None:
        """Bias-compensated gyro yaw increment and its variance between two keyframes (None
        without samples); raises SampleGapError across a gap in them."""
        samples = self.gyro.window(prev.t, kf.t)
        if len(samples) < 2:
            return None
        dyaw, var = integrate_yaw(samples, prev.t, kf.t)
        return self.gyro_bias.compensate(prev.t, kf.t, dyaw, var)

    def _distance(
        self, prev: Keyframe, kf: Keyframe, count_gap: bool = True
    ) -> tuple[float, float] | None:
        samples = self.odometer.window(prev.t, kf.t)
        if len(samples) < 2:
            return None
        try:
            return distance_between(samples, prev.t, kf.t, ODOMETER_SCALE_SIGMA)
        except SampleGapError:
            self.counters.sensor_gaps += count_gap
            return None

    # --- GNSS ----------------------------------------------------------------------------------

    def _attach_fixes(self, kf: Keyframe) -> None:
        """Fixes since the previous keyframe and up to half an interval past this one belong to
        it (a late fix joins the next keyframe); they are moved to its time when added."""
        prev = self._last
        interval = kf.t - prev.t if prev is not None else self.p.late_buffer_s
        while self._fixes and self._fixes[0].t <= kf.t + 0.5 * interval:
            fix = self._fixes.popleft()
            # After a radar gap, fixes from long before this keyframe cannot be moved to it.
            start = max(prev.t if prev is not None else -math.inf, kf.t - MAX_FIX_AGE)
            if self.p.use_gnss and fix.t > start:
                kf.fixes.append(fix)
            elif self.p.use_gnss:
                self.counters.gnss_late += 1

    def _add_gnss_factors(
        self, prev: Keyframe | None, kf: Keyframe, guess: np.ndarray, pose_cov: np.ndarray
    ) -> None:
        """Each fix, moved to the keyframe's time along its arc, unless it fails the gate."""
        for fix in kf.fixes:
            east_north, arm, shift = self._fix_at_keyframe(prev, kf, fix, float(guess[2]))
            shift_cov = np.eye(2) * (SHIFT_ERROR * shift) ** 2
            consistent = self._gnss_consistent(east_north, arm, guess, pose_cov + _pad(shift_cov))
            if consistent:
                self._rejecting_since = None
            elif not self._relocked(fix.t):
                self.counters.gnss_rejected += 1
                continue
            self.graph.add_gnss(
                kf.index, tuple(east_north), fix.covariance + shift_cov, (arm[0], arm[1]),
                self.p.gnss_kernel,
            )  # fmt: skip
            self.counters.gnss_used += 1

    def _relocked(self, t: float) -> bool:
        """A fix at time t failed the gate: it starts a run of failures, or tells whether the run
        has lasted GNSS_RELOCK_S. Then the prediction, not the receiver, is off, and every fix is
        taken (robustly) until one passes. Taking one fix in 21, as before, let a radar-only
        heading error outrun them."""
        if self._rejecting_since is None:
            self._rejecting_since = t
        return t - self._rejecting_since >= GNSS_RELOCK_S

    def _fix_at_keyframe(
        self, prev: Keyframe | None, kf: Keyframe, fix: GnssPosition, heading: float
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """A fix moved to kf's time: the position, the lever arm it is of kf's pose (the antenna's,
        turned as the vehicle turned since the fix), and how far it moved (m).

        The vehicle's motion into kf is taken as one arc, back to the fix or on past kf. Moved
        along the heading instead, a fix half a second off in a city turn landed 0.25 m outside
        it, always the same side. The move is turned by the predicted `heading` (its error, a
        few mrad, moves the fix by millimetres), so that a zero lever arm keeps the built-in
        factor.
        """
        if prev is None or kf.t <= prev.t:
            offset = np.array([self._speed(kf) * (fix.t - kf.t), 0.0, 0.0])
        else:
            offset = along_arc(tuple(kf.motion), (fix.t - kf.t) / (kf.t - prev.t))
        moved = np.array([fix.east, fix.north]) - compose((0.0, 0.0, heading), offset)[:2]
        arm = compose((0.0, 0.0, offset[2]), (*self.p.gnss_lever_arm, 0.0))[:2]
        return moved, arm, math.hypot(*offset[:2])

    def _gnss_consistent(
        self, east_north: np.ndarray, arm: np.ndarray, guess: np.ndarray, cov: np.ndarray
    ) -> bool:
        """Mahalanobis gate on the fix against the predicted antenna position (at `arm` in the
        body frame of the pose `guess`).

        The gate uses the receiver's usual covariance, not the fix's own: a multipath jump comes
        with an inflated covariance that would let it through.
        """
        predicted = compose(guess, (*arm, 0.0))[:2]
        innovation = east_north - predicted
        spread = cov[:2, :2] + self._nominal_gnss_cov()
        return float(innovation @ np.linalg.solve(spread, innovation)) <= GNSS_GATE

    def _nominal_gnss_cov(self) -> np.ndarray:
        """The receiver's usual covariance: a low quantile of the recent ones."""
        if not self._gnss_covs:
            return np.eye(2)
        covs = np.array(self._gnss_covs)
        k = int(np.argsort([np.trace(c) for c in covs])[len(covs) // 4])
        return covs[k]

    def _trusted(self, fix: GnssPosition) -> bool:
        """A fix whose covariance the receiver did not inflate (it sees part of multipath)."""
        return np.trace(fix.covariance) <= TRUSTED_COV_RATIO * np.trace(self._nominal_gnss_cov())

    def _speed(self, kf: Keyframe) -> float:
        window = self.odometer.window(kf.t, kf.t)
        if window:
            return float(np.mean([s.speed for s in window]))
        return 0.0

    def _anchor(self, force: bool = False) -> list[PoseEstimate]:
        """Fit the held dead-reckoned keyframes to their fixes, then commit them all."""
        pairs = [(self._local[k.index], f) for k in self._held for f in k.fixes if self._trusted(f)]
        radius = self._anchor_radius()
        fit = anchor_transform(pairs, self.p.anchor_min_spread, radius)
        if fit is None and not force and len(self._held) < MAX_HELD_KEYFRAMES:
            return []
        if fit is not None:
            self._drop_outliers(fit, radius)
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

    def _anchor_radius(self) -> float:
        """How far a held fix may lie from the anchored track: 3 sigma of the receiver's usual
        error plus the dead reckoning's."""
        sigma2 = np.trace(self._nominal_gnss_cov()) / 2 + ANCHOR_RESIDUAL_SIGMA**2
        return 3.0 * math.sqrt(sigma2)

    def _drop_outliers(self, fit: np.ndarray, radius: float) -> None:
        for kf in self._held:
            placed = compose(fit, self._local[kf.index])[:2]
            kept = [
                f for f in kf.fixes if np.hypot(f.east - placed[0], f.north - placed[1]) <= radius
            ]
            self.counters.gnss_rejected += len(kf.fixes) - len(kept)
            kf.fixes = kept

    # --- trees ---------------------------------------------------------------------------------

    def _add_trees(self, kf: Keyframe, guess: np.ndarray, pose_cov: np.ndarray) -> None:
        assert kf.trees is not None
        # The graph's cap is on matches, not on observations: in a city the walls and cars by
        # the road outnumbered the trees among the nearest few (K2Pi urban, 5 minutes without
        # GNSS: ATE 0.42 -> 0.25 m with twice as many tree factors).
        kf.trees = trees = nearest(kf.trees, self.p.max_observations)
        nearby = self._landmark_map(guess)
        result = self.associator.associate(kf.index, guess, pose_cov, nearby, trees)
        matches = sorted(result.matches, key=lambda match: trees.range[match[0]])
        for obs, landmark in matches[: self.p.max_trees]:
            self._add_tree_factor(kf, obs, landmark)
        for new in result.new_landmarks:
            landmark = self.counters.landmarks
            self.counters.landmarks += 1
            self.graph.insert_landmark(landmark, new.xy)
            xy = np.asarray(new.xy, dtype=float).reshape(1, 2)
            self._landmark_xy = np.concatenate([self._landmark_xy, xy])
            self._landmark_sightings = np.append(self._landmark_sightings, 0)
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
        self._landmark_sightings[landmark] += 1
        self.associations.append((kf.index, obs, landmark))
        self.observed[kf.index] = t
        self.counters.landmark_factors += 1

    def _add_loops(self, kf: Keyframe, guess: np.ndarray, pose_cov: np.ndarray) -> int:
        """The loops ending at this keyframe that pass the gate; returns how many."""
        closed = 0
        ready = [loop for loop in self._loops if loop.j <= kf.index]
        self._loops = [loop for loop in self._loops if loop.j > kf.index]
        for loop in ready:
            if loop.j != kf.index or not self.graph.has_pose(loop.i):
                self.counters.loops_rejected += 1  # its keyframe is gone (or never made)
            elif self._loop_consistent(loop, guess, pose_cov):
                self.graph.add_odometry(
                    loop.i, loop.j, loop.delta, loop.covariance, self.p.loop_kernel
                )
                self.loops.append(loop)
                self.counters.loop_closures += 1
                closed += 1
            else:
                self.counters.loops_rejected += 1
        return closed

    def _loop_consistent(
        self, loop: LoopConstraint, guess: np.ndarray, pose_cov: np.ndarray
    ) -> bool:
        """Mahalanobis gate of the loop against the current estimates of its two poses.

        Both absolute covariances are added, which bounds their relative one from above: in
        aliased places (orchard rows) only a drift this large lets a wrong match through.
        """
        old = np.array(self.graph.estimate_pose(loop.i))
        predicted = between(old, guess)
        rotation = frame_rotation(old[2])
        error = np.array(loop.delta) - predicted
        error[2] = wrap_angle(error[2])
        known = LOOP_GATE_INFLATION * (rotation.T @ pose_cov @ rotation) + loop.covariance
        # The old pose's marginal costs an iSAM2 walk from its clique to the root (tens of ms
        # deep in the tree) and only adds to the covariance, so it only lowers d^2: a loop that
        # passes the gate without it passes with it.
        if _mahalanobis2(error, known) <= LOOP_GATE:
            return True
        old_cov = LOOP_GATE_INFLATION * (rotation.T @ self._covariance_of(loop.i) @ rotation)
        return _mahalanobis2(error, known + old_cov) <= LOOP_GATE

    def _covariance_of(self, i: int) -> np.ndarray:
        if self.p.mode is Mode.ONLINE:
            return self.graph.marginal_covariance(i)
        return np.diag(BATCH_POSE_VARIANCES)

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
        known = self._landmark_xy
        near = np.hypot(known[:, 0] - guess[0], known[:, 1] - guess[1]) < LANDMARK_RADIUS
        ids = np.flatnonzero(near)
        if not len(ids):
            return LandmarkMap.empty()
        if self.p.mode is Mode.ONLINE:  # every landmark is in the graph since its keyframe
            known[ids] = self.graph.estimate_landmarks(ids)
        n = np.maximum(self._landmark_sightings[ids], 1)
        sigma = self.p.landmark_sigma / np.sqrt(np.minimum(n, 10))
        return LandmarkMap(ids, known[ids], sigma[:, None, None] ** 2 * np.eye(2)[None])

    # --- results -------------------------------------------------------------------------------

    def smoothed(self) -> tuple[np.ndarray, np.ndarray]:
        """Times [n] and final estimates [n, 3] of every keyframe in the graph (batch: solves
        now)."""
        ids = self.graph.pose_ids()
        # After a failed update iSAM2 may also hold the pose it could not solve: poses come
        # sorted by key, committed ones first.
        return np.array([self._times[i] for i in ids]), self.graph.all_poses()[: len(ids)]

    def closed_loops(self) -> list[tuple[float, float, tuple[float, float, float]]]:
        """(time of i, time of j, pose j in the frame of i) of every loop factor in the graph."""
        return [(self._times[lp.i], self._times[lp.j], lp.delta) for lp in self.loops]

    def recent_landmarks(self) -> np.ndarray:
        """[m, 2] tree positions as last refreshed for the association (cheap, for display)."""
        return self._landmark_xy.copy()

    def landmark_covariances(self, ids: np.ndarray) -> np.ndarray:
        """[m, 2, 2] marginal covariances of the landmarks `ids` (world frame)."""
        return self.graph.landmark_covariances(ids).reshape(-1, 2, 2)

    def landmark_map(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Landmark ids [m], positions [m, 2] and sighting counts [m]."""
        landmarks = self.graph.all_landmarks()
        ids = np.array(sorted(landmarks), dtype=int)
        xy = np.array([landmarks[j] for j in ids]).reshape(-1, 2)
        counts = self._landmark_sightings[ids].astype(int)
        return ids, xy, counts


def nearest(trees: LandmarkObservations, n: int) -> LandmarkObservations:
    """The n closest trees: their positions are the most precise, and each costs time."""
    if len(trees) <= n:
        return trees
    keep = np.sort(np.argsort(trees.range, kind="stable")[:n])
    return LandmarkObservations(
        trees.t, trees.bearing[keep], trees.range[keep], trees.covariance[keep]
    )


def _mahalanobis2(error: np.ndarray, cov: np.ndarray) -> float:
    return float(error @ np.linalg.solve(cov, error))


def anchor_transform(
    pairs: list[tuple[np.ndarray, GnssPosition]], min_spread: float, inlier_radius: float
) -> np.ndarray | None:
    """The planar rigid transform (x, y, yaw) taking local poses onto their GNSS fixes.

    RANSAC over pairs of fixes (multipath jumps can be half of a short track), then least
    squares on the inliers. None until the inliers span `min_spread` metres: the heading is not
    observable before.
    """
    if len(pairs) < MIN_ANCHOR_FIXES:
        return None
    local = np.array([p[:2] for p, _ in pairs])
    enu = np.array([[f.east, f.north] for _, f in pairs])
    inliers = _ransac_inliers(local, enu, min_spread, inlier_radius)
    if inliers.sum() < MIN_ANCHOR_FIXES or np.ptp(local[inliers], axis=0).max() < min_spread:
        return None
    return _rigid_fit(local[inliers], enu[inliers])


def _rigid_fit(local: np.ndarray, enu: np.ndarray) -> np.ndarray:
    lm, em = local.mean(axis=0), enu.mean(axis=0)
    h = (local - lm).T @ (enu - em)
    theta = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
    c, s = math.cos(theta), math.sin(theta)
    offset = em - np.array([[c, -s], [s, c]]) @ lm
    return np.array([offset[0], offset[1], theta])


def _ransac_inliers(
    local: np.ndarray, enu: np.ndarray, min_spread: float, radius: float
) -> np.ndarray:
    rng = np.random.default_rng(0)  # deterministic: the same data anchors the same way
    best = np.zeros(len(local), dtype=bool)
    for _ in range(RANSAC_TRIALS):
        i, j = rng.choice(len(local), 2, replace=False)
        if np.hypot(*(local[i] - local[j])) < 0.5 * min_spread:
            continue
        fit = _rigid_fit(local[[i, j]], enu[[i, j]])
        placed = np.array([compose(fit, np.array([x, y, 0.0]))[:2] for x, y in local])
        inliers = np.hypot(*(placed - enu).T) <= radius
        if inliers.sum() > best.sum():
            best = inliers
    return best


def _pad(cov2: np.ndarray) -> np.ndarray:
    out = np.zeros((3, 3))
    out[:2, :2] = cov2
    return out


def _without_gnss(p: BackendParams) -> BackendParams:
    return replace(p, use_gnss=False)
