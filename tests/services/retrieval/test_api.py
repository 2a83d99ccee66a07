"""The HTTP API over a real graph and the embedded model: goals resolved and sent, their state
from the planner, cancel, queries, the graph, the LLM setting; and every bad request refused
with a reason (422, 401, 404, 409)."""

from __future__ import annotations

import httpx
import pytest

from services.retrieval.api import create_app
from services.retrieval.core import GraphView, Retriever
from services.retrieval.goals import GoalBook
from services.retrieval.live import LiveState
from shared.llm import EmbeddedModel
from shared.llm_chat import LLMClients, LLMProfiles, LLMSettings
from shared.messages import GraphSnapshot, NavState, NavStatus

TOKEN = "s3cret-token-of-24-chars"


class FakeBackend:
    """The service shell's part, without a bus: what it would publish is kept."""

    def __init__(self, graph_view: GraphView, token: str | None = TOKEN) -> None:
        self.view = graph_view
        self.goals = GoalBook()
        self.retriever = Retriever()
        # the operator's profiles: the embedded model, and a local server nobody runs here
        self.llm = LLMProfiles(profiles={"local": LLMSettings(backend="ollama", model="llama3.1")})
        self.token = token
        self.default_k = 3
        self.tolerance_m = 2.0
        self.look_around = True
        self.max_text_chars = 200
        self.embedded = EmbeddedModel()
        self.models = LLMClients(self.llm, self.embedded)
        self.sent: list = []
        self.in_sync = True
        self.robot: tuple[float, float] | None = None
        self.clock = 100.0
        self.down: str | None = None
        self.live = LiveState()
        self.layers: dict | None = None

    def map_layers(self):
        return self.layers, None if self.layers is not None else "loading the map"

    def graph(self):
        return self.view, 7, self.in_sync

    def graph_down(self):
        return self.down

    def snapshot(self) -> GraphSnapshot:
        return GraphSnapshot(seq=7, nodes=list(self.view.nodes.values()), edges=[])

    @property
    def llm_settings(self) -> LLMSettings:
        return self.llm.get()

    def model(self, profile=None):
        return self.models.get(profile)

    async def set_llm(self, profile: str) -> None:
        self.models.get(profile)
        self.llm.active = profile

    def location(self):
        return self.robot

    def send_goal(self, goal) -> None:
        self.sent.append(goal)

    def now(self) -> float:
        return self.clock

    async def alive_keys(self) -> list[str]:
        return ["causalnav/r1/alive/retrieval", "causalnav/r1/alive/graph"]

    def uptime(self) -> float:
        return 1.5


@pytest.fixture
def backend(view):
    return FakeBackend(view)


@pytest.fixture
async def client(backend):
    transport = httpx.ASGITransport(app=create_app(backend))
    async with httpx.AsyncClient(transport=transport, base_url="http://localhost") as c:
        yield c


AUTH = {"Authorization": f"Bearer {TOKEN}"}


async def test_a_goal_is_resolved_sent_followed_and_cancelled(client, backend):
    reply = await client.post("/v1/goals", json={"instruction": "the mailbox"}, headers=AUTH)
    assert reply.status_code == 201, reply.text
    goal = reply.json()
    assert goal["target"]["label"] == "post box" and goal["state"] == "planning"
    assert goal["explanation"] and goal["alternatives"] and goal["backend"] == "embedded-extractive"
    (sent,) = backend.sent
    assert sent.goal_id == goal["goal_id"] and sent.target_node == goal["target"]["node_id"] and not sent.cancel
    assert sent.target.x == pytest.approx(15.0, abs=0.5) and sent.tolerance_m == 2.0
    # the planner reports progress
    backend.goals.on_status(NavStatus(stamp=101.0, goal_id=goal["goal_id"], state=NavState.NAVIGATING,
                                      distance_remaining_m=12.5))
    state = (await client.get(f"/v1/goals/{goal['goal_id']}")).json()
    assert state["state"] == "navigating" and state["distance_remaining_m"] == 12.5
    cancelled = await client.delete(f"/v1/goals/{goal['goal_id']}", headers=AUTH)
    assert cancelled.json()["state"] == "cancelled" and backend.sent[-1].cancel
    backend.goals.on_status(NavStatus(stamp=102.0, goal_id=goal["goal_id"], state=NavState.NAVIGATING))
    assert (await client.get(f"/v1/goals/{goal['goal_id']}")).json()["state"] == "cancelled"


