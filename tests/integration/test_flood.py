"""A flood of bad payloads on every key each service subscribes to, while a mission runs:
random bytes, broken framing, envelopes of unknown types or versions, fields that do not
validate, NaN and infinity where a measurement goes, stamps an hour ahead. No service crashes
(every pid is the one it started with), each one's malformed count grows by what it was sent
on each key it follows (exactly, where its queue dropped nothing), and the robot still gets
to its goal.

`FLOOD_PER_KEY` payloads a key in the default suite; the slow test sends 10 000 a key."""

from __future__ import annotations

import asyncio
import math
import os
import signal
import struct
import time

import msgpack
import numpy as np
import pytest

from shared.bus import Bus
from shared.codec import MAGIC, encode, frame
from shared.config import ZenohSettings
from shared.http_client import post_goal
from shared.keys import SERVICES, KeySpace
from shared.messages import (
    ControlCommand,
    EgoState,
    Health,
    NavState,
    NavStatus,
    PointCloud,
    Pose,
    Vec3,
)
from shared.router import wait_for_port
from tests.conftest import free_port
from tests.integration.test_second_map import LIGHT, ended, until_the_goal_ends, up
from tests.town import FAR_TOWN, write_town

FLOOD_PER_KEY = 300


def bad_payloads(count: int, seed: int) -> list[bytes]:
    """`count` payloads, each malformed one way or another (none a message a service could use)."""
    rng = np.random.default_rng(seed)
    future = time.time() + 3600.0  # a wall-clock hour ahead; the simulated clock is far behind it too
    makers = [
        lambda: rng.bytes(int(rng.integers(1, 300))),  # noise
        lambda: MAGIC + struct.pack("<I", 10**6) + rng.bytes(20),  # an envelope longer than the payload
        lambda: frame(rng.bytes(int(rng.integers(1, 60)))),  # framing right, not msgpack
        lambda: frame(msgpack.packb(["NoSuchMessage", 1, {}])),
        lambda: frame(msgpack.packb(["ControlCommand", 999, {"linear": 1.0}])),  # a version nobody reads
        lambda: frame(msgpack.packb(["ControlCommand", 1, {"linear": "fast", "angular": [1, 2]}])),
        lambda: frame(msgpack.packb([1, 2, 3])),
        lambda: encode(ControlCommand(stamp=1.0, linear=math.nan, angular=0.0)),  # NaN speed
        lambda: encode(EgoState(stamp=1.0, pose=Pose(x=math.inf), velocity=Vec3(y=-math.inf))),
        lambda: encode(PointCloud(stamp=1.0, points=np.full((50, 3), np.nan, np.float32))),
        lambda: encode(ControlCommand(stamp=future, linear=1.5, angular=0.0, reason="from the future")),
    ]
    return [makers[i % len(makers)]() for i in range(count)]


def counts(reports: dict[str, Health], what: str) -> dict[tuple[str, str], int]:
    return {(service, key): n for service, h in reports.items() for key, n in getattr(h, what).items()}


async def flood_during_a_mission(tmp_path, per_key: int) -> None:
    town = write_town(tmp_path, FAR_TOWN, "far-town.geojson")
    hub, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    stack = up(hub, "--sim", "--map", str(town), env={**LIGHT, "CAUSALNAV_RETRIEVAL__HTTP_PORT": str(port)})
    outcome = None
    try:
        assert await asyncio.to_thread(wait_for_port, hub, 30), "the hub did not start"
        async with Bus(ZenohSettings(mode="client", connect=[hub], listen=[])) as bus:
            keys = KeySpace()
            health = bus.subscribe(keys.all_health, Health, queue_size=512)
            statuses = bus.subscribe(keys.nav_status, NavStatus, queue_size=512)
            reply = await post_goal(port, {"instruction": "take me to the library"}, wait_s=180.0)
            assert reply.goal is not None, reply.why
            before: dict[str, Health] = {}
            deadline = time.monotonic() + 60
            while len(before) < len(SERVICES) and time.monotonic() < deadline:
                h = (await health.recv(timeout=10)).message
                if h.state == "ok":
                    before[h.service] = h
            assert set(before) == set(SERVICES), set(before)
            # every key some service subscribes to, flooded in bursts its queues can take
            targets = sorted({key for h in before.values() for key in h.subscribed})
            session = bus.session
            publishers = {key: session.declare_publisher(key) for key in targets}
            payloads = bad_payloads(per_key, seed=7)
            for start in range(0, per_key, 8):
                for pub in publishers.values():
                    for payload in payloads[start:start + 8]:
                        pub.put(payload)
                await asyncio.sleep(0.03)
            for pub in publishers.values():
                pub.undeclare()
            # (a few health reports after the flood, so that every count is in)
            outcome, after = await until_the_goal_ends(health, statuses, reply.goal["goal_id"], 240, at_least_s=5.0)
    finally:
        stack.send_signal(signal.SIGINT)
        code, out = ended(stack, 60)
    assert outcome is not None and outcome.state == NavState.REACHED, (outcome, out[-3000:])
    # nobody crashed: the same processes as before the flood, and a clean stop
    assert {s: h.pid for s, h in after.items()} == {s: h.pid for s, h in before.items()}, out[-3000:]
    assert code == 0 and "exited with status" not in out, out[-3000:]
    malformed0, malformed1 = counts(before, "malformed"), counts(after, "malformed")
    dropped0, dropped1 = counts(before, "dropped"), counts(after, "dropped")
    superseded0, superseded1 = counts(before, "superseded"), counts(after, "superseded")
    exact, rows = 0, []
    for service, h in after.items():
        for key, subscriptions in h.subscribed.items():
            expected = per_key * subscriptions
            got = malformed1.get((service, key), 0) - malformed0.get((service, key), 0)
            lost = dropped1.get((service, key), 0) - dropped0.get((service, key), 0)
            skipped = superseded1.get((service, key), 0) - superseded0.get((service, key), 0)
            rows.append(f"{service:<10} {key:<45} sent {expected:>6} malformed {got:>6} dropped {lost:>5} "
                        f"superseded {skipped:>5}")
            if lost == 0 and skipped == 0:
                assert got == expected, (service, key, got, expected)
                exact += 1
            else:  # what a full queue dropped, or a newer sample replaced, was never decoded: counted there
                assert got <= expected <= got + lost + skipped, (service, key, got, lost, skipped, expected)
    print("\n".join(rows))
    assert exact >= len(targets)  # most keys, on every service that follows them, counted to the payload


@pytest.mark.timeout(600)
async def test_a_flood_of_bad_payloads_on_every_key_crashes_nothing_is_counted_and_the_mission_succeeds(tmp_path):
    await flood_during_a_mission(tmp_path, int(os.environ.get("CAUSALNAV_FLOOD_PER_KEY", FLOOD_PER_KEY)))


@pytest.mark.slow
@pytest.mark.timeout(3600)
async def test_ten_thousand_bad_payloads_on_every_key(tmp_path):
    await flood_during_a_mission(tmp_path, 10_000)
