"""The retrieval API from a tool on the same host (the demo, the benchmark): plain urllib,
called off the event loop with `asyncio.to_thread`."""

from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from dataclasses import dataclass
from typing import Any


def get_text(url: str, timeout: float = 2.0) -> str:
    with urllib.request.urlopen(url, timeout=timeout) as reply:  # loopback only
        return reply.read().decode()


def post_json(url: str, body: dict, timeout: float = 10.0) -> dict:
    request = urllib.request.Request(url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"})
    with urllib.request.urlopen(request, timeout=timeout) as reply:  # loopback only
        return json.loads(reply.read().decode())


def delete(url: str, timeout: float = 10.0) -> int:
    """DELETE `url`: the HTTP status of the answer (an error status too, not raised)."""
    request = urllib.request.Request(url, method="DELETE")
    try:
        with urllib.request.urlopen(request, timeout=timeout) as reply:  # loopback only
            return reply.status
    except urllib.error.HTTPError as exc:
        return exc.code


@dataclass
class GoalReply:
    """What POST /v1/goals came to: the goal, or why not and the HTTP status of the last answer
    (None: no answer came at all, the API not listening or too slow)."""

    goal: dict | None
    why: str = ""
    status: int | None = None

    @property
    def answered(self) -> bool:
        """The API answered the goal (made it, or refused it with a reason): not a server
        error, not silence."""
        return self.status is not None and self.status < 500


async def post_goal(http_port: int, body: dict[str, Any], wait_s: float = 30.0,
                    retry: tuple[int, ...] = (409, 503)) -> GoalReply:
    """POST /v1/goals. The statuses in `retry` (409: the replica has no graph yet, or nothing
    answers; 503: the graph service is down) and no answer at all are retried once a second for
    `wait_s`; any other refusal is final."""
    url = f"http://127.0.0.1:{http_port}/v1/goals"
    reply = GoalReply(None, "no answer")
    loop = asyncio.get_running_loop()
    deadline = loop.time() + wait_s
    while True:
        try:
            # a first goal on a fresh graph of a big map may take a few seconds to resolve
            return GoalReply(await asyncio.to_thread(post_json, url, body, 30.0), "", 201)
        except urllib.error.HTTPError as exc:
            reply = GoalReply(None, f"{exc.code} {exc.read().decode(errors='replace')[:200]}", exc.code)
            if exc.code not in retry:
                return reply
        except (urllib.error.URLError, OSError) as exc:  # not listening yet, or no answer in time
            reply = GoalReply(None, str(exc))
        if loop.time() >= deadline:
            return reply
        await asyncio.sleep(1.0)