async def test_a_goal_can_be_found_by_the_flat_baseline(client, backend):
    reply = await client.post("/v1/goals", json={"instruction": "the mailbox", "mode": "flat"}, headers=AUTH)
    assert reply.status_code == 201, reply.text
    goal = reply.json()
    assert goal["target"]["label"] == "post box" and backend.sent[-1].goal_id == goal["goal_id"]
    assert not goal["explanation"]  # one call over every node: no levels to explain
    assert (await client.post("/v1/goals", json={"instruction": "the mailbox", "mode": "psychic"},
                              headers=AUTH)).status_code == 422


async def test_mutating_endpoints_need_the_token(client, backend):
    for method, path, body in (("post", "/v1/goals", {"instruction": "the library"}),
                               ("put", "/v1/llm", {"profile": "embedded"}),
                               ("delete", "/v1/goals/abc", None)):
        for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
            reply = await client.request(method, path, json=body, headers=headers)
            assert reply.status_code == 401 and "Bearer" in reply.json()["detail"], (method, path, headers)
            assert reply.headers["www-authenticate"] == "Bearer"
    assert not backend.sent
    assert (await client.post("/v1/query", json={"text": "the library"})).status_code == 200  # reading is open


async def test_bad_requests_get_a_reason(client, backend):
    cases = [
        ("post", "/v1/goals", {"instruction": ""}, 422),
        ("post", "/v1/goals", {"instruction": "   "}, 422),
        ("post", "/v1/goals", {"instruction": "x" * 300}, 422),
        ("post", "/v1/goals", {"goal": "the library"}, 422),
        ("post", "/v1/query", {"text": "bench", "k": 0}, 422),
        ("post", "/v1/query", {"text": "bench", "mode": "psychic"}, 422),
        ("put", "/v1/llm", {"backend": "ollama", "model": "x"}, 422),  # a profile's name, not settings
        ("put", "/v1/llm", {"profile": "gpt4o"}, 422),  # not one the operator configured
        ("put", "/v1/llm", {"profile": "../etc"}, 422),
        ("post", "/v1/query", {"text": "bench", "llm": {"backend": "openai", "base_url": "http://evil"}}, 422),
        ("post", "/v1/query", {"text": "bench", "llm": "nope"}, 422),
        ("post", "/v1/goals", '{"instruction": "bench", "tolerance_m": Infinity}', 422),  # every number finite
        ("post", "/v1/query", '{"text": "bench", "k": NaN}', 422),
        ("get", "/v1/goals/nope", None, 404),
        ("delete", "/v1/goals/nope", None, 404),
        ("get", "/v1/graph/nodes/object/999", None, 404),
        ("get", "/v1/graph?format=svg", None, 422),
    ]
    for method, path, body, status in cases:
        if isinstance(body, str):  # JSON as a client may send it (Python's encoder would not write Infinity)
            reply = await client.request(method, path, content=body, headers={**AUTH, "Content-Type": "application/json"})
        else:
            reply = await client.request(method, path, json=body, headers=AUTH)
        assert reply.status_code == status, (path, body, reply.text)
        assert reply.json()["detail"], (path, body)
    assert not backend.sent


async def test_an_empty_graph_refuses_goals(view):
    empty = FakeBackend(GraphView({}, []))
    empty.in_sync = False
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(empty)), base_url="http://localhost") as c:
        reply = await c.post("/v1/goals", json={"instruction": "the library"}, headers=AUTH)
        assert reply.status_code == 409 and "empty" in reply.json()["detail"]
        ready = await c.get("/readyz")
        assert ready.status_code == 503 and "snapshot" in ready.json()["reason"]


