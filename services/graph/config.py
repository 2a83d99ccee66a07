"""The graph service's settings: `graph:` in the YAML file, `CAUSALNAV_GRAPH__…` in the
environment. Each core keeps its own config class; this model gathers them."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from services.graph.association import AssociationConfig
from services.graph.corridor import CorridorConfig, VelocityConfig
from services.graph.ego_trail import EgoTrailConfig
from services.graph.hierarchy import HierarchyConfig
from services.graph.map_layer import MapLayerConfig
from services.graph.temporal_window import TemporalWindowConfig
from shared.config import ServiceSettings
from shared.llm_chat import LLMProfiles


class GraphCoreConfig(BaseModel):
    """What the pure core (`core.EmbodiedGraph`) is told."""

    model_config = ConfigDict(extra="forbid")

    dynamic_filter: Literal["corridor", "velocity", "none"] = Field(
        "corridor", description="what keeps movers out: the spatial-temporal corridor (eq. 6-7), the plain velocity "
                                "threshold (the baseline), or nothing")
    same_kind_similarity: float = Field(
        0.55, ge=0, le=1, description="a node is of a mover's kind when their labels' embeddings are this alike")
    min_points: int = Field(3, ge=0, description="observations backed by fewer LiDAR points are ignored")
    min_score: float = Field(0.0, ge=0, le=1, description="observations scored lower are ignored")
    max_range_m: float = Field(
        25.0, gt=0, description="observations farther than this from the robot are ignored: their LiDAR support is "
                                "thin and the mover tracker does not reach them, so nothing could keep a far car out")
    ego_match_s: float = Field(0.25, gt=0, description="a camera frame takes the ego state this close in time")
    temporal_window: bool = Field(True, description="remove objects that should have been seen and were not")
    undo_removal_s: float = Field(
        120.0, ge=0, description="an object seen again where the temporal window removed one of its kind this "
                                 "recently was removed by mistake: that node comes back as it was (0: never)")
    association: AssociationConfig = Field(default_factory=AssociationConfig)
    corridor: CorridorConfig = Field(default_factory=CorridorConfig)
    velocity: VelocityConfig = Field(default_factory=VelocityConfig)
    window: TemporalWindowConfig = Field(default_factory=TemporalWindowConfig)
    ego_trail: EgoTrailConfig = Field(default_factory=EgoTrailConfig)
    hierarchy: HierarchyConfig = Field(default_factory=HierarchyConfig)
    map_layer: MapLayerConfig = Field(default_factory=MapLayerConfig)


class GraphOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    map: Path | None = Field(None, description="the map the buildings, streets and places come from: only an override of the "
                                               "top-level `map` (the one setting every service reads), which must name the same file")
    map_origin: tuple[float, float] | None = Field(
        None, description="lat, lon of the map frame's origin; default: from the map/info key")
    lidar_mount: tuple[float, float, float, float] | None = Field(
        None, description="x, y, z, yaw of the LiDAR on the base (the camera hangs off it); default: from sensors/lidar/info")
    store: Path | None = Field(None, description="the SQLite file the graph lives in; default var/<robot>/graph.sqlite")
    persist: bool = Field(True, description="false: keep the graph in memory only (it is lost on restart)")
    keep_deltas: int = Field(100_000, ge=1, description="applied deltas kept in the store's log")
    cycle_s: float = Field(1.0, gt=0, description="how often (wall or simulated seconds) the graph publishes a delta")
    online_updates: bool = Field(True, description="false: the graph stays as the store had it (nothing seen is "
                                                   "added, moved or removed): the benchmark's frozen-map baseline")
    core: GraphCoreConfig = Field(default_factory=GraphCoreConfig)


class GraphSettings(ServiceSettings):
    graph: GraphOptions = Field(default_factory=GraphOptions)
    # the operator's language models, by name (the cluster summaries): retrieval reads the same section
    llm: LLMProfiles = Field(default_factory=LLMProfiles)
