"""A gyro bias step: the back-end follows it against the radar and the gyro's health says so.

While the radar sees, its yaw outweighs a biased gyro's; the tracking pays off when the gyro has
to carry the heading alone, here through a 10 s radar blackout after the step."""

import pytest

from radarslam.config import Sensor, SimulationConfig, SlamConfig
from radarslam.simulation import simulate
from radarslam.slam import run_slam
from sim.scenarios import ScenarioName

SENSORS = [Sensor.RADAR, Sensor.GYRO, Sensor.ODOMETER]


@pytest.fixture(scope="module")
def bias_step_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("bias") / "bag"
    faults = "gyro_bias_step@15:0.02,radar_blackout@25-35"
    cfg = SimulationConfig(scenario=ScenarioName.ORCHARD, seed=4, duration=45.0, faults=faults)
    simulate(cfg, out)
    return out


def _run(bag, out, track: bool):
    cfg = SlamConfig(sensors=SENSORS, track_gyro_bias=track)
    return run_slam(bag, out, cfg)


def test_a_bias_step_is_followed_and_reported(bias_step_bag, tmp_path):
    tracked = _run(bias_step_bag, tmp_path / "tracked", True)
    plain = _run(bias_step_bag, tmp_path / "plain", False)
    assert tracked.counters["gyro_bias_steps"] == 1
    assert plain.counters["gyro_bias_steps"] == 0
    assert tracked.metrics["ate_rmse"] < 0.5 * plain.metrics["ate_rmse"]
    gyro = [e for e in tracked.events if e.sensor == "gyro" and e.old_state == "ok"]
    assert gyro and 15.0 < gyro[0].t < 15.0 + 5.0
    assert "bias step of +0.0" in gyro[0].reason
    assert not [e for e in plain.events if e.sensor == "gyro"]
