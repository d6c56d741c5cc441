"""Background suppression for the phased-array sweeps (UC SmartFarm seed):

    I_bg(θs, f) = (1/N) Σ_j I_bg,j(θs, f),     I(θs, f) = I_raw(θs, f) - I_bg(θs, f)

per steering angle θs and range bin f, on magnitudes |PhaserSweep.data|. The background holds what
the radar sees with no scene (antenna coupling, leakage, fixed clutter of the mount). It comes from
an .npy file [steer, bin] or from the first N sweeps of a run. The difference is not clipped: cells
weaker than the background become negative, as in the seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from radarslam.types import PhaserSweep


def magnitude(sweep: PhaserSweep) -> np.ndarray:
    """Intensity |data| [steer, bin] of one sweep."""
    return np.abs(sweep.data)


def mean_background(captures: Sequence[np.ndarray] | np.ndarray) -> np.ndarray:
    """Mean over N background captures of their magnitudes: [N, steer, bin] -> [steer, bin]."""
    stack = np.abs(np.asarray(captures))
    if stack.ndim != 3 or len(stack) == 0:
        raise ValueError(f"need N >= 1 captures of shape [steer, bin], got shape {stack.shape}")
    return stack.mean(axis=0)


def _check_shape(background: np.ndarray, shape: tuple[int, ...] | None, what: str) -> None:
    if background.ndim != 2:
        raise ValueError(f"{what}: background must be [steer, bin], got shape {background.shape}")
    if shape is not None and background.shape != tuple(shape):
        raise ValueError(
            f"{what}: background shape {background.shape} does not match sweeps {tuple(shape)}"
        )


def subtract_background(data: np.ndarray, background: np.ndarray) -> np.ndarray:
    """I = |data| - I_bg for complex or magnitude data [steer, bin]."""
    _check_shape(background, np.shape(data), "subtract")
    return np.abs(data) - background


def save_background(path: str | Path, background: np.ndarray) -> None:
    """Write a [steer, bin] background as .npy (float64)."""
    background = np.asarray(background, dtype=np.float64)
    _check_shape(background, None, str(path))
    np.save(Path(path), background)


def load_background(path: str | Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a [steer, bin] background from .npy, checking it against the sweeps' `shape` if given.

    Raises ValueError on a wrong shape or a non-finite or complex array."""
    background = np.load(Path(path), allow_pickle=False)
    _check_shape(background, shape, str(path))
    if np.iscomplexobj(background) or not np.all(np.isfinite(background)):
        raise ValueError(f"{path}: background must be finite real magnitudes")
    return background.astype(np.float64)


class BackgroundLearner:
    """Builds the background from the first `n_captures` sweeps, then subtracts it.

    `process` returns None while learning, afterwards the suppressed intensity [steer, bin].
    """

    def __init__(self, n_captures: int):
        if n_captures < 1:
            raise ValueError(f"need at least one background capture, got {n_captures}")
        self.n_captures = n_captures
        self._sum: np.ndarray | None = None
        self._count = 0

    @property
    def ready(self) -> bool:
        return self._count >= self.n_captures

    @property
    def background(self) -> np.ndarray:
        if not self.ready or self._sum is None:
            raise ValueError(f"background has {self._count} of {self.n_captures} captures")
        return self._sum / self._count

    def process(self, sweep: PhaserSweep) -> np.ndarray | None:
        if self.ready:
            return subtract_background(sweep.data, self.background)
        self._learn(magnitude(sweep))
        return None

    def _learn(self, intensity: np.ndarray) -> None:
        if self._sum is None:
            _check_shape(intensity, None, "background capture")
            self._sum = np.zeros_like(intensity, dtype=np.float64)
        _check_shape(self._sum, intensity.shape, "background capture")
        self._sum += intensity
        self._count += 1
