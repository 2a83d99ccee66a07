"""An asyncio face on zenoh-python (which has none): typed publish, `async for` subscribe,
queryables, get, liveliness and matching status.

How a sample reaches a coroutine: Zenoh calls our callback on its own network thread
(`Callback(..., indirect=False)`: no extra Python thread hop, about half the latency of the
default). The callback only copies the payload out and hands it to the event loop with
`loop.call_soon_threadsafe`; it never decodes, never waits and never takes a lock, so a slow
consumer cannot stall Zenoh. Each subscription has a bounded queue: when it is full the oldest
sample is dropped (a planner wants the newest scan, not a backlog) and counted. Decoding happens
when the consumer takes a sample; one that fails to decode is counted, logged at most once per
interval, and skipped, and the subscription carries on.
"""

from __future__ import annotations

import asyncio
import collections
import ctypes
import logging
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from shared.codec import CodecError, PayloadTooLarge, decode, encode
from shared.config import BusSettings, ZenohSettings
from shared.messages import Message

log = logging.getLogger("causalnav.bus")

M = TypeVar("M", bound=Message)


class BusClosed(RuntimeError):
    pass


_allocator_tuned = False


def tune_allocator(retain_mb: int) -> None:
    """Keep large freed buffers in the process instead of handing them back to the OS.

    Each received payload is a fresh buffer made on a Zenoh thread and freed on the event loop
    thread. With glibc's defaults, a few point clouds in flight push the heap top over the trim
    threshold, so every free returns pages (madvise) and the next payload page-faults them back
    in, zero-filled: measured here as the bus subscriber's largest cost after decoding
    (1840 → 2630 point clouds/s with this). Process-wide and glibc-only; elsewhere a no-op.
    """
    global _allocator_tuned
    if _allocator_tuned or retain_mb <= 0:
        return
    _allocator_tuned = True
    try:
        libc = ctypes.CDLL("libc.so.6")
        m_trim_threshold, m_mmap_threshold = -1, -3
        libc.mallopt(m_mmap_threshold, 32 * 1024 * 1024)  # glibc's maximum: big buffers from the heap
        libc.mallopt(m_trim_threshold, retain_mb * 1024 * 1024)
    except (OSError, AttributeError):
        pass


class RateLimitedLog:
    """Log a repeated problem once per interval, with how many times it happened since."""

    def __init__(self, logger: logging.Logger, interval_s: float) -> None:
        self._logger = logger
        self._interval = interval_s
        self._last: dict[str, float] = {}
        self._suppressed: collections.Counter[str] = collections.Counter()

    def warning(self, topic: str, message: str) -> None:
        now = time.monotonic()
        last = self._last.get(topic)
        if last is not None and now - last < self._interval:
            self._suppressed[topic] += 1
            return
        extra = f" ({self._suppressed.pop(topic)} more since last report)" if self._suppressed[topic] else ""
        self._last[topic] = now
        self._logger.warning("%s%s", message, extra)


@dataclass
class Stats:
    """Counters of one subscription or queryable; health messages are built from these."""

    received: int = 0
    delivered: int = 0
    dropped: int = 0  # queue overflow: the consumer was slower than the publisher
    superseded: int = 0  # a newest-only subscription's older sample replaced by a newer one (by design, not a loss)
    malformed: int = 0  # failed to decode (garbage, unknown type/version, invalid, oversized)
    errors: collections.Counter[str] = field(default_factory=collections.Counter)
    bytes: int = 0


@dataclass(slots=True)
class Received(Generic[M]):
    key: str
    message: M
    size: int
    received_at: float  # time.monotonic() when the sample reached the event loop


@dataclass(slots=True)
class RawSample:
    key: str
    payload: bytes | None  # None when the payload was over the size limit
    size: int
    received_at: float


_PUT: Any = None


