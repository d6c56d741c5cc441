"""`radarslam simulate`: scenario -> sensors -> a ROS 2 bag, streamed to disk scan by scan.

The bag is written under a temporary name next to the output and renamed only when complete, so an
interrupted or failed run never leaves a bag that looks finished (and never destroys an old one).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import yaml

from radarslam.config import RadarKind, SimulationConfig
from radarslam.datasets.rosbag import SCENARIO_FILE, BagWriter
from radarslam.errors import ConfigError, RadarSlamError
from radarslam.output_paths import check_writable
from radarslam.types import PolarScan, Record, SceneTruth
from sim import radar as radar_sim
from sim import sensors
from sim.faults import Fault, FaultSpecError, parse_faults
from sim.phaser import PhaserRadar, stop_and_go
from sim.scenarios import BuildContext, Scenario, build_scenario
from sim.scenes import Kind

NS = 1_000_000_000
Progress = Callable[[int, int], None]


@dataclass
class SimulationResult:
    path: Path
    scenario: Scenario
    n_radar: int
    faults: list[Fault]
    sample_scan: PolarScan | None


def _component_rng(seed: int, component: int) -> np.random.Generator:
    """Independent streams, so changing one sensor's settings leaves the others byte-identical."""
    return np.random.default_rng([seed, component])


def scene_truth(scenario: Scenario) -> SceneTruth:
    s = scenario.scene
    kinds = [Kind(k).name.lower() for k in s.landmark_kind]
    return SceneTruth(
        np.arange(len(kinds), dtype=np.uint32), s.landmark_xy, s.landmark_radius, kinds, s.walls
    )


def radar_params(cfg: SimulationConfig) -> radar_sim.PanoramicRadarParams:
    base = radar_sim.PRESETS[cfg.radar.kind.value]
    return replace(base, ghost_db=-20.0 if cfg.radar.multipath else None, doppler=cfg.radar.doppler)


def faults_of(cfg: SimulationConfig) -> list[Fault]:
    try:
        return parse_faults(cfg.faults, cfg.resolved_duration)
    except FaultSpecError as exc:
        raise ConfigError(str(exc)) from None


def check_output(out: Path, force: bool) -> None:
    """Before any work: an earlier output is kept unless forced, and the output can be written."""
    if out.exists() and not force:
        raise RadarSlamError(f"{out} exists (use --force to replace it)")
    check_writable(out.parent)


def validate(cfg: SimulationConfig, out: Path, force: bool) -> None:
    """Everything that can be wrong with the request, checked before any work starts."""
    faults_of(cfg)
    check_output(out, force)


def build(cfg: SimulationConfig) -> tuple[Scenario, list[Fault]]:
    duration = cfg.resolved_duration
    faults = faults_of(cfg)
    if cfg.radar.kind is RadarKind.PHASER:
        phaser = cfg.radar.phaser
        ctx = BuildContext(
            phaser.range_max + 5.0, plan_transform=lambda plan: stop_and_go(plan, phaser)
        )
    else:
        params = radar_params(cfg)
        ctx = BuildContext(params.range_max + 10.0, wall_spacing=params.wall_spacing)
    return build_scenario(cfg.scenario, duration, _component_rng(cfg.seed, 1), ctx), faults


def sensor_records(
    cfg: SimulationConfig, scenario: Scenario, faults: list[Fault]
) -> list[tuple[int, Record]]:
    traj = scenario.trajectory
    records: list[Record] = [scene_truth(scenario)]
    records += sensors.ground_truth(traj, cfg.ground_truth_rate_hz)
    records += sensors.gyro(traj, cfg.gyro, faults, _component_rng(cfg.seed, 2))
    records += sensors.odometer(traj, cfg.odometer, faults, _component_rng(cfg.seed, 3))
    records += sensors.gnss(traj, cfg.gnss, faults, _component_rng(cfg.seed, 4))
    timed = [(round(r.t * NS), r) for r in records]
    timed.sort(key=lambda item: item[0])
    return timed


def radar_records(
    cfg: SimulationConfig, scenario: Scenario, faults: list[Fault]
) -> tuple[int, Iterator]:
    """(count, iterator of (log_time_ns, record)) produced lazily, one scan at a time."""
    if cfg.radar.kind is RadarKind.PHASER:
        phaser = PhaserRadar(cfg.radar.phaser, scenario.scene, scenario.trajectory, cfg.seed)
        plan = phaser.schedule()
        return len(plan), ((t, phaser.sweep(t, pid, pan, tilt)) for t, pid, pan, tilt in plan)
    radar = radar_sim.PanoramicRadar(
        radar_params(cfg), scenario.scene, scenario.trajectory, cfg.seed, cfg.radar.fidelity, faults
    )
    scans = [k for k in range(radar.n_scans) if not radar.is_blacked_out(k)]
    return len(scans), ((radar.scan_end_ns(k), radar.scan(k)) for k in scans)


@contextmanager
def atomic_output(out: Path, force: bool) -> Iterator[Path]:
    """A temporary path to write to; renamed onto `out` only if the block completes."""
    check_output(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        yield staging / out.name
        if out.exists():
            shutil.rmtree(out) if out.is_dir() else out.unlink()
        os.replace(staging / out.name, out)
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def simulate(
    cfg: SimulationConfig, out: Path, force: bool = False, progress: Progress | None = None
) -> SimulationResult:
    scenario, faults = build(cfg)
    with atomic_output(out, force) as tmp:
        pending = sensor_records(cfg, scenario, faults)
        n_radar, radar_stream = radar_records(cfg, scenario, faults)
        sample = None
        with BagWriter(tmp) as bag:
            i = 0
            for done, (log_ns, record) in enumerate(radar_stream, start=1):
                while i < len(pending) and pending[i][0] <= log_ns:
                    bag.write(pending[i][1], pending[i][0])
                    i += 1
                bag.write(record, log_ns)
                if isinstance(record, PolarScan) and done == max(1, n_radar // 2):
                    sample = record
                if progress:
                    progress(done, n_radar)
            for log_ns, record in pending[i:]:
                bag.write(record, log_ns)
        (tmp / SCENARIO_FILE).write_text(
            yaml.safe_dump(scenario_file(cfg, faults, n_radar), sort_keys=False)
        )
    return SimulationResult(out, scenario, n_radar, faults, sample)


def scenario_file(cfg: SimulationConfig, faults: list[Fault], n_radar: int) -> dict:
    """The resolved configuration plus the ground truth of every injected fault window."""
    return {
        "scenario": cfg.scenario.value,
        "seed": cfg.seed,
        "duration": cfg.resolved_duration,
        "radar_messages": n_radar,
        "faults": [f.as_dict() for f in faults],
        "config": cfg.model_dump(mode="json"),
    }
