"""The bus (shared.bus.Bus) against bare zenoh-python, between two OS processes on 127.0.0.1.

    python -m bench.bus [--roundtrips N] [--seconds S] [--quick]

1. Round-trip latency, 1 kB payload: a ping process publishes, an echo process subscribes and
   publishes it back on a pong key; ping waits for the pong before sending the next one.
   Through the bus the echo decodes the `Text` and encodes a new one; bare, it copies the bytes
   out and puts them back from the Zenoh callback (as zenoh-python's z_pong does). A third
   run, the hand-off floor, is bare zenoh plus one Zenoh-thread → event-loop hop per side
   (what any asyncio face must pay), so the bus's own cost reads as bus − floor.
2. Throughput of 1.2 MB point clouds (100000x3 float32): the publisher (congestion control
   BLOCK) sends for a fixed time; the subscriber counts messages delivered to it, fully decoded
   into a `PointCloud` through the bus, copied out with `payload.to_bytes()` bare.

Every process has its own deadline; a small router (shared.router.run_router) on a free
loopback port introduces the two peers, which then talk directly. The last line of stdout is a
JSON object with the results.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import importlib
import io
import json
import logging
import multiprocessing as mp
import queue
import socket
import sys
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from shared.aio import run as aio_run

LATENCY_PAYLOAD = 1024
CLOUD_POINTS = 100_000
PING_KEY = "bench/bus/ping"
PONG_KEY = "bench/bus/pong"
RAW_PING_KEY = "bench/raw/ping"
RAW_PONG_KEY = "bench/raw/pong"
CLOUD_KEY = "bench/bus/cloud"
RAW_CLOUD_KEY = "bench/raw/cloud"
SEQ_DIGITS = (
    10  # every ping payload starts with its sequence number, so a late pong is not mistaken
)
ROUNDTRIP_TIMEOUT_S = 0.5  # a ping without a pong by then counts as lost, and the next one goes
MATCH_TIMEOUT_S = 10.0

TARGET_RATIO = 0.8
TARGET_ADDED_P50_US = 100.0


class BenchError(RuntimeError):
    pass


# --- shared helpers ------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def peer_settings(hub: str) -> Any:
    from shared.config import ZenohSettings

    # Multicast scouting off (the default); listen on an OS-picked loopback port so that the
    # router's gossip lets the two peers connect to each other directly.
    return ZenohSettings(mode="peer", connect=[hub], listen=["tcp/127.0.0.1:0"])


def text_filler(size: int) -> str:
    """Filler such that Text(text=<SEQ_DIGITS digits> + filler) encodes to exactly `size` bytes."""
    from shared.codec import encode
    from shared.messages import Text

    for n in range(max(0, size - 64), size + 1):
        if len(encode(Text(text="0" * SEQ_DIGITS + "x" * n))) == size:
            return "x" * n
    raise BenchError(f"no Text encodes to exactly {size} bytes")


def make_cloud(points: int) -> Any:
    from shared.messages import PointCloud

    rng = np.random.default_rng(0)
    return PointCloud(points=rng.random((points, 3), dtype=np.float32) * 50.0)


def wait_until(predicate: Callable[[], bool], timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise BenchError(f"timed out after {timeout:.0f} s waiting for {what}")
        time.sleep(0.005)


def zpub_matched(zpub: Any) -> Callable[[], bool]:
    # MatchingStatus itself is always truthy; `.matching` is the flag.
    return lambda: bool(zpub.matching_status.matching)


def direct_peers(session: Any) -> int:
    return len(list(session.info.peers_zid()))


def close_session(session: Any, *entities: Any) -> None:
    """Undeclare, then close: a session left open with a callback subscriber hangs at exit."""
    for entity in entities:
        with contextlib.suppress(Exception):
            entity.undeclare()
    session.close()


# --- child processes -----------------------------------------------------------------------


def _worker(role: str, fn_name: str, kwargs: dict[str, Any], results: Any, stop: Any) -> None:
    logging.basicConfig(
        level=logging.WARNING, format=f"[{role}] %(levelname)s %(name)s: %(message)s"
    )
    try:
        fn = getattr(importlib.import_module("bench.bus"), fn_name)
        out = fn(stop=stop, **kwargs)
        results.put({"role": role, "ok": True, **out})
    except BaseException:
        results.put({"role": role, "ok": False, "error": traceback.format_exc()})


def _router(listen: list[str]) -> None:
    from shared.router import run_router

    logging.basicConfig(level=logging.WARNING)
    with contextlib.redirect_stdout(io.StringIO()):  # keep its banner off our stdout
        run_router(listen)


async def _close_when_stopped(stop: Any, sub: Any, max_s: float) -> None:
    deadline = time.monotonic() + max_s
    while not stop.is_set() and time.monotonic() < deadline:
        await asyncio.sleep(0.05)
    sub.close()


# latency, bus -----------------------------------------------------------------------------


def bus_echo(hub: str, max_s: float, stop: Any) -> dict[str, Any]:
    return aio_run(_bus_echo(hub, max_s, stop))


async def _bus_echo(hub: str, max_s: float, stop: Any) -> dict[str, Any]:
    from shared.bus import Bus
    from shared.messages import Text

    async with Bus(peer_settings(hub)) as bus:
        sub = bus.subscribe(PING_KEY, Text, queue_size=64)
        pub = bus.publisher(PONG_KEY, Text)
        watcher = asyncio.ensure_future(_close_when_stopped(stop, sub, max_s))
        echoed = 0
        try:
            async for received in sub:
                pub.put(Text(text=received.message.text))
                echoed += 1
        finally:
            watcher.cancel()
        return {"echoed": echoed, "dropped": sub.stats.dropped, "malformed": sub.stats.malformed}


def bus_ping(
    hub: str, roundtrips: int, warmup: int, size: int, max_s: float, stop: Any
) -> dict[str, Any]:
    return aio_run(_bus_ping(hub, roundtrips, warmup, size, max_s))


async def _bus_wait_pong(sub: Any, tag: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        try:
            received = await sub.recv(timeout=remaining)
        except TimeoutError:
            return False
        if received.message.text.startswith(tag):
            return True


async def _bus_ping(
    hub: str, roundtrips: int, warmup: int, size: int, max_s: float
) -> dict[str, Any]:
    from shared.bus import Bus
    from shared.codec import encode
    from shared.messages import Text

    deadline = time.monotonic() + max_s
    filler = text_filler(size)
    async with Bus(peer_settings(hub)) as bus:
        sub = bus.subscribe(PONG_KEY, Text, queue_size=64)
        pub = bus.publisher(PING_KEY, Text)
        if not await pub.wait_for_subscribers(MATCH_TIMEOUT_S):
            raise BenchError("bus ping: the echo's subscriber never matched")
        rtt_ns: list[int] = []
        lost = seq = 0
        while len(rtt_ns) < warmup + roundtrips:
            if time.monotonic() > deadline:
                raise BenchError(
                    f"bus ping: only {len(rtt_ns)} round trips in {max_s:.0f} s ({lost} lost)"
                )
            tag = f"{seq:0{SEQ_DIGITS}d}"
            seq += 1
            message = Text(text=tag + filler)
            t0 = time.perf_counter_ns()
            pub.put(message)
            ok = await _bus_wait_pong(sub, tag, ROUNDTRIP_TIMEOUT_S)
            t1 = time.perf_counter_ns()
            if ok:
                rtt_ns.append(t1 - t0)
            else:
                lost += 1
        return {
            "rtt_ns": rtt_ns[warmup:],
            "lost": lost,
            "payload_bytes": len(encode(message)),
            "direct_peers": direct_peers(bus.session),
            "dropped": sub.stats.dropped,
        }


# latency, bare ----------------------------------------------------------------------------


def bare_echo(hub: str, max_s: float, stop: Any) -> dict[str, Any]:
    import zenoh

    session = zenoh.open(peer_settings(hub).to_zenoh())
    pub = sub = None
    try:
        pub = session.declare_publisher(RAW_PONG_KEY)
        echoed = [0]

        def on_ping(sample: Any) -> None:  # Zenoh thread
            pub.put(sample.payload.to_bytes())
            echoed[0] += 1

        sub = session.declare_subscriber(
            RAW_PING_KEY, zenoh.handlers.Callback(on_ping, None, indirect=False)
        )
        stop.wait(max_s)
        return {"echoed": echoed[0]}
    finally:
        close_session(session, *(e for e in (sub, pub) if e is not None))


def bare_ping(
    hub: str, roundtrips: int, warmup: int, size: int, max_s: float, stop: Any
) -> dict[str, Any]:
    import zenoh

    deadline = time.monotonic() + max_s
    session = zenoh.open(peer_settings(hub).to_zenoh())
    pub = sub = None
    try:
        pongs: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        sub = session.declare_subscriber(
            RAW_PONG_KEY,
            zenoh.handlers.Callback(
                lambda s: pongs.put(s.payload.to_bytes()), None, indirect=False
            ),
        )
        pub = session.declare_publisher(RAW_PING_KEY)
        wait_until(zpub_matched(pub), MATCH_TIMEOUT_S, "the echo's subscriber")
        filler = b"x" * (size - SEQ_DIGITS)
        rtt_ns: list[int] = []
        lost = seq = 0
        while len(rtt_ns) < warmup + roundtrips:
            if time.monotonic() > deadline:
                raise BenchError(
                    f"bare ping: only {len(rtt_ns)} round trips in {max_s:.0f} s ({lost} lost)"
                )
            tag = b"%0*d" % (SEQ_DIGITS, seq)
            seq += 1
            payload = tag + filler
            t0 = time.perf_counter_ns()
            pub.put(payload)
            ok = _bare_wait_pong(pongs, tag, ROUNDTRIP_TIMEOUT_S)
            t1 = time.perf_counter_ns()
            if ok:
                rtt_ns.append(t1 - t0)
            else:
                lost += 1
        return {
            "rtt_ns": rtt_ns[warmup:],
            "lost": lost,
            "payload_bytes": len(payload),
            "direct_peers": direct_peers(session),
        }
    finally:
        close_session(session, *(e for e in (sub, pub) if e is not None))


def _bare_wait_pong(pongs: queue.SimpleQueue[bytes], tag: bytes, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while True:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            return False
        try:
            pong = pongs.get(timeout=remaining)
        except queue.Empty:
            return False
        if pong.startswith(tag):
            return True


# latency, hand-off floor ------------------------------------------------------------------
# Bare zenoh-python plus the one thing any asyncio face must add: each side hands the sample
# from the Zenoh thread to an event loop (call_soon_threadsafe) and answers from there. No
# codec, no queue bookkeeping. The bus can approach this, not beat it.

FLOOR_PING_KEY = "bench/floor/ping"
FLOOR_PONG_KEY = "bench/floor/pong"


def floor_echo(hub: str, max_s: float, stop: Any) -> dict[str, Any]:
    return aio_run(_floor_echo(hub, max_s, stop))


async def _floor_echo(hub: str, max_s: float, stop: Any) -> dict[str, Any]:
    import zenoh

    loop = asyncio.get_running_loop()
    session = zenoh.open(peer_settings(hub).to_zenoh())
    pub = sub = None
    try:
        pub = session.declare_publisher(FLOOR_PONG_KEY)
        echoed = [0]

        def answer(payload: bytes) -> None:  # on the loop
            pub.put(payload)
            echoed[0] += 1

        def on_ping(sample: Any) -> None:  # Zenoh thread: the hop, nothing else
            loop.call_soon_threadsafe(answer, sample.payload.to_bytes())

        sub = session.declare_subscriber(FLOOR_PING_KEY, zenoh.handlers.Callback(on_ping, None, indirect=False))
        deadline = time.monotonic() + max_s
        while not stop.is_set() and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return {"echoed": echoed[0]}
    finally:
        close_session(session, *(e for e in (sub, pub) if e is not None))


def floor_ping(hub: str, roundtrips: int, warmup: int, size: int, max_s: float, stop: Any) -> dict[str, Any]:
    return aio_run(_floor_ping(hub, roundtrips, warmup, size, max_s))


async def _floor_ping(hub: str, roundtrips: int, warmup: int, size: int, max_s: float) -> dict[str, Any]:
    import zenoh

    loop = asyncio.get_running_loop()
    deadline = time.monotonic() + max_s
    session = zenoh.open(peer_settings(hub).to_zenoh())
    pub = sub = None
    try:
        waiting: dict[str, Any] = {}

        def deliver(payload: bytes) -> None:
            future = waiting.get("future")
            if future is not None and not future.done() and payload.startswith(waiting["tag"]):
                future.set_result(None)

        def on_pong(sample: Any) -> None:  # Zenoh thread
            loop.call_soon_threadsafe(deliver, sample.payload.to_bytes())

        sub = session.declare_subscriber(FLOOR_PONG_KEY, zenoh.handlers.Callback(on_pong, None, indirect=False))
        pub = session.declare_publisher(FLOOR_PING_KEY)
        wait_until(zpub_matched(pub), MATCH_TIMEOUT_S, "the echo's subscriber")
        filler = b"x" * (size - SEQ_DIGITS)
        rtt_ns: list[int] = []
        lost = seq = 0
        while len(rtt_ns) < warmup + roundtrips:
            if time.monotonic() > deadline:
                raise BenchError(f"floor ping: only {len(rtt_ns)} round trips in {max_s:.0f} s ({lost} lost)")
            tag = b"%0*d" % (SEQ_DIGITS, seq)
            seq += 1
            future = loop.create_future()
            waiting["tag"], waiting["future"] = tag, future
            timer = loop.call_later(ROUNDTRIP_TIMEOUT_S, lambda f=future: f.done() or f.set_result(False))
            t0 = time.perf_counter_ns()
            pub.put(tag + filler)
            ok = await future is None  # deliver() sets None, the timer False
            t1 = time.perf_counter_ns()
            timer.cancel()
            if ok:
                rtt_ns.append(t1 - t0)
            else:
                lost += 1
        return {"rtt_ns": rtt_ns[warmup:], "lost": lost, "payload_bytes": size, "direct_peers": direct_peers(session)}
    finally:
        close_session(session, *(e for e in (sub, pub) if e is not None))


# throughput, bus --------------------------------------------------------------------------


def bus_cloud_pub(hub: str, seconds: float, points: int, max_s: float, stop: Any) -> dict[str, Any]:
    return aio_run(_bus_cloud_pub(hub, seconds, points, max_s, stop))


async def _bus_cloud_pub(
    hub: str, seconds: float, points: int, max_s: float, stop: Any
) -> dict[str, Any]:
    from shared.bus import Bus
    from shared.messages import PointCloud

    deadline = time.monotonic() + max_s
    cloud = make_cloud(points)
    async with Bus(peer_settings(hub)) as bus:
        pub = bus.publisher(CLOUD_KEY, PointCloud, block_when_congested=True)
        if not await pub.wait_for_subscribers(MATCH_TIMEOUT_S):
            raise BenchError("bus publisher: the subscriber never matched")
        sent = size = 0
        t0 = time.perf_counter()
        end = t0 + seconds
        while time.perf_counter() < end:
            size = pub.put(cloud)
            sent += 1
        elapsed = time.perf_counter() - t0
        # Stay up until the subscriber has drained what is in flight.
        while not stop.is_set() and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
        return {"sent": sent, "send_s": elapsed, "payload_bytes": size}


def bus_cloud_sub(
    hub: str, points: int, queue_size: int, idle_s: float, max_s: float, stop: Any
) -> dict[str, Any]:
    return aio_run(_bus_cloud_sub(hub, points, queue_size, idle_s, max_s, stop))


async def _bus_cloud_sub(
    hub: str, points: int, queue_size: int, idle_s: float, max_s: float, stop: Any
) -> dict[str, Any]:
    from shared.bus import Bus
    from shared.messages import PointCloud

    first: float | None = None
    last = 0.0
    count = wrong = size = 0

    async def watchdog(sub: Any) -> None:
        deadline = time.monotonic() + max_s
        while not stop.is_set() and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
            if first is not None and time.perf_counter() - last > idle_s:
                break
        sub.close()  # the `async for` below drains the queue, then ends

    async with Bus(peer_settings(hub)) as bus:
        sub = bus.subscribe(CLOUD_KEY, PointCloud, queue_size=queue_size)
        guard = asyncio.ensure_future(watchdog(sub))
        try:
            async for received in sub:
                now = time.perf_counter()
                if first is None:
                    first = now
                last = now
                count += 1
                size = received.size
                if received.message.points.shape != (points, 3):
                    wrong += 1
        finally:
            guard.cancel()
        stats = sub.stats
        return {
            "delivered": count,
            "window_s": (last - first) if first is not None else 0.0,
            "received": stats.received,
            "dropped": stats.dropped,
            "malformed": stats.malformed,
            "wrong_shape": wrong,
            "payload_bytes": size,
        }


# throughput, bare -------------------------------------------------------------------------


def bare_cloud_pub(
    hub: str, seconds: float, points: int, max_s: float, stop: Any
) -> dict[str, Any]:
    import zenoh

    from shared.codec import encode

    payload = encode(make_cloud(points))  # the same bytes the bus sends, made once
    session = zenoh.open(peer_settings(hub).to_zenoh())
    pub = None
    try:
        pub = session.declare_publisher(
            RAW_CLOUD_KEY, congestion_control=zenoh.CongestionControl.BLOCK
        )
        wait_until(zpub_matched(pub), MATCH_TIMEOUT_S, "the subscriber")
        sent = 0
        t0 = time.perf_counter()
        end = t0 + seconds
        while time.perf_counter() < end:
            pub.put(payload)
            sent += 1
        elapsed = time.perf_counter() - t0
        stop.wait(max_s)
        return {"sent": sent, "send_s": elapsed, "payload_bytes": len(payload)}
    finally:
        close_session(session, *(e for e in (pub,) if e is not None))


def bare_cloud_sub(hub: str, idle_s: float, max_s: float, stop: Any) -> dict[str, Any]:
    import zenoh

    state = {"first": None, "last": 0.0, "count": 0, "size": 0}
    lock = threading.Lock()

    def on_cloud(sample: Any) -> None:  # Zenoh thread
        data = sample.payload.to_bytes()
        now = time.perf_counter()
        with lock:
            if state["first"] is None:
                state["first"] = now
            state["last"] = now
            state["count"] += 1
            state["size"] = len(data)

    session = zenoh.open(peer_settings(hub).to_zenoh())
    sub = None
    try:
        sub = session.declare_subscriber(
            RAW_CLOUD_KEY, zenoh.handlers.Callback(on_cloud, None, indirect=False)
        )
        deadline = time.monotonic() + max_s
        while not stop.is_set() and time.monotonic() < deadline:
            time.sleep(0.05)
            with lock:
                if state["first"] is not None and time.perf_counter() - state["last"] > idle_s:
                    break
        sub.undeclare()
        sub = None
        with lock:
            first, last = state["first"], state["last"]
            return {
                "delivered": state["count"],
                "window_s": (last - first) if first is not None else 0.0,
                "dropped": 0,
                "payload_bytes": state["size"],
            }
    finally:
        close_session(session, *(e for e in (sub,) if e is not None))


# --- parent --------------------------------------------------------------------------------


def run_pair(
    ctx: Any,
    passive: tuple[str, str, dict[str, Any]],
    active: tuple[str, str, dict[str, Any]],
    timeout: float,
) -> dict[str, dict[str, Any]]:
    """Start the passive side (echo, subscriber), then the active one; when the active one
    reports (ping) or the passive one does (subscriber), tell both to stop and collect both."""
    results = ctx.Queue()
    stop = ctx.Event()
    procs: dict[str, Any] = {}
    out: dict[str, dict[str, Any]] = {}
    try:
        for role, fn_name, kwargs in (passive, active):
            proc = ctx.Process(
                target=_worker,
                args=(role, fn_name, kwargs, results, stop),
                name=f"bench-{role}",
                daemon=True,
            )
            proc.start()
            procs[role] = proc
        deadline = time.monotonic() + timeout
        while not out:
            _collect_one(results, procs, out, deadline)
        stop.set()
        deadline = time.monotonic() + 15.0
        while len(out) < len(procs):
            _collect_one(results, procs, out, deadline)
    finally:
        stop.set()
        for proc in procs.values():
            proc.join(timeout=5)
        for proc in procs.values():
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=3)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout=3)
        results.close()
        results.cancel_join_thread()
    for role, result in out.items():
        if not result.get("ok"):
            raise BenchError(f"{role} failed:\n{result.get('error')}")
    return out


def _collect_one(
    results: Any, procs: dict[str, Any], out: dict[str, dict[str, Any]], deadline: float
) -> None:
    try:
        item = results.get(timeout=0.2)
        out[item["role"]] = item
        if not item["ok"]:
            raise BenchError(f"{item['role']} failed:\n{item['error']}")
        return
    except queue.Empty:
        pass
    for role, proc in procs.items():
        if role not in out and proc.exitcode is not None:
            try:  # what it put just before exiting may still be on its way
                item = results.get(timeout=1.0)
                out[item["role"]] = item
                return
            except queue.Empty:
                raise BenchError(
                    f"{role} exited with code {proc.exitcode} without a result"
                ) from None
    if time.monotonic() > deadline:
        missing = sorted(set(procs) - set(out))
        raise BenchError(f"timed out waiting for {', '.join(missing)}")


def percentiles_us(rtt_ns: list[int]) -> dict[str, float]:
    us = np.asarray(rtt_ns, dtype=np.float64) / 1000.0
    return {
        "p50": float(np.percentile(us, 50)),
        "p99": float(np.percentile(us, 99)),
        "mean": float(us.mean()),
        "min": float(us.min()),
        "max": float(us.max()),
    }


def latency(ctx: Any, hub: str, which: str, args: argparse.Namespace) -> dict[str, Any]:
    max_s = 20.0 + (args.roundtrips + args.warmup) * 0.01
    common = {"hub": hub, "max_s": max_s}
    ping = {**common, "roundtrips": args.roundtrips, "warmup": args.warmup, "size": args.payload}
    out = run_pair(
        ctx, ("echo", f"{which}_echo", common), ("ping", f"{which}_ping", ping), max_s + 15.0
    )
    result = out["ping"]
    stats = percentiles_us(result["rtt_ns"])
    print(
        f"latency  {which:4s} {result['payload_bytes']} B x {len(result['rtt_ns'])} round trips: "
        f"p50 {stats['p50']:8.1f} us  p99 {stats['p99']:8.1f} us  mean {stats['mean']:8.1f} us  "
        f"min {stats['min']:7.1f} us  lost {result['lost']}  (direct peers {result['direct_peers']})",
        flush=True,
    )
    return {
        **stats,
        "lost": result["lost"],
        "payload_bytes": result["payload_bytes"],
        "roundtrips": len(result["rtt_ns"]),
    }


def throughput(ctx: Any, hub: str, which: str, args: argparse.Namespace) -> dict[str, Any]:
    max_s = args.seconds + 30.0
    common = {"hub": hub, "max_s": max_s}
    pub = {**common, "seconds": args.seconds, "points": args.points}
    if which == "bus":
        sub = {**common, "points": args.points, "queue_size": args.queue_size, "idle_s": args.idle}
    else:
        sub = {**common, "idle_s": args.idle}
    out = run_pair(
        ctx, ("sub", f"{which}_cloud_sub", sub), ("pub", f"{which}_cloud_pub", pub), max_s + 15.0
    )
    s, p = out["sub"], out["pub"]
    delivered, window = s["delivered"], s["window_s"]
    if delivered < 2 or window <= 0:
        raise BenchError(f"{which} throughput: only {delivered} point clouds arrived")
    rate = (delivered - 1) / window
    sent_rate = p["sent"] / p["send_s"]
    extra = ""
    if which == "bus":
        extra = f"  received {s['received']}  dropped {s['dropped']}  malformed {s['malformed']}  wrong shape {s['wrong_shape']}"
    print(
        f"throughput {which:4s} {p['payload_bytes']} B point clouds: {rate:7.1f} msgs/s delivered "
        f"({rate * p['payload_bytes'] / 1e6:7.1f} MB/s; {delivered} of {p['sent']} sent, publisher "
        f"{sent_rate:.1f} msgs/s){extra}",
        flush=True,
    )
    return {
        "msgs_per_s": rate,
        "delivered": delivered,
        "sent": p["sent"],
        "dropped": s["dropped"],
        "payload_bytes": p["payload_bytes"],
        "publisher_msgs_per_s": sent_rate,
    }


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m bench.bus", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument(
        "--roundtrips", type=int, default=2000, help="measured round trips (default 2000)"
    )
    parser.add_argument(
        "--warmup", type=int, default=200, help="warm-up round trips, not measured (default 200)"
    )
    parser.add_argument(
        "--seconds", type=float, default=5.0, help="seconds of point-cloud publishing (default 5)"
    )
    parser.add_argument(
        "--payload", type=int, default=LATENCY_PAYLOAD, help="latency payload bytes (default 1024)"
    )
    parser.add_argument(
        "--points", type=int, default=CLOUD_POINTS, help="points per cloud (default 100000)"
    )
    parser.add_argument(
        "--queue-size",
        type=int,
        default=256,
        help="bus subscription queue for the clouds (default 256)",
    )
    parser.add_argument(
        "--idle",
        type=float,
        default=1.0,
        help="a subscriber stops after this long without a message",
    )
    parser.add_argument(
        "--quick", action="store_true", help="small counts: a smoke run of well under 20 s"
    )
    args = parser.parse_args(argv)
    if args.quick:
        args.roundtrips, args.warmup, args.seconds, args.idle = 300, 50, 1.0, 0.5
    if args.payload <= SEQ_DIGITS + 64:
        parser.error("--payload must be more than 74 bytes")
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    ctx = mp.get_context("spawn")
    hub = f"tcp/127.0.0.1:{free_port()}"
    started = time.monotonic()
    print(
        f"bench.bus: router {hub}; latency {args.roundtrips} round trips (+{args.warmup} warm-up) of "
        f"{args.payload} B; throughput {args.seconds:g} s of {args.points}x3 float32 point clouds",
        flush=True,
    )
    router = ctx.Process(target=_router, args=([hub],), name="bench-router", daemon=True)
    router.start()
    try:
        from shared.router import wait_for_port

        if not wait_for_port(hub, timeout=15.0):
            raise BenchError(f"the router did not come up on {hub}")
        bare_lat = latency(ctx, hub, "bare", args)
        floor_lat = latency(ctx, hub, "floor", args)
        bus_lat = latency(ctx, hub, "bus", args)
        bare_tp = throughput(ctx, hub, "bare", args)
        bus_tp = throughput(ctx, hub, "bus", args)
    except BenchError as exc:
        print(f"ERROR: {exc}", file=sys.stderr, flush=True)
        print(json.dumps({"error": str(exc).splitlines()[0]}), flush=True)
        return 1
    finally:
        router.terminate()
        router.join(timeout=5)
        if router.is_alive():
            router.kill()
            router.join(timeout=3)

    ratio = bus_tp["msgs_per_s"] / bare_tp["msgs_per_s"]
    added = bus_lat["p50"] - bare_lat["p50"]
    ratio_ok = ratio >= TARGET_RATIO
    latency_ok = added <= TARGET_ADDED_P50_US
    print(
        f"{'PASS' if ratio_ok else 'FAIL'} throughput ratio bus/bare {ratio:.3f} (target >= {TARGET_RATIO})",
        flush=True,
    )
    print(
        f"{'PASS' if latency_ok else 'FAIL'} added p50 latency {added:.1f} us (target <= {TARGET_ADDED_P50_US:g} us)",
        flush=True,
    )
    print(
        f"     the asyncio hand-off alone (bare + one thread-to-loop hop per side) adds "
        f"{floor_lat['p50'] - bare_lat['p50']:.1f} us; the bus adds {bus_lat['p50'] - floor_lat['p50']:.1f} us on top",
        flush=True,
    )
    print(f"done in {time.monotonic() - started:.1f} s", flush=True)
    result = {
        "throughput_ratio": round(ratio, 4),
        "added_p50_latency_us": round(added, 1),
        "pointcloud_msgs_per_s": round(bus_tp["msgs_per_s"], 2),
        "bare_pointcloud_msgs_per_s": round(bare_tp["msgs_per_s"], 2),
        "bus_p50_us": round(bus_lat["p50"], 1),
        "bus_p99_us": round(bus_lat["p99"], 1),
        "bare_p50_us": round(bare_lat["p50"], 1),
        "bare_p99_us": round(bare_lat["p99"], 1),
        "handoff_floor_p50_us": round(floor_lat["p50"], 1),
        "bus_over_floor_p50_us": round(bus_lat["p50"] - floor_lat["p50"], 1),
        "latency_payload_bytes": bus_lat["payload_bytes"],
        "bare_latency_payload_bytes": bare_lat["payload_bytes"],
        "pointcloud_payload_bytes": bus_tp["payload_bytes"],
        "bare_pointcloud_payload_bytes": bare_tp["payload_bytes"],
        "roundtrips": bus_lat["roundtrips"],
        "lost_roundtrips": {"bus": bus_lat["lost"], "bare": bare_lat["lost"]},
        "seconds": args.seconds,
        "pointclouds_delivered": {"bus": bus_tp["delivered"], "bare": bare_tp["delivered"]},
        "pointclouds_sent": {"bus": bus_tp["sent"], "bare": bare_tp["sent"]},
        "bus_pointcloud_dropped": bus_tp["dropped"],
        "bus_queue_size": args.queue_size,
        "ratio_target": TARGET_RATIO,
        "added_p50_target_us": TARGET_ADDED_P50_US,
        "ratio_pass": ratio_ok,
        "latency_pass": latency_ok,
    }
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
