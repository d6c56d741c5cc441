"""`radarslam demo`: the built-in example, run end to end on an embedded default scenario."""

from __future__ import annotations

from pathlib import Path

from radarslam.config import SimulationConfig
from radarslam.datasets import open_dataset
from radarslam.quicklook import quicklook_from_dataset
from radarslam.report import format_summary
from radarslam.simulation import Progress, simulate
from sim.scenarios import ScenarioName

DEMO_CONFIG = SimulationConfig(
    scenario=ScenarioName.ORCHARD, seed=0, duration=120.0, faults="gnss_outage@40-80"
)


def run_demo(out: Path, progress: Progress | None = None) -> list[str]:
    """Simulate, summarise and plot. The demo owns `out` and replaces its own earlier outputs."""
    out.mkdir(parents=True, exist_ok=True)
    bag = out / "orchard"
    simulate(DEMO_CONFIG, bag, force=True, progress=progress)
    reader = open_dataset(bag)
    summary = format_summary(reader.summary())
    (out / "info.txt").write_text(summary + "\n")
    figure = quicklook_from_dataset(reader, out / "quicklook.png")
    return [summary, f"wrote {bag}, {out / 'info.txt'} and {figure}"]
