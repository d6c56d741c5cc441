"""The Rerun logging layer: .rrd files written through RerunSink and read back, the NullSink
stand-in, make_sink's choices, the pure geometry helpers and the lazy import of rerun."""

from __future__ import annotations

import inspect
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from radarslam.types import FmcwParams, LandmarkObservations, PolarScan, PoseEstimate
from viz import rerun_log
from viz.rerun_log import (
    NullSink,
    RerunSink,
    Sink,
    covariance_axes,
    ellipse_outlines,
    make_sink,
    ppi_pixels,
    robot_to_world,
    split_by_tag,
    surface_pixels,
    to_u8,
    xy_map_pixels,
    xy_map_view,
)

N_SCANS = 20
PHASER_EXTENT = (-2.5, 2.5, -2.0, 2.0)  # x_min, x_max, y_min, y_max of a 50 x 40 XY map
MODES = ["GRAPH"] * 8 + ["EKF"] * 6 + ["DEAD_RECKONING"] * 6
WALL_T0 = 1.7e9


def _pose(k: int) -> PoseEstimate:
    return PoseEstimate(0.25 * k, 1.5 * k, 0.1 * k**1.5, 0.05 * k, np.diag([0.04, 0.09, 0.01]))


def _polar_scan(t: float) -> PolarScan:
    n_rays, n_bins = 64, 300
    azimuths = np.linspace(0.0, 2.0 * np.pi, n_rays, endpoint=False)
    power = np.random.default_rng(0).exponential(1.0, (n_rays, n_bins)).astype(np.float32)
    power[:, 100] = 1e4
    return PolarScan(t, azimuths, np.full(n_rays, t), 0.1, power=power)


def _observations(t: float) -> LandmarkObservations:
    bearing = np.array([0.3, -1.0, 2.0])
    return LandmarkObservations(
        t, bearing, np.array([5.0, 8.0, 12.0]), np.tile(np.diag([1e-4, 0.01]), (3, 1, 1))
    )


def _workload(sink: Sink, n_scans: int = N_SCANS) -> None:
    trees = np.array([[5.0, 3.0], [12.0, -4.0], [20.0, 6.0]])
    tree_cov = np.array([[[0.2, 0.05], [0.05, 0.1]]] * 3)
    for k in range(n_scans):
        pose = _pose(k)
        sink.set_time(k, pose.t, wall=WALL_T0 + pose.t)
        sink.log_pose(pose, MODES[k % len(MODES)])
        sink.log_ground_truth(pose.x + 0.1, pose.y - 0.1, pose.yaw)
        sink.log_gnss(pose.x + 0.5, pose.y, accepted=k % 5 != 0)
        sink.log_tree_map(trees, tree_cov)
        matched = np.array([[5.0, 3.0], [np.nan, np.nan], [20.0, 6.0]])
        sink.log_observations(pose, _observations(pose.t), matched)
        sink.log_polar_scan(_polar_scan(pose.t))
        sink.log_ppi(np.random.default_rng(k).random((64, 64)), 30.0, np.array([[5.0, 1.0]]))
        sink.log_phaser_map(
            np.random.default_rng(k).random((40, 50)), PHASER_EXTENT, np.array([[2.0, -1.0]])
        )
        angles = np.linspace(-90.0, 88.0, 90)
        surface = np.random.default_rng(k).random((33, 33))
        sink.log_correlation(np.cos(np.radians(angles)), surface, angles, (1.5, -0.5))
        sink.log_pair_quality(20.0 + k, 15.0)
        sink.log_track("dead_reckoning", pose.x, pose.y + 1.0)
        sink.log_errors(0.1 * k, 0.01 * k)
        sink.log_nis("gnss", 1.5)
        sink.log_health("radar", k % 3)
        sink.log_update_time(0.002)
    sink.log_loop_closure(np.array([0.0, 0.0]), np.array([1.0, 1.0]))
    sink.log_event("radar dropout 2.0-4.0 s", "WARN")


def _read(path: Path) -> tuple[Counter[str], set[str], dict[str, list[int]]]:
    """Rows per entity on the scan timeline, all timelines, and the scan values per entity."""
    from rerun.chunk import RrdReader

    store = RrdReader(path).store()
    rows: Counter[str] = Counter()
    scans: dict[str, list[int]] = {}
    timelines: set[str] = set()
    for chunk in store.stream().to_chunks():
        timelines.update(chunk.timeline_names)
        if "scan" in chunk.timeline_names:
            rows[chunk.entity_path] += chunk.num_rows
            values = chunk.to_record_batch().column("scan").to_pylist()
            scans.setdefault(chunk.entity_path, []).extend(values)
    return rows, timelines, scans


