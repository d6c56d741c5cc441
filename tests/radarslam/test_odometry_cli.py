import json

import numpy as np
import pytest

from radarslam.trajectory import Trajectory2D, compose, read_tum, write_tum
from tests.radarslam.test_cli import assert_one_line_error, run
from tests.viz.rrd import column_values, entity_rows


@pytest.fixture(scope="module")
def exp2_bag(tmp_path_factory):
    from radarslam.config import SimulationConfig
    from radarslam.simulation import simulate
    from sim.scenarios import ScenarioName

    out = tmp_path_factory.mktemp("odo") / "bag"
    simulate(SimulationConfig(scenario=ScenarioName.EXP2, seed=2, duration=14.0), out)
    return out


def test_odometry_then_evaluate(exp2_bag, tmp_path, capsys):
    est = tmp_path / "est.tum"
    code, out, _ = run(capsys, "odometry", exp2_bag, "--out", est)
    assert code == 0 and "14 poses" in out
    traj = read_tum(est)
    assert len(traj) == 14 and np.all(np.diff(traj.t) > 0)
    code, out, _ = run(capsys, "evaluate", est, "--gt", exp2_bag, "--json")
    assert code == 0
    report = json.loads(out)
    assert report["n_pairs"] == 13
    assert report["rotation"]["iqr"] < 0.024  # the paper's exp1 figure, far looser than exp2's
    assert report["dx"]["iqr"] < 0.23
    assert abs(report["dx"]["median"]) < 0.1
    assert report["ate_rmse_m"] < 1.0
    code, out, _ = run(capsys, "evaluate", est, "--gt", exp2_bag)
    assert code == 0 and "iqr" in out and "ATE RMSE" in out


def test_odometry_refuses_to_overwrite_and_bad_inputs(exp2_bag, tmp_path, capsys):
    est = tmp_path / "est.tum"
    est.write_text("keep")
    code, _, err = run(capsys, "odometry", exp2_bag, "--out", est)
    assert_one_line_error(code, err, "exists")
    assert est.read_text() == "keep"
    code, _, err = run(capsys, "odometry", tmp_path / "nothing", "--out", tmp_path / "x.tum")
    assert_one_line_error(code, err, "no such file")
    code, _, err = run(
        capsys, "odometry", exp2_bag, "--out", tmp_path / "x.tum", "--method", "sift"
    )
    assert_one_line_error(code, err, "sift")


def test_odometry_makes_the_folders_of_its_output_and_recording(exp2_bag, tmp_path, capsys):
    est, rrd = tmp_path / "results" / "run1" / "est.tum", tmp_path / "rec" / "new" / "odo.rrd"
    code, _, _ = run(capsys, "odometry", exp2_bag, "--out", est, "--rerun", rrd)
    assert code == 0 and len(read_tum(est)) == 14
    assert rrd.stat().st_size > 0


def test_a_recording_that_cannot_be_written_is_refused(exp2_bag, tmp_path, capsys):
    (tmp_path / "file").write_text("in the way")
    rrd = tmp_path / "file" / "odo.rrd"
    code, _, err = run(capsys, "odometry", exp2_bag, "--out", tmp_path / "x.tum", "--rerun", rrd)
    assert_one_line_error(code, err, "is not a folder")
    assert not (tmp_path / "x.tum").exists()


@pytest.mark.parametrize("command", ["odometry", "landmarks", "slam"])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(
    exp2_bag, tmp_path, capsys, monkeypatch, command
):
    import radarslam.odometry as odometry_module
    import radarslam.slam as slam_module

    def must_not_run(*args, **kwargs):
        raise AssertionError("the run started")

    monkeypatch.setattr(odometry_module.RadarOdometry, "process", must_not_run)
    monkeypatch.setattr(slam_module.SlamRun, "push", must_not_run)
    (tmp_path / "file").write_text("in the way")
    code, _, err = run(capsys, command, exp2_bag, "--out", tmp_path / "file" / "out")
    assert_one_line_error(code, err, "is not a folder")
    assert (tmp_path / "file").read_text() == "in the way"


