"""Shell of the simulator: publishes the simulated clock, paced against the wall clock.
The world, the agents, the sensors and the scorer arrive in their own issue."""

from __future__ import annotations

import asyncio
import time

from services.sim.clock import TickSource
from services.sim.config import SimSettings
from shared.messages import ClockTick
from shared.service import ServiceContext, run

NAME = "sim"


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.sim
    ticks = TickSource(dt=options.dt)
    clock_pub = ctx.bus.publisher(ctx.keys.sim_clock, ClockTick)
    wall_start = time.monotonic()
    while True:
        tick = ticks.next()
        clock_pub.put(tick)
        ctx.health_extra["sim_time"] = tick.stamp
        # sleep until this tick's wall time: pacing by deadline keeps the rate exact on average
        due = wall_start + (tick.stamp + ticks.dt) / options.real_time_factor
        await asyncio.sleep(max(0.0, due - time.monotonic()))


if __name__ == "__main__":
    run(NAME, main, SimSettings)
