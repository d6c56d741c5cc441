import numpy as np
import pytest

from sim.motion import MotionParams, MotionSegment, simulate_motion


def test_constant_turn_closes_a_circle_of_radius_v_over_omega():
    period = 25.0
    v, omega = 2.0, 2 * np.pi / period
    traj = simulate_motion(
        [MotionSegment(period, v, omega)],
        period,
        MotionParams(smoothing_s=0.0),
        np.random.default_rng(0),
    )
    assert traj.x[-1] == pytest.approx(0.0, abs=1e-6) and traj.y[-1] == pytest.approx(0.0, abs=1e-6)
    center = np.array([0.0, v / omega])
    radius = np.hypot(traj.x - center[0], traj.y - center[1])
    np.testing.assert_allclose(radius, v / omega, rtol=1e-4)


def test_heading_update_and_chord_direction_follow_eq_6():
    rng = np.random.default_rng(1)
    segments = [MotionSegment(2.0, rng.uniform(0.5, 3), rng.uniform(-0.5, 0.5)) for _ in range(10)]
    traj = simulate_motion(segments, 20.0, MotionParams(dt=0.05, smoothing_s=0.0), rng)
    phi = np.diff(traj.yaw)
    np.testing.assert_allclose(phi, traj.yaw_rate[:-1] * 0.05, atol=1e-12)
    chord = np.arctan2(np.diff(traj.y), np.diff(traj.x))
    moving = traj.speed[:-1] > 0
    expected = traj.yaw[:-1] + phi / 2
    np.testing.assert_allclose(np.angle(np.exp(1j * (chord - expected)))[moving], 0.0, atol=1e-9)


def test_slip_decorrelates_translation_from_heading():
    sigma = 0.05
    traj = simulate_motion(
        [MotionSegment(200.0, 3.0)],
        200.0,
        MotionParams(slip_sigma=sigma, smoothing_s=0.0),
        np.random.default_rng(2),
    )
    travel_dir = np.arctan2(np.diff(traj.y), np.diff(traj.x))
    beta = np.angle(np.exp(1j * (travel_dir - traj.yaw[:-1])))
    assert np.std(beta) == pytest.approx(sigma, rel=0.25)
    assert np.allclose(traj.yaw, 0.0)


def test_profiles_cycle_to_fill_the_duration_and_distance_integrates_speed():
    traj = simulate_motion(
        [MotionSegment(1.0, 1.0), MotionSegment(1.0, 3.0)],
        10.0,
        MotionParams(smoothing_s=0.0),
        np.random.default_rng(3),
    )
    assert traj.duration == pytest.approx(10.0)
    assert traj.distance[-1] == pytest.approx(20.0, rel=1e-9)
