"""The HTTP API (FastAPI; OpenAPI at /docs): goals and queries in words, the graph, the LLM
setting.

    POST   /v1/goals {instruction}          resolve a goal and send it to the planner (token)
    GET    /v1/goals/{id}                    its state, from the planner
    DELETE /v1/goals/{id}                    cancel it (token)
    POST   /v1/query {text, k}               retrieval only
    GET    /v1/graph?format=json|geojson     the Embodied Graph as this service holds it
    GET    /v1/graph/nodes/{id}              one node and its edges
    GET    /v1/llm, PUT /v1/llm {backend, model, base_url}   which language model answers (PUT: token)
    GET    /healthz, /readyz, /v1/services
    GET    /, /v1/map, /v1/live...          the live web map (services/retrieval/web.py)

Every request is validated by its model: a bad one is answered 422 with what is wrong; a
missing or wrong token 401; an unknown goal or node 404; a goal while the graph is still
empty 409. The app holds no state of its own: `RetrievalBackend` (the service shell, or a test)
provides the graph, the model, the robot's position and the bus.
"""

from __future__ import annotations

import secrets
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict
from typing import Any, Literal, Protocol

from fastapi import Depends, FastAPI, HTTPException, Query, Request
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from services.retrieval.core import Answer, GraphView, Retriever
from services.retrieval.goals import GoalBook, GoalRecord
from services.retrieval.live import LiveState
from services.retrieval.web import add_web_routes
from shared.graph_export import to_geojson, to_json
from shared.keys import parse_alive
from shared.llm import LanguageModel
from shared.llm_chat import LLMSettings, describe
from shared.messages import GraphSnapshot, NavGoal, Vec3


class RetrievalBackend(Protocol):
    """What the API needs from the service around it."""

    goals: GoalBook
    retriever: Retriever
    llm_settings: LLMSettings
    token: str | None
    default_k: int
    tolerance_m: float
    look_around: bool
    max_text_chars: int

    def graph(self) -> tuple[GraphView, int, bool]: ...  # the view, its seq, whether in sync
    def graph_down(self) -> str | None: ...  # why the graph service is not there, or None
    def snapshot(self) -> GraphSnapshot: ...
    def model(self, override: LLMSettings | None = None) -> LanguageModel: ...
    async def set_llm(self, settings: LLMSettings) -> None: ...
    def location(self) -> tuple[float, float] | None: ...
    def send_goal(self, goal: NavGoal) -> None: ...
    def now(self) -> float: ...
    async def alive_keys(self) -> list[str]: ...
    def uptime(self) -> float: ...
    # the web map (services/retrieval/web.py)
    live: LiveState
    def map_layers(self) -> tuple[dict[str, Any] | None, str | None]: ...


class ServiceEntry(BaseModel):
    robot: str
    service: str


class HealthReply(BaseModel):
    service: str
    status: str
    uptime_s: float


class QueryRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    text: str = Field(..., min_length=1, description="what to look for, in words")
    k: int | None = Field(None, ge=1, le=50)
    mode: Literal["hierarchical", "flat"] = "hierarchical"
    use_robot_location: bool = Field(True, description="rank nearer candidates higher when the robot's position is known")
    llm: LLMSettings | None = Field(None, description="this query only: another language model")


class GoalRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    instruction: str = Field(..., min_length=1, description='the goal in words, e.g. "the mailbox by the library"')
    tolerance_m: float | None = Field(None, gt=0)
    look_around: bool | None = Field(None, description="turn once on the spot on arrival before it counts as "
                                                         "reached (default: the service's setting, for things)")
    llm: LLMSettings | None = None
    mode: Literal["hierarchical", "flat"] = Field(
        "hierarchical", description="how the target is found: down the hierarchy, or every node scored at once "
                                    "(the baseline the benchmark compares)")


