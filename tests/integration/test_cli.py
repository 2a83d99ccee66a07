"""`causalnav up`, `monitor` and `status` as a user runs them: real processes on a real hub."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from shared.messages import Health
from tests.conftest import free_port, spawn, stop
from tests.integration.test_processes import start_peer

CLI = [sys.executable, "-m", "shared.cli"]


async def health_of(sub, service: str, not_pid: int | None = None, timeout: float = 20.0) -> Health:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = await sub.recv(timeout=deadline - time.monotonic())
        if got.message.service == service and got.message.pid != not_pid:
            return got.message
    raise AssertionError(f"no health from {service}")


async def test_up_restarts_a_killed_service_and_stops_cleanly(make_bus):
    hub = f"tcp/127.0.0.1:{free_port()}"
    robot = f"up{free_port()}"
    env = {"CAUSALNAV_HEALTH_PERIOD_S": "0.2", "CAUSALNAV_ROBOT": robot}
    up = spawn([*CLI, "up", "--hub", hub, "--only", "graph,control", "--grace", "5"], env=env, start_new_session=True)
    try:
        from shared.bus import Bus
        from shared.config import ZenohSettings

        async with Bus(ZenohSettings(connect=[hub])) as bus:
            sub = bus.subscribe(f"causalnav/{robot}/*/health", Health)
            first = await health_of(sub, "graph")
            control = await health_of(sub, "control")
            os.kill(first.pid, signal.SIGKILL)
            again = await health_of(sub, "graph", not_pid=first.pid)
            assert again.pid != first.pid
            assert (await health_of(sub, "control")).pid == control.pid  # the others kept running
            alive = await bus.alive(f"causalnav/{robot}/alive/*")
            assert alive == [f"causalnav/{robot}/alive/control", f"causalnav/{robot}/alive/graph"]
        up.send_signal(signal.SIGTERM)
        output, _ = up.communicate(timeout=20)
    finally:
        stop(up)
    assert up.returncode == 0, output
    assert "graph exited with status -9" in output and "restarting in" in output
    assert "stopped cleanly" in output
    for pid in (again.pid, control.pid):
        assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"


def test_monitor_prints_a_message_published_by_another_process(hub):
    key = f"causalnav/test/monitor/{free_port()}"
    publisher = start_peer("publish", hub, key)
    try:
        result = subprocess.run([*CLI, "monitor", key, "--count", "1", "--hub", hub], capture_output=True, text=True, timeout=30)
    finally:
        stop(publisher)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 1
    record = json.loads(lines[0])
    assert record["key"] == key and record["type"] == "Text"
    assert record["message"]["text"].isdigit()


def test_monitor_summarises_arrays_and_reports_undecodable_payloads(hub):
    key = f"causalnav/test/monitor/{free_port()}"
    script = f"""
import asyncio, numpy as np
from shared.bus import Bus
from shared.config import ZenohSettings
from shared.messages import PointCloud
async def main():
    async with Bus(ZenohSettings(connect=[{hub!r}])) as bus:
        pub = bus.publisher({key!r}, PointCloud)
        print("ready", flush=True)
        await pub.wait_for_subscribers(20)
        for _ in range(100):
            bus.session.put({key!r}, b"garbage")
            pub.put(PointCloud(points=np.array([[1, 2, 3], [4, 5, 9]], np.float32)))
            await asyncio.sleep(0.1)
asyncio.run(main())
"""
    publisher = spawn([sys.executable, "-c", script])
    try:
        assert publisher.stdout.readline().strip() == "ready"
        result = subprocess.run([*CLI, "monitor", key, "--count", "2", "--hub", hub], capture_output=True, text=True, timeout=30)
    finally:
        stop(publisher)
    records = [json.loads(line) for line in result.stdout.splitlines()]
    errors = [r for r in records if "error" in r]
    clouds = [r for r in records if r.get("type") == "PointCloud"]
    assert errors and "MalformedPayload" in errors[0]["error"]
    assert clouds and clouds[0]["message"]["points"] == {"array": {"shape": [2, 3], "dtype": "<f4", "min": 1.0, "max": 9.0}}


def test_status_lists_live_services(hub, hub_env):
    robot = f"st{free_port()}"
    service = spawn([sys.executable, "-m", "services.planner"], env={**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_HEALTH_PERIOD_S": "0.2"})
    try:
        rows = []
        for _ in range(30):
            result = subprocess.run([*CLI, "status", "--hub", hub, "--robot", robot, "--json"], capture_output=True, text=True, timeout=30)
            rows = [json.loads(line) for line in result.stdout.splitlines()]
            if rows and "pid" in rows[0]:
                break
            time.sleep(0.3)
        assert rows and rows[0]["service"] == "planner" and rows[0]["pid"] == service.pid
        # no simulator here: it waits for the map frame, up but not ready
        assert rows[0]["state"] == "starting" and "in_hz" in rows[0] and "out_hz" in rows[0]
        assert rows[0]["cpu_s"] > 0 and rows[0]["cpu_pct"] >= 0
        table = subprocess.run([*CLI, "status", "--hub", hub, "--robot", robot], capture_output=True, text=True,
                               timeout=30, env={**os.environ, "COLUMNS": "200"})
        assert "planner" in table.stdout and "starting" in table.stdout and "in Hz" in table.stdout
        assert "CPU %" in table.stdout
    finally:
        assert stop(service) == 0
    result = subprocess.run([*CLI, "status", "--hub", hub, "--robot", robot], capture_output=True, text=True, timeout=30)
    assert result.returncode == 1 and "no live services" in result.stdout


def test_monitor_as_a_table_has_a_row_per_key_with_its_rate_and_latest_value(hub):
    keys = [f"causalnav/test/table/{free_port()}/a", f"causalnav/test/table/{free_port()}/b"]
    script = f"""
import asyncio
from shared.bus import Bus
from shared.config import ZenohSettings
from shared.messages import Text
async def main():
    async with Bus(ZenohSettings(connect=[{hub!r}])) as bus:
        pubs = [bus.publisher(k, Text) for k in {keys!r}]
        print("ready", flush=True)
        await pubs[0].wait_for_subscribers(20)
        for n in range(400):
            pubs[0].put(Text(text=f"a{{n}}"))
            if n % 4 == 0:
                pubs[1].put(Text(text=f"b{{n}}"))
            await asyncio.sleep(0.02)
asyncio.run(main())
"""
    publisher = spawn([sys.executable, "-c", script])
    try:
        assert publisher.stdout.readline().strip() == "ready"
        pattern = keys[0].rsplit("/", 2)[0].rsplit("/", 1)[0] + "/**"
        result = subprocess.run([*CLI, "monitor", pattern, "--format", "table", "--duration", "4", "--hub", hub],
                                capture_output=True, text=True, timeout=60, env={**os.environ, "COLUMNS": "200"})
    finally:
        stop(publisher)
    assert result.returncode == 0, result.stderr
    out = result.stdout
    for key in keys:
        assert key in out
    assert "Hz" in out and "latest" in out  # the rows themselves: tests/shared/test_monitor.py
    bad = subprocess.run([*CLI, "monitor", "--format", "xml", "--hub", hub], capture_output=True, text=True, timeout=30)
    assert bad.returncode != 0 and "json or table" in bad.stderr
