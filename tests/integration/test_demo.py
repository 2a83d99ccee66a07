"""`causalnav demo` end to end (slow: minutes of driving in real time): a goal in words over
HTTP, every service in its own process, the robot drives there; the outcome is printed and
the picture written."""

from __future__ import annotations

import subprocess
import sys

import pytest

from tests.conftest import free_port


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_the_demo_drives_to_a_goal_given_in_words(tmp_path):
    picture = tmp_path / "run.png"
    run = subprocess.run(
        [sys.executable, "-m", "shared.cli", "demo", "--hub", f"tcp/127.0.0.1:{free_port()}", "--goal",
         "the Ateneum art museum", "--drive-s", "600", "--picture", str(picture)],
        capture_output=True, text=True, timeout=880)
    out = run.stdout + run.stderr
    assert run.returncode == 0, out[-4000:]
    assert "== outcome: REACHED" in out and "collisions 0" in out, out[-4000:]
    assert picture.stat().st_size > 10_000