async def test_queries_the_graph_and_the_llm_setting(client, backend):
    answer = (await client.post("/v1/query", json={"text": "the bench near the library", "k": 2})).json()
    assert len(answer["hits"]) == 2 and answer["hits"][0]["label"] == "bench" and answer["explanation"]
    # the relation and its anchor, in words and as found
    assert answer["summary"].startswith("bench, ") and "Library" in answer["summary"]
    assert answer["spatial"]["relations"][0]["kind"] == "near" and answer["spatial"]["anchors"][0]["label"] == "Library"
    flat = (await client.post("/v1/query", json={"text": "the mailbox", "mode": "flat"})).json()
    assert flat["calls"] == 1 and flat["hits"][0]["label"] == "post box"
    assert (await client.get("/readyz")).json()["ready"] is True
    geo = (await client.get("/v1/graph", params={"format": "geojson"})).json()
    assert geo["type"] == "FeatureCollection" and geo["features"]
    post_box = answer_id = flat["hits"][0]["node_id"]
    node = (await client.get(f"/v1/graph/nodes/{answer_id}")).json()
    assert node["node"]["id"] == post_box and node["parent"]
    llm = (await client.get("/v1/llm")).json()
    assert llm["active"] == "embedded" and llm["profile"]["backend"] == "embedded"
    assert [p["profile"] for p in llm["profiles"]] == ["embedded", "local"]
    changed = await client.put("/v1/llm", json={"profile": "local"}, headers=AUTH)
    assert changed.status_code == 200 and changed.json()["profile"]["name"] == "ollama:llama3.1"
    assert changed.json()["active"] == "local" and changed.json()["profile"]["base_url"].startswith("http://127.0.0.1:11434")
    services = (await client.get("/v1/services")).json()
    assert {"robot": "r1", "service": "graph"} in services


async def test_without_a_token_configured_goals_are_open(view):
    open_backend = FakeBackend(view, token=None)
    async with httpx.AsyncClient(transport=httpx.ASGITransport(app=create_app(open_backend)), base_url="http://localhost") as c:
        assert (await c.post("/v1/goals", json={"instruction": "the library"})).status_code == 201
    assert open_backend.sent[0].instruction == "the library"


async def test_with_the_graph_service_down_queries_and_goals_get_a_503_with_the_reason(client, backend):
    backend.down = "the graph service is not running (gone since 99.0)"
    for method, path, body in (("post", "/v1/query", {"text": "a bench"}), ("post", "/v1/goals", {"instruction": "a bench"})):
        reply = await getattr(client, method)(path, json=body, headers=AUTH)
        assert reply.status_code == 503 and "graph service is not running" in reply.json()["detail"], path
    assert backend.sent == []  # nothing was sent while it was down
    ready = await client.get("/readyz")
    assert ready.status_code == 503 and "not running" in ready.json()["reason"]
    backend.down = None
    assert (await client.post("/v1/query", json={"text": "a bench"})).status_code == 200


async def test_a_goal_at_a_thing_asks_the_robot_to_look_around_on_arrival(client, backend):
    """An object (or what was asked for by where it stands) may have moved or be new: the robot
    turns once on arrival. A named building does not move. The request can say otherwise."""
    for instruction, look in (("the mailbox", True), ("the bench near the library", True), ("the Library", False)):
        reply = await client.post("/v1/goals", json={"instruction": instruction}, headers=AUTH)
        assert reply.status_code == 201, reply.text
        assert backend.sent[-1].look_around is look, (instruction, reply.json()["target"])
    await client.post("/v1/goals", json={"instruction": "the mailbox", "look_around": False}, headers=AUTH)
    assert backend.sent[-1].look_around is False
    backend.look_around = False  # the service's setting
    await client.post("/v1/goals", json={"instruction": "the mailbox"}, headers=AUTH)
    assert backend.sent[-1].look_around is False


async def test_a_goal_for_something_not_mapped_by_its_anchor_carries_the_places_to_look_round_it(client, backend):
    """"The vending machine near the Main Hall" with none in the graph: the goal goes
    to the building, and its NavGoal lists the places round it to look next, as the reply's
    target does; a goal for something mapped has none."""
    reply = await client.post("/v1/goals", json={"instruction": "the vending machine near the Main Hall"}, headers=AUTH)
    assert reply.status_code == 201, reply.text
    sent, target = backend.sent[-1], reply.json()["target"]
    assert sent.target_node.startswith("building/") and target["node_id"] == sent.target_node
    assert len(sent.search) >= 4 and sent.look_around
    # 3 m outside the hall's walls, (-50, -10)-(-20, 20)
    assert all(-53.5 <= p.x <= -16.5 and -13.5 <= p.y <= 23.5 for p in sent.search)
    assert not any(-50 < p.x < -20 and -10 < p.y < 20 for p in sent.search)
    await client.post("/v1/goals", json={"instruction": "the bench near the Main Hall"}, headers=AUTH)
    assert backend.sent[-1].target_node.startswith("object/") and backend.sent[-1].search == []
