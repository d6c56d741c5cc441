"""What `radarslam dropout` reports: per-run metrics, the summary, report.json/.md and figures.

report.json::

    {"runs": [{"scenario", "seed", "estimator", "ate_rmse", "max_err", "final_err",
               "detect_latency_s", "mode_time_s", "nees_in_bounds", "error"}, ...],
                                                    # scenarios x seeds x estimators
     "summary": {"scene", "duration", "seeds", "estimators", "scenarios": {name: spec},
                 "table": [{"scenario", "estimator", "runs", "failed",
                            "ate_rmse": {"mean", "std"}, "max_err": {...}, "final_err": {...},
                            "detect_latency_s": {"mean", "std", "detected"},
                            "mode_time_s": {mode: mean seconds},
                            "nees_in_bounds": {"mean", "std"}}, ...],
                 "figures": {scenario: "figures/<scenario>.png"}}}

Errors are position errors in metres against the ground truth: ate_rmse is their RMS, max_err
the largest, final_err the last. detect_latency_s is the time from the scenario's fault onset (its
earliest window start) to the first health transition out of OK, after the onset, of a sensor that
one of the faults starting then affects (None without such an event, or without a fault); 0 when
such a sensor is already out of OK at the onset (the simulated receiver's own random multipath
can start just before an injected jump: the monitor flags the sensor through the fault, and the
next transition, one fault later, would be no measure of it).
mode_time_s adds, per output mode, the time until the next output pose. nees_in_bounds (the
`ekf` estimator only) is the share of its poses whose NEES lies in the two-sided 95 % chi-square
interval with 3 dof. A std is None with fewer
than two runs; a failed run has None metrics and its exception text in "error".
"""

from __future__ import annotations

import json
import math
import textwrap
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sim.faults import FaultKind

if TYPE_CHECKING:
    from radarslam.dropout import EstimatorRunLike, SweepPlan

RUN_KEYS = (
    "scenario",
    "seed",
    "estimator",
    "ate_rmse",
    "max_err",
    "final_err",
    "detect_latency_s",
    "mode_time_s",
    "nees_in_bounds",
    "error",
)
ERROR_KEYS = ("ate_rmse", "max_err", "final_err")
FAULT_SENSORS: dict[str, tuple[str, ...]] = {
    FaultKind.GNSS_OUTAGE: ("gnss",),
    FaultKind.GNSS_MULTIPATH: ("gnss",),
    FaultKind.RADAR_BLACKOUT: ("radar", "radar_odometry"),
    FaultKind.RADAR_DEGRADED: ("radar", "radar_odometry"),
    FaultKind.GYRO_BIAS_STEP: ("gyro",),
    FaultKind.GYRO_DROPOUT: ("gyro",),
    FaultKind.ODOMETER_SLIP: ("odometer",),
    FaultKind.ODOMETER_DROPOUT: ("odometer",),
}
OK_STATE = "ok"
SERIES_POINTS = 2000  # error samples kept per run for the figures
TIME_EPS = 1e-6  # s
FIGURES_DIR = "figures"
FAULT_COLOURS: dict[str, str] = {
    FaultKind.GNSS_OUTAGE: "tab:blue",
    FaultKind.GNSS_MULTIPATH: "tab:cyan",
    FaultKind.RADAR_BLACKOUT: "tab:red",
    FaultKind.RADAR_DEGRADED: "tab:pink",
    FaultKind.GYRO_BIAS_STEP: "tab:green",
    FaultKind.GYRO_DROPOUT: "tab:olive",
    FaultKind.ODOMETER_SLIP: "tab:brown",
    FaultKind.ODOMETER_DROPOUT: "tab:orange",
}
TITLE_WIDTH = 110  # characters per title line
ERROR_FLOOR = 1e-3  # m: bottom of the log-scale error axis


# ---------------------------------------------------------------------------------------------
# One estimator run


