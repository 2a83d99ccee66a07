"""Exploration before the tasks: a coverage route over the walking network of an area.

The robot explores its area before it is given any goal, as the paper's robot explored its
campus: what it maps depends on the map and the area alone, never on the tasks that follow
(change a task and the exploration is byte for byte the same). The route brings every
walkable edge of the area within `cover_m` of the robot at least once: the camera and the
LiDAR see that far to either side, so one pass along a road also sees its far pavement, and
two pavements of one street need not both be driven.

How the route is made (deterministic: the same map and area give the same route):
1. Sample every walkable edge inside the area every `sample_m`; each sample stands for that
   much of the area's network.
2. From the node nearest the area's centre, repeatedly go to the nearest end (by walking
   distance) of an edge that still has an unseen sample, and drive that edge to its other end;
   every sample within `cover_m` of what was driven is seen. Adjacent unseen edges cost
   nothing to reach, so the route runs on along unseen streets and doubles back only where a
   street ends or everything near is seen.
3. Stop when every sample is seen (or cannot be reached), or when the route is `max_m` long.

`CoverageRoute` reports the route's length against the area's total edge length (the length of
one pass over every edge: a route that drove every edge twice would be twice it) and the
fraction of the area's edges seen.

Pure: no clock, no I/O. The area is given in WGS84 (`ExploreArea`) and turned into the
world's ENU frame by `area_polygon`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree
from shapely.geometry import Point, Polygon

from shared.world.model import WalkNetwork

ToEnu = Callable[[float, float], Sequence[float]]

# a near neighbourhood searched first: most next edges are a few streets away, and a search
# cut at this distance is far cheaper than one over the whole city
NEAR_SEARCH_M = 250.0


class ExploreArea(BaseModel):
    """The area an exploration covers: a circle (`radius_m` round `centre`, or round the map's
    origin), a polygon (`polygon`, its ring as (lat, lon) pairs), or neither: the whole map."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    centre: tuple[float, float] | None = Field(None, description="(lat, lon) of a circle's centre; default the "
                                                                 "map's origin")
    radius_m: float | None = Field(None, gt=0, le=100_000.0, description="a circle of this radius")
    polygon: list[tuple[float, float]] | None = Field(None, min_length=3, max_length=100_000,
                                                      description="a polygon's ring, (lat, lon) pairs")

    @model_validator(mode="after")
    def _one_shape(self) -> ExploreArea:
        if self.polygon is not None and (self.radius_m is not None or self.centre is not None):
            raise ValueError("an area is a circle (radius_m, centre) or a polygon, not both")
        if self.centre is not None and self.radius_m is None:
            raise ValueError("a circle's centre needs its radius_m")
        for lat, lon in ([self.centre] if self.centre else []) + list(self.polygon or []):
            if not (-90 <= lat <= 90 and -180 <= lon <= 180):
                raise ValueError(f"({lat}, {lon}) is not a latitude and longitude")
        return self

    def describe(self) -> str:
        if self.polygon is not None:
            return f"a polygon of {len(self.polygon)} points"
        if self.radius_m is not None:
            where = f"({self.centre[0]:.5f}, {self.centre[1]:.5f})" if self.centre else "the map's origin"
            return f"{self.radius_m:.0f} m round {where}"
        return "the whole map"


def area_polygon(area: ExploreArea, to_enu: ToEnu, bounds: tuple[float, float, float, float] | None = None) -> Polygon:
    """The area in the world's ENU frame. `bounds` (min x, min y, max x, max y): the whole map,
    for an area that names no shape."""
    if area.polygon is not None:
        ring = [tuple(to_enu(lat, lon)[:2]) for lat, lon in area.polygon]
        shape = Polygon(ring)
        return shape if shape.is_valid else shapely.make_valid(shape).buffer(0)
    if area.radius_m is not None:
        cx, cy = to_enu(*area.centre)[:2] if area.centre else (0.0, 0.0)
        return Point(float(cx), float(cy)).buffer(area.radius_m, quad_segs=32)
    if bounds is None:
        raise ValueError("the whole map needs the map's bounds")
    return shapely.box(*bounds)


