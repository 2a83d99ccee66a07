"""The map's knowledge as graph nodes and edges: streets, intersections and named places
(`shared.world.knowledge`), linked to each other, to the buildings and to the objects
perception finds. Pure: the knowledge and the buildings in, nodes and edges out.

Nodes (all `attributes["source"] = "map"`):
* `street/<name>`: its names, kinds and shape (`line_xy`, flat x, y pairs in the map frame,
  `line_parts`: vertices per part), at the street's point nearest its centroid;
* `intersection/<a>+<b>`: the two streets' names and ids;
* `place/<osm id>`: its kind, names, and for a stop the routes that serve it (`routes`, in
  words, with `route_refs`, `route_modes`, `route_destinations` in the same order).

Edges:
* `street_corner` street → intersection;
* `on_street` building / place / object → a street within reach (`street_reach_m` of its
  outline or position; weight = metres);
* `at_corner` building / place / object → an intersection within `corner_reach_m`;
* `building_place` building → a place inside its footprint (the café in the building: the
  hierarchy opens the building and finds it).

`PlaceMatcher` decides whether what perception saw is a place of the map (a bus stop sign on
the map's bus stop): it then confirms and refines the place instead of becoming an object.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from pydantic import BaseModel, ConfigDict, Field
from scipy.spatial import cKDTree
from shapely.geometry import Point

from shared.messages import GraphEdge, GraphNode, NodeKind, Vec3
from shared.world.knowledge import Intersection, MapKnowledge, Place, Street

ON_STREET = "on_street"
AT_CORNER = "at_corner"
STREET_CORNER = "street_corner"
BUILDING_PLACE = "building_place"
MAP_EDGES = (ON_STREET, AT_CORNER, STREET_CORNER, BUILDING_PLACE)


class MapLayerConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    streets: bool = Field(True, description="street and intersection nodes from the map's named ways")
    places: bool = Field(True, description="nodes for the map's named places (shops, cafés, museums, stops ...)")
    street_reach_m: float = Field(20.0, gt=0, description="a building, place or object this near a street is on it")
    corner_reach_m: float = Field(25.0, gt=0, description="... and this near an intersection, at it")
    streets_per_node: int = Field(2, ge=1, description="on_street edges a node gets at most (the nearest)")
    place_match_m: float = Field(3.0, gt=0, description="an observation this near a place of its kind confirms it")
    place_match_similarity: float = Field(0.6, ge=0, le=1, description="... when its label and the place's kind "
                                                                       "are this alike (cosine of embeddings)")
    object_priors: bool = Field(False, description="also the map's small unnamed objects (benches, post boxes, "
                                                   "hydrants, bins) as object nodes before perception sees them "
                                                   "(source: map); off: objects come from perception only")


def _names(names: dict[str, str]) -> tuple[list[str], list[str]]:
    """Every name once, in the map's order, with the tag it came from."""
    seen: dict[str, str] = {}
    for key, value in names.items():
        seen.setdefault(value, key)
    return list(seen), list(seen.values())


def street_node(street: Street, level: int) -> GraphNode:
    c = street.geometry.centroid
    at = street.geometry.interpolate(street.geometry.project(c))
    parts = [np.asarray(g.simplify(1.0).coords)[:, :2] for g in street.geometry.geoms]
    names, tags = _names(street.names)
    return GraphNode(
        id=street.id, kind=NodeKind.STREET, label=street.label, level=level, position=Vec3(x=at.x, y=at.y),
        attributes={"source": "map", "names": names, "name_tags": tags, "street_kinds": list(street.kinds),
                    "line_xy": [round(float(v), 1) for p in parts for v in p.reshape(-1)],
                    "line_parts": [len(p) for p in parts], "length_m": round(float(street.geometry.length), 1)},
    )


def intersection_node(corner: Intersection, streets: dict[str, Street], level: int) -> GraphNode:
    a, b = (streets[s] for s in corner.streets)
    return GraphNode(
        id=corner.id, kind=NodeKind.INTERSECTION, label=corner.label, level=level,
        position=Vec3(x=corner.xy[0], y=corner.xy[1]),
        attributes={"source": "map", "streets": list(corner.streets), "street_names": [a.label, b.label],
                    "names": sorted({*a.names.values()} | {*b.names.values()})},
    )


def place_node(place: Place, level: int) -> GraphNode:
    names, tags = _names(place.names)
    attributes: dict = {"source": "map", "place_kind": place.kind, "names": names, "name_tags": tags,
                        "osm_ids": list(place.osm_ids)}
    if place.routes:
        attributes.update(routes=[r.words() for r in place.routes], route_refs=[r.ref for r in place.routes],
                          route_modes=[r.mode for r in place.routes],
                          route_destinations=[r.destination for r in place.routes])
    return GraphNode(id=place.id, kind=NodeKind.PLACE, label=place.label, level=level,
                     position=Vec3(x=place.xy[0], y=place.xy[1]), attributes=attributes)


