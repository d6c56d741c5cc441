"""Reading a written .rrd back for tests: rows per entity and the values of one column."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any


def _chunks(path: Path):
    from rerun.chunk import RrdReader

    return RrdReader(path).store().stream().to_chunks()


def entity_rows(path: Path) -> Counter[str]:
    """Temporal (non-static) rows per entity path."""
    rows: Counter[str] = Counter()
    for chunk in _chunks(path):
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def column_values(path: Path, entity: str, column: str) -> list[Any]:
    """One value per temporal row of `entity` (e.g. column "Points2D:positions": the points)."""
    values: list[Any] = []
    for chunk in _chunks(path):
        if chunk.entity_path == entity and not chunk.is_static:
            values += chunk.to_record_batch().column(column).to_pylist()
    return values


def recording_name(path: Path) -> str:
    for chunk in _chunks(path):
        batch = chunk.to_record_batch()
        if "RecordingInfo:name" in batch.schema.names:
            return batch.column("RecordingInfo:name").to_pylist()[0][0]
    raise AssertionError(f"{path} has no recording name")
