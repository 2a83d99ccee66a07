"""The HTTP API (FastAPI; OpenAPI at /docs): goals and queries in words, the graph, the LLM
setting.

    POST   /v1/goals {instruction}          resolve a goal and send it to the planner (token)
    GET    /v1/goals/{id}                    its state, from the planner
    DELETE /v1/goals/{id}                    cancel it (token)
    POST   /v1/query {text, k}               retrieval only
    GET    /v1/graph?format=json|geojson     the Embodied Graph as this service holds it
    GET    /v1/graph/nodes/{id}              one node and its edges
    GET    /v1/llm, PUT /v1/llm {profile}    which of the operator's language models answers (PUT: token)
    GET    /healthz, /readyz, /v1/services
    GET    /, /v1/map, /v1/live...          the live web map (services/retrieval/web.py)

Trust: a request chooses a language model only by the name of a profile the operator
configured (`llm.profiles`), never by URL or by the name of a variable, and naming one needs
the token, as every write does (where a token is configured: the service refuses to listen
beyond loopback without one). Before any route: a Host header other than the loopback names
and `allowed_hosts` is a 400 (DNS rebinding), a body over `max_body_bytes` a 413; CORS only
for the origins configured. Every request is validated by its model, numbers finite: a bad
one is answered 422 with what is wrong; a missing or wrong token 401; an unknown goal or node
404; a goal while the graph is still empty 409. Every operation documents what it returns
(`response_model`, and each error status with its body). The app holds no state of its own:
`RetrievalBackend` (the service shell, or a test) provides the graph, the model, the robot's
position and the bus.
"""

from __future__ import annotations

import json
import re
import secrets
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict
from typing import Any, Literal, Protocol

from fastapi import Depends, FastAPI, HTTPException, Path, Query, Request
from fastapi.exceptions import RequestValidationError
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field, field_validator

from services.retrieval.core import Answer, GraphView, Hit, LevelTrace, Retriever
from services.retrieval.goals import GoalBook, GoalRecord
from services.retrieval.http_common import ApiLimits, ErrorReply
from services.retrieval.live import LiveState
from services.retrieval.web import add_web_routes
from shared.graph_export import to_geojson, to_json
from shared.keys import parse_alive
from shared.llm import LanguageModel
from shared.llm_chat import PROFILE_NAME, LLMProfiles, LLMSettings, describe
from shared.messages import GraphSnapshot, NavGoal, Vec3


class RetrievalBackend(Protocol):
    """What the API needs from the service around it."""

    goals: GoalBook
    retriever: Retriever
    llm: LLMProfiles  # the operator's language models; `llm_settings` is the active one's
    llm_settings: LLMSettings
    token: str | None
    default_k: int
    tolerance_m: float
    look_around: bool
    max_text_chars: int

    def graph(self) -> tuple[GraphView, int, bool]: ...  # the view, its seq, whether in sync
    def graph_down(self) -> str | None: ...  # why the graph service is not there, or None
    def snapshot(self) -> GraphSnapshot: ...
    def model(self, profile: str | None = None) -> LanguageModel: ...  # None: the active profile's
    async def set_llm(self, profile: str) -> None: ...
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


class ReadyReply(BaseModel):
    ready: bool
    graph_seq: int
    nodes: int
    llm: str = Field(description="the active language model")
    reason: str | None = Field(None, description="why not ready")


# spaces as every regex engine the text meets counts them (Python's str.split, the schema's
# ECMA regex a client checks it by, pydantic's Rust regex): written out, not `\s`, whose
# meaning differs between them
SPACES = r"\t\n\v\f\r \x1c-\x1f\x85\u00a0\u1680\u2000-\u200a\u2028\u2029\u202f\u205f\u3000\ufeff"
SOME_TEXT = f"[^{SPACES}]"  # not only spaces
_RUN_OF_SPACES = re.compile(f"[{SPACES}]+")


