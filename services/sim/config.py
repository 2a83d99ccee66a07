from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from services.sim.exploration import ExploreArea
from shared.config import ServiceSettings

# the task generator's default area (150 m round the map's origin) and a margin: what the robot
# explores when nothing else is said
DEFAULT_EXPLORE_AREA = ExploreArea(radius_m=170.0)


class SimOptions(BaseModel):
    model_config = ConfigDict(extra="forbid")

    map: Path | None = Field(None, description="the world's map: only an override of the "
                                               "top-level `map` (the one setting every service reads), which must name the same file")
    tasks: Path | None = Field(None, description="task file (JSON/YAML); without one the robot just drives")
    seed: int = 0
    world_seed: int | None = Field(None, description="the world's own seed (its synthetic objects, its days of "
                                                     "change); default: seed. Trials of a benchmark vary seed, "
                                                     "not the world")
    day: int = Field(0, ge=0, description="long-term change: day n of the world (0 = as mapped)")
    new_objects_per_100m: float = Field(0.05, ge=0, description="long-term change: objects that appear by day 1, "
                                                                "per 100 m of path (a tenth are also moved, a tenth "
                                                                "taken away)")
    first_task: int = Field(0, ge=0, description="with tasks: start at this one (those before it ran in an earlier "
                                                  "run: a benchmark resumed); each episode keeps its index and so "
                                                  "its seeds")
    lockstep: bool = Field(False, description="advance tick t only after control/cmd for t (or a timeout)")
    lockstep_on: list[Literal["control", "perception", "planner"]] = Field(
        ["control", "perception", "planner"],
        description="lockstep: what a tick waits for: control's command for it, perception's tracks of the last "
                    "sweep (so the robot acts on a fresh estimate however slow perception is) and, while a goal is "
                    "under way, the planner's status of the tick (so its trajectory is never stale for the "
                    "controller however long a cycle takes); while exploring, only perception")
    lockstep_wait_for: list[str] = Field(
        ["perception", "graph", "planner", "control", "retrieval"],
        description="lockstep: the first tick waits until these services report ready (what is sensed before "
                    "a service is up is lost to it)")
    ready_timeout_s: float = Field(120.0, gt=0, description="lockstep: wall seconds to wait for them, then go on")
    lockstep_max_rtf: float | None = Field(
        None, gt=0, description="lockstep: at most this many simulated seconds per wall second (1: the robot's own "
                                "pace), and each step only once the stack has answered the last sweep. Flat out "
                                "(None) the next step's ray cast runs beside the stack's loop and every core is busy; "
                                "paced, the loop's latency is the one the stack has on a robot")
    explore: Literal["off", "first", "only"] = Field(
        "off", description="the autopilot first drives the exploration route, so that perception and the graph "
                           "map the area, then runs the tasks ('first') or stops ('only')")
    explore_route: Literal["coverage", "past_targets"] = Field(
        "coverage", description="coverage: over the walking network of `explore_area`, knowing nothing of the tasks "
                                "(every edge within `explore_cover_m` once); past_targets: past every task's target, "
                                "nearest first (knows the tasks: a run with it is labelled so)")
    explore_area: ExploreArea = Field(DEFAULT_EXPLORE_AREA, description="the area a coverage route covers: "
                                      "{radius_m, centre: [lat, lon]}, {polygon: [[lat, lon], ...]} or {} (the whole map)")
    explore_cover_m: float = Field(12.0, gt=0, le=60.0, description="coverage: an edge is seen when the robot "
                                                                     "passes within this (its sensors see that far aside)")
    explore_km: float | None = Field(None, gt=0, le=1000.0, description="coverage: the route stops at this length "
                                                                        "(a large area, partly explored)")
    episode_start: Literal["placed", "goal"] = Field(
        "placed", description="with tasks: when an episode's clock starts: when the robot is placed at its start, or "
                              "('goal', a benchmark harness) once the harness says its goal was posted and answered "
                              "(sim/episode/goal); till then the robot is held where it was placed")
    give_up_s: float = Field(30.0, ge=0, description="an episode ends when the robot has stood still this long away "
                                                   "from its target (the navigator gave up; scored as it stands); "
                                                   "0: it waits out the time limit")
    explore_speed_mps: float = Field(1.3, gt=0, le=3.0)
    dt: float = Field(0.1, gt=0, description="simulation step, seconds (the LiDAR's 10 Hz)")
    real_time_factor: float = Field(1.0, gt=0, description="simulated seconds per wall second (real-time mode)")
    cmd_timeout_s: float = Field(0.5, gt=0, description="lockstep: wall seconds to wait for a command")
    cmd_stale_s: float = Field(0.3, gt=0, description="a command older than this (sim time) brakes the robot (the "
                                                       "base's own watchdog: the controller is gone)")
    contact_history_s: float = Field(3.0, gt=0, le=30.0, description="a contact is logged with this many seconds "
                                     "before it: the robot, its command, the planner, the mover as it was and as tracked")
    camera_every: int = Field(1, ge=1, description="camera frames every n ticks")
    synthetic_density: float = Field(0.5, ge=0, description="synthetic objects per 100 m of path")
    pedestrians: int = Field(40, ge=0)
    vehicles: int = Field(8, ge=0)
    quasi_static: int = Field(10, ge=0)
    camera_images: bool = Field(False, description="also publish RGB images (for image-based detectors)")
    info_period_s: float = Field(1.0, gt=0, description="how often the map, LiDAR and camera info are re-published")


class SimSettings(ServiceSettings):
    sim: SimOptions = Field(default_factory=SimOptions)
