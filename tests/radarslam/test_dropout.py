"""The dropout sweep, with a fake simulator and fake estimators (real ones are benchmarked)."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest
import yaml

from radarslam import dropout
from radarslam.cli import main
from radarslam.dropout_report import RUN_KEYS, detect_latency, estimator_result, mode_times
from radarslam.errors import ConfigError, RadarSlamError
from radarslam.slam_viz import SWEEP_PERIOD
from sim.faults import parse_faults
from sim.scenarios import ScenarioName
from viz.rerun_log import mode_colour

DURATION = 30.0


@dataclass
class FakeRun:
    estimator: str
    t: np.ndarray
    error: np.ndarray
    modes: list[str]
    events: list[tuple[float, str, str, str, str]]
    nees_in_bounds: float | None = None


def fake_simulate(cfg, out: Path) -> None:
    """Writes just the bag's scenario.yaml, as the simulator does."""
    out.mkdir(parents=True)
    faults = parse_faults(cfg.faults, cfg.resolved_duration)
    doc = {"seed": cfg.seed, "duration": cfg.resolved_duration}
    doc["faults"] = [f.as_dict() for f in faults]
    (out / "scenario.yaml").write_text(yaml.safe_dump(doc))


def fake_estimate(bag: Path, names) -> dict[str, FakeRun]:
    """Error 0.1 m (x2 per estimator index) plus 1 m inside fault windows; the supervised one
    switches to EKF in them and the monitor flags the GNSS 0.5 s after the onset."""
    doc = yaml.safe_load((bag / "scenario.yaml").read_text())
    t = np.arange(0.0, doc["duration"] + 1e-9, 1.0)
    inside = np.zeros(len(t), dtype=bool)
    for f in doc["faults"]:
        inside |= (t >= f["start"]) & (t <= f["end"])
    runs = {}
    for k, name in enumerate(names):
        error = 0.1 * (k + 1) + 0.01 * doc["seed"] + inside
        supervised = name == "supervised"
        modes = ["EKF" if i else "GRAPH" for i in inside] if supervised else [""] * len(t)
        events = []
        if supervised and doc["faults"]:
            onset = min(f["start"] for f in doc["faults"])
            events = [(onset + 0.5, "gnss", "ok", "degraded", "no_fix: 3 s")]
        runs[name] = FakeRun(name, t, error, modes, events, 0.93 if name == "ekf" else None)
    return runs


class SerialExecutor(Executor):
    """Runs each call at submit time, in this process."""

    def submit(self, fn, /, *args, **kwargs):
        future: Future = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:
            future.set_exception(exc)
        return future


@pytest.fixture
def fakes(monkeypatch):
    calls: list[tuple[str, int]] = []

    def simulate(cfg, out):
        calls.append((cfg.faults, cfg.seed))
        fake_simulate(cfg, out)

    monkeypatch.setattr(dropout, "simulate_bag", simulate)
    monkeypatch.setattr(dropout, "estimate", fake_estimate)

    @contextmanager
    def serial(plan):
        yield SerialExecutor

    monkeypatch.setattr(dropout, "executors", serial)
    return calls


def plan(out: Path, faults="clean,gnss_outage_120s,radar_blackout_30s", seeds=2, **kw):
    kw.setdefault("duration", DURATION)
    return dropout.plan_sweep(ScenarioName.ORCHARD, out, faults, seeds, **kw)


def report_of(out: Path) -> dict:
    return json.loads((out / "report.json").read_text())


# --- the scenario library -------------------------------------------------------------------


@pytest.mark.parametrize("duration", [10.0, 120.0, 300.0])
def test_library_specs_parse_and_lie_inside_the_run(duration):
    for name, entry in dropout.LIBRARY.items():
        spec = entry.spec(duration)
        faults = parse_faults(spec, duration)
        assert (name == "clean") == (not faults)
        for token, fault in zip(spec.split(","), faults, strict=False):
            assert 0 < fault.start < fault.end <= duration, token
            assert fault.start == pytest.approx(duration / 3, abs=0.01) or name in (
                "gnss_multipath",
                "gnss_denied_canopy",
            )


