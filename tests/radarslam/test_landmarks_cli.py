"""`radarslam landmarks` on simulated bags, and the scoring against true trees."""

import csv
import json

import numpy as np
import pytest

from radarslam.config import RadarKind, RadarOptions, SimulationConfig
from radarslam.landmark_eval import (
    ScoreAccumulator,
    SweepVisibility,
    match_to_truth,
    visible_landmarks,
)
from radarslam.landmarks import PHASER_MAP_EXTENT, PHASER_MAP_RESOLUTION, PPI_PIXELS
from radarslam.simulation import simulate
from radarslam.types import SceneTruth
from sim.radar import OCCLUSION_CELLS
from sim.scenarios import ScenarioName
from tests.radarslam.test_cli import assert_one_line_error, run
from tests.viz.rrd import column_values, entity_rows


def bag(tmp_path_factory, radar: RadarKind, duration: float):
    out = tmp_path_factory.mktemp(f"lm_{radar.value}") / "bag"
    cfg = SimulationConfig(
        scenario=ScenarioName.ORCHARD, seed=4, duration=duration, radar=RadarOptions(kind=radar)
    )
    simulate(cfg, out)
    return out


@pytest.fixture(scope="module")
def k2pi_bag(tmp_path_factory):
    return bag(tmp_path_factory, RadarKind.K2PI, 12.0)


@pytest.fixture(scope="module")
def phaser_bag(tmp_path_factory):
    return bag(tmp_path_factory, RadarKind.PHASER, 60.0)


def read_csv(path):
    with path.open() as f:
        return list(csv.DictReader(f))


def test_k2pi_orchard_trees_are_scored_against_the_truth(k2pi_bag, tmp_path, capsys):
    out = tmp_path / "trees.csv"
    code, stdout, _ = run(capsys, "landmarks", k2pi_bag, "--out", out, "--json")
    assert code == 0
    rows = read_csv(out)
    assert {int(r["scan"]) for r in rows} == set(range(12))
    r, b = np.array([[float(r["range"]), float(r["bearing"])] for r in rows]).T
    x = np.array([float(r["x"]) for r in rows])
    assert np.allclose(x, r * np.cos(b), atol=1e-3)
    scores = json.loads(stdout[stdout.index("{") :])
    assert scores["per_scan"]["precision"] > 0.9
    assert scores["map"]["precision"] > 0.9 and scores["map"]["recall"] > 0.8
    assert scores["map"]["rmse_m"] < 0.1
    mapped = read_csv(tmp_path / "trees_map.csv")
    assert len(mapped) == scores["map"]["detections"]


def test_phaser_stops_become_tree_observations(phaser_bag, tmp_path, capsys):
    out = tmp_path / "trees.csv"
    code, stdout, _ = run(capsys, "landmarks", phaser_bag, "--out", out)
    assert code == 0
    stops = {r["scan"] for r in read_csv(out)}
    assert len(stops) >= 2  # one observation set per stop of the vehicle
    assert "precision" in stdout


def test_existing_output_is_kept(k2pi_bag, tmp_path, capsys):
    out = tmp_path / "trees.csv"
    out.write_text("mine")
    code, _, err = run(capsys, "landmarks", k2pi_bag, "--out", out)
    assert_one_line_error(code, err, "exists")
    assert out.read_text() == "mine"


def test_a_dataset_without_radar_names_what_it_has(tmp_path, capsys, monkeypatch):
    from radarslam.datasets.base import DatasetSummary, StreamInfo
    from radarslam.datasets.rosbag import BagDataset

    def summary(self):
        return DatasetSummary(self.path, "ros2-bag", 1.0, 0.0, [StreamInfo("/imu", "Imu", 5, 5.0)])

    monkeypatch.setattr(BagDataset, "summary", summary)
    (tmp_path / "bag").mkdir()
    (tmp_path / "bag" / "metadata.yaml").write_text("x")
    monkeypatch.setattr(BagDataset, "detect", classmethod(lambda cls, path: True))
    code, _, err = run(capsys, "landmarks", tmp_path / "bag", "--out", tmp_path / "t.csv")
    assert_one_line_error(code, err, "no radar scans", "/imu")
    assert not (tmp_path / "t.csv").exists()


