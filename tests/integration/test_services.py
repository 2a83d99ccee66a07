"""Each service starts as its own process, joins the bus, reports health and stops on SIGTERM."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys
import time
import urllib.error
import urllib.request

import pytest

from shared.keys import SERVICES
from shared.messages import ClockTick, Health
from tests.conftest import free_port, spawn, stop


@pytest.mark.parametrize("service", SERVICES)
async def test_service_process_joins_the_bus_and_stops_cleanly(service, hub_env, make_bus):
    robot = f"s{free_port()}"
    port = free_port()
    env = {**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_HEALTH_PERIOD_S": "0.2", "CAUSALNAV_RETRIEVAL__HTTP_PORT": str(port)}
    bus = await make_bus()
    health = bus.subscribe(f"causalnav/{robot}/{service}/health", Health)
    clock = bus.subscribe("causalnav/sim/clock", ClockTick)
    process = spawn([sys.executable, "-m", f"services.{service}"], env=env)
    try:
        report = (await health.recv(timeout=20)).message
        assert report.service == service and report.pid == process.pid
        if service == "sim":
            # the first tick comes after the simulator has loaded Helsinki and built its scene
            first = (await clock.recv(timeout=60)).message
            second = (await clock.recv(timeout=5)).message
            assert second.tick > first.tick and second.stamp > first.stamp
        if service == "retrieval":
            # its first health report can precede the HTTP server's socket (on a busy machine)
            deadline = time.monotonic() + 20
            while True:
                try:
                    with urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=5) as reply:
                        assert json.loads(reply.read())["status"] == "ok"
                    break
                except urllib.error.URLError:
                    if time.monotonic() > deadline:
                        raise
                    await asyncio.sleep(0.2)
    finally:
        code = stop(process)
    output = process.stdout.read()
    assert code == 0, output
    assert f"{service} stopping" in output


def test_a_service_with_a_bad_config_says_why_and_exits(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("health_period_s: [not, a, number]\n")
    started = time.monotonic()
    result = subprocess.run([sys.executable, "-m", "services.graph", "--config", str(bad)], capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and time.monotonic() - started < 30
    assert "Traceback" not in result.stderr
    assert "health_period_s" in result.stderr


async def test_a_service_started_with_a_niceness_runs_at_it(hub_env, make_bus):
    """`niceness` (here from the environment) is added to the process's own as it starts: a
    service off the sensor-to-command loop can yield the cores."""
    import os

    robot = f"s{free_port()}"
    env = {**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_HEALTH_PERIOD_S": "0.2", "CAUSALNAV_NICENESS": "4"}
    bus = await make_bus()
    health = bus.subscribe(f"causalnav/{robot}/graph/health", Health)
    process = spawn([sys.executable, "-m", "services.graph"], env=env)
    try:
        await health.recv(timeout=20)
        assert os.getpriority(os.PRIO_PROCESS, process.pid) == os.getpriority(os.PRIO_PROCESS, 0) + 4
    finally:
        code = stop(process)
    output = process.stdout.read()
    assert code == 0, output
    assert "niceness +4" in output
