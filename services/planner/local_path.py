"""The local path and reference trajectory (paper eq. 9–10): from the robot to a look-ahead
waypoint through the free space F of the local map, smooth, with headings, stamped in time.

1. **Free space.** An obstacle grid around the robot (`voxel_map.HashedVoxelMap.obstacle_grid`)
   is inflated by the robot's radius (a Euclidean distance transform), so the planner can
   treat the robot as a point.
2. **Path.** OMPL's Informed-RRT* (the official `ompl` wheel, new bindings: states are
   `space.allocState()` with `s[0] = x`) in the grid's bounds, for `time_budget_s`; if it
   finds nothing, RRT-Connect for the same budget (fast, not optimal). Start or goal inside an
   obstacle is a failure with that reason, not a search.
3. **Smoothing.** A cubic B-spline through the path (`scipy.interpolate.splprep`), sampled
   every `sample_step_m`; kept only if it stays in free space, else the straight-line path,
   densified, is used.
4. **Headings and time.** θ_i from each point's neighbours (central differences), a constant
   cruise speed slowed in tight turns (curvature), the reference X_g = [x, y, z, θ] resampled
   at `dt` (10 Hz).

Pure: a grid, a start and a goal in; a trajectory or a reason out.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from scipy import interpolate, ndimage


@dataclass
class LocalPlannerConfig:
    robot_radius_m: float = 0.4
    time_budget_s: float = 0.03  # Informed-RRT* is anytime: it spends all of it, improving the path
    goal_tolerance_m: float = 0.2
    speed_mps: float = 1.2
    min_speed_mps: float = 0.3
    lateral_accel_mps2: float = 0.8  # the speed in a turn of curvature k is sqrt(a / k) at most
    dt: float = 0.1
    sample_step_m: float = 0.1
    smoothing: float = 0.02  # splprep's s per point: how far the spline may leave the path (m²)
    search_margin_m: float = 0.2  # the search keeps this much (and a cell) more clearance: room to smooth
    max_deviation_m: float = 0.5  # farther than this from its path, the robot gets a new one
    # a robot found inside an obstacle's clearance (a wall seen only now, a pedestrian who
    # stepped close) leaves it by the shortest way, to free space at most this far
    escape_m: float = 0.6


GOAL_BLOCKED = "the look-ahead point is in an obstacle's clearance"


@dataclass
class LocalPlan:
    states: np.ndarray | None  # (N, 4) x, y, z, heading at `times`
    times: np.ndarray | None
    path: np.ndarray | None  # the planner's (N, 2) path before smoothing
    planner: str = ""
    solve_ms: float = 0.0
    smoothed: bool = False
    reason: str = ""
    curve: np.ndarray | None = None  # the (N, 2) smoothed path the states were stamped along

    @property
    def length_m(self) -> float:
        return 0.0 if self.curve is None or len(self.curve) < 2 else float(np.hypot(*np.diff(self.curve, axis=0).T).sum())

    @property
    def ok(self) -> bool:
        return self.states is not None


class FreeSpace:
    """An obstacle grid, inflated by the robot's radius: `free(x, y)` for a point."""

    def __init__(self, grid: np.ndarray, origin: tuple[float, float], cell_m: float, radius_m: float) -> None:
        self.origin = (float(origin[0]), float(origin[1]))
        self.cell_m = float(cell_m)
        grid = np.asarray(grid, bool)
        clearance = ndimage.distance_transform_edt(~grid) * cell_m if grid.any() else np.full(grid.shape, np.inf)
        self.free_grid = clearance > radius_m
        self.shape = grid.shape  # (rows = y, cols = x)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        x0, y0 = self.origin
        return x0, y0, x0 + self.shape[1] * self.cell_m, y0 + self.shape[0] * self.cell_m

    def free(self, x: float, y: float) -> bool:
        col = int((x - self.origin[0]) / self.cell_m)
        row = int((y - self.origin[1]) / self.cell_m)
        return 0 <= row < self.shape[0] and 0 <= col < self.shape[1] and bool(self.free_grid[row, col])

    def nearest_free(self, x: float, y: float, within_m: float) -> tuple[float, float] | None:
        """The centre of the nearest free cell within `within_m` of (x, y), or None."""
        reach = int(math.ceil(within_m / self.cell_m))
        col, row = int((x - self.origin[0]) / self.cell_m), int((y - self.origin[1]) / self.cell_m)
        r0, r1 = max(row - reach, 0), min(row + reach + 1, self.shape[0])
        c0, c1 = max(col - reach, 0), min(col + reach + 1, self.shape[1])
        rows, cols = np.nonzero(self.free_grid[r0:r1, c0:c1])
        if not len(rows):
            return None
        cx = self.origin[0] + (cols + c0 + 0.5) * self.cell_m
        cy = self.origin[1] + (rows + r0 + 0.5) * self.cell_m
        d = np.hypot(cx - x, cy - y)
        best = int(np.argmin(d))
        return (float(cx[best]), float(cy[best])) if d[best] <= within_m else None

    def free_points(self, points: np.ndarray) -> np.ndarray:
        cols = ((points[:, 0] - self.origin[0]) / self.cell_m).astype(int)
        rows = ((points[:, 1] - self.origin[1]) / self.cell_m).astype(int)
        inside = (rows >= 0) & (rows < self.shape[0]) & (cols >= 0) & (cols < self.shape[1])
        out = np.zeros(len(points), bool)
        out[inside] = self.free_grid[rows[inside], cols[inside]]
        return out


