import numpy as np
import pytest

from sim.phaser import PhaserParams, PhaserRadar, array_factor, element_phase_step
from sim.radar import C
from tests.conftest import point_scene, straight


@pytest.mark.parametrize("steer", [-60.0, -25.0, 0.0, 10.0, 45.0, 70.0])
def test_main_lobe_peak_is_at_the_commanded_angle(steer):
    p = PhaserParams()
    grid = np.arange(-90.0, 90.0, 0.05)
    pattern = np.abs(array_factor(grid, np.array([steer]), p))[0]
    assert grid[np.argmax(pattern)] == pytest.approx(steer, abs=0.05)
    assert pattern.max() == pytest.approx(1.0, abs=1e-9)


def test_phase_step_per_element():
    p = PhaserParams()
    assert element_phase_step(30.0, p) == pytest.approx(2 * np.pi * 10e9 * 0.014 * 0.5 / C)


def test_sweep_puts_a_target_at_its_bearing_and_range():
    p = PhaserParams(pan_deg=(0, 0, 15), tilt_deg=(0, 0, 5), mount_offset=(0.0, 0.0))
    bearing, rng_m = np.deg2rad(20.0), 6.0
    scene = point_scene([(rng_m * np.cos(bearing), rng_m * np.sin(bearing))], rcs=1.0)
    radar = PhaserRadar(p, scene, straight(0.0, 10.0), seed=1)
    sweep = radar.sweep(0, 0, pan=0, tilt=0)
    power = np.abs(sweep.data) ** 2
    row, col = np.unravel_index(np.argmax(power), power.shape)
    assert sweep.steering_deg[row] == pytest.approx(20.0, abs=1.0)
    assert abs(col - rng_m / p.range_resolution) <= 0.5
    assert sweep.data.shape == (161, p.n_bins)


def test_pan_rotates_the_field_of_view():
    p = PhaserParams(mount_offset=(0.0, 0.0))
    scene = point_scene([(0.0, 5.0)], rcs=1.0)  # 90 degrees left
    radar = PhaserRadar(p, scene, straight(0.0, 10.0), seed=2)
    sweep = radar.sweep(0, 0, pan=90, tilt=0)
    row = np.unravel_index(np.argmax(np.abs(sweep.data)), sweep.data.shape)[0]
    assert sweep.steering_deg[row] == pytest.approx(0.0, abs=1.0)
