"""The global route (paper §III-D2): the waypoints W from the robot to its goal.

If the goal is connected to the robot through the ego-trajectory graph (the ego nodes and the
`ego_ego` edges the graph service keeps: ground the robot has driven), the route is Dijkstra
over it, unless the footpaths are much shorter (`GlobalPlanner.max_detour`); otherwise it is a
route over the offline map's footpath network. Each source is a
`Router`, tried in order by `GlobalPlanner`; an external routing service (a web maps API)
plugs in as one more `Router` through `ExternalRouting` without the planner depending on any.

A way found blocked (the local planner could not pass a segment) is remembered: the routers
leave its edges out from then on, and the next plan goes around.

Pure: graph nodes and edges, the map's network, positions in; routes out.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely

from shared.messages import GraphEdge, GraphNode, NodeKind
from shared.world.model import WalkNetwork

EGO_EGO = "ego_ego"
SEEN_FROM = "seen_from"
XY = tuple[float, float]


@dataclass
class Route:
    waypoints: np.ndarray  # (N, 2) map frame, start first
    length_m: float
    source: str  # which router: "trajectory", "road_network", or an external one's name
    via: list = field(default_factory=list)  # the graph nodes it passes


def polyline_length(points: np.ndarray) -> float:
    return float(np.hypot(*np.diff(points, axis=0).T).sum()) if len(points) > 1 else 0.0


class Router(ABC):
    name: str

    @abstractmethod
    def route(self, start: XY, goal: XY, goal_node: str | None = None) -> Route | None:
        """A route, or None when this source cannot join the two."""

    def block(self, a: XY, b: XY) -> None:  # noqa: B027 (a router may have nothing to block)
        """The segment from a to b cannot be passed."""


class TrajectoryRouter(Router):
    """Dijkstra over the ground the robot has driven. The start joins the trail at its nearest
    ego node within `join_m`; the goal at the ego node it was seen from (an object's
    `seen_from` edge) or its nearest within `join_m`."""

    name = "trajectory"

    def __init__(self, nodes: Mapping[str, GraphNode], edges: Iterable[GraphEdge], join_m: float = 6.0) -> None:
        self.join_m = join_m
        self.graph = nx.Graph()
        self.seen_from: dict[str, str] = {}
        for node in nodes.values():
            if node.kind == NodeKind.EGO:
                self.graph.add_node(node.id, xy=(node.position.x, node.position.y))
        for edge in edges:
            if edge.kind == EGO_EGO and edge.source in self.graph and edge.target in self.graph:
                self.graph.add_edge(edge.source, edge.target, length=edge.weight)
            elif edge.kind == SEEN_FROM and edge.target in self.graph:
                self.seen_from[edge.source] = edge.target
        self._ids = list(self.graph.nodes)
        self._xy = np.array([self.graph.nodes[n]["xy"] for n in self._ids]).reshape(-1, 2)

    def nearest(self, xy: XY) -> tuple[str, float] | None:
        if not self._ids:
            return None
        d = np.hypot(self._xy[:, 0] - xy[0], self._xy[:, 1] - xy[1])
        k = int(np.argmin(d))
        return self._ids[k], float(d[k])

    def route(self, start: XY, goal: XY, goal_node: str | None = None) -> Route | None:
        first = self.nearest(start)
        if first is None or first[1] > self.join_m:
            return None
        last: tuple[str, float] | None = None
        if goal_node is not None and goal_node in self.seen_from:
            ego = self.seen_from[goal_node]
            x, y = self.graph.nodes[ego]["xy"]
            last = (ego, math.hypot(x - goal[0], y - goal[1]))
        near = self.nearest(goal)
        if near is not None and near[1] <= self.join_m and (last is None or near[1] < last[1]):
            last = near
        if last is None or last[1] > max(self.join_m, 30.0):  # the object was seen from afar: still the trail
            return None
        try:
            via = nx.shortest_path(self.graph, first[0], last[0], weight="length")
        except (nx.NetworkXNoPath, nx.NodeNotFound):
            return None
        points = np.array([start, *(self.graph.nodes[n]["xy"] for n in via), goal], float)
        return Route(points, polyline_length(points), self.name, via)

    def block(self, a: XY, b: XY) -> None:
        """Leave out the trail edges that pass within 1 m of the blocked segment."""
        for u, v in list(self.graph.edges):
            pu, pv = np.array(self.graph.nodes[u]["xy"]), np.array(self.graph.nodes[v]["xy"])
            if _segment_distance(pu, pv, np.array(a), np.array(b)) < 1.0:
                self.graph.remove_edge(u, v)


class MapRouter(Router):
    """Shortest path over the offline map's footpath network (`shared.world.WalkNetwork`)."""

    name = "road_network"

    def __init__(self, network: WalkNetwork) -> None:
        self.network = network

    def route(self, start: XY, goal: XY, goal_node: str | None = None) -> Route | None:
        if len(self.network) == 0:
            return None
        try:
            polyline, length = self.network.shortest_path(tuple(start), tuple(goal))
        except nx.NetworkXNoPath:
            return None
        points = np.array([start, *polyline, goal], float)
        points = points[np.r_[True, np.hypot(*np.diff(points, axis=0).T) > 1e-6]]  # drop repeats
        return Route(points, polyline_length(points), self.name)

    def block(self, a: XY, b: XY) -> None:
        """Remove the network edges the blocked segment lies on (a copy: the map stays as loaded)."""
        graph = self.network.graph.copy()
        for u, v, data in list(graph.edges(data=True)):
            line = data.get("geometry")
            coords = (np.asarray(line.coords, float)[:, :2] if line is not None else
                      np.array([[graph.nodes[n]["x"], graph.nodes[n]["y"]] for n in (u, v)]))
            for p, q in zip(coords[:-1], coords[1:], strict=True):
                if _segment_distance(p, q, np.array(a), np.array(b)) < 1.0:
                    graph.remove_edge(u, v)
                    break
        self.network = WalkNetwork(graph)


