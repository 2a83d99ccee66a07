"""The bus's secure mode on loopback: the router (`causalnav router --secure`) with mutual TLS
and its access control, the simulator as a real process under its own certificate. A peer
without a certificate, or with one from another authority, cannot connect; a peer with a
valid certificate of the wrong identity cannot put `control/cmd` (the robot does not move);
the control service's identity can (it moves)."""

from __future__ import annotations

import asyncio
import math
import sys
import time

import pytest

from shared.bus import Bus
from shared.certs import TOOL, identity, make_certs
from shared.config import ZenohSettings
from shared.messages import ClockTick, ControlCommand, EgoState, Health
from shared.router import wait_for_port
from shared.secure import client_env, client_zenoh, tls_settings
from tests.conftest import free_port, spawn, stop


async def drive(bus: Bus, clock, truth, seconds: float) -> float:
    """Command 1 m/s for `seconds` (stamped with the simulator's clock) from `bus`'s identity;
    how far the true robot went meanwhile."""
    cmd = bus.publisher("causalnav/r1/control/cmd", ControlCommand)
    start = None
    pose = None
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        tick = (await clock.recv(timeout=10)).message
        cmd.put(ControlCommand(stamp=tick.stamp, linear=1.0, angular=0.0, reason="test"))
        if (seen := truth.latest()) is not None:
            pose = seen.message.pose
            start = start or (pose.x, pose.y)
    return 0.0 if start is None or pose is None else math.hypot(pose.x - start[0], pose.y - start[1])


@pytest.mark.timeout(300)
async def test_only_certified_identities_connect_and_only_control_moves_the_robot(tmp_path, campus_file):
    certs = make_certs(tmp_path / "certs") and tmp_path / "certs"
    strangers = make_certs(tmp_path / "strangers", names=[TOOL]) and tmp_path / "strangers"  # another CA
    hub = f"tls/127.0.0.1:{free_port()}"
    router = spawn([sys.executable, "-m", "shared.cli", "router", "--secure", str(certs), "--listen", hub])
    sim = None
    try:
        assert await asyncio.to_thread(wait_for_port, hub, 30), "the secure router did not start"
        # no certificate at all, and a certificate the router's CA did not sign
        for settings in (ZenohSettings(mode="client", connect=[hub], listen=[], gossip=False,
                                       extra=tls_settings(certs, "", root_only=True)),
                         client_zenoh(strangers, TOOL, [hub])):
            bus = Bus(settings)
            with pytest.raises(Exception, match="(?i)connect"):
                await bus.open()
        # the simulator, a real process, under its own identity
        sim = spawn([sys.executable, "-m", "services.sim", "--map", str(campus_file)],
                    env={**client_env(certs, identity("sim"), [hub]), "CAUSALNAV_SIM__PEDESTRIANS": "0",
                         "CAUSALNAV_SIM__VEHICLES": "0", "CAUSALNAV_SIM__QUASI_STATIC": "0",
                         "CAUSALNAV_CLOCK__SOURCE": "sim"})
        async with Bus(client_zenoh(certs, TOOL, [hub])) as tool, \
                Bus(client_zenoh(certs, identity("control"), [hub])) as control:
            clock = tool.subscribe("causalnav/sim/clock", ClockTick, queue_size=256)
            truth = tool.subscribe("causalnav/sim/truth/robot", EgoState, queue_size=256)
            health = tool.subscribe("causalnav/r1/sim/health", Health, queue_size=16)
            assert (await health.recv(timeout=90)).message.service == "sim"  # the tool reads
            await clock.recv(timeout=90)
            assert await drive(tool, clock, truth, 3.0) < 0.05, "a tool's command moved the robot"
            moved = await drive(control, clock, truth, 3.0)
            assert moved > 0.5, f"the control identity's commands did not move the robot ({moved:.2f} m)"
            # nor may a service put where another's messages go: the planner's trajectories, the goals
            assert not await _delivered(tool, control, "causalnav/r1/retrieval/goal")
            assert await _delivered(tool, control, "causalnav/r1/control/state")
    finally:
        if sim is not None:
            assert stop(sim) == 0, sim.stdout.read()[-3000:]
        stop(router)


async def _delivered(reader: Bus, writer: Bus, key: str) -> bool:
    """Whether a put by `writer` on `key` reaches `reader` (within a second)."""
    from shared.messages import Text

    sub = reader.subscribe(key, Text, queue_size=8)
    pub = writer.publisher(key, Text)
    await asyncio.sleep(0.5)
    for _ in range(5):
        pub.put(Text(text="hello"))
        await asyncio.sleep(0.05)
    try:
        await sub.next_raw(1.0)
        return True
    except TimeoutError:
        return False
    finally:
        sub.close()
