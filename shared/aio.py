"""The event loop every process of the system runs on: uvloop where it is installed.

uvloop's thread-safe wake-up is the cheaper half of every Zenoh-thread → event-loop hand-off
(measured in `python -m bench.bus`); the plain asyncio loop is the fallback, same behaviour.
"""

from __future__ import annotations

import asyncio
from collections.abc import Coroutine
from typing import Any, TypeVar

T = TypeVar("T")


def new_event_loop() -> asyncio.AbstractEventLoop:
    try:
        import uvloop
    except ImportError:
        return asyncio.new_event_loop()
    return uvloop.new_event_loop()


def run(coro: Coroutine[Any, Any, T]) -> T:
    """`asyncio.run`, on the project's event loop."""
    with asyncio.Runner(loop_factory=new_event_loop) as runner:
        return runner.run(coro)


class ArrivalQueue:
    """Messages of several sources in arrival order, for one consumer; sources marked
    `newest_only` keep just their newest unconsumed message (a sweep that waited while a newer
    one came is stale: dropping it, counted, keeps a real-time consumer from falling further
    and further behind). Other sources lose nothing.

        queue.put("imu", msg)                   # every one is kept
        queue.put("lidar", msg, newest_only=True)
        source, msg = await queue.get()
    """

    def __init__(self) -> None:
        self._order: asyncio.Queue[tuple[str, Any]] = asyncio.Queue()
        self._newest: dict[str, Any] = {}
        self.replaced: dict[str, int] = {}

    _SLOT = object()

    def put(self, source: str, message: Any, newest_only: bool = False) -> None:
        if not newest_only:
            self._order.put_nowait((source, message))
            return
        if source in self._newest:  # still waiting: the newer one takes its place in line
            self.replaced[source] = self.replaced.get(source, 0) + 1
        else:
            self._order.put_nowait((source, self._SLOT))
        self._newest[source] = message

    async def get(self) -> tuple[str, Any]:
        source, message = await self._order.get()
        if message is self._SLOT:
            message = self._newest.pop(source)
        return source, message

    def qsize(self) -> int:
        return self._order.qsize()