class ExternalRouting(ABC):
    """A routing service outside the robot (a web maps API): WGS84 in, WGS84 polyline out.
    None of them ships with the project; implement this and pass it to `ExternalRouter`."""

    name: str

    @abstractmethod
    def route(self, start_latlon: tuple[float, float], goal_latlon: tuple[float, float]) -> list[tuple[float, float]] | None:
        """The route as (lat, lon) points, or None."""


class ExternalRouter(Router):
    def __init__(self, service: ExternalRouting, frame) -> None:
        self.service = service
        self.frame = frame
        self.name = service.name

    def route(self, start: XY, goal: XY, goal_node: str | None = None) -> Route | None:
        (lat0, lon0, _), (lat1, lon1, _) = self.frame.to_wgs84(*start), self.frame.to_wgs84(*goal)
        latlon = self.service.route((float(lat0), float(lon0)), (float(lat1), float(lon1)))
        if not latlon:
            return None
        xy = self.frame.xy_from_lonlat(np.array([[lon, lat] for lat, lon in latlon], float))
        points = np.vstack([start, xy, goal])
        return Route(points, polyline_length(points), self.name)


def suspect_route(length_m: float, straight_m: float, ratio: float = 20.0, floor_m: float = 10.0) -> bool:
    """Whether a route is so much longer than the straight line to its goal (`ratio` times it,
    the line taken as at least `floor_m`) that something is more likely wrong than the streets
    winding: a planner on another map than the robot's (234 km for a goal 91 m away), a goal
    across water. Worth a warning with both numbers, not a refusal: the route may be right."""
    return length_m > ratio * max(straight_m, floor_m)