def onset_and_sensors(faults: Sequence[dict[str, Any]]) -> tuple[float | None, set[str]]:
    """The earliest fault start and the sensors of the faults starting then."""
    if not faults:
        return None, set()
    onset = min(float(f["start"]) for f in faults)
    first = [f for f in faults if float(f["start"]) <= onset + TIME_EPS]
    return onset, {s for f in first for s in FAULT_SENSORS.get(f["kind"], ())}


def detect_latency(
    events: Sequence[Sequence[Any]], faults: Sequence[dict[str, Any]]
) -> float | None:
    onset, sensors = onset_and_sensors(faults)
    if onset is None:
        return None
    ordered = sorted((e for e in events if str(e[1]) in sensors), key=lambda e: float(e[0]))
    at_onset = {str(e[1]): str(e[3]).lower() for e in ordered if float(e[0]) < onset - TIME_EPS}
    if any(state != OK_STATE for state in at_onset.values()):
        return 0.0  # already flagged at the onset (an earlier fault of its own)
    for t, _sensor, old, new, _reason in ordered:
        out_of_ok = str(old).lower() == OK_STATE and str(new).lower() != OK_STATE
        if out_of_ok and float(t) >= onset - TIME_EPS:
            return max(0.0, float(t) - onset)
    return None


def mode_times(t: np.ndarray, modes: Sequence[str]) -> dict[str, float]:
    """Seconds per mode: each output pose holds its mode until the next one."""
    out: dict[str, float] = {}
    for mode, dt in zip(modes, np.diff(t), strict=False):
        if mode:
            out[str(mode)] = out.get(str(mode), 0.0) + float(dt)
    return out


def mode_changes(t: np.ndarray, modes: Sequence[str]) -> list[tuple[float, str]]:
    return [
        (float(t[i]), str(m)) for i, m in enumerate(modes) if m and (i == 0 or m != modes[i - 1])
    ]


