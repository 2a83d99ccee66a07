"""The retrieval API from a tool on the same host (the demo, the benchmark): plain urllib,
called off the event loop with `asyncio.to_thread`."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from typing import Any


def get_text(url: str, timeout: float = 2.0) -> str:
    with urllib.request.urlopen(url, timeout=timeout) as reply:  # loopback only
        return reply.read().decode()


def post_json(url: str, body: dict, timeout: float = 10.0) -> dict:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=timeout) as reply:  # loopback only
        return json.loads(reply.read().decode())


async def post_goal(http_port: int, body: dict[str, Any], wait_s: float = 30.0) -> tuple[dict | None, str]:
    """POST /v1/goals: (the goal, "") or (None, why not). A 409 (the replica has no graph yet,
    or nothing answers) and a 503 (the graph service is down) are retried once a second for
    `wait_s`; any other refusal is final."""
    url = f"http://127.0.0.1:{http_port}/v1/goals"
    why = "no answer"
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait_s
    while True:
        try:
            # a first goal on a fresh graph of a big map may take a few seconds to resolve
            return await asyncio.to_thread(post_json, url, body, 30.0), ""
        except urllib.error.HTTPError as exc:
            why = f"{exc.code} {exc.read().decode(errors='replace')[:200]}"
            if exc.code not in (409, 503):
                return None, why
        except (urllib.error.URLError, OSError) as exc:  # not listening yet
            why = str(exc)
        if loop.time() >= deadline:
            return None, why
        await asyncio.sleep(1.0)
