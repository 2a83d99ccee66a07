"""The service shell: what every `services/<name>/__main__.py` runs.

    from shared.service import run
    async def main(ctx): ...          # subscribe, publish, loop; the algorithm lives in core.py
    if __name__ == "__main__":
        run("graph", main, GraphSettings)

`run` does the rest: loads settings (defaults < YAML < environment), opens the bus, declares
the liveliness token `causalnav/<robot>/alive/<service>`, feeds the simulator clock when the
clock source is `sim`, publishes a health message every `health_period_s` (message rates,
queue depths, dropped and malformed counts, event-loop lag, the map's sha256), follows
`map/info` (a service that loads a map and finds the robot on another one stops with status 2,
see `ServiceContext.expect_map`), and on SIGTERM/SIGINT cancels the
service's tasks and closes the Zenoh session before exiting 0. A task that dies with an
exception ends the process with status 1, so the launcher restarts it: a service that lost
its footing is better restarted than limping; one that raises `shared.config.ConfigError`
(it cannot run as configured) ends with status 2 and the reason, without a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import sys
import time
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

from pydantic import ValidationError

from shared import aio
from shared.bus import Bus
from shared.clock import Clock, SimClock, WallClock
from shared.config import EXIT_CONFIG, ConfigError, ServiceSettings, describe_error, load_settings
from shared.keys import KeySpace
from shared.messages import ClockTick, Health, MapInfo, Scalar
from shared.world.identity import MapIdentity, identify, mismatch

EXIT_OK = 0
EXIT_CRASH = 1


@dataclass
class ServiceContext:
    name: str
    settings: Any
    bus: Bus
    clock: Clock
    keys: KeySpace
    log: logging.Logger
    started_at: float = field(default_factory=time.monotonic)
    # A service may report its own figures in its health message (e.g. graph size).
    health_extra: dict[str, Scalar] = field(default_factory=dict)
    # CPU seconds of the worker processes the service runs, by name (its own threads are in
    # `time.process_time()` already): added to its health's `cpu_s`
    worker_cpu_s: dict[str, float] = field(default_factory=dict)
    # messages dropped past the bus's own queues (an Inbox's queued slot full), by key
    dropped_extra: dict[str, int] = field(default_factory=dict)
    loop_lag_ms: float = 0.0
    # "starting" in its health until the service says it is ready (its inputs subscribed, its
    # state loaded): a lockstep simulator waits for that before its first tick
    ready: bool = False
    # the map this service loads (`expect_map`), and the robot's as `map/info` last said
    map: MapIdentity | None = None
    map_info: MapInfo | None = None
    _ready_event: asyncio.Event = field(default_factory=asyncio.Event)
    _tasks: set[asyncio.Task[Any]] = field(default_factory=set)
    _failure: asyncio.Future[BaseException] | None = None

    def mark_ready(self) -> None:
        """The service is subscribed and its state loaded: health says "ok" from now on (at
        once, not at the next period)."""
        self.ready = True
        self._ready_event.set()

    def expect_map(self, path: Any) -> MapIdentity:
        """This service loads the map file `path` (None: the bundled Helsinki): its sha256 goes
        into health, and from now on a `map/info` naming another map stops the service with
        status 2 and one line naming both (`ConfigError`)."""
        self.map = identify(path)
        self.health_extra["map_sha256"] = self.map.sha256
        if self.map_info is not None:
            self.check_map(self.map_info)
        return self.map

    def check_map(self, info: MapInfo) -> None:
        """The robot's map as `map/info` publishes it: against this service's own, if it loads
        one (`ConfigError` if they differ); else its sha256 is the one health reports."""
        self.map_info = info
        if self.map is None:
            if info.sha256:
                self.health_extra["map_sha256"] = info.sha256
            return
        if (why := mismatch(self.name, self.map, info.source, info.sha256)) is not None:
            raise ConfigError(why)

    def spawn(self, coro: Coroutine[Any, Any, Any], name: str | None = None) -> asyncio.Task[Any]:
        """Run a background task; if it raises, the whole service stops with status 1."""
        task = asyncio.create_task(coro, name=name)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task[Any]) -> None:
        self._tasks.discard(task)
        if task.cancelled() or task.exception() is None:
            return
        if self._failure is not None and not self._failure.done():
            self._failure.set_result(task.exception())


def configure_logging(level: str, name: str) -> None:
    logging.basicConfig(
        level=getattr(logging, level.upper(), logging.INFO),
        format=f"%(asctime)s %(levelname)s {name} %(name)s: %(message)s",
        stream=sys.stderr,
        force=True,
    )


def build_health(ctx: ServiceContext, previous: dict[str, int], dt: float) -> Health:
    """Health from the bus counters; `previous` holds last period's totals (updated in place)."""
    rates: dict[str, float] = {}
    depths: dict[str, int] = {}
    dropped: dict[str, int] = {}
    malformed: dict[str, int] = {}
    received: dict[str, int] = {}
    subscribed: dict[str, int] = {}
    superseded: dict[str, int] = {}
    for sub in ctx.bus.subscriptions:  # a key two subscriptions follow is one key: their sums
        if not sub.closed:
            subscribed[sub.key] = subscribed.get(sub.key, 0) + 1
        received[sub.key] = received.get(sub.key, 0) + sub.stats.received
        depths[sub.key] = depths.get(sub.key, 0) + sub.depth
        dropped[sub.key] = dropped.get(sub.key, 0) + sub.stats.dropped
        malformed[sub.key] = malformed.get(sub.key, 0) + sub.stats.malformed
        if sub.newest_only:
            superseded[sub.key] = superseded.get(sub.key, 0) + sub.stats.superseded
    for key, count in received.items():
        name = f"sub:{key}"
        rates[name] = round((count - previous.get(name, 0)) / dt, 3) if dt > 0 else 0.0
        previous[name] = count
    for pub in ctx.bus.publishers:
        if pub.key == ctx.keys.health(ctx.name):
            continue
        name = f"pub:{pub.key}"
        rates[name] = round((pub.sent - previous.get(name, 0)) / dt, 3) if dt > 0 else 0.0
        previous[name] = pub.sent
    for key, count in ctx.dropped_extra.items():
        dropped[key] = dropped.get(key, 0) + count
    for q in ctx.bus.queryables:
        malformed[q.key] = q.stats.malformed
    return Health(
        stamp=ctx.clock.now(),
        robot=ctx.keys.robot,
        service=ctx.name,
        pid=os.getpid(),
        uptime_s=round(time.monotonic() - ctx.started_at, 3),
        cpu_s=round(time.process_time() + sum(ctx.worker_cpu_s.values()), 3),
        state="ok" if ctx.ready else "starting",
        loop_lag_ms=round(ctx.loop_lag_ms, 3),
        rates_hz=rates,
        queue_depths=depths,
        dropped=dropped,
        malformed=malformed,
        subscribed=subscribed,
        superseded=superseded,
        extra=dict(ctx.health_extra),
    )


