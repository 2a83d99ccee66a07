"""What the simulated world holds, in the local ENU frame (x east, y north, z up, metres; yaw
counter-clockwise from east). Plain data plus the network queries the simulator, the task
generator and the scorer need; nothing here reads files or knows about Zenoh.
"""

from __future__ import annotations

import heapq
import math
import re
from collections.abc import Callable, Hashable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal, NamedTuple

import networkx as nx
import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import MultiPolygon, Point, Polygon
from shapely.ops import substring

from shared.geodesy import EnuFrame
from shared.world.labels import Category, category_for_tags

XY = tuple[float, float]


@dataclass(frozen=True, eq=False)
class Building:
    """A building footprint. `names` holds every name tag the map has (`name`, `name:en`,
    `name:fi`, `alt_name`, ...); `kind` is the OSM `building` value, or what the building is
    used for (`amenity`, `tourism`, ...) where that value is only `yes`."""

    id: str
    name: str | None
    names: dict[str, str]
    kind: str
    height_m: float
    footprint: Polygon | MultiPolygon
    centroid_latlon: tuple[float, float]
    min_height_m: float = 0.0
    osm_tags: dict[str, str] = field(default_factory=dict)

    @property
    def centroid_xy(self) -> XY:
        c = self.footprint.centroid
        return (c.x, c.y)

    def has_name(self, text: str) -> bool:
        t = text.strip().casefold()
        return any(t == n.casefold() for n in self.names.values())


@dataclass(frozen=True, eq=False)
class MapObject:
    """A small static object. `position` is the centre of the primitive's base (z = the base's
    height above the ground, 0 for most); `size` is `(l, w, h)` with l along `yaw`.
    `indoor` marks a map object whose point lies inside a building footprint."""

    id: str
    category: str
    label: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float
    source: Literal["map", "synthetic"]
    osm_tags: dict[str, str] = field(default_factory=dict)
    name: str | None = None
    indoor: bool = False

    def footprint(self) -> Polygon:
        """The primitive's ground rectangle."""
        return box_footprint(self.position[0], self.position[1], self.size[0], self.size[1], self.yaw)


def box_footprint(x: float, y: float, length: float, width: float, yaw: float) -> Polygon:
    c, s = math.cos(yaw), math.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    corners = [(hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)]
    return Polygon([(x + c * a - s * b, y + s * a + c * b) for a, b in corners])


class EdgePoint(NamedTuple):
    """A point on the network: on edge (u, v), `along_m` from u, `distance` from the query."""

    point: XY
    distance: float
    u: Hashable
    v: Hashable
    along_m: float