@dataclass(frozen=True)
class CoverageRoute:
    points: np.ndarray  # (N, 2) ENU metres, from the start on
    length_m: float
    edges_m: float  # the area's walkable edges, their total length (one pass over each)
    seen_m: float  # of them, within cover_m of the route
    cover_m: float
    capped: bool  # stopped at max_m with edges left unseen
    unreachable_m: float = 0.0  # edges in the area not joined to the network the robot is on
    legs: int = 0
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def seen_fraction(self) -> float:
        return self.seen_m / self.edges_m if self.edges_m > 0 else 1.0

    def summary(self) -> dict[str, Any]:
        return {"route_m": round(self.length_m, 1), "edges_m": round(self.edges_m, 1),
                "route_over_edges": round(self.length_m / self.edges_m, 3) if self.edges_m > 0 else None,
                "edges_seen": round(self.seen_fraction, 4), "cover_m": self.cover_m, "capped": self.capped,
                "unreachable_m": round(self.unreachable_m, 1), "legs": self.legs}


def _samples(walk: WalkNetwork, area: Polygon, sample_m: float):
    """Points along every edge inside the area: (M, 2) points, each one's edge index and the
    length it stands for; and the edges as (u, v) in the graph's own order."""
    keys, geoms = [], []
    for u, v, d in walk.edges():
        keys.append((u, v))
        geoms.append(d["geometry"])
    if not keys:
        return np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), keys
    geoms_arr = np.array(geoms, dtype=object)
    shapely.prepare(area)
    hit = np.flatnonzero(shapely.intersects(geoms_arr, area))
    pieces = shapely.intersection(geoms_arr[hit], area)
    points, owner, weight = [], [], []
    for i, piece in zip(hit, pieces, strict=True):
        for line in getattr(piece, "geoms", [piece]):
            if line.geom_type != "LineString" or line.length <= 0:
                continue
            n = max(1, math.ceil(line.length / sample_m))
            at = (np.arange(n) + 0.5) * (line.length / n)
            xy = shapely.get_coordinates(shapely.line_interpolate_point(line, at))
            points.append(xy)
            owner.append(np.full(n, i))
            weight.append(np.full(n, line.length / n))
    if not points:
        return np.zeros((0, 2)), np.zeros(0, int), np.zeros(0), keys
    return np.concatenate(points), np.concatenate(owner), np.concatenate(weight), keys


def _densify(polyline: np.ndarray, step_m: float) -> np.ndarray:
    if len(polyline) < 2:
        return polyline
    out = [polyline[:1]]
    for a, b in zip(polyline[:-1], polyline[1:], strict=True):
        n = max(1, math.ceil(math.dist(a, b) / step_m))
        out.append(a + (b - a) * (np.arange(1, n + 1)[:, None] / n))
    return np.concatenate(out)


