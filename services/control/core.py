"""The controller as one pure object: the local reference trajectory, the ego state, mover tracks
and the emergency stop in; a unicycle command (v, ω) and the reason for it out, every cycle.

    ctl = Controller(config)
    ctl.on_trajectory(t); ctl.on_ego(e); ctl.on_movers(m); ctl.on_status(s); ctl.on_estop(x)
    out = ctl.step(now)          # → Step(command, state)

Each step: (1) the **watchdog**: an engaged emergency stop, a goal that is not being navigated,
or a reference or ego state older than its timeout gives zero velocity, with the reason; when
fresh inputs come back it resumes by itself (an e-stop stays engaged until it is released);
(2) the reference sampled at the controller's steps from now (held at its end, so the robot
comes to rest there), with the speeds it implies; (3) the **obstacles**: each mover track's
footprint covered by discs, moving at its tracked velocity (static ones standing still), and
the LiDAR returns nearest the robot's next seconds as static barriers (one per cell, a
few), the `max_obstacles` whose prediction comes nearest to the reference kept; (4) one warm-started
NMPC-CBF solve (`mpc.NMPC`); when it cannot be trusted, the command of its fallback (the best
rolled-out plan that keeps the barriers, braking among them), with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from services.control.mpc import NMPC, MPCConfig, Solution
from shared.geometry import in_boxes
from shared.messages import (
    ControlCommand,
    EgoState,
    EmergencyStop,
    LocalTrajectory,
    MotionState,
    MoverTracks,
    NavState,
    NavStatus,
)


@dataclass
class ControllerConfig:
    trajectory_timeout_s: float = 0.3  # a reference older than this is stale: stop
    ego_timeout_s: float = 0.5  # the ego estimate comes at 10 Hz; a loaded machine delays a frame or two
    robot_radius_m: float = 0.35
    safety_margin_m: float = 0.15  # d_safe = the robot's radius + the obstacle disc's + this
    obstacle_range_m: float = 8.0  # movers that come no nearer than this over the horizon are not considered
    # static barriers from the LiDAR: the returns nearest the robot's next `static_horizon_s`,
    # one per `static_cell_m` cell, up to `static_points` of them, within `static_range_m`; the
    # robot keeps its radius plus `static_margin_m` from them (no more than the planner's own
    # clearance, so the barrier catches a bad reference without fighting a good one)
    static_points: int = 6
    static_range_m: float = 2.5
    static_cell_m: float = 0.3
    static_horizon_s: float = 1.5
    static_margin_m: float = 0.0
    points_timeout_s: float = 0.3
    obstacle_z_m: tuple[float, float] = (0.2, 2.0)  # the returns that can touch the robot, above its base
    # False: the baseline without barrier functions (the benchmark's "no CBF" variant): the
    # controller only tracks, trusting the planner's path to be clear
    barriers: bool = True
    # a reference more than this off the robot's heading is first turned toward on the spot
    turn_in_place_rad: float = 1.2
    relocalised_m: float = 2.0  # an ego jump this large (a robot placed elsewhere) restarts the solver
    mpc: MPCConfig = field(default_factory=MPCConfig)


@dataclass
class ControlState:
    """What the controller did and why (for the monitor and the tests)."""

    reason: str
    solution: Solution | None = None
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))


@dataclass
class Step:
    command: ControlCommand
    state: ControlState


def footprint_discs(center: tuple[float, float], size: tuple[float, float], yaw: float) -> list[tuple[float, float, float]]:
    """Discs (x, y, radius) covering a box's footprint: along its long side, each disc as wide
    as the box (a car is three discs, not one disc as wide as it is long)."""
    length, width = max(size[0], size[1]), min(size[0], size[1])
    along = yaw if size[0] >= size[1] else yaw + math.pi / 2
    n = max(1, math.ceil(length / max(width, 1e-3) - 1e-9))
    piece = length / n
    radius = math.hypot(piece / 2, width / 2)
    c, s = math.cos(along), math.sin(along)
    return [(center[0] + c * (-length / 2 + piece * (i + 0.5)), center[1] + s * (-length / 2 + piece * (i + 0.5)), radius)
            for i in range(n)]


def turn_first(state: np.ndarray, reference: np.ndarray, threshold_rad: float, omega: float, dt: float,
               look_m: float = 1.0) -> tuple[np.ndarray, np.ndarray] | None:
    """A reference that runs away behind the robot (a robot placed facing the wrong way, a route
    that doubles back): turning in place toward it first, the reference held at the robot's
    position and its heading turning at `omega`. Without this the solver's cheapest plan is
    often to reverse the whole way at the reverse speed limit. None when the robot already
    faces the reference's direction (within `threshold_rad`), or the reference stands still."""
    ahead = np.hypot(reference[:, 0] - state[0], reference[:, 1] - state[1])
    far = np.flatnonzero(ahead >= look_m)
    if not len(far):
        return None
    target = reference[far[0], :2]
    wanted = math.atan2(target[1] - state[1], target[0] - state[0])
    error = math.remainder(wanted - state[2], 2 * math.pi)
    if abs(error) <= threshold_rad:
        return None
    k = np.arange(len(reference))
    turn = np.sign(error) * np.minimum(omega * dt * k, abs(error))
    held = np.stack([np.full(len(k), state[0]), np.full(len(k), state[1]), state[2] + turn], axis=1)
    rates = np.stack([np.zeros(len(k) - 1), np.diff(turn) / dt], axis=1)
    return held, rates