def test_library_holds_the_issue_scenarios_with_their_values():
    assert set(dropout.LIBRARY) >= {
        "clean",
        "gnss_outage_120s",
        "gnss_multipath",
        "gnss_denied_canopy",
        "radar_blackout_30s",
        "radar_degraded",
        "gyro_bias_step",
        "wheel_slip",
        "odometer_dead",
        "all_but_radar",
        "everything_degraded",
    }
    (outage,) = parse_faults(dropout.LIBRARY["gnss_outage_120s"].spec(300), 300)
    assert outage.end - outage.start == pytest.approx(120)
    (blackout,) = parse_faults(dropout.LIBRARY["radar_blackout_30s"].spec(300), 300)
    assert blackout.end - blackout.start == pytest.approx(30)
    (bias,) = parse_faults(dropout.LIBRARY["gyro_bias_step"].spec(300), 300)
    assert bias.value == pytest.approx(0.02)
    jumps = parse_faults(dropout.LIBRARY["gnss_multipath"].spec(300), 300)
    assert min(f.value for f in jumps) == 10 and max(f.value for f in jumps) == 50
    kinds = {f.kind.value for f in parse_faults(dropout.LIBRARY["all_but_radar"].spec(300), 300)}
    assert kinds == {"gnss_outage", "gyro_dropout", "odometer_dropout"}


def test_faults_list_names_all_and_custom_specs():
    got = dropout.resolve_scenarios(
        "clean, wheel_slip;mud=odometer_slip@5-9:0.5; gnss_outage@1-2,gyro_dropout@3", 20
    )
    assert [s.name for s in got] == ["clean", "wheel_slip", "mud", "custom2"]
    assert got[2].spec == "odometer_slip@5-9:0.5" and got[2].faults[0].value == 0.5
    assert got[3].faults[1].end == 20  # open-ended: to the end of the run
    assert len(dropout.resolve_scenarios("all", 300)) == len(dropout.LIBRARY)
    assert len(dropout.resolve_scenarios("all;clean", 300)) == len(dropout.LIBRARY)


def test_unknown_scenario_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"unknown scenario 'rain'.*gnss_outage_120s.*wheel_slip"):
        dropout.resolve_scenarios("clean,rain", 300)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("gnss_outage@20-301", "outside the run"),
        ("gnss_outage@301", "outside the run"),
        ("gnss_outage@10-5", "start < end"),
        ("warp@1-2", "unknown kind 'warp'"),
        ("clean,gnss_outage@1-2", "separate library names"),
        ("clean=gnss_outage@1-2", "bad custom scenario name"),
        ("", "no scenario"),
    ],
)
def test_bad_faults(text, match):
    with pytest.raises(ConfigError, match=match):
        dropout.resolve_scenarios(text, 300)


def test_estimators_and_executor_options(monkeypatch):
    assert dropout.parse_estimators(None) == dropout.ESTIMATORS
    assert dropout.parse_estimators("ekf, graph,ekf") == ("ekf", "graph")
    with pytest.raises(ConfigError, match=r"unknown estimator 'icp'.*dead_reckoning"):
        dropout.parse_estimators("ekf,icp")
    assert dropout.parse_executor(None) is None
    with pytest.raises(ConfigError, match="expected dask://HOST:PORT"):
        dropout.parse_executor("tcp://host:8786")
    monkeypatch.setattr(dropout, "dask_available", lambda: False)
    with pytest.raises(ConfigError, match="dask is not installed"):
        dropout.parse_executor("dask://127.0.0.1:8786")
    monkeypatch.setattr(dropout, "dask_available", lambda: True)
    assert dropout.parse_executor("dask://scheduler:8786") == "tcp://scheduler:8786"