def _expire(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_exception(TimeoutError())


def _sample_put() -> Any:
    """zenoh.SampleKind.PUT, looked up once (this runs on every sample)."""
    global _PUT
    if _PUT is None:
        import zenoh

        _PUT = zenoh.SampleKind.PUT
    return _PUT


class Subscription(Generic[M]):
    """`async for received in subscription:` yields decoded messages until closed."""

    def __init__(self, bus: Bus, key: str, message_type: type[M] | None, queue_size: int,
                 newest_only: bool = False) -> None:
        self.key = key
        self.newest_only = newest_only
        self.message_type = message_type
        self.stats = Stats()
        self._bus = bus
        self._max_payload = bus.max_payload
        # Zenoh thread → loop: samples wait in the inbox and one drain callback is scheduled
        # per burst, so a burst costs one loop wake-up, not one per sample
        self._inbox: collections.deque[tuple[str, bytes | None, int]] = collections.deque()
        self._drain_scheduled = False
        self._queue: collections.deque[RawSample] = collections.deque()
        self._queue_size = 1 if newest_only else queue_size
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False
        self._zenoh_sub: Any = None

    # --- Zenoh thread -----------------------------------------------------------------
    def _on_sample(self, sample: Any) -> None:
        if sample.kind != _sample_put():
            return
        payload = sample.payload
        size = len(payload)
        self._inbox.append((str(sample.key_expr), payload.to_bytes() if size <= self._max_payload else None, size))
        if not self._drain_scheduled:
            self._drain_scheduled = True
            self._bus._to_loop(self._drain)

    # --- event loop ---------------------------------------------------------------------
    def _drain(self) -> None:
        # Reset the flag before draining: a sample appended after this point schedules a new
        # drain, one appended before it is drained now, so none is left behind.
        self._drain_scheduled = False
        now = time.monotonic()
        while self._inbox:
            key, payload, size = self._inbox.popleft()
            self.stats.received += 1
            self.stats.bytes += size
            raw = RawSample(key, payload, size, now)
            if payload is None:
                self._count_malformed(raw, PayloadTooLarge(f"{size} bytes exceeds the limit of {self._max_payload}"))
                continue
            if len(self._queue) >= self._queue_size:
                self._queue.popleft()
                if self.newest_only:
                    self.stats.superseded += 1
                else:
                    self.stats.dropped += 1
            self._queue.append(raw)
        if self._queue and self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def _count_malformed(self, raw: RawSample, error: Exception) -> None:
        self.stats.malformed += 1
        self.stats.errors[type(error).__name__] += 1
        self._bus._malformed_log.warning(
            f"malformed:{self.key}", f"dropped a malformed payload on {raw.key} ({raw.size} B): {error}"
        )

    @property
    def depth(self) -> int:
        return len(self._queue)

    @property
    def closed(self) -> bool:
        return self._closed

    async def next_raw(self, timeout: float | None = None) -> RawSample:
        """The next payload as received; TimeoutError after `timeout` seconds."""
        while not self._queue:
            if self._closed:
                raise StopAsyncIteration
            loop = asyncio.get_running_loop()
            waiter = self._waiter = loop.create_future()
            # A plain timer on the waiter costs a third of `asyncio.timeout` and arms only
            # when there is nothing queued (measured on the bus round trip)
            timer = loop.call_later(timeout, _expire, waiter) if timeout is not None else None
            try:
                await waiter
            finally:
                self._waiter = None
                if timer is not None:
                    timer.cancel()
        return self._queue.popleft()

    async def __anext__(self) -> Received[M]:
        return await self.recv()

    async def recv(self, timeout: float | None = None) -> Received[M]:
        """The next decodable message; TimeoutError after `timeout` seconds."""
        deadline = None if timeout is None or self._queue else time.monotonic() + timeout
        while True:
            if self._queue:
                raw = self._queue.popleft()
            else:
                if timeout is not None and deadline is None:
                    deadline = time.monotonic() + timeout
                raw = await self.next_raw(None if deadline is None else max(0.0, deadline - time.monotonic()))
            if (received := self._decoded(raw)) is not None:
                return received

    def _decoded(self, raw: RawSample) -> Received[M] | None:
        """The sample as a message, counted as delivered; None (counted as malformed) if it is not one."""
        try:
            message = decode(raw.payload, self.message_type, self._bus.max_payload)
            self._bus.check_stamp(message)
        except CodecError as exc:
            self._count_malformed(raw, exc)
            return None
        self.stats.delivered += 1
        return Received(raw.key, message, raw.size, raw.received_at)

    def __aiter__(self) -> Subscription[M]:
        return self

    def latest(self) -> Received[M] | None:
        """Take the newest decodable sample without waiting, discarding older ones."""
        while self._queue:
            raw = self._queue.pop()
            self._queue.clear()
            if (received := self._decoded(raw)) is not None:
                return received
        return None

    def take_all(self) -> list[Received[M]]:
        """Every queued decodable sample, oldest first, without waiting (where none may be
        missed, as `latest` would)."""
        out: list[Received[M]] = []
        while self._queue:
            if (received := self._decoded(self._queue.popleft())) is not None:
                out.append(received)
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)
        if self._zenoh_sub is not None:
            try:
                self._zenoh_sub.undeclare()
            except Exception:  # the session may already be closed
                pass
            self._zenoh_sub = None