def _integral(cls: Any, value: Any) -> Any:
    """The request bodies are validated strictly (no "3" for 3, no 1 for true), as their schema
    reads; but JSON has one kind of number, and 22.0 is the integer 22 (as JSON Schema has it)."""
    return int(value) if isinstance(value, float) and value.is_integer() and abs(value) < 2**53 else value

PROFILE = Field(None, pattern=PROFILE_NAME, description="one of the language-model profiles the operator configured "
                                                        "(GET /v1/llm lists them), for this request only; needs the "
                                                        "token where one is configured")


class QueryRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    text: str = Field(..., min_length=1, max_length=10_000, pattern=SOME_TEXT, description="what to look for, in words")
    k: int | None = Field(None, ge=1, le=50)
    mode: Literal["hierarchical", "flat"] = "hierarchical"
    use_robot_location: bool = Field(True, description="rank nearer candidates higher when the robot's position is known")
    llm: str | None = PROFILE

    _k_integral = field_validator("k", mode="before")(_integral)


class GoalRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, strict=True)
    instruction: str = Field(..., min_length=1, max_length=10_000, pattern=SOME_TEXT,
                             description='the goal in words, e.g. "the mailbox by the library"')
    tolerance_m: float | None = Field(None, gt=0, le=1000.0)
    look_around: bool | None = Field(None, description="turn once on the spot on arrival before it counts as "
                                                         "reached (default: the service's setting, for things)")
    llm: str | None = PROFILE
    mode: Literal["hierarchical", "flat"] = Field(
        "hierarchical", description="how the target is found: down the hierarchy, or every node scored at once "
                                    "(the baseline the benchmark compares)")


