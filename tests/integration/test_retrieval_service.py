"""The retrieval service as a process: it follows the graph service's graph over the bus,
answers a goal over real HTTP, sends it to the planner's key, reports the planner's status,
shows the newest movers, plan and trajectory in the web map's frame, publishes a new LLM
setting; answers 503 with the reason while the graph service is killed, and its old answers
once it is back from its store; and refuses to listen beyond loopback without a token."""

from __future__ import annotations

import asyncio
import json
import sys

import httpx
import numpy as np

from shared.messages import (
    Box3D,
    EgoState,
    GlobalPlan,
    Health,
    LLMSetting,
    LocalTrajectory,
    MotionState,
    MoverTrack,
    MoverTracks,
    NavGoal,
    NavState,
    NavStatus,
    ObjectObservation,
    ObjectObservations,
    Pose,
    Vec3,
)
from tests.campus import CAMPUS
from tests.conftest import free_port, spawn, stop

TOKEN = "integration-token-of-32-characters"
# the operator's language models: the embedded one and a local server (not running: a query by
# it would fall back to the embedded scorer); the graph and retrieval read the same section
PROFILES = json.dumps({"local": {"backend": "ollama", "model": "llama3.1"}})


async def poll(url: str, ok, timeout: float = 90.0, headers=None):
    async with httpx.AsyncClient() as client:
        for _ in range(int(timeout / 0.25)):
            try:
                reply = await client.get(url, headers=headers, timeout=2.0)
                if ok(reply):
                    return reply
            except httpx.HTTPError:
                pass
            await asyncio.sleep(0.25)
    raise AssertionError(f"{url} never became ready")


