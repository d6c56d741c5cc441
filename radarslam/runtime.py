"""Process-wide settings for the numerical hot paths."""

from __future__ import annotations

import ctypes
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
MMAP_THRESHOLD = 64 << 20  # bytes: blocks below this come from the reusable heap
TRIM_THRESHOLD = 128 << 20  # bytes of free heap kept rather than handed back to the kernel


def keep_freed_memory() -> bool:
    """Let glibc reuse freed blocks of up to 64 MiB instead of mapping fresh pages for each.

    Every scan allocates and frees arrays of about a megabyte (maps, spectra, correlation
    surfaces). By default glibc may serve each one from newly mapped pages, and the page faults
    then cost more than the arithmetic: the Navtech front-end benchmark took 28-33 ms a pair
    instead of 21-23 ms. Returns whether the setting took effect (glibc only; elsewhere a no-op).
    """
    if not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (musl, ...)
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(
        mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD)
    )
