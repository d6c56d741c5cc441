"""The rotation estimators' names, apart from `frontend.rotation` so that the CLI can offer them
without importing scipy and numba (about 0.5 s of every command's start)."""

from enum import StrEnum


class RotationMethod(StrEnum):
    RADON = "radon"
    RADON_EXPLICIT = "radon-explicit"
    FOURIER_MELLIN = "fourier-mellin"
