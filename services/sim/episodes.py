"""Episodes: one task after another on a running simulation, each scored when it ends.

An episode starts with the robot placed at the task's start (snapped onto the walking
network) and ends when the robot has stood still inside the success radius for
`settle_s` (it stopped there), when it has stood still anywhere else for `give_up_s` (it
stopped short, or never set off: the navigator has given up, and waiting out the time limit
would only cost wall time), or at its time limit. The limit grows with the task's
shortest walking path, so long tasks get the time they need at a walking pace. Pure: the
shell calls `after_step` with each step's output and publishes what it returns.

With `EpisodePolicy.start_on_goal` (a benchmark) an episode's clock starts only at `begin`,
when the harness has posted its goal and had an answer: until then the robot waits where it
was placed, and however long the goal takes to be posted, no episode can run out of time, or
give up, before it had one.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from dataclasses import dataclass

import networkx as nx
import numpy as np
from shapely.geometry import Point

from services.sim.core import Simulation
from services.sim.geodesic import free_space_path_m
from services.sim.robot import RobotState
from services.sim.scoring import STOP_SPEED_MPS, SUCCESS_RADIUS_M, EpisodeScore, score_episode
from services.sim.tasks import PlacedTask, Task, snap_start
from shared.world.model import WalkNetwork


@dataclass
class EpisodePolicy:
    settle_s: float = 2.0
    give_up_s: float = 30.0  # 0: a robot stopped away from its target waits out the time limit
    base_time_s: float = 30.0
    seconds_per_metre: float = 3.0  # a 140 m task gets 30 + 420 s
    success_radius_m: float = SUCCESS_RADIUS_M
    start_on_goal: bool = False  # the clock starts at `begin` (the goal posted), not when placed


def place_tasks(tasks: list[Task], sim: Simulation) -> list[PlacedTask]:
    world = sim.world
    walk = world.walk_network.largest_component()

    def to_enu(lat: float, lon: float) -> tuple[float, float]:
        x, y, _ = world.frame.to_enu(lat, lon, 0.0)
        return float(x), float(y)

    return [snap_start(task, walk.snap, to_enu) for task in tasks]


def exploration_route(walk: WalkNetwork, tasks: Sequence[PlacedTask]) -> np.ndarray:
    """(N, 2) a drive past every task's target, for the exploration phase: from the first
    task's start on to the nearest target not yet passed (nearest in a straight line; each leg
    the shortest walking path). Perception maps what it sees on the way, as the paper's robot
    explored its campus before it was given goals. A target the network cannot reach from
    here is skipped."""
    if not tasks:
        raise ValueError("no tasks to explore for")
    here = tuple(tasks[0].start_xy)
    left = list(dict.fromkeys(tuple(t.target_xy) for t in tasks))
    points: list[tuple[float, float]] = [here]
    while left:
        target = left.pop(int(np.argmin([math.dist(here, t) for t in left])))
        try:
            leg, _ = walk.shortest_path(here, target)
        except nx.NetworkXNoPath:
            continue
        points.extend(tuple(p) for p in leg[1:])
        here = tuple(leg[-1]) if leg else here
    route = np.asarray(points, dtype=np.float64)
    keep = np.r_[True, np.hypot(*np.diff(route, axis=0).T) > 1e-6] if len(route) > 1 else np.ones(1, bool)
    return route[keep]


class EpisodeRunner:
    def __init__(self, sim: Simulation, tasks: list[PlacedTask], policy: EpisodePolicy | None = None,
                 first: int = 0) -> None:
        """`first`: the task to start at (those before it ran in an earlier run); the indices,
        and so each episode's seeds, are the task file's either way."""
        if not 0 <= first <= len(tasks):
            raise ValueError(f"first task {first} is not one of the {len(tasks)} tasks")
        self.sim = sim
        self.tasks = tasks
        self.policy = policy or EpisodePolicy()
        self._walk: tuple[object, WalkNetwork] | None = None
        self.index = first - 1
        self.scores: list[EpisodeScore] = []
        self._started_at = 0.0
        self._still_since: float | None = None  # inside the success radius
        self._idle_since: float | None = None  # anywhere
        self._shortest = 0.0
        self._free: float | None = None
        self._limit = 0.0
        self._outline = None  # a building target's footprint: reaching the building is reaching it
        self.begun = False  # the current episode's clock runs

    @property
    def walk(self) -> WalkNetwork:
        """The largest part of the world's walking network (built once per world: its spatial
        indexes with it)."""
        if self._walk is None or self._walk[0] is not self.sim.world:
            self._walk = (self.sim.world, self.sim.world.walk_network.largest_component())
        return self._walk[1]

    def outline_of(self, task: PlacedTask):
        """A building target's footprint (reaching the building is reaching it), else None."""
        target = task.task.target
        if target.kind != "building" or not target.id:
            return None
        return next((b.footprint for b in self.sim.world.buildings if b.id == target.id), None)

    @property
    def current(self) -> PlacedTask | None:
        return self.tasks[self.index] if 0 <= self.index < len(self.tasks) else None

    @property
    def done(self) -> bool:
        return self.index >= len(self.tasks)

    def start_next(self) -> PlacedTask | None:
        """Place the robot for the next task; None when every task has run."""
        self.index += 1
        task = self.current
        if task is None:
            return None
        sx, sy = self.clear_of_obstacles(*task.start_xy)
        self.sim.reseed(self.index, clear_of=(sx, sy))  # per-episode seeds: episode i is the same whatever ran before
        self.sim.reset_robot(RobotState(sx, sy, task.start_yaw, 0.0, 0.0))
        declared = task.task.shortest_path_m or self.walk.shortest_path(task.start_xy, task.target_xy)[1]
        self._limit = self.policy.base_time_s + self.policy.seconds_per_metre * declared
        self._outline = self.outline_of(task)
        self._shortest = self.walking_path_m(task, self._outline)
        self._free = self.free_path_m(task, (sx, sy), self._outline)
        self.begun = False
        if not self.policy.start_on_goal:
            self.begin()
        return task

    def begin(self) -> None:
        """The current episode's clock starts now (its goal was given). The robot's path and
        contacts count from here: whatever brushed it while it waited to be told was not its doing."""
        if self.current is None or self.begun:
            return
        self.sim.restart_meters()
        self._started_at = self.sim.stamp
        self._still_since = None
        self._idle_since = None
        self.begun = True

    def walking_path_m(self, task: PlacedTask, outline=None) -> float:
        """SPL's l*: the task's walking path (as its file has it, else measured), or for a
        building (`outline`, its footprint) the walk to the nearest side of it when that is
        shorter: any side reaches the building, and a task file written before the task maker
        knew that holds the way to one door, which can be far longer than the way to the
        nearest wall (and would let a robot's SPL round up to 1)."""
        declared = task.task.shortest_path_m or self.walk.shortest_path(task.start_xy, task.target_xy)[1]
        if outline is None:
            return declared
        with contextlib.suppress(nx.NetworkXNoPath):
            return min(declared, self.walk.path_length_to_area(task.start_xy, outline))
        return declared

    def free_path_m(self, task: PlacedTask, start_xy: tuple[float, float], outline=None) -> float | None:
        """The robot's shortest free way from `start_xy` to the task's target (to `outline`, a
        building's footprint, when given), searched round the walking route; None if none."""
        try:
            route = self.walk.shortest_path(task.start_xy, task.target_xy)[0]
        except nx.NetworkXNoPath:
            route = None
        return free_space_path_m(self.sim.static, start_xy, task.target_xy, self.sim.config.limits.radius_m,
                                 via=route, target_area=outline)

    def clear_of_obstacles(self, x: float, y: float, margin_m: float = 0.1, search_m: float = 3.0) -> tuple[float, float]:
        """The start itself, or the nearest point within `search_m` where the robot touches no
        building or object: a footpath can run along a wall, and a robot placed against it
        would count a contact it never made."""
        static, radius = self.sim.static, self.sim.config.limits.radius_m + margin_m
        if static is None or not static.within(x, y, radius):
            return x, y
        for r in np.arange(0.1, search_m + 1e-9, 0.1):
            for a in np.linspace(0.0, 2 * math.pi, 24, endpoint=False):
                px, py = x + r * math.cos(a), y + r * math.sin(a)
                if not static.within(px, py, radius):
                    return float(px), float(py)
        return x, y

    def distance_to_target(self, x: float, y: float) -> float:
        """To the task's target point, or to the outline of its building (a big building's
        nearest walking point is one door of several)."""
        task = self.current
        distance = math.hypot(task.target_xy[0] - x, task.target_xy[1] - y)
        if self._outline is not None:
            distance = min(distance, float(self._outline.distance(Point(x, y))))
        return distance

    def after_step(self) -> EpisodeScore | None:
        """Call after each simulation step; returns the score when the episode ends."""
        task = self.current
        if task is None or not self.begun:
            return None
        s = self.sim.state
        now = self.sim.stamp
        distance = self.distance_to_target(s.x, s.y)
        if abs(s.v) < STOP_SPEED_MPS and distance <= self.policy.success_radius_m:
            self._still_since = now if self._still_since is None else self._still_since
        else:
            self._still_since = None
        if abs(s.v) < STOP_SPEED_MPS:
            self._idle_since = now if self._idle_since is None else self._idle_since
        else:
            self._idle_since = None
        settled = self._still_since is not None and now - self._still_since >= self.policy.settle_s
        gave_up = (self.policy.give_up_s > 0 and self._idle_since is not None
                   and now - self._idle_since >= self.policy.give_up_s)
        timed_out = now - self._started_at >= self._limit
        if not (settled or gave_up or timed_out):
            return None
        score = score_episode(
            final_xy=(s.x, s.y),
            target_xy=task.target_xy,
            final_speed_mps=abs(s.v),
            path_length_m=self.sim.path.length_m,
            shortest_path_m=self._shortest,
            collisions=self.sim.contacts.count,
            time_s=now - self._started_at,
            timed_out=timed_out and not (settled or gave_up),
            declared_done=settled or gave_up,
            task_id=task.task.id,
            range=task.task.range,
            success_radius_m=self.policy.success_radius_m,
            distance_m=distance,
            free_path_m=self._free,
        ).model_copy(update={
            "trail": [(round(x, 2), round(y, 2)) for x, y in self.sim.path.path()],
            "contacts_at": [e.where for e in self.sim.contacts.events if e.where is not None],
            "contacts_with": [self.sim.describe(e.obstacle_id) for e in self.sim.contacts.events if e.where is not None],
            "target_xy": (round(task.target_xy[0], 2), round(task.target_xy[1], 2)),
        })
        self.scores.append(score)
        return score
