"""What the API's routes and the web map's share: the body of an error, and the bounds the
operator sets on what a caller may do (`RetrievalOptions` fills them in the service)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, Field


class ErrorReply(BaseModel):
    detail: Any = Field(description="what was wrong: a sentence, or (422) the fields that failed and why")


@dataclass(frozen=True)
class ApiLimits:
    """What the API lets a caller do (`RetrievalOptions` fills it in the service)."""

    max_body_bytes: int = 64 * 1024
    allowed_hosts: tuple[str, ...] = ()  # besides the loopback names
    cors_origins: tuple[str, ...] = ()
    live_max_clients: int = 8
    live_queue: int = 8
    live_idle_s: float = 30.0
    live_max_s: float = 3600.0
