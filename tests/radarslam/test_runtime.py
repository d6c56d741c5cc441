import platform
import sys

import pytest

from radarslam.runtime import keep_freed_memory


@pytest.mark.skipif(
    not sys.platform.startswith("linux") or platform.libc_ver()[0] != "glibc", reason="glibc only"
)
def test_glibc_keeps_freed_memory_for_reuse():
    assert keep_freed_memory()  # mallopt returns 0 for a parameter or value it rejects
