"""The planner as one pure object: a goal in, a global plan, a local reference trajectory and
the navigation status out, every cycle (10 Hz).

    nav = Navigator(config, global_planner_factory, T_base_lidar)
    nav.on_goal(goal); nav.on_ego(ego); nav.on_cloud(cloud); nav.on_movers(tracks)
    out = nav.step(stamp)       # → Step(plan?, trajectory?, status)

Each step: (1) the sweep goes into the hashed voxel map (movers out, free space cleared);
(2) without a global plan, one is made (`global_route.GlobalPlanner`: the driven trajectory,
else the map) to where the robot should stop (`global_route.Approach`: the target, or the
nearest point outside the building it lies in); (3) the look-ahead point is `lookahead_m` along the plan past the robot's
projection on it; (4) the local path: the rest of the one being followed, stamped afresh, while
it is free, the robot on it, enough of it left and it is young; else a new one to the look-ahead
point through the map's free space (`local_path`) and round the movers standing still,
smoothed and stamped; (5) the status: reached within the goal's tolerance, failed after
`max_local_failures` cycles without a local path or `progress_timeout_s` without moving on
(each time the segment ahead is reported blocked and the route planned again, `max_replans`
times; not within `near_goal_m` of the goal, where a route round leads away and the robot
stops as near as the way allows), navigating otherwise.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from services.planner.global_route import GlobalPlanner, Route, polyline_length
from services.planner.kerbside import KerbsideConfig
from services.planner.local_path import GOAL_BLOCKED, LocalPlan, LocalPlanner, LocalPlannerConfig
from services.planner.traffic import Standing, TrafficConfig, wait_before, ways_out
from services.planner.voxel_map import HashedVoxelMap, VoxelMapConfig, mark_boxes
from shared.geometry import pose_matrix, transform_points
from shared.messages import (
    EgoState,
    EmergencyStop,
    GlobalPlan,
    LocalTrajectory,
    MotionState,
    MoverTracks,
    NavGoal,
    NavState,
    NavStatus,
    PointCloud,
)


@dataclass
class NavigatorConfig:
    lookahead_m: float = 6.0
    # when the look-ahead point is not free, these fractions of lookahead_m are tried in turn
    lookahead_scales: tuple[float, ...] = (1.0, 0.7, 0.45, 0.25, 1.4)
    local_half_size_m: float = 10.0  # the local grid: this far around the robot
    cell_m: float = 0.2
    max_local_failures: int = 10  # cycles in a row without a local path: the way ahead is blocked
    # the local path is kept (the rest of it, stamped afresh) while it is free and the robot on
    # it; it is searched again when less than `min_remaining_m` of it is left (unless it ends
    # at the goal) or it is `max_local_age_s` old, so it follows the route and improves
    min_remaining_m: float = 3.0
    max_local_age_s: float = 2.0
    max_replans: int = 3
    # the last metres blocked (people at a door, a parked car on the goal): within
    # `near_goal_m` of it and no nearer by `stall_progress_m` for `stall_s`, the goal is
    # reached as near as it can be, and the robot stops rather than hover there
    near_goal_m: float = 8.0
    stall_s: float = 8.0
    stall_progress_m: float = 0.3
    # a goal that asks to look around (`NavGoal.look_around`): on arrival the robot turns once
    # on the spot at this rate before it reports the goal reached, so that the camera sees
    # what stands around it (and the retrieval service can send a better match it saw)
    look_around_rad_s: float = 0.4  # 16 s a turn: the retrieval service asks again every 5 s
    # movers standing still (a parked cart or scooter, people waiting): the voxel map leaves
    # every track that is not STATIC out, so that nothing that moves leaves a trail; a mover
    # that is not DYNAMIC and slower than `standing_speed_mps` is marked on each cycle's grid
    # instead (its box grown by `standing_margin_m`), so the local path goes round it as the
    # controller's barriers do, rather than through it to a robot held in front of it
    standing_speed_mps: float = 0.3
    standing_margin_m: float = 0.3
    # no progress: a robot that has a path but has not moved `progress_m` for
    # `progress_timeout_s` (held by something the planner does not see) takes the way ahead as
    # blocked and plans the route round it, as after `max_local_failures`; not near the goal,
    # where the stall rule ends the goal instead
    progress_m: float = 0.5
    progress_timeout_s: float = 30.0
    # the clock stops while the robot is meant to stand: an ego estimate older than this
    # (perception restarting: the pose is not news), or an emergency stop engaged
    progress_ego_timeout_s: float = 1.0
    # the route over the driven trail is taken unless it is more than `max_detour` times the
    # shortest route (plus `detour_slack_m`; `GlobalPlanner`)
    max_detour: float = 1.25
    detour_slack_m: float = 10.0
    # a route longer than this many times the straight line to its goal is logged as suspect
    # (`global_route.suspect_route`)
    suspect_route_ratio: float = 20.0
    # a place to look (`NavGoal.search`) whose route is longer than this many times the way
    # there as the crow flies (plus the slack) lies across something, a block or a fenced
    # yard, and is passed over: the place 12 m on round a mall was 146 m away by its streets
    search_detour: float = 2.5
    search_detour_slack_m: float = 15.0
    voxel: VoxelMapConfig = field(default_factory=VoxelMapConfig)
    local: LocalPlannerConfig = field(default_factory=LocalPlannerConfig)
    # cars and cyclists: the trajectory ends before a lane one will be in (`traffic`)
    traffic: TrafficConfig = field(default_factory=TrafficConfig)
    # along a street shared with cars, the route keeps to its side (`kerbside`; the service
    # builds it from the map's roads and buildings)
    kerbside: KerbsideConfig = field(default_factory=KerbsideConfig)


@dataclass
class Step:
    status: NavStatus
    plan: GlobalPlan | None = None
    trajectory: LocalTrajectory | None = None


def progress_along(points: np.ndarray, xy: tuple[float, float]) -> tuple[float, float]:
    """(distance along the polyline of the point nearest to xy, distance to it); of equally
    near points, the first along it."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 2:
        return (0.0, math.inf)
    p, d = points[:-1], np.diff(points, axis=0)
    length = np.hypot(d[:, 0], d[:, 1])
    rel = np.asarray(xy, dtype=np.float64) - p
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(length < 1e-9, 0.0, np.clip((rel[:, 0] * d[:, 0] + rel[:, 1] * d[:, 1]) / length**2, 0.0, 1.0))
    gap = np.hypot(p[:, 0] + u * d[:, 0] - xy[0], p[:, 1] + u * d[:, 1] - xy[1])
    k = int(np.argmin(gap))
    return (float(np.sum(length[:k]) + u[k] * length[k]), float(gap[k]))


