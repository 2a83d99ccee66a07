"""The live web map's server side: the page and its files, the offline map's layers, the graph
compact, the live frames (one, and as server-sent events), a goal on the map."""

from __future__ import annotations

import json

import httpx
import numpy as np
import pytest

from services.retrieval.api import create_app
from services.retrieval.live import map_layers
from shared.messages import (
    Box3D,
    EgoState,
    GlobalPlan,
    LocalTrajectory,
    MotionState,
    MoverTrack,
    MoverTracks,
    NavState,
    NavStatus,
    Pose,
    Vec3,
)
from shared.world import load_world
from tests.campus import CAMPUS, campus_file  # noqa: F401  (fixture)
from tests.services.retrieval.test_api import AUTH, FakeBackend


@pytest.fixture
async def web(view):
    backend = FakeBackend(view)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(backend)), base_url="http://localhost") as c:
        yield c, backend


async def test_the_page_and_its_files_come_from_the_service(web):
    client, _ = web
    page = await client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert '<script src="/static/map.js">' in page.text and "http" not in page.text.replace("http-equiv", "")  # no CDN
    script = await client.get("/static/map.js")
    assert script.status_code == 200 and "EventSource" in script.text and "/v1/live" in script.text
    assert (await client.get("/static/map.css")).status_code == 200
    missing = await client.get("/static/../api.py")
    assert missing.status_code == 404


async def test_the_map_layers_are_503_with_a_reason_until_loaded(web, campus_file):  # noqa: F811
    client, backend = web
    early = await client.get("/v1/map")
    assert early.status_code == 503 and "loading the map" in early.json()["detail"]
    backend.layers = map_layers(load_world(campus_file, synthetic_density=0, origin=(CAMPUS.lat0, CAMPUS.lon0)))
    layers = (await client.get("/v1/map")).json()
    library = next(b for b in layers["buildings"] if b["name"] == "Library")
    xs, ys = zip(*library["ring"], strict=True)
    assert (min(xs), min(ys), max(xs), max(ys)) == pytest.approx((0.0, 0.0, 30.0, 15.0), abs=0.2)
    assert len(layers["paths"]) >= 3 and all(len(line) >= 2 for line in layers["paths"])
    x0, y0, x1, y1 = layers["bounds"]
    assert x0 <= -60.0 and x1 >= 70.0


async def test_the_graph_compact_has_every_node_but_the_ego_trail_as_a_line(web, view):
    client, _ = web
    graph = (await client.get("/v1/live/graph")).json()
    kinds = {n["kind"] for n in graph["nodes"]}
    assert {"object", "cluster", "building"} <= kinds and "ego" not in kinds
    post_box = next(n for n in graph["nodes"] if n["label"] == "post box")
    assert post_box["x"] == pytest.approx(15.0, abs=0.5) and post_box["observations"] > 0 and post_box["parent"]
    assert graph["trail"] and graph["seq"] == 7


async def test_a_live_frame_shows_the_robot_movers_plan_trajectory_and_goal(web):
    client, backend = web
    assert (await client.get("/v1/live/state")).json()["robot"] is None  # nothing yet: still a frame
    live = backend.live
    live.on_ego(EgoState(stamp=12.34, pose=Pose(x=1.04, y=-20.0, yaw=0.5), velocity=Vec3(x=0.6, y=0.8)))
    live.on_movers(MoverTracks(stamp=12.3, tracks=[MoverTrack(
        track_id=4, label="person", box=Box3D(center=Vec3(x=5.0, y=-18.0), size=Vec3(x=0.5, y=0.5, z=1.7)),
        velocity=Vec3(x=1.2), motion_state=MotionState.DYNAMIC)]))
    goal = (await client.post("/v1/goals", json={"instruction": "the mailbox"}, headers=AUTH)).json()
    live.on_plan(GlobalPlan(stamp=12.0, goal_id=goal["goal_id"], waypoints=np.array([[1.0, -20.0, 0], [15.0, -3.0, 0]])))
    live.on_trajectory(LocalTrajectory(stamp=12.3, states=np.array([[1.0, -20.0, 0, 0.5], [2.0, -19.5, 0, 0.5]]),
                                       times=np.array([0.0, 1.0])))
    backend.goals.on_status(NavStatus(stamp=12.4, goal_id=goal["goal_id"], state=NavState.NAVIGATING, distance_remaining_m=21.7))
    frame = (await client.get("/v1/live/state")).json()
    assert frame["robot"] == {"x": 1.0, "y": -20.0, "yaw": 0.5, "stamp": 12.34, "speed": 1.0}
    (mover,) = frame["movers"]
    assert mover["label"] == "person" and mover["state"] == "dynamic" and mover["vx"] == 1.2
    assert frame["goal"]["label"] == "post box" and frame["goal"]["state"] == "navigating"
    assert frame["goal"]["remaining_m"] == 21.7 and "post box" in frame["goal"]["explanation"]
    assert frame["goal"]["alternatives"] and frame["plan"] == [[1.0, -20.0], [15.0, -3.0]]
    assert frame["trajectory"][1] == [2.0, -19.5] and frame["graph_seq"] == 7
    # a plan for another goal is not this goal's
    live.on_plan(GlobalPlan(stamp=13.0, goal_id="someone-else", waypoints=np.zeros((2, 3))))
    assert (await client.get("/v1/live/state")).json()["plan"] is None


async def test_frames_stream_as_server_sent_events(web):
    client, backend = web
    backend.live.on_ego(EgoState(stamp=1.0, pose=Pose(x=3.0, y=4.0)))
    async with client.stream("GET", "/v1/live", params={"period": 0.1, "frames": 3}) as reply:
        assert reply.headers["content-type"].startswith("text/event-stream")
        body = "".join([chunk async for chunk in reply.aiter_text()])
    events = [block for block in body.split("\n\n") if block.strip()]
    assert len(events) == 3
    for block in events:
        name, data = block.split("\n")
        assert name == "event: state"
        assert json.loads(data.removeprefix("data: "))["robot"]["x"] == 3.0
    too_fast = await client.get("/v1/live", params={"period": 0.01})
    assert too_fast.status_code == 422


def test_the_live_graph_carries_places_with_their_kind_and_routes_and_leaves_streets_to_the_map(tmp_path):
    from services.retrieval.core import GraphView
    from services.retrieval.live import graph_json
    from tests.town import town_graph

    nodes, edges = town_graph(tmp_path)
    drawn = {n["id"]: n for n in graph_json(GraphView(nodes, edges))["nodes"]}
    assert drawn["place/node/200"]["place_kind"] == "bus stop" and drawn["place/node/200"]["routes"] == ["bus 4 to Harbour"]
    assert not any(i.startswith(("street/", "intersection/")) for i in drawn)
