import asyncio
import time

import pytest

from shared.clock import SimClock, WallClock


async def test_sim_clock_wakes_sleepers_in_order_when_ticks_reach_them():
    clock = SimClock()
    woke: list[tuple[str, float]] = []

    async def sleeper(name: str, seconds: float) -> None:
        await clock.sleep(seconds)
        woke.append((name, clock.now()))

    tasks = [asyncio.create_task(sleeper("late", 0.3)), asyncio.create_task(sleeper("early", 0.1))]
    await asyncio.sleep(0)
    assert clock.pending_sleepers == 2
    for tick in range(1, 5):
        clock.advance(tick * 0.1, tick)
        await asyncio.sleep(0)
    await asyncio.gather(*tasks)
    assert [name for name, _ in woke] == ["early", "late"]
    assert woke[0][1] == pytest.approx(0.1) and woke[1][1] == pytest.approx(0.3)


async def test_sim_clock_a_periodic_sleeper_wakes_at_every_tick_despite_rounding():
    # a service that sleeps `period` after each wake-up computes now + 0.1, which for some
    # ticks is an ulp past the tick's own stamp n * 0.1 (0.7 + 0.1 > 8 * 0.1): it must
    # still wake at that tick, not the next one
    clock = SimClock()
    woke: list[int] = []

    async def periodic() -> None:
        while True:
            await clock.sleep(0.1)
            woke.append(clock.tick)

    task = asyncio.create_task(periodic())
    await asyncio.sleep(0)
    for tick in range(1, 400):
        clock.advance(tick * 0.1, tick)
        for _ in range(3):
            await asyncio.sleep(0)
    task.cancel()
    assert woke == list(range(1, 400))


def test_sim_clock_never_runs_backwards():
    clock = SimClock()
    assert clock.advance(1.0, 10)
    assert not clock.advance(0.5, 11)  # earlier stamp
    assert not clock.advance(2.0, 10)  # repeated tick
    assert clock.now() == 1.0 and clock.tick == 10 and clock.stale_ticks == 2


async def test_wall_clock_is_unix_time():
    clock = WallClock()
    assert abs(clock.now() - time.time()) < 0.5
    before = time.monotonic()
    await clock.sleep_until(clock.now() + 0.05)
    assert time.monotonic() - before >= 0.04
