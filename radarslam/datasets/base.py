"""The dataset reader interface and the registry that detects a format from a path's layout."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from radarslam.errors import DatasetError
from radarslam.types import Record


@dataclass
class StreamInfo:
    name: str
    kind: str
    count: int
    rate_hz: float


@dataclass
class DatasetSummary:
    path: Path
    format: str
    duration: float
    start: float
    streams: list[StreamInfo]
    radar: dict[str, object] = field(default_factory=dict)
    ground_truth: bool = False
    extra: dict[str, Any] = field(default_factory=dict)


class DatasetReader(ABC):
    """One class per on-disk format. Readers convert frames and units to the project's
    conventions."""

    format_name: ClassVar[str]

    def __init__(self, path: Path):
        self.path = path

    @classmethod
    @abstractmethod
    def detect(cls, path: Path) -> bool:
        """True if `path` looks like this format (cheap: layout only)."""

    @abstractmethod
    def records(self) -> Iterator[Record]:
        """Time-ordered typed records."""

    @abstractmethod
    def summary(self) -> DatasetSummary:
        """Streams, counts, rates, duration, radar geometry, ground truth."""


REGISTRY: list[type[DatasetReader]] = []


def register(cls: type[DatasetReader]) -> type[DatasetReader]:
    REGISTRY.append(cls)
    return cls


def open_dataset(path: str | Path) -> DatasetReader:
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or directory")
    for cls in REGISTRY:
        if cls.detect(path):
            return cls(path)
    names = ", ".join(c.format_name for c in REGISTRY)
    raise DatasetError(f"{path}: not a supported dataset (supported: {names})")