def plan_path(space: FreeSpace, start: tuple[float, float], goal: tuple[float, float], budget_s: float,
              tolerance_m: float) -> tuple[np.ndarray | None, str]:
    """OMPL Informed-RRT*, then RRT-Connect; the path (N, 2) and the planner that found it."""
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LOG_WARN)  # OMPL tells of every solve at INFO: ten times a second

    x0, y0, x1, y1 = space.bounds
    state_space = ob.RealVectorStateSpace(2)
    bounds = ob.RealVectorBounds(2)
    bounds.setLow(0, x0)
    bounds.setLow(1, y0)
    bounds.setHigh(0, x1)
    bounds.setHigh(1, y1)
    state_space.setBounds(bounds)
    info = ob.SpaceInformation(state_space)
    info.setStateValidityChecker(lambda s: space.free(s[0], s[1]))
    # check motions at half a cell: nothing thinner than a cell slips between two checks
    info.setStateValidityCheckingResolution(0.5 * space.cell_m / max(x1 - x0, y1 - y0))
    info.setup()
    a, b = state_space.allocState(), state_space.allocState()
    a[0], a[1] = start
    b[0], b[1] = goal
    for name, make in (("InformedRRTstar", og.InformedRRTstar), ("RRTConnect", og.RRTConnect)):
        problem = ob.ProblemDefinition(info)
        problem.setStartAndGoalStates(a, b, tolerance_m)
        problem.setOptimizationObjective(ob.PathLengthOptimizationObjective(info))
        planner = make(info)
        planner.setProblemDefinition(problem)
        planner.setup()
        status = planner.solve(budget_s)
        if bool(status) and problem.hasExactSolution():
            path = problem.getSolutionPath()
            points = np.array([(path.getState(i)[0], path.getState(i)[1]) for i in range(path.getStateCount())])
            return points, name
    return None, ""


def densify(points: np.ndarray, step_m: float) -> np.ndarray:
    out = [points[0]]
    for p, q in zip(points[:-1], points[1:], strict=True):
        n = max(1, int(math.ceil(float(np.hypot(*(q - p))) / step_m)))
        out += [p + (q - p) * (k / n) for k in range(1, n + 1)]
    return np.array(out)


