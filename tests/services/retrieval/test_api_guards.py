"""What the API lets a caller do before any route runs, and the bounds of its streams: the Host
allow-list (DNS rebinding), the body limit, CORS only where configured, the token's strength at
start, the web map's streams capped, bounded per client and cut off when idle."""

from __future__ import annotations

import asyncio
import json

import httpx
import pytest
from pydantic import ValidationError

from services.retrieval.api import ApiLimits, create_app, host_name
from services.retrieval.config import RetrievalOptions
from services.retrieval.core import GraphView
from services.retrieval.web import EventStream
from tests.services.retrieval.test_api import AUTH, FakeBackend


def client_for(app, base_url: str = "http://127.0.0.1:8080") -> httpx.AsyncClient:
    return httpx.AsyncClient(transport=httpx.ASGITransport(app=app), base_url=base_url)


@pytest.mark.parametrize(("header", "host"), [("127.0.0.1:8080", "127.0.0.1"), ("LOCALHOST", "localhost"),
                                              ("[::1]:8080", "[::1]"), ("[::1]", "[::1]"), ("robot.local", "robot.local"),
                                              ("evil.example:80", "evil.example")])
def test_the_host_of_a_host_header(header, host):
    assert host_name(header) == host


async def test_a_host_the_api_does_not_answer_to_gets_a_400_with_the_reason(view):
    app = create_app(FakeBackend(view), ApiLimits(allowed_hosts=("robot.local",)))
    for base in ("http://127.0.0.1:8080", "http://localhost:8080", "http://[::1]:8080", "http://robot.local"):
        async with client_for(app, base) as c:
            assert (await c.get("/healthz")).status_code == 200, base
    # a page elsewhere that had its name resolve to 127.0.0.1: the browser still says its name
    async with client_for(app, "http://rebind.attacker.example:8080") as c:
        for method, path in (("get", "/v1/llm"), ("post", "/v1/goals"), ("get", "/")):
            reply = await c.request(method, path, json={"instruction": "the library"}, headers=AUTH)
            assert reply.status_code == 400 and "rebind.attacker.example" in reply.json()["detail"], path


async def test_a_body_over_the_limit_is_a_413_before_any_route_reads_it(view):
    backend = FakeBackend(view)
    app = create_app(backend, ApiLimits(max_body_bytes=2048))
    async with client_for(app) as c:
        big = json.dumps({"instruction": "the library " + "x" * 4000})
        reply = await c.post("/v1/goals", content=big, headers={**AUTH, "Content-Type": "application/json"})
        assert reply.status_code == 413 and "2048" in reply.json()["detail"]

        async def chunks():  # no Content-Length: counted as it comes
            for _ in range(10):
                yield b" " * 500

        reply = await c.post("/v1/goals", content=chunks(), headers={**AUTH, "Content-Type": "application/json"})
        assert reply.status_code == 413
        assert (await c.post("/v1/goals", json={"instruction": "the library"}, headers=AUTH)).status_code == 201
    assert len(backend.sent) == 1


async def test_cors_is_off_unless_origins_are_configured(view):
    preflight = {"Origin": "http://elsewhere.example", "Access-Control-Request-Method": "POST"}
    async with client_for(create_app(FakeBackend(view))) as c:
        reply = await c.options("/v1/goals", headers=preflight)
        assert "access-control-allow-origin" not in reply.headers
    async with client_for(create_app(FakeBackend(view), ApiLimits(cors_origins=("http://console.example",)))) as c:
        reply = await c.options("/v1/goals", headers={**preflight, "Origin": "http://console.example"})
        assert reply.headers["access-control-allow-origin"] == "http://console.example"
        reply = await c.options("/v1/goals", headers=preflight)
        assert reply.headers.get("access-control-allow-origin") != "http://elsewhere.example"


@pytest.mark.parametrize("token", ["", "   ", "short", "fifteen-chars-x", " padded-token-of-20 "])
def test_a_weak_or_blank_token_is_refused_at_start(token):
    with pytest.raises(ValidationError, match="api_token"):
        RetrievalOptions(api_token=token)


