"""Configuration: one pydantic model per component, validated from CLI options or YAML."""

from __future__ import annotations

from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field

from sim.phaser import PhaserParams
from sim.radar import Fidelity
from sim.scenarios import PRESETS, ScenarioName
from sim.sensors import GnssParams, GyroParams, OdometerParams


class RadarKind(StrEnum):
    K2PI = "k2pi"
    NAVTECH = "navtech"
    PHASER = "phaser"


class RadarOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: RadarKind = RadarKind.K2PI
    fidelity: Fidelity = Fidelity.SPECTRUM
    multipath: bool = False  # double-bounce ghosts
    doppler: bool = False  # ego-motion Doppler range shift
    phaser: PhaserParams = PhaserParams()


class SimulationConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    scenario: ScenarioName = ScenarioName.ORCHARD
    seed: int = Field(default=0, ge=0)
    duration: float | None = Field(default=None, gt=0.0, description="s; None uses the preset's")
    faults: str = ""
    radar: RadarOptions = RadarOptions()
    gyro: GyroParams = GyroParams()
    odometer: OdometerParams = OdometerParams()
    gnss: GnssParams = GnssParams()
    ground_truth_rate_hz: float = Field(default=100.0, gt=0.0)

    @property
    def resolved_duration(self) -> float:
        return (
            self.duration if self.duration is not None else PRESETS[self.scenario].default_duration
        )
