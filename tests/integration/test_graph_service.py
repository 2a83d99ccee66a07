"""The graph service as a process on the bus: objects and ego states in, deltas out, a replica
that follows them; SIGKILL and a restart lose nothing a replica saw and go on from the same
sequence number; garbage is dropped and counted."""

from __future__ import annotations

import asyncio
import json
import signal
import sys

from shared.graph_replica import GraphReplica, follow_graph
from shared.messages import (
    Box3D,
    EgoState,
    Health,
    NodeKind,
    ObjectObservation,
    ObjectObservations,
    Pose,
    Text,
    Vec3,
)
from tests.campus import CAMPUS
from tests.conftest import free_port, spawn, stop


def observation(label: str, x: float, y: float, track: int) -> ObjectObservation:
    box = Box3D(center=Vec3(x=x, y=y, z=0.5), size=Vec3(x=0.8, y=0.6, z=1.0))
    return ObjectObservation(track_id=track, label=label, labels=[label], score=0.9, box=box,
                             position=Vec3(x=x, y=y, z=0.5), points=30)


async def wait_for(condition, timeout: float = 60.0, what: str = "") -> None:
    for _ in range(int(timeout / 0.1)):
        if condition():
            return
        await asyncio.sleep(0.1)
    raise AssertionError(f"timed out waiting for {what}")


def objects(replica: GraphReplica) -> dict[str, str]:
    return {n.id: n.label for n in replica.nodes.values() if n.kind == NodeKind.OBJECT}


async def test_graph_service_deltas_snapshot_and_a_restart_after_sigkill(campus_file, tmp_path, hub_env, make_bus):
    robot = f"graph{free_port()}"
    env = {**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_HEALTH_PERIOD_S": "0.3",
           "CAUSALNAV_GRAPH__MAP": str(campus_file), "CAUSALNAV_GRAPH__MAP_ORIGIN": json.dumps([CAMPUS.lat0, CAMPUS.lon0]),
           "CAUSALNAV_GRAPH__LIDAR_MOUNT": "[0, 0, 0.8, 0]", "CAUSALNAV_GRAPH__STORE": str(tmp_path / "graph.sqlite"),
           "CAUSALNAV_GRAPH__CYCLE_S": "0.2"}
    keys = f"causalnav/{robot}"
    bus = await make_bus()
    ego = bus.publisher(f"{keys}/perception/ego", EgoState)
    seen = bus.publisher(f"{keys}/perception/objects", ObjectObservations)
    garbage = bus.publisher(f"{keys}/perception/objects", Text)
    health = bus.subscribe(f"{keys}/graph/health", Health, queue_size=16)
    replica = GraphReplica()
    follower = asyncio.ensure_future(follow_graph(bus, f"{keys}/graph/deltas", f"{keys}/graph/snapshot", replica, retry_s=0.3))
    graph = spawn([sys.executable, "-m", "services.graph"], env=env)
    t = 0.0

    async def walk(x0: float, x1: float, seen_things: list[tuple[str, float, float, int]]) -> None:
        nonlocal t
        x = x0
        while x <= x1:
            t += 0.1
            ego.put(EgoState(stamp=t, pose=Pose(x=x, y=-20.0), velocity=Vec3(x=1.5)))
            seen.put(ObjectObservations(stamp=t, observations=[observation(*s) for s in seen_things]))
            x += 0.15
            await asyncio.sleep(0.01)

    try:
        await wait_for(lambda: replica.in_sync, 90, "the first snapshot")
        await wait_for(lambda: sum(n.kind == NodeKind.BUILDING for n in replica.nodes.values()) == 3, 20, "the buildings")
        assert {n.label for n in replica.nodes.values() if n.kind == NodeKind.BUILDING} == {"Main Hall", "Library", "Labs"}
        await walk(-30.0, -20.0, [("bench", -25.0, -23.0, 1), ("trash can", -22.0, -23.0, 2)])
        await walk(-20.0, -15.0, [("garbage bin", -22.1, -23.0, 3)])  # a paraphrase at the bin: one node
        await wait_for(lambda: sorted(objects(replica).values()) == ["bench", "trash can"], 20, "two objects")
        await wait_for(lambda: any(n.kind == NodeKind.CLUSTER for n in replica.nodes.values()), 10, "a cluster")
        garbage.put(Text(text="not objects"))
        for _ in range(30):
            report = (await health.recv(timeout=5)).message
            if sum(report.malformed.values()) >= 1:
                break
        else:
            raise AssertionError("the malformed message was not counted")
        assert report.extra["nodes_object"] == 2 and report.extra["seq"] >= 1

        # SIGKILL: nothing gets to flush; what the replica saw was committed before it was sent
        await asyncio.sleep(0.5)
        before = replica.snapshot()
        graph.send_signal(signal.SIGKILL)
        graph.wait(10)
        graph = spawn([sys.executable, "-m", "services.graph"], env=env)
        late = GraphReplica()
        late_follower = asyncio.ensure_future(follow_graph(bus, f"{keys}/graph/deltas", f"{keys}/graph/snapshot", late, retry_s=0.3))
        try:
            await wait_for(lambda: late.in_sync, 90, "the restarted service's snapshot")
            await asyncio.sleep(1.0)  # several cycles: a restore that changed anything would send a delta
            assert late.seq == before.seq == replica.seq
            assert late.nodes == {n.id: n for n in before.nodes}
            assert late.edges == {(e.source, e.target, e.kind): e for e in before.edges}
            # it goes on: a new object, the next sequence numbers, both replicas agree
            await walk(-15.0, -8.0, [("bicycle rack", -10.0, -23.5, 4)])
            await wait_for(lambda: "bicycle rack" in objects(late).values() and replica.seq == late.seq, 20, "the new object")
            assert replica.counts["gaps"] == 0 and replica.seq > before.seq
            assert replica.nodes == late.nodes and replica.edges == late.edges
            assert sorted(objects(replica).values()) == ["bench", "bicycle rack", "trash can"]
        finally:
            late_follower.cancel()
    finally:
        follower.cancel()
        code = stop(graph)
    output = graph.stdout.read()
    assert code == 0, output
    assert "restored" in output