class WalkNetwork:
    """An undirected networkx graph in ENU metres: nodes carry `x`, `y`; edges carry
    `length_m`, `kind` (the OSM highway value: footway, residential, ...), `geometry` (a
    LineString from node `start` to the other end), `oneway_from` (the node a one-way edge
    may be entered from, else None; routing here ignores it) and `name`."""

    def __init__(self, graph: nx.Graph):
        self.graph = graph

    @classmethod
    def from_polylines(cls, polylines: Iterable[tuple[Sequence[Hashable | None], np.ndarray, dict]]) -> WalkNetwork:
        """Build from `(vertex ids, (N, 2) xy, attributes)`. A vertex with an id is a node
        (where two lines share an id they join); a vertex whose id is None only shapes the edge
        it lies on; the first and last vertices must have ids. Attributes: `kind`, `name`,
        `oneway` ('yes' / '-1' / other). Of parallel edges the shorter stays."""
        segs: list[tuple[Hashable, Hashable, np.ndarray, str, object, object]] = []
        for ids, xy, attrs in polylines:
            xy = np.asarray(xy, dtype=float)
            if len(ids) < 2 or ids[0] is None or ids[-1] is None:
                raise ValueError("a polyline needs ids at both ends")
            oneway = str(attrs.get("oneway", ""))
            kind = str(attrs.get("kind") or "footway")
            start = 0
            for i in range(1, len(ids)):
                if ids[i] is None:
                    continue
                a, b = ids[start], ids[i]
                if a != b:
                    ow = a if oneway in ("yes", "true", "1") else b if oneway == "-1" else None
                    segs.append((a, b, xy[start:i + 1], kind, attrs.get("name"), ow))
                start = i
        g = nx.Graph()
        if not segs:
            return cls(g)
        coords = np.concatenate([sg[2] for sg in segs])
        index = np.repeat(np.arange(len(segs)), [len(sg[2]) for sg in segs])
        geoms = shapely.linestrings(coords, indices=index)
        lengths = shapely.length(geoms)
        for (a, b, seg, kind, name, ow), geom, length in zip(segs, geoms, lengths, strict=True):
            old = g.get_edge_data(a, b)
            if old is not None and old["length_m"] <= length:
                continue
            for n, p in ((a, seg[0]), (b, seg[-1])):
                if n not in g:
                    g.add_node(n, x=float(p[0]), y=float(p[1]))
            g.add_edge(a, b, length_m=float(length), kind=kind, geometry=geom, start=a, oneway_from=ow, name=name)
        return cls(g)

    # ---- size ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return self.graph.number_of_nodes()

    @property
    def total_length_m(self) -> float:
        return float(sum(d["length_m"] for _, _, d in self.graph.edges(data=True)))

    def node_xy(self, n: Hashable) -> XY:
        d = self.graph.nodes[n]
        return (d["x"], d["y"])

    def edges(self) -> Iterator[tuple[Hashable, Hashable, dict]]:
        """Every edge as `(start, end, attributes)`, start being its geometry's first point."""
        for u, v, d in self.graph.edges(data=True):
            yield (u, v, d) if d["start"] == u else (v, u, d)

    def largest_component(self) -> WalkNetwork:
        """The network restricted to its largest connected component."""
        if len(self) == 0:
            return self
        keep = max(nx.connected_components(self.graph), key=len)
        return WalkNetwork(self.graph.subgraph(keep).copy())

    # ---- spatial indexes (built on first use) -------------------------------------------
    @cached_property
    def _nodes(self) -> tuple[list[Hashable], cKDTree]:
        ids = list(self.graph.nodes)
        xy = np.array([[self.graph.nodes[n]["x"], self.graph.nodes[n]["y"]] for n in ids]).reshape(-1, 2)
        return ids, cKDTree(xy)

    @cached_property
    def _edges(self) -> tuple[list[tuple[Hashable, Hashable]], np.ndarray, shapely.STRtree]:
        keys, geoms = [], []
        for u, v, d in self.edges():
            keys.append((u, v))
            geoms.append(d["geometry"])
        geoms_arr = np.array(geoms, dtype=object)
        return keys, geoms_arr, shapely.STRtree(geoms_arr)

    def nearest_node(self, x: float, y: float) -> Hashable:
        ids, tree = self._nodes
        if not ids:
            raise ValueError("the network is empty")
        _, i = tree.query([x, y])
        return ids[int(i)]

    def locate(self, x: float, y: float) -> EdgePoint:
        """The closest point on any edge to (x, y)."""
        keys, geoms, tree = self._edges
        if not keys:
            raise ValueError("the network is empty")
        q = Point(x, y)
        hits = tree.query_nearest(q)
        i = int(min(hits))  # ties: the lowest index, so the answer is deterministic
        line = geoms[i]
        along = float(line.project(q))
        p = line.interpolate(along)
        u, v = keys[i]
        return EdgePoint((p.x, p.y), float(q.distance(p)), u, v, along)

    def snap(self, x: float, y: float) -> tuple[XY, float]:
        """`(the closest point on the network, its distance from (x, y))`."""
        e = self.locate(x, y)
        return e.point, e.distance

    def edges_near(self, geom, distance: float) -> list[tuple[Hashable, Hashable]]:
        """The edges within `distance` metres of a shapely geometry."""
        keys, _, tree = self._edges
        return [keys[int(i)] for i in tree.query(geom, predicate="dwithin", distance=distance)]

    def distance_to(self, geom) -> float:
        """The distance from a shapely geometry to the nearest edge."""
        keys, geoms, tree = self._edges
        if not keys:
            return math.inf
        i = tree.query_nearest(geom)
        return float(min(geom.distance(geoms[int(j)]) for j in i))

    # ---- routing ------------------------------------------------------------------------
    def shortest_path(self, a, b) -> tuple[list[XY], float]:
        """The shortest path between two nodes or two points `(x, y)` (a point is first
        snapped onto its closest edge; the path starts and ends at the snapped points).
        Returns `(polyline, length_m)`; raises `networkx.NetworkXNoPath` if none joins them."""
        src = self._endpoint(a)
        dst = self._endpoint(b)
        best = math.inf
        best_path: list[XY] | None = None
        # both on the same edge: straight along it
        if src[1] is not None and dst[1] is not None and src[1][:2] == dst[1][:2]:
            (u, v, s1), (_, _, s2) = src[1], dst[1]
            best = abs(s1 - s2)
            best_path = self._partial(u, v, s1, s2)
        costs = {n: c for n, c, _ in src[0]}
        dist, prev = self._dijkstra(costs, {n for n, _, _ in dst[0]}, cutoff=best)
        end = None
        for n, c, _ in dst[0]:
            if n in dist and dist[n] + c < best - 1e-9:
                best, end = dist[n] + c, n
        if end is not None:
            nodes = [end]
            while prev.get(nodes[-1]) is not None:
                nodes.append(prev[nodes[-1]])
            nodes.reverse()
            head = next(p for n, _, p in src[0] if n == nodes[0])
            tail = next(p for n, _, p in dst[0] if n == end)
            pts = list(head)
            for n1, n2 in zip(nodes, nodes[1:], strict=False):
                pts.extend(self._edge_coords(n1, n2)[1:])
            pts.extend(list(reversed(tail))[1:])
            best_path = pts
        if best_path is None:
            raise nx.NetworkXNoPath(f"no path between {a!r} and {b!r}")
        return _dedupe(best_path), float(best)

    def path_length(self, a, b) -> float:
        return self.shortest_path(a, b)[1]

    def path_length_to_area(self, a, area, slack_m: float = 5.0, step_m: float = 1.0) -> float:
        """The shortest way from `a` (a node or a point, snapped as in `shortest_path`) to a
        shapely geometry: along the network, then straight off it, from a point no more than
        `slack_m` farther from the geometry than the network's nearest point (a longer straight
        line would cut across whatever stands between). A building is reached at any side of it:
        the way to the building is this, not the way to one door. Raises
        `networkx.NetworkXNoPath` if the part of the network `a` is on does not come near."""
        if len(self) == 0:
            raise nx.NetworkXNoPath("the network is empty")
        reach_m = self.distance_to(area) + slack_m
        near = self.edges_near(area, reach_m)
        src = self._endpoint(a)
        ends = {n for edge in near for n in edge}
        dist, _ = self._dijkstra({n: c for n, c, _ in src[0]}, ends, cutoff=math.inf)
        best = math.inf
        for u, v in near:
            line = self.graph.edges[u, v]["geometry"]
            length = float(line.length)
            along = np.linspace(0.0, length, max(2, int(math.ceil(length / step_m)) + 1))
            off = shapely.distance(shapely.line_interpolate_point(line, along), area)
            cost = np.full(len(along), math.inf)
            if u in dist:
                cost = np.minimum(cost, dist[u] + along)
            if v in dist:
                cost = np.minimum(cost, dist[v] + length - along)
            if src[1] is not None and set(src[1][:2]) == {u, v}:  # the start lies on this edge
                cost = np.minimum(cost, np.abs(along - src[1][2]))
            cost[off > reach_m] = math.inf  # the edge comes near, this point of it does not
            best = min(best, float(np.min(cost + off)))
        if not math.isfinite(best):
            raise nx.NetworkXNoPath("the area's part of the network is not joined to the start")
        return best

    def _endpoint(self, p):
        """`([(node, cost to reach it, polyline from the point to it)], (u, v, along) or None)`."""
        if isinstance(p, (tuple, list, np.ndarray)):
            x, y = float(p[0]), float(p[1])
            e = self.locate(x, y)
            length = self.graph.edges[e.u, e.v]["length_m"]
            return (
                [(e.u, e.along_m, self._partial(e.u, e.v, e.along_m, 0.0)),
                 (e.v, length - e.along_m, self._partial(e.u, e.v, e.along_m, length))],
                (e.u, e.v, e.along_m),
            )
        if p not in self.graph:
            raise nx.NodeNotFound(f"node {p!r} is not in the network")
        return [(p, 0.0, [self.node_xy(p)])], None

    def _partial(self, u, v, s_from: float, s_to: float) -> list[XY]:
        """The polyline along edge (u, v) (oriented start → end) from offset s_from to s_to."""
        line = self.graph.edges[u, v]["geometry"]
        if s_from <= s_to:
            return list(substring(line, s_from, s_to).coords) if s_to > s_from else [line.interpolate(s_from).coords[0]]
        return list(reversed(substring(line, s_to, s_from).coords))

    def _edge_coords(self, n1, n2) -> list[XY]:
        d = self.graph.edges[n1, n2]
        coords = list(d["geometry"].coords)
        return coords if d["start"] == n1 else coords[::-1]

    def _dijkstra(self, sources: dict, targets: set, cutoff: float):
        dist: dict = {}
        prev: dict = {}
        heap = []
        for i, (n, c) in enumerate(sources.items()):
            heap.append((c, i, n, None))
        heapq.heapify(heap)
        counter = len(heap)
        remaining = set(targets)
        adj = self.graph.adj
        while heap:
            c, _, n, p = heapq.heappop(heap)
            if n in dist:
                continue
            if c >= cutoff:
                break
            dist[n], prev[n] = c, p
            remaining.discard(n)
            if not remaining:
                break
            for m, d in adj[n].items():
                if m not in dist:
                    counter += 1
                    heapq.heappush(heap, (c + d["length_m"], counter, m, n))
        return dist, prev