def asks_for_a_thing(answer: Answer) -> bool:
    """Whether the goal is a thing (an object, or whatever was asked for by where it stands)
    rather than a named building, place or street: a thing may have moved or be new since the
    graph saw it, and is worth a look around on arrival."""
    return bool((answer.spatial or {}).get("target")) or answer.hits[0].kind in ("object", "cluster")


def answer_json(answer: Answer) -> dict[str, Any]:
    return {
        "query": answer.query, "mode": answer.mode, "backend": answer.backend, "degraded": answer.degraded,
        "reasons": answer.reasons, "calls": answer.calls, "prompt_tokens": answer.prompt_tokens,
        "latency_ms": answer.latency_ms, "hits": [asdict(h) for h in answer.hits],
        "explanation": [asdict(level) for level in answer.levels],
        "summary": answer.summary, "spatial": answer.spatial,
    }


def goal_json(record: GoalRecord) -> dict[str, Any]:
    return {"goal_id": record.goal_id, "instruction": record.instruction, "state": record.state.value,
            "reason": record.reason, "distance_remaining_m": record.distance_remaining_m, "created": record.created,
            "updated": record.updated, "target": record.target}


def create_app(backend: RetrievalBackend) -> FastAPI:
    app = FastAPI(title="CausalNav", version="0.2.0", description="Language goals for a mobile robot.")

    def require_token(request: Request) -> None:
        if backend.token is None:
            return  # no token configured: the service only listens on loopback (checked at start)
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        if scheme.lower() != "bearer" or not secrets.compare_digest(given.strip(), backend.token):
            raise HTTPException(401, "this endpoint needs 'Authorization: Bearer <token>' with the configured "
                                     "retrieval.api_token", headers={"WWW-Authenticate": "Bearer"})

    def checked_text(text: str) -> str:
        text = " ".join(text.split())
        if not text:
            raise HTTPException(422, "the text is empty")
        if len(text) > backend.max_text_chars:
            raise HTTPException(422, f"the text has {len(text)} characters; at most {backend.max_text_chars}")
        return text

    def graph_up() -> None:
        """A 503 with the reason while the graph service is down: its last graph may be stale
        and nothing sent now would be remembered."""
        if (why := backend.graph_down()) is not None:
            raise HTTPException(503, why)

    async def search(text: str, k: int, mode: str, use_location: bool, llm: LLMSettings | None) -> Answer:
        graph_up()
        view, _, _ = backend.graph()
        model = backend.model(llm)
        location = backend.location() if use_location else None
        run: Callable[..., Awaitable[Answer]] = backend.retriever.flat if mode == "flat" else backend.retriever.query
        return await run(view, text, model, k=k, location=location)

    @app.get("/healthz", response_model=HealthReply)
    async def healthz() -> HealthReply:
        return HealthReply(service="retrieval", status="ok", uptime_s=round(backend.uptime(), 3))

    @app.get("/readyz")
    async def readyz() -> JSONResponse:
        view, seq, in_sync = backend.graph()
        down = backend.graph_down()
        ready = in_sync and down is None
        body = {"ready": ready, "graph_seq": seq, "nodes": len(view.nodes), "llm": backend.llm_settings.name}
        if not ready:
            body["reason"] = down or "waiting for the graph service's snapshot"
        return JSONResponse(body, status_code=200 if ready else 503)

    @app.get("/v1/services", response_model=list[ServiceEntry])
    async def services() -> list[ServiceEntry]:
        entries = []
        for key in await backend.alive_keys():
            robot, service = parse_alive(key)
            entries.append(ServiceEntry(robot=robot, service=service))
        return entries

    @app.post("/v1/query")
    async def query(request: QueryRequest) -> dict[str, Any]:
        answer = await search(checked_text(request.text), request.k or backend.default_k, request.mode,
                              request.use_robot_location, request.llm)
        return answer_json(answer)

    @app.post("/v1/goals", status_code=201, dependencies=[Depends(require_token)])
    async def create_goal(request: GoalRequest) -> dict[str, Any]:
        text = checked_text(request.instruction)
        graph_up()
        view, _, _ = backend.graph()
        if not view.roots:
            raise HTTPException(409, "the graph is empty: nothing to go to yet (is the graph service running?)")
        answer = await search(text, max(backend.default_k, 3), request.mode, True, request.llm)
        if not answer.hits:
            raise HTTPException(409, f"nothing in the graph answers {text!r}")
        best = answer.hits[0]
        target = {"node_id": best.node_id, "kind": best.kind, "label": best.label, "x": best.x, "y": best.y,
                  "z": best.z, "lat": best.lat, "lon": best.lon, "score": best.score,
                  "relevance": best.relevance}
        body = answer_json(answer)
        record = backend.goals.create(text, target, body, backend.now())
        record.origin = backend.location()
        record.sent = NavGoal(stamp=backend.now(), goal_id=record.goal_id, instruction=text, target_node=best.node_id,
                              target=Vec3(x=best.x, y=best.y, z=best.z), lat=best.lat, lon=best.lon,
                              tolerance_m=request.tolerance_m or backend.tolerance_m,
                              look_around=(backend.look_around and asks_for_a_thing(answer)
                                           if request.look_around is None else request.look_around),
                              search=[Vec3(x=x, y=y, z=best.z) for x, y in best.search])
        backend.send_goal(record.sent)
        return {**goal_json(record), "alternatives": body["hits"][1:], "explanation": body["explanation"],
                "summary": answer.summary, "spatial": answer.spatial,
                "backend": answer.backend, "degraded": answer.degraded, "reasons": answer.reasons}

    @app.get("/v1/goals/{goal_id}")
    async def get_goal(goal_id: str) -> dict[str, Any]:
        record = backend.goals.get(goal_id)
        if record is None:
            raise HTTPException(404, f"no goal {goal_id!r}")
        return goal_json(record)

    @app.delete("/v1/goals/{goal_id}", dependencies=[Depends(require_token)])
    async def cancel_goal(goal_id: str) -> dict[str, Any]:
        record = backend.goals.cancel(goal_id, backend.now())
        if record is None:
            raise HTTPException(404, f"no goal {goal_id!r}")
        t = record.target
        backend.send_goal(NavGoal(stamp=backend.now(), goal_id=goal_id, instruction=record.instruction,
                                  target_node=t["node_id"], target=Vec3(x=t["x"], y=t["y"], z=t["z"]), cancel=True))
        return goal_json(record)

    @app.get("/v1/graph")
    async def graph(fmt: Literal["json", "geojson"] = Query("json", alias="format")) -> dict[str, Any]:
        snapshot = backend.snapshot()
        return to_json(snapshot) if fmt == "json" else to_geojson(snapshot)

    @app.get("/v1/graph/nodes/{node_id:path}")
    async def graph_node(node_id: str) -> dict[str, Any]:
        view, _, _ = backend.graph()
        node = view.nodes.get(node_id)
        if node is None:
            raise HTTPException(404, f"no node {node_id!r} in the graph")
        snapshot = backend.snapshot()
        edges = [e.model_dump(mode="json") for e in snapshot.edges if node_id in (e.source, e.target)]
        return {"node": node.model_dump(mode="json", exclude={"embedding"}), "edges": edges,
                "parent": view.parent.get(node_id), "children": view.children.get(node_id, [])}

    @app.get("/v1/llm")
    async def get_llm() -> dict[str, Any]:
        return describe(backend.llm_settings)

    @app.put("/v1/llm", dependencies=[Depends(require_token)])
    async def put_llm(settings: LLMSettings) -> dict[str, Any]:
        await backend.set_llm(settings)
        return describe(backend.llm_settings)

    add_web_routes(app, backend)
    return app


def wall_now() -> float:
    return time.time()
