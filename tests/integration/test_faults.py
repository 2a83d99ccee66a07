"""Surviving faults on a mission (slow: minutes of driving in real time). The whole stack runs
under the launcher; mid-mission each service but the simulator is SIGKILLed in turn. The
launcher restarts it, the graph comes back from its store with what it had, the robot stops
while the controller is gone (the base's own watchdog) or the planner is (the controller's),
and the mission still ends at the goal without a collision."""

from __future__ import annotations

import math
import signal

import pytest

from shared.bus import Bus
from shared.config import ZenohSettings
from shared.graph_replica import fetch_snapshot
from shared.http_client import post_goal
from shared.keys import SERVICES, KeySpace, sim_key
from shared.launcher import Supervisor, service_specs
from shared.messages import EgoState, Health, NavState, NavStatus
from tests.conftest import free_port

GOAL = "the Ateneum art museum"
KILLS = [(25.0, "perception"), (55.0, "graph"), (85.0, "planner"), (115.0, "control"), (145.0, "retrieval")]


@pytest.mark.slow
@pytest.mark.timeout(1200)
async def test_every_service_killed_mid_mission_and_the_mission_still_completes(tmp_path):
    hub, port = f"tcp/127.0.0.1:{free_port()}", free_port()
    env = {"CAUSALNAV_RETRIEVAL__HTTP_PORT": str(port), "CAUSALNAV_GRAPH__STORE": str(tmp_path / "graph.sqlite")}
    supervisor = Supervisor(service_specs(list(SERVICES), hub=hub, extra_env=env), grace_s=8.0, out=lambda line: None)
    await supervisor.start()
    keys = KeySpace()
    try:
        async with Bus(ZenohSettings(mode="client", connect=[hub], listen=[])) as bus:
            await bus.subscribe(keys.ego_state, EgoState).recv(timeout=120)
            truth = bus.subscribe(sim_key("truth/robot"), EgoState, queue_size=8192)
            statuses = bus.subscribe(keys.nav_status, NavStatus, queue_size=512)
            sim_health = bus.subscribe(keys.health("sim"), Health, queue_size=64)
            # retried while the graph still fills retrieval's replica; the first goal embeds the
            # graph's names, which on a loaded machine takes longer than a plain POST waits
            reply = await post_goal(port, {"instruction": GOAL}, wait_s=60.0)
            goal = reply.goal
            assert goal is not None and goal["target"]["label"] == "Ateneum", reply.why

            started = None
            kills = list(KILLS)
            objects_before_graph_kill = None
            stops: dict[str, float] = {}  # service → simulated seconds from its kill until the robot decelerates
            killed_at: dict[str, float] = {}
            track: list[tuple[float, float, float]] = []
            state = "planning"
            contacts = []
            while state not in (NavState.REACHED.value, NavState.FAILED.value):
                message = (await truth.recv(timeout=30)).message
                stamp = message.stamp
                started = stamp if started is None else started
                track.append((stamp, message.pose.x, message.pose.y))
                while (s := statuses.latest()) is not None:
                    if s.message.goal_id == goal["goal_id"]:
                        state = s.message.state.value
                if (h := sim_health.latest()) is not None:
                    contacts.append(int(h.message.extra.get("contacts", 0)))
                if kills and stamp - started >= kills[0][0]:
                    _, name = kills.pop(0)
                    if name == "graph":
                        snapshot = await fetch_snapshot(bus, keys.graph_snapshot, timeout=5.0)
                        objects_before_graph_kill = sum(n.kind.value == "object" for n in snapshot.nodes)
                    supervisor.children[name].process.send_signal(signal.SIGKILL)
                    killed_at[name] = stamp
                for name, at in killed_at.items():
                    if name in ("control", "planner") and name not in stops and len(track) >= 3:
                        speeds = [math.hypot(b[1] - a[1], b[2] - a[2]) / max(b[0] - a[0], 1e-6)
                                  for a, b in zip(track[-3:-1], track[-2:], strict=True)]
                        if speeds[-1] < speeds[0] - 0.05:
                            stops[name] = stamp - at
                assert stamp - started < 900, f"not there after 900 s: {state}"
            assert state == NavState.REACHED.value
            assert all(supervisor.children[name].restarts >= 1 for _, name in KILLS)
            # the robot began to slow down soon after its controller or planner was gone
            assert set(stops) == {"control", "planner"}, stops
            assert all(delay <= 0.6 for delay in stops.values()), stops
            assert contacts and contacts[-1] == contacts[0], contacts  # nothing was hit
            # the graph came back from its store: what it knew before the kill it knows now
            snapshot = await fetch_snapshot(bus, keys.graph_snapshot, timeout=10.0)
            assert sum(n.kind.value == "object" for n in snapshot.nodes) >= objects_before_graph_kill
    finally:
        codes = await supervisor.stop()
    assert all(code == 0 for code in codes.values()), codes
