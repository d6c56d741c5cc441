import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from skimage.io import imsave

from radarslam.datasets import open_dataset
from radarslam.errors import DatasetError
from radarslam.types import GroundTruthPose, PolarScan

SAMPLE = Path(
    os.environ.get(
        "RADARSLAM_OXFORD_SAMPLE", Path(__file__).resolve().parents[3] / "shared/data/oxford-sample"
    )
)
needs_sample = pytest.mark.skipif(not SAMPLE.is_dir(), reason="Oxford sample data not present")


def oxford_png(
    path: Path, t0_us: int, n_bins: int = 3768, counts=None, zero_encoder=False, step_us=625
):
    rows = 400
    image = np.zeros((rows, 11 + n_bins), np.uint8)
    stamps = (t0_us + step_us * np.arange(rows)).astype("<i8")
    image[:, :8] = stamps.view(np.uint8).reshape(rows, 8)
    enc = (np.arange(rows) * 14 if counts is None else counts).astype("<u2")
    if not zero_encoder:
        image[:, 8:10] = enc.view(np.uint8).reshape(rows, 2)
    image[:, 10] = 255
    image[:, 11:] = np.random.default_rng(0).integers(0, 60, (rows, n_bins))
    imsave(path, image, check_contrast=False)


def oxford_folder(root: Path, n: int = 3, **kw) -> Path:
    (root / "radar").mkdir(parents=True)
    stamps = [1_600_000_000_000_000 + 250_000 * k for k in range(n)]
    for s in stamps:
        oxford_png(root / "radar" / f"{s}.png", s, **kw)
    (root / "radar.timestamps").write_text("".join(f"{s} 1\n" for s in stamps))
    return root


def test_synthetic_oxford_folder_converts_azimuth_to_counter_clockwise(tmp_path):
    reader = open_dataset(oxford_folder(tmp_path / "ox"))
    scans = [r for r in reader.records() if isinstance(r, PolarScan)]
    assert len(scans) == 3 and scans[0].power.shape == (400, 3768)
    az = np.unwrap(scans[0].azimuths)
    assert az[1] - az[0] == pytest.approx(-14 / 5600 * 2 * np.pi)  # clockwise sensor: decreasing
    assert scans[0].range_offset == pytest.approx(0.5 * 0.0432)
    assert scans[0].ray_times[1] - scans[0].ray_times[0] == pytest.approx(625e-6, abs=1e-6)


@pytest.mark.parametrize("damage, message", [
    ("truncate", "cannot read PNG"), ("text", "cannot read PNG"),
    ("width", "columns, expected 3779"),
    ("zero_encoder", "encoder bytes are zero"), ("backwards", "not increasing"),
])  # fmt: skip
def test_bad_oxford_files_give_one_clear_error(tmp_path, damage, message):
    root = oxford_folder(tmp_path / "ox")
    victim = sorted((root / "radar").glob("*.png"))[1]
    stamp = int(victim.stem)
    if damage == "truncate":
        victim.write_bytes(victim.read_bytes()[:500])
    elif damage == "text":
        victim.write_text("not a png")
    elif damage == "width":
        oxford_png(victim, stamp, n_bins=3000)
    elif damage == "zero_encoder":
        oxford_png(victim, stamp, zero_encoder=True)
    elif damage == "backwards":
        oxford_png(victim, stamp, step_us=-10)
    with pytest.raises(DatasetError, match=message):
        list(open_dataset(root).records())


def test_ground_truth_that_matches_no_scan(tmp_path):
    root = oxford_folder(tmp_path / "ox")
    (root / "gt").mkdir()
    (root / "gt" / "radar_odometry.csv").write_text(
        "source_timestamp,destination_timestamp,x,y,z,roll,pitch,yaw,source_radar_timestamp,"
        "destination_radar_timestamp\n1,0,1.0,0.0,0,0,0,0.0,1000250000,1000000000\n"
    )
    with pytest.raises(DatasetError, match="matches no scan"):
        list(open_dataset(root).records())


@needs_sample
def test_real_oxford_sample_reads_and_validates():
    reader = open_dataset(SAMPLE)
    records = list(reader.records())
    scans = [r for r in records if isinstance(r, PolarScan)]
    truth = [r for r in records if isinstance(r, GroundTruthPose)]
    assert len(scans) == 2 and len(truth) == 2
    assert scans[0].power.shape == (400, 3768) and scans[0].t == pytest.approx(1547131050.856549)
    assert np.all(np.diff(scans[0].ray_times) > 0)
    # GT row: x 0.864929 forward, y 0.004842 right, yaw 0.001772 about z down.
    assert truth[1].x - truth[0].x == pytest.approx(0.864929)
    assert truth[1].y - truth[0].y == pytest.approx(-0.004842)
    assert truth[1].yaw - truth[0].yaw == pytest.approx(-0.001772)


