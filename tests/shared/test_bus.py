"""The bus over a real hub: typed pub/sub, bad payloads dropped and counted, queries, liveliness."""

from __future__ import annotations

import asyncio

import msgpack
import numpy as np
import pytest

from shared.codec import decode_envelope, encode, frame
from shared.messages import Health, PointCloud, Text
from tests.conftest import free_port

KEY = "causalnav/test/bus"


async def wait_until(predicate, timeout: float = 5.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not predicate():
        if asyncio.get_running_loop().time() > deadline:
            raise AssertionError("condition not met in time")
        await asyncio.sleep(0.01)


async def test_typed_publish_and_subscribe(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"{KEY}/typed/{free_port()}"
    sub = b.subscribe(key, PointCloud)
    pub = a.publisher(key, PointCloud)
    assert await pub.wait_for_subscribers(5)
    points = np.random.default_rng(1).random((1000, 3), dtype=np.float32)
    pub.put(PointCloud(stamp=3.0, points=points))
    got = await sub.recv(timeout=5)
    assert got.key == key and got.message.stamp == 3.0
    assert np.array_equal(got.message.points, points)
    with pytest.raises(TypeError):
        pub.put(Text(text="wrong type for this key"))


async def test_malformed_and_oversized_payloads_are_dropped_counted_and_survived(make_bus):
    a, b = await make_bus(), await make_bus(max_payload_bytes=4096)
    key = f"{KEY}/malformed/{free_port()}"
    sub = b.subscribe(key, Text)
    pub = a.publisher(key, Text)
    assert await pub.wait_for_subscribers(5)
    name, _, fields = decode_envelope(encode(Text(text="from the future")))
    bad_payloads = [
        b"\xc1 not a payload",
        frame(msgpack.packb(["Text", 1, {"text": 42}])),
        frame(msgpack.packb([name, 99, fields])),
        encode(Health(robot="r1", service="x", pid=1, uptime_s=0)),  # a different type
        encode(Text(text="x" * 10_000)),  # over this subscriber's limit
    ]
    for payload in bad_payloads:
        a.session.put(key, payload)
    pub.put(Text(text="still here"))
    got = await sub.recv(timeout=5)
    assert got.message.text == "still here"
    assert sub.stats.malformed == len(bad_payloads)
    assert sub.stats.errors == {
        "MalformedPayload": 2,
        "UnknownSchemaVersion": 1,
        "UnexpectedMessageType": 1,
        "PayloadTooLarge": 1,
    }
    pub.put(Text(text="and again"))
    assert (await sub.recv(timeout=5)).message.text == "and again"


async def test_full_queue_drops_the_oldest(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"{KEY}/overflow/{free_port()}"
    sub = b.subscribe(key, Text, queue_size=3)
    pub = a.publisher(key, Text, block_when_congested=True)
    assert await pub.wait_for_subscribers(5)
    for i in range(10):
        pub.put(Text(text=str(i)))
    await wait_until(lambda: sub.stats.received == 10)
    assert sub.stats.dropped == 7 and sub.depth == 3
    assert [(await sub.recv(1)).message.text for _ in range(3)] == ["7", "8", "9"]


async def test_a_newest_only_subscription_keeps_one_sample_and_counts_the_rest_superseded(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"{KEY}/newest/{free_port()}"
    sub = b.subscribe(key, Text, newest_only=True)
    pub = a.publisher(key, Text, block_when_congested=True)
    assert await pub.wait_for_subscribers(5)
    for i in range(10):
        pub.put(Text(text=str(i)))
    await wait_until(lambda: sub.stats.received == 10)
    # nothing decoded yet, nothing lost: the older nine were replaced, as asked
    assert sub.depth == 1 and sub.stats.delivered == 0
    assert sub.stats.superseded == 9 and sub.stats.dropped == 0
    assert sub.latest().message.text == "9" and sub.latest() is None


async def test_latest_takes_the_newest_and_discards_the_rest(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"{KEY}/latest/{free_port()}"
    sub = b.subscribe(key, Text)
    pub = a.publisher(key, Text, block_when_congested=True)
    assert await pub.wait_for_subscribers(5)
    assert sub.latest() is None
    for i in range(5):
        pub.put(Text(text=str(i)))
    await wait_until(lambda: sub.stats.received == 5)
    assert sub.latest().message.text == "4"
    assert sub.depth == 0


async def test_queryable_answers_get_and_reports_errors(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"{KEY}/query/{free_port()}"

    async def answer(request):
        if request.parameters.get("fail"):
            raise RuntimeError("asked to fail")
        return Text(stamp=1.0, text=f"echo {request.message.text if request.message else ''} {request.parameters}")

    a.queryable(key, answer, Text)
    await asyncio.sleep(0.2)  # declaration reaches the hub
    replies = await b.get(key, Text, request=Text(text="hi"), timeout=3)
    assert [r.message.text for r in replies] == ["echo hi {}"]
    replies = await b.get(f"{key}?fail=1", Text, timeout=3)
    assert replies[0].message is None and "asked to fail" in replies[0].error
    replies = await b.get(key, Text, request=Health(robot="r", service="s", pid=1, uptime_s=0), timeout=3)
    assert "malformed request" in replies[0].error


async def test_liveliness_tokens_are_listed_and_watched(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"causalnav/test{free_port()}/alive/thing"
    watch = b.watch_liveliness(key.rsplit("/", 1)[0] + "/*")
    token = a.declare_token(key)
    assert await asyncio.wait_for(anext(watch), 5) == (key, True)
    listed: list[str] = []
    for _ in range(50):  # a get may reach the hub before the token's declaration did
        if listed := await b.alive(key.rsplit("/", 1)[0] + "/*"):
            break
        await asyncio.sleep(0.05)
    assert listed == [key]
    token.undeclare()
    assert await asyncio.wait_for(anext(watch), 5) == (key, False)
    await watch.aclose()


async def test_publisher_reports_matching_subscribers(make_bus):
    a, b = await make_bus(), await make_bus()
    key = f"{KEY}/matching/{free_port()}"
    pub = a.publisher(key, Text)
    assert not pub.has_subscribers
    assert not await pub.wait_for_subscribers(0.2)
    b.subscribe(key, Text)
    assert await pub.wait_for_subscribers(5)


async def test_close_ends_iteration(make_bus):
    b = await make_bus()
    sub = b.subscribe(f"{KEY}/close/{free_port()}", Text)
    task = asyncio.create_task(sub.recv())
    await asyncio.sleep(0.05)
    sub.close()
    with pytest.raises(StopAsyncIteration):
        await asyncio.wait_for(task, 2)


async def test_take_all_returns_every_queued_message_in_order(make_bus):
    from shared.messages import Text

    bus = await make_bus()
    sub = bus.subscribe("causalnav/test/take_all", Text, queue_size=16)
    pub = bus.publisher("causalnav/test/take_all", Text)
    assert await pub.wait_for_subscribers(5)
    for i in range(5):
        pub.put(Text(stamp=float(i), text=str(i)))
    first = await sub.recv(timeout=5)
    await asyncio.sleep(0.3)
    rest = sub.take_all()
    assert [first.message.text] + [r.message.text for r in rest] == ["0", "1", "2", "3", "4"]
    assert sub.take_all() == []
