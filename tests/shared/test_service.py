"""The service shell in-process: token, health with rates, failure → status 1, clean stop."""

from __future__ import annotations

import asyncio
import os
import time

from shared.config import ServiceSettings
from shared.messages import Health, Text
from shared.service import EXIT_CRASH, EXIT_OK, serve
from tests.conftest import free_port, peer_settings


def settings_for(hub: str, robot: str) -> ServiceSettings:
    return ServiceSettings(robot=robot, zenoh=peer_settings(hub), health_period_s=0.2)


async def test_service_reports_health_holds_a_token_and_stops_cleanly(hub, make_bus):
    robot = f"svc{free_port()}"
    observer = await make_bus()
    health = observer.subscribe(f"causalnav/{robot}/echo/health", Health)
    feed = observer.publisher(f"causalnav/{robot}/test/in", Text)
    stopped = asyncio.Event()

    async def main(ctx):
        ctx.health_extra["answer"] = 42
        ctx.worker_cpu_s["helper"] = 1000.0  # a worker process's CPU seconds, as the service learnt them
        async for got in ctx.bus.subscribe(f"causalnav/{ctx.keys.robot}/test/in", Text):
            if got.message.text == "stop":
                stopped.set()

    service = asyncio.create_task(serve("echo", main, settings_for(hub, robot)))
    assert await feed.wait_for_subscribers(10)

    async def ticks() -> None:  # until a report has seen them: a busy machine may be slow to
        while True:
            feed.put(Text(text="tick"))
            await asyncio.sleep(0.02)

    ticking = asyncio.ensure_future(ticks())
    report = None
    try:
        for _ in range(50):
            report = (await health.recv(timeout=5)).message
            if report.rates_hz.get(f"sub:causalnav/{robot}/test/in", 0) > 0:
                break
    finally:
        ticking.cancel()
    assert report.service == "echo" and report.robot == robot and report.pid == os.getpid()
    assert report.extra == {"answer": 42}
    # its CPU time: this process's (the service runs in it) and its worker's
    assert 1000.0 < report.cpu_s <= 1000.0 + time.process_time()
    # its own input, and the map's identity every service follows
    assert report.dropped == {f"causalnav/{robot}/test/in": 0, f"causalnav/{robot}/map/info": 0}
    assert report.rates_hz[f"sub:causalnav/{robot}/test/in"] > 0
    # a liveliness query answers within its timeout, and on a loaded machine the token's
    # declaration may not have reached the router yet: ask until it has (or 10 s)
    alive: list[str] = []
    for _ in range(10):
        alive = await observer.alive(f"causalnav/{robot}/alive/*")
        if alive:
            break
    assert alive == [f"causalnav/{robot}/alive/echo"]
    os.kill(os.getpid(), __import__("signal").SIGTERM)  # the shell's own handler catches it
    assert await asyncio.wait_for(service, 10) == EXIT_OK


async def test_a_failing_task_ends_the_service_with_status_1(hub):
    async def main(ctx):
        async def boom():
            await asyncio.sleep(0.05)
            raise RuntimeError("lost my footing")

        ctx.spawn(boom())
        await asyncio.Event().wait()

    assert await asyncio.wait_for(serve("fragile", main, settings_for(hub, f"f{free_port()}")), 10) == EXIT_CRASH



async def _readiness(hub, make_bus, period_s: float) -> tuple[list[str], str]:
    """The states a service reports before it is ready (for 1.5 s), and its first after."""
    robot = f"rdy{free_port()}"
    observer = await make_bus()
    health = observer.subscribe(f"causalnav/{robot}/slow/health", Health, queue_size=64)
    loaded = asyncio.Event()

    async def main(ctx):
        await loaded.wait()  # loading its state
        ctx.mark_ready()
        await asyncio.Event().wait()

    service = asyncio.create_task(serve("slow", main, ServiceSettings(robot=robot, zenoh=peer_settings(hub),
                                                                      health_period_s=period_s)))
    try:
        await asyncio.sleep(1.5)
        before = [h.message.state for h in health.take_all()]
        loaded.set()
        after = (await health.recv(timeout=5)).message.state
        if after == "starting" and period_s < 1.0:  # one sent just before it was ready, still in flight
            after = (await health.recv(timeout=5)).message.state
    finally:
        os.kill(os.getpid(), __import__("signal").SIGTERM)
        assert await asyncio.wait_for(service, 10) == EXIT_OK
    return before, after


