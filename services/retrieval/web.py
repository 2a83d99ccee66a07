"""The live web map, served by the retrieval service: the page, its script, and the JSON it
draws from.

    GET /                      the map page (no CDN: everything it needs is served from here)
    GET /static/{file}         its script and style
    GET /v1/map                the offline map's buildings and footpaths (503 while loading)
    GET /v1/live/graph         the graph, compact (objects, clusters, buildings, the ego trail)
    GET /v1/live/state         one frame: robot, movers, plan, trajectory, goal, graph seq
    GET /v1/live?period=0.25   the same frames as server-sent events, `period` s apart

The events are throttled for the browser (at most 10 a second, 4 by default) whatever the bus
carries; the page fetches the graph again only when its seq changed.
"""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, HTTPException, Query, Request
from fastapi.responses import FileResponse, StreamingResponse

from services.retrieval.core import GraphView
from services.retrieval.goals import GoalBook
from services.retrieval.live import LiveState, graph_json

WEB = Path(__file__).with_name("web")
STATIC = {"map.js": "text/javascript", "map.css": "text/css"}


class LiveBackend(Protocol):
    goals: GoalBook
    live: LiveState

    def graph(self) -> tuple[GraphView, int, bool]: ...
    def map_layers(self) -> tuple[dict[str, Any] | None, str | None]: ...  # the layers, or why not yet


def add_web_routes(app: FastAPI, backend: LiveBackend) -> None:
    @app.get("/", include_in_schema=False)
    async def page() -> FileResponse:
        return FileResponse(WEB / "index.html", media_type="text/html")

    @app.get("/static/{name}", include_in_schema=False)
    async def static(name: str) -> FileResponse:
        if name not in STATIC:
            raise HTTPException(404, f"no static file {name!r}")
        return FileResponse(WEB / name, media_type=STATIC[name])

    @app.get("/v1/map")
    async def offline_map() -> dict[str, Any]:
        layers, why = backend.map_layers()
        if layers is None:
            raise HTTPException(503, f"the map is not loaded yet: {why}", headers={"Retry-After": "2"})
        return layers

    @app.get("/v1/live/graph")
    async def live_graph() -> dict[str, Any]:
        view, seq, in_sync = backend.graph()
        return {"seq": seq, "in_sync": in_sync, **graph_json(view)}

    def frame() -> dict[str, Any]:
        _, seq, _ = backend.graph()
        return backend.live.snapshot(backend.goals, seq)

    @app.get("/v1/live/state")
    async def live_state() -> dict[str, Any]:
        return frame()

    @app.get("/v1/live")
    async def live(request: Request,
                   period: float = Query(0.25, ge=0.1, le=5.0, description="seconds between frames"),
                   frames: int | None = Query(None, ge=1, description="stop after this many (default: never)")) -> StreamingResponse:
        async def events():
            sent = 0
            while frames is None or sent < frames:
                if await request.is_disconnected():
                    return
                yield f"event: state\ndata: {json.dumps(frame(), separators=(',', ':'))}\n\n"
                sent += 1
                await asyncio.sleep(period)

        return StreamingResponse(events(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