def _dedupe(pts: list) -> list[XY]:
    out: list[XY] = []
    for p in pts:
        q = (float(p[0]), float(p[1]))
        if not out or math.dist(out[-1], q) > 1e-9:
            out.append(q)
    return out


@dataclass(frozen=True, eq=False)
class World:
    """The static world: its ENU frame (origin documented by the loader), buildings, small
    objects, the walking network (pedestrians, the robot, task lengths) and the road network
    (vehicles). `bounds` is `(xmin, ymin, xmax, ymax)` in metres."""

    frame: EnuFrame
    buildings: tuple[Building, ...]
    objects: tuple[MapObject, ...]
    walk_network: WalkNetwork
    road_network: WalkNetwork
    bounds: tuple[float, float, float, float]
    source: str = ""

    def building(self, name: str) -> Building | None:
        """The building any of whose names is `name` (case-insensitive), if there is one."""
        return next((b for b in self.buildings if b.has_name(name)), None)

    def buildings_matching(self, text: str) -> list[Building]:
        """Buildings with `text` inside one of their names or their kind (case-insensitive)."""
        t = text.strip().casefold()
        return [b for b in self.buildings if t in b.kind.casefold() or any(t in n.casefold() for n in b.names.values())]

    def objects_of(self, category: str) -> list[MapObject]:
        return [o for o in self.objects if o.category == category]

    def counts(self, source: str | None = None) -> dict[str, int]:
        """Objects per category (optionally only `map` or `synthetic` ones)."""
        out: dict[str, int] = {}
        for o in self.objects:
            if source is None or o.source == source:
                out[o.category] = out.get(o.category, 0) + 1
        return dict(sorted(out.items()))

    @cached_property
    def _building_tree(self) -> shapely.STRtree:
        return shapely.STRtree([b.footprint for b in self.buildings])

    def building_at(self, x: float, y: float) -> Building | None:
        """The building whose footprint holds (x, y), if any."""
        hits = self._building_tree.query(Point(x, y), predicate="intersects")
        return self.buildings[int(min(hits))] if len(hits) else None


