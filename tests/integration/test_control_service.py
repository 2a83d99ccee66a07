"""The control service as a process: a reference and the ego state in over the bus, tracking
commands out at its rate; silence from the planner, and the e-stop, give zero velocity with
the reason, and it resumes by itself; a malformed message is counted and survived."""

from __future__ import annotations

import asyncio
import sys
import time

import numpy as np

from shared.messages import (
    ControlCommand,
    ControlStatus,
    EgoState,
    EmergencyStop,
    Health,
    LocalTrajectory,
    Pose,
)
from tests.conftest import free_port, malformed_counted, spawn, stop


def line(stamp: float) -> LocalTrajectory:
    times = np.arange(0.0, 10.0, 0.1)
    states = np.stack([1.2 * times, np.zeros_like(times), np.zeros_like(times), np.zeros_like(times)], axis=1)
    return LocalTrajectory(stamp=stamp, goal_id="g", states=states, times=times)


async def commands_until(commands, predicate, timeout: float = 10.0) -> ControlCommand:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        command = (await commands.recv(timeout=timeout)).message
        if predicate(command):
            return command
    raise AssertionError("no such command in time")


async def test_tracking_then_the_watchdog_then_the_estop(hub_env, make_bus):
    robot = f"ctl{free_port()}"
    env = {**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_CONTROL__LIDAR_MOUNT": "[0, 0, 0.8, 0]"}
    keys = f"causalnav/{robot}"
    bus = await make_bus()
    ego = bus.publisher(f"{keys}/perception/ego", EgoState)
    reference = bus.publisher(f"{keys}/planner/local_trajectory", LocalTrajectory)
    estop = bus.publisher(f"{keys}/control/estop", EmergencyStop)
    commands = bus.subscribe(f"{keys}/control/cmd", ControlCommand, queue_size=256)
    states = bus.subscribe(f"{keys}/control/state", ControlStatus, queue_size=256)
    health = bus.subscribe(f"{keys}/control/health", Health, queue_size=16)
    control = spawn([sys.executable, "-m", "services.control"], env=env)
    sending = {"reference": True}

    async def inputs() -> None:  # the planner and perception, at 10 Hz
        while True:
            now = time.time()
            ego.put(EgoState(stamp=now, pose=Pose(x=0.0, y=0.0)))
            if sending["reference"]:
                reference.put(line(now))
            await asyncio.sleep(0.1)

    feeder = asyncio.create_task(inputs())
    try:
        first = await commands_until(commands, lambda c: True, timeout=90)  # it commands before it has inputs
        assert (first.linear, first.angular) == (0.0, 0.0) and first.reason
        moving = await commands_until(commands, lambda c: c.reason == "tracking")
        assert 0.0 < moving.linear <= 1.5
        state = (await states.recv(timeout=5)).message
        assert state.solve_ms is not None or state.stopped

        sending["reference"] = False  # the planner goes silent
        stale = await commands_until(commands, lambda c: "stale reference" in c.reason)
        assert (stale.linear, stale.angular) == (0.0, 0.0)
        sending["reference"] = True
        await commands_until(commands, lambda c: c.reason == "tracking")  # back by itself

        estop.put(EmergencyStop(stamp=time.time(), source="test", reason="pressed"))
        held = await commands_until(commands, lambda c: c.reason.startswith("emergency stop"))
        assert held.linear == 0.0 and "pressed" in held.reason
        held_until = time.monotonic() + 0.5
        while time.monotonic() < held_until:  # the inputs keep coming; the e-stop holds
            assert (await commands.recv(timeout=5)).message.linear == 0.0, "the e-stop did not hold"
        # a release where anyone may engage is refused: only the operator's key releases
        estop.put(EmergencyStop(stamp=time.time(), engaged=False, source="anyone"))
        held_until = time.monotonic() + 0.5
        while time.monotonic() < held_until:
            assert (await commands.recv(timeout=5)).message.linear == 0.0, "a release on control/estop was taken"
        release = bus.publisher(f"{keys}/operator/estop", EmergencyStop)
        assert await release.wait_for_subscribers(10)
        release.put(EmergencyStop(stamp=time.time(), engaged=False, source="operator"))
        await commands_until(commands, lambda c: c.reason == "tracking")

        bus.publisher(f"{keys}/planner/local_trajectory", ControlCommand).put(ControlCommand(stamp=0.0))
        await malformed_counted(health, "reference")
        assert control.poll() is None, "control died on a malformed message"
        await commands_until(commands, lambda c: c.reason == "tracking")
    finally:
        feeder.cancel()
        code = stop(control)
    assert code == 0, control.stdout.read()