async def test_health_says_starting_until_the_service_is_ready(hub, make_bus):
    before, after = await _readiness(hub, make_bus, period_s=0.2)
    assert before and set(before) == {"starting"}
    assert after == "ok"


async def test_a_service_that_gets_ready_says_so_at_once_not_at_its_next_period(hub, make_bus):
    before, after = await _readiness(hub, make_bus, period_s=60.0)
    assert before == [] and after == "ok"


async def test_a_service_on_another_map_than_the_robots_stops_with_status_2_naming_both(hub, make_bus, tmp_path):
    """The robot's map (on map/info, from the simulator or a robot driver) against the one a
    service loads: the same file is fine and its sha256 is in health; another one stops the
    service with a configuration error (status 2) whose one line names both."""
    from shared.config import EXIT_CONFIG
    from shared.messages import MapInfo
    from shared.world.identity import identify

    ours, theirs = tmp_path / "ours.geojson", tmp_path / "theirs.geojson"
    ours.write_text('{"type": "FeatureCollection", "features": []}')
    theirs.write_text('{"type": "FeatureCollection", "features": [], "name": "elsewhere"}')
    robot = f"map{free_port()}"
    observer = await make_bus()
    health = observer.subscribe(f"causalnav/{robot}/loader/health", Health, queue_size=64)
    info = observer.publisher(f"causalnav/{robot}/map/info", MapInfo)

    async def main(ctx):
        ctx.expect_map(ours)
        await asyncio.Event().wait()

    service = asyncio.create_task(serve("loader", main, settings_for(hub, robot)))
    assert await info.wait_for_subscribers(10)
    info.put(MapInfo(lat0=-34.9, lon0=-56.2, source=str(ours), sha256=identify(ours).sha256))
    for _ in range(20):
        report = (await health.recv(timeout=5)).message
        if report.extra.get("map_sha256"):
            break
    assert report.extra["map_sha256"] == identify(ours).sha256
    await asyncio.sleep(0.3)
    assert not service.done()  # the same map: it runs on
    info.put(MapInfo(lat0=-34.9, lon0=-56.2, source=str(theirs), sha256=identify(theirs).sha256))
    assert await asyncio.wait_for(service, 10) == EXIT_CONFIG


def test_a_map_mismatch_is_one_line_naming_both_maps(tmp_path):
    from shared.world.identity import identify, mismatch

    a, b = tmp_path / "a.geojson", tmp_path / "b.geojson"
    a.write_text("{}")
    b.write_text("[]")
    ours, theirs = identify(a), identify(b)
    assert mismatch("planner", ours, str(a), ours.sha256) is None
    assert mismatch("planner", ours, str(b), "") is None  # a driver that names no sha256: nothing to compare
    line = mismatch("planner", ours, str(b), theirs.sha256)
    assert "\n" not in line and str(a) in line and str(b) in line
    assert ours.sha256[:12] in line and theirs.sha256[:12] in line


async def test_a_message_stamped_ahead_of_the_services_clock_is_dropped_and_counted(hub, make_bus):
    """A stamp in the future is never stale (a watchdog would trust it for ever): beyond
    `bus.max_future_s` ahead of the receiver's clock it is malformed."""
    robot = f"fut{free_port()}"
    observer = await make_bus()
    health = observer.subscribe(f"causalnav/{robot}/clocked/health", Health, queue_size=64)
    feed = observer.publisher(f"causalnav/{robot}/test/in", Text)
    got: list[str] = []

    async def main(ctx):
        async for received in ctx.bus.subscribe(f"causalnav/{ctx.keys.robot}/test/in", Text):
            got.append(received.message.text)

    service = asyncio.create_task(serve("clocked", main, settings_for(hub, robot)))
    try:
        assert await feed.wait_for_subscribers(10)
        feed.put(Text(stamp=time.time() + 3600.0, text="from the future"))
        feed.put(Text(stamp=time.time() + 1.0, text="a second ahead: clocks differ that much"))
        feed.put(Text(stamp=time.time(), text="now"))
        for _ in range(50):
            report = (await health.recv(timeout=5)).message
            if report.malformed.get(f"causalnav/{robot}/test/in") and len(got) == 2:
                break
        assert report.malformed[f"causalnav/{robot}/test/in"] == 1
        assert got == ["a second ahead: clocks differ that much", "now"]
    finally:
        os.kill(os.getpid(), __import__("signal").SIGTERM)
        assert await asyncio.wait_for(service, 10) == EXIT_OK
