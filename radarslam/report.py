"""Plain-text reports printed by the CLI."""

from __future__ import annotations

from radarslam.datasets.base import DatasetSummary


def format_summary(s: DatasetSummary) -> str:
    lines = [
        f"path:          {s.path}",
        f"format:        {s.format}",
        f"duration:      {s.duration:.2f} s (first message at t = {s.start:.3f} s)",
        "streams:",
    ]
    width = max((len(st.name) for st in s.streams), default=0)
    kind_width = max((len(st.kind) for st in s.streams), default=0)
    for st in s.streams:
        counts = f"{st.count:>7d} msgs  {st.rate_hz:8.2f} Hz"
        lines.append(f"  {st.name:<{width}}  {st.kind:<{kind_width}}  {counts}")
    if s.radar:
        lines.append("radar:")
        lines += [f"  {key}: {value}" for key, value in s.radar.items()]
    lines.append(f"ground truth:  {'yes' if s.ground_truth else 'no'}")
    if s.extra:
        lines.append(f"scenario:      {s.extra.get('scenario')} (seed {s.extra.get('seed')})")
        faults = s.extra.get("faults") or []
        text = ", ".join(f"{f['kind']} {f['start']:g}-{f['end']:g} s" for f in faults) or "none"
        lines.append(f"faults:        {text}")
    return "\n".join(lines)
