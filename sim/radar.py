"""Panoramic FMCW radar: every ray is taken from the vehicle pose at its own time.

Received power follows the radar equation (P_t G^2 lambda^2 sigma / ((4 pi)^3 r^4 L)) with a
two-way azimuth beam pattern (main lobe and side lobes), speckle (gamma-fluctuating RCS), specular
walls, occlusion, thermal noise, optional double-bounce multipath ghosts and optional ego-motion
Doppler.
Power is expressed in units of the mean thermal-noise power per range bin.

Two fidelity levels:
- `spectrum` synthesises the range-power profile directly, using the window's spectral kernel;
- `if` synthesises the beat signal of each ramp,
  S_b = sum_i A_i cos(2 pi (2 dF F_m R_i / c) t + Phi_i) plus unit-variance noise, so the
  front-end must compute the range profile itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from radarslam.types import FmcwParams, PolarScan, PowerEncoding, Window, wrap_angle
from sim.faults import Fault, FaultKind, active_mask, active_value
from sim.motion import Trajectory
from sim.scenes import SPECKLE_LOOKS, Kind, Scene

C = 299_792_458.0
K_T0 = 1.380649e-23 * 290.0  # thermal noise density at 290 K, W/Hz
NS = 1_000_000_000
SIDELOBE_CUTOFF = 3.0  # keep the main lobe and two side lobes of the sinc pattern
MIN_RANGE = 0.5  # returns from closer than this are inside the vehicle
OCCLUSION_CELLS = 1440
OCCLUSION_TOLERANCE = 0.35  # m: a scatterer is not hidden by its own trunk or wall
RAY_GROUPS = 8  # rays sharing one occlusion map (k2pi at 10 m/s: 1.25 m of travel)
RAYS_PER_BLOCK = 16  # rays evaluated against one candidate set (the scans do not depend on it)
# Range-kernel half-widths (native bins) by SNR: a return only needs the side lobes that stay
# above a tenth of the noise (Hann side lobes: -31 dB at 2.5 bins, -41 at 3.5, -53 at 5.5).
KERNEL_TIERS = ((30.0, 2), (1e3, 3), (np.inf, 6))


class Fidelity(StrEnum):
    SPECTRUM = "spectrum"
    IF = "if"


@dataclass(frozen=True)
class PanoramicRadarParams:
    name: str
    carrier_hz: float
    bandwidth_hz: float
    n_rays: int
    revolution_s: float
    range_max: float
    beamwidth_deg: float  # two-sided 3 dB width of the one-way azimuth pattern
    sidelobe_db: float  # one-way first side lobe of the azimuth pattern
    clockwise: bool  # antenna rotation seen from above
    tx_power_dbm: float
    antenna_gain_dbi: float
    noise_figure_db: float
    losses_db: float
    samples_per_ramp: int
    zero_pad: int
    window: Window
    encoding: PowerEncoding = PowerEncoding.LINEAR
    db_range: tuple[float, float] = (0.0, 0.0)
    azimuth_jitter_deg: float = 0.05  # fixed encoder irregularity: rays are not evenly spaced
    occlusion_db: float = 15.0
    ghost_db: float | None = None  # double-bounce multipath ghosts at 2R, relative to the target
    doppler: bool = False
    snr_floor: float = 1e-2  # returns 20 dB below the noise floor are not synthesised
    stc_range: float = 10.0  # sensitivity-time control: gain rolls off as R^4 below this range

    @property
    def wavelength(self) -> float:
        return C / self.carrier_hz

    @property
    def ramp_s(self) -> float:
        return self.revolution_s / self.n_rays

    @property
    def range_resolution(self) -> float:
        return C / (2.0 * self.bandwidth_hz * self.zero_pad)

    @property
    def n_bins(self) -> int:
        return int(np.floor(self.range_max / self.range_resolution)) + 1

    @property
    def wall_spacing(self) -> float:
        """Wall scatterer spacing the scene needs: about one per range bin, 0.25-0.5 m."""
        return float(np.clip(1.3 * self.range_resolution, 0.25, 0.5))

    def fmcw(self) -> FmcwParams:
        return FmcwParams(
            self.carrier_hz, self.bandwidth_hz, self.ramp_s, self.samples_per_ramp / self.ramp_s
        )

    def snr_constant(self) -> float:
        """SNR (linear) of a 1 m^2 target at 1 m on boresight."""
        db = lambda v: 10.0 ** (v / 10.0)  # noqa: E731
        p_t = db(self.tx_power_dbm - 30.0)
        noise = K_T0 * db(self.noise_figure_db) / self.ramp_s
        g = db(self.antenna_gain_dbi)
        return p_t * g * g * self.wavelength**2 / ((4 * np.pi) ** 3 * db(self.losses_db) * noise)


K2PI = PanoramicRadarParams(
    name="k2pi",
    carrier_hz=24.125e9,
    bandwidth_hz=200e6,
    n_rays=360,
    revolution_s=1.0,
    range_max=100.0,
    beamwidth_deg=3.0,
    sidelobe_db=-20.0,
    clockwise=False,
    tx_power_dbm=-10.0,
    antenna_gain_dbi=28.0,
    noise_figure_db=10.0,
    losses_db=15.0,
    samples_per_ramp=512,
    zero_pad=2,
    window=Window.HANN,
)
NAVTECH = PanoramicRadarParams(
    name="navtech",
    carrier_hz=77e9,
    bandwidth_hz=C / (2 * 0.0438),
    n_rays=400,
    revolution_s=0.25,
    range_max=3767 * 0.0438,
    beamwidth_deg=1.8,
    sidelobe_db=-25.0,
    clockwise=True,
    tx_power_dbm=10.0,
    antenna_gain_dbi=32.0,
    noise_figure_db=12.0,
    losses_db=15.0,
    samples_per_ramp=7536,
    zero_pad=1,
    window=Window.HANN,
    encoding=PowerEncoding.DB_U8,
    db_range=(-5.0, 65.0),
    stc_range=5.0,
)
PRESETS = {p.name: p for p in (K2PI, NAVTECH)}


class RangeKernel:
    """Power spectrum of the range window around a target, tabulated at fine fractional offsets."""

    OVERSAMPLE = 64

    def __init__(self, window: Window, zero_pad: int, n_samples: int = 256, half_width: int = 6):
        from scipy.signal import get_window  # imported here: about 0.5 s, which every CLI call paid

        w = get_window(window.scipy_name, n_samples, fftbins=False)
        n_fft = n_samples * zero_pad * self.OVERSAMPLE
        spectrum = np.abs(np.fft.fft(w, n_fft)) ** 2 / (n_samples * np.sum(w**2))
        self.half_width = half_width * zero_pad  # in output bins
        offsets = np.arange(-self.half_width - 1, self.half_width + 2)
        fine = (offsets[:, None] * self.OVERSAMPLE + np.arange(self.OVERSAMPLE)[None, :]).ravel()
        self.table = spectrum[fine % n_fft].astype(np.float32)
        self.start = -(self.half_width + 1) * self.OVERSAMPLE
        self.taps = np.arange(-self.half_width, self.half_width + 1)
        # Tap j of a target q / OVERSAMPLE of a bin past its bin's start sits at (taps[j] - q /
        # OVERSAMPLE) bins: the kernel's values per q, so a target needs one row lookup.
        q = np.arange(self.OVERSAMPLE + 1)[:, None]
        self.rows = self.table[self.taps[None, :] * self.OVERSAMPLE - self.start - q]

    def spread(self, position: np.ndarray, amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bin indices (P, 2H+1) and powers for targets at fractional bins `position`."""
        base = np.floor(position).astype(np.int64)
        q = np.rint((position - base) * self.OVERSAMPLE).astype(np.int64)
        bins = base[:, None] + self.taps[None, :]
        return bins, self.rows[q] * amplitude[:, None].astype(np.float32)


