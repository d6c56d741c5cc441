"""Phased-array FMCW radar on a pan-tilt unit (the UC SmartFarm CN0566-like system).

An 8-element receive array at 10 GHz is steered electronically from -80 to +80 degrees in 1-degree
steps (phase shift per element 2 pi f d sin(theta) / c); the PTU pans from -90 to +90 degrees in
15-degree steps and tilts in 5-degree steps. The vehicle stops at numbered poses to scan. Each sweep
gives complex range data [steering angle, range bin] (the `RadarData` message).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from radarslam.types import PhaserSweep, Window
from sim.motion import MotionSegment, Trajectory
from sim.radar import C, RangeKernel
from sim.scenes import Scene

NS = 1_000_000_000


@dataclass(frozen=True)
class PhaserParams:
    n_elements: int = 8
    carrier_hz: float = 10.0e9
    element_spacing: float = 0.014  # m (CN0566)
    bandwidth_hz: float = 500e6
    ramp_s: float = 500e-6
    f_if_hz: float = 100e3
    steer_deg: tuple[int, int, int] = (-80, 80, 1)
    pan_deg: tuple[int, int, int] = (-90, 90, 15)
    tilt_deg: tuple[int, int, int] = (-5, 5, 5)
    range_max: float = 15.0
    elevation_beamwidth_deg: float = 20.0
    chirps_per_angle: int = 4  # averaged chirps per steering angle
    ptu_settle_s: float = 0.3
    mount_offset: tuple[float, float] = (0.3, 0.0)  # PTU position in the vehicle frame, m
    snr_1m: float = 1e8  # SNR of a 1 m^2 target at 1 m on boresight
    stop_spacing_m: float = 5.0  # distance driven between scan stops

    @property
    def steering_angles(self) -> np.ndarray:
        a, b, s = self.steer_deg
        return np.arange(a, b + s, s, dtype=float)

    @property
    def pans(self) -> list[int]:
        a, b, s = self.pan_deg
        return list(range(a, b + s, s))

    @property
    def tilts(self) -> list[int]:
        a, b, s = self.tilt_deg
        return list(range(a, b + s, s))

    @property
    def range_resolution(self) -> float:
        return C / (2.0 * self.bandwidth_hz)

    @property
    def n_bins(self) -> int:
        return int(np.floor(self.range_max / self.range_resolution)) + 1

    @property
    def sweep_s(self) -> float:
        return len(self.steering_angles) * self.chirps_per_angle * self.ramp_s + self.ptu_settle_s

    @property
    def dwell_s(self) -> float:
        """Time stopped at one robot pose: every pan and tilt, plus settling on arrival."""
        return len(self.pans) * len(self.tilts) * self.sweep_s + 2.0


def element_phase_step(theta_deg: np.ndarray | float, p: PhaserParams) -> np.ndarray:
    """Incremental phase between elements that steers the beam to theta: 2 pi f d sin(theta) / c."""
    return 2 * np.pi * p.carrier_hz * p.element_spacing * np.sin(np.deg2rad(theta_deg)) / C


def array_factor(target_deg: np.ndarray, steer_deg: np.ndarray, p: PhaserParams) -> np.ndarray:
    """Complex normalised array factor [steer, target] of the uniformly weighted array."""
    psi = (
        element_phase_step(np.asarray(target_deg), p)[None, :]
        - element_phase_step(np.asarray(steer_deg), p)[:, None]
    )
    n = np.arange(p.n_elements)
    return np.exp(1j * psi[..., None] * n).sum(axis=-1) / p.n_elements


def stop_and_go(segments: list[MotionSegment], p: PhaserParams) -> list[MotionSegment]:
    """Split a motion plan so the vehicle stops every `stop_spacing_m` for one full PTU scan."""
    out: list[MotionSegment] = [MotionSegment(p.dwell_s, 0.0)]
    for seg in segments:
        remaining = seg.duration
        step = p.stop_spacing_m / max(seg.speed, 1e-6)
        while remaining > 1e-9:
            d = min(step, remaining)
            out.append(MotionSegment(d, seg.speed, seg.yaw_rate))
            out.append(MotionSegment(p.dwell_s, 0.0))
            remaining -= d
    return out


def stop_windows(traj: Trajectory, min_length: float) -> list[tuple[float, float]]:
    """Time windows where the vehicle stands still for at least `min_length`."""
    still = traj.speed < 1e-6
    edges = np.diff(np.concatenate([[0], still.astype(int), [0]]))
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [
        (float(traj.t[a]), float(traj.t[b]))
        for a, b in zip(starts, ends, strict=True)
        if traj.t[b] - traj.t[a] >= min_length
    ]


class PhaserRadar:
    def __init__(self, params: PhaserParams, scene: Scene, trajectory: Trajectory, seed: int):
        self.p = params
        self.scene = scene
        self.traj = trajectory
        self.seed = seed
        self.kernel = RangeKernel(Window.HANN, 1)
        self.scatterer_phase = np.random.default_rng([seed, 7101]).uniform(
            0, 2 * np.pi, len(scene.xy)
        )

    def schedule(self) -> list[tuple[int, int, int, int]]:
        """(t_ns, robot_pose_id, pan, tilt) of every sweep, in time order."""
        out = []
        need = len(self.p.pans) * len(self.p.tilts) * self.p.sweep_s
        for pose_id, (a, _) in enumerate(stop_windows(self.traj, need)):
            t = a + 1.0
            for pan in self.p.pans:
                for tilt in self.p.tilts:
                    t += self.p.sweep_s
                    out.append((round(t * NS), pose_id, pan, tilt))
        return out

    def sweep(self, t_ns: int, pose_id: int, pan: int, tilt: int) -> PhaserSweep:
        p = self.p
        rng = np.random.default_rng([self.seed, 7102, t_ns])
        x, y, yaw = (float(v) for v in self.traj.pose_at(t_ns / NS))
        c, s = np.cos(yaw), np.sin(yaw)
        ox, oy = (
            x + c * p.mount_offset[0] - s * p.mount_offset[1],
            y + s * p.mount_offset[0] + c * p.mount_offset[1],
        )
        idx = self.scene.scatterers_near((ox, oy), p.range_max)
        rel = self.scene.xy[idx] - (ox, oy)
        r = np.hypot(rel[:, 0], rel[:, 1])
        angle = np.rad2deg(np.arctan2(rel[:, 1], rel[:, 0]) - yaw) - pan
        angle = (angle + 180.0) % 360.0 - 180.0
        front = (np.abs(angle) < 90.0) & (r > 0.5)
        idx, r, angle = idx[front], r[front], angle[front]
        element = np.cos(np.deg2rad(angle)) ** 1.5
        elevation = np.exp(-4 * np.log(2) * (tilt / p.elevation_beamwidth_deg) ** 2)
        amp = (
            np.sqrt(p.snr_1m * self.scene.rcs[idx] * rng.gamma(2.0, 0.5, len(idx)) / r**4)
            * element
            * elevation
        )
        phase = np.exp(1j * (4 * np.pi * r * p.carrier_hz / C + self.scatterer_phase[idx]))
        af = array_factor(angle, p.steering_angles, p)  # [steer, target]
        bins, weight = self.kernel.spread(r / p.range_resolution, np.ones(len(r)))
        data = np.zeros((len(p.steering_angles), p.n_bins), dtype=complex)
        for j in range(bins.shape[1]):
            ok = (bins[:, j] >= 0) & (bins[:, j] < p.n_bins)
            contrib = af[:, ok] * (amp[ok] * phase[ok] * np.sqrt(weight[ok, j]))[None, :]
            np.add.at(data.T, bins[ok, j], contrib.T)
        noise = (rng.standard_normal(data.shape) + 1j * rng.standard_normal(data.shape)) * np.sqrt(
            0.5
        )
        return PhaserSweep(
            t_ns / NS, data + noise, p.steering_angles, pan, tilt, pose_id, p.range_resolution
        )
