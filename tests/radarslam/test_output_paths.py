"""Where a command writes is checked before it works: missing folders are fine, others are not."""

from pathlib import Path

import pytest

from radarslam.errors import RadarSlamError
from radarslam.output_paths import check_writable


def test_a_missing_folder_is_checked_where_it_would_be_made_and_not_made(tmp_path):
    check_writable(tmp_path / "a" / "b")
    assert list(tmp_path.iterdir()) == []  # neither the folders nor the probe are left


def test_a_file_in_the_way_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(RadarSlamError, match="is not a folder"):
        check_writable(tmp_path / "f" / "sub")


@pytest.mark.skipif(not Path("/proc/self").exists(), reason="needs Linux /proc")
def test_a_folder_that_takes_no_files_is_refused():
    with pytest.raises(RadarSlamError, match=r"cannot write in /proc \("):
        check_writable(Path("/proc/radarslam-probe/out"))