@pytest.fixture(scope="module")
def rrd_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rerun") / "run.rrd"
    with make_sink(path, "radarslam_test", "run-0") as sink:
        _workload(sink)
    return path


def test_rrd_has_the_expected_entities_and_timelines(rrd_file: Path) -> None:
    rows, timelines, _ = _read(rrd_file)
    assert {"scan", "sensor_time", "wall"} <= timelines
    expected = [
        rerun_log.VEHICLE,
        rerun_log.VEHICLE_COVARIANCE,
        rerun_log.TRAJECTORY_ESTIMATE,
        rerun_log.TRAJECTORY_GROUND_TRUTH,
        rerun_log.GROUND_TRUTH_VEHICLE,
        rerun_log.GNSS_ACCEPTED,
        rerun_log.GNSS_REJECTED,
        rerun_log.TREES,
        rerun_log.TREE_COVARIANCE,
        rerun_log.OBSERVATIONS,
        rerun_log.ASSOCIATIONS,
        rerun_log.LOOPS,
        rerun_log.EVENTS,
        rerun_log.RADAR_POLAR,
        rerun_log.RADAR_PPI_IMAGE,
        rerun_log.RADAR_PPI_DETECTIONS,
        rerun_log.RADAR_PHASER_IMAGE,
        rerun_log.RADAR_PHASER_DETECTIONS,
        rerun_log.CORRELATION_ROTATION,
        rerun_log.CORRELATION_TRANSLATION_IMAGE,
        rerun_log.CORRELATION_TRANSLATION_PEAK,
        f"{rerun_log.SERIES_PSR}/rotation",
        f"{rerun_log.SERIES_PSR}/translation",
        f"{rerun_log.ESTIMATORS}/dead_reckoning",
        rerun_log.SERIES_POSITION_ERROR,
        rerun_log.SERIES_YAW_ERROR,
        f"{rerun_log.SERIES_NIS}/gnss",
        f"{rerun_log.SERIES_HEALTH}/radar",
        rerun_log.SERIES_UPDATE_TIME,
    ]
    assert [p for p in expected if f"/{p}" not in rows] == []


def test_one_vehicle_row_per_scan(rrd_file: Path) -> None:
    rows, _, scans = _read(rrd_file)
    assert rows[f"/{rerun_log.VEHICLE}"] == N_SCANS
    assert rows[f"/{rerun_log.CORRELATION_ROTATION}"] == N_SCANS
    assert rows[f"/{rerun_log.ESTIMATORS}/dead_reckoning"] == N_SCANS
    assert sorted(scans[f"/{rerun_log.VEHICLE}"]) == list(range(N_SCANS))
    assert rows[f"/{rerun_log.GNSS_REJECTED}"] == len(range(0, N_SCANS, 5))


def test_rrd_holds_blueprint_and_name_and_no_partial_file(rrd_file: Path) -> None:
    from rerun.chunk import RrdReader

    reader = RrdReader(rrd_file)
    assert len(reader.blueprints()) == 1
    assert [r.application_id for r in reader.recordings()] == ["radarslam_test"]
    names = [
        chunk.to_record_batch().column("RecordingInfo:name").to_pylist()
        for chunk in reader.store().stream().to_chunks()
        if "RecordingInfo:name" in chunk.to_record_batch().schema.names
    ]
    assert names == [[["run-0"]]]
    assert [p.name for p in rrd_file.parent.iterdir()] == [rrd_file.name]


def test_series_styles_are_static_once(rrd_file: Path) -> None:
    from rerun.chunk import RrdReader

    static = Counter(
        chunk.entity_path
        for chunk in RrdReader(rrd_file).store().stream().to_chunks()
        if chunk.is_static
    )
    assert static[f"/{rerun_log.SERIES_POSITION_ERROR}"] == 1
    assert static[f"/{rerun_log.SERIES_HEALTH}/radar"] == 1


def test_a_run_that_raises_keeps_the_temporary_name(tmp_path: Path) -> None:
    path = tmp_path / "crash.rrd"
    with pytest.raises(RuntimeError), make_sink(path) as sink:
        sink.set_time(0, 0.0)
        raise RuntimeError("boom")
    assert [p.name for p in tmp_path.iterdir()] == [".crash.rrd.partial"]