def test_estimator_names_match_the_estimators_module():
    estimators = pytest.importorskip("radarslam.estimators")
    assert tuple(estimators.ESTIMATORS) == dropout.ESTIMATORS


# --- metrics of one run ---------------------------------------------------------------------


def test_metrics_of_one_run():
    t = np.arange(0.0, 10.0, 0.5)
    error = np.full(len(t), 0.3)
    error[-1] = 0.4
    error[5] = 2.0
    modes = ["GRAPH"] * 8 + ["EKF"] * 6 + ["GRAPH"] * 6
    events = [
        (1.0, "gnss", "ok", "degraded", "early: before the onset"),
        (2.0, "gnss", "degraded", "recovering", "good again"),
        (3.0, "gnss", "recovering", "ok", "recovered before the onset"),
        (4.2, "radar", "ok", "failed", "timeout"),
        (6.5, "gnss", "ok", "degraded", "no_fix"),
    ]
    faults = [{"kind": "gnss_outage", "start": 4.0, "end": 8.0}]
    r = estimator_result(FakeRun("supervised", t, error, modes, events), faults)
    assert r["ate_rmse"] == pytest.approx(math.sqrt(np.mean(error**2)))
    assert r["max_err"] == 2.0 and r["final_err"] == 0.4
    assert r["detect_latency_s"] == pytest.approx(2.5)
    assert r["mode_time_s"] == pytest.approx({"GRAPH": 6.5, "EKF": 3.0})
    assert r["mode_changes"] == [(0.0, "GRAPH"), (4.0, "EKF"), (7.0, "GRAPH")]
    assert detect_latency(events, []) is None
    assert detect_latency(events, [{"kind": "gyro_bias_step", "start": 4.0, "end": 9}]) is None
    radar = [{"kind": "radar_blackout", "start": 4.0, "end": 5.0}]
    assert detect_latency(events, radar) == pytest.approx(0.2)
    # flagged at the onset by an earlier fault (no transition of its own): detected at once
    early = [{"kind": "gnss_outage", "start": 1.5, "end": 8.0}]
    assert detect_latency(events, early) == 0.0
    # flagged before the onset and never again: detected at once, not missed
    assert detect_latency(events[:1], [{"kind": "gnss_outage", "start": 3.0, "end": 8.0}]) == 0.0
    assert mode_times(t, [""] * len(t)) == {}


# --- the sweep -------------------------------------------------------------------------------