class Publisher(Generic[M]):
    """Typed publisher. `await wait_for_subscribers()` before a put that must not be lost:
    a put right after a remote subscriber appears can miss it."""

    def __init__(self, bus: Bus, key: str, message_type: type[M], zenoh_pub: Any) -> None:
        self.key = key
        self.message_type = message_type
        self.sent = 0
        self.bytes = 0
        self._bus = bus
        self._pub = zenoh_pub
        self._matched = asyncio.Event()
        self._listener: Any = None

    def put(self, message: M) -> int:
        if not isinstance(message, self.message_type):
            raise TypeError(f"{self.key} carries {self.message_type.__name__}, not {type(message).__name__}")
        payload = encode(message)
        self._pub.put(payload)
        self.sent += 1
        self.bytes += len(payload)
        return len(payload)

    @property
    def has_subscribers(self) -> bool:
        return self._pub.matching_status.matching

    async def wait_for_subscribers(self, timeout: float = 5.0) -> bool:
        """True once a subscriber matches; False on timeout."""
        import zenoh

        if not self.has_subscribers:
            if self._listener is None:
                def on_status(status: Any) -> None:
                    self._bus._to_loop(self._matched.set if status.matching else self._matched.clear)

                self._listener = self._pub.declare_matching_listener(zenoh.handlers.Callback(on_status, None, indirect=False))
            if not self.has_subscribers:  # it may have matched while the listener was declared
                try:
                    await asyncio.wait_for(self._matched.wait(), timeout)
                except TimeoutError:
                    return self.has_subscribers
        return True

    def close(self) -> None:
        for thing in (self._listener, self._pub):
            try:
                if thing is not None:
                    thing.undeclare()
            except Exception:
                pass
        self._listener = self._pub = None


@dataclass
class QueryRequest(Generic[M]):
    key: str
    parameters: dict[str, str]
    message: M | None


@dataclass
class Reply(Generic[M]):
    key: str | None
    message: M | None
    error: str | None


def parse_parameters(text: str) -> dict[str, str]:
    """Zenoh selector parameters `a=1;b=2` → {'a': '1', 'b': '2'}."""
    out: dict[str, str] = {}
    for item in filter(None, text.split(";")):
        name, _, value = item.partition("=")
        out[name] = value
    return out


class Queryable(Generic[M]):
    def __init__(self, bus: Bus, key: str, handler: Callable[[QueryRequest[M]], Awaitable[Message | None]], request_type: type[M] | None) -> None:
        self.key = key
        self.stats = Stats()
        self._bus = bus
        self._handler = handler
        self._request_type = request_type
        self._zenoh_q: Any = None
        self._tasks: set[asyncio.Task[None]] = set()

    def _on_query(self, query: Any) -> None:  # Zenoh thread
        self._bus._to_loop(self._spawn, query)

    def _spawn(self, query: Any) -> None:
        task = asyncio.ensure_future(self._serve(query))
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _serve(self, query: Any) -> None:
        self.stats.received += 1
        try:
            request_message = None
            payload = query.payload
            if payload is not None and len(payload) > 0:
                request_message = decode(payload.to_bytes(), self._request_type, self._bus.max_payload)
            request = QueryRequest(str(query.key_expr), parse_parameters(str(query.parameters)), request_message)
            result = await self._handler(request)
            if result is not None:
                query.reply(self.key, encode(result))
            self.stats.delivered += 1
        except CodecError as exc:
            self.stats.malformed += 1
            self.stats.errors[type(exc).__name__] += 1
            query.reply_err(f"malformed request: {exc}".encode())
        except Exception as exc:
            log.exception("queryable %s failed", self.key)
            self.stats.errors[type(exc).__name__] += 1
            query.reply_err(f"{type(exc).__name__}: {exc}".encode())
        finally:
            query.drop()  # finalise now: the querier waits for every queryable's final reply

    def close(self) -> None:
        if self._zenoh_q is not None:
            try:
                self._zenoh_q.undeclare()
            except Exception:
                pass
            self._zenoh_q = None
        for task in self._tasks:
            task.cancel()