@dataclass
class MapLayer:
    """The static part: nodes and edges made once from the map; `links` for anything that
    moves (objects), against the same streets and corners."""

    config: MapLayerConfig
    nodes: dict[str, GraphNode] = field(default_factory=dict)
    edges: list[GraphEdge] = field(default_factory=list)
    streets: list[Street] = field(default_factory=list)
    corners: list[Intersection] = field(default_factory=list)
    places: list[Place] = field(default_factory=list)

    @classmethod
    def build(cls, knowledge: MapKnowledge | None, buildings: Sequence, config: MapLayerConfig | None = None,
              level: int = 4) -> MapLayer:
        """`buildings`: the graph's `MapBuilding`s (id, footprint)."""
        config = config or MapLayerConfig()
        layer = cls(config)
        if knowledge is None:
            return layer
        if config.streets:
            layer.streets, layer.corners = list(knowledge.streets), list(knowledge.intersections)
        if config.places:
            layer.places = list(knowledge.places)
        by_id = {s.id: s for s in knowledge.streets}
        for s in layer.streets:
            layer.nodes[s.id] = street_node(s, level)
        for c in layer.corners:
            layer.nodes[c.id] = intersection_node(c, by_id, level)
            layer.edges += [GraphEdge(source=s, target=c.id, kind=STREET_CORNER) for s in c.streets]
        for p in layer.places:
            layer.nodes[p.id] = place_node(p, level)
        layer._index()
        for b in buildings:
            layer.edges += layer.links(b.id, b.footprint)
        for p in layer.places:
            layer.edges += layer.links(p.id, Point(*p.xy))
        if layer.places and buildings:
            tree = shapely.STRtree([b.footprint for b in buildings])
            found, inside = tree.query(shapely.points([p.xy for p in layer.places]), predicate="within")
            for i, j in zip(found, inside, strict=True):
                layer.edges.append(GraphEdge(source=buildings[j].id, target=layer.places[i].id, kind=BUILDING_PLACE))
        return layer

    def _index(self) -> None:
        self._street_tree = shapely.STRtree([s.geometry for s in self.streets]) if self.streets else None
        self._corner_tree = cKDTree(np.array([c.xy for c in self.corners])) if self.corners else None

    def links(self, node_id: str, geometry) -> list[GraphEdge]:
        """`on_street` and `at_corner` edges of a node whose outline (or point) is `geometry`."""
        c = self.config
        out: list[GraphEdge] = []
        if self._street_tree is not None:
            near = self._street_tree.query(geometry, predicate="dwithin", distance=c.street_reach_m)
            ranked = sorted((float(self.streets[i].geometry.distance(geometry)), self.streets[i].id) for i in near)
            out += [GraphEdge(source=node_id, target=sid, kind=ON_STREET, weight=round(d, 2))
                    for d, sid in ranked[: c.streets_per_node]]
        if self._corner_tree is not None:
            centre = geometry.centroid
            reach = c.corner_reach_m + _radius(geometry)
            for i in self._corner_tree.query_ball_point([centre.x, centre.y], reach):
                corner = self.corners[i]
                d = float(geometry.distance(Point(*corner.xy)))
                if d <= c.corner_reach_m:
                    out.append(GraphEdge(source=node_id, target=corner.id, kind=AT_CORNER, weight=round(d, 2)))
        return out


def _radius(geometry) -> float:
    x0, y0, x1, y1 = geometry.bounds
    return math.hypot(x1 - x0, y1 - y0) / 2


class PlaceMatcher:
    """Which place of the map an observation is of, if any: the nearest place within
    `place_match_m` whose kind means what the observation's labels mean."""

    def __init__(self, places: Iterable[Place], embed, config: MapLayerConfig) -> None:
        self.config = config
        self.places = list(places)
        self._embed = embed
        self._tree = cKDTree(np.array([p.xy for p in self.places])) if self.places else None
        self._kind_vectors: dict[str, np.ndarray] = {}
        self._alike: dict[tuple[str, str], bool] = {}

    def match(self, x: float, y: float, labels: Sequence[str]) -> Place | None:
        if self._tree is None:
            return None
        found = self._tree.query_ball_point([x, y], self.config.place_match_m)
        for i in sorted(found, key=lambda i: math.dist(self.places[i].xy, (x, y))):
            place = self.places[i]
            if any(self._same(label, place.kind) for label in labels):
                return place
        return None

    def _same(self, label: str, kind: str) -> bool:
        key = (label, kind)
        if key not in self._alike:
            u, v = self._embed([label, kind])
            self._alike[key] = float(u @ v) >= self.config.place_match_similarity
        return self._alike[key]
