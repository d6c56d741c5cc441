"""Scan Context place recognition on synthetic panoramic scans of point scatterers."""

import numpy as np
import pytest

from backend.place_recognition import (
    CellStatistic,
    PlaceRecognizer,
    ScanContextParams,
    column_shift_distance,
    scan_context,
    shift_distances,
)
from radarslam.types import PolarScan, PowerEncoding

N_RAYS = 400
N_BINS = 320
RANGE_RESOLUTION = 0.25  # m: 80 m of range
BEAM_SIGMA = np.deg2rad(1.0)
RANGE_SIGMA = 0.3  # m
FIELD = 400.0  # m, side of the square of scatterers
DENSITY = 0.02  # scatterers per square metre
SECTOR = np.deg2rad(6.0)  # default ScanContextParams: 60 sectors
KEYFRAME_SPACING = 20.0  # m along the path
N_KEYFRAMES = 9


def scatterers(seed: int = 0, origin=(0.0, 0.0)) -> np.ndarray:
    """[n, 3] x, y, amplitude (SNR 10 to 40 dB) over a FIELD x FIELD square."""
    rng = np.random.default_rng(seed)
    n = int(DENSITY * FIELD**2)
    xy = np.asarray(origin) + rng.uniform(-FIELD / 2, FIELD / 2, (n, 2))
    return np.column_stack([xy, 10.0 ** rng.uniform(1.0, 4.0, n)])


def render(
    points: np.ndarray, pose, seed: int = 0, even: bool = False, encoding=PowerEncoding.LINEAR
) -> PolarScan:
    """A panoramic scan seen from pose (x, y, yaw): gaussian blobs over exponential noise."""
    rng = np.random.default_rng(seed)
    x, y, yaw = pose
    azimuths = 2 * np.pi * (np.arange(N_RAYS) + 0.5) / N_RAYS - np.pi  # none on a sector edge
    if not even:
        azimuths = azimuths + rng.normal(0.0, np.deg2rad(0.1), N_RAYS)
    ranges = RANGE_RESOLUTION * np.arange(N_BINS)
    d = points[:, :2] - (x, y)
    r = np.hypot(d[:, 0], d[:, 1])
    seen = r < ranges[-1] + 4 * RANGE_SIGMA
    d, r, amplitude = d[seen], r[seen], points[seen, 2]
    bearing = np.arctan2(d[:, 1], d[:, 0]) - yaw
    d_az = np.angle(np.exp(1j * (azimuths[:, None] - bearing[None, :])))
    g_az = np.exp(-0.5 * (d_az / BEAM_SIGMA) ** 2) * amplitude[None, :]
    g_r = np.exp(-0.5 * ((ranges[None, :] - r[:, None]) / RANGE_SIGMA) ** 2)
    power = (g_az @ g_r + rng.exponential(1.0, (N_RAYS, N_BINS))).astype(np.float32)
    kwargs: dict = {}
    if encoding is PowerEncoding.DB_U8:
        lo, hi = -10.0, 50.0
        db = 10 * np.log10(power)
        power = np.clip(np.round((db - lo) / (hi - lo) * 255), 0, 255).astype(np.uint8)
        kwargs = {"encoding": encoding, "db_range": (lo, hi)}
    times = np.linspace(0.0, 0.25, N_RAYS)
    return PolarScan(0.0, azimuths, times, RANGE_RESOLUTION, power=power, **kwargs)


def path_poses():
    return [(KEYFRAME_SPACING * k - 80.0, 0.0, 0.0) for k in range(N_KEYFRAMES)]


@pytest.fixture(scope="module")
def world():
    return scatterers()


@pytest.fixture(scope="module")
def recognizer(world):
    rec = PlaceRecognizer(exclude_recent=0)
    for k, pose in enumerate(path_poses()):
        rec.add(100 + k, render(world, pose, seed=k))
    return rec


def test_descriptor_rolls_with_whole_sector_rotations_and_ring_key_does_not(world):
    base = scan_context(render(world, (0.0, 0.0, 0.0), even=True))
    # 3 sectors = 18 degrees = 20 rays: the rotated scan samples the same directions
    rotated = scan_context(render(world, (0.0, 0.0, 3 * SECTOR), even=True))
    # turning the vehicle left moves everything clockwise in the scan; only the noise differs
    rolled = np.roll(base.descriptor, -3, axis=1)
    np.testing.assert_allclose(rotated.descriptor, rolled, atol=0.15)
    assert np.mean(np.abs(rotated.descriptor - rolled)) < 0.02
    np.testing.assert_allclose(rotated.ring_key, base.ring_key, atol=0.01)
    assert base.descriptor.shape == (20, 60)
    assert base.descriptor.max() == pytest.approx(1.0)
    assert np.mean(base.descriptor > 0) > 0.5  # most cells see a scatterer


