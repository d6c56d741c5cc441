"""Dropout sweep: cost per (scenario, seed) unit, the full sweep's extrapolated time, and the
accuracy targets of the fault scenarios.

Runs a small sweep (by default 3 scenarios x 2 seeds of a 120 s orchard run, all five estimators,
2 workers), prints the per-unit cost (simulation and estimators) and extrapolates it to the full
sweep (the whole library x 10 seeds of the 5-minute run, cost taken as linear in the duration;
target: under 30 min with 2 workers). Then prints the accuracy table from report.json and checks
the targets that the chosen scenarios allow:

- gnss_outage_120s: max error of the supervised estimator <= 1.0 m (worst seed)
- radar_blackout_30s: max error of the supervised estimator <= 2.0 m (worst seed)
- gnss_multipath: supervised ATE at most 10 % above that of `clean`
- the supervised max error never worse than the graph-only one (every scenario and seed)
- detection latency (supervised): GNSS jump and radar blackout <= 1 s, gyro bias step <= 10 s

    python benchmarks/dropout.py [--faults LIST] [--seeds N] [--duration S] [--workers N]
                                 [--estimators LIST] [--out DIR]
    python benchmarks/dropout.py --report DIR   # the tables and targets of a finished sweep

`--report` reads DIR/report.json of any sweep, e.g. the full one of `radarslam dropout orchard
--faults all --seeds 10 --workers 2 --out DIR`, and prints its tables and targets (no cost).

Example covering every target: --faults clean,gnss_outage_120s,gnss_multipath,radar_blackout_30s,
gyro_bias_step
"""

from __future__ import annotations

import os
import sys

# Keep this folder off the import path (its file names shadow the packages).
sys.path = [
    p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))
]
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"  # one core per worker, before numpy loads

import argparse  # noqa: E402
import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from radarslam.dropout import DEFAULT_DURATION, LIBRARY, plan_sweep, run_sweep  # noqa: E402
from sim.scenarios import ScenarioName  # noqa: E402

FULL_SEEDS = 10
TARGET_MINUTES = 30.0
MAX_ERROR_TARGETS = {"gnss_outage_120s": 1.0, "radar_blackout_30s": 2.0}  # m, supervised
LATENCY_TARGETS = {"gnss_multipath": 1.0, "radar_blackout_30s": 1.0, "gyro_bias_step": 10.0}
MULTIPATH_ATE_RISE = 0.10
NEES_SHARE = 0.90


def unit_costs(out: Path) -> tuple[list[float], list[float]]:
    simulate, estimate = [], []
    for path in sorted((out / "runs").glob("*.json")):
        record = json.loads(path.read_text())
        if record["simulate_s"] is not None:
            simulate.append(record["simulate_s"])
        if record["estimate_s"] is not None:
            estimate.append(record["estimate_s"])
    return simulate, estimate


def print_cost(out: Path, wall: float, units: int, args) -> None:
    simulate, estimate = unit_costs(out)
    sim_s = float(np.mean(simulate)) if simulate else float("nan")
    est_s = float(np.mean(estimate)) if estimate else 0.0
    unit_s = sim_s + est_s
    print(f"\n{units} units in {wall:.0f} s with {args.workers} workers")
    print(f"per unit ({args.duration:g} s run): simulate {sim_s:.1f} s, estimators {est_s:.1f} s")
    scale = DEFAULT_DURATION / args.duration
    full_units = len(LIBRARY) * FULL_SEEDS
    full_s = full_units * unit_s * scale / args.workers
    measured = wall * args.workers / units * scale * full_units / args.workers
    verdict = "within" if full_s / 60 <= TARGET_MINUTES else "OVER"
    print(
        f"full sweep ({len(LIBRARY)} scenarios x {FULL_SEEDS} seeds, {DEFAULT_DURATION:g} s, "
        f"{args.workers} workers): {full_s / 60:.1f} min from the unit cost, "
        f"{measured / 60:.1f} min from the wall time ({verdict} the {TARGET_MINUTES:g} min target)"
    )


def cell(stat: dict) -> str:
    if stat["mean"] is None:
        return "-"
    return f"{stat['mean']:.2f}" + (f"±{stat['std']:.2f}" if stat["std"] is not None else "")


def print_table(summary: dict) -> None:
    print(f"\n{'scenario':<22}{'estimator':<16}{'ATE':>12}{'max':>12}{'final':>12}{'latency':>12}")
    for r in summary["table"]:
        latency = cell(r["detect_latency_s"]) if r["detect_latency_s"]["detected"] else "-"
        failed = f"  ({r['failed']} failed)" if r["failed"] else ""
        print(
            f"{r['scenario']:<22}{r['estimator']:<16}{cell(r['ate_rmse']):>12}"
            f"{cell(r['max_err']):>12}{cell(r['final_err']):>12}{latency:>12}{failed}"
        )


