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


class Sensor(StrEnum):
    """Streams that can enter the factor graph."""

    RADAR = "radar"  # radar odometry between consecutive scans
    LANDMARKS = "landmarks"  # trees seen by the radar
    GYRO = "gyro"
    ODOMETER = "odometer"
    GNSS = "gnss"


class GraphMode(StrEnum):
    ONLINE = "online"  # iSAM2, one update per keyframe
    BATCH = "batch"  # Levenberg-Marquardt over the whole graph at the end


class RobustKernel(StrEnum):
    NONE = "none"
    HUBER = "huber"
    CAUCHY = "cauchy"
    DCS = "dcs"
    GEMAN_MCCLURE = "geman_mcclure"
    TUKEY = "tukey"


class AssociationConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    gate_probability: float = Field(default=0.99, gt=0.0, lt=1.0)
    confirm_sightings: int = Field(default=3, ge=1)
    confirm_window: int = Field(default=5, ge=1)
    landmark_sigma: float = Field(default=0.15, gt=0.0, description="m, of a mapped tree")
    max_observations: int = Field(
        default=20, ge=1, description="nearest trees per keyframe matched against the map"
    )


class LoopClosureConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    enabled: bool = True
    place_every: int = Field(default=5, ge=1, description="keyframes between stored places")
    exclude_recent: int = Field(default=60, ge=1, description="keyframes too recent for a loop")
    max_descriptor_distance: float = Field(default=0.25, gt=0.0)
    # On simulated orchards true matches register at PSR 6.7-8.4 and aliased ones (the next
    # tree, the next row) mostly below 6.2; the back-end's gate catches the rest.
    min_quality: float = Field(default=7.0, ge=0.0, description="PSR of the verification")


class SlamConfig(BaseModel):
    """The back-end: which streams it fuses, how robustly, and how it solves."""

    model_config = ConfigDict(extra="forbid")

    sensors: list[Sensor] = list(Sensor)
    mode: GraphMode = GraphMode.ONLINE
    supervised: bool = True  # an EKF carries the pose when the graph's inputs degrade
    odometry_kernel: RobustKernel = RobustKernel.HUBER
    gnss_kernel: RobustKernel = RobustKernel.CAUCHY
    landmark_kernel: RobustKernel = RobustKernel.CAUCHY
    gyro_kernel: RobustKernel = RobustKernel.NONE
    track_gyro_bias: bool = True  # follow the gyro bias (and its steps) against the radar yaw
    gnss_lever_arm: tuple[float, float] = (0.0, 0.0)  # antenna in the vehicle frame, m
    gnss_min_sigma: float = Field(default=0.3, gt=0.0, description="m: floor on a fix's sigma")
    late_buffer_s: float = Field(default=0.3, ge=0.0, description="how late a sample may arrive")
    anchor_min_spread: float = Field(default=10.0, gt=0.0, description="m of GNSS track to anchor")
    deskew: bool = True  # radar odometry corrects motion distortion (slower, more accurate)
    radar_postprocess: bool = True  # the paper's filters on the radar pairs (4 scans of lag)
    max_trees: int = Field(default=10, ge=1, description="nearest matched trees per keyframe")
    association: AssociationConfig = AssociationConfig()
    loop_closure: LoopClosureConfig = LoopClosureConfig()