def test_long_trajectories_are_logged_in_pieces(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(rerun_log, "PIECE_POINTS", 8)
    path = tmp_path / "long.rrd"
    with make_sink(path, "radarslam_test", "long") as sink:
        for k in range(20):
            sink.set_time(k, 0.1 * k)
            sink.log_pose(_pose(k), "GRAPH")
    rows, _, _ = _read(path)
    estimate = f"/{rerun_log.TRAJECTORY_ESTIMATE}"
    assert rows[f"{estimate}/00000"] == 1 and rows[f"{estimate}/00001"] == 1
    assert f"{estimate}/00002" not in rows
    assert rows[estimate] == 20


def test_piecewise_line_continues_from_the_last_point(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rerun_log, "PIECE_POINTS", 3)
    line = rerun_log._Piecewise("p", continuous=True)
    line.add(0, 0)
    line.add(1, 0)
    batches = line.add(2, 0)
    assert [b[0] for b in batches] == ["p/00000", "p"]
    np.testing.assert_array_equal(batches[0][1], [[0, 0], [1, 0], [2, 0]])
    np.testing.assert_array_equal(batches[1][1], [[2, 0]])
    points = rerun_log._Piecewise("q", continuous=False)
    for k in range(3):
        batches = points.add(k, 0)
    assert batches[1][1].shape == (0, 2)


def test_two_recordings_coexist_in_one_process(tmp_path: Path) -> None:
    a, b = tmp_path / "a.rrd", tmp_path / "b.rrd"
    with make_sink(a, "radarslam_test", "a") as sink_a, make_sink(b, "radarslam_test", "b") as sb:
        for k in range(3):
            sink_a.set_time(k, 0.1 * k)
            sink_a.log_pose(_pose(k), "GRAPH")
        sb.set_time(0, 0.0)
        sb.log_pose(_pose(0), "EKF")
    assert _read(a)[0][f"/{rerun_log.VEHICLE}"] == 3
    assert _read(b)[0][f"/{rerun_log.VEHICLE}"] == 1


def test_null_sink_accepts_every_call(tmp_path: Path) -> None:
    sink = make_sink(None)
    assert isinstance(sink, NullSink)
    with sink:
        _workload(sink, n_scans=2)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("cls", [NullSink, RerunSink])
def test_sinks_implement_the_protocol(cls: type) -> None:
    methods = [n for n in vars(Sink) if not n.startswith("_") or n in ("__enter__", "__exit__")]
    assert "log_pose" in methods and "close" in methods
    for name in methods:
        if callable(getattr(Sink, name)):
            assert inspect.signature(getattr(cls, name)) == inspect.signature(getattr(Sink, name))


def test_make_sink_rejects_unknown_targets() -> None:
    with pytest.raises(ValueError, match=r"'window'.*\.rrd.*'spawn'.*'serve'"):
        make_sink("window")
    with pytest.raises(ValueError, match="expected"):
        make_sink("out.mcap")


def test_make_sink_spawn_and_serve(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import sys

    import rerun as rr
    import rerun.sinks

    calls: list[str] = []
    monkeypatch.setenv("DISPLAY", ":0")

    def fake_spawn(**kw: object) -> None:
        calls.append("spawn")
        # The viewer rerun-sdk installed beside this Python: found even when it is not on PATH.
        beside = Path(sys.executable).with_name("rerun")
        assert kw["executable_path"] == (str(beside) if beside.is_file() else None)

    monkeypatch.setattr(rerun.sinks, "spawn", fake_spawn)

    def fake_serve(self: object, **kw: object) -> str:
        calls.append(f"serve:{kw['grpc_port']}")
        return "rerun+http://127.0.0.1:9999/proxy"

    monkeypatch.setattr(rr.RecordingStream, "serve_grpc", fake_serve)
    spawned = make_sink("spawn", "radarslam_test", "s")
    served = make_sink("serve", "radarslam_test", "s", grpc_port=9999)
    assert calls == ["spawn", "serve:9999"]
    assert isinstance(served, RerunSink) and served.url == "rerun+http://127.0.0.1:9999/proxy"
    assert "rerun+http://127.0.0.1:9999/proxy" in capsys.readouterr().err
    spawned.close()
    served.close()


def test_bad_event_level_and_beat_scan_raise(tmp_path: Path) -> None:
    with make_sink(tmp_path / "x.rrd") as sink:
        with pytest.raises(ValueError, match="level"):
            sink.log_event("x", "LOUD")
        fmcw = FmcwParams(77e9, 1e9, 1e-4, 1e7)
        beat = PolarScan(0.0, np.zeros(4), np.zeros(4), 0.15, beat=np.zeros((4, 8)), fmcw=fmcw)
        with pytest.raises(ValueError, match="power scan"):
            sink.log_polar_scan(beat)


def test_importing_the_module_does_not_import_rerun() -> None:
    code = "import sys, viz.rerun_log; print('rerun' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


# -- pure helpers ------------------------------------------------------------------------------


def test_covariance_axes_of_a_rotated_ellipse() -> None:
    angle = 0.6
    c, s = np.cos(angle), np.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    cov = rot @ np.diag([4.0, 0.25]) @ rot.T
    half, rotation = covariance_axes(cov[None], n_sigma=2.0)
    np.testing.assert_allclose(half, [[4.0, 1.0]])
    np.testing.assert_allclose(np.mod(rotation, np.pi), [angle])


def test_ellipse_outline_lies_at_two_sigma() -> None:
    cov = np.array([[[0.5, 0.2], [0.2, 0.3]], [[1.0, 0.0], [0.0, 1e-6]]])
    centres = np.array([[1.0, 2.0], [-3.0, 0.0]])
    outlines = ellipse_outlines(centres, cov)
    assert outlines.shape == (2, rerun_log.ELLIPSE_VERTICES, 2)
    np.testing.assert_allclose(outlines[:, 0], outlines[:, -1], atol=1e-12)
    d = outlines[0] - centres[0]
    mahalanobis = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov[0]), d)
    np.testing.assert_allclose(mahalanobis, rerun_log.COVARIANCE_SIGMA**2)


