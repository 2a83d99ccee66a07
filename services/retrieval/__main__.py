"""Shell of the retrieval service: the HTTP API inside the service's event loop."""

from __future__ import annotations

import time

from services.retrieval.api import create_app
from services.retrieval.config import RetrievalSettings
from shared.keys import alive_pattern
from shared.service import ServiceContext, run, serve_http

NAME = "retrieval"


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.retrieval
    app = create_app(
        alive_keys=lambda: ctx.bus.alive(alive_pattern(ctx.keys.robot), timeout=0.5),
        uptime=lambda: time.monotonic() - ctx.started_at,
    )
    await serve_http(ctx, app, options.http_host, options.http_port)


if __name__ == "__main__":
    run(NAME, main, RetrievalSettings)