@dataclass
class RayPairs:
    """Every (ray, scatterer) pair that contributes to a scan."""

    ray: np.ndarray
    range: np.ndarray
    range_rate: np.ndarray
    snr: np.ndarray
    phase0: np.ndarray


@dataclass
class RayGeometry:
    """Per-ray origin, heading, beam direction (world frame), speed and SNR loss of one scan."""

    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    direction: np.ndarray
    speed: np.ndarray
    loss: np.ndarray
    half_window: float  # beam half-width kept (main lobe and side lobes), rad

    def may_see(self, rays: np.ndarray, g: int, r: np.ndarray, bearing: np.ndarray) -> np.ndarray:
        """Mask of scatterers (range, bearing from ray g's origin) inside the beam of any of `rays`.

        Another ray's origin at distance d from ray g's moves a bearing by at most arcsin(d / r).
        """
        d = np.max(np.hypot(self.x[rays] - self.x[g], self.y[rays] - self.y[g]))
        mid = self.direction[rays[len(rays) // 2]]
        span = np.max(np.abs(wrap_angle(self.direction[rays] - mid)))
        parallax = np.arcsin(np.minimum(1.0, (d + 1e-6) / np.maximum(r, 1e-6)))
        return np.abs(wrap_angle(bearing - mid)) < span + self.half_window + parallax


class PanoramicRadar:
    """Turns a scene and a trajectory into polar scans, one revolution at a time."""

    def __init__(
        self,
        params: PanoramicRadarParams,
        scene: Scene,
        trajectory: Trajectory,
        seed: int,
        fidelity: Fidelity = Fidelity.SPECTRUM,
        faults: list[Fault] | None = None,
    ):
        self.p = params
        self.scene = scene
        self.traj = trajectory
        self.seed = seed
        self.fidelity = fidelity
        self.faults = faults or []
        rng = np.random.default_rng([seed, 7001])
        jitter = np.deg2rad(params.azimuth_jitter_deg) * rng.standard_normal(params.n_rays)
        sign = -1.0 if params.clockwise else 1.0
        nominal = sign * 2 * np.pi * np.arange(params.n_rays) / params.n_rays
        self.azimuths = np.asarray(wrap_angle(nominal + jitter))
        self.scatterer_phase = rng.uniform(0, 2 * np.pi, len(scene.xy))
        self.kernels = [
            (limit, RangeKernel(params.window, params.zero_pad, half_width=h))
            for limit, h in KERNEL_TIERS
        ]
        self.looks = np.array([SPECKLE_LOOKS[Kind(k)] for k in range(len(Kind))])[scene.kind]
        self.snr_1m = params.snr_constant()
        self.specular = np.any(scene.normal != 0, axis=1)

    @property
    def n_scans(self) -> int:
        return int(np.floor(self.traj.duration / self.p.revolution_s + 1e-9))

    def ray_times_ns(self, k: int) -> np.ndarray:
        period = round(self.p.revolution_s * NS)
        return k * period + ((2 * np.arange(self.p.n_rays) + 1) * period) // (2 * self.p.n_rays)

    def scan_time_ns(self, k: int) -> int:
        period = round(self.p.revolution_s * NS)
        return k * period + period // 2

    def scan_end_ns(self, k: int) -> int:
        return (k + 1) * round(self.p.revolution_s * NS)

    def ray_poses(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(t, x, y, yaw) of the vehicle at each ray's own time."""
        t = self.ray_times_ns(k) / NS
        return (t, *self.traj.pose_at(t))

    def is_blacked_out(self, k: int) -> bool:
        """Whether scan k falls in a blackout: judged at its publication (the end of its
        revolution), as every other stream is at its message time."""
        t = self.scan_end_ns(k) / NS
        return bool(active_mask(self.faults, FaultKind.RADAR_BLACKOUT, np.array([t]))[0])

    def scan(self, k: int) -> PolarScan:
        rng = np.random.default_rng([self.seed, 7002, k])
        t, x, y, yaw = self.ray_poses(k)
        pairs = self._pairs(x, y, yaw, t, rng)
        common: dict[str, Any] = dict(
            t=self.scan_time_ns(k) / NS,
            azimuths=self.azimuths.copy(),
            ray_times=t,
            range_resolution=self.p.range_resolution,
        )
        if self.fidelity is Fidelity.IF:
            return PolarScan(**common, beat=self._beat(pairs, rng), fmcw=self.p.fmcw())
        power = self._spectrum(pairs, rng)
        if self.p.encoding is PowerEncoding.DB_U8:
            return PolarScan(
                **common,
                power=self._to_u8(power),
                encoding=self.p.encoding,
                db_range=self.p.db_range,
            )
        return PolarScan(**common, power=power)

    # --- geometry and power of (ray, scatterer) pairs ----------------------------------------

    def _pairs(self, x, y, yaw, t, rng) -> RayPairs:
        p = self.p
        center = (x[len(x) // 2], y[len(y) // 2])
        travel = float(np.hypot(x[-1] - x[0], y[-1] - y[0]))
        local = np.sort(self.scene.scatterers_near(center, p.range_max + travel))
        rays = RayGeometry(
            x=x,
            y=y,
            yaw=yaw,
            direction=yaw + self.azimuths,
            speed=self.traj.speed_at(t),
            loss=10.0 ** (-active_value(self.faults, FaultKind.RADAR_DEGRADED, t) / 10.0),
            half_window=SIDELOBE_CUTOFF * np.deg2rad(p.beamwidth_deg) / 0.886,
        )
        fluct = self.scene.rcs[local] * rng.gamma(self.looks[local], 1.0 / self.looks[local])
        parts = []
        for group in np.array_split(np.arange(len(x)), RAY_GROUPS):
            g = group[len(group) // 2]
            rel = self.scene.xy[local] - (x[g], y[g])
            r, bearing = np.hypot(rel[:, 0], rel[:, 1]), np.arctan2(rel[:, 1], rel[:, 0])
            near = np.flatnonzero(rays.may_see(group, g, r, bearing))
            depth = first_hit_depth(self.scene, (x[g], y[g]), center, p.range_max + travel)
            cell = ((bearing[near] + np.pi) / (2 * np.pi) * OCCLUSION_CELLS).astype(int)
            hidden = depth[cell % OCCLUSION_CELLS] < r[near] - OCCLUSION_TOLERANCE
            for block in np.array_split(group, max(1, len(group) // RAYS_PER_BLOCK)):
                sub = rays.may_see(block, g, r[near], bearing[near])
                pick = near[sub]
                parts.append(self._block_pairs(block, local[pick], fluct[pick], hidden[sub], rays))
        fields = RayPairs.__dataclass_fields__
        return RayPairs(*(np.concatenate([getattr(q, f) for q in parts]) for f in fields))

    def _block_pairs(self, block, idx, fluct, hidden, rays: RayGeometry) -> RayPairs:
        """Exact geometry and SNR of every (ray, scatterer) pair inside the beam of a ray block."""
        p = self.p
        dx = self.scene.xy[idx, 0][None, :] - rays.x[block, None]
        dy = self.scene.xy[idx, 1][None, :] - rays.y[block, None]
        beam = rays.direction[block][:, None]
        cos_d, sin_d = np.cos(beam), np.sin(beam)
        along = dx * cos_d + dy * sin_d
        across = dy * cos_d - dx * sin_d
        scale = 0.886 / np.deg2rad(p.beamwidth_deg)
        in_beam = (along > 0) & (np.abs(across) < np.tan(SIDELOBE_CUTOFF / scale) * along)
        ri, ci = np.nonzero(in_beam)
        u = scale * np.arctan2(across[ri, ci], along[ri, ci])
        r = np.hypot(along[ri, ci], across[ri, ci])
        one_way = np.sinc(u) ** 2
        one_way[np.abs(u) > 1.0] *= 10 ** ((p.sidelobe_db + 13.26) / 10)
        stc = np.minimum(1.0, (r / p.stc_range) ** 4)
        snr = (
            self.snr_1m
            * fluct[ci]
            * one_way**2
            * stc
            * rays.loss[block[ri]]
            / np.maximum(r, 1.0) ** 4
        )
        # Specular and occlusion losses only lower the SNR: drop what is already too weak first.
        first = np.flatnonzero((snr > p.snr_floor) & (r > MIN_RANGE) & (r < p.range_max))
        ri, ci, r, snr = ri[first], ci[first], r[first], snr[first]
        dx, dy, ray, col = dx[ri, ci], dy[ri, ci], block[ri], idx[ci]
        normal = self.scene.normal[col]
        cos_inc = np.abs(dx * normal[:, 0] + dy * normal[:, 1]) / np.maximum(r, 1e-9)
        snr *= np.where(self.specular[col], np.maximum(cos_inc**2, 0.02), 1.0)
        snr *= np.where(hidden[ci], 10 ** (-p.occlusion_db / 10), 1.0)
        keep = snr > p.snr_floor
        heading = np.cos(rays.yaw[ray]) * dx + np.sin(rays.yaw[ray]) * dy
        rate = -rays.speed[ray] * heading / np.maximum(r, 1e-9)
        pairs = RayPairs(ray[keep], r[keep], rate[keep], snr[keep], self.scatterer_phase[col][keep])
        return self._with_ghosts(pairs) if p.ghost_db is not None else pairs

    def _with_ghosts(self, pairs: RayPairs) -> RayPairs:
        """Double bounce radar-target-vehicle-target: a copy at twice the range."""
        assert self.p.ghost_db is not None
        strong = (pairs.snr > 100.0) & (2 * pairs.range < self.p.range_max)
        ghost = RayPairs(
            pairs.ray[strong],
            2 * pairs.range[strong],
            2 * pairs.range_rate[strong],
            pairs.snr[strong] * 10 ** (self.p.ghost_db / 10),
            pairs.phase0[strong] + np.pi,
        )
        return RayPairs(
            *(
                np.concatenate([getattr(pairs, f), getattr(ghost, f)])
                for f in RayPairs.__dataclass_fields__
            )
        )

    # --- synthesis ---------------------------------------------------------------------------

    def _apparent_range(self, pairs: RayPairs) -> np.ndarray:
        if not self.p.doppler:
            return pairs.range
        # Sawtooth up-chirp: f_b = 2 S R / c + 2 rdot / lambda, i.e. a range shift rdot f_c T / B.
        return (
            pairs.range + pairs.range_rate * self.p.carrier_hz * self.p.ramp_s / self.p.bandwidth_hz
        )

    def _spectrum(self, pairs: RayPairs, rng) -> np.ndarray:
        n_rays, n_bins = self.p.n_rays, self.p.n_bins
        position = self._apparent_range(pairs) / self.p.range_resolution
        signal = np.zeros(n_rays * n_bins)
        lower = 0.0
        for limit, kernel in self.kernels:
            sel = (pairs.snr > lower) & (pairs.snr <= limit)
            lower = limit
            bins, power = kernel.spread(position[sel], pairs.snr[sel])
            ok = (bins >= 0) & (bins < n_bins)
            flat = (pairs.ray[sel, None] * n_bins + bins)[ok]
            signal += np.bincount(flat, power[ok], minlength=n_rays * n_bins)
        noise = rng.standard_normal((2, n_rays, n_bins), dtype=np.float32) * np.float32(
            np.sqrt(0.5)
        )
        amplitude = np.sqrt(signal.reshape(n_rays, n_bins)).astype(np.float32)
        return (amplitude + noise[0]) ** 2 + noise[1] ** 2

    def _beat(self, pairs: RayPairs, rng) -> np.ndarray:
        """Beat samples per ray: amplitude A = sqrt(4 SNR / N) against unit-variance noise."""
        p = self.p
        n = p.samples_per_ramp
        fmcw = p.fmcw()
        freq = 2 * fmcw.slope_hz_per_s * self._apparent_range(pairs) / C
        phase = 4 * np.pi * pairs.range / p.wavelength + pairs.phase0
        amp = np.sqrt(4 * pairs.snr / n)
        n_t = (np.arange(n) / fmcw.sample_rate_hz).astype(np.float32)
        beat = rng.standard_normal((p.n_rays, n), dtype=np.float32)
        order = np.argsort(pairs.ray, kind="stable")
        for chunk in np.array_split(order, max(1, len(order) // 4096)):
            if not len(chunk):
                continue
            arg = (2 * np.pi * freq[chunk]).astype(np.float32)[:, None] * n_t[None, :]
            wave = (
                np.cos(arg + phase[chunk].astype(np.float32)[:, None])
                * amp[chunk].astype(np.float32)[:, None]
            )
            np.add.at(beat, pairs.ray[chunk], wave)
        return beat

    def _to_u8(self, power: np.ndarray) -> np.ndarray:
        lo, hi = self.p.db_range
        db = 10.0 * np.log10(np.maximum(power, 1e-6))
        return np.clip(np.rint((db - lo) * (255.0 / (hi - lo))), 0, 255).astype(np.uint8)


def first_hit_depth(scene: Scene, origin, center, radius: float) -> np.ndarray:
    """Range of the first occluder in each of OCCLUSION_CELLS azimuth cells around `origin`."""
    depth = np.full(OCCLUSION_CELLS, np.inf)
    cell_width = 2 * np.pi / OCCLUSION_CELLS
    lm = scene.landmarks_near(center, radius)
    if len(lm):
        rel = scene.landmark_xy[lm] - origin
        d = np.hypot(rel[:, 0], rel[:, 1])
        a = np.arctan2(rel[:, 1], rel[:, 0])
        half = np.arcsin(np.clip(scene.landmark_radius[lm] / np.maximum(d, 1e-6), 0, 1))
        lo = np.floor((a - half + np.pi) / cell_width).astype(int)
        hi = np.maximum(np.floor((a + half + np.pi) / cell_width).astype(int), lo)
        _fill(depth, lo, hi, np.maximum(d - scene.landmark_radius[lm], 0.0))
    walls = scene.walls[scene.walls_near(center, radius)]
    if len(walls):
        _fill_walls(depth, walls, np.asarray(origin, dtype=float))
    return depth


def _fill(depth: np.ndarray, lo: np.ndarray, hi: np.ndarray, value: np.ndarray) -> None:
    counts = hi - lo + 1
    cells = np.repeat(lo, counts) + (
        np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    )
    np.minimum.at(depth, cells % len(depth), np.repeat(value, counts))


def _fill_walls(depth: np.ndarray, walls: np.ndarray, origin: np.ndarray) -> None:
    n_cells = len(depth)
    cell_width = 2 * np.pi / n_cells
    p0, p1 = walls[:, :2] - origin, walls[:, 2:] - origin
    a0, a1 = np.arctan2(p0[:, 1], p0[:, 0]), np.arctan2(p1[:, 1], p1[:, 0])
    span = wrap_angle(a1 - a0)
    start = np.where(span >= 0, a0, a1)
    lo = np.floor((start + np.pi) / cell_width).astype(int)
    counts = np.floor(np.abs(span) / cell_width).astype(int) + 2
    seg = np.repeat(np.arange(len(walls)), counts)
    cells = np.repeat(lo, counts) + (
        np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    )
    theta = (cells + 0.5) * cell_width - np.pi
    u = np.column_stack([np.cos(theta), np.sin(theta)])
    e = p1[seg] - p0[seg]
    denom = u[:, 0] * e[:, 1] - u[:, 1] * e[:, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        dist = (p0[seg, 0] * e[:, 1] - p0[seg, 1] * e[:, 0]) / denom
        s = (p0[seg, 0] * u[:, 1] - p0[seg, 1] * u[:, 0]) / denom
    hit = np.isfinite(dist) & (dist > 0) & (s >= -0.01) & (s <= 1.01)
    np.minimum.at(depth, cells[hit] % n_cells, dist[hit])