def truth(xy, radius=0.1, walls=()):
    xy = np.asarray(xy, float)
    n = len(xy)
    walls = np.asarray(walls, float).reshape(-1, 4)
    return SceneTruth(np.arange(n), xy, np.full(n, radius), ["trunk"] * n, walls)


def test_visibility_hides_trees_behind_trunks_and_walls_and_outside_the_view():
    t = truth([(5, 0), (10, 0), (0, 6), (0, -6), (-8, 0)], walls=[(-2, -8, 2, -8)])
    t.landmark_xy[3] = (0, -9)  # behind the wall
    pose = np.array([0.0, 0.0, 0.0])
    assert visible_landmarks(t, pose, 1.0, 20.0).tolist() == [0, 2, 4]
    assert visible_landmarks(t, pose, 1.0, 20.0, max_bearing=np.radians(120)).tolist() == [0, 2]
    assert visible_landmarks(t, pose, 6.5, 20.0).tolist() == [4]


def test_matching_is_one_to_one_within_tolerance_and_scores_add_up():
    trees = np.array([[0.0, 0.0], [3.0, 0.0], [6.0, 0.0]])
    seen = np.array([[0.1, 0.0], [0.2, 0.0], [3.0, 0.5], [9.0, 0.0]])
    det, true = match_to_truth(seen, trees)
    assert sorted(zip(det.tolist(), true.tolist(), strict=True)) == [(0, 0), (2, 1)]
    acc = ScoreAccumulator()
    acc.add(seen, trees, visible=np.array([0, 1, 2]))
    s = acc.score()
    assert (s.detections, s.true_positives, s.visible, s.visible_found) == (4, 2, 3, 2)
    assert s.precision == 0.5 and s.recall == pytest.approx(2 / 3)
    assert s.rmse_m == pytest.approx(np.sqrt((0.1**2 + 0.5**2) / 2))


@pytest.mark.parametrize("command", ["landmarks", "odometry"])
def test_rerun_recording_of_odometry_and_landmarks(k2pi_bag, tmp_path, capsys, command):
    from rerun.chunk import RrdReader

    out = tmp_path / ("trees.csv" if command == "landmarks" else "est.tum")
    rrd = tmp_path / "run.rrd"
    code, _, _ = run(capsys, command, k2pi_bag, "--out", out, "--rerun", rrd)
    assert code == 0
    chunks = [c for c in RrdReader(rrd).store().stream().to_chunks() if not c.is_static]
    scans = sum(c.num_rows for c in chunks if c.entity_path == "/radar/polar")
    assert scans == 12  # one polar image per scan of the 12 s bag


def test_landmarks_rerun_shows_each_scan_as_a_ppi_with_its_trees(k2pi_bag, tmp_path, capsys):
    out, rrd = tmp_path / "trees.csv", tmp_path / "run.rrd"
    code, _, _ = run(capsys, "landmarks", k2pi_bag, "--out", out, "--rerun", rrd)
    assert code == 0
    rows = entity_rows(rrd)
    assert rows["/radar/ppi/image"] == rows["/radar/ppi/detections"] == 12
    trees_per_scan = np.bincount([int(r["scan"]) for r in read_csv(out)], minlength=12)
    points = column_values(rrd, "/radar/ppi/detections", "Points2D:positions")
    assert [len(p) for p in points] == trees_per_scan.tolist()  # every tree, on its scan
    pixels = np.concatenate([np.asarray(p) for p in points])
    assert np.all((pixels > 0) & (pixels < PPI_PIXELS))  # inside the image


def test_rerun_every_thins_out_the_images_only(k2pi_bag, tmp_path, capsys):
    out, rrd = tmp_path / "trees.csv", tmp_path / "run.rrd"
    argv = ["--rerun", rrd, "--rerun-every", "5"]
    code, _, _ = run(capsys, "landmarks", k2pi_bag, "--out", out, *argv)
    assert code == 0
    rows = entity_rows(rrd)
    assert rows["/radar/ppi/image"] == rows["/radar/polar"] == 3  # scans 0, 5 and 10
    assert rows["/world/observations"] == 12