class GlobalPlanner:
    def __init__(self, routers: Sequence[Router], max_detour: float = 1.25, detour_slack_m: float = 10.0) -> None:
        self.routers = list(routers)
        self.max_detour = max_detour
        self.detour_slack_m = detour_slack_m

    def plan(self, start: XY, goal: XY, goal_node: str | None = None) -> Route | None:
        """The first router's route that exists, in order (the trajectory graph first), unless
        it is more than `max_detour` times the shortest of them (plus `detour_slack_m`): the
        ground the robot drove is known to be passable, but its trail may join two places the
        long way round (an exploration's loop), and a 280 m loop for a 100 m walk across a
        square is not worth that (nor, in the benchmark, 147 m of trail for a 91 m walk: a
        quarter more and 10 m is what known ground is worth)."""
        routes = [route for router in self.routers if (route := router.route(start, goal, goal_node)) is not None]
        if not routes:
            return None
        shortest = min(route.length_m for route in routes)
        return next(route for route in routes if route.length_m <= self.max_detour * shortest + self.detour_slack_m)

    def block(self, a: XY, b: XY) -> None:
        for router in self.routers:
            router.block(a, b)


class Approach:
    """Where to stop for a target: the target itself, unless it lies inside a building's
    footprint (a building goal is its centre, and an object may be mapped inside a wall): then
    the point of the footprint grown by `margin_m` nearest to the target, the first one outside
    every footprint (adjoining buildings share walls). Given the robot's position (`toward`,
    for a building goal: any side of it is the building), the point nearest the robot instead:
    the robot stops on its own side rather than walking round to the side nearest the centre."""

    def __init__(self, footprints: Sequence, margin_m: float = 1.0) -> None:
        self.footprints = list(footprints)
        self.tree = shapely.STRtree(self.footprints)
        self.hull_tree = shapely.STRtree([f.convex_hull for f in self.footprints])
        self.margin_m = margin_m

    def __call__(self, target: XY, toward: XY | None = None) -> tuple[XY, bool]:
        """The point to drive to, and whether it was moved out of a footprint."""
        point = shapely.Point(target)
        inside = self.tree.query(point, predicate="within")
        if not len(inside) and toward is not None:
            # a building goal whose centre lies outside its own outline (a U-shaped station's,
            # in its courtyard, where no path may go): the building whose convex hull holds it
            # and whose centre it is (a goal beside a wall of it, in the hull, is that spot)
            inside = [i for i in self.hull_tree.query(point, predicate="within")
                      if self.footprints[int(i)].centroid.distance(point) <= 1.0]
        if not len(inside):
            return (float(target[0]), float(target[1])), False
        footprint = self.footprints[int(inside[0])]
        ring = shapely.union_all([footprint.buffer(self.margin_m)] + [self.footprints[int(i)].buffer(self.margin_m)
                                  for i in self.tree.query(footprint.buffer(self.margin_m), predicate="intersects")])
        # the grown outline, nearest first; the first candidate not inside any footprint wins
        outline = ring.exterior if hasattr(ring, "exterior") else max(ring.geoms, key=lambda g: g.area).exterior
        near = shapely.Point(toward) if toward is not None else point
        candidates = [shapely.Point(shapely.shortest_line(outline, near).coords[0])]
        coords = np.asarray(outline.segmentize(1.0).coords)
        order = np.argsort(np.hypot(coords[:, 0] - near.x, coords[:, 1] - near.y))
        candidates += [shapely.Point(coords[i]) for i in order]
        for c in candidates:
            if not len(self.tree.query(c, predicate="within")):
                return (float(c.x), float(c.y)), True
        return (float(target[0]), float(target[1])), False


def _segment_distance(p: np.ndarray, q: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance between segments pq and ab (0 if they cross)."""
    def point_segment(x, s, t):
        d = t - s
        u = 0.0 if not d.any() else float(np.clip(np.dot(x - s, d) / np.dot(d, d), 0.0, 1.0))
        return float(np.hypot(*(s + u * d - x)))

    def cross(o, s, t):
        return (s[0] - o[0]) * (t[1] - o[1]) - (s[1] - o[1]) * (t[0] - o[0])

    if cross(p, q, a) * cross(p, q, b) < 0 and cross(a, b, p) * cross(a, b, q) < 0:
        return 0.0
    return min(point_segment(p, a, b), point_segment(q, a, b), point_segment(a, p, q), point_segment(b, p, q))
