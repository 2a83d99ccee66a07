"""The retrieval service's settings: `retrieval:` in the YAML file, `CAUSALNAV_RETRIEVAL__…` in
the environment."""

from __future__ import annotations

import re
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, SecretStr, field_validator

from services.retrieval.core import RetrievalConfig
from shared.config import ServiceSettings
from shared.llm_chat import LLMProfiles

MIN_TOKEN_CHARS = 16
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]", "::1")


class RetrievalOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    map: Path | None = Field(None, description="the map the web map draws: only an override of the top-level "
                                               "`map` (the one setting every service reads), which must name the same file")
    map_origin: tuple[float, float] | None = Field(
        None, description="lat, lon of the map frame's origin; default: from the map/info key")
    # Loopback by default; a container, or a robot that serves other machines, listens on all
    # interfaces (compose sets that for its container).
    http_host: str = "127.0.0.1"
    http_port: int = Field(8080, ge=0, le=65535)
    api_token: SecretStr | None = Field(
        None, description=f"bearer token every write (goals, cancel, the LLM profile) requires, at least "
                          f"{MIN_TOKEN_CHARS} characters; without one they are open, which is only allowed while the "
                          "API listens on loopback")
    allowed_hosts: list[str] = Field(
        default_factory=list, description="Host header names the API answers besides 127.0.0.1, localhost and [::1] "
                                          "(a web page elsewhere must not reach a loopback API by DNS rebinding): "
                                          "the robot's name or address when it serves other machines")
    cors_origins: list[str] = Field(default_factory=list, description="origins a browser may call the API from "
                                                                        "(CORS); none by default")
    max_body_bytes: int = Field(64 * 1024, ge=1024, le=16 * 1024 * 1024, description="larger request bodies: 413")
    live_max_clients: int = Field(8, ge=1, le=1000, description="web map streams (/v1/live) at once; more: 429")
    live_queue: int = Field(8, ge=1, le=1000, description="frames a slow stream client may fall behind; older ones "
                                                          "are dropped, and it is told how many")
    live_idle_s: float = Field(30.0, gt=0, le=3600, description="a stream whose client has taken no frame this long "
                                                                 "is closed")
    live_max_s: float = Field(3600.0, gt=0, description="a stream is closed after this long (the page reconnects)")
    search: RetrievalConfig = Field(default_factory=RetrievalConfig)
    default_k: int = Field(3, ge=1, le=50, description="answers per query unless the request asks for more")
    goal_tolerance_m: float = Field(2.0, gt=0, description="how close the robot must come to a goal")
    look_around: bool = Field(True, description="a goal at a thing (an object, or what was asked for by where it "
                                                "stands): on arrival the robot turns once on the spot, and a better "
                                                "match it sees meanwhile takes over (a goal can say otherwise)")
    max_text_chars: int = Field(500, ge=1, description="longer goals and queries are refused (422)")
    reground_s: float = Field(5.0, ge=0, description="an active goal is asked again this often (service clock) "
                                                     "when the graph has changed, and follows a clearly better "
                                                     "target (0: never)")
    reground_margin: float = Field(0.05, ge=0, description="how much better the new target must score")

    @field_validator("api_token")
    @classmethod
    def _strong_token(cls, token: SecretStr | None) -> SecretStr | None:
        if token is None:
            return None
        value = token.get_secret_value()
        if not value.strip():
            raise ValueError("retrieval.api_token is blank: set a token of at least "
                             f"{MIN_TOKEN_CHARS} characters, or none (loopback only)")
        if len(value) < MIN_TOKEN_CHARS or value != value.strip():
            raise ValueError(f"retrieval.api_token has {len(value)} characters: at least {MIN_TOKEN_CHARS}, "
                             "no spaces round it (e.g. python -c 'import secrets; print(secrets.token_urlsafe(24))')")
        return token

    @field_validator("allowed_hosts")
    @classmethod
    def _plain_hosts(cls, hosts: list[str]) -> list[str]:
        for host in hosts:
            if not re.fullmatch(r"[A-Za-z0-9.-]+|\[[0-9A-Fa-f:.]+\]", host):
                raise ValueError(f"retrieval.allowed_hosts: {host!r} is not a host name or address (no port, no "
                                 "scheme, no wildcard; an IPv6 address in brackets)")
        return [h.lower() for h in hosts]


class RetrievalSettings(ServiceSettings):
    retrieval: RetrievalOptions = Field(default_factory=RetrievalOptions)
    # the operator's language models, by name: this service and the graph read the same section
    llm: LLMProfiles = Field(default_factory=LLMProfiles)
