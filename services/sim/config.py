from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from shared.config import ServiceSettings


class SimOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    dt: float = Field(0.05, gt=0, description="simulation step, seconds")
    real_time_factor: float = Field(1.0, gt=0, description="simulated seconds per wall second")


class SimSettings(ServiceSettings):
    sim: SimOptions = Field(default_factory=SimOptions)