def sample_reference(trajectory: LocalTrajectory, now: float, steps: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(steps + 1, 3) x, y, θ at now + k·dt (held at the end) and the (steps, 2) v, ω between."""
    t = trajectory.stamp + np.asarray(trajectory.times, float)
    states = np.asarray(trajectory.states, float)
    query = now + dt * np.arange(steps + 1)
    heading = np.unwrap(states[:, 3])
    ref = np.stack([np.interp(query, t, states[:, 0]), np.interp(query, t, states[:, 1]),
                    np.interp(query, t, heading)], axis=1)
    step = np.diff(ref, axis=0)
    along = step[:, 0] * np.cos(ref[:-1, 2]) + step[:, 1] * np.sin(ref[:-1, 2])
    inputs = np.stack([along / dt, step[:, 2] / dt], axis=1)
    return ref, inputs


class Controller:
    def __init__(self, config: ControllerConfig | None = None, mpc: NMPC | None = None) -> None:
        self.config = config or ControllerConfig()
        self.mpc = mpc or NMPC(self.config.mpc)
        self.mpc.reset()  # a solver handed over starts afresh: no warm start from another run
        self._trajectory: LocalTrajectory | None = None
        self._ego: EgoState | None = None
        self._movers: MoverTracks | None = None
        self._status: NavStatus | None = None
        self._estop: EmergencyStop | None = None
        self._points: tuple[float, np.ndarray] | None = None  # (stamp, (N, 3) LiDAR returns in the map frame)
        self._last = (0.0, 0.0)  # the last command sent (its accelerations are bounded from here)
        self.counts: dict[str, int] = {"solves": 0, "brakes": 0, "stops": 0}

    # --- inputs ---------------------------------------------------------------------------
    def on_trajectory(self, trajectory: LocalTrajectory) -> None:
        if self._trajectory is not None and trajectory.goal_id != self._trajectory.goal_id:
            self.mpc.reset()
        self._trajectory = trajectory

    def on_ego(self, ego: EgoState) -> None:
        if self._ego is not None and math.hypot(ego.pose.x - self._ego.pose.x,
                                                ego.pose.y - self._ego.pose.y) > self.config.relocalised_m:
            self.mpc.reset()  # the warm start is of another place
        self._ego = ego

    def on_movers(self, movers: MoverTracks) -> None:
        self._movers = movers

    def on_points(self, stamp: float, points_map: np.ndarray) -> None:
        """A sweep's returns in the map frame (the shell transforms them with the ego pose)."""
        self._points = (stamp, np.asarray(points_map, float).reshape(-1, 3))

    def on_status(self, status: NavStatus) -> None:
        self._status = status

    def on_estop(self, estop: EmergencyStop) -> None:
        self._estop = estop

    # --- the cycle ------------------------------------------------------------------------
    def step(self, now: float) -> Step:
        reason = self._why_stop(now)
        if reason is not None:
            return self._stop(now, reason)
        c = self.config
        m = c.mpc
        ego = self._ego
        state = np.array([ego.pose.x, ego.pose.y, ego.pose.yaw])
        reference, inputs = sample_reference(self._trajectory, now, m.horizon, m.dt)
        turning = turn_first(state, reference, c.turn_in_place_rad, 0.8 * m.omega_max, m.dt)
        if turning is not None:
            reference, inputs = turning
        obstacles = self.obstacles(state, reference, now, ego.pose.z) if c.barriers else np.zeros((0, 5))
        solution = self.mpc.solve(state, self._last, reference, inputs, obstacles)
        self.counts["solves"] += 1
        if not solution.ok:
            self.counts["brakes"] += 1
        v, omega = solution.command
        self._last = (v, omega)
        reason = ("turning toward the path" if turning is not None else "tracking") if solution.ok else solution.status
        if solution.ok and solution.max_slack > 1e-3:
            reason = "tracking; a later barrier relaxed"
        return Step(ControlCommand(stamp=now, linear=v, angular=omega, reason=reason),
                    ControlState(reason, solution, obstacles))

    def _why_stop(self, now: float) -> str | None:
        c = self.config
        if self._estop is not None and self._estop.engaged:
            by = f" by {self._estop.source}" if self._estop.source else ""
            return f"emergency stop{by}" + (f": {self._estop.reason}" if self._estop.reason else "")
        if self._status is not None and self._status.state != NavState.NAVIGATING:
            if self._trajectory is None or self._status.stamp >= self._trajectory.stamp:
                return f"no goal being navigated (planner {self._status.state.value})"
        if self._trajectory is None:
            return "no reference trajectory yet"
        if self._ego is None:
            return "no ego state yet"
        if now - self._trajectory.stamp > c.trajectory_timeout_s:
            return f"stale reference trajectory ({now - self._trajectory.stamp:.2f} s old)"
        if now - self._ego.stamp > c.ego_timeout_s:
            return f"stale ego state ({now - self._ego.stamp:.2f} s old)"
        return None

    def _stop(self, now: float, reason: str) -> Step:
        self.counts["stops"] += 1
        self._last = (0.0, 0.0)
        self.mpc.reset()
        return Step(ControlCommand(stamp=now, linear=0.0, angular=0.0, reason=reason), ControlState(reason))

    def obstacles(self, state: np.ndarray, reference: np.ndarray, now: float | None = None,
                  ground_z: float = 0.0) -> np.ndarray:
        """(≤ max_obstacles, 5) x, y, vx, vy, d_safe: the discs of the mover tracks in range
        (now or along their prediction over the horizon), those whose prediction comes nearest to the reference first, then the static points of
        the last sweep in the slots left (at most `static_points`)."""
        c = self.config
        m = c.mpc
        rows, boxes = [], []
        horizon_s = m.horizon * m.dt
        for track in (self._movers.tracks if self._movers is not None else []):
            b = track.box
            if track.motion_state == MotionState.DYNAMIC or track.motion_state == MotionState.UNKNOWN:
                vx, vy = track.velocity.x, track.velocity.y
            else:
                vx = vy = 0.0
            # in range now or within the horizon: a car at 10 m/s is 8 m off less than a
            # second before it is here
            if closest_approach((b.center.x, b.center.y), (vx, vy), horizon_s, (state[0], state[1])) \
                    > c.obstacle_range_m + max(b.size.x, b.size.y):
                continue
            boxes.append(b)
            for x, y, r in footprint_discs((b.center.x, b.center.y), (b.size.x, b.size.y), b.yaw):
                rows.append((x, y, vx, vy, c.robot_radius_m + r + c.safety_margin_m))
        movers = np.array(rows).reshape(-1, 5)
        static = self._static_points(state, reference, now, ground_z, boxes)
        n_static = min(len(static), c.static_points, m.max_obstacles)
        movers = nearest_to(movers, reference, m.dt, m.max_obstacles - n_static)
        static = nearest_to(static, reference, m.dt, m.max_obstacles - len(movers))
        return np.vstack([movers, static])

    def _static_points(self, state: np.ndarray, reference: np.ndarray, now: float | None, ground_z: float,
                       boxes: list) -> np.ndarray:
        c = self.config
        if self._points is None or now is None or now - self._points[0] > c.points_timeout_s:
            return np.zeros((0, 5))
        pts = self._points[1]
        near = np.hypot(pts[:, 0] - state[0], pts[:, 1] - state[1]) <= c.static_range_m
        band = (pts[:, 2] >= ground_z + c.obstacle_z_m[0]) & (pts[:, 2] <= ground_z + c.obstacle_z_m[1])
        pts = pts[near & band]
        if boxes and len(pts):
            pts = pts[~in_boxes(pts, boxes, 0.3)]  # a mover's own returns: it is a barrier already
        if not len(pts):
            return np.zeros((0, 5))
        # one return per cell: the one nearest where the robot will be in the next seconds (its
        # last plan, else the reference: returns near the reference but off the robot's way
        # would let it round them into the rest of a wall)
        steps = max(2, int(round(c.static_horizon_s / c.mpc.dt)) + 1)
        plan = self.mpc.plan
        ahead = np.vstack([state[:2], (plan if plan is not None else reference)[:steps, :2]])
        gap = np.min(np.hypot(pts[:, None, 0] - ahead[None, :, 0], pts[:, None, 1] - ahead[None, :, 1]), axis=1)
        cells = np.floor(pts[:, :2] / c.static_cell_m).astype(np.int64)
        order = np.argsort(gap)
        # each cell as one int64 (x in the high half): np.unique on rows is ten times slower
        cells = cells[order]
        _, first = np.unique((cells[:, 0] << 32) + (cells[:, 1] & 0xFFFFFFFF), return_index=True)
        chosen = order[np.sort(first)][: c.static_points]
        d = c.robot_radius_m + c.static_margin_m
        return np.array([(p[0], p[1], 0.0, 0.0, d) for p in pts[chosen]]).reshape(-1, 5)


def closest_approach(position: tuple[float, float], velocity: tuple[float, float], seconds: float,
                     point: tuple[float, float]) -> float:
    """How near a mover moving on at constant velocity comes to `point` in the next `seconds`."""
    dx, dy = point[0] - position[0], point[1] - position[1]
    vv = velocity[0] ** 2 + velocity[1] ** 2
    t = 0.0 if vv < 1e-12 else min(max((dx * velocity[0] + dy * velocity[1]) / vv, 0.0), seconds)
    return math.hypot(dx - velocity[0] * t, dy - velocity[1] * t)


def nearest_to(rows: np.ndarray, reference: np.ndarray, dt: float, keep: int) -> np.ndarray:
    """The `keep` obstacle rows whose constant-velocity prediction comes nearest to the reference
    (by the gap to their safety disc), all of them if there are no more."""
    if len(rows) <= keep:
        return rows
    if keep <= 0:
        return rows[:0]
    t = dt * np.arange(len(reference))
    px = rows[:, None, 0] + rows[:, None, 2] * t[None]
    py = rows[:, None, 1] + rows[:, None, 3] * t[None]
    gap = np.hypot(px - reference[None, :, 0], py - reference[None, :, 1]).min(axis=1) - rows[:, 4]
    return rows[np.argsort(gap)[:keep]]