# --------------------------------------------------------------------------------------------
# From map tags to the dataclasses above (shared by the OSM and GeoJSON loaders)

LEVEL_HEIGHT_M = 3.2
DEFAULT_HEIGHT_M = 10.0
# small structures are not 10 m tall where the map says nothing
KIND_DEFAULT_HEIGHT_M = {
    "kiosk": 3.0, "shed": 3.0, "hut": 3.0, "garage": 3.0, "garages": 3.0, "carport": 3.0,
    "toilets": 3.0, "entrance": 3.0, "underpass_entrance": 3.0, "pavilion": 4.0, "roof": 4.0,
    "bus_shelter": 2.6, "container": 2.6, "ship": 8.0,
}
_FEET = 0.3048
NAME_KEYS = ("name", "alt_name", "old_name", "official_name", "short_name", "int_name", "loc_name", "reg_name")
_USE_KEYS = ("amenity", "tourism", "office", "shop", "leisure", "historic", "public_transport", "railway")


def parse_length_m(value) -> float | None:
    """An OSM length: '12', '12 m', '12.5', '12,5', "40'", '40 ft' → metres; else None."""
    if value is None:
        return None
    if isinstance(value, (int, float)):
        v = float(value)
        return v if math.isfinite(v) and v >= 0 else None
    m = re.match(r"\s*(\d+(?:[.,]\d+)?)\s*(m|metres?|meters?|ft|feet|'|)\s*(?:$|;)", str(value).lower())
    if not m:
        return None
    v = float(m.group(1).replace(",", "."))
    return v * _FEET if m.group(2) in ("ft", "feet", "'") else v