def coverage_route(walk: WalkNetwork, area: Polygon, cover_m: float = 12.0, max_m: float | None = None,
                   sample_m: float = 4.0, start_xy: tuple[float, float] | None = None) -> CoverageRoute:
    """A route over `walk` (the network the robot is on: one connected component) that brings
    every edge inside `area` within `cover_m` of the robot; at most about `max_m` long (the
    last leg is cut there). Starts at the node nearest `start_xy` (default: the area's centre)."""
    if cover_m <= 0 or sample_m <= 0:
        raise ValueError("cover_m and sample_m must be positive")
    params = {"cover_m": cover_m, "max_m": max_m, "sample_m": sample_m}
    samples, owner, weight, keys = _samples(walk, area, sample_m)
    edges_m = float(weight.sum())
    if len(walk) == 0 or not len(samples):
        return CoverageRoute(np.zeros((0, 2)), 0.0, edges_m, 0.0, cover_m, False, params=params)
    nodes = list(walk.graph.nodes)
    index = {n: i for i, n in enumerate(nodes)}
    eu = np.array([index[u] for u, _ in keys])
    ev = np.array([index[v] for _, v in keys])
    lengths = np.array([walk.graph.edges[u, v]["length_m"] for u, v in keys], dtype=float)
    # a zero-length edge would vanish from a sparse matrix: a millimetre keeps it
    w = np.maximum(lengths, 1e-3)
    matrix = csr_matrix((np.r_[w, w], (np.r_[eu, ev], np.r_[ev, eu])), shape=(len(nodes), len(nodes)))
    tree = cKDTree(samples)
    unseen = np.ones(len(samples), bool)
    unseen_per_edge = np.bincount(owner, minlength=len(keys))

    def see(polyline: np.ndarray) -> None:
        hits = tree.query_ball_point(_densify(polyline, 2.0), r=cover_m)
        for i in {j for group in hits for j in group}:
            if unseen[i]:
                unseen[i] = False
                unseen_per_edge[owner[i]] -= 1

    sx, sy = start_xy if start_xy is not None else (area.centroid.x, area.centroid.y)
    here = index[walk.nearest_node(sx, sy)]
    points: list[np.ndarray] = [np.array([walk.node_xy(nodes[here])], dtype=float)]
    see(points[0])
    length, capped, legs = 0.0, False, 0

    while unseen_per_edge.any():
        if max_m is not None and length >= max_m:
            capped = True
            break
        todo = np.flatnonzero(unseen_per_edge > 0)
        best = None
        for limit in (NEAR_SEARCH_M, np.inf):
            dist, pred = dijkstra(matrix, indices=here, return_predecessors=True, limit=limit)
            cost = np.minimum(dist[eu[todo]], dist[ev[todo]])
            if np.isfinite(cost).any():
                k = int(np.argmin(cost))  # ties: the edge first in the graph's order
                best = todo[k]
                break
        if best is None:  # what is left cannot be reached from the robot's network
            break
        near, far = (eu[best], ev[best]) if dist[eu[best]] <= dist[ev[best]] else (ev[best], eu[best])
        chain = [near]
        while chain[-1] != here:
            chain.append(int(pred[chain[-1]]))
        chain.reverse()
        chain.append(int(far))
        leg = [np.asarray(walk._edge_coords(nodes[a], nodes[b]), dtype=float) for a, b in zip(chain, chain[1:], strict=False)]
        leg_xy = np.concatenate([part[1:] for part in leg]) if leg else np.zeros((0, 2))
        leg_xy = np.concatenate([points[-1][-1:], leg_xy])
        step = np.hypot(*np.diff(leg_xy, axis=0).T)
        if max_m is not None and length + step.sum() > max_m:
            # cut the leg where the route reaches max_m
            cum = np.cumsum(step)
            cut = int(np.searchsorted(cum, max_m - length)) + 1
            leg_xy = leg_xy[:cut + 1]
            capped = True
        see(leg_xy)
        points.append(leg_xy[1:])
        length += float(np.hypot(*np.diff(leg_xy, axis=0).T).sum())
        here = int(far)
        legs += 1
        if capped:
            break
    route = np.concatenate(points)
    keep = np.r_[True, np.hypot(*np.diff(route, axis=0).T) > 1e-6] if len(route) > 1 else np.ones(len(route), bool)
    route = route[keep]
    seen_m = float(weight[~unseen].sum())
    left = unseen_per_edge > 0
    unreachable = 0.0 if capped else float(weight[left[owner] & unseen].sum())
    return CoverageRoute(route, length, edges_m, seen_m, cover_m, capped and bool(unseen.any()), unreachable, legs,
                         params)


def seen_by(route: np.ndarray, walk: WalkNetwork, area: Polygon, cover_m: float, sample_m: float = 4.0) -> float:
    """The fraction of the area's edges (by length) that came within `cover_m` of `route` (a
    trail as it was driven, say)."""
    samples, _, weight, _ = _samples(walk, area, sample_m)
    if not len(samples):
        return 1.0
    if len(route) == 0:
        return 0.0
    near, _ = cKDTree(_densify(np.asarray(route, float), 2.0)).query(samples, distance_upper_bound=cover_m)
    return float(weight[np.isfinite(near)].sum() / weight.sum())
