"""The control service's settings: `control:` in the YAML file, `CAUSALNAV_CONTROL__…` in the
environment. The core keeps its own config classes; this model gathers them."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from services.control.core import ControllerConfig
from shared.config import ServiceSettings


class ControlOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    rate_hz: float = Field(10.0, gt=0, le=50, description="control cycles per second (of the service's clock); "
                                                           "the solver's step is `controller.mpc.dt`")
    lidar_mount: tuple[float, float, float, float] | None = Field(
        None, description="x, y, z, yaw of the LiDAR on the base; default: sensors/lidar/info")
    controller: ControllerConfig = Field(default_factory=ControllerConfig)


class ControlSettings(ServiceSettings):
    control: ControlOptions = Field(default_factory=ControlOptions)
