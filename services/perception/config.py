"""The perception service's settings: `perception:` in the YAML file, `CAUSALNAV_PERCEPTION__…`
in the environment. Each core keeps its own config class; this model gathers them."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from services.perception.clustering import ClusteringConfig
from services.perception.detectors import DetectorSettings
from services.perception.ego import EgoConfig
from services.perception.image_tracking import ImageTrackerConfig
from services.perception.lidar_odometry import LidarOdometryConfig
from services.perception.objects import LocalizerConfig
from services.perception.tracking import TrackerConfig
from shared.config import ServiceSettings


class PerceptionOptions(BaseModel):
    """Everything perception can be told; `perception:` in the YAML file."""

    model_config = ConfigDict(extra="forbid")

    detector: DetectorSettings = Field(default_factory=DetectorSettings)
    map_origin: tuple[float, float] | None = Field(
        None, description="lat, lon of the map frame's origin; default: from the map/info key")
    lidar_mount: tuple[float, float, float, float] | None = Field(
        None, description="x, y, z, yaw of the LiDAR on the base; default: from the sensors/lidar/info key")
    lidar_odometry: bool = Field(True, description="fuse kiss-icp LiDAR odometry into the ego estimate")
    odometry_every: int = Field(
        2, ge=1, description="register every n-th sweep with kiss-icp: at walking speed every second one (5 Hz) "
                             "halves its CPU (205 -> 103 ms a simulated second) for 0.20 % drift instead of 0.08 %")
    odometry_late: bool = Field(
        True, description="fuse each kiss-icp increment when the next sweep comes, so a sweep's ego estimate "
                          "and tracks go out without waiting for the registration; false: wait for it")
    odometry_runner: Literal["inline", "thread", "process"] = Field(
        "process", description="where kiss-icp runs: a child process runs it beside the mover pipeline (same result, less latency)")
    odometry_niceness: int = Field(
        0, ge=0, le=19, description="added to the kiss-icp child process's niceness: its increment is fused at the "
                                    "next sweep, so it can let this sweep's tracking go first")
    keep_up: bool = Field(
        True, description="when behind, take the newest sweep and camera frame, counting the stale ones dropped "
                          "(real time); false: every message in order (lockstep runs)")
    max_sync_s: float = Field(0.06, gt=0, description="a camera frame pairs with a sweep this close in time")
    max_pending_frames: int = Field(3, ge=0)
    label_movers_within_m: float = Field(0.7, ge=0, description="an object this close to a mover names it")
    ego: EgoConfig = Field(default_factory=EgoConfig)
    odometry: LidarOdometryConfig = Field(default_factory=LidarOdometryConfig)
    clustering: ClusteringConfig = Field(default_factory=ClusteringConfig)
    movers: TrackerConfig = Field(default_factory=TrackerConfig)
    image_tracking: ImageTrackerConfig = Field(default_factory=ImageTrackerConfig)
    localizer: LocalizerConfig = Field(default_factory=LocalizerConfig)


class PerceptionSettings(ServiceSettings):
    perception: PerceptionOptions = Field(default_factory=PerceptionOptions)
