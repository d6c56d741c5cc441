"""The compiled loops' cache fallback: no writable cache folder must not break the import."""

from __future__ import annotations

import warnings

import pytest

import frontend.compiled as compiled_module
from frontend.compiled import NO_CACHE_WARNING, compiled
from frontend.ppi import _deskewed_samples


def _sourceless_function():
    """A function whose source file does not exist: numba has nowhere to cache it, as with a
    read-only install run by a user without a home folder."""
    namespace: dict = {}
    code = compile("def twice(x):\n    return 2 * x\n", "/nonexistent/generated.py", "exec")
    exec(code, namespace)
    return namespace["twice"]


def test_a_loop_numba_cannot_cache_compiles_anyway_and_warns_once(monkeypatch):
    monkeypatch.setattr(compiled_module, "_warned", False)
    with pytest.warns(RuntimeWarning, match="NUMBA_CACHE_DIR") as caught:
        first = compiled()(_sourceless_function())
        second = compiled()(_sourceless_function())
    assert [str(w.message) for w in caught] == [NO_CACHE_WARNING]
    assert first(21) == 42 and second(2.5) == 5.0
    assert type(first._cache).__name__ == "NullCache"


def test_the_front_end_loops_are_cached_where_numba_can_write():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        cached = compiled()(lambda x: x + 1)  # defined in this file, which numba can cache beside
    assert type(cached._cache).__name__ != "NullCache"
    assert type(_deskewed_samples._cache).__name__ != "NullCache"
