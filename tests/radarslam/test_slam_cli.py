"""`radarslam slam` end to end on a short simulated orchard, and its bad-input handling."""

import json
import sys

import numpy as np
import pytest

from radarslam.config import SimulationConfig
from radarslam.simulation import simulate
from radarslam.trajectory import read_tum
from sim.scenarios import ScenarioName
from tests.radarslam.test_cli import assert_one_line_error, run
from tests.radarslam.test_navtech_readers import oxford_folder
from tests.viz.rrd import column_values, entity_rows

METRIC_KEYS = {"ate_rmse", "rpe", "kitti_t_pct", "kitti_r_deg_per_100m", "map_rmse"}


@pytest.fixture(scope="module")
def orchard_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("slam") / "bag"
    simulate(SimulationConfig(scenario=ScenarioName.ORCHARD, seed=5, duration=25.0), out)
    return out


def test_all_sensors_write_every_output_with_metrics(orchard_bag, tmp_path, capsys):
    out = tmp_path / "run"
    code, stdout, _ = run(capsys, "slam", orchard_bag, "--out", out)
    assert code == 0, stdout
    assert {p.name for p in out.iterdir()} >= {
        "trajectory.tum", "landmarks.csv", "config.yaml", "metrics.json", "summary.txt",
    }  # fmt: skip
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == 25  # one pose per radar scan
    metrics = json.loads((out / "metrics.json").read_text())
    assert METRIC_KEYS | {"association_precision"} <= set(metrics)
    assert metrics["ate_rmse"] < 0.5
    assert metrics["association_precision"] > 0.95
    assert metrics["map_rmse"] < 0.2
    assert "complete" in (out / "summary.txt").read_text()
    modes = (out / "modes.csv").read_text().splitlines()
    assert len(modes) == 26 and modes[0] == "t,mode" and modes[1].endswith("GRAPH")


def test_radar_blackout_hands_the_pose_to_the_ekf_and_back(tmp_path, capsys):
    bag = tmp_path / "bag"
    cfg = SimulationConfig(scenario=ScenarioName.ORCHARD, seed=3, duration=40.0,
                           faults="radar_blackout@15-25")  # fmt: skip
    simulate(cfg, bag)
    out = tmp_path / "run"
    code, _, _ = run(capsys, "slam", bag, "--out", out, "--sensors", "radar,gyro,odometer,gnss")
    assert code == 0
    rows = [line.split(",") for line in (out / "modes.csv").read_text().splitlines()[1:]]
    t = np.array([float(r[0]) for r in rows])
    modes = np.array([r[1] for r in rows])
    inside = (t > 18) & (t < 25)
    assert inside.sum() >= 5 and set(modes[inside]) <= {"EKF", "DEAD_RECKONING"}
    # Every scan before the blackout (the last is published at 14 s) keeps its graph pose: the
    # post-processing lets go of the scans it holds once the radar falls silent.
    before = t < 14.0
    np.testing.assert_allclose(t[before], np.arange(14) + 0.5)
    assert set(modes[before]) == {"GRAPH"}
    assert modes[-1] == "GRAPH" and modes[0] == "GRAPH"
    events = (out / "health_events.csv").read_text()
    assert "radar,ok,degraded" in events and "radar,degraded,failed" in events
    assert json.loads((out / "metrics.json").read_text())["ate_rmse"] < 0.5


def test_radar_only_and_batch_mode(orchard_bag, tmp_path, capsys):
    out = tmp_path / "radar"
    argv = ["--sensors", "radar", "--mode", "batch"]
    code, _, _ = run(capsys, "slam", orchard_bag, "--out", out, *argv)
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ate_rmse"] < 1.5
    assert metrics["map_rmse"] is None  # no trees without the landmarks stream
    assert not (out / "trajectory_smoothed.tum").exists()


def test_gnss_multipath_jumps_do_not_pull_the_trajectory(tmp_path, capsys):
    bag = tmp_path / "bag"
    cfg = SimulationConfig(scenario=ScenarioName.ORCHARD, seed=6, duration=25.0,
                           faults="gnss_multipath@8-14")  # fmt: skip
    simulate(cfg, bag)
    out = tmp_path / "run"
    code, _, _ = run(capsys, "slam", bag, "--out", out, "--sensors", "radar,gyro,odometer,gnss")
    assert code == 0
    assert json.loads((out / "metrics.json").read_text())["ate_rmse"] < 0.6


def test_interrupted_run_leaves_a_partial_trajectory(orchard_bag, tmp_path, capsys, monkeypatch):
    import radarslam.slam as slam

    real_push = slam.SlamRun.push

    def push(self, record):
        if self.scans >= 20:
            raise KeyboardInterrupt
        return real_push(self, record)

    monkeypatch.setattr(slam.SlamRun, "push", push)
    out = tmp_path / "run"
    code, _, _ = run(capsys, "slam", orchard_bag, "--out", out)
    assert code == 130
    assert 5 <= len(read_tum(out / "trajectory.tum")) < 20  # no more than was read
    assert "PARTIAL" in (out / "summary.txt").read_text()


@pytest.mark.parametrize(
    ("argv", "fragments"),
    [
        (["--sensors", "radar,lidar"], ["lidar", "gnss"]),
        (["--sensors", ""], ["no sensors"]),
        (["--mode", "fast"], ["fast"]),
    ],
)
def test_bad_options(orchard_bag, tmp_path, capsys, argv, fragments):
    code, _, err = run(capsys, "slam", orchard_bag, "--out", tmp_path / "x", *argv)
    assert_one_line_error(code, err, *fragments)
    assert not (tmp_path / "x").exists()


