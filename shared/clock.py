"""Time, behind one interface: the wall clock on a robot, the simulator's clock in simulation.

Services read time only from here, so the same code runs in real time on a robot and in
lockstep (faster than real time, reproducible) against the simulator.

`SimClock` is fed ticks by its owner (the service shell subscribes to `causalnav/sim/clock`
and calls `advance`); it never reads the wall clock, so it is deterministic given its ticks.
"""

from __future__ import annotations

import asyncio
import heapq
import itertools
import time
from typing import Protocol


class Clock(Protocol):
    def now(self) -> float:
        """Seconds in this clock's time base."""
        ...

    async def sleep(self, seconds: float) -> None: ...

    async def sleep_until(self, when: float) -> None: ...


class WallClock:
    """Unix time; sleeps on the event loop."""

    def now(self) -> float:
        return time.time()

    async def sleep(self, seconds: float) -> None:
        await asyncio.sleep(max(0.0, seconds))

    async def sleep_until(self, when: float) -> None:
        await asyncio.sleep(max(0.0, when - time.time()))


# A deadline computed as `now + period` can land an ulp past the tick stamped
# `start + n * dt` that it means (0.7 + 0.1 > 8 * 0.1); waking only at the tick after
# would skip a cycle, and a lockstep simulator would wait out its timeout for it.
_TICK_TOLERANCE_S = 1e-6


class SimClock:
    """Simulated time: `now()` is the stamp of the latest tick; sleepers wake when a tick
    reaches their deadline (within a microsecond: rounding never skips a tick). Time never
    runs backwards: a stale tick is ignored."""

    def __init__(self, start: float = 0.0) -> None:
        self._now = start
        self._tick = -1
        self._sleepers: list[tuple[float, int, asyncio.Future[None]]] = []
        self._order = itertools.count()
        self.ticks_seen = 0
        self.stale_ticks = 0

    def now(self) -> float:
        return self._now

    @property
    def tick(self) -> int:
        return self._tick

    def advance(self, stamp: float, tick: int | None = None) -> bool:
        """Move time to `stamp`. Returns False (and changes nothing) for a stale tick."""
        if stamp < self._now or (tick is not None and tick <= self._tick):
            self.stale_ticks += 1
            return False
        self._now = stamp
        if tick is not None:
            self._tick = tick
        self.ticks_seen += 1
        while self._sleepers and self._sleepers[0][0] <= stamp + _TICK_TOLERANCE_S:
            _, _, future = heapq.heappop(self._sleepers)
            if not future.done():
                future.set_result(None)
        return True

    async def sleep(self, seconds: float) -> None:
        await self.sleep_until(self._now + max(0.0, seconds))

    async def sleep_until(self, when: float) -> None:
        if when <= self._now + _TICK_TOLERANCE_S:
            await asyncio.sleep(0)
            return
        future: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        heapq.heappush(self._sleepers, (when, next(self._order), future))
        await future

    @property
    def pending_sleepers(self) -> int:
        return sum(1 for _, _, f in self._sleepers if not f.done())