def test_shift_distance_is_zero_at_the_true_shift():
    rng = np.random.default_rng(3)
    a = rng.random((20, 60))
    d = shift_distances(np.roll(a, -7, axis=1), a)
    assert np.argmin(d) == 7 and d[7] == pytest.approx(0.0, abs=1e-6)
    assert np.min(np.delete(d, 7)) > 0.1
    distance, yaw = column_shift_distance(np.roll(a, -7, axis=1), a)
    assert distance == pytest.approx(0.0, abs=1e-6)
    assert yaw == pytest.approx(7 * SECTOR, abs=0.5 * SECTOR)


def test_empty_columns_do_not_count():
    a = np.zeros((4, 6))
    a[:, 0] = 1.0
    assert shift_distances(a, a)[0] == pytest.approx(0.0, abs=1e-6)
    assert shift_distances(a, np.zeros((4, 6)))[0] == 1.0


def test_db_u8_scans_give_the_same_descriptor(world):
    pose = (10.0, -5.0, 0.3)
    linear = scan_context(render(world, pose))
    u8 = scan_context(render(world, pose, encoding=PowerEncoding.DB_U8))
    # 60 dB over 255 codes: 0.24 dB steps; only the quantisation differs
    np.testing.assert_allclose(u8.descriptor, linear.descriptor, atol=0.03)


def test_same_place_turned_40_degrees_is_found_first_with_its_yaw(world, recognizer):
    target = 4
    x, y, _ = path_poses()[target]
    yaw = np.deg2rad(40.0)
    query = render(world, (x + 0.5, y - 0.3, yaw), seed=99)
    found = recognizer.query(query)
    assert found and found[0].keyframe_id == 100 + target
    assert abs(found[0].yaw_guess - yaw) < SECTOR
    assert found[0].distance < 0.6 * recognizer.distance_threshold
    # the neighbours 20 m away are farther, if returned at all
    assert all(c.distance > found[0].distance + 0.05 for c in found[1:])


def test_a_different_place_is_not_returned(recognizer):
    elsewhere = scatterers(seed=7, origin=(5000.0, 5000.0))
    query = render(elsewhere, (5000.0, 5000.0, 1.0), seed=98)
    assert recognizer.query(query) == []


def test_recent_keyframes_are_excluded(world):
    rec = PlaceRecognizer(exclude_recent=3)
    poses = path_poses()[:5]
    for k, pose in enumerate(poses):
        rec.add(k, render(world, pose, seed=k))
    query = render(world, poses[-1], seed=50)  # back at the newest keyframe's place
    assert all(c.keyframe_id < 2 for c in rec.query(query))
    assert rec.query(query, exclude_recent=0)[0].keyframe_id == 4
    old_place = render(world, poses[0], seed=51)
    assert rec.query(old_place)[0].keyframe_id == 0
    assert rec.query(old_place, exclude_recent=5) == []


def test_travelled_distance_exclusion(world):
    rec = PlaceRecognizer(exclude_recent=0, exclude_distance=50.0)
    for k, pose in enumerate(path_poses()[:5]):
        rec.add(k, render(world, pose, seed=k), travelled=KEYFRAME_SPACING * k)
    query = render(world, path_poses()[1], seed=52)
    assert rec.query(query, travelled=80.0)[0].keyframe_id == 1  # 60 m ago: eligible
    assert rec.query(query, travelled=60.0) == []  # keyframe 1 is 40 m ago, 0 is elsewhere
    assert rec.query(query, travelled=30.0) == []
    with pytest.raises(ValueError, match="must not decrease"):
        rec.add(9, query, travelled=10.0)


def test_mean_statistic_also_recognises_the_place(world):
    params = ScanContextParams(statistic=CellStatistic.MEAN)
    rec = PlaceRecognizer(params, exclude_recent=0)
    for k, pose in enumerate(path_poses()):
        rec.add(k, render(world, pose, seed=k))
    x, y, _ = path_poses()[6]
    found = rec.query(render(world, (x, y, -2.0), seed=97))
    assert found[0].keyframe_id == 6
    assert abs(found[0].yaw_guess - (-2.0)) < SECTOR