@needs_sample
def test_real_oxford_odometry_matches_the_ground_truth(tmp_path, capsys):
    from tests.radarslam.test_cli import run

    code, _, _ = run(capsys, "odometry", SAMPLE, "--out", tmp_path / "ox.tum")
    assert code == 0
    code, out, _ = run(capsys, "evaluate", tmp_path / "ox.tum", "--gt", SAMPLE, "--json")
    import json

    report = json.loads(out)
    assert report["n_pairs"] == 1
    assert abs(report["dx"]["mean"]) < 0.1 and abs(report["dy"]["mean"]) < 0.05
    assert abs(report["rotation"]["mean"]) < 5e-3


@needs_sample
def test_sample_copy_with_a_broken_scan(tmp_path):
    root = tmp_path / "copy"
    shutil.copytree(SAMPLE, root)
    victim = sorted((root / "radar").glob("*.png"))[0]
    victim.chmod(0o644)
    victim.write_bytes(victim.read_bytes()[:1000])
    with pytest.raises(DatasetError, match="cannot read PNG"):
        list(open_dataset(root).records())


def test_mulran_folder_with_global_pose(tmp_path):
    root = tmp_path / "mulran"
    (root / "polar_oxford_form").mkdir(parents=True)
    stamps = [1_566_000_000_000_000_000 + 250_000_000 * k for k in range(3)]
    for s in stamps:
        oxford_png(root / "polar_oxford_form" / f"{s}.png", s, n_bins=3360, step_us=625_000)
    rows = []
    for k, s in enumerate(stamps):
        yaw = 0.1 * k
        c, sn = np.cos(yaw), np.sin(yaw)
        rows.append([s, c, -sn, 0, 100 + k, sn, c, 0, 200 + 2 * k, 0, 0, 1, 5])
    np.savetxt(root / "global_pose.csv", np.array(rows), delimiter=",", fmt=["%d"] + ["%.10g"] * 12)
    records = list(open_dataset(root).records())
    scans = [r for r in records if isinstance(r, PolarScan)]
    truth = [r for r in records if isinstance(r, GroundTruthPose)]
    assert (
        len(scans) == 3
        and scans[0].power.shape == (400, 3360)
        and scans[0].range_resolution == 0.05952
    )
    assert [round(t.yaw, 6) for t in truth] == [0.0, 0.1, 0.2]
    assert truth[2].x == pytest.approx(2.0) and truth[2].y == pytest.approx(4.0)


def test_boreas_folder_picks_the_bin_size_by_date(tmp_path):
    root = tmp_path / "boreas"
    (root / "radar").mkdir(parents=True)
    (root / "applanix").mkdir()
    old, new = 1_600_000_000_000_000, 1_640_000_000_000_000
    oxford_png(root / "radar" / f"{old}.png", old, n_bins=3360)
    oxford_png(root / "radar" / f"{new}.png", new, n_bins=6848)
    scans = [r for r in open_dataset(root).records() if isinstance(r, PolarScan)]
    assert [s.range_resolution for s in scans] == [0.0596, 0.04381]


def test_radiate_folder(tmp_path):
    root = tmp_path / "radiate"
    (root / "Navtech_Polar").mkdir(parents=True)
    for k in range(2):
        imsave(
            root / "Navtech_Polar" / f"{k + 1:06d}.png",
            np.full((576, 400), 9, np.uint8),
            check_contrast=False,
        )
    (root / "Navtech_Polar.txt").write_text(
        "Frame: 000001 Time: 1574859771.500000\nFrame: 000002 Time: 1574859771.750000\n"
    )
    scans = [r for r in open_dataset(root).records() if isinstance(r, PolarScan)]
    assert len(scans) == 2 and scans[0].power.shape == (400, 576)
    assert scans[1].t == pytest.approx(1574859771.75)
    (root / "Navtech_Polar.txt").write_text("Frame: 000001 Time: 5.0\nFrame: 000002 Time: 4.0\n")
    with pytest.raises(DatasetError, match="not increasing"):
        list(open_dataset(root).records())


def test_odometry_cli_on_a_broken_folder_is_one_line_and_leaves_no_output(tmp_path, capsys):
    from tests.radarslam.test_cli import assert_one_line_error, run

    root = oxford_folder(tmp_path / "ox")
    victim = sorted((root / "radar").glob("*.png"))[2]
    victim.write_bytes(victim.read_bytes()[:300])
    code, _, err = run(capsys, "odometry", root, "--out", tmp_path / "est.tum")
    assert_one_line_error(code, err, "cannot read PNG", victim.name)
    assert not any(p.name.endswith(".tum") or ".partial" in p.name for p in tmp_path.iterdir())
