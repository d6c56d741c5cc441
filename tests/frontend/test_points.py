"""Point targets: centroids of compact returns in a polar scan, and the pair's motion from them."""

import numpy as np
import pytest

import frontend.odometry as odometry_module
from frontend.odometry import OdometryParams, RadarOdometry
from frontend.peaks import parabola_vertex
from frontend.rotation import (
    PointParams,
    PointTargets,
    _compact_peaks,
    point_targets,
    refine_motion,
)
from sim.motion import MotionParams, MotionSegment, simulate_motion
from sim.radar import K2PI, PanoramicRadar
from sim.scenarios import BuildContext, ScenarioName, build_scenario

N_RAYS, N_BINS, DR = 360, 300, 0.3
BEAM = np.deg2rad(3.0)  # one-way -3 dB width
FLOOR_DB = 6.0


def two_way_beam(off: np.ndarray) -> np.ndarray:
    """sinc^4: band-limited, like the two-way pattern of a uniform aperture."""
    return np.sinc(0.886 * off / BEAM) ** 4


def range_kernel(off_bins: np.ndarray) -> np.ndarray:
    return np.sinc(off_bins / 3.0) ** 4


def jittered_azimuths(seed: int = 0, jitter_deg: float = 0.05) -> np.ndarray:
    rng = np.random.default_rng(seed)
    nominal = 2 * np.pi * np.arange(N_RAYS) / N_RAYS
    return np.angle(np.exp(1j * (nominal + np.deg2rad(jitter_deg) * rng.standard_normal(N_RAYS))))


def polar_level(targets, azimuths: np.ndarray) -> np.ndarray:
    """dB above the floor of noise-free returns (range m, bearing rad, power in floor units)."""
    ranges = DR * np.arange(N_BINS)
    power = np.zeros((N_RAYS, N_BINS))
    for r, bearing, p in targets:
        across = np.angle(np.exp(1j * (azimuths - bearing)))
        near = np.abs(across) < 3 * BEAM
        beam = np.where(near, two_way_beam(across), 0.0)
        power += p * beam[:, None] * range_kernel((ranges - r) / DR)[None, :]
    return (10 * np.log10(1.0 + power)).astype(np.float32)


def random_targets(rng, n: int):
    """Targets 15 degrees apart (clear of each other and of the start of the revolution), each
    at its own fraction of a ray and of a bin."""
    bearing = np.deg2rad(15.0) * (1 + np.arange(n)) + rng.uniform(-0.5, 0.5, n) * 2 * np.pi / N_RAYS
    r = rng.uniform(20.0, 80.0, n)
    return list(zip(r, np.angle(np.exp(1j * bearing)), 10 ** rng.uniform(3.0, 5.0, n), strict=True))


def extract(level, azimuths, ray_times=None, t_ref=0.5):
    times = (np.arange(N_RAYS) + 0.5) / N_RAYS if ray_times is None else ray_times
    return point_targets(level, azimuths, times, t_ref, DR, 0.0, FLOOR_DB)


def nearest(points: PointTargets, r: float, bearing: float) -> int:
    x, y = points.range * np.cos(points.azimuth), points.range * np.sin(points.azimuth)
    return int(np.argmin(np.hypot(x - r * np.cos(bearing), y - r * np.sin(bearing))))


@pytest.mark.parametrize("jitter_deg", [0.0, 0.05])
def test_centroids_are_unbiased_between_uneven_rays_and_bins(jitter_deg):
    """Wherever a target falls between the rays and bins its position comes out exactly on even
    rays, and to a few hundredths of a milliradian between irregular ones; the three-point
    parabola in dB is off by much more."""
    azimuths = jittered_azimuths(jitter_deg=jitter_deg)
    targets = random_targets(np.random.default_rng(1), 23)
    level = polar_level(targets, azimuths)
    found = extract(level, azimuths)
    assert len(found) == len(targets)
    bearing_errors, range_errors, parabola_errors = [], [], []
    for r, bearing, _ in targets:
        i = nearest(found, r, bearing)
        bearing_errors.append(np.angle(np.exp(1j * (found.azimuth[i] - bearing))))
        range_errors.append(found.range[i] - r)
        col, ray = (
            round(r / DR),
            int(np.argmin(np.abs(np.angle(np.exp(1j * (azimuths - bearing)))))),
        )
        ray += int(np.argmax(level[ray - 1 : ray + 2, col])) - 1
        d = parabola_vertex(*(level[ray + k, col] for k in (-1, 0, 1)))
        parabola = azimuths[ray] + d * (2 * np.pi / N_RAYS)
        parabola_errors.append(np.angle(np.exp(1j * (parabola - bearing))))
    if jitter_deg == 0.0:
        assert np.max(np.abs(bearing_errors)) < 1e-6
    else:
        assert np.std(bearing_errors) < 3e-5 and np.max(np.abs(bearing_errors)) < 8e-5
    assert np.max(np.abs(range_errors)) < 1e-3
    assert np.max(np.abs(parabola_errors)) > 10 * np.max(np.abs(bearing_errors))


