from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from shared.config import ServiceSettings


class RetrievalOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    # Loopback by default; a container, or a robot that serves other machines, listens on all
    # interfaces (compose sets that for its container).
    http_host: str = "127.0.0.1"
    http_port: int = Field(8080, ge=0, le=65535)


class RetrievalSettings(ServiceSettings):
    retrieval: RetrievalOptions = Field(default_factory=RetrievalOptions)