def test_a_token_of_16_characters_or_more_is_taken():
    assert RetrievalOptions(api_token="sixteen-chars-ok").api_token.get_secret_value() == "sixteen-chars-ok"
    assert RetrievalOptions().api_token is None  # none at all: loopback only (the service checks)
    with pytest.raises(ValidationError, match="allowed_hosts"):
        RetrievalOptions(allowed_hosts=["http://robot.local"])


async def test_streams_beyond_the_cap_get_a_429_and_a_closed_stream_frees_its_place(view):
    app = create_app(FakeBackend(view), ApiLimits(live_max_clients=1))
    async with client_for(app) as c:
        first = asyncio.ensure_future(c.get("/v1/live", params={"period": 0.1}))  # endless: holds its place
        await asyncio.sleep(0.3)
        refused = await c.get("/v1/live", params={"frames": 1})
        assert refused.status_code == 429 and refused.headers["retry-after"] == "5"
        first.cancel()
        await asyncio.gather(first, return_exceptions=True)
        await asyncio.sleep(0.1)
        reply = await c.get("/v1/live", params={"frames": 2, "period": 0.1})
        assert reply.status_code == 200 and reply.text.count("event: state") == 2


class SlowClient:
    """The ASGI side of a client that reads its stream slowly, or not at all."""

    def __init__(self, takes_s: float) -> None:
        self.takes_s = takes_s
        self.bodies: list[bytes] = []

    async def receive(self):
        await asyncio.Event().wait()  # never disconnects

    async def send(self, message):
        if message["type"] == "http.response.body" and message.get("body"):
            await asyncio.sleep(self.takes_s)
            self.bodies.append(message["body"])


async def test_a_client_that_falls_behind_loses_its_oldest_frames_and_is_told_how_many():
    released = []
    made = iter(range(10_000))
    stream = EventStream(lambda: {"n": next(made)}, period=0.01, frames=40, queue=3, idle_s=5.0, max_s=10.0,
                         release=lambda: released.append(1))
    slow = SlowClient(takes_s=0.05)  # five frames made for each one taken
    await asyncio.wait_for(stream({}, slow.receive, slow.send), 10)
    text = b"".join(slow.bodies).decode()
    dropped = [json.loads(line[6:])["dropped"] for line in text.splitlines() if line.startswith("data: {\"dropped\"")]
    assert dropped and sum(dropped) > 10
    frames = [json.loads(line[6:])["n"] for line in text.splitlines() if line.startswith("data: {\"n\"")]
    assert frames == sorted(frames) and len(frames) + sum(dropped) == 40  # every frame sent or counted as lost
    assert released == [1]


async def test_a_client_that_takes_nothing_is_cut_off_after_the_idle_time():
    released = []
    stream = EventStream(lambda: {"n": 1}, period=0.05, frames=None, queue=2, idle_s=0.3, max_s=60.0,
                         release=lambda: released.append(1))
    stuck = SlowClient(takes_s=3600.0)
    started = asyncio.get_running_loop().time()
    await asyncio.wait_for(stream({}, stuck.receive, stuck.send), 5)
    assert asyncio.get_running_loop().time() - started < 2.0 and released == [1]


async def test_every_stream_ends_after_its_longest_time():
    stream = EventStream(lambda: {"n": 1}, period=0.05, frames=None, queue=2, idle_s=5.0, max_s=0.4, release=lambda: None)
    client = SlowClient(takes_s=0.0)
    await asyncio.wait_for(stream({}, client.receive, client.send), 5)
    assert 3 <= len(client.bodies) <= 12


async def test_an_empty_graph_still_answers_its_reads(view):
    empty = FakeBackend(GraphView({}, []))
    async with client_for(create_app(empty)) as c:
        for path in ("/v1/graph", "/v1/live/graph", "/v1/live/state", "/v1/llm", "/healthz", "/v1/services"):
            assert (await c.get(path)).status_code == 200, path
