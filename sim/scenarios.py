"""Scenario presets: a motion plan plus the scene generated around the path it produces.

`exp1`-`exp4` mirror the four experiments of the K2Pi paper (at one scan per second their default
durations give 98, 275, 478 and 451 scans); `orchard` follows tree rows with U-turns at the
headlands.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from sim import scenes
from sim.motion import MotionParams, MotionSegment, Trajectory, simulate_motion
from sim.scenes import Scene


class ScenarioName(StrEnum):
    ORCHARD = "orchard"
    URBAN = "urban"
    NATURAL = "natural"
    PARKING = "parking"
    EXP1 = "exp1"
    EXP2 = "exp2"
    EXP3 = "exp3"
    EXP4 = "exp4"


@dataclass
class Scenario:
    name: str
    scene: Scene
    trajectory: Trajectory


PlanTransform = Callable[[list[MotionSegment]], list[MotionSegment]]


@dataclass(frozen=True)
class BuildContext:
    margin: float  # how far around the path the scene extends (the radar's range), m
    motion_dt: float = 0.01
    plan_transform: PlanTransform | None = None  # e.g. stop-and-go for the phased array
    wall_spacing: float = 0.25  # m between wall scatterers (match the radar's range resolution)

    def drive(self, plan, duration, rng, smoothing_s=1.0, start=(0.0, 0.0, 0.0)) -> Trajectory:
        plan = self.plan_transform(list(plan)) if self.plan_transform else plan
        return simulate_motion(
            plan, duration, MotionParams(dt=self.motion_dt, smoothing_s=smoothing_s), rng, start
        )


@dataclass(frozen=True)
class Preset:
    default_duration: float
    build: Callable[[np.random.Generator, float, BuildContext], Scenario]
    description: str


ROW_SPACING = 4.5
ORCHARD_ROW_LENGTH = 100.0
EXTRA_ROWS = 6  # rows beyond the driven alleys, seen by the radar


def _uturn(speed: float, radius: float, left: bool) -> MotionSegment:
    return MotionSegment(np.pi * radius / speed, speed, (1 if left else -1) * speed / radius)


def orchard_plan(speed: float = 1.5, row_length: float = ORCHARD_ROW_LENGTH, margin: float = 4.0):
    """Drive an alley, U-turn into the next one, alternating left and right turns."""
    straight = MotionSegment((row_length + 2 * margin) / speed, speed)
    return [
        straight,
        _uturn(1.0, ROW_SPACING / 2, True),
        straight,
        _uturn(1.0, ROW_SPACING / 2, False),
    ]


def _finish(name, scene_builder, traj: Trajectory, clearance: float) -> Scenario:
    scene = scene_builder.build(name).without_points_near(traj.xy(), clearance)
    return Scenario(name, scene, traj)


def _bbox(traj: Trajectory, margin: float):
    return (traj.x.min() - margin, traj.y.min() - margin), (
        traj.x.max() + margin,
        traj.y.max() + margin,
    )


def build_orchard(rng, duration, ctx: BuildContext) -> Scenario:
    traj = ctx.drive(orchard_plan(), duration, rng, start=(-4.0, ROW_SPACING / 2, 0.0))
    last_alley = int(np.ceil(traj.y.max() / ROW_SPACING))
    rows = range(-EXTRA_ROWS, last_alley + 1 + EXTRA_ROWS)
    return _finish("orchard", scenes.orchard(rng, rows, ORCHARD_ROW_LENGTH), traj, 1.2)


def wander_plan(rng, duration: float, speed: tuple[float, float], max_yaw_rate: float):
    """Random smooth driving: segments of random speed and gentle turns."""
    plan, total = [], 0.0
    while total < duration:
        seg = MotionSegment(
            rng.uniform(3.0, 10.0), rng.uniform(*speed), rng.uniform(-1, 1) * max_yaw_rate
        )
        plan.append(seg)
        total += seg.duration
    return plan


def build_natural(rng, duration, ctx: BuildContext, speed=(2.0, 4.0)) -> Scenario:
    traj = ctx.drive(wander_plan(rng, duration, speed, 0.15), duration, rng, smoothing_s=2.0)
    return _finish("natural", scenes.natural(rng, _bbox(traj, ctx.margin)), traj, 3.0)


def build_parking(rng, duration, ctx: BuildContext, lot_length: float = 150.0) -> Scenario:
    """Lanes of a lot driven back and forth at below 3 m/s."""
    v = 2.2
    lane = MotionSegment(lot_length / v, v)
    plan = [lane, _uturn(1.5, 6.0, True), lane, _uturn(1.5, 6.0, False)]
    traj = ctx.drive(plan, duration, rng)
    lanes = np.unique(np.round(traj.y / 12.0) * 12.0)
    return _finish(
        "parking", scenes.parking(rng, _bbox(traj, ctx.margin), lanes, ctx.wall_spacing), traj, 3.0
    )


def build_exp2(rng, duration, ctx: BuildContext) -> Scenario:
    """Rectilinear and slow: a straight lane, speed varying below 3 m/s, almost no rotation."""
    plan = [
        MotionSegment(rng.uniform(8, 20), rng.uniform(1.2, 2.8), rng.normal(0, 2e-4))
        for _ in range(60)
    ]
    traj = ctx.drive(plan, duration, rng, smoothing_s=2.0)
    return _finish(
        "exp2",
        scenes.parking(rng, _bbox(traj, ctx.margin), np.array([0.0]), ctx.wall_spacing),
        traj,
        3.0,
    )


def street_plan(rng, duration: float, style: scenes.CityStyle, speed: tuple[float, float]):
    """Random drive on the street grid: straight blocks and 90-degree turns at intersections."""
    radius, turn_speed = 6.0, 3.5
    plan: list[MotionSegment] = []
    pending = 0.0  # length of the previous turn's arc already driven into this block
    while sum(s.duration for s in plan) < duration:
        v = rng.uniform(*speed)
        turn = int(rng.choice([0, 0, 1, -1]))
        plan.append(MotionSegment((style.block - pending - (radius if turn else 0.0)) / v, v))
        if turn:
            plan.append(
                MotionSegment(
                    0.5 * np.pi * radius / turn_speed, turn_speed, turn * turn_speed / radius
                )
            )
        pending = radius if turn else 0.0
    return plan


def build_city(rng, duration, ctx: BuildContext, style, speed, name) -> Scenario:
    traj = ctx.drive(street_plan(rng, duration, style, speed), duration, rng)
    return _finish(
        name, scenes.city(rng, _bbox(traj, ctx.margin), style, ctx.wall_spacing), traj, 2.5
    )


PRESETS: dict[ScenarioName, Preset] = {
    ScenarioName.ORCHARD: Preset(300.0, build_orchard, "orchard rows, row-following with U-turns"),
    ScenarioName.URBAN: Preset(
        120.0,
        lambda r, d, c: build_city(r, d, c, scenes.RESIDENTIAL, (6.0, 10.0), "urban"),
        "residential street grid",
    ),
    ScenarioName.NATURAL: Preset(120.0, build_natural, "irregular trees, rocks and bushes"),
    ScenarioName.PARKING: Preset(120.0, build_parking, "open lot with few features"),
    ScenarioName.EXP1: Preset(98.0, build_natural, "paper exp1: natural, 98 scans"),
    ScenarioName.EXP2: Preset(275.0, build_exp2, "paper exp2: parking, rectilinear, below 3 m/s"),
    ScenarioName.EXP3: Preset(
        478.0,
        lambda r, d, c: build_city(r, d, c, scenes.RESIDENTIAL, (3.0, 6.0), "exp3"),
        "paper exp3: urban residential, 478 scans",
    ),
    ScenarioName.EXP4: Preset(
        451.0,
        lambda r, d, c: build_city(r, d, c, scenes.INDUSTRIAL, (3.0, 6.0), "exp4"),
        "paper exp4: semi-industrial, 451 scans",
    ),
}


def build_scenario(
    name: ScenarioName, duration: float, rng: np.random.Generator, ctx: BuildContext
) -> Scenario:
    return PRESETS[name].build(rng, duration, ctx)
