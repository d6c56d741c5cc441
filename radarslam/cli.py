"""Command line. Each command parses its options and makes one call into the library.

Exit codes: 0 success, 2 bad input (one line on stderr, no traceback), 130 interrupted.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from frontend.postprocess import Mode
from frontend.rotation_method import RotationMethod
from radarslam.config import GraphMode, RadarKind, Sensor, SlamConfig
from radarslam.dropout import DEFAULT_DURATION as DROPOUT_DURATION
from radarslam.dropout import ESTIMATORS as DROPOUT_ESTIMATORS
from radarslam.dropout import FAULTS_HELP as DROPOUT_FAULTS_HELP
from radarslam.dropout import RERUN_HELP as DROPOUT_RERUN_HELP
from radarslam.errors import ConfigError, RadarSlamError
from radarslam.output_paths import check_writable
from radarslam.runtime import keep_freed_memory
from sim.radar import Fidelity
from sim.scenarios import ScenarioName

if TYPE_CHECKING:
    from radarslam.datasets.base import DatasetSummary

RerunOption = Annotated[
    str | None, typer.Option(help="FILE.rrd to write, 'spawn' a viewer, or 'serve' one")
]
RerunEveryOption = Annotated[
    int,
    typer.Option(
        "--rerun-every",
        min=1,
        help="with --rerun: log the radar images (polar scan, PPI or phaser map with the trees, "
        "the pair's correlations) every N scans; poses and series every scan",
    ),
]

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
)


def _print_version(wanted: bool) -> None:
    if wanted:
        from importlib.metadata import version

        typer.echo(f"radarslam {version('radarslam')}")
        raise typer.Exit()


@app.callback()
def _options(
    version: Annotated[
        bool,
        typer.Option("--version", callback=_print_version, is_eager=True, help="print the version"),
    ] = False,
) -> None:
    """radarslam: 2D SLAM for ground vehicles with an FMCW radar."""


@contextmanager
def progress_bar(description: str, unit: str | None = None) -> Iterator:
    """A rich progress bar on stderr; yields update(done, total, text="").

    With a `unit`, the bar also shows the rate in units per second and the latest text.
    """
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeRemainingColumn,
    )

    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
    ]
    if unit:
        columns += [
            TextColumn(f"{{task.fields[rate]}} {unit}/s"),
            TextColumn("{task.fields[text]}"),
        ]
    with Progress(*columns, console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task(description, total=None, rate="", text="")

        def update(done: int, total: int, text: str = "") -> None:
            speed = bar.tasks[0].speed
            rate = f"{speed:.1f}" if speed else "-"
            bar.update(task, completed=done, total=total, rate=rate, text=text)

        yield update


@app.command()
def simulate(
    scenario: Annotated[ScenarioName, typer.Argument(help="scene and motion preset")],
    out: Annotated[Path, typer.Option("--out", help="bag directory to write")],
    seed: Annotated[int, typer.Option(min=0)] = 0,
    duration: Annotated[float | None, typer.Option(help="seconds (default: the preset's)")] = None,
    radar: RadarKind = RadarKind.K2PI,
    fidelity: Fidelity = Fidelity.SPECTRUM,
    faults: Annotated[
        str, typer.Option(help="e.g. gnss_outage@60-180,gyro_bias_step@100:0.02")
    ] = "",
    multipath: Annotated[bool, typer.Option(help="add double-bounce ghost targets")] = False,
    doppler: Annotated[bool, typer.Option(help="add the ego-motion Doppler range shift")] = False,
    force: Annotated[bool, typer.Option(help="replace an existing output")] = False,
    plot: Annotated[
        bool, typer.Option(help="save a quick-look PNG inside the bag directory")
    ] = False,
) -> None:
    """Simulate a scenario with ground truth and write it as a ROS 2 bag (MCAP)."""
    from radarslam.config import RadarOptions, SimulationConfig
    from radarslam.simulation import simulate as run
    from radarslam.simulation import validate

    if duration is not None and not duration > 0:
        raise RadarSlamError(f"--duration must be positive, got {duration:g}")
    cfg = SimulationConfig(
        scenario=scenario,
        seed=seed,
        duration=duration,
        faults=faults,
        radar=RadarOptions(kind=radar, fidelity=fidelity, multipath=multipath, doppler=doppler),
    )
    validate(cfg, out, force)
    with progress_bar(f"simulate {scenario.value}/{radar.value}") as update:
        result = run(cfg, out, force=force, progress=update)
    typer.echo(f"wrote {out} ({result.n_radar} radar messages, {cfg.resolved_duration:g} s)")
    if plot:
        from radarslam.datasets import open_dataset
        from radarslam.quicklook import quicklook_from_dataset

        typer.echo(
            f"quick-look: {quicklook_from_dataset(open_dataset(out), out / 'quicklook.png')}"
        )


@app.command()
def info(
    path: Annotated[Path, typer.Argument(help="any supported dataset")],
    plot: Annotated[bool, typer.Option(help="save a quick-look PNG")] = False,
    plot_file: Annotated[
        Path | None, typer.Option(help="where --plot writes (default ./<name>_quicklook.png)")
    ] = None,
) -> None:
    """Print what a dataset holds: streams, rates, duration, radar geometry, ground truth."""
    from radarslam.datasets import open_dataset
    from radarslam.report import format_summary

    reader = open_dataset(path)
    typer.echo(format_summary(reader.summary()))
    if plot:
        from radarslam.quicklook import quicklook_from_dataset

        target = plot_file or Path(f"{path.resolve().name}_quicklook.png")
        check_writable(target.parent)
        typer.echo(f"quick-look: {quicklook_from_dataset(reader, target)}")


@app.command()
def odometry(
    path: Annotated[Path, typer.Argument(help="any supported dataset with panoramic scans")],
    out: Annotated[Path, typer.Option("--out", help="TUM trajectory to write, one pose per scan")],
    method: RotationMethod = RotationMethod.RADON,
    mode: Mode = Mode.OFFLINE,
    deskew: Annotated[
        bool, typer.Option(help="correct motion distortion (slower, more accurate)")
    ] = True,
    rerun: RerunOption = None,
    rerun_every: RerunEveryOption = 1,
    force: Annotated[bool, typer.Option(help="replace an existing output")] = False,
) -> None:
    """Radar-only odometry (Radon-Fourier rotation, phase-correlation translation)."""
    from radarslam.datasets import open_dataset
    from radarslam.odometry import run_odometry
    from radarslam.simulation import check_output

    check_output(out, force)
    open_dataset(path)
    with rerun_sink(rerun, f"odometry {path.name}", rerun_every) as sink:
        with progress_bar(f"odometry {method.value}") as update:
            result = run_odometry(path, out, method, mode, update, deskew, sink)
    flagged = f"{result.n_invalid} of {len(result.pairs)} pairs flagged invalid"
    typer.echo(f"wrote {out}: {len(result.trajectory)} poses, {flagged}")


@app.command()
def landmarks(
    path: Annotated[Path, typer.Argument(help="any supported dataset with radar scans")],
    out: Annotated[Path, typer.Option("--out", help="CSV of trees per scan, robot frame")],
    json: Annotated[bool, typer.Option("--json", help="print the scores as JSON")] = False,
    rerun: RerunOption = None,
    rerun_every: RerunEveryOption = 1,
    force: Annotated[bool, typer.Option(help="replace an existing output")] = False,
) -> None:
    """Tree landmarks per scan; with ground truth, also a map-frame tree list and its scores."""
    from radarslam.datasets import open_dataset
    from radarslam.landmarks import format_scores, map_path, run_landmarks, scores_json
    from radarslam.simulation import check_output

    check_output(out, force)
    open_dataset(path)
    with (
        rerun_sink(rerun, f"landmarks {path.name}", rerun_every) as sink,
        progress_bar("landmarks") as update,
    ):
        result = run_landmarks(path, out, update, sink)
    observed = sum(len(o) for o in result.observations)
    typer.echo(f"wrote {out}: {observed} tree observations in {result.scans} scans")
    if result.per_scan is not None:
        typer.echo(f"wrote {map_path(out)}: {len(result.map_xy)} mapped trees")
        typer.echo(scores_json(result) if json else format_scores(result))


@contextmanager
def rerun_sink(target: str | None, name: str, image_every: int = 1) -> Iterator:
    """The `--rerun` sink (a do-nothing one without the option); closed when the block ends."""
    from viz.rerun_log import RRD_SUFFIX, make_sink

    if target is not None and target.endswith(RRD_SUFFIX):
        check_writable(Path(target).parent)
    try:
        sink = make_sink(target, recording_name=name, image_every=image_every)
    except ValueError as exc:
        raise ConfigError(f"--rerun: {exc}") from None
    except RuntimeError as exc:  # no viewer to spawn
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ConfigError(f"--rerun {target}: {first} (--rerun FILE.rrd needs no viewer)") from None
    with sink:
        yield sink


def parse_sensors(text: str) -> list[Sensor]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    known = [s.value for s in Sensor]
    unknown = [n for n in names if n not in known]
    if unknown or not names:
        what = f"unknown sensor '{unknown[0]}'" if unknown else "no sensors given"
        raise ConfigError(f"--sensors: {what} (known: {', '.join(known)})")
    return [Sensor(n) for n in dict.fromkeys(names)]


def _default_sensors(summary: DatasetSummary) -> list[Sensor]:
    """The dataset's streams, saying which of the graph's inputs it lacks."""
    from radarslam.slam import dataset_sensors

    chosen = dataset_sensors(summary)
    lacking = [
        ("panoramic " if s is Sensor.RADAR else "") + s.value for s in Sensor if s not in chosen
    ]
    if lacking:
        typer.echo(
            f"radarslam: fusing {', '.join(s.value for s in chosen)}; the dataset has no "
            f"{', '.join(lacking)} stream",
            err=True,
        )
    return chosen


def _phaser_note(summary: DatasetSummary, cfg: SlamConfig) -> None:
    from radarslam.slam import phaser_only

    if phaser_only(summary) and cfg.supervised:
        typer.echo(
            "radarslam: a phased-array radar gives trees at its stops, not odometry: keyframes "
            "are its stops, and the graph runs without the EKF supervisor",
            err=True,
        )


@app.command()
def slam(
    path: Annotated[Path, typer.Argument(help="any supported dataset with panoramic scans")],
    out: Annotated[Path, typer.Option("--out", help="folder for the results")],
    sensors: Annotated[
        str | None,
        typer.Option(
            help="streams to fuse, comma-separated, of: "
            + ", ".join(s.value for s in Sensor)
            + " [default: every one the dataset has]"
        ),
    ] = None,
    mode: GraphMode = GraphMode.ONLINE,
    rerun: RerunOption = None,
    rerun_every: RerunEveryOption = 1,
    force: Annotated[bool, typer.Option(help="replace an existing output")] = False,
) -> None:
    """SLAM: radar odometry, trees, gyro, odometer and GNSS in a GTSAM factor graph."""
    from radarslam.datasets import open_dataset
    from radarslam.simulation import check_output
    from radarslam.slam import check_sensors, run_slam
    from radarslam.slam_report import format_summary

    chosen = parse_sensors(sensors) if sensors is not None else None
    check_output(out, force)
    summary = open_dataset(path).summary()
    cfg = SlamConfig(sensors=chosen or _default_sensors(summary), mode=mode)
    check_sensors(summary, cfg.sensors)  # before the note (run_slam checks again)
    _phaser_note(summary, cfg)
    with (
        rerun_sink(rerun, f"slam {path.name}", rerun_every) as sink,
        progress_bar("slam", unit="scans") as update,
    ):
        outcome = run_slam(path, out, cfg, update, force, sink)
    typer.echo(format_summary(outcome, cfg, path))
    typer.echo(f"wrote {out}/")
    if outcome.partial:
        raise typer.Exit(130)


@app.command()
def evaluate(
    est: Annotated[Path, typer.Argument(help="estimated trajectory (TUM)")],
    gt: Annotated[Path, typer.Option("--gt", help="ground truth: a dataset or a TUM file")],
    json: Annotated[bool, typer.Option("--json", help="print JSON")] = False,
) -> None:
    """Paper-style error statistics per scan pair, KITTI drift, ATE and RPE."""
    from radarslam.evaluation import evaluate as run
    from radarslam.evaluation import format_evaluation

    result = run(est, gt)
    if json:
        import json as json_lib

        typer.echo(json_lib.dumps(result.as_dict(), indent=2))
    else:
        typer.echo(format_evaluation(result))


@app.command()
def dropout(
    scenario: Annotated[ScenarioName, typer.Argument(help="scene and motion preset")],
    out: Annotated[Path, typer.Option("--out", help="folder for runs, report and figures")],
    faults: Annotated[str, typer.Option(help=DROPOUT_FAULTS_HELP)] = "all",
    seeds: Annotated[int, typer.Option(min=1, help="seeds 0..N-1 per fault scenario")] = 10,
    workers: Annotated[int, typer.Option(min=1, help="local worker processes")] = 2,
    duration: Annotated[float, typer.Option(help="seconds per run")] = DROPOUT_DURATION,
    estimators: Annotated[
        str | None,
        typer.Option(help="comma-separated subset of: " + ", ".join(DROPOUT_ESTIMATORS)),
    ] = None,
    executor: Annotated[
        str | None,
        typer.Option(help="dask://HOST:PORT: run on that dask scheduler (the dask extra)"),
    ] = None,
    resume: Annotated[bool, typer.Option(help="skip the units already finished in --out")] = False,
    force: Annotated[bool, typer.Option(help="discard an earlier sweep in --out")] = False,
    rerun: Annotated[str | None, typer.Option(help=DROPOUT_RERUN_HELP)] = None,
) -> None:
    """Fault-scenario sweep: every fault scenario x seed x estimator, with a report.

    Each scenario and seed is simulated once and every estimator runs on it.
    The report gives errors, fault-detection latency and time per mode (report.md, report.json).
    """
    from radarslam.dropout import plan_sweep, run_sweep

    plan = plan_sweep(
        scenario, out, faults, seeds, duration, estimators, workers, executor, resume, force, rerun
    )
    with progress_bar(f"dropout {scenario.value}", unit="runs") as update:
        result = run_sweep(plan, update)
    resumed = f", {result.resumed} resumed" if result.resumed else ""
    typer.echo(f"{result.units} units ({len(plan.estimators)} estimators each{resumed})")
    if result.failed:
        typer.echo(f"{result.failed} estimator runs failed (see {out / 'report.md'})")
    typer.echo(f"wrote {result.report} and {out / 'report.md'}")
    if plan.rerun:
        typer.echo(f"Rerun recordings: {plan.rerun}")


@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", help="folder for the demo outputs")] = Path(
        "radarslam-demo"
    ),
) -> None:
    """The built-in example: 5 simulated minutes of orchard with a GNSS outage.

    It runs the supervised SLAM with a Rerun recording.
    Every estimator is compared against the ground truth.
    """
    from radarslam.demo import run_demo

    check_writable(out)
    with progress_bar("demo", unit="scans") as update:
        lines = run_demo(out, update)
    for line in lines:
        typer.echo(line)


def main(argv: list[str] | None = None) -> None:
    keep_freed_memory()  # per-scan arrays reuse the heap (forked sweep workers inherit it)
    try:
        code = app(args=argv, prog_name="radarslam", standalone_mode=False)
    except typer.TyperException as exc:  # usage errors: unknown option, invalid choice, ...
        typer.echo(f"radarslam: error: {exc.format_message()}", err=True)
        sys.exit(2)
    except RadarSlamError as exc:
        typer.echo(f"radarslam: error: {exc}", err=True)
        sys.exit(2)
    except OSError as exc:  # what the checks up front cannot foresee: a full disk, a lost mount
        typer.echo(f"radarslam: error: {exc}", err=True)
        sys.exit(2)
    except (KeyboardInterrupt, typer.Abort):
        typer.echo("radarslam: interrupted", err=True)
        sys.exit(130)
    sys.exit(code if isinstance(code, int) else 0)
