"""The supervisor with plain child processes (no Zenoh): restart with back-off, ordered stop."""

from __future__ import annotations

import asyncio
import signal
import sys

import pytest

from shared.launcher import Backoff, ProcessSpec, Supervisor, service_specs


def test_backoff_doubles_up_to_the_cap():
    b = Backoff(initial_s=0.5, factor=2, max_s=4)
    assert [b.delay(n) for n in range(1, 6)] == [0.5, 1.0, 2.0, 4.0, 4.0]


def test_service_specs_point_every_child_at_the_hub():
    specs = service_specs(["graph", "control"], hub="tcp/127.0.0.1:7999", config_file="/x.yaml")
    assert [s.name for s in specs] == ["router", "graph", "control"]
    assert specs[0].ready_endpoint == "tcp/127.0.0.1:7999"
    assert specs[1].argv[-2:] == ["-m", "services.graph"]
    assert all(s.env["CAUSALNAV_ZENOH__CONNECT"] == '["tcp/127.0.0.1:7999"]' for s in specs)
    assert all(s.env["CAUSALNAV_CONFIG"] == "/x.yaml" for s in specs)
    with pytest.raises(ValueError, match="unknown service"):
        service_specs(["navigator"])
    assert all("CAUSALNAV_CLOCK__SOURCE" not in s.env for s in specs)  # a robot: the wall clock


def test_with_the_simulator_every_service_runs_on_its_clock():
    specs = service_specs(["sim", "perception", "control"])
    assert all(s.env["CAUSALNAV_CLOCK__SOURCE"] == "sim" for s in specs)


async def test_a_crashing_child_is_restarted_with_backoff_and_logs_are_prefixed():
    lines: list[str] = []
    crash = ProcessSpec("crasher", [sys.executable, "-c", "print('hello'); raise SystemExit(3)"])
    steady = ProcessSpec("steady", [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"])
    sup = Supervisor([crash, steady], backoff=Backoff(initial_s=0.05, max_s=0.2), grace_s=2, out=lines.append, colour=False)
    await sup.start()
    for _ in range(100):
        if sup.children["crasher"].restarts >= 3:
            break
        await asyncio.sleep(0.05)
    codes = await sup.stop()
    assert sup.children["crasher"].restarts >= 3
    crasher_codes = sup.children["crasher"].exit_codes
    assert crasher_codes.count(3) >= 3 and set(crasher_codes) <= {3, -15}  # -15: stopped mid-restart
    assert sup.children["steady"].restarts == 0
    assert codes["steady"] == -15  # SIGTERM
    assert any(line.startswith("crasher | hello") for line in lines)
    assert any(line.startswith("steady  | up") for line in lines)
    assert any("crasher exited with status 3" in line for line in lines)


async def test_a_child_that_ignores_sigterm_is_killed_after_the_grace_period():
    stubborn = ProcessSpec(
        "stubborn",
        [sys.executable, "-c", "import signal, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); print('x', flush=True); time.sleep(60)"],
    )
    lines: list[str] = []
    sup = Supervisor([stubborn], grace_s=0.5, out=lines.append, colour=False)
    await sup.start()
    await asyncio.sleep(0.5)  # let it install its handler
    codes = await sup.stop()
    assert codes["stubborn"] == -9
    assert any("ignored SIGTERM" in line for line in lines)


def running(pid: int) -> bool:
    """Alive and not a zombie (an orphan's zombie waits for whoever adopts it to reap it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


async def test_a_killed_child_is_restarted_and_what_it_started_goes_with_it(tmp_path):
    """A service with a worker process (perception's odometry) SIGKILLed: the worker holds the
    output pipe open; the child is restarted all the same and the worker does not run on."""
    pids = tmp_path / "workers"
    script = ("import os, subprocess, sys, time\n"
              "w = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(60)'])\n"
              f"open({str(pids)!r}, 'a').write(f'{{w.pid}}\\n')\n"
              "print('up', flush=True)\n"
              "time.sleep(60)\n")
    spec = ProcessSpec("worker", [sys.executable, "-c", script])
    sup = Supervisor([spec], backoff=Backoff(initial_s=0.05, max_s=0.2), grace_s=2, out=lambda line: None, colour=False)
    await sup.start()
    try:
        for _ in range(100):
            if pids.exists() and pids.read_text().strip():
                break
            await asyncio.sleep(0.05)
        first = int(pids.read_text().split()[0])
        sup.children["worker"].process.send_signal(signal.SIGKILL)
        for _ in range(100):
            if sup.children["worker"].restarts >= 1:
                break
            await asyncio.sleep(0.05)
        assert sup.children["worker"].restarts == 1
        await asyncio.sleep(0.2)
        assert not running(first)  # the first worker is gone
    finally:
        await sup.stop()


async def test_a_child_that_cannot_run_as_configured_stops_the_stack_with_its_reason():
    """Status 2 is a configuration error: restarting would only repeat it, so the supervisor
    stops every child and says why, in the child's own words, and `up` exits 2."""
    lines: list[str] = []
    bad = ProcessSpec("planner", [sys.executable, "-c",
                                  "import sys, time; time.sleep(0.3); "
                                  "print('12:00:00 ERROR planner causalnav.planner: planner: bad configuration: "
                                  "planner loaded the map a.pbf, the robot is on b.pbf', flush=True); sys.exit(2)"])
    steady = ProcessSpec("steady", [sys.executable, "-c", "import time; print('up', flush=True); time.sleep(60)"])
    sup = Supervisor([steady, bad], backoff=Backoff(initial_s=0.05, max_s=0.2), grace_s=2, out=lines.append, colour=False)
    code = await asyncio.wait_for(sup.run_until_signalled(), 30)
    assert code == 2
    assert sup.children["planner"].restarts == 0 and sup.children["steady"].exit_codes == [-15]
    assert sup.fatal == "planner cannot run as configured: planner loaded the map a.pbf, the robot is on b.pbf"
    assert any(line.endswith(f"stopped: {sup.fatal}") for line in lines)