def estimator_result(run: EstimatorRunLike, faults: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Metrics, a thinned error series, mode changes and events of one run (JSON-ready)."""
    t = np.asarray(run.t, dtype=float).reshape(-1)
    error = np.asarray(run.error, dtype=float).reshape(-1)
    if len(t) != len(error) or len(run.modes) not in (0, len(t)):
        raise ValueError(f"{len(t)} times, {len(error)} errors and {len(run.modes)} modes")
    finite = np.isfinite(error) & np.isfinite(t)
    if not finite.any():
        raise ValueError("no output pose with a finite error")
    tf, ef = t[finite], error[finite]
    step = max(1, math.ceil(len(tf) / SERIES_POINTS))
    return {
        "ate_rmse": float(np.sqrt(np.mean(ef**2))),
        "max_err": float(np.max(ef)),
        "final_err": float(ef[-1]),
        "detect_latency_s": detect_latency(run.events, faults),
        "mode_time_s": mode_times(t, run.modes),
        "nees_in_bounds": run.nees_in_bounds,
        "error": None,
        "series": {
            "t": np.round(tf[::step], 3).tolist(),
            "error": np.round(ef[::step], 4).tolist(),
        },
        "mode_changes": mode_changes(t, run.modes),
        "events": [[float(e[0]), *map(str, e[1:])] for e in run.events],
    }


# ---------------------------------------------------------------------------------------------
# The sweep's rows and summary


def unit_rows(
    unit: tuple[str, int], record: dict[str, Any] | None, estimators: Sequence[str], lost: str
) -> list[dict[str, Any]]:
    rows = []
    for name in estimators:
        result = (record or {}).get("results", {}).get(name)
        if record is None:
            error = f"worker lost: {lost}"
        elif record.get("error"):
            error = str(record["error"])
        elif result is None:
            error = "no result"
        else:
            error = result.get("error")
        row: dict[str, Any] = {"scenario": unit[0], "seed": unit[1], "estimator": name}
        for key in (*ERROR_KEYS, "detect_latency_s", "mode_time_s"):
            row[key] = None if error else result[key]
        row["nees_in_bounds"] = None if error else result.get("nees_in_bounds")
        row["error"] = error
        rows.append(row)
    return rows


def mean_std(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return {"mean": None, "std": None}
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if len(a) > 1 else None}


def summary_row(scenario: str, estimator: str, rows: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in rows if r["error"] is None]
    latencies = [r["detect_latency_s"] for r in ok if r["detect_latency_s"] is not None]
    nees = [r["nees_in_bounds"] for r in ok if r.get("nees_in_bounds") is not None]
    modes: dict[str, float] = {}
    for r in ok:
        for mode, seconds in r["mode_time_s"].items():
            modes[mode] = modes.get(mode, 0.0) + seconds / len(ok)
    return {
        "scenario": scenario,
        "estimator": estimator,
        "runs": len(ok),
        "failed": len(rows) - len(ok),
        **{key: mean_std([r[key] for r in ok]) for key in ERROR_KEYS},
        "detect_latency_s": {**mean_std(latencies), "detected": len(latencies)},
        "mode_time_s": modes,
        "nees_in_bounds": mean_std(nees),
    }


def summarise(plan: SweepPlan, rows: list[dict[str, Any]], figures: dict[str, str]) -> dict:
    table = [
        summary_row(
            s.name,
            name,
            [r for r in rows if r["scenario"] == s.name and r["estimator"] == name],
        )
        for s in plan.scenarios
        for name in plan.estimators
    ]
    return {
        "scene": plan.scene.value,
        "duration": plan.duration,
        "seeds": plan.seeds,
        "estimators": list(plan.estimators),
        "scenarios": {s.name: s.spec for s in plan.scenarios},
        "table": table,
        "figures": figures,
    }


# ---------------------------------------------------------------------------------------------
# Markdown


def _pm(stat: dict[str, Any], digits: int = 2) -> str:
    if stat["mean"] is None:
        return "-"
    if stat["std"] is None:
        return f"{stat['mean']:.{digits}f}"
    return f"{stat['mean']:.{digits}f} ± {stat['std']:.{digits}f}"


def format_markdown(summary: dict, rows: list[dict[str, Any]]) -> str:
    lines = [
        f"# Dropout sweep: {summary['scene']}, {summary['duration']:g} s, {summary['seeds']} seeds",
        "",
        "Errors are position errors against the ground truth, in metres, mean ± std over seeds. "
        "Detection latency: fault onset to the first health event of the affected sensor "
        "(runs that detected it / runs). Time per mode: mean seconds per run. NEES: share of the "
        "EKF's poses inside the 95 % chi-square interval (a consistent filter has about 95 %).",
        "",
        "| scenario | estimator | ATE RMSE (m) | max error (m) | final error (m) "
        "| detection latency (s) | time per mode (s) | NEES in bounds | runs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in summary["table"]:
        lat = r["detect_latency_s"]
        latency = f"{_pm(lat)} ({lat['detected']}/{r['runs']})" if lat["detected"] else "-"
        modes = ", ".join(f"{m} {s:.0f}" for m, s in sorted(r["mode_time_s"].items())) or "-"
        failed = f" ({r['failed']} failed)" if r["failed"] else ""
        nees = r.get("nees_in_bounds") or {"mean": None}
        consistency = "-" if nees["mean"] is None else f"{100 * nees['mean']:.0f} %"
        lines.append(
            f"| {r['scenario']} | {r['estimator']} | {_pm(r['ate_rmse'])} | {_pm(r['max_err'])} "
            f"| {_pm(r['final_err'])} | {latency} | {modes} | {consistency} "
            f"| {r['runs']}{failed} |"
        )
    lines += ["", "## Scenarios", ""]
    lines += [
        f"- `{name}`: `{spec or '(no fault)'}`" for name, spec in summary["scenarios"].items()
    ]
    failures = [r for r in rows if r["error"]]
    if failures:
        lines += ["", "## Failed runs", ""]
        lines += [
            f"- {r['scenario']} seed {r['seed']} {r['estimator']}: {r['error']}" for r in failures
        ]
    lines += ["", "## Figures", ""]
    lines += [f"- [{name}]({path})" for name, path in summary["figures"].items()]
    lines += [""] + [f"![{name}]({path})" for name, path in summary["figures"].items()]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------------------------------
# Figures


def _fault_colour(kind: str) -> str:
    return FAULT_COLOURS.get(kind, "tab:gray")


def scenario_figure(title: str, records: list[dict[str, Any]], estimators: Sequence[str], path):
    """Position error against time per estimator (first seed bold, others thin), fault windows
    shaded, the supervised estimator's mode changes (first seed) marked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.5), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    ordered = sorted(records, key=lambda r: r["seed"])
    shaded: set[str] = set()
    for f in ordered[0]["faults"] if ordered else []:
        label = None if f["kind"] in shaded else f["kind"]
        ax.axvspan(f["start"], f["end"], color=_fault_colour(f["kind"]), alpha=0.12, label=label)
        shaded.add(f["kind"])
    colours = {name: f"C{i}" for i, name in enumerate(estimators)}
    labelled: set[str] = set()
    for i, record in enumerate(ordered):
        for name in estimators:
            result = record.get("results", {}).get(name) or {}
            if "series" not in result:
                continue
            e = np.maximum(np.asarray(result["series"]["error"]), ERROR_FLOOR)
            ax.plot(
                result["series"]["t"],
                e,
                color=colours[name],
                lw=1.4 if i == 0 else 0.5,
                alpha=1.0 if i == 0 else 0.35,
                label=None if name in labelled else name,
                zorder=3 if name == "supervised" else 2,  # on top of the graph it mostly equals
            )
            labelled.add(name)
    supervised = (ordered[0].get("results", {}).get("supervised") or {}) if ordered else {}
    for k, (t, mode) in enumerate(supervised.get("mode_changes", [])):
        if k:
            label = "supervised mode change" if k == 1 else None
            ax.axvline(t, color="k", ls=":", lw=0.8, label=label)
        ax.annotate(
            mode,
            (t, 1.0),
            xycoords=("data", "axes fraction"),
            rotation=90,
            fontsize=7,
            va="top",
            ha="right",
        )
    if not labelled:
        ax.text(0.5, 0.5, "no successful run", transform=ax.transAxes, ha="center")
    else:
        ax.set_yscale("log")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_title("\n".join(textwrap.wrap(title, TITLE_WIDTH)), fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.savefig(path, dpi=110)
    return path


# ---------------------------------------------------------------------------------------------
# Writing


def write_report(
    plan: SweepPlan, records: list[dict[str, Any] | None], lost: dict[str, str]
) -> tuple[Path, int]:
    """report.md, figures and (last) report.json; returns its path and the failed-run count."""
    from radarslam.dropout import write_atomic

    rows = []
    for unit, record in zip(plan.units, records, strict=True):
        rows += unit_rows(
            (unit.scenario, unit.seed), record, plan.estimators, lost.get(unit.key, "")
        )
    (plan.out / FIGURES_DIR).mkdir(exist_ok=True)
    figures = {}
    for s in plan.scenarios:
        mine = [r for r in records if r is not None and r["scenario"] == s.name]
        relative = f"{FIGURES_DIR}/{s.name}.png"
        title = f"{plan.scene.value} {s.name}: {s.spec.replace(',', ', ') or 'no fault'}"
        scenario_figure(
            title,
            mine,
            plan.estimators,
            plan.out / relative,
        )
        figures[s.name] = relative
    summary = summarise(plan, rows, figures)
    write_atomic(plan.out / "report.md", format_markdown(summary, rows))
    report = plan.out / "report.json"
    write_atomic(report, json.dumps({"runs": rows, "summary": summary}, indent=1))
    return report, sum(1 for r in rows if r["error"])