class StampInFuture(CodecError):
    """A message stamped later than the receiver's clock allows."""


class Bus:
    """One Zenoh session, used from one asyncio event loop."""

    def __init__(self, zenoh_settings: ZenohSettings | None = None, bus_settings: BusSettings | None = None) -> None:
        self.zenoh_settings = zenoh_settings or ZenohSettings()
        self.settings = bus_settings or BusSettings()
        self.max_payload = self.settings.max_payload_bytes
        self.session: Any = None
        self.subscriptions: list[Subscription[Any]] = []
        self.publishers: list[Publisher[Any]] = []
        self.queryables: list[Queryable[Any]] = []
        self._tokens: list[Any] = []
        self._other: list[Any] = []
        self._loop: asyncio.AbstractEventLoop | None = None
        self._malformed_log = RateLimitedLog(log, self.settings.malformed_log_interval_s)
        # the receiver's clock, where it is known: a stamp later than now() + max_future_s is a
        # malformed message (the service shell sets it; a tool's bus checks no stamps)
        self.clock_now: Callable[[], float | None] | None = None

    def check_stamp(self, message: Message) -> None:
        """`StampInFuture` for a message stamped ahead of this process's clock by more than
        `max_future_s` (nothing is checked while the clock is not known)."""
        now = self.clock_now() if self.clock_now is not None else None
        if now is not None and message.stamp > now + self.settings.max_future_s:
            raise StampInFuture(f"{type(message).__name__} stamped {message.stamp:.3f}, "
                                f"{message.stamp - now:.1f} s ahead of this clock ({now:.3f})")

    # --- lifecycle --------------------------------------------------------------------
    async def open(self) -> Bus:
        import zenoh

        self._loop = asyncio.get_running_loop()
        tune_allocator(self.settings.retain_freed_memory_mb)
        config = self.zenoh_settings.to_zenoh()
        self.session = await asyncio.to_thread(zenoh.open, config)
        return self

    async def __aenter__(self) -> Bus:
        return await self.open()

    async def __aexit__(self, *exc: Any) -> None:
        await self.close()

    async def close(self) -> None:
        """Undeclare everything, then close the session. Skipping this hangs the process at exit
        when a callback subscriber is still declared."""
        if self.session is None:
            return
        for sub in self.subscriptions:
            sub.close()
        for pub in self.publishers:
            pub.close()
        for q in self.queryables:
            q.close()
        for thing in self._tokens + self._other:
            try:
                thing.undeclare()
            except Exception:
                pass
        session, self.session = self.session, None
        await asyncio.to_thread(session.close)

    @property
    def zid(self) -> str:
        return str(self._session().zid())

    def _session(self) -> Any:
        if self.session is None:
            raise BusClosed("the bus is not open")
        return self.session

    def _to_loop(self, fn: Callable[..., Any], *args: Any) -> None:
        """From a Zenoh thread into the event loop; silently nothing once the loop is gone."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # loop closed between the check and the call
            pass

    # --- pub/sub ------------------------------------------------------------------------
    def publisher(self, key: str, message_type: type[M], *, block_when_congested: bool = False, express: bool = False) -> Publisher[M]:
        import zenoh

        congestion = zenoh.CongestionControl.BLOCK if block_when_congested else zenoh.CongestionControl.DROP
        zpub = self._session().declare_publisher(key, congestion_control=congestion, express=express)
        pub = Publisher(self, key, message_type, zpub)
        self.publishers.append(pub)
        return pub

    def subscribe(self, key: str, message_type: type[M] | None = None, *, queue_size: int | None = None,
                  newest_only: bool = False) -> Subscription[M]:
        """Subscribe to `key` (a key expression). With no type, any registered message decodes.
        `async for` yields decoded messages; `next_raw()` yields payload bytes (for tools).
        `newest_only`: keep just the newest sample, undecoded until taken (`latest()`), for a
        consumer that wants the current value, not every one; the samples it replaces are
        counted as superseded, not dropped."""
        import zenoh

        sub = Subscription(self, key, message_type, queue_size or self.settings.queue_size, newest_only)
        sub._zenoh_sub = self._session().declare_subscriber(
            key, zenoh.handlers.Callback(sub._on_sample, None, indirect=False)
        )
        self.subscriptions.append(sub)
        return sub

    # --- query ---------------------------------------------------------------------------
    def queryable(
        self,
        key: str,
        handler: Callable[[QueryRequest[M]], Awaitable[Message | None]],
        request_type: type[M] | None = None,
    ) -> Queryable[M]:
        import zenoh

        q = Queryable(self, key, handler, request_type)
        q._zenoh_q = self._session().declare_queryable(key, zenoh.handlers.Callback(q._on_query, None, indirect=False))
        self.queryables.append(q)
        return q

    async def get(
        self,
        selector: str,
        reply_type: type[M] | None = None,
        request: Message | None = None,
        timeout: float = 2.0,
    ) -> list[Reply[M]]:
        """Ask every matching queryable; returns their replies (an error reply carries `error`)."""
        import zenoh

        assert self._loop is not None
        raw: list[tuple[str | None, bytes | None, str | None]] = []
        done = self._loop.create_future()

        def on_reply(reply: Any) -> None:  # Zenoh thread
            ok = reply.ok
            if ok is not None:
                item = (str(ok.key_expr), ok.payload.to_bytes(), None)
            else:
                item = (None, None, reply.err.payload.to_bytes().decode("utf-8", "replace"))
            self._to_loop(raw.append, item)

        def on_done() -> None:  # Zenoh thread, after the last reply or the timeout
            self._to_loop(lambda: done.done() or done.set_result(None))

        self._session().get(
            selector,
            zenoh.handlers.Callback(on_reply, on_done, indirect=False),
            payload=encode(request) if request is not None else None,
            timeout=timeout,
        )
        try:
            await asyncio.wait_for(done, timeout + 1.0)
        except TimeoutError:
            log.warning("get %s: Zenoh never finished the query", selector)
        replies: list[Reply[M]] = []
        for key, payload, error in raw:
            if error is not None or payload is None:
                replies.append(Reply(key, None, error))
                continue
            try:
                replies.append(Reply(key, decode(payload, reply_type, self.max_payload), None))
            except CodecError as exc:
                replies.append(Reply(key, None, f"malformed reply: {exc}"))
        return replies

    # --- liveliness -----------------------------------------------------------------------
    def declare_token(self, key: str) -> Any:
        token = self._session().liveliness().declare_token(key)
        self._tokens.append(token)
        return token

    async def alive(self, pattern: str, timeout: float = 1.0) -> list[str]:
        """Keys of the liveliness tokens alive now that match `pattern`."""
        import zenoh

        assert self._loop is not None
        keys: list[str] = []
        done = self._loop.create_future()

        def on_reply(reply: Any) -> None:
            if reply.ok is not None:
                self._to_loop(keys.append, str(reply.ok.key_expr))

        def on_done() -> None:
            self._to_loop(lambda: done.done() or done.set_result(None))

        self._session().liveliness().get(pattern, zenoh.handlers.Callback(on_reply, on_done, indirect=False), timeout=timeout)
        try:
            await asyncio.wait_for(done, timeout + 1.0)
        except TimeoutError:
            pass
        return sorted(set(keys))

    async def watch_liveliness(self, pattern: str, history: bool = True) -> AsyncIterator[tuple[str, bool]]:
        """Yields (key, alive) as tokens appear (True) and disappear (False): changes only. A
        token declared while the subscriber is declared can come both in the history and
        live; the second is not a change and is not yielded."""
        import zenoh

        queue: asyncio.Queue[tuple[str, bool]] = asyncio.Queue()

        def on_sample(sample: Any) -> None:
            self._to_loop(queue.put_nowait, (str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        sub = self._session().liveliness().declare_subscriber(
            pattern, zenoh.handlers.Callback(on_sample, None, indirect=False), history=history
        )
        self._other.append(sub)
        alive: dict[str, bool] = {}
        try:
            while True:
                key, now = await queue.get()
                if alive.get(key) == now:
                    continue
                alive[key] = now
                yield key, now
        finally:
            try:
                sub.undeclare()
                self._other.remove(sub)
            except Exception:
                pass