def test_a_wall_is_not_a_point_target_but_a_pole_beside_it_is():
    azimuths = jittered_azimuths(jitter_deg=0.0)
    wall = [(40.0, b, 1e4) for b in np.linspace(1.0, 1.3, 40)]  # 17 degrees at one range
    level = polar_level([*wall, (60.0, 1.15, 1e4)], azimuths)
    found = extract(level, azimuths)
    assert len(found) == 1
    assert found.range[0] == pytest.approx(60.0, abs=0.01)


def compact_cells_by_definition(level: np.ndarray, p: PointParams) -> set[tuple[int, int]]:
    k, found = p.reach, set()
    for r in range(k + 2, level.shape[0] - k - 2):
        for c in range(k, level.shape[1] - k):
            peak = level[r, c]
            low = peak - p.contrast_db
            if (
                peak >= p.min_level_db
                and peak >= level[r - 2 : r + 3, c - 2 : c + 3].max()
                and max(level[r - k, c], level[r + k, c], level[r, c - k], level[r, c + k]) <= low
            ):
                found.add((r, c))
    return found


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_compact_peaks_are_the_cells_the_definition_gives(dtype):
    rng = np.random.default_rng(4)
    level = np.round(rng.exponential(6.0, (60, 50)), 1).astype(dtype)  # ties on the plateaus
    p = PointParams()
    ray, col = _compact_peaks(level, p)
    expected = compact_cells_by_definition(level, p)
    assert len(expected) > 5
    assert set(zip(ray.tolist(), col.tolist(), strict=True)) == expected
    assert np.all(np.diff(ray * level.shape[1] + col) > 0)  # row-major, as np.nonzero


def test_a_return_across_the_start_of_the_revolution_is_skipped():
    """Its first rays were taken a revolution after its last ones."""
    azimuths = jittered_azimuths(jitter_deg=0.0)
    level = polar_level([(30.0, 0.0, 1e4), (30.0, np.pi, 1e4)], azimuths)
    found = extract(level, azimuths)
    assert len(found) == 1
    assert found.azimuth[0] == pytest.approx(np.pi, abs=1e-4)


def test_a_target_is_timed_where_the_beam_crossed_it():
    azimuths = jittered_azimuths(jitter_deg=0.0)
    step = 2 * np.pi / N_RAYS
    level = polar_level([(30.0, 100.25 * step, 1e4)], azimuths)
    found = extract(level, azimuths, t_ref=0.0)
    assert found.dt[0] == pytest.approx((100.25 + 0.5) / N_RAYS, abs=1e-4)


def test_weaker_targets_are_given_larger_variances():
    azimuths = jittered_azimuths(jitter_deg=0.0)
    level = polar_level([(30.0, 1.0, 1e3), (30.0, 2.0, 1e5)], azimuths)
    found = extract(level, azimuths)
    weak, strong = np.argsort(found.azimuth)
    assert found.azimuth_var[weak] > 10 * found.azimuth_var[strong]
    assert found.range_var[weak] > 10 * found.range_var[strong]


# --- the pair's motion --------------------------------------------------------------------

REVOLUTION = 1.0


