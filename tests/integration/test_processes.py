"""Real OS processes on a real hub: typed messages, queries and liveliness cross process lines."""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess
import sys
import time

from shared.messages import Text
from tests.conftest import free_port, spawn, stop


def start_peer(mode: str, hub: str, key: str) -> subprocess.Popen:
    process = spawn([sys.executable, "-m", "tests.integration.peer", mode, hub, key])
    line = process.stdout.readline()
    assert line.strip() == "ready", f"peer did not start: {line!r}"
    return process


async def test_two_processes_exchange_typed_messages(hub, make_bus):
    key = f"causalnav/test/proc/{free_port()}"
    bus = await make_bus()
    sub = bus.subscribe(key, Text)
    publisher = start_peer("publish", hub, key)
    try:
        first = await sub.recv(timeout=10)
        second = await sub.recv(timeout=5)
        assert isinstance(first.message, Text)
        assert int(second.message.text) > int(first.message.text)
        assert second.message.stamp == float(second.message.text)
    finally:
        assert stop(publisher) == 0  # SIGTERM is a clean stop: the session closes, no hang


async def test_queryable_in_another_process_answers_get(hub, make_bus):
    key = f"causalnav/test/query/{free_port()}"
    server = start_peer("serve", hub, key)
    try:
        bus = await make_bus()
        replies = []
        for _ in range(50):  # the queryable's declaration reaches us shortly after "ready"
            if replies := await bus.get(key, Text, request=Text(text="ping"), timeout=2):
                break
            await asyncio.sleep(0.1)
        assert [r.message.text for r in replies] == [f"{server.pid}: ping"]
    finally:
        stop(server)


async def test_liveliness_token_disappears_within_a_second_of_sigkill(hub, make_bus):
    key = f"causalnav/test{free_port()}/alive/victim"
    bus = await make_bus()
    watch = bus.watch_liveliness(key)
    holder = start_peer("token", hub, key)
    try:
        assert await asyncio.wait_for(anext(watch), 10) == (key, True)
        killed_at = time.monotonic()
        os.kill(holder.pid, signal.SIGKILL)
        assert await asyncio.wait_for(anext(watch), 5) == (key, False)
        gone_after = time.monotonic() - killed_at
        assert gone_after < 1.0, f"token lingered {gone_after:.2f} s"
    finally:
        holder.kill()
        holder.wait()
        await watch.aclose()