def smooth(points: np.ndarray, space: FreeSpace, config: LocalPlannerConfig) -> tuple[np.ndarray, bool]:
    """A B-spline through the path if it stays free, else the densified path."""
    dense = densify(points, config.sample_step_m)
    if len(points) < 3:
        return dense, False
    keep = np.r_[True, np.hypot(*np.diff(points, axis=0).T) > 1e-6]
    points = points[keep]
    if len(points) < 3:
        return dense, False
    guide = densify(points, 0.5)  # knots every half metre: the spline follows the path's shape
    length = float(np.hypot(*np.diff(guide, axis=0).T).sum())
    u = np.linspace(0.0, 1.0, max(3, int(length / config.sample_step_m) + 1))
    # the smoothing spline first; where it cuts a corner into an obstacle's clearance, the
    # interpolating one (through every knot: closer to the path, still smooth)
    # heavy weights pin the ends: the trajectory starts at the robot and ends at the look-ahead
    # point without a kink where a loose spline end would be pulled back onto them
    weights = np.ones(len(guide))
    weights[[0, -1]] = 100.0
    for s in (config.smoothing * len(guide), 0.0):
        try:
            tck, _ = interpolate.splprep(guide.T, w=weights, s=s, k=min(3, len(guide) - 1))
        except (ValueError, TypeError):
            continue
        curve = np.stack(interpolate.splev(u, tck), axis=1)
        curve[0], curve[-1] = points[0], points[-1]
        if space.free_points(curve[1:-1]).all():
            return curve, True
    return dense, False


