"""Loop closures from radar place recognition, verified by the odometry front-end's registration.

Every `place_every`-th keyframe is a place: its Scan Context descriptor is stored with a compact
copy of its scan (8-bit dB). A new place queries the older ones; each candidate's scan is
registered against the new scan turned by the descriptor's yaw guess (the Radon rotation only
resolves +-90 degrees, and a loop after a U-turn is 180 degrees round). A registration whose peaks
are clear enough becomes a `LoopConstraint`; the back-end still gates it against its estimate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from backend.place_recognition import LoopCandidate, PlaceRecognizer
from backend.slam import LoopConstraint
from frontend.fmcw import beat_to_power
from frontend.odometry import OdometryParams, RadarOdometry
from frontend.ppi import rotate_polar
from radarslam.config import LoopClosureConfig
from radarslam.types import PolarScan, PowerEncoding, wrap_angle

COVARIANCE_INFLATION = 4.0  # two views from different drives: distortion and clutter differ
MAX_VERIFIED = 2  # candidates registered per query, best descriptor first
MAX_PLACES = 2000  # stored scans (about 100 KB each for K2Pi, 1.5 MB for Navtech)
DB_SPAN = 80.0  # dB kept below the scan's peak in the compact copy


@dataclass
class LoopCounters:
    places: int = 0
    loop_candidates: int = 0
    loops_verified: int = 0


def compact(scan: PolarScan, params: OdometryParams) -> PolarScan:
    """The scan as 8-bit dB power: what registration needs, in a quarter of float32's memory."""
    if scan.power is not None and scan.encoding is PowerEncoding.DB_U8:
        return scan
    if scan.beat is not None:
        assert scan.fmcw is not None
        power, dr = beat_to_power(scan.beat, scan.fmcw, params.max_range, params.window)
        db = 10.0 * np.log10(np.maximum(power, 1e-12))
    else:
        db, dr = scan.power_db(), scan.range_resolution
    hi = float(np.max(db))
    lo = hi - DB_SPAN
    codes = np.round((np.clip(db, lo, hi) - lo) * (255.0 / DB_SPAN)).astype(np.uint8)
    return PolarScan(
        scan.t, scan.azimuths, scan.ray_times, dr, scan.range_offset, codes,
        PowerEncoding.DB_U8, (lo, hi),
    )  # fmt: skip


def _turned(scan: PolarScan, yaw: float) -> PolarScan:
    """The scan as seen by a sensor turned by -yaw: every ray's data moved to azimuth + yaw.

    The azimuths stay, so the registrar's cached polar-to-Cartesian geometry is reused.
    """
    assert scan.power is not None
    codes = rotate_polar(scan.power.astype(np.float32), scan.azimuths, yaw)
    return replace(scan, power=np.round(codes).astype(np.uint8))


class LoopDetector:
    def __init__(self, cfg: LoopClosureConfig, params: OdometryParams):
        self.cfg = cfg
        self.params = params
        recent_places = math.ceil(cfg.exclude_recent / cfg.place_every)
        self.recognizer = PlaceRecognizer(
            distance_threshold=cfg.max_descriptor_distance, exclude_recent=recent_places
        )
        # Its own front-end, so the odometry's previous frame and caches stay untouched.
        self.registrar = RadarOdometry(replace(params, deskew=False))
        self.scans: dict[int, PolarScan] = {}
        self.counters = LoopCounters()

    def push(
        self,
        keyframe: int,
        scan: PolarScan,
        travelled: float,
        plausible: Callable[[int], bool] = lambda keyframe: True,
    ) -> LoopConstraint | None:
        """A keyframe's scan; a verified loop to an older place, if it is a place and has one.

        `plausible(k)` says whether place k could be near by the current estimate: in aliased
        scenes (orchard rows look alike for a hundred metres) it spares most registrations.
        """
        if keyframe % self.cfg.place_every or len(self.scans) >= MAX_PLACES:
            return None
        context = self.recognizer.describe(scan)
        found = self.recognizer.query_context(context, travelled=travelled)
        candidates = [c for c in found if plausible(c.keyframe_id)]
        self.counters.loop_candidates += len(candidates[:MAX_VERIFIED])
        loop = next(
            (c for c in (self._verify(k, keyframe, scan) for k in candidates[:MAX_VERIFIED]) if c),
            None,
        )
        self.recognizer.add_context(keyframe, context, travelled)
        self.scans[keyframe] = compact(scan, self.params)
        self.counters.places += 1
        return loop

    def _verify(self, candidate: LoopCandidate, keyframe: int, scan: PolarScan):
        """Register the new scan, turned by the yaw guess, against the candidate's scan."""
        guess = candidate.yaw_guess
        turned = _turned(compact(scan, self.params), guess)
        self.registrar.reset()
        self.registrar.process(self.scans[candidate.keyframe_id])
        rel = self.registrar.process(turned)
        if rel is None or not rel.valid or rel.quality < self.cfg.min_quality:
            return None
        self.counters.loops_verified += 1
        delta = (rel.dx, rel.dy, float(wrap_angle(rel.dyaw + guess)))
        cov = COVARIANCE_INFLATION * rel.covariance
        return LoopConstraint(candidate.keyframe_id, keyframe, delta, cov)