def test_a_stream_the_dataset_lacks(tmp_path, capsys):
    folder = oxford_folder(tmp_path / "oxford", n=3)
    code, _, err = run(capsys, "slam", folder, "--out", tmp_path / "x", "--sensors", "radar,gnss")
    assert_one_line_error(code, err, "gnss")
    assert not (tmp_path / "x").exists()


def test_radar_only_dataset_runs_without_ground_truth_metrics(tmp_path, capsys):
    folder = oxford_folder(tmp_path / "oxford", n=4)
    out = tmp_path / "x"
    code, _, _ = run(capsys, "slam", folder, "--out", out, "--sensors", "radar")
    assert code == 0
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == 4 and np.all(np.isfinite(traj.x))


def test_without_sensors_option_a_radar_only_dataset_fuses_what_it_has(tmp_path, capsys):
    folder = oxford_folder(tmp_path / "oxford", n=3)
    out = tmp_path / "x"
    code, _, err = run(capsys, "slam", folder, "--out", out)
    assert code == 0
    assert "fusing radar, landmarks; the dataset has no gyro, odometer, gnss" in err
    assert "sensors:   radar, landmarks " in (out / "summary.txt").read_text()
    assert len(read_tum(out / "trajectory.tum")) == 3


def test_without_sensors_option_a_dataset_without_radar_names_what_it_has(
    tmp_path, capsys, monkeypatch
):
    from radarslam.datasets.base import DatasetSummary, StreamInfo
    from radarslam.datasets.rosbag import BagDataset

    def summary(self):
        return DatasetSummary(self.path, "ros2-bag", 1.0, 0.0, [StreamInfo("/imu", "Imu", 5, 5.0)])

    monkeypatch.setattr(BagDataset, "summary", summary)
    monkeypatch.setattr(BagDataset, "detect", classmethod(lambda cls, path: True))
    (tmp_path / "bag").mkdir()
    code, _, err = run(capsys, "slam", tmp_path / "bag", "--out", tmp_path / "x")
    assert_one_line_error(code, err, "no panoramic or phased-array radar stream", "/imu")
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def phaser_bag(tmp_path_factory):
    from radarslam.config import RadarKind, RadarOptions

    out = tmp_path_factory.mktemp("slam") / "phaser"
    radar = RadarOptions(kind=RadarKind.PHASER)
    simulate(SimulationConfig(scenario=ScenarioName.ORCHARD, duration=200.0, radar=radar), out)
    return out


def test_the_phased_array_radar_makes_a_keyframe_of_each_stop_with_its_trees(
    phaser_bag, tmp_path, capsys
):
    out = tmp_path / "run"
    code, _, err = run(capsys, "slam", phaser_bag, "--out", out, "--rerun", tmp_path / "p.rrd")
    assert code == 0
    assert "fusing landmarks, gyro, odometer, gnss" in err and "without the EKF supervisor" in err
    traj = read_tum(out / "trajectory.tum")
    assert len(traj) == 6  # 6 stops of 39 sweeps in 200 s
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["association_precision"] >= 0.9 and metrics["map_rmse"] < 0.25
    assert "supervised: false" in (out / "config.yaml").read_text()
    assert entity_rows(tmp_path / "p.rrd")["/world/vehicle"] == 6


def test_the_phased_array_radar_without_gnss_maps_trees_from_its_stops(
    phaser_bag, tmp_path, capsys
):
    out = tmp_path / "run"
    code, _, _ = run(
        capsys, "slam", phaser_bag, "--out", out, "--sensors", "landmarks,gyro,odometer"
    )
    assert code == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["ate_rmse"] < 0.15 and metrics["map_rmse"] < 0.15
    assert len((out / "landmarks.csv").read_text().splitlines()) - 1 >= 5
    code, _, err = run(capsys, "slam", phaser_bag, "--out", tmp_path / "x", "--sensors", "radar")
    assert_one_line_error(code, err, "radar", "gives trees, not odometry")


def test_rerun_recording_has_one_vehicle_pose_per_output_pose(orchard_bag, tmp_path, capsys):
    from rerun.chunk import RrdReader

    out, rrd = tmp_path / "run", tmp_path / "run.rrd"
    code, _, _ = run(capsys, "slam", orchard_bag, "--out", out, "--rerun", rrd)
    assert code == 0
    store = RrdReader(rrd).store()
    paths = set(store.schema().entity_paths())
    assert {"/world/vehicle", "/world/trajectory/ground_truth", "/radar/polar"} <= paths
    assert {"/series/nis/gyro", "/series/nis/gnss", "/series/timing/update"} <= paths
    rows = entity_rows(rrd)
    assert rows["/world/vehicle"] == len(read_tum(out / "trajectory.tum"))
    scans = 25
    assert rows["/radar/correlation/rotation"] == scans - 1  # one per registered pair
    assert rows["/radar/correlation/translation/image"] == scans - 1
    assert rows["/series/odometry/psr/translation"] == scans - 1
    assert rows["/radar/ppi/image"] == rows["/radar/ppi/detections"] == scans  # landmarks on
    trees = column_values(rrd, "/radar/ppi/detections", "Points2D:positions")
    assert min(len(t) for t in trees) > 0


def test_bad_rerun_target(orchard_bag, tmp_path, capsys):
    code, _, err = run(capsys, "slam", orchard_bag, "--out", tmp_path / "x", "--rerun", "x.txt")
    assert_one_line_error(code, err, "--rerun", ".rrd")
    assert not (tmp_path / "x").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the display check is Linux's")
def test_spawning_a_viewer_without_a_display_is_one_line_before_any_work(
    orchard_bag, tmp_path, capsys, monkeypatch
):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, _, err = run(capsys, "slam", orchard_bag, "--out", tmp_path / "x", "--rerun", "spawn")
    assert_one_line_error(code, err, "--rerun spawn", "no display", "FILE.rrd")
    assert not (tmp_path / "x").exists()
