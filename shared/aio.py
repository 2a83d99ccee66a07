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