def test_evaluate_rejects_bad_trajectories(exp2_bag, tmp_path, capsys):
    bad = tmp_path / "bad.tum"
    bad.write_text("0 1 2 3\n")
    code, _, err = run(capsys, "evaluate", bad, "--gt", exp2_bag)
    assert_one_line_error(code, err, "TUM")
    late = tmp_path / "late.tum"
    write_tum(late, compose(np.zeros((3, 3)), np.array([1000.0, 1001.0, 1002.0, 1003.0])))
    code, _, err = run(capsys, "evaluate", late, "--gt", exp2_bag)
    assert_one_line_error(code, err, "matches no scan")
    unordered = tmp_path / "unordered.tum"
    unordered.write_text("2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n")
    code, _, err = run(capsys, "evaluate", unordered, "--gt", exp2_bag)
    assert_one_line_error(code, err, "not increasing")


def test_tum_round_trip_and_composition(tmp_path):
    rel = np.array([[1.0, 0.0, np.pi / 2]] * 4)
    traj = compose(rel, np.arange(5.0))
    np.testing.assert_allclose([traj.x[-1], traj.y[-1]], [0.0, 0.0], atol=1e-12)  # a closed square
    write_tum(tmp_path / "t.tum", traj)
    back = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(back.relative(), traj.relative(), atol=1e-6)


def test_kitti_drift_of_a_known_scale_error():
    from radarslam.evaluation import kitti_drift

    t = np.arange(400.0)
    gt = compose(np.tile([2.0, 0.0, 0.0], (399, 1)), t)
    est = Trajectory2D(t, gt.x * 1.02, gt.y, gt.yaw)
    trans, rot, n = kitti_drift(est, gt)
    assert trans == pytest.approx(2.0, abs=1e-6) and rot == pytest.approx(0.0, abs=1e-9) and n > 0


def test_se2_alignment_recovers_a_rigid_offset_even_on_a_straight_line():
    from radarslam.evaluation import align_se2, ate_rpe

    t = np.arange(20.0)
    gt = Trajectory2D(t, 2.0 * t, np.zeros(20), np.zeros(20))
    c, s = np.cos(0.3), np.sin(0.3)
    est = Trajectory2D(t, c * gt.x - s * gt.y + 5, s * gt.x + c * gt.y - 2, gt.yaw + 0.3)
    aligned = align_se2(est, gt)
    np.testing.assert_allclose([aligned.x, aligned.y], [gt.x, gt.y], atol=1e-9)
    assert ate_rpe(est, gt)[0] == pytest.approx(0.0, abs=1e-9)


def test_rerun_recording_has_the_correlations_of_every_pair(exp2_bag, tmp_path, capsys):
    from radarslam.odometry import CORRELATION_HALF

    rrd = tmp_path / "odo.rrd"
    code, _, _ = run(capsys, "odometry", exp2_bag, "--out", tmp_path / "est.tum", "--rerun", rrd)
    assert code == 0
    rows = entity_rows(rrd)
    pairs = 13  # 14 scans
    assert rows["/radar/correlation/rotation"] == pairs
    assert rows["/radar/correlation/translation/image"] == pairs
    assert rows["/radar/correlation/translation/peak"] == pairs
    assert (
        rows["/series/odometry/psr/rotation"] == rows["/series/odometry/psr/translation"] == pairs
    )
    assert rows["/radar/polar"] == 14
    side = 2 * CORRELATION_HALF + 1
    formats = column_values(rrd, "/radar/correlation/translation/image", "Image:format")
    assert {(f[0]["width"], f[0]["height"]) for f in formats} == {(side, side)}
    abscissa = column_values(rrd, "/radar/correlation/rotation", "BarChart:abscissa")
    degrees = np.asarray(abscissa[0][0]["buffer"])
    assert len(degrees) == 360 and degrees.min() == -90.0 and degrees.max() < 90.0
    points = column_values(rrd, "/radar/correlation/translation/peak", "Points2D:positions")
    peaks = np.array([p[0] for p in points])  # (column, row) of the estimated shift
    assert np.all(np.abs(peaks - side / 2) < CORRELATION_HALF)  # a shift the crop shows
    assert np.all(peaks[:, 1] < side / 2)  # the vehicle drives forward: drawn up, as in the PPI