class LLMChoice(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    profile: str = Field(..., pattern=PROFILE_NAME, description="the configured profile that answers from now on")


class AnswerReply(BaseModel):
    query: str
    mode: str
    backend: str
    degraded: bool = Field(description="a chat model failed and the embedded scorer answered instead")
    reasons: list[str]
    calls: int
    prompt_tokens: int
    latency_ms: float
    hits: list[Hit]  # the core's own records: the document shows what is sent
    explanation: list[LevelTrace]
    summary: str
    spatial: dict[str, Any] | None


class TargetReply(BaseModel):
    node_id: str
    kind: str
    label: str
    x: float
    y: float
    z: float
    lat: float | None
    lon: float | None
    score: float
    relevance: float


class GoalReply(BaseModel):
    goal_id: str
    instruction: str
    state: str
    reason: str
    distance_remaining_m: float | None
    created: float
    updated: float
    target: TargetReply


class GoalCreated(GoalReply):
    alternatives: list[Hit]
    explanation: list[LevelTrace]
    summary: str
    spatial: dict[str, Any] | None
    backend: str
    degraded: bool
    reasons: list[str]


class NodeReply(BaseModel):
    node: dict[str, Any]
    edges: list[dict[str, Any]]
    parent: str | None
    children: list[str]


class LLMProfileReply(BaseModel):
    profile: str
    backend: str
    name: str
    model: str | None
    base_url: str | None
    api_key_env: str | None
    api_key_set: bool
    api_key_required: bool
    timeout_s: float
    max_candidates: int
    temperature: float


class LLMReply(BaseModel):
    active: str
    profile: LLMProfileReply = Field(description="the active one")
    profiles: list[LLMProfileReply]


# what every operation may answer besides its success (documented, so that a client, and the
# fuzzer, can hold the API to it)
COMMON = {400: {"model": ErrorReply, "description": "a Host header this API does not answer to"},
          413: {"model": ErrorReply, "description": "the body is over the size limit"},
          422: {"model": ErrorReply, "description": "the request does not fit its schema"}}
WRITE = {401: {"model": ErrorReply, "description": "no token, or the wrong one"}}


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


def create_app(backend: RetrievalBackend, limits: ApiLimits | None = None) -> FastAPI:
    limits = limits or ApiLimits()
    app = FastAPI(title="CausalNav", version="0.3.0", description="Language goals for a mobile robot.",
                  responses=COMMON)
    # outermost first: the Host is checked before anything reads the body
    add_guards(app, limits)

    @app.exception_handler(RequestValidationError)
    async def invalid(request: Request, exc: RequestValidationError) -> JSONResponse:
        # where and what, not the value sent: it may be anything (Infinity, megabytes of text)
        # and FastAPI's default echo of it fails on a number JSON cannot write
        return JSONResponse({"detail": [{"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": str(e.get("type", ""))}
                                        for e in exc.errors()]}, status_code=422)

    def require_token(request: Request) -> None:
        if backend.token is None:
            return  # no token configured: the service only listens on loopback (checked at start)
        header = request.headers.get("authorization", "")
        scheme, _, given = header.partition(" ")
        if scheme.lower() != "bearer" or not secrets.compare_digest(given.strip().encode(), backend.token.encode()):
            raise HTTPException(401, "this endpoint needs 'Authorization: Bearer <token>' with the configured "
                                     "retrieval.api_token", headers={"WWW-Authenticate": "Bearer"})

    def checked_text(text: str) -> str:
        if len(text) > backend.max_text_chars:  # as sent: the document's maxLength says so
            raise HTTPException(422, f"the text has {len(text)} characters; at most {backend.max_text_chars}")
        text = _RUN_OF_SPACES.sub(" ", text).strip(" ")
        if not text:
            raise HTTPException(422, "the text is empty")
        return text

    def checked_profile(request: Request, name: str | None) -> str | None:
        """A profile a request names: one the operator configured, and the token with it (the
        choice of a model, and of who pays for it, is the operator's)."""
        if name is None:
            return None
        require_token(request)
        try:
            backend.llm.get(name)
        except KeyError as exc:
            raise HTTPException(422, exc.args[0]) from None
        return name

    def graph_up() -> None:
        """A 503 with the reason while the graph service is down: its last graph may be stale
        and nothing sent now would be remembered."""
        if (why := backend.graph_down()) is not None:
            raise HTTPException(503, why)

    async def search(text: str, k: int, mode: str, use_location: bool, profile: str | None) -> Answer:
        graph_up()
        view, _, _ = backend.graph()
        model = backend.model(profile)
        location = backend.location() if use_location else None
        run: Callable[..., Awaitable[Answer]] = backend.retriever.flat if mode == "flat" else backend.retriever.query
        return await run(view, text, model, k=k, location=location)

    @app.get("/healthz", response_model=HealthReply)
    async def healthz() -> HealthReply:
        return HealthReply(service="retrieval", status="ok", uptime_s=round(backend.uptime(), 3))

    @app.get("/readyz", response_model=ReadyReply, responses={503: {"model": ReadyReply, "description": "not ready"}})
    async def readyz() -> JSONResponse:
        view, seq, in_sync = backend.graph()
        down = backend.graph_down()
        ready = in_sync and down is None
        body = ReadyReply(ready=ready, graph_seq=seq, nodes=len(view.nodes), llm=backend.llm_settings.name,
                          reason=None if ready else (down or "waiting for the graph service's snapshot"))
        return JSONResponse(body.model_dump(), status_code=200 if ready else 503)

    @app.get("/v1/services", response_model=list[ServiceEntry])
    async def services() -> list[ServiceEntry]:
        entries = []
        for key in await backend.alive_keys():
            robot, service = parse_alive(key)
            entries.append(ServiceEntry(robot=robot, service=service))
        return entries

    @app.post("/v1/query", response_model=AnswerReply,
              responses={**WRITE, 503: {"model": ErrorReply, "description": "the graph service is down"}})
    async def query(request: QueryRequest, http: Request) -> dict[str, Any]:
        profile = checked_profile(http, request.llm)
        answer = await search(checked_text(request.text), request.k or backend.default_k, request.mode,
                              request.use_robot_location, profile)
        return answer_json(answer)

    @app.post("/v1/goals", status_code=201, response_model=GoalCreated, dependencies=[Depends(require_token)],
              responses={**WRITE, 409: {"model": ErrorReply, "description": "nothing in the graph answers the goal"},
                         503: {"model": ErrorReply, "description": "the graph service is down"}})
    async def create_goal(request: GoalRequest, http: Request) -> dict[str, Any]:
        text = checked_text(request.instruction)
        profile = checked_profile(http, request.llm)
        graph_up()
        view, _, _ = backend.graph()
        if not view.roots:
            raise HTTPException(409, "the graph is empty: nothing to go to yet (is the graph service running?)")
        answer = await search(text, max(backend.default_k, 3), request.mode, True, profile)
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

    @app.get("/v1/goals/{goal_id}", response_model=GoalReply,
             responses={404: {"model": ErrorReply, "description": "no such goal"}})
    async def get_goal(goal_id: str = Path(..., max_length=100)) -> dict[str, Any]:
        record = backend.goals.get(goal_id)
        if record is None:
            raise HTTPException(404, f"no goal {goal_id!r}")
        return goal_json(record)

    @app.delete("/v1/goals/{goal_id}", response_model=GoalReply, dependencies=[Depends(require_token)],
                responses={**WRITE, 404: {"model": ErrorReply, "description": "no such goal"}})
    async def cancel_goal(goal_id: str = Path(..., max_length=100)) -> dict[str, Any]:
        record = backend.goals.cancel(goal_id, backend.now())
        if record is None:
            raise HTTPException(404, f"no goal {goal_id!r}")
        t = record.target
        backend.send_goal(NavGoal(stamp=backend.now(), goal_id=goal_id, instruction=record.instruction,
                                  target_node=t["node_id"], target=Vec3(x=t["x"], y=t["y"], z=t["z"]), cancel=True))
        return goal_json(record)

    @app.get("/v1/graph", response_model=dict[str, Any])
    async def graph(fmt: Literal["json", "geojson"] = Query("json", alias="format")) -> dict[str, Any]:
        snapshot = backend.snapshot()
        return to_json(snapshot) if fmt == "json" else to_geojson(snapshot)

    @app.get("/v1/graph/nodes/{node_id:path}", response_model=NodeReply,
             responses={404: {"model": ErrorReply, "description": "no such node"}})
    async def graph_node(node_id: str = Path(..., max_length=500)) -> dict[str, Any]:
        view, _, _ = backend.graph()
        node = view.nodes.get(node_id)
        if node is None:
            raise HTTPException(404, f"no node {node_id!r} in the graph")
        snapshot = backend.snapshot()
        edges = [e.model_dump(mode="json") for e in snapshot.edges if node_id in (e.source, e.target)]
        return {"node": node.model_dump(mode="json", exclude={"embedding"}), "edges": edges,
                "parent": view.parent.get(node_id), "children": view.children.get(node_id, [])}

    def llm_reply() -> LLMReply:
        described = [LLMProfileReply(profile=name, **describe(settings))
                     for name, settings in sorted(backend.llm.profiles.items())]
        active = next(d for d in described if d.profile == backend.llm.active)
        return LLMReply(active=backend.llm.active, profile=active, profiles=described)

    @app.get("/v1/llm", response_model=LLMReply)
    async def get_llm() -> LLMReply:
        return llm_reply()

    @app.put("/v1/llm", response_model=LLMReply, dependencies=[Depends(require_token)], responses=WRITE)
    async def put_llm(choice: LLMChoice) -> LLMReply:
        try:
            await backend.set_llm(choice.profile)
        except KeyError as exc:
            raise HTTPException(422, exc.args[0]) from None
        return llm_reply()

    add_web_routes(app, backend, limits)

    def document() -> dict[str, Any]:
        """The OpenAPI document as this service answers: the profiles a request may name are
        the ones configured, and texts are as long as `max_text_chars` allows."""
        if app.openapi_schema is None:
            schema = FastAPI.openapi(app)
            models = schema.get("components", {}).get("schemas", {})
            names = sorted(backend.llm.profiles)
            for model, field in (("QueryRequest", "llm"), ("GoalRequest", "llm"), ("LLMChoice", "profile")):
                prop = models.get(model, {}).get("properties", {}).get(field)
                for branch in prop.get("anyOf", [prop]) if prop else []:
                    if branch.get("type") == "string":
                        branch.pop("pattern", None)
                        branch["enum"] = names
            for model, field in (("QueryRequest", "text"), ("GoalRequest", "instruction")):
                if (prop := models.get(model, {}).get("properties", {}).get(field)) is not None:
                    prop["maxLength"] = backend.max_text_chars
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = document  # type: ignore[method-assign]
    return app


def add_guards(app: FastAPI, limits: ApiLimits) -> None:
    """The checks every request passes before a route sees it: the Host header (DNS
    rebinding), the body's size; CORS only for the origins the operator named."""
    if limits.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(limits.cors_origins),
                           allow_methods=["GET", "POST", "PUT", "DELETE"], allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(BodyLimit, max_bytes=limits.max_body_bytes)
    app.add_middleware(HostAllowList, hosts=(*LOOPBACK_NAMES, *limits.allowed_hosts))


LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")


def host_name(header: str) -> str:
    """The host of a Host header, lower case, without its port ("[::1]:8080" → "[::1]")."""
    header = header.strip().lower()
    if header.startswith("["):
        return header[: header.find("]") + 1] if "]" in header else header
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header


async def _refuse(send: Callable[..., Awaitable[None]], status: int, detail: str) -> None:
    body = json.dumps({"detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode())]})
    await send({"type": "http.response.body", "body": body})


class HostAllowList:
    """An ASGI guard: a request whose Host header names another host gets a 400 with the reason.
    A page on another origin can make a browser on this machine call a loopback API through a
    name it controls (DNS rebinding); its Host header still names that name."""

    def __init__(self, app: Any, hosts: tuple[str, ...]) -> None:
        self.app = app
        self.hosts = frozenset(h.lower() for h in hosts)

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] == "http":
            header = next((v.decode("latin-1") for k, v in scope.get("headers", []) if k == b"host"), "")
            if host_name(header) not in self.hosts:
                await _refuse(send, 400, f"this API does not answer to the host {header[:100]!r} (retrieval.allowed_hosts)")
                return
        await self.app(scope, receive, send)


class BodyLimit:
    """An ASGI guard: a body over `max_bytes` gets a 413 before any route reads it (by its
    Content-Length, or counted as it arrives when there is none)."""

    def __init__(self, app: Any, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: dict, receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = next((v for k, v in scope.get("headers", []) if k == b"content-length"), None)
        too_big = f"the body is over {self.max_bytes} bytes (retrieval.max_body_bytes)"
        if length is not None and (not length.isdigit() or int(length) > self.max_bytes):
            await _refuse(send, 413 if length.isdigit() else 400, too_big if length.isdigit() else "a bad Content-Length")
            return
        # read the body now, bounded, then hand it to the app as if it came in one piece
        chunks, size = [], 0
        while True:
            message = await receive()
            if message["type"] != "http.request":
                break
            size += len(message.get("body", b""))
            if size > self.max_bytes:
                await _refuse(send, 413, too_big)
                return
            chunks.append(message.get("body", b""))
            if not message.get("more_body", False):
                break
        replayed = False

        async def replay() -> dict:
            nonlocal replayed
            if not replayed:
                replayed = True
                return {"type": "http.request", "body": b"".join(chunks), "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


def wall_now() -> float:
    return time.time()
