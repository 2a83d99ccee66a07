"""A service process runs numpy's BLAS on one thread unless told otherwise (services/__init__):
with a pool per process, idle pool threads spin on the cores the other services need."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COUNT_THREADS = "import services, numpy, os; print(len(os.listdir('/proc/self/task')))"


def threads_after_import(**env: str) -> int:
    clean = {k: v for k, v in os.environ.items() if k not in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
    out = subprocess.run([sys.executable, "-c", COUNT_THREADS], env={**clean, **env}, cwd=ROOT,
                         capture_output=True, text=True, timeout=60, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not Path("/proc/self/task").is_dir() or (os.cpu_count() or 1) < 2,
                    reason="counts threads in /proc; needs 2 cores for a pool to have a second thread")
def test_numpy_in_a_service_process_has_no_pool_threads_unless_asked():
    assert threads_after_import() == 1
    assert threads_after_import(OPENBLAS_NUM_THREADS="2") == 2  # the user's choice stands