def point_at(points: np.ndarray, s: float) -> np.ndarray:
    seg = np.hypot(*np.diff(points, axis=0).T)
    cum = np.r_[0.0, np.cumsum(seg)]
    s = float(np.clip(s, 0.0, cum[-1]))
    k = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1))
    u = 0.0 if seg[k] < 1e-9 else (s - cum[k]) / seg[k]
    return points[k] + u * (points[k + 1] - points[k])


def _a(label: str | None, unnamed: str) -> str:
    """A track's label with its article: "a car", "an e-scooter"; `unnamed` for an unnamed one."""
    name = label if label and label != "unknown" else unnamed
    return f"{'an' if name[:1].lower() in 'aeiou' else 'a'} {name}"


class Navigator:
    def __init__(self, config: NavigatorConfig, make_planner: Callable[[], GlobalPlanner], T_base_lidar: np.ndarray,
                 approach: Callable[..., tuple[tuple[float, float], bool]] | None = None,
                 kerbside: Callable[[np.ndarray], np.ndarray] | None = None) -> None:
        self.config = config
        self.make_planner = make_planner
        # where to stop for a target (`global_route.Approach`: outside the building it is in)
        self.approach = approach or (lambda xy, toward=None: (xy, False))
        # the route along a street shared with cars moved to its side (`kerbside.Kerbside`)
        self.kerbside = kerbside
        # which points lie in a road (the kerbside's road lines): where a car standing at a
        # junction may drive off (`traffic`)
        self._in_road = getattr(kerbside, "in_road", None)
        self._road_directions = getattr(kerbside, "road_directions", None)  # which way they run
        self._network_route: np.ndarray | None = None  # the route as the router gave it (to block ways on)
        self.T_base_lidar = np.asarray(T_base_lidar, float)
        self.map = HashedVoxelMap(config.voxel)
        self.local = LocalPlanner(config.local)
        self.goal: NavGoal | None = None
        self.route: Route | None = None
        self.state = NavState.IDLE
        self.reason = ""
        self._ego: EgoState | None = None
        self._cloud: PointCloud | None = None
        self._movers: MoverTracks | None = None
        self._planner: GlobalPlanner | None = None
        self._failures = 0
        self._replans = 0
        self._nearest: tuple[float, float] | None = None  # (distance to the goal, since when), near it
        self._progress: tuple[tuple[float, float], float] | None = None  # (where, since when) it last moved on
        self._held = False  # an emergency stop engaged
        self._local: LocalPlan | None = None  # the local path being followed, and when it was searched
        self._target: tuple[tuple[float, float], bool] | None = None  # where to stop for the goal, once worked out
        self._local_stamp = -math.inf
        self._looking: tuple[float, float, tuple[float, float]] | None = None  # since, from yaw, where
        self._looked: set[str] = set()  # the goals it has looked around at (once a goal)
        self._leg = 0  # 0: going to the goal's target; k: to the k-th of its places to look (`NavGoal.search`)
        self._arrival: tuple[float, str] = (0.0, "")  # how far from the goal it stopped, and why
        self.last_map_ms = 0.0  # the last sweep's map update, wall clock (for the health report and the bench)
        self.counts: dict[str, int] = {"local_plans": 0, "local_resumed": 0, "local_failures": 0, "replans": 0,
                                       "no_progress": 0, "traffic_waits": 0, "lane_exits": 0, "search_places": 0}

    # --- inputs ---------------------------------------------------------------------------
    def on_goal(self, goal: NavGoal) -> None:
        if goal.cancel:
            if self.goal is not None and goal.goal_id == self.goal.goal_id:
                self._finish(NavState.CANCELLED, "cancelled")
            return
        self.goal, self._planner, self._looking, self._leg = goal, None, None, 0
        self._start_leg()
        self.state, self.reason = NavState.PLANNING, ""

    def _start_leg(self) -> None:
        """Forget the way to the last place: the next one (the goal's target, or a place to
        look) is planned afresh from where the robot is; the global planner's blocked ways stay."""
        self.route, self._local, self._target, self._network_route = None, None, None, None
        self._failures, self._replans, self._nearest, self._progress = 0, 0, None, None

    def on_ego(self, ego: EgoState) -> None:
        self._ego = ego

    def on_cloud(self, cloud: PointCloud) -> None:
        self._cloud = cloud

    def on_movers(self, tracks: MoverTracks) -> None:
        self._movers = tracks

    def on_estop(self, estop: EmergencyStop) -> None:
        self._held = estop.engaged

    # --- the cycle ------------------------------------------------------------------------
    def step(self, stamp: float) -> Step:
        ego = self._ego
        if ego is not None and self._cloud is not None:
            T = pose_matrix(ego.pose) @ self.T_base_lidar
            points = transform_points(np.asarray(self._cloud.points, float), T)
            started = time.perf_counter()
            self.map.insert(points, T[:3, 3], ground_z=ego.pose.z, movers=self._movers)
            self.last_map_ms = (time.perf_counter() - started) * 1e3
            self._cloud = None
        if self.goal is None or self.state in (NavState.REACHED, NavState.FAILED, NavState.CANCELLED, NavState.IDLE):
            return Step(self._status(stamp))
        if ego is None:
            return Step(self._status(stamp, reason="waiting for the ego state"))
        here = (ego.pose.x, ego.pose.y)
        leg = self.goal.target if self._leg == 0 else self.goal.search[self._leg - 1]
        goal_xy = (leg.x, leg.y)
        if self._target is None:  # once per goal: the footprint search is not free
            # a building is reached at any side: the robot's own; an object mapped inside a
            # wall at the side nearest to it
            building = self._leg == 0 and (self.goal.target_node or "").startswith("building/")
            self._target = self.approach(goal_xy, toward=here if building else None)
        target, moved = self._target
        to_target = math.hypot(here[0] - target[0], here[1] - target[1])
        if self._looking is not None:
            return self._look_around(stamp)
        if to_target <= self.goal.tolerance_m:
            away = math.hypot(here[0] - goal_xy[0], here[1] - goal_xy[1])
            return self._arrive(stamp, ego, 0.0, f"at the nearest point outside the building, {away:.0f} m from "
                                                 "the target" if moved else "")
        if self._stalled_near_goal(stamp, to_target):
            return self._arrive(stamp, ego, to_target,
                                f"stopped {to_target:.1f} m from the goal: the last metres are blocked")
        plan_message = None
        if self.route is None:
            if self._planner is None:
                self._planner = self.make_planner()
            self.route = self._planner.plan(here, target, self.goal.target_node if self._leg == 0 else None)
            if self.route is None:
                if not self._next_place("no route there"):
                    self._finish(NavState.FAILED, "no route to the goal on the driven trajectory or the map")
                return Step(self._status(stamp))
            crow = math.hypot(target[0] - here[0], target[1] - here[1])
            if self._leg > 0 and self.route.length_m > self.config.search_detour * crow + self.config.search_detour_slack_m:
                why = f"{self.route.length_m:.0f} m by the way there for {crow:.0f} m across"
                self.route = None
                if not self._next_place(why):
                    self._finish(NavState.FAILED, self._searched_out(f"the last {why}"))
                return Step(self._status(stamp))
            self._network_route = self.route.waypoints
            if self.kerbside is not None:
                moved = self.kerbside(self.route.waypoints)
                self.route = replace(self.route, waypoints=moved, length_m=polyline_length(moved))
            waypoints = np.c_[self.route.waypoints, np.full(len(self.route.waypoints), ego.pose.z)]
            plan_message = GlobalPlan(stamp=stamp, goal_id=self.goal.goal_id, waypoints=waypoints,
                                      source=self.route.source, length_m=self.route.length_m)
        along, _ = progress_along(self.route.waypoints, here)
        remaining = max(self.route.length_m - along, 0.0)
        grid, origin = self.map.obstacle_grid(here, self.config.local_half_size_m, self.config.cell_m, ground_z=ego.pose.z)
        mark_boxes(grid, origin, self.config.cell_m, self.standing_movers(), self.config.standing_margin_m)
        # the look-ahead point inside the local grid (the route may run past its edge)
        half = self.config.local_half_size_m - 1.0

        def look_ahead(scale: float) -> np.ndarray:
            point = point_at(self.route.waypoints, along + scale * self.config.lookahead_m)
            return np.clip(point, np.asarray(here) - half, np.asarray(here) + half)

        ahead = look_ahead(1.0)
        local = self._resume(stamp, grid.T, origin, here, ego.pose.z)
        if local is None:
            # a look-ahead point on something (a parked car on the path, the target object
            # itself at the route's end): nearer points along the route, then farther ones.
            # Near the goal also one that cannot be reached (people standing round the goal,
            # a lane closed beyond the target): a nearer point brings the robot as close as
            # the way allows, where the stall rule ends the goal
            near_end = to_target <= self.config.near_goal_m + self.config.lookahead_m
            for scale in self.config.lookahead_scales:
                ahead = look_ahead(scale)
                local = self.local.plan(grid.T, origin, self.config.cell_m, here, (float(ahead[0]), float(ahead[1])),
                                        ego.pose.z)
                if local.ok or (local.reason != GOAL_BLOCKED and not near_end):
                    break
            self._local, self._local_stamp = (local, stamp) if local.ok else (None, -math.inf)
            self.counts["local_plans"] += local.ok
        else:
            self.counts["local_resumed"] += 1
        self.state = NavState.NAVIGATING
        if not local.ok:
            self._failures += 1
            self.counts["local_failures"] += 1
            # near the goal a blocked way is not planned around: the route round the block
            # leads away (the traffic cone in a lane between two buildings: 370 m of detours
            # for 110 m), and the stall rule stops the robot as near as it can get
            near_goal = to_target <= self.config.near_goal_m
            if self._failures >= self.config.max_local_failures and not near_goal:
                if not self._plan_round(here, ahead, local.reason):
                    return Step(self._status(stamp), plan_message)
            return Step(self._status(stamp, remaining, reason=local.reason), plan_message)
        self._failures = 0
        if self._no_progress(stamp, ego, to_target):
            self.counts["no_progress"] += 1
            reason = f"no progress for {self.config.progress_timeout_s:.0f} s"
            if not self._plan_round(here, ahead, reason):
                return Step(self._status(stamp), plan_message)
            return Step(self._status(stamp, remaining, reason=reason), plan_message)
        states, times, reason = self._yield_to_traffic(local, grid.T, origin, here, ego.pose.z, ego.pose.yaw)
        trajectory = LocalTrajectory(stamp=stamp, goal_id=self.goal.goal_id, states=states, times=times)
        return Step(self._status(stamp, remaining, reason=reason), plan_message, trajectory)

    def _yield_to_traffic(self, local: LocalPlan, grid: np.ndarray, origin: tuple[float, float],
                          here: tuple[float, float], z: float, yaw: float) -> tuple[np.ndarray, np.ndarray, str | None]:
        """The local path's states and times, ending before the way of a car that will be
        there (`traffic`), or, the robot in such a way already, a step out of it; and why. The
        local path itself is kept whole for the next cycle."""
        c = self.config
        tracks = self._movers.tracks if self._movers is not None else []
        stop, waited = wait_before(local.states, local.times, tracks, c.traffic, c.local.robot_radius_m,
                                   c.local.speed_mps, self._in_road, self._road_directions)
        if stop is None:
            points, coming = ways_out(here, tracks, c.traffic, c.local.robot_radius_m, yaw, self._road_directions)
            for point in points:
                out = self.local.straight(grid, origin, c.cell_m, here, point, z)
                if out.ok:
                    self.counts["lane_exits"] += 1
                    track = next(t for t in tracks if t.track_id == coming.track_id)
                    return out.states, out.times, f"stepping out of the way of {_a(track.label, 'mover')} at {coming.speed:.0f} m/s"
            return local.states, local.times, None
        self.counts["traffic_waits"] += 1
        states, times = local.states[: stop + 1], local.times[: stop + 1]
        if len(states) < 2:  # stand where it is
            states, times = np.vstack([states, states]), np.r_[times, times[-1] + c.local.dt]
        track = next(t for t in tracks if t.track_id == waited.track_id)
        if isinstance(waited, Standing):
            if waited.speed >= self.config.traffic.creep_heading_mps:
                return states, times, f"waiting for {_a(track.label, 'vehicle')} creeping in the road at {waited.speed:.1f} m/s"
            return states, times, f"waiting for {_a(track.label, 'vehicle')} standing in the road to go"
        return states, times, f"waiting for {_a(track.label, 'mover')} at {waited.speed:.0f} m/s to pass"

    def standing_movers(self) -> list:
        """The boxes of the movers that stand where they are (see `standing_speed_mps`)."""
        tracks = self._movers.tracks if self._movers is not None else []
        return [t.box for t in tracks if t.motion_state != MotionState.DYNAMIC
                and math.hypot(t.velocity.x, t.velocity.y) <= self.config.standing_speed_mps]

    def _plan_round(self, here: tuple[float, float], ahead: np.ndarray, reason: str) -> bool:
        """The way from here to `ahead` is blocked: the route planned again without it (False,
        and the goal failed, after `max_replans`)."""
        if self._replans >= self.config.max_replans:
            if not self._next_place(f"the way there is blocked ({reason})"):
                self._finish(NavState.FAILED, f"the way is blocked: {reason}")
            return False
        if self._network_route is not None and self.route is not None and self.route.waypoints is not self._network_route:
            # the routers block the ways they gave: the stretch of the route as they gave it
            # (a route moved to the kerbside runs metres off the network's edges)
            share = polyline_length(self._network_route) / max(self.route.length_m, 1e-9)
            a = point_at(self._network_route, progress_along(self.route.waypoints, here)[0] * share)
            b = point_at(self._network_route, progress_along(self.route.waypoints, tuple(ahead))[0] * share)
            here, ahead = (float(a[0]), float(a[1])), b
        self._planner.block(here, (float(ahead[0]), float(ahead[1])))
        self.route, self._failures, self._local, self._progress = None, 0, None, None
        self._replans += 1
        self.counts["replans"] += 1
        return True

    def _no_progress(self, stamp: float, ego: EgoState, to_target: float) -> bool:
        c = self.config
        here = (ego.pose.x, ego.pose.y)
        if to_target <= c.near_goal_m or self._held or stamp - ego.stamp > c.progress_ego_timeout_s:
            self._progress = None  # the stall rule's ground, or the robot is meant to stand
            return False
        if self._progress is None or math.hypot(here[0] - self._progress[0][0],
                                                here[1] - self._progress[0][1]) >= c.progress_m:
            self._progress = (here, stamp)  # moved on: the clock starts again
            return False
        return stamp - self._progress[1] >= c.progress_timeout_s

    def _arrive(self, stamp: float, ego: EgoState, remaining: float, reason: str) -> Step:
        """At the goal: reached, or first a turn on the spot if the goal asks for one."""
        if self.goal.look_around and self.goal.goal_id not in self._looked:
            self._looked.add(self.goal.goal_id)
            self._looking = (stamp, ego.pose.yaw, (ego.pose.x, ego.pose.y))
            self._arrival = (remaining, reason)
            return self._look_around(stamp)
        return self._done_here(stamp, remaining, reason)

    def _done_here(self, stamp: float, remaining: float, reason: str) -> Step:
        """Arrived (and looked around): on to the next place to look if the goal has one, else
        reached, or failed when it was the last place to look (nothing better was sent)."""
        if self._next_place("looked there"):
            return Step(self._status(stamp))
        if self.goal.search:
            self._finish(NavState.FAILED, self._searched_out())
        else:
            self._finish(NavState.REACHED, reason)
        return Step(self._status(stamp, remaining=remaining))

    def _searched_out(self, passed: str = "") -> str:
        return (f"looked by the target and at its {len(self.goal.search)} places to look"
                f"{f' ({passed})' if passed else ''}: nothing that answers the goal was found")

    def _next_place(self, why: str) -> bool:
        """Off to the goal's next place to look (`NavGoal.search`), if it has one left: planned
        afresh from here; False when there is none."""
        if self.goal is None or self._leg >= len(self.goal.search):
            return False
        self._leg += 1
        self._start_leg()
        self.state = NavState.PLANNING
        self.reason = f"{why}; looking for it at place {self._leg} of {len(self.goal.search)}"
        self.counts["search_places"] += 1
        return True

    def _look_around(self, stamp: float) -> Step:
        """One turn on the spot where the robot arrived, as a reference trajectory for the
        controller (heading growing at `look_around_rad_s`); reached when it is done."""
        since, yaw, (x, y) = self._looking
        rate = self.config.look_around_rad_s
        turned = rate * (stamp - since)
        remaining, reason = self._arrival
        if turned >= 2 * math.pi - 1e-9:
            self._looking = None
            return self._done_here(stamp, remaining, f"{reason}; looked around" if reason else "looked around")
        self.state = NavState.NAVIGATING
        times = np.linspace(0.0, (2 * math.pi - turned) / rate, 16)
        heading = yaw + turned + rate * times
        states = np.stack([np.full_like(times, x), np.full_like(times, y),
                           np.full_like(times, self._ego.pose.z), heading], axis=1)
        trajectory = LocalTrajectory(stamp=stamp, goal_id=self.goal.goal_id, states=states, times=times)
        return Step(self._status(stamp, remaining, reason="looking around at the goal"), None, trajectory)

    def _resume(self, stamp: float, grid: np.ndarray, origin: tuple[float, float], here: tuple[float, float],
                z: float) -> LocalPlan | None:
        """The local path being followed, if it is still good for this cycle (see the config)."""
        previous = self._local
        if previous is None or stamp - self._local_stamp > self.config.max_local_age_s:
            return None
        rest, _ = self.local.resume(previous, grid, origin, self.config.cell_m, here, z)
        if rest is None:
            return None
        end = self.route.waypoints[-1]
        ends_at_route_end = math.hypot(rest.curve[-1, 0] - end[0], rest.curve[-1, 1] - end[1]) <= 0.5
        if rest.length_m < self.config.min_remaining_m and not ends_at_route_end:
            return None
        self._local = rest
        return rest

    def _stalled_near_goal(self, stamp: float, distance: float) -> bool:
        c = self.config
        if distance > c.near_goal_m:
            self._nearest = None
            return False
        if self._nearest is None or distance < self._nearest[0] - c.stall_progress_m:
            self._nearest = (distance, stamp)  # getting nearer: the clock starts again
            return False
        return stamp - self._nearest[1] >= c.stall_s

    def _finish(self, state: NavState, reason: str) -> None:
        self.state, self.reason = state, reason

    def _status(self, stamp: float, remaining: float | None = None, reason: str | None = None) -> NavStatus:
        return NavStatus(stamp=stamp, goal_id=self.goal.goal_id if self.goal else None, state=self.state,
                         reason=self.reason if reason is None else reason, distance_remaining_m=remaining)
