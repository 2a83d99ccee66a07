"""Keeping to the side of a street shared with cars.

Where a street has no sidewalk of its own, the walking network runs down the road's
centreline, which is where the cars drive: a route along it has the robot walk in the lane
for a whole block, and a car coming from behind or ahead meets it there (the waits at the kerb
are for crossing a lane, not for walking in one). A pedestrian keeps to the side: so does the
route. Each stretch of it that runs along a road (within `on_road_m` of its centreline and
within `max_angle_deg` of its direction) is moved `side_m` to the right of the way the robot
goes, or less where a building stands there (the offset tried in steps down to `min_side_m`,
the robot's clearance kept from every footprint), ramping in and out over `ramp_m` so the
route does not step sideways. Crossings (across the road), the route's ends and streets too
narrow to step aside in are left as they are.

Pure: the road centrelines and building footprints in; waypoints in, waypoints out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from services.planner.local_path import densify


@dataclass
class KerbsideConfig:
    enabled: bool = True
    on_road_m: float = 1.5  # a waypoint this near a road's centreline is on it
    max_angle_deg: float = 30.0  # and runs along it if the route is within this of its direction
    side_m: float = 2.5  # how far to the right it moves (a car's half-width 0.9 m, the robot's radius, a margin)
    min_side_m: float = 1.5  # less than this does not take the robot out of the car's way: left as it is
    clearance_m: float = 0.8  # kept from every building footprint
    ramp_m: float = 3.0  # the offset grows and shrinks over this much of the route
    step_m: float = 1.0  # the route is looked at every this many metres
    keep_ends_m: float = 2.0  # the first and last metres (the robot, the goal) are not moved
    min_stretch_m: float = 8.0  # a shorter stretch along a road (a crossing's corner) is left as it is


def centrelines(network) -> list[shapely.LineString]:
    """A road network's (`shared.world.WalkNetwork`) edges as lines."""
    return [data["geometry"] for _, _, data in network.edges()]


class Kerbside:
    def __init__(self, roads: Sequence[shapely.LineString], footprints: Sequence, config: KerbsideConfig | None = None
                 ) -> None:
        self.config = config or KerbsideConfig()
        self.roads = list(roads)
        self.road_tree = shapely.STRtree(self.roads) if self.roads else None
        self.footprints = list(footprints)
        self.building_tree = shapely.STRtree(self.footprints) if self.footprints else None

    def in_road(self, points: np.ndarray, within_m: float) -> np.ndarray:
        """Which of (N, 2) points lie within `within_m` of a road's centreline (bool (N,))."""
        points = np.asarray(points, float).reshape(-1, 2)
        inside = np.zeros(len(points), bool)
        if self.road_tree is not None and len(points):
            hits = self.road_tree.query(shapely.points(points), predicate="dwithin", distance=within_m)
            inside[hits[0]] = True
        return inside

    def road_directions(self, x: float, y: float, within_m: float, half_window_m: float = 1.0) -> list[tuple[float, float]]:
        """The unit directions (ux, uy) of the road centrelines within `within_m` of (x, y), each
        taken over `half_window_m` either side of the centreline's point nearest to it."""
        if self.road_tree is None:
            return []
        point = shapely.Point(x, y)
        out = []
        for j in self.road_tree.query(point, predicate="dwithin", distance=within_m):
            road = self.roads[int(j)]
            u = road.project(point)
            a, b = road.interpolate(max(u - half_window_m, 0.0)), road.interpolate(min(u + half_window_m, road.length))
            dx, dy = b.x - a.x, b.y - a.y
            if (n := math.hypot(dx, dy)) > 1e-9:
                out.append((dx / n, dy / n))
        return out

    def __call__(self, waypoints: np.ndarray) -> np.ndarray:
        """The route with its stretches along roads moved to the side; (N, 2) in and out."""
        c = self.config
        points = np.asarray(waypoints, float)
        if not c.enabled or self.road_tree is None or len(points) < 2:
            return points
        dense = densify(points, c.step_m)
        s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(dense, axis=0).T))]
        heading = np.gradient(dense, axis=0)
        heading /= np.maximum(np.hypot(heading[:, 0], heading[:, 1]), 1e-9)[:, None]
        right = np.c_[heading[:, 1], -heading[:, 0]]
        along = self._along_a_road(dense, heading) & (s >= c.keep_ends_m) & (s <= s[-1] - c.keep_ends_m)
        along = self._long_stretches(along, s)
        if not along.any():
            return points
        # the offset each point can take (a building may stand beside the road), then ramped:
        # no point moves more than its neighbours `ramp_m` away allow
        offset = np.where(along, [self._room(p, r) if a else 0.0 for p, r, a in zip(dense, right, along, strict=True)],
                          0.0)
        offset = self._ramp(offset, s)
        moved = dense + right * offset[:, None]
        keep = np.r_[True, np.hypot(*np.diff(moved, axis=0).T) > 1e-6]
        return moved[keep]

    def _along_a_road(self, points: np.ndarray, heading: np.ndarray) -> np.ndarray:
        c = self.config
        cos_max = math.cos(math.radians(c.max_angle_deg))
        return np.array([any(abs(dx * h[0] + dy * h[1]) >= cos_max
                             for dx, dy in self.road_directions(float(p[0]), float(p[1]), c.on_road_m, 0.5))
                         for p, h in zip(points, heading, strict=True)], bool).reshape(len(points))

    def _long_stretches(self, along: np.ndarray, s: np.ndarray) -> np.ndarray:
        """`along` less its runs shorter than `min_stretch_m`."""
        out = along.copy()
        edges = np.flatnonzero(np.diff(np.r_[0, along.astype(np.int8), 0]))
        for start, end in zip(edges[::2], edges[1::2], strict=True):  # runs [start, end)
            if s[end - 1] - s[start] < self.config.min_stretch_m:
                out[start:end] = False
        return out

    def _room(self, point: np.ndarray, right: np.ndarray) -> float:
        """The largest offset to the right, from `side_m` down in half-metre steps, whose point
        and the way to it keep the clearance from every building; 0 if none reaches `min_side_m`."""
        c = self.config
        if self.building_tree is None:
            return c.side_m
        side = c.side_m
        while side >= c.min_side_m - 1e-9:
            way = shapely.LineString([point, point + right * side])
            if not len(self.building_tree.query(way, predicate="dwithin", distance=c.clearance_m)):
                return side
            side -= 0.5
        return 0.0

    def _ramp(self, offset: np.ndarray, s: np.ndarray) -> np.ndarray:
        """Each offset at most what every point's offset allows at its distance, falling to 0
        over `ramp_m`: a stretch that cannot step aside pulls its neighbours in, and the
        route eases out of the lane and back."""
        c = self.config
        # a point between stretches that cannot move aside (0) limits the others: min over
        # the window of (its offset + the slope times the distance)
        slope = c.side_m / c.ramp_m
        out = offset.copy()
        for i in range(len(offset)):
            window = np.abs(s - s[i]) <= c.ramp_m
            out[i] = float(np.min(offset[window] + slope * np.abs(s[window] - s[i])))
        return out
