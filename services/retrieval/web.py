"""The live web map, served by the retrieval service: the page, its script, and the JSON it
draws from.

    GET /                      the map page (no CDN: everything it needs is served from here)
    GET /static/{file}         its script and style
    GET /v1/map                the offline map's buildings and footpaths (503 while loading)
    GET /v1/live/graph         the graph, compact (objects, clusters, buildings, the ego trail)
    GET /v1/live/state         one frame: robot, movers, plan, trajectory, goal, graph seq
    GET /v1/live?period=0.25   the same frames as server-sent events, `period` s apart

The events are throttled for the browser (at most 10 a second, 4 by default) whatever the bus
carries; the page fetches the graph again only when its seq changed. The streams are bounded
(`ApiLimits`): at most `live_max_clients` at once (429 beyond, with Retry-After); a client that
falls behind loses its oldest frames, at most `live_queue` wait, and the next event it gets says
how many it lost (`event: dropped`); one that takes nothing for `live_idle_s` is cut off, and
every stream ends after `live_max_s` (the page's EventSource reconnects).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, HTTPException, Query
from fastapi.responses import FileResponse, Response

from services.retrieval.core import GraphView
from services.retrieval.goals import GoalBook
from services.retrieval.http_common import ApiLimits, ErrorReply
from services.retrieval.live import LiveState, graph_json

WEB = Path(__file__).with_name("web")
STATIC = {"map.js": "text/javascript", "map.css": "text/css"}


class LiveBackend(Protocol):
    goals: GoalBook
    live: LiveState

    def graph(self) -> tuple[GraphView, int, bool]: ...
    def map_layers(self) -> tuple[dict[str, Any] | None, str | None]: ...  # the layers, or why not yet


class EventStream(Response):
    """Server-sent events of `frame()` every `period` s, with the stream's bounds: a queue of at
    most `queue` frames (the oldest dropped, and the client told), a send that waits no longer
    than `idle_s` (the client stopped reading: the stream is cut off), `max_s` in all and
    `frames` at most. `release` runs once when the stream ends, however it ends."""

    media_type = "text/event-stream"

    def __init__(self, frame: Callable[[], dict[str, Any]], period: float, frames: int | None, queue: int,
                 idle_s: float, max_s: float, release: Callable[[], None]) -> None:
        # as starlette's StreamingResponse: no body, so no Content-Length
        self.status_code = 200
        self.background = None
        self.init_headers({"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
        self.frame, self.period, self.frames = frame, period, frames
        self.queue, self.idle_s, self.max_s, self.release = queue, idle_s, max_s, release

    async def __call__(self, scope: Any, receive: Any, send: Any) -> None:
        waiting: deque[str] = deque(maxlen=self.queue)
        dropped = lost = 0  # since the client was last told; in all
        ready = asyncio.Event()
        gone = asyncio.Event()

        async def produce() -> None:
            nonlocal dropped, lost
            made = 0
            while self.frames is None or made < self.frames:
                if len(waiting) == waiting.maxlen:
                    dropped += 1  # the oldest goes
                    lost += 1
                waiting.append(json.dumps(self.frame(), separators=(",", ":")))
                made += 1
                ready.set()
                await asyncio.sleep(self.period)

        async def listen() -> None:
            while (await receive())["type"] != "http.disconnect":
                pass
            gone.set()

        tasks = [asyncio.ensure_future(produce()), asyncio.ensure_future(listen())]
        deadline = time.monotonic() + self.max_s
        sent = 0
        try:
            await asyncio.wait_for(send({"type": "http.response.start", "status": 200,
                                         "headers": self.raw_headers}), self.idle_s)
            while not gone.is_set() and time.monotonic() < deadline and (self.frames is None or sent + lost < self.frames):
                if not waiting:
                    ready.clear()
                    with contextlib.suppress(TimeoutError):
                        await asyncio.wait_for(ready.wait(), max(0.0, deadline - time.monotonic()))
                    continue
                chunk = ""
                if dropped:
                    chunk, dropped = f"event: dropped\ndata: {json.dumps({'dropped': dropped})}\n\n", 0
                chunk += f"event: state\ndata: {waiting.popleft()}\n\n"
                await asyncio.wait_for(send({"type": "http.response.body", "body": chunk.encode(), "more_body": True}),
                                       self.idle_s)
                sent += 1
            tail = f"event: dropped\ndata: {json.dumps({'dropped': dropped})}\n\n".encode() if dropped else b""
            await asyncio.wait_for(send({"type": "http.response.body", "body": tail, "more_body": False}), self.idle_s)
        except (TimeoutError, OSError):
            return  # the client stopped reading (or went): the connection is dropped
        finally:
            for task in tasks:
                task.cancel()
            self.release()


def add_web_routes(app: FastAPI, backend: LiveBackend, limits: ApiLimits) -> None:
    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(WEB / "index.html", media_type="text/html")

    @app.get("/static/{name}", include_in_schema=False)
    async def static(name: str) -> FileResponse:
        if name not in STATIC:
            raise HTTPException(404, f"no static file {name!r}")
        return FileResponse(WEB / name, media_type=STATIC[name])

    @app.get("/v1/map", response_model=dict[str, Any],
             responses={503: {"description": "the map is not loaded yet"}})
    async def offline_map() -> dict[str, Any]:
        layers, why = backend.map_layers()
        if layers is None:
            raise HTTPException(503, f"the map is not loaded yet: {why}", headers={"Retry-After": "2"})
        return layers

    @app.get("/v1/live/graph", response_model=dict[str, Any])
    async def live_graph() -> dict[str, Any]:
        view, seq, in_sync = backend.graph()
        return {"seq": seq, "in_sync": in_sync, **graph_json(view)}

    def frame() -> dict[str, Any]:
        _, seq, _ = backend.graph()
        return backend.live.snapshot(backend.goals, seq)

    @app.get("/v1/live/state", response_model=dict[str, Any])
    async def live_state() -> dict[str, Any]:
        return frame()

    streams = {"open": 0}

    def release() -> None:
        streams["open"] -= 1

    # the errors are JSON as everywhere else; the stream alone is text/event-stream, each
    # event's data a JSON object
    @app.get("/v1/live", response_model=None,
             responses={200: {"content": {"text/event-stream": {"schema": {"type": "object"}}},
                              "description": "`event: state` frames (as /v1/live/state), and `event: dropped` "
                                             "with how many a slow client lost"},
                        429: {"model": ErrorReply, "description": "as many streams as the service allows are open"}})
    async def live(period: float = Query(0.25, ge=0.1, le=5.0, description="seconds between frames"),
                   frames: int | None = Query(None, ge=1, le=1_000_000,
                                              description="stop after this many (default: never)")) -> EventStream:
        if streams["open"] >= limits.live_max_clients:
            raise HTTPException(429, f"{streams['open']} web map streams are open, the most this service allows "
                                     "(retrieval.live_max_clients): try again later", headers={"Retry-After": "5"})
        streams["open"] += 1
        return EventStream(frame, period, frames, limits.live_queue, limits.live_idle_s, limits.live_max_s, release)