def headings(points: np.ndarray) -> np.ndarray:
    """θ_i from the neighbours: central differences inside, one-sided at the ends."""
    d = np.gradient(points, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def curvature(points: np.ndarray) -> np.ndarray:
    theta = np.unwrap(headings(points))
    ds = np.maximum(np.hypot(*np.gradient(points, axis=0).T), 1e-9)
    return np.abs(np.gradient(theta)) / ds


def stamp(points: np.ndarray, z: float, config: LocalPlannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """The reference at `dt`: cruise speed, slower where the path turns tightly."""
    segment = np.hypot(*np.diff(points, axis=0).T)
    kappa = curvature(points)
    speed = np.clip(np.sqrt(config.lateral_accel_mps2 / np.maximum(kappa, 1e-6)), config.min_speed_mps, config.speed_mps)
    t = np.r_[0.0, np.cumsum(segment / np.maximum(0.5 * (speed[:-1] + speed[1:]), 1e-6))]
    times = np.arange(0.0, t[-1] + 1e-9, config.dt)
    if times[-1] < t[-1]:
        times = np.r_[times, t[-1]]
    x, y = np.interp(times, t, points[:, 0]), np.interp(times, t, points[:, 1])
    theta = np.unwrap(headings(points))
    heading = np.interp(times, t, theta)
    heading = (heading + math.pi) % (2 * math.pi) - math.pi
    return np.stack([x, y, np.full_like(x, z), heading], axis=1), times


class LocalPlanner:
    def __init__(self, config: LocalPlannerConfig | None = None) -> None:
        self.config = config or LocalPlannerConfig()

    def plan(self, grid: np.ndarray, origin: tuple[float, float], cell_m: float, start: tuple[float, float],
             goal: tuple[float, float], z: float = 0.0) -> LocalPlan:
        c = self.config
        space = FreeSpace(grid, origin, cell_m, c.robot_radius_m)
        # the search sees obstacles fatter than the check, by a cell (its motions are checked
        # every few centimetres and can graze a corner of the clearance between two checks)
        # and by `search_margin_m`, the room the smoothing spline needs to stay free
        search = FreeSpace(grid, origin, cell_m, c.robot_radius_m + max(cell_m, c.search_margin_m))
        robot, escape = start, None
        if not space.free(*start):
            escape = space.nearest_free(*start, c.escape_m)
            if escape is None:
                return LocalPlan(None, None, None, reason="the robot stands in an obstacle's clearance")
            start = escape  # the search starts where the clearance is left
        if not space.free(*goal):
            return LocalPlan(None, None, None, reason=GOAL_BLOCKED)
        t = time.perf_counter()
        path, name = None, ""
        # a passage too narrow for the margin is searched with the bare clearance
        for free in ((search, space) if search.free(*start) and search.free(*goal) else (space,)):
            path, name = plan_path(free, start, goal, c.time_budget_s, c.goal_tolerance_m)
            if path is not None:
                break
        if path is not None and escape is not None:
            path = np.vstack([robot, path])  # out of the clearance first, the shortest way
        solve_ms = (time.perf_counter() - t) * 1e3
        if path is None:
            return LocalPlan(None, None, None, solve_ms=solve_ms, reason="no free path to the look-ahead point")
        # the search stops within `goal_tolerance_m` of the goal: its last state becomes the goal
        # (a short extra leg at some angle would be a kink)
        path = path.copy()
        path[-1] = goal
        def clear(states: np.ndarray) -> bool:
            free = space.free_points(states[:, :2])
            if escape is not None:  # the leg out of the clearance is the only way out of it
                free |= np.hypot(states[:, 0] - robot[0], states[:, 1] - robot[1]) <= c.escape_m + cell_m
            return bool(free.all())

        curve, smoothed = (densify(path, c.sample_step_m), False) if escape is not None else smooth(path, space, c)
        states, times = stamp(curve, z, c)
        if smoothed and not clear(states):
            # the 10 Hz chords of the spline cut a corner into the clearance: the straight path
            curve, smoothed = densify(path, c.sample_step_m), False
            states, times = stamp(curve, z, c)
        if not clear(states):
            return LocalPlan(None, None, path, name, round(solve_ms, 2), reason="the trajectory leaves free space")
        return LocalPlan(states, times, path, name, round(solve_ms, 2), smoothed, curve=curve)

    def straight(self, grid: np.ndarray, origin: tuple[float, float], cell_m: float, start: tuple[float, float],
                 goal: tuple[float, float], z: float = 0.0) -> LocalPlan:
        """The straight line from start to a goal a few metres off (a step out of a car's way),
        when it is free; else the search's plan (`plan`)."""
        c = self.config
        curve = densify(np.array([start, goal], float), c.sample_step_m)
        if FreeSpace(grid, origin, cell_m, c.robot_radius_m).free_points(curve).all():
            states, times = stamp(curve, z, c)
            return LocalPlan(states, times, curve[[0, -1]], "straight", 0.0, curve=curve)
        return self.plan(grid, origin, cell_m, start, goal, z)

    def resume(self, previous: LocalPlan, grid: np.ndarray, origin: tuple[float, float], cell_m: float,
               here: tuple[float, float], z: float = 0.0) -> tuple[LocalPlan | None, str]:
        """The rest of an earlier plan, from the robot's nearest point on it, stamped afresh —
        or None and why not: the robot strayed more than `max_deviation_m` from it, or what is
        left of it is no longer free (something new stands on it). A new search each cycle would
        hand the controller a new, randomly different path ten times a second."""
        c = self.config
        curve = previous.curve
        if curve is None or len(curve) < 2:
            return None, "no earlier path"
        gaps = np.hypot(curve[:, 0] - here[0], curve[:, 1] - here[1])
        nearest = int(np.argmin(gaps))
        if gaps[nearest] > c.max_deviation_m:
            return None, f"the robot is {gaps[nearest]:.2f} m off its path"
        rest = curve[nearest:]
        if len(rest) < 2:
            return None, "the path is used up"
        space = FreeSpace(grid, origin, cell_m, c.robot_radius_m)
        if not space.free_points(rest).all():
            return None, "the path ahead is blocked"
        states, times = stamp(rest, z, c)
        return LocalPlan(states, times, previous.path, previous.planner, 0.0, previous.smoothed, curve=rest), ""
