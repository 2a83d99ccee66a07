"""The retrieval service's settings: `retrieval:` in the YAML file, `CAUSALNAV_RETRIEVAL__…` in
the environment."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, SecretStr

from services.retrieval.core import RetrievalConfig
from shared.config import ServiceSettings
from shared.llm_chat import LLMSettings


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
        None, description="bearer token the mutating endpoints (goals, the LLM setting) require; without one they "
                          "are open, which is only allowed while the API listens on loopback")
    llm: LLMSettings = Field(default_factory=LLMSettings)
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


class RetrievalSettings(ServiceSettings):
    retrieval: RetrievalOptions = Field(default_factory=RetrievalOptions)
