"""The planner service's settings: `planner:` in the YAML file, `CAUSALNAV_PLANNER__…` in the
environment. The core keeps its own config classes; this model gathers them."""

from __future__ import annotations

from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field

from services.planner.core import NavigatorConfig
from shared.config import ServiceSettings


class PlannerOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    map: Path | None = Field(None, description="the map whose footpaths the routes follow: only an override of the "
                                               "top-level `map` (the one setting every service reads), which must name the same file")
    map_origin: tuple[float, float] | None = Field(None, description="lat, lon of the map frame; default: map/info")
    lidar_mount: tuple[float, float, float, float] | None = Field(
        None, description="x, y, z, yaw of the LiDAR on the base; default: sensors/lidar/info")
    rate_hz: float = Field(10.0, gt=0, description="planning cycles per second (of the service's clock)")
    navigator: NavigatorConfig = Field(default_factory=NavigatorConfig)


class PlannerSettings(ServiceSettings):
    planner: PlannerOptions = Field(default_factory=PlannerOptions)
