"""The HTTP API (FastAPI; OpenAPI at /docs). Goals and queries arrive with their own issue;
for now: health and the list of live services."""

from __future__ import annotations

from collections.abc import Awaitable, Callable

from fastapi import FastAPI
from pydantic import BaseModel

from shared.keys import parse_alive


class ServiceEntry(BaseModel):
    robot: str
    service: str


class HealthReply(BaseModel):
    service: str
    status: str
    uptime_s: float


def create_app(alive_keys: Callable[[], Awaitable[list[str]]], uptime: Callable[[], float]) -> FastAPI:
    app = FastAPI(title="CausalNav", version="0.1.0", description="Language goals for a mobile robot.")

    @app.get("/healthz", response_model=HealthReply)
    async def healthz() -> HealthReply:
        return HealthReply(service="retrieval", status="ok", uptime_s=round(uptime(), 3))

    @app.get("/v1/services", response_model=list[ServiceEntry])
    async def services() -> list[ServiceEntry]:
        entries = []
        for key in await alive_keys():
            robot, service = parse_alive(key)
            entries.append(ServiceEntry(robot=robot, service=service))
        return entries

    return app