def test_sweep_writes_the_documented_report(tmp_path, fakes):
    out = tmp_path / "sweep"
    result = dropout.run_sweep(plan(out))
    assert result.units == 6 and result.failed == 0 and result.resumed == 0
    assert len(fakes) == 6  # one simulation per (scenario, seed), shared by the estimators
    doc = report_of(out)
    assert set(doc) == {"runs", "summary"}
    assert len(doc["runs"]) == 3 * 2 * len(dropout.ESTIMATORS)
    for row in doc["runs"]:
        assert tuple(row) == RUN_KEYS
        assert row["error"] is None
    rows = {(r["scenario"], r["seed"], r["estimator"]): r for r in doc["runs"]}
    outage = rows[("gnss_outage_120s", 1, "supervised")]
    assert outage["max_err"] == pytest.approx(1.11) and outage["final_err"] == pytest.approx(0.11)
    assert outage["detect_latency_s"] == pytest.approx(0.5)
    assert outage["mode_time_s"]["EKF"] > 0
    assert rows[("clean", 0, "supervised")]["detect_latency_s"] is None
    table = {(r["scenario"], r["estimator"]): r for r in doc["summary"]["table"]}
    assert len(table) == 3 * len(dropout.ESTIMATORS)
    graph = table[("clean", "graph")]
    assert graph["runs"] == 2 and graph["failed"] == 0
    assert graph["max_err"]["mean"] == pytest.approx(0.205)
    assert graph["max_err"]["std"] == pytest.approx(0.01 / math.sqrt(2))
    assert table[("gnss_outage_120s", "supervised")]["detect_latency_s"]["detected"] == 2
    assert table[("clean", "ekf")]["nees_in_bounds"]["mean"] == pytest.approx(0.93)
    assert table[("clean", "graph")]["nees_in_bounds"]["mean"] is None
    assert doc["summary"]["scenarios"]["radar_blackout_30s"] == "radar_blackout@10-27"
    assert sorted(p.name for p in (out / "runs").iterdir()) == sorted(
        f"{s}__seed{k}.json"
        for s in ("clean", "gnss_outage_120s", "radar_blackout_30s")
        for k in range(2)
    )
    assert not (out / "work").exists()  # bags deleted
    md = (out / "report.md").read_text()
    assert "| gnss_outage_120s | supervised |" in md and "(2/2)" in md
    assert "| 93 % |" in md
    assert "figures/radar_blackout_30s.png" in md
    for name in ("clean", "gnss_outage_120s", "radar_blackout_30s"):
        png = out / "figures" / f"{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_failing_unit_is_recorded_and_the_sweep_goes_on(tmp_path, fakes, monkeypatch):
    def estimate(bag, names):
        if "ekf" in names:
            raise RuntimeError("EKF diverged\nmore detail")
        return fake_estimate(bag, names)

    def simulate(cfg, out):
        if cfg.faults.startswith("radar_blackout") and cfg.seed == 1:
            raise ValueError("scene could not be built")
        fake_simulate(cfg, out)

    monkeypatch.setattr(dropout, "estimate", estimate)
    monkeypatch.setattr(dropout, "simulate_bag", simulate)
    out = tmp_path / "sweep"
    result = dropout.run_sweep(plan(out))
    doc = report_of(out)
    assert len(doc["runs"]) == 30
    failed = [r for r in doc["runs"] if r["error"]]
    sim_failed = [r for r in failed if r["scenario"] == "radar_blackout_30s" and r["seed"] == 1]
    assert len(sim_failed) == 5
    assert all(r["error"] == "ValueError: scene could not be built" for r in sim_failed)
    assert all(r["ate_rmse"] is None for r in sim_failed)
    ekf = [r for r in failed if r not in sim_failed]
    assert len(ekf) == 5 and {r["estimator"] for r in ekf} == {"ekf"}
    assert ekf[0]["error"] == "RuntimeError: EKF diverged"
    assert result.failed == 10
    table = {(r["scenario"], r["estimator"]): r for r in doc["summary"]["table"]}
    assert table[("radar_blackout_30s", "graph")]["runs"] == 1
    assert table[("radar_blackout_30s", "graph")]["failed"] == 1
    assert "## Failed runs" in (out / "report.md").read_text()


def test_resume_skips_finished_units(tmp_path, fakes):
    out = tmp_path / "sweep"
    dropout.run_sweep(plan(out, seeds=2))
    assert len(fakes) == 6
    with pytest.raises(RadarSlamError, match="--resume"):
        plan(out, seeds=3)
    (out / "runs" / "clean__seed0.json").unlink()  # as if interrupted before this one
    result = dropout.run_sweep(plan(out, seeds=3, resume=True))
    assert result.resumed == 5
    assert sorted(fakes[6:]) == sorted(
        [("", 0), ("", 2)] + [(s.spec, 2) for s in plan(tmp_path / "x").scenarios[1:]]
    )
    assert len(report_of(out)["runs"]) == 3 * 3 * 5
    with pytest.raises(ConfigError, match="duration"):
        plan(out, resume=True, duration=40.0)
    dropout.run_sweep(plan(out, seeds=1, force=True))
    assert len(list((out / "runs").iterdir())) == 3
    assert len(report_of(out)["runs"]) == 15