async def test_a_goal_in_words_goes_from_http_to_the_planner_key(campus_file, tmp_path, hub_env, make_bus):
    robot, port = f"retr{free_port()}", free_port()
    common = {**hub_env, "CAUSALNAV_ROBOT": robot, "CAUSALNAV_LLM__PROFILES": PROFILES}
    graph_env = {**common, "CAUSALNAV_HEALTH_PERIOD_S": "0.3", "CAUSALNAV_GRAPH__MAP": str(campus_file),
                 "CAUSALNAV_GRAPH__MAP_ORIGIN": json.dumps([CAMPUS.lat0, CAMPUS.lon0]),
                 "CAUSALNAV_GRAPH__LIDAR_MOUNT": "[0, 0, 0.8, 0]", "CAUSALNAV_GRAPH__STORE": str(tmp_path / "g.sqlite"),
                 "CAUSALNAV_GRAPH__CYCLE_S": "0.2"}
    retrieval_env = {**common, "CAUSALNAV_RETRIEVAL__HTTP_PORT": str(port), "CAUSALNAV_RETRIEVAL__API_TOKEN": TOKEN}
    keys = f"causalnav/{robot}"
    bus = await make_bus()
    ego = bus.publisher(f"{keys}/perception/ego", EgoState)
    seen = bus.publisher(f"{keys}/perception/objects", ObjectObservations)
    status = bus.publisher(f"{keys}/planner/status", NavStatus)
    movers = bus.publisher(f"{keys}/perception/movers", MoverTracks)
    plan = bus.publisher(f"{keys}/planner/global_plan", GlobalPlan)
    trajectory = bus.publisher(f"{keys}/planner/local_trajectory", LocalTrajectory)
    goals = bus.subscribe(f"{keys}/retrieval/goal", NavGoal, queue_size=16)
    llm = bus.subscribe(f"{keys}/retrieval/llm", LLMSetting, queue_size=4)
    graph_health = bus.subscribe(f"{keys}/graph/health", Health, queue_size=16)
    graph = spawn([sys.executable, "-m", "services.graph"], env=graph_env)
    retrieval = spawn([sys.executable, "-m", "services.retrieval"], env=retrieval_env)
    base = f"http://127.0.0.1:{port}"
    auth = {"Authorization": f"Bearer {TOKEN}"}
    try:
        await poll(f"{base}/readyz", lambda r: r.status_code == 200)  # the replica synced
        box = Box3D(center=Vec3(x=15.0, y=-3.0, z=0.6), size=Vec3(x=0.5, y=0.4, z=1.3))
        for n in range(20):
            ego.put(EgoState(stamp=n * 0.1, pose=Pose(x=10.0, y=-10.0)))
            seen.put(ObjectObservations(stamp=n * 0.1, observations=[ObjectObservation(
                track_id=1, label="post box", labels=["post box"], score=0.9, box=box, position=box.center, points=30)]))
            await asyncio.sleep(0.02)
        async with httpx.AsyncClient(base_url=base, timeout=10.0) as client:
            for _ in range(80):  # until the object has come through graph → deltas → replica
                answer = (await client.post("/v1/query", json={"text": "the mailbox"})).json()
                if answer["hits"] and answer["hits"][0]["label"] == "post box":
                    break
                await asyncio.sleep(0.25)
            assert answer["hits"][0]["label"] == "post box", answer
            refused = await client.post("/v1/goals", json={"instruction": "the mailbox"})
            assert refused.status_code == 401
            created = await client.post("/v1/goals", json={"instruction": "the mailbox by the library"}, headers=auth)
            assert created.status_code == 201, created.text
            goal = created.json()
            sent = (await goals.recv(timeout=10)).message
            assert sent.goal_id == goal["goal_id"] and sent.target_node == goal["target"]["node_id"]
            assert abs(sent.target.x - 15.0) < 0.5 and sent.lat is not None
            status.put(NavStatus(stamp=5.0, goal_id=goal["goal_id"], state=NavState.NAVIGATING, distance_remaining_m=9.0))
            for _ in range(40):
                state = (await client.get(f"/v1/goals/{goal['goal_id']}")).json()
                if state["state"] == "navigating":
                    break
                await asyncio.sleep(0.1)
            assert state["state"] == "navigating" and state["distance_remaining_m"] == 9.0
            # the web map's frame: the newest of each input, decoded when the page asks
            for n in range(5):
                movers.put(MoverTracks(stamp=5.0 + n * 0.1, tracks=[MoverTrack(
                    track_id=n, label="person", box=Box3D(center=Vec3(x=11.0 + n, y=-9.0), size=Vec3(x=0.5, y=0.5, z=1.7)),
                    velocity=Vec3(x=1.0), motion_state=MotionState.DYNAMIC)]))
            plan.put(GlobalPlan(stamp=5.0, goal_id=goal["goal_id"], waypoints=np.array([[10.0, -10.0, 0], [15.0, -3.0, 0]])))
            trajectory.put(LocalTrajectory(stamp=5.0, states=np.array([[10.0, -10.0, 0, 0.9], [10.5, -9.4, 0, 0.9]]),
                                           times=np.array([0.0, 1.0])))
            for _ in range(40):
                frame = (await client.get("/v1/live/state")).json()
                if frame["trajectory"] and frame["plan"] and frame["movers"] and frame["movers"][0]["id"] == 4:
                    break
                await asyncio.sleep(0.1)
            assert [m["id"] for m in frame["movers"]] == [4] and frame["movers"][0]["x"] == 15.0, frame
            assert frame["plan"] == [[10.0, -10.0], [15.0, -3.0]] and frame["trajectory"][1] == [10.5, -9.4]
            assert frame["robot"]["x"] == 10.0 and frame["goal"]["goal_id"] == goal["goal_id"]
            # kept, not taken away, once read: the next frame still shows them
            assert (await client.get("/v1/live/state")).json()["movers"] == frame["movers"]
            put = await client.put("/v1/llm", json={"profile": "local"}, headers=auth)
            assert put.status_code == 200, put.text
            setting = (await llm.recv(timeout=10)).message
            assert setting.profile == "local"
            for _ in range(30):  # the graph service follows: its summaries now come from that model
                report = (await graph_health.recv(timeout=5)).message
                if report.extra.get("llm") == "ollama:llama3.1":
                    break
            else:
                raise AssertionError(f"the graph service did not take the new LLM setting: {report.extra}")
            geo = (await client.get("/v1/graph", params={"format": "geojson"})).json()
            assert any(f["properties"].get("label") == "Library" for f in geo["features"])

            graph.kill()  # SIGKILL: no goodbye; its liveliness token goes with its connection
            graph.wait(10)
            for _ in range(60):
                down = await client.post("/v1/query", json={"text": "the mailbox"}, timeout=5.0)
                if down.status_code == 503:
                    break
                await asyncio.sleep(0.25)
            assert down.status_code == 503 and "graph service is not running" in down.json()["detail"], down.text
            refused = await client.post("/v1/goals", json={"instruction": "the mailbox"}, headers=auth)
            assert refused.status_code == 503
            graph = spawn([sys.executable, "-m", "services.graph"], env=graph_env)  # restarted, from its store
            back = None
            for _ in range(240):
                back = await client.post("/v1/query", json={"text": "the mailbox"}, timeout=5.0)
                if back.status_code == 200 and back.json()["hits"]:
                    break
                await asyncio.sleep(0.25)
            assert back.status_code == 200 and back.json()["hits"][0]["label"] == "post box", back.text
    finally:
        codes = stop(retrieval), stop(graph)
    assert codes == (0, 0), retrieval.stdout.read()


async def test_beyond_loopback_without_a_token_it_refuses_to_start(hub_env):
    # 192.0.2.0/24 is TEST-NET-1: not an address of this machine; the service stops before binding
    retrieval = spawn([sys.executable, "-m", "services.retrieval"],
                      env={**hub_env, "CAUSALNAV_RETRIEVAL__HTTP_HOST": "192.0.2.10", "CAUSALNAV_RETRIEVAL__HTTP_PORT": str(free_port())})
    try:
        code = await asyncio.to_thread(retrieval.wait, 60)
    finally:
        stop(retrieval)
    output = retrieval.stdout.read()
    assert code == 2, output
    assert "api_token" in output