def test_phaser_rerun_shows_the_fused_xy_map_with_the_trees(phaser_bag, tmp_path, capsys):
    out, rrd = tmp_path / "trees.csv", tmp_path / "run.rrd"
    code, _, _ = run(capsys, "landmarks", phaser_bag, "--out", out, "--rerun", rrd)
    assert code == 0
    stops = read_csv(out)
    n_stops = len({r["scan"] for r in stops})
    rows = entity_rows(rrd)
    assert rows["/radar/phaser/image"] == rows["/radar/phaser/detections"] >= n_stops
    points = column_values(rrd, "/radar/phaser/detections", "Points2D:positions")
    assert sum(len(p) for p in points) == len(stops)
    side = round((PHASER_MAP_EXTENT[1] - PHASER_MAP_EXTENT[0]) / PHASER_MAP_RESOLUTION)
    pixels = np.concatenate([np.asarray(p) for p in points])
    assert np.all((pixels > 0) & (pixels < side))


def test_ppi_view_builds_one_geometry_and_draws_a_target_under_its_detection():
    """A real sensor's azimuths jitter from scan to scan; the display PPI must not rebuild its
    cached geometry for that, and a target must land where `log_ppi` draws its detection."""
    from radarslam.landmarks import PpiView
    from radarslam.types import PolarScan
    from viz.rerun_log import ppi_pixels

    n_rays, bin_size, target = 400, 0.0438, np.array([10.0, 5.0])
    view, rng = PpiView(25.0), np.random.default_rng(0)
    for k in range(3):
        azimuths = np.angle(np.exp(1j * (np.arange(n_rays) * 2 * np.pi / n_rays + 0.01 * k)))
        azimuths += rng.normal(0.0, 0.002, n_rays)
        power = np.ones((n_rays, 1000), np.float32)
        ray = np.argmin(np.abs(np.angle(np.exp(1j * (azimuths - np.arctan2(*target[::-1]))))))
        power[ray, round(np.hypot(*target) / bin_size)] = 1e6
        image = view.image(PolarScan(0.0, azimuths, np.zeros(n_rays), bin_size, power=power))
        row, col = np.unravel_index(np.argmax(image), image.shape)
        np.testing.assert_allclose(
            ppi_pixels(target[None], image.shape, view.extent), [[col + 0.5, row + 0.5]], atol=1.0
        )
    assert image.shape == (PPI_PIXELS, PPI_PIXELS) and len(view.cache._cache) == 1


def test_sweep_visibility_judges_each_tree_from_where_the_beam_passed_it():
    """A trunk at 10 m hides a tree at 20 m from the origin, but not from 1 m to the left, where
    the radar was when its beam swept forward; the tree behind stays hidden from the origin."""
    t = truth([(10, 0), (20, 0), (-20, 0), (-10, 0)], radius=0.2)
    assert visible_landmarks(t, np.zeros(3), 1.0, 25.0).tolist() == [0, 3]
    poses = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])  # sector 0 looks forward, 1 backward
    got = SweepVisibility(t).visible(poses, np.array([0.0, np.pi]), 1.0, 25.0)
    assert got.tolist() == [0, 1, 3]


def test_sweep_visibility_casts_shadows_like_the_simulator():
    """A line of sight grazing a trunk's edge lies in an occlusion cell the trunk touches, so the
    simulator renders the tree behind it 15 dB down: not visible, though the exact disc misses."""
    cell = 2 * np.pi / OCCLUSION_CELLS
    gap = 0.2 / 10 + 0.1 * cell  # just clear of the 0.2 m trunk at 10 m, within its cell
    t = truth([(10, 0), (20 * np.cos(gap), 20 * np.sin(gap))], radius=0.2)
    assert visible_landmarks(t, np.zeros(3), 1.0, 25.0).tolist() == [0, 1]
    hidden = SweepVisibility(t).visible(np.zeros((1, 3)), np.zeros(1), 1.0, 25.0)
    assert hidden.tolist() == [0]
