"""Importing radarslam pins the BLAS and OpenMP pools to one thread unless the user chose."""

import os
import subprocess
import sys

PRINT = (
    "import radarslam, os; print(os.environ['OPENBLAS_NUM_THREADS'], os.environ['OMP_NUM_THREADS'])"
)


def _run(env: dict[str, str]) -> str:
    clean = {k: v for k, v in os.environ.items() if not k.endswith("_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", PRINT], env={**clean, **env}, capture_output=True)
    return out.stdout.decode().strip()


def test_one_thread_by_default():
    assert _run({}) == "1 1"


def test_a_users_choice_is_kept():
    assert _run({"OPENBLAS_NUM_THREADS": "4"}) == "4 1"
