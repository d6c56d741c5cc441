import subprocess
import sys

import pytest

from radarslam.cli import main


def run(capsys, *argv) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as exc:
        main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return int(exc.value.code), out, err


def assert_one_line_error(code, err, *fragments):
    assert code == 2
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("radarslam: error:")
    assert "Traceback" not in err
    for fragment in fragments:
        assert fragment in lines[0]


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "bag"
    subprocess.run(
        [
            sys.executable,
            "-m",
            "radarslam",
            "simulate",
            "exp2",
            "--out",
            str(out),
            "--duration",
            "4",
            "--faults",
            "radar_blackout@1-1.9",
        ],
        check=True,
        capture_output=True,
    )
    return out


def test_console_entry_simulate_then_info(small_bag, capsys):
    code, out, _ = run(capsys, "info", small_bag)
    assert code == 0
    assert "/radar/polar" in out and "radarslam_msgs/msg/PolarScan" in out
    assert "      3 msgs" in out  # 4 scans, one blacked out
    assert "rays per scan: 360" in out and "ground truth:  yes" in out
    assert "radar_blackout 1-1.9 s" in out


def test_simulate_with_plot_writes_a_quicklook(tmp_path, capsys):
    code, _out, _ = run(
        capsys, "simulate", "orchard", "--out", tmp_path / "o", "--duration", "3", "--plot"
    )
    assert code == 0
    png = tmp_path / "o" / "quicklook.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 50_000


def test_the_quicklook_of_a_phased_array_bag_shows_a_stop_and_its_xy_map(tmp_path, monkeypatch):
    import radarslam.quicklook as quicklook
    from radarslam.config import RadarKind, RadarOptions, SimulationConfig
    from radarslam.datasets import open_dataset
    from radarslam.simulation import simulate
    from sim.scenarios import ScenarioName

    bag = tmp_path / "phaser"
    radar = RadarOptions(kind=RadarKind.PHASER)
    simulate(SimulationConfig(scenario=ScenarioName.ORCHARD, duration=30.0, radar=radar), bag)
    shown = []
    monkeypatch.setattr(quicklook, "save_quicklook", lambda data, out: shown.append(data) or out)
    quicklook.quicklook_from_dataset(open_dataset(bag), tmp_path / "q.png")
    (data,) = shown
    assert data.scan_label == "phased-array stop 0, fused sweeps" and data.map_label == "XY map"
    assert data.polar_db.shape[0] == len(data.azimuths) == 341  # global angles -170..170 deg
    assert data.polar_db.max() == 0.0  # dB below the stop's peak
    assert data.ppi_db.shape == (260, 260) and data.scan_pose is not None


def test_info_plot(tmp_path, small_bag, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _out, _ = run(capsys, "info", small_bag, "--plot")
    assert code == 0 and (tmp_path / "bag_quicklook.png").is_file()


@pytest.mark.parametrize(
    "argv, fragments",
    [
        (["simulate", "moon", "--out", "x"], ["moon", "orchard", "exp4"]),
        (
            ["simulate", "orchard", "--out", "x", "--radar", "lidar"],
            ["lidar", "k2pi", "navtech", "phaser"],
        ),
        (["simulate", "orchard", "--out", "x", "--duration", "-5"], ["duration"]),
        (["simulate", "orchard", "--out", "x", "--duration", "0"], ["duration"]),
        (["simulate", "orchard", "--out", "x", "--faults", "gnss_outage@1-5,warp@3"], ["warp@3"]),
        (["simulate", "orchard", "--out", "x", "--fidelity", "best"], ["best"]),
        (["simulate", "orchard", "--out", "x", "--bogus"], ["--bogus"]),
        (["frobnicate"], ["frobnicate"]),
    ],
)
def test_bad_simulate_input_is_one_line_and_exit_2(tmp_path, capsys, monkeypatch, argv, fragments):
    monkeypatch.chdir(tmp_path)
    code, _, err = run(capsys, *argv)
    assert_one_line_error(code, err, *fragments)
    assert list(tmp_path.iterdir()) == []


def test_existing_output_needs_force_and_is_kept_until_replaced(tmp_path, capsys):
    out = tmp_path / "bag"
    out.mkdir()
    (out / "precious.txt").write_text("keep me")
    code, _, err = run(capsys, "simulate", "exp1", "--out", out, "--duration", "2")
    assert_one_line_error(code, err, "exists", "--force")
    assert (out / "precious.txt").read_text() == "keep me"
    code, _, _ = run(capsys, "simulate", "exp1", "--out", out, "--duration", "2", "--force")
    assert code == 0 and (out / "bag.mcap").is_file() and not (out / "precious.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag"]


@pytest.mark.parametrize("make", ["missing", "file", "empty_dir"])
def test_info_on_something_that_is_no_dataset(tmp_path, capsys, make):
    path = tmp_path / "thing"
    if make == "file":
        path.write_text("not a bag")
    elif make == "empty_dir":
        path.mkdir()
    code, _, err = run(capsys, "info", path)
    assert_one_line_error(code, err, str(path))


def test_failed_simulation_leaves_nothing_behind(tmp_path, capsys, monkeypatch):
    import radarslam.simulation as simulation

    def explode(*args, **kwargs):
        raise simulation.RadarSlamError("disk full")

    monkeypatch.setattr(simulation.BagWriter, "write", explode)
    code, _, err = run(capsys, "simulate", "exp1", "--out", tmp_path / "bag", "--duration", "2")
    assert_one_line_error(code, err, "disk full")
    assert list(tmp_path.iterdir()) == []


def test_help_exits_zero(capsys):
    code, out, _ = run(capsys, "--help")
    assert code == 0 and "simulate" in out and "info" in out and "demo" in out


def test_demo_runs_end_to_end(tmp_path, capsys, monkeypatch):
    import radarslam.demo as demo

    short = demo.DEMO_CONFIG.model_copy(update={"duration": 40.0, "faults": "gnss_outage@15-25"})
    monkeypatch.setattr(demo, "DEMO_CONFIG", short)
    code, out, _ = run(capsys, "demo", "--out", tmp_path / "d")
    assert code == 0
    names = {p.name for p in (tmp_path / "d").iterdir()}
    assert names == {"orchard", "slam", "demo.rrd", "trajectory.png"}
    assert (tmp_path / "d" / "slam" / "metrics.json").exists()
    lines = out.splitlines()
    for estimator in ("supervised", "graph", "ekf", "radar_odometry", "dead_reckoning"):
        row = next(line for line in lines if line.startswith(estimator))
        assert len(row.split()) == 4  # name, ATE, max, final
    assert "rerun " in out


def test_version_prints_the_installed_version_and_runs_nothing(capsys):
    from importlib.metadata import version

    code, out, err = run(capsys, "--version")
    assert code == 0 and err == ""
    assert out.strip() == f"radarslam {version('radarslam')}"


def test_the_cli_module_loads_no_heavy_library_before_a_command_needs_it():
    heavy = "{'numba', 'scipy.signal', 'scipy.ndimage'}"
    probe = f"import sys, radarslam.cli; print(sorted({heavy} & set(sys.modules)))"
    loaded = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True
    )
    assert loaded.stdout.strip() == "[]"