def building_height(tags: dict) -> float:
    """`height`, else `building:levels` (+ `roof:levels`) × 3.2 m, else a default for its kind."""
    h = parse_length_m(tags.get("height")) or parse_length_m(tags.get("building:height"))
    if h:
        return h
    levels = parse_length_m(tags.get("building:levels"))
    if levels:
        return (levels + (parse_length_m(tags.get("roof:levels")) or 0.0)) * LEVEL_HEIGHT_M
    return KIND_DEFAULT_HEIGHT_M.get(str(tags.get("building", "")), DEFAULT_HEIGHT_M)


def building_min_height(tags: dict) -> float:
    h = parse_length_m(tags.get("min_height"))
    if h is not None:
        return h
    levels = parse_length_m(tags.get("building:min_level"))
    return levels * LEVEL_HEIGHT_M if levels else 0.0


def names_from_tags(tags: dict) -> dict[str, str]:
    """Every name tag: `name`, `name:<lang>`, `alt_name`, `official_name`, ..."""
    return {
        k: str(v) for k, v in tags.items()
        if v not in (None, "") and (k in NAME_KEYS or k.split(":", 1)[0] in NAME_KEYS)
    }


def building_kind(tags: dict) -> str:
    """The `building` value, or the use (`amenity=library` → 'library') where it is only 'yes'."""
    kind = str(tags.get("building") or tags.get("kind") or "yes")
    if kind in ("yes", "true", "1"):
        for key in _USE_KEYS:
            v = tags.get(key)
            if v not in (None, "", "yes", "no"):
                return str(v)
        return "building"
    return kind