def test_split_by_tag_colours_each_segment_by_its_end_point() -> None:
    xy = np.arange(12.0).reshape(6, 2)
    runs = split_by_tag(xy, ["A", "A", "A", "B", "B", "A"])
    assert [tag for _, tag in runs] == ["A", "B", "A"]
    assert [len(strip) for strip, _ in runs] == [3, 3, 2]
    np.testing.assert_array_equal(runs[1][0][0], xy[2])
    assert split_by_tag(xy[:1], ["A"]) == []


def test_ppi_pixels_follow_the_frontend_orientation() -> None:
    shape, extent = (100, 200), 50.0
    xy = np.array([[0.0, 0.0], [50.0, 0.0], [0.0, 50.0], [-25.0, -25.0]])
    pixels = ppi_pixels(xy, shape, extent)
    np.testing.assert_allclose(pixels, [[100, 50], [100, 0], [0, 50], [150, 75]])


def test_ppi_pixels_match_the_cartesian_grid_centres() -> None:
    from frontend.ppi import CartesianGrid

    grid = CartesianGrid(cell_size=0.5, n_pixels=9)
    x, y = grid.xy()
    pixels = ppi_pixels(np.column_stack([x[3, 7], y[3, 7]]), (9, 9), 9 * 0.5 / 2)
    np.testing.assert_allclose(pixels, [[7.5, 3.5]])


def test_robot_to_world_rotates_then_translates() -> None:
    pose = PoseEstimate(0.0, 10.0, 5.0, np.pi / 2, np.eye(3))
    np.testing.assert_allclose(robot_to_world(pose, np.array([[1.0, 0.0]])), [[10.0, 6.0]])


def test_to_u8_scales_and_handles_nan() -> None:
    image = np.array([[0.0, 5.0], [10.0, np.nan]])
    np.testing.assert_array_equal(to_u8(image), [[0, 127], [255, 0]])
    np.testing.assert_array_equal(to_u8(np.full((2, 2), 3.0)), np.zeros((2, 2)))
    u8 = np.arange(4, dtype=np.uint8).reshape(2, 2)
    assert to_u8(u8) is u8