async def _health_loop(ctx: ServiceContext, period: float) -> None:
    pub = ctx.bus.publisher(ctx.keys.health(ctx.name), Health)
    previous: dict[str, int] = {}
    last = time.monotonic()
    while True:
        # Health is paced by the wall clock: a paused simulator must not look like a dead service.
        if ctx.ready:
            await asyncio.sleep(period)
        else:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(ctx._ready_event.wait(), period)
        now = time.monotonic()
        pub.put(build_health(ctx, previous, now - last))
        last = now


async def _lag_loop(ctx: ServiceContext, period: float) -> None:
    """Event-loop lag: how late a short sleep wakes up (the worst of each health period)."""
    interval = 0.05
    worst, window_start = 0.0, time.monotonic()
    while True:
        before = time.monotonic()
        await asyncio.sleep(interval)
        worst = max(worst, (time.monotonic() - before - interval) * 1000.0)
        if time.monotonic() - window_start >= period:
            ctx.loop_lag_ms, worst, window_start = worst, 0.0, time.monotonic()


async def _feed_sim_clock(ctx: ServiceContext, clock: SimClock) -> None:
    async for received in ctx.bus.subscribe(ctx.keys.sim_clock, ClockTick, queue_size=256):
        clock.advance(received.message.stamp, received.message.tick)


async def _follow_map_info(ctx: ServiceContext) -> None:
    async for received in ctx.bus.subscribe(ctx.keys.map_info, MapInfo, queue_size=1):
        ctx.check_map(received.message)