class FlakyExecutor(SerialExecutor):
    """The first submission of each unit in `die` fails as if its worker had died mid-run."""

    def __init__(self, die: set[str], always: bool = False) -> None:
        self.die, self.always, self.failed = die, always, []

    def submit(self, fn, /, *args, **kwargs):
        job = args[0]
        if job.unit.key in self.die:
            if not self.always:
                self.die.discard(job.unit.key)
            dropout.work_path(job.out, job.unit).mkdir(parents=True, exist_ok=True)  # started
            self.failed.append(job.unit.key)
            future: Future = Future()
            future.set_exception(BrokenProcessPool("a worker died"))
            return future
        return super().submit(fn, *args, **kwargs)


def test_a_lost_worker_is_retried(tmp_path, fakes):
    flaky = FlakyExecutor({"clean__seed1", "radar_blackout_30s__seed0"})
    result = dropout.run_sweep(plan(tmp_path / "s"), executor_factory=lambda: flaky)
    assert sorted(flaky.failed) == ["clean__seed1", "radar_blackout_30s__seed0"]
    assert result.lost == {} and result.failed == 0
    assert len(fakes) == 6  # each unit simulated once: the lost attempts never ran


def test_a_unit_that_keeps_killing_its_worker_is_given_up(tmp_path, fakes):
    flaky = FlakyExecutor({"clean__seed1"}, always=True)
    result = dropout.run_sweep(plan(tmp_path / "s"), executor_factory=lambda: flaky)
    assert flaky.failed == ["clean__seed1"] * (1 + dropout.RETRIES)
    assert list(result.lost) == ["clean__seed1"]
    rows = [r for r in report_of(tmp_path / "s")["runs"] if r["error"]]
    assert len(rows) == 5 and rows[0]["error"].startswith("worker lost: BrokenProcessPool")
    assert not (tmp_path / "s" / "runs" / "clean__seed1.json").exists()  # --resume retries it


class BreakingPool(SerialExecutor):
    """The first pool: its first unit's worker dies mid-run, which fails the queued second unit
    and makes further submissions raise; later pools work."""

    pools = 0

    def __init__(self) -> None:
        BreakingPool.pools += 1
        self.broken = BreakingPool.pools == 1
        self.submitted = 0

    def submit(self, fn, /, *args, **kwargs):
        if not self.broken:
            return super().submit(fn, *args, **kwargs)
        self.submitted += 1
        if self.submitted > 2:
            raise BrokenProcessPool("pool is broken")
        if self.submitted == 1:
            dropout.work_path(args[0].out, args[0].unit).mkdir(parents=True)
        future: Future = Future()
        future.set_exception(BrokenProcessPool("a worker died"))
        return future


def test_a_broken_pool_charges_only_the_unit_that_was_running(tmp_path, fakes):
    BreakingPool.pools = 0
    p = replace(plan(tmp_path / "s"), retries=0)
    result = dropout.run_sweep(p, executor_factory=BreakingPool)
    assert BreakingPool.pools == 2
    assert list(result.lost) == ["clean__seed0"]  # no retry allowed: the one that was running
    assert len(list((tmp_path / "s" / "runs").iterdir())) == 5  # the others all ran


def _die_once(cfg, out):
    """Kills the worker process the first time each seed-0 unit runs."""
    marker = out.parents[3] / f"died-{cfg.seed}-{len(cfg.faults)}"
    if cfg.seed == 0 and not marker.exists():
        marker.touch()
        os._exit(3)
    fake_simulate(cfg, out)


def test_a_real_process_pool_survives_a_dying_worker(tmp_path, fakes, monkeypatch):
    monkeypatch.setattr(dropout, "simulate_bag", _die_once)
    fork = multiprocessing.get_context("fork")
    result = dropout.run_sweep(
        plan(tmp_path / "s", faults="clean,radar_blackout_30s"),
        executor_factory=lambda: ProcessPoolExecutor(2, mp_context=fork),
    )
    assert result.lost == {} and result.failed == 0
    assert len(list((tmp_path / "s" / "runs").iterdir())) == 4
    assert len(list(tmp_path.glob("died-*"))) == 2


