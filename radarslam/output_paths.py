"""Checks on where a command writes, made before any work starts: a run must not compute for
minutes and then fail to write its result."""

from __future__ import annotations

import tempfile
from pathlib import Path

from radarslam.errors import RadarSlamError


def check_writable(folder: Path) -> None:
    """That files can be made in `folder`, or, where it does not exist yet, in its nearest
    existing ancestor (a probe file, removed at once)."""
    existing = folder.absolute()
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise RadarSlamError(f"{folder}: {existing} is not a folder")
    try:
        with tempfile.TemporaryFile(dir=existing):
            pass
    except OSError as exc:
        raise RadarSlamError(f"{folder}: cannot write in {existing} ({exc.strerror})") from None