async def serve(name: str, main: Callable[[ServiceContext], Awaitable[Any]], settings: ServiceSettings) -> int:
    """Run one service until it is signalled or fails; returns the exit status."""
    log = logging.getLogger(f"causalnav.{name}")
    keys = KeySpace(settings.robot)
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    if settings.niceness:
        os.nice(settings.niceness)
    bus = Bus(settings.zenoh, settings.bus)
    await bus.open()
    clock: Clock = SimClock() if settings.clock.source == "sim" else WallClock()
    # stamps are checked against this clock once it is known (a simulated one from its first tick)
    bus.clock_now = (lambda: clock.now() if clock.tick >= 0 else None) if isinstance(clock, SimClock) else clock.now
    ctx = ServiceContext(name, settings, bus, clock, keys, log)
    ctx._failure = loop.create_future()
    status = EXIT_OK
    try:
        bus.declare_token(keys.alive(name))
        if isinstance(clock, SimClock):
            ctx.spawn(_feed_sim_clock(ctx, clock), "sim-clock")
        ctx.spawn(_health_loop(ctx, settings.health_period_s), "health")
        ctx.spawn(_lag_loop(ctx, settings.health_period_s), "loop-lag")
        ctx.spawn(_follow_map_info(ctx), "map info")
        main_task = ctx.spawn(main(ctx), "main")
        log.info("%s up (robot %s, zenoh %s%s)", name, settings.robot, bus.zid,
                 f", niceness +{settings.niceness}" if settings.niceness else "")
        stopper = asyncio.ensure_future(stop.wait())
        done, _ = await asyncio.wait({stopper, ctx._failure, main_task}, return_when=asyncio.FIRST_COMPLETED)
        if ctx._failure in done:
            error = ctx._failure.result()
            if isinstance(error, ConfigError):  # the service cannot run as configured: say why, briefly
                log.error("%s: bad configuration: %s", name, error)
                status = EXIT_CONFIG
            else:
                log.error("%s failed: %s: %s", name, type(error).__name__, error, exc_info=error)
                status = EXIT_CRASH
        elif main_task in done and not stop.is_set():
            log.info("%s finished", name)
        else:
            log.info("%s stopping", name)
        stopper.cancel()
    finally:
        for task in list(ctx._tasks):
            task.cancel()
        await asyncio.gather(*ctx._tasks, return_exceptions=True)
        await bus.close()
    return status


def run(
    name: str,
    main: Callable[[ServiceContext], Awaitable[Any]],
    settings_cls: type[ServiceSettings] = ServiceSettings,
    argv: list[str] | None = None,
    add_arguments: Callable[[argparse.ArgumentParser], None] | None = None,
    overrides: Callable[[argparse.Namespace], dict[str, Any]] | None = None,
) -> None:
    """Parse the command line, load the settings, serve. A service may add its own options
    (`add_arguments`) and turn them into settings (`overrides`, the highest layer)."""
    parser = argparse.ArgumentParser(prog=f"python -m services.{name}")
    parser.add_argument("--config", help="YAML config file (also CAUSALNAV_CONFIG)")
    if add_arguments is not None:
        add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        settings = load_settings(settings_cls, args.config, **(overrides(args) if overrides else {}))
    except (ConfigError, ValidationError) as exc:
        print(f"{name}: bad configuration: {describe_error(exc)}", file=sys.stderr)
        sys.exit(EXIT_CONFIG)
    configure_logging(settings.log_level, name)
    sys.exit(aio.run(serve(name, main, settings)))


async def serve_http(ctx: ServiceContext, app: Any, host: str, port: int) -> None:
    """Run a uvicorn server inside the service's event loop, stopped with the service."""
    import uvicorn

    config = uvicorn.Config(app, host=host, port=port, log_level="warning", lifespan="on")
    server = uvicorn.Server(config)
    # The service shell owns SIGTERM/SIGINT; uvicorn must not replace our handlers.
    server.capture_signals = contextlib.nullcontext  # type: ignore[method-assign]
    task = asyncio.ensure_future(server.serve())
    ctx.log.info("HTTP on http://%s:%d", host, port)

    async def ready_when_listening() -> None:
        while not server.started and not task.done():
            await asyncio.sleep(0.05)
        if server.started:
            ctx.mark_ready()

    ctx.spawn(ready_when_listening(), "HTTP ready")
    try:
        await asyncio.shield(task)
    except asyncio.CancelledError:
        server.should_exit = True  # finish in-flight requests, then return
        with contextlib.suppress(BaseException):
            await task
        raise
    except SystemExit as exc:  # uvicorn exits the process when it cannot bind
        raise RuntimeError(f"HTTP server could not start on {host}:{port}") from exc
    if not server.started:
        raise RuntimeError(f"HTTP server could not start on {host}:{port}")


async def first_message(ctx: ServiceContext, subscription: Any, what: str) -> Any:
    """The first message of a subscription (then closed), logged while it is awaited."""
    ctx.log.info("waiting for %s on %s", what, subscription.key)
    try:
        return (await subscription.recv()).message
    finally:
        subscription.close()