def worst(rows: list[dict], scenario: str, key: str) -> float | None:
    mine = [r for r in rows if r["scenario"] == scenario and r["estimator"] == "supervised"]
    if not mine:
        return None
    values = [r[key] for r in mine]
    return float("inf") if any(v is None for v in values) else max(values)


def mean_ate(rows: list[dict], scenario: str) -> float | None:
    values = [
        r["ate_rmse"]
        for r in rows
        if r["scenario"] == scenario
        and r["estimator"] == "supervised"
        and r["ate_rmse"] is not None
    ]
    return float(np.mean(values)) if values else None


def check(name: str, value: float | None, limit: float, unit: str, hint: str) -> None:
    if value is None:
        print(f"  n/a   {name} (add {hint} to --faults)")
        return
    status = "PASS" if value <= limit else "FAIL"
    print(f"  {status}  {name}: {value:.2f} {unit} (target <= {limit:g} {unit})")


def print_targets(rows: list[dict]) -> None:
    print("\ntargets (supervised estimator, worst seed; inf = a run failed or saw no event):")
    for scenario, limit in MAX_ERROR_TARGETS.items():
        check(f"{scenario} max error", worst(rows, scenario, "max_err"), limit, "m", scenario)
    clean, multipath = mean_ate(rows, "clean"), mean_ate(rows, "gnss_multipath")
    rise = None if clean is None or multipath is None else 100 * (multipath / clean - 1)
    check(
        "gnss_multipath ATE rise vs clean",
        rise,
        100 * MULTIPATH_ATE_RISE,
        "%",
        "clean and gnss_multipath",
    )
    pairs = {}
    for r in rows:
        if r["estimator"] in ("supervised", "graph") and r["max_err"] is not None:
            pairs.setdefault((r["scenario"], r["seed"]), {})[r["estimator"]] = r["max_err"]
    both = [p for p in pairs.values() if len(p) == 2]
    worse = [p for p in both if p["supervised"] > p["graph"] + 1e-9]
    if both:
        status = "PASS" if not worse else "FAIL"
        print(
            f"  {status}  supervised max error worse than graph-only in {len(worse)} of "
            f"{len(both)} runs"
        )
    else:
        print("  n/a   supervised vs graph-only (needs both estimators)")
    for scenario, limit in LATENCY_TARGETS.items():
        value = worst(rows, scenario, "detect_latency_s")
        check(f"{scenario} detection latency", value, limit, "s", scenario)
    print_consistency(rows)


def print_consistency(rows: list[dict]) -> None:
    """The EKF's NEES inside its 95 % bounds for >= 90 % of every run: per scenario the worst
    seed (which decides), the mean over seeds and how many runs fall short."""
    shares: dict[str, list[float]] = {}
    for r in rows:
        if r["estimator"] == "ekf":
            share = float("-inf") if r["nees_in_bounds"] is None else r["nees_in_bounds"]
            shares.setdefault(r["scenario"], []).append(share)
    if not shares:
        print("  n/a   EKF NEES (add ekf to --estimators)")
        return
    for scenario, values in shares.items():
        status = "PASS" if min(values) >= NEES_SHARE else "FAIL"
        short = sum(v < NEES_SHARE for v in values)
        print(
            f"  {status}  {scenario} EKF NEES inside its 95 % bounds: worst seed "
            f"{100 * min(values):.0f} %, mean {100 * np.mean(values):.0f} %, {short} of "
            f"{len(values)} runs below {100 * NEES_SHARE:.0f} %"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--faults", default="clean,gnss_outage_120s,radar_blackout_30s")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--estimators", default=None)
    parser.add_argument("--out", type=Path, default=None, help="keep the sweep here")
    parser.add_argument("--report", type=Path, default=None, help="check a finished sweep")
    args = parser.parse_args()
    if args.report is not None:
        doc = json.loads((args.report / "report.json").read_text())
        print_table(doc["summary"])
        print_targets(doc["runs"])
        return
    with tempfile.TemporaryDirectory(prefix="dropout-bench-") as tmp:
        out = args.out or Path(tmp) / "sweep"
        plan = plan_sweep(
            ScenarioName.ORCHARD,
            out,
            args.faults,
            args.seeds,
            args.duration,
            args.estimators,
            args.workers,
            force=out.exists(),
        )
        start = time.perf_counter()

        def progress(done: int, total: int, text: str) -> None:
            print(f"\r{done}/{total} units {text:<40}", end="", file=sys.stderr, flush=True)

        result = run_sweep(plan, progress)
        wall = time.perf_counter() - start
        print(file=sys.stderr)
        doc = json.loads(result.report.read_text())
        print_cost(out, wall, result.units, args)
        print_table(doc["summary"])
        print_targets(doc["runs"])
        errors = sorted({r["error"] for r in doc["runs"] if r["error"]})
        for error in errors[:5]:
            print(f"  error: {error}")
        if args.out:
            print(f"\nreport: {out / 'report.md'}")


if __name__ == "__main__":
    main()