def test_real_simulation_with_fake_estimators(tmp_path, monkeypatch):
    monkeypatch.setattr(dropout, "estimate", fake_estimate)
    p = dropout.plan_sweep(
        ScenarioName.EXP2, tmp_path / "s", "radar_blackout_30s", 1, 4.0, "supervised,graph"
    )
    dropout.run_sweep(p, executor_factory=SerialExecutor)
    record = json.loads((tmp_path / "s" / "runs" / "radar_blackout_30s__seed0.json").read_text())
    assert record["error"] is None
    assert record["faults"] == [{"kind": "radar_blackout", "start": 1.33, "end": 3.6}]
    assert len(report_of(tmp_path / "s")["runs"]) == 2


def test_dask_local_cluster(tmp_path, fakes, monkeypatch):
    distributed = pytest.importorskip("distributed")
    monkeypatch.setattr(dropout, "executors", EXECUTORS)  # the real one, not the fixture's
    with distributed.LocalCluster(
        n_workers=1,
        threads_per_worker=2,
        processes=False,
        protocol="tcp",
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        address = cluster.scheduler_address.removeprefix("tcp://")
        p = plan(tmp_path / "s", faults="clean,gnss_multipath", executor=f"dask://{address}")
        result = dropout.run_sweep(p)
    assert result.lost == {} and result.failed == 0
    assert len(report_of(tmp_path / "s")["runs"]) == 2 * 2 * 5


EXECUTORS = dropout.executors


def test_unreachable_dask_scheduler_is_one_line(tmp_path, monkeypatch, capsys):
    pytest.importorskip("distributed")
    monkeypatch.setattr(dropout, "simulate_bag", fake_simulate)
    monkeypatch.setattr(dropout, "DASK_CONNECT_TIMEOUT", "0.5s")
    code, err = cli(capsys, tmp_path / "s", "--executor", "dask://127.0.0.1:9")
    assert code == 2 and "cannot reach the dask scheduler" in err


# --- the command line ------------------------------------------------------------------------


def cli(capsys, out: Path, *extra: str) -> tuple[int, str]:
    args = ["dropout", "orchard", "--out", str(out), "--duration", "30", "--seeds", "1", *extra]
    with pytest.raises(SystemExit) as exc:
        main(args)
    _, err = capsys.readouterr()
    return int(exc.value.code), err


def one_line(err: str) -> str:
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("radarslam: error:"), err
    return lines[0]


def test_cli_runs_a_sweep(tmp_path, fakes, capsys):
    code, _ = cli(capsys, tmp_path / "s", "--faults", "clean;mud=odometer_slip@5-9:0.5")
    assert code == 0
    doc = report_of(tmp_path / "s")
    assert {r["scenario"] for r in doc["runs"]} == {"clean", "mud"}
    assert len(doc["runs"]) == 10


@pytest.mark.parametrize(
    ("extra", "fragment"),
    [
        (["--faults", "clean,rain"], "unknown scenario 'rain' (known: all, clean,"),
        (["--faults", "gnss_outage@10-40"], "outside the run (0-30 s)"),
        (["--estimators", "icp"], "unknown estimator 'icp'"),
        (["--executor", "spark://x:1"], "expected dask://HOST:PORT"),
        (["--resume", "--force"], "exclude each other"),
        (["--duration", "-1"], "--duration must be positive"),
    ],
)
def test_cli_bad_input_is_one_line(tmp_path, fakes, capsys, extra, fragment):
    code, err = cli(capsys, tmp_path / "s", *extra)
    assert code == 2 and fragment in one_line(err)
    assert not (tmp_path / "s").exists()


def test_cli_unknown_scene_and_existing_output(tmp_path, fakes, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["dropout", "forest", "--out", str(tmp_path / "s")])
    assert exc.value.code == 2 and "orchard" in one_line(capsys.readouterr().err)
    (tmp_path / "s").mkdir()
    (tmp_path / "s" / "notes.txt").write_text("mine")
    code, err = cli(capsys, tmp_path / "s")
    assert code == 2 and "exists (use --resume" in one_line(err)
    code, err = cli(capsys, tmp_path / "s", "--resume")
    assert code == 2 and "holds no dropout sweep" in one_line(err)


# --- Rerun recordings --------------------------------------------------------------------------


def test_rerun_option_names_one_file_per_unit(tmp_path):
    folder = dropout.parse_rerun(str(tmp_path / "rec"))
    assert folder == str(tmp_path / "rec" / "{scenario}_seed{seed}.rrd")
    template = dropout.parse_rerun(str(tmp_path / "{seed}-{scenario}.rrd"))
    job = dropout.UnitJob(
        dropout.Unit("gnss_multipath", "x", 3), ScenarioName.ORCHARD, 30.0, ("ekf",), tmp_path,
        template,
    )  # fmt: skip
    recording = dropout.recording_of(job)
    assert recording is not None and recording.path == tmp_path / "3-gnss_multipath.rrd"
    assert "gnss_multipath" in recording.name and "seed3" in recording.name
    assert dropout.parse_rerun(None) is None
    for bad in ("spawn", str(tmp_path / "one.rrd"), str(tmp_path / "{scenario}{x}.rrd")):
        with pytest.raises(ConfigError, match="--rerun"):
            dropout.parse_rerun(bad)


def test_cli_rejects_a_rerun_target_that_names_no_run(tmp_path, fakes, capsys):
    code, err = cli(capsys, tmp_path / "s", "--rerun", "serve")
    assert code == 2 and "one file per run" in one_line(err)
    code, err = cli(capsys, tmp_path / "s", "--rerun", str(tmp_path / "all.rrd"))
    assert code == 2 and "must name each run" in one_line(err)
    assert not (tmp_path / "s").exists()


def test_each_unit_writes_its_recording_in_its_worker(tmp_path):
    """Real simulation and estimators, in a spawned worker (nothing of rerun is inherited)."""
    from tests.viz.rrd import column_values, entity_rows, recording_name

    rec = tmp_path / "rec"
    p = dropout.plan_sweep(
        ScenarioName.ORCHARD, tmp_path / "s", "radar_blackout_30s", 1, 8.0, rerun=str(rec)
    )
    spawn = multiprocessing.get_context("spawn")
    result = dropout.run_sweep(p, executor_factory=lambda: ProcessPoolExecutor(1, mp_context=spawn))
    assert result.failed == 0 and result.lost == {}
    path = rec / "radar_blackout_30s_seed0.rrd"
    assert [f.name for f in rec.iterdir()] == [path.name]
    assert recording_name(path) == "dropout radar_blackout_30s seed0"
    rows = entity_rows(path)
    others = {f"/world/estimators/{n}" for n in dropout.ESTIMATORS if n != "supervised"}
    assert others | {"/world/trajectory/ground_truth", "/world/trajectory/estimate"} <= set(rows)
    times = column_values(path, "/world/ground_truth", "sensor_time")
    seconds = np.array([t.total_seconds() for t in times])
    in_blackout = np.sum((seconds > 2.66) & (seconds < 7.2))
    assert in_blackout >= (7.2 - 2.66) / SWEEP_PERIOD - 2  # sampled on without radar scans
    events = [e[0] for e in column_values(path, "/events", "TextLog:text")]
    assert any(e.startswith("fault radar_blackout starts (2.66-7.2 s") for e in events)
    assert "fault radar_blackout ends" in events
    record = json.loads((tmp_path / "s" / "runs" / "radar_blackout_30s__seed0.json").read_text())
    modes = record["results"]["supervised"]["mode_time_s"]
    colours = column_values(path, "/world/trajectory/estimate", "LineStrips2D:colors")
    assert {c for row in colours for c in row} == {_rgba(mode_colour(m)) for m in modes}


def _rgba(colour: tuple[int, int, int]) -> int:
    """Rerun's packed 0xRRGGBBAA colour."""
    r, g, b = colour
    return (r << 24) | (g << 16) | (b << 8) | 0xFF