def sensor_pose(velocity, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and yaw after dt at a constant body velocity (vx, vy, yaw rate): on an arc."""
    vx, vy, w = velocity
    yaw = w * dt
    safe = np.where(np.abs(yaw) > 1e-12, yaw, 1.0)
    along = np.where(np.abs(yaw) > 1e-12, np.sin(yaw) / safe, 1.0)
    across = np.where(np.abs(yaw) > 1e-12, (1 - np.cos(yaw)) / safe, 0.0)
    return np.column_stack([along * vx - across * vy, across * vx + along * vy]) * dt[:, None], yaw


def observe(world: np.ndarray, t0: float, velocity, sigma: float, rng) -> PointTargets:
    """The world points as a counter-clockwise antenna starting at t0 sees them from a sensor at
    the origin at t0 + REVOLUTION / 2 moving at `velocity` (vx, vy, yaw rate), with noise."""
    t_mid = t0 + REVOLUTION / 2
    dt = np.zeros(len(world))
    for _ in range(20):  # the time the beam points at each one, by fixed-point iteration
        sensor, yaw = sensor_pose(velocity, dt)
        rel = world - sensor
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])
        azimuth = np.mod(np.arctan2(local[:, 1], local[:, 0]), 2 * np.pi)
        dt = t0 + azimuth / (2 * np.pi) * REVOLUTION - t_mid
    rng_noise = rng.standard_normal((2, len(world)))
    r = np.hypot(*local.T) + sigma * rng_noise[0]
    azimuth = azimuth + sigma / np.hypot(*local.T) * rng_noise[1]
    var = np.full(len(world), sigma**2)
    return PointTargets(r, azimuth, dt, var, var / r**2)


def scene(rng, n: int = 30) -> np.ndarray:
    r, a = rng.uniform(8.0, 90.0, n), rng.uniform(-np.pi, np.pi, n)
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


def moved(world: np.ndarray, motion) -> np.ndarray:
    """World points in the frame of a sensor that moved by motion = (dx, dy, dyaw)."""
    dx, dy, yaw = motion
    c, s = np.cos(yaw), np.sin(yaw)
    rel = world - (dx, dy)
    return np.column_stack([c * rel[:, 0] + s * rel[:, 1], -s * rel[:, 0] + c * rel[:, 1]])


def pair(rng, velocity, world=None, sigma=0.002):
    world = scene(rng) if world is None else world
    position, yaw = sensor_pose(velocity, np.array([REVOLUTION]))
    truth = (float(position[0, 0]), float(position[0, 1]), float(yaw[0]))
    previous = observe(world, 0.0, velocity, sigma, rng)
    current = observe(moved(world, truth), REVOLUTION, velocity, sigma, rng)
    return previous, current, truth


@pytest.mark.parametrize(
    "velocity", [(2.0, 0.0, 0.0), (5.0, 0.3, 0.2), (0.0, 0.0, -0.5), (1.0, 0.0, 0.45)]
)
def test_refined_motion_recovers_a_moving_turning_pair(velocity):
    """From the centimetres-off motion of the correlations, both scans de-skewed along the arc
    (a U-turn of 2.2 m radius is the last case)."""
    rng = np.random.default_rng(2)
    previous, current, truth = pair(rng, velocity)
    start = (truth[0] + 0.04, truth[1] - 0.03, truth[2] + 8e-4)
    fit = refine_motion(previous, current, start, REVOLUTION)
    assert fit is not None
    assert fit.motion[0] == pytest.approx(truth[0], abs=2e-3)
    assert fit.motion[1] == pytest.approx(truth[1], abs=2e-3)
    assert fit.motion[2] == pytest.approx(truth[2], abs=3e-5)
    assert fit.n_matches > len(previous) // 2  # the rest too close to others to match


def test_a_point_that_moved_is_left_out():
    rng = np.random.default_rng(3)
    world = scene(rng)
    previous, current, truth = pair(rng, (2.0, 0.0, 0.0), world)
    static = refine_motion(previous, current, truth, REVOLUTION)
    car = np.argmin(np.hypot(*world.T))  # the nearest point, which weighs most in the yaw
    current.range[car] += 0.3
    fit = refine_motion(previous, current, truth, REVOLUTION)
    assert fit is not None and static is not None
    assert fit.motion[2] == pytest.approx(truth[2], abs=3e-5)
    assert fit.n_matches == static.n_matches - 1


def test_too_few_points_give_no_motion():
    rng = np.random.default_rng(4)
    previous, current, truth = pair(
        rng, (2.0, 0.0, 0.0), scene(rng, n=PointParams().min_matches - 1)
    )
    assert refine_motion(previous, current, tuple(truth), REVOLUTION) is None


def test_the_fit_covariance_is_its_noise_scaled_by_the_model_error():
    """With no model error (synthetic points: exact de-skew, unbiased centroids) the yaw sigma
    of a fit is the scatter of its yaw over noise draws; the default scales it by its yaw factor."""
    honest, scaled = PointParams(model_error=(1.0, 1.0, 1.0)), PointParams()
    z = []
    for seed in range(40):
        previous, current, truth = pair(np.random.default_rng([5, seed]), (3.0, 0.0, 0.1))
        fit = refine_motion(previous, current, truth, REVOLUTION, honest)
        assert fit is not None
        z.append((fit.motion[2] - truth[2]) / np.sqrt(fit.covariance[2, 2]))
        default = refine_motion(previous, current, truth, REVOLUTION, scaled)
        assert default is not None
        ratio = np.sqrt(np.diag(default.covariance) / np.diag(fit.covariance))
        assert ratio == pytest.approx(scaled.model_error)
    assert 0.7 < np.sqrt(np.mean(np.square(z))) < 1.4


def drive_among_poles(params: OdometryParams | None = None, n_scans: int = 8):
    """Errors (dx, dyaw) of the pairs of a slow drive across exp2's parking lot, and for each
    pair whether it kept the correlations' translation."""
    lot = build_scenario(ScenarioName.EXP2, 60.0, np.random.default_rng([0, 1]), BuildContext(110))
    start = (float(lot.trajectory.x[2000]), float(lot.trajectory.y[2000]), 0.0)
    drive = [MotionSegment(n_scans + 2, 2.0, 1e-3)]
    traj = simulate_motion(drive, 10, MotionParams(smoothing_s=0), np.random.default_rng(0), start)
    radar, odometry = PanoramicRadar(K2PI, lot.scene, traj, seed=5), RadarOdometry(params)
    errors, unrefined = [], []
    for k in range(n_scans):
        rel = odometry.process(radar.scan(k))
        if rel is not None:
            x0, y0, a0 = traj.pose_at(rel.t0)
            x1, y1, a1 = traj.pose_at(rel.t1)
            dx = np.cos(a0) * (x1 - x0) + np.sin(a0) * (y1 - y0)
            errors.append((rel.dx - dx, rel.dyaw - (a1 - a0)))
            found = odometry.diagnostics(rel)
            unrefined.append(found is not None and found.translation.dx == rel.dx)
    return np.abs(np.array(errors)), np.array(unrefined)


def test_odometry_among_poles_is_pinned_by_them():
    """A parking lot (exp2's scene): light poles 30 m apart give the yaw to a few 1e-5 rad and
    the step to millimetres, where the maps' correlations alone are off by up to 3e-4 rad."""
    errors, unrefined = drive_among_poles()
    dx_error, yaw_error = errors.T
    assert len(errors) == 7 and not unrefined.any()
    assert np.max(yaw_error) < 1e-4 and np.median(yaw_error) < 5e-5
    assert np.max(dx_error) < 3e-3


def test_a_fit_no_finer_than_the_correlations_is_left_out():
    """The same drive, the fit's covariance taken 1000x wider: the correlations' motion stays."""
    errors, unrefined = drive_among_poles(
        OdometryParams(points=PointParams(model_error=(1e3, 1e3, 1e3)))
    )
    assert len(errors) == 7 and unrefined.all()
    assert np.median(errors[:, 1]) > 1e-4  # what the points pinned to a few 1e-5 rad


def test_each_scan_is_searched_for_point_targets_once(monkeypatch):
    """A scan is the current one of a pair and the previous one of the next."""
    calls = []

    def counted(*args, **kwargs):
        calls.append(args[3])  # the scan's time
        return point_targets(*args, **kwargs)

    monkeypatch.setattr(odometry_module, "point_targets", counted)
    drive_among_poles(n_scans=5)
    assert len(calls) == len(set(calls)) == 5
