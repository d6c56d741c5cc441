"""The front-end's compiled loops: numba, with the machine code cached across runs where it can be.

Numba caches beside the sources, else in the user's cache folder. An install that can write to
neither (a read-only site-packages run by a user without a home, as a service or a container
often is) would fail at import; there each loop is compiled in every process instead (a few
seconds), with one warning saying how to give it a cache.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

from numba import njit

NO_CACHE_WARNING = (
    "radarslam: numba found no writable cache folder, so the front-end's loops are compiled in "
    "every run (a few seconds); set NUMBA_CACHE_DIR to a writable folder to keep them"
)
_warned = False


def compiled(**options: Any) -> Callable[[Callable], Callable]:
    """`numba.njit(nogil=True, **options)`, cached when numba has somewhere to cache."""

    def decorate(function: Callable) -> Callable:
        try:
            return njit(cache=True, nogil=True, **options)(function)
        except RuntimeError as error:
            if "cannot cache" not in str(error):
                raise
            _warn_once()
            return njit(nogil=True, **options)(function)

    return decorate


def _warn_once() -> None:
    global _warned
    if not _warned:
        _warned = True
        warnings.warn(NO_CACHE_WARNING, RuntimeWarning, stacklevel=3)