def test_polar_image_pools_bins_and_keeps_the_peak(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(rerun_log, "POLAR_MAX_BINS", 100)
    image = rerun_log.polar_image(_polar_scan(0.0))
    assert image.shape == (64, 100) and image.dtype == np.uint8
    assert np.all(image[:, 33] == 255)


# -- the world view's orientation ----------------------------------------------------------------


def _static_world_scale(path: Path) -> list[float]:
    from rerun.chunk import RrdReader

    for chunk in RrdReader(path).store().stream().to_chunks():
        if chunk.entity_path == f"/{rerun_log.WORLD}" and chunk.is_static:
            return chunk.to_record_batch().column("Transform3D:scale").to_pylist()[0][0]
    raise AssertionError("no static transform at /world")


def _blueprint_views(path: Path) -> dict[str, tuple[str, str]]:
    """View entity -> (space origin, contents query) of the recording's blueprint."""
    from rerun.chunk import RrdReader

    reader = RrdReader(path)
    views: dict[str, dict[str, str]] = {}
    for chunk in reader.store(store=reader.blueprints()[0]).stream().to_chunks():
        batch = chunk.to_record_batch()
        for column, key in (("ViewBlueprint:space_origin", "origin"), ("ViewContents:query", "q")):
            if column in batch.schema.names:
                view = chunk.entity_path.removesuffix("/ViewContents")
                views.setdefault(view, {})[key] = batch.column(column).to_pylist()[0][0]
    return {v: (d.get("origin", ""), d.get("q", "")) for v, d in views.items()}


def test_world_view_shows_a_y_up_map(rrd_file: Path) -> None:
    """Rerun's 2D view draws scene +y downwards; the static scale at /world (applied because the
    world view looks from the root) must turn that into a map with +y up and no mirror."""
    world_views = [
        o for o, q in _blueprint_views(rrd_file).values() if q == f"/{rerun_log.WORLD}/**"
    ]
    assert world_views == ["/"]
    sx, sy, _ = _static_world_scale(rrd_file)
    left_of_origin = np.array([0.0, 5.0])  # a tree 5 m to the left of a vehicle heading +x (east)
    column, row = sx * left_of_origin[0], sy * left_of_origin[1]  # screen: row grows downwards
    assert row < 0 and column == 0  # drawn above the vehicle, as on a map
    # World -> (right, up) on screen is the identity: no mirror, counter-clockwise stays so.
    to_screen_up = np.diag([sx, -sy])
    np.testing.assert_array_equal(to_screen_up, np.eye(2))


def test_radar_views_keep_their_own_origins(rrd_file: Path) -> None:
    origins = {o for o, _ in _blueprint_views(rrd_file).values()}
    assert {
        rerun_log.RADAR_PPI,
        rerun_log.RADAR_PHASER,
        rerun_log.CORRELATION_ROTATION,
        rerun_log.CORRELATION_TRANSLATION,
        rerun_log.SERIES_PSR,
    } <= origins


def test_images_are_logged_every_n_scans(tmp_path: Path) -> None:
    path = tmp_path / "sparse.rrd"
    with make_sink(path, "radarslam_test", "sparse", image_every=3) as sink:
        assert [sink.wants_images(k) for k in range(7)] == [k % 3 == 0 for k in range(7)]
    assert not NullSink().wants_images(0)
    with pytest.raises(ValueError, match="image_every"):
        RerunSink("radarslam_test", "x", image_every=0)


def test_rotation_chart_abscissa_is_in_degrees(rrd_file: Path) -> None:
    from rerun.chunk import RrdReader

    for chunk in RrdReader(rrd_file).store().stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path == f"/{rerun_log.CORRELATION_ROTATION}" and not chunk.is_static:
            abscissa = np.asarray(batch.column("BarChart:abscissa").to_pylist()[0][0]["buffer"])
            assert abscissa.min() == -90.0 and abscissa.max() < 90.0
            return
    raise AssertionError("no rotation correlation logged")


def test_xy_map_is_turned_forward_up_like_the_ppi() -> None:
    from frontend.phaser import XYMap

    grid = XYMap(np.zeros((40, 50)), -2.5, -2.0, 0.1)  # rows: y, columns: x
    i, j = 7, 31
    grid.image[i, j] = 1.0
    view = xy_map_view(grid.image)
    assert view.shape == (50, 40)
    row, col = np.unravel_index(np.argmax(view), view.shape)
    point = np.array([[grid.x_centres()[j], grid.y_centres()[i]]])
    np.testing.assert_allclose(
        xy_map_pixels(point, view.shape, PHASER_EXTENT), [[col + 0.5, row + 0.5]]
    )
    forward, left = xy_map_pixels(np.array([[2.0, 0.0], [0.0, 1.5]]), view.shape, PHASER_EXTENT)
    assert forward[1] < view.shape[0] / 2 and left[0] < view.shape[1] / 2  # up, and to the left


def test_surface_pixels_point_at_the_centred_surface_peak() -> None:
    from frontend.translation import centred_surface

    surface = np.zeros((64, 64))
    surface[5, 64 - 3] = 1.0  # shift dx = 5, dy = -3 cells
    crop = centred_surface(surface, 10)
    row, col = np.unravel_index(np.argmax(crop), crop.shape)
    np.testing.assert_allclose(surface_pixels((5.0, -3.0), crop.shape), [[col + 0.5, row + 0.5]])