class Inbox:
    """What arrived since a service's last cycle: the newest message of each `latest` slot, and
    every message of each `queued` one (goals, e-stops: none may be overwritten). Subscriptions
    fill it on the event loop; the cycle empties it between two steps of its core, so the core
    never sees an input change under it."""

    def __init__(self, ctx: ServiceContext, max_queued: int = 64) -> None:
        self.ctx = ctx
        self.latest: dict[str, Any] = {}
        self.queued: dict[str, list[Any]] = {}
        # a queued slot holds at most this many between two cycles; beyond, the oldest go and
        # are counted among the key's dropped in health (a flood must not grow a service's memory)
        self.max_queued = max_queued

    def follow(self, key: str, kind: type, slot: str, queued: bool = False) -> None:
        if queued:
            self.queued.setdefault(slot, [])
        self.ctx.spawn(self._pump(key, kind, slot, queued), f"inbox {key}")

    def _put(self, slot: str, message: Any, key: str) -> None:
        waiting = self.queued[slot]
        waiting.append(message)
        if len(waiting) > self.max_queued:
            del waiting[: len(waiting) - self.max_queued]
            self.ctx.dropped_extra[key] = self.ctx.dropped_extra.get(key, 0) + 1

    async def _pump(self, key: str, kind: type, slot: str, queued: bool) -> None:
        async for received in self.ctx.bus.subscribe(key, kind, queue_size=16):
            if queued:
                self._put(slot, received.message, key)
            else:
                self.latest[slot] = received.message

    def take(self, slot: str) -> Any | None:
        """The newest message of a slot since the last take, or None."""
        return self.latest.pop(slot, None)

    def follow_estops(self, slot: str = "estop") -> None:
        """The e-stops into a queued slot: engagements from `control/estop` (anyone may stop the
        robot), releases only from the operator's `operator/estop`. A release on the first, or
        an engagement on the second, is dropped and counted (`estop_refused` in health)."""
        from shared.messages import EmergencyStop

        self.queued.setdefault(slot, [])
        self.ctx.health_extra.setdefault("estop_refused", 0)

        async def pump(key: str, engaged: bool) -> None:
            async for received in self.ctx.bus.subscribe(key, EmergencyStop, queue_size=16):
                if received.message.engaged is not engaged:
                    self.ctx.health_extra["estop_refused"] = int(self.ctx.health_extra["estop_refused"]) + 1
                    self.ctx.log.warning("refused an e-stop %s on %s (from %r): %s", "release" if not engaged else
                                         "engagement", key, received.message.source,
                                         "only the operator releases, on " + self.ctx.keys.estop_release
                                         if engaged else "engage it on " + self.ctx.keys.emergency_stop)
                    continue
                self._put(slot, received.message, key)

        self.ctx.spawn(pump(self.ctx.keys.emergency_stop, True), "e-stops")
        self.ctx.spawn(pump(self.ctx.keys.estop_release, False), "e-stop releases")

    def take_all(self, slot: str) -> list[Any]:
        """Every message of a queued slot since the last take, oldest first."""
        messages, self.queued[slot] = self.queued[slot], []
        return messages


async def frame_and_mount(ctx: ServiceContext, map_origin: tuple[float, float] | None,
                          lidar_mount: tuple[float, float, float, float] | None) -> tuple[Any, Any]:
    """The map frame (`EnuFrame`) and the LiDAR's mount (4x4 `T_base_lidar`): from the
    configuration where it gives them, else from `map/info` and `sensors/lidar/info`, which the
    robot driver (or the simulator) publishes together every few seconds."""
    import numpy as np

    from shared.geodesy import EnuFrame
    from shared.geometry import planar_transform
    from shared.messages import LidarInfo

    keys, bus = ctx.keys, ctx.bus
    # both subscribed at once: the driver publishes them together
    map_info = bus.subscribe(keys.map_info, MapInfo, queue_size=1) if map_origin is None else None
    lidar_info = bus.subscribe(keys.lidar_info, LidarInfo, queue_size=1) if lidar_mount is None else None
    if map_info is None:
        frame = EnuFrame(*map_origin)
    else:
        info = await first_message(ctx, map_info, "the map frame")
        ctx.check_map(info)  # before the service spends seconds loading a map that is not the robot's
        frame = EnuFrame(info.lat0, info.lon0, info.h0)
    if lidar_info is None:
        x, y, z, yaw = lidar_mount
        T_base_lidar = planar_transform(x, y, yaw, z)
    else:
        T_base_lidar = np.asarray((await first_message(ctx, lidar_info, "the LiDAR mount")).T_base_lidar)
    return frame, T_base_lidar
