"""Fixtures shared by the suite: a real Zenoh hub in its own process, on a free loopback port."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from collections.abc import AsyncIterator, Iterator
from pathlib import Path

import pytest

from shared.bus import Bus
from shared.config import BusSettings, ZenohSettings
from shared.router import wait_for_port

REPO = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(argv: list[str], env: dict[str, str] | None = None, **kwargs) -> subprocess.Popen:
    """A child process of the test, in the repo, with unbuffered output."""
    return subprocess.Popen(
        argv,
        cwd=REPO,
        env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **kwargs,
    )


async def malformed_counted(health, what: str, reports: int = 20) -> None:
    """Wait until a service's health reports a malformed message (at most `reports` reports)."""
    for _ in range(reports):
        report = (await health.recv(timeout=5)).message
        if sum(report.malformed.values()) >= 1:
            return
    raise AssertionError(f"the malformed {what} was not counted")


def stop(process: subprocess.Popen, timeout: float = 10.0) -> int:
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        try:
            process.wait(timeout)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)
    return process.returncode


@pytest.fixture(scope="session")
def hub() -> Iterator[str]:
    """Endpoint of a hub (causalnav router) running in its own process for the whole session."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = spawn([sys.executable, "-m", "shared.cli", "router", "--listen", endpoint])
    try:
        assert wait_for_port(endpoint, 20), "the hub did not start"
        yield endpoint
    finally:
        stop(router)


@pytest.fixture
def hub_env(hub: str) -> dict[str, str]:
    """Environment that points a child service or tool at the test hub."""
    return {"CAUSALNAV_ZENOH__CONNECT": json.dumps([hub])}


def peer_settings(hub: str) -> ZenohSettings:
    return ZenohSettings(connect=[hub])


@pytest.fixture
async def make_bus(hub: str) -> AsyncIterator:
    """`await make_bus(**bus_settings)` → an open Bus on the hub, closed after the test."""
    buses: list[Bus] = []

    async def make(**bus_options) -> Bus:
        bus = Bus(peer_settings(hub), BusSettings(**bus_options))
        await bus.open()
        buses.append(bus)
        return bus

    yield make
    for bus in buses:
        await bus.close()

from tests.campus import campus_file  # noqa: E402,F401  (the small campus map, for every test that names it)
