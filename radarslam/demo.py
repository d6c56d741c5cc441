"""`radarslam demo`: the built-in example, run end to end on an embedded default scenario.

Until the SLAM back-end lands, the demo runs simulate -> info -> quick-look -> radar odometry ->
evaluation against the simulator's ground truth.
"""

from __future__ import annotations

from pathlib import Path

from frontend.postprocess import Mode
from frontend.rotation import RotationMethod
from radarslam.config import SimulationConfig
from radarslam.datasets import open_dataset
from radarslam.evaluation import evaluate, format_evaluation
from radarslam.odometry import run_odometry
from radarslam.quicklook import quicklook_from_dataset
from radarslam.report import format_summary
from radarslam.simulation import Progress, simulate
from sim.scenarios import ScenarioName

DEMO_CONFIG = SimulationConfig(
    scenario=ScenarioName.ORCHARD, seed=0, duration=120.0, faults="gnss_outage@40-80"
)


def run_demo(out: Path, progress: Progress | None = None) -> list[str]:
    """The demo owns `out` and replaces its own earlier outputs."""
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "orchard"
    simulate(DEMO_CONFIG, bag, force=True, progress=progress)
    reader = open_dataset(bag)
    summary = format_summary(reader.summary())
    (out / "info.txt").write_text(summary + "\n")
    figure = quicklook_from_dataset(reader, out / "quicklook.png")
    run_odometry(bag, out / "odometry.tum", RotationMethod.RADON, Mode.OFFLINE, progress)
    report = format_evaluation(evaluate(out / "odometry.tum", bag))
    (out / "evaluation.txt").write_text(report + "\n")
    outputs = (bag, out / "info.txt", figure, out / "odometry.tum", out / "evaluation.txt")
    written = ", ".join(str(p) for p in outputs)
    return [
        summary,
        "",
        "radar odometry against ground truth:",
        report,
        "",
        f"wrote {written}",
    ]