def make_buildings(items: Iterable[tuple[str, dict, Polygon | MultiPolygon]], frame: EnuFrame) -> list[Building]:
    """Buildings from `(id, tags, ENU footprint)`. An invalid footprint is repaired; one with
    no area left (a degenerate way, e.g. clipped at the extract's edge) is dropped."""
    kept = []
    for bid, tags, fp in items:
        if not fp.is_valid:
            fp = shapely.make_valid(fp)
            polys = [g for g in getattr(fp, "geoms", [fp]) if isinstance(g, (Polygon, MultiPolygon))]
            fp = shapely.union_all(polys) if polys else Polygon()
        if isinstance(fp, (Polygon, MultiPolygon)) and not fp.is_empty and fp.area > 0:
            kept.append((bid, tags, fp))
    if not kept:
        return []
    c = shapely.get_coordinates(shapely.centroid([fp for _, _, fp in kept]))
    lat, lon, _ = frame.to_wgs84(c[:, 0], c[:, 1])
    out = []
    for (bid, tags, fp), la, lo in zip(kept, np.atleast_1d(lat), np.atleast_1d(lon), strict=True):
        names = names_from_tags(tags)
        out.append(Building(
            id=bid, name=names.get("name") or names.get("name:en") or next(iter(names.values()), None),
            names=names, kind=building_kind(tags), height_m=float(building_height(tags)),
            footprint=fp, centroid_latlon=(float(la), float(lo)),
            min_height_m=float(building_min_height(tags)), osm_tags={k: str(v) for k, v in tags.items()},
        ))
    return out


_INDOOR_TAGS = (("indoor", "yes"), ("location", "indoor"), ("surveillance", "indoor"))


def make_map_objects(
    items: Iterable[tuple[str, dict, XY]],
    buildings: Sequence[Building],
    walk: WalkNetwork,
    categorize: Callable[[dict], Category | None] | None = None,
) -> list[MapObject]:
    """Objects from `(id, tags, (x, y))` of map points whose tags name a known category
    (`categorize`, by default `labels.category_for_tags`). Yaw: the `direction` tag (compass
    degrees) where there is one, else along the nearest path. `indoor`: inside a building
    footprint, or tagged so."""
    categorize = categorize or category_for_tags
    found = []
    for oid, tags, xy in items:
        cat = categorize(tags)
        if cat is not None:
            found.append((oid, tags, xy, cat))
    if not found:
        return []
    pts = shapely.points(np.array([xy for _, _, xy, _ in found], dtype=float))
    inside = np.zeros(len(found), dtype=bool)
    if buildings:
        hit = shapely.STRtree([b.footprint for b in buildings]).query(pts, predicate="within")[0]
        inside[hit] = True
    heading = np.zeros(len(found))
    if len(walk):
        keys, geoms, tree = walk._edges
        src, edge = tree.query_nearest(pts, all_matches=False)
        for i, j in zip(src, edge, strict=True):
            (x0, y0), (x1, y1) = list(geoms[j].coords)[:2]
            heading[i] = math.atan2(y1 - y0, x1 - x0)
    out = []
    for i, (oid, tags, (x, y), cat) in enumerate(found):
        direction = parse_length_m(tags.get("direction"))
        yaw = math.radians(90.0 - direction) if direction is not None else float(heading[i])
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        out.append(MapObject(
            id=oid, category=cat.name, label=cat.label, position=(float(x), float(y), cat.elevation_m),
            size=cat.size, yaw=yaw, source="map", osm_tags={k: str(v) for k, v in tags.items()},
            name=(str(tags["name"]) if tags.get("name") else None),
            indoor=bool(inside[i]) or any(str(tags.get(k)) == v for k, v in _INDOOR_TAGS),
        ))
    return out


def world_bounds(buildings, objects, *networks: WalkNetwork) -> tuple[float, float, float, float]:
    boxes = [b.footprint.bounds for b in buildings]
    boxes += [(o.position[0], o.position[1], o.position[0], o.position[1]) for o in objects]
    for net in networks:
        if len(net):
            xy = np.array([[d["x"], d["y"]] for _, d in net.graph.nodes(data=True)])
            boxes.append((*xy.min(axis=0), *xy.max(axis=0)))
    if not boxes:
        return (0.0, 0.0, 0.0, 0.0)
    a = np.array(boxes, dtype=float)
    return (float(a[:, 0].min()), float(a[:, 1].min()), float(a[:, 2].max()), float(a[:, 3].max()))
