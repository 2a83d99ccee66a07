"""Spatial phrases resolved on the graph: the anchors found (streets, corners, buildings,
places), then every candidate for the target scored by what it is *and* where it stands
relative to them.

    resolver = SpatialResolver(retriever)
    answer = await resolver.answer(view, parse_spatial(text), model, k, location, answer)

Anchors: one call of the model per anchor over the nodes of the kinds that anchor can be
(a street for "on S" and "the corner of A and B"; a building, place, street or object for
the rest), with every name the map has spelled out (`Retriever._score`). The candidates for
the target are the objects and places within reach of the anchors, scored in one more call.
A candidate's score is its relevance, relative to the best candidate's and sharpened,
(r / r_max) ** `relevance_power`, times the relation's geometry g ∈ (0, 1]. The
sharpening is there because an embedding's relevance is flat: a street lamp scores 0.57 for
"parking meter", the parking meter 0.81, and a geometry factor alone would let the lamp
nearer the kiosk win "the parking meter beside the kiosk"; squared (the default) the lamp is
0.5 of the meter, and the relation ranks among things of the asked kind.

    near X, by X        g = f(d; 20 m, R)                  d: to X's outline, R = relation_radius_m
    next to X           g = f(d; 10 m, 20 m)
    side (north of X)   near, times 0.75 + 0.25 · max(0, cos(bearing seen from X − the side's))
    corner of A and B   g = f(d; 10 m, 15 m)               d: to the corner
    on S                g = f(d; 8 m, 10 m), none beyond 25 m
    across from X       X's street (S: "across S from X") between it and X: f(Δs; 5 m, 10 m) · f(d_S; 8 m, 10 m)
                        (Δs: along the street beyond X's frontage, d_S: to the street)
    in front of X       towards X's street from X: exp(−d / 10 m) · cos, cos > 0
    behind X            away from it: exp(−d / 10 m) · (−cos), cos < 0
    between X and Y     near the segment X–Y and not beyond either: exp(−d_seg / max(8 m, |XY| / 4))
    inside X            in X's footprint: 1 (within 2 m of its wall: 0.5)

where f(d; a, s) = 1 for d ≤ a, else ½ + ½ · exp(−(d − a) / s): anything close enough is "at"
it, and a wrong kind of thing nearer never outweighs the right kind a little farther.

"The stop for the 4 to the harbour": stops whose routes include line 4, scored by how well
the route's destination matches (spelled alike, else the model's relevance), nearest first
when they tie. With the robot's position known, η weighs nearness in as everywhere else.
The answer's `summary` says what was used: "trash can, 8 m across Main Street from Town Hall
(Raatihuone)". Pure: a graph view and a model in, an answer out.
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import shapely
from shapely.geometry import LineString, MultiLineString, Point, Polygon
from shapely.ops import nearest_points

from shared.llm import Candidate, LanguageModel
from shared.messages import NodeKind
from shared.spatial_phrases import Relation, SpatialQuery
from shared.world.labels import CATEGORIES, category_for_text

if TYPE_CHECKING:
    from services.retrieval.core import Answer, GraphView, Retriever

STREET_REACH_M = 25.0
ANCHOR_KINDS = (NodeKind.BUILDING, NodeKind.PLACE, NodeKind.STREET, NodeKind.OBJECT, NodeKind.INTERSECTION)
TARGET_KINDS = (NodeKind.OBJECT, NodeKind.PLACE)
_RELATION_WORDS = {"side": "by", "on_street": "on", "next_to": "next to", "across": "across from",
                   "front": "in front of", "corner": "at the corner of"}


def _kinds(words: str) -> set[str]:
    """The categories the words name: exactly, else as the last words of one of a category's
    names ("bin": a litter bin, a wheelie bin)."""
    if (exact := category_for_text(words)) is not None:
        return {exact.name}
    tail = " " + words.strip().lower()
    return {c.name for c in CATEGORIES.values() if any(n.lower().endswith(tail) for n in c.names)}


def _metres_per_degree(lat: float) -> tuple[float, float]:
    """(east per degree of longitude, north per degree of latitude) at `lat` (WGS84)."""
    phi = math.radians(lat)
    north = 111132.954 - 559.822 * math.cos(2 * phi) + 1.175 * math.cos(4 * phi)
    east = 111412.84 * math.cos(phi) - 93.5 * math.cos(3 * phi)
    return east, north


class Shapes:
    """The geometry of a view's map nodes in the map frame, made once per view: street
    lines from `line_xy`, building outlines from `footprint_lonlat` (placed by the node's
    own position and lat/lon)."""

    def __init__(self, view: GraphView) -> None:
        self.view = view
        self._cache: dict[str, object] = {}
        streets = [n.id for n in view.nodes.values() if n.kind == NodeKind.STREET and self.of(n.id) is not None]
        self.street_ids = streets
        self._street_tree = shapely.STRtree([self.of(s) for s in streets]) if streets else None

    def of(self, node_id: str):
        """The node's shape: a (Multi)LineString for a street, a Polygon for a building with an
        outline, else its point."""
        if node_id in self._cache:
            return self._cache[node_id]
        node = self.view.nodes[node_id]
        shape = Point(node.position.x, node.position.y)
        a = node.attributes
        if node.kind == NodeKind.STREET and isinstance(a.get("line_xy"), list):
            xy = np.asarray(a["line_xy"], float).reshape(-1, 2)
            parts, start = [], 0
            for n in a.get("line_parts") or [len(xy)]:
                if n >= 2:
                    parts.append(LineString(xy[start:start + n]))
                start += n
            shape = MultiLineString(parts) if parts else None
        elif node.kind == NodeKind.BUILDING and isinstance(a.get("footprint_lonlat"), list) and node.lat is not None:
            ring = np.asarray(a["footprint_lonlat"], float).reshape(-1, 2)
            if len(ring) >= 3:
                east, north = _metres_per_degree(node.lat)
                x = node.position.x + (ring[:, 0] - node.lon) * east
                y = node.position.y + (ring[:, 1] - node.lat) * north
                shape = Polygon(np.column_stack([x, y])).buffer(0)
        self._cache[node_id] = shape
        return shape

    def nearest_street(self, geometry, within_m: float = 40.0) -> str | None:
        if self._street_tree is None:
            return None
        near = self._street_tree.query(geometry, predicate="dwithin", distance=within_m)
        if len(near) == 0:
            return None
        return min((self.street_ids[i] for i in near), key=lambda s: (self.of(s).distance(geometry), s))


def shapes_of(view: GraphView) -> Shapes:
    shapes = getattr(view, "_shapes", None)
    if shapes is None:
        shapes = Shapes(view)
        view._shapes = shapes  # one per view: a view is rebuilt only when the graph changes
    return shapes


def part_near(line, point: Point):
    """The part of a street nearest a point: sides and distances along are measured on one
    part (a street's parts run in their own directions, each from its own start)."""
    if isinstance(line, MultiLineString):
        return min(line.geoms, key=lambda g: g.distance(point))
    return line


def side_of(line, point: Point) -> tuple[float, float, float]:
    """(side, along, distance): which side of `line` (one LineString, see `part_near`) the
    point lies on (+1 left, −1 right of its direction), how far along the line its foot is,
    and how far from it."""
    line = part_near(line, point)
    s = line.project(point)
    foot = line.interpolate(s)
    ahead = line.interpolate(min(s + 1.0, line.length))
    behind = line.interpolate(max(s - 1.0, 0.0))
    tx, ty = ahead.x - behind.x, ahead.y - behind.y
    cross = tx * (point.y - foot.y) - ty * (point.x - foot.x)
    return (1.0 if cross >= 0 else -1.0), s, float(foot.distance(point))


@dataclass
class Anchor:
    text: str
    node_id: str | None
    label: str
    score: float


class SpatialResolver:
    def __init__(self, retriever: Retriever) -> None:
        self.retriever = retriever

    @property
    def config(self):
        return self.retriever.config

    async def answer(self, view: GraphView, query: SpatialQuery, model: LanguageModel, k: int,
                     location: tuple[float, float] | None, answer: Answer, started: float) -> Answer:
        if query.route is not None:
            await self._route(view, query, model, k, location, answer)
        else:
            await self._relation(view, query, query.relations[0], model, k, location, answer)
        answer.spatial = {"target": query.target, "relations": [r.model_dump() for r in query.relations],
                          "route": None if query.route is None else query.route.model_dump(), **(answer.spatial or {})}
        answer.latency_ms = round((time.perf_counter() - started) * 1e3, 3)
        return answer

    # --- anchors --------------------------------------------------------------------------
    async def anchor(self, view: GraphView, text: str, kinds, model: LanguageModel, answer: Answer) -> Anchor:
        ids = sorted(n.id for n in view.nodes.values() if n.kind in kinds)
        if not ids:
            return Anchor(text, None, text, 0.0)
        scores = await self.retriever._score(view, text, ids, model)
        self.retriever._account(answer, scores)
        # the best score, the first in id order on a tie (by position: ids.index() made it quadratic)
        best = max(enumerate(ids), key=lambda item: (scores.scores.get(item[1], 0.0), -item[0]))[1]
        ranked = sorted(ids, key=lambda n: -scores.scores.get(n, 0.0))[:5]
        self._trace(answer, f"anchor {text!r}", ids, ranked, scores, view)
        return Anchor(text, best, view.nodes[best].label, scores.scores.get(best, 0.0))

    def _corner(self, view: GraphView, a: Anchor, b: Anchor, location) -> tuple[Point | None, str | None]:
        """Where streets a and b meet: their intersection node (the one nearest the robot when
        they meet twice), else where the two lines come within 15 m of each other."""
        if a.node_id is None or b.node_id is None:
            return None, None
        both = {a.node_id, b.node_id}
        corners = [n for n in view.nodes.values() if n.kind == NodeKind.INTERSECTION
                   and both <= set(n.attributes.get("streets") or [])]
        if corners:
            ref = location or (0.0, 0.0)
            best = min(corners, key=lambda n: (math.hypot(n.position.x - ref[0], n.position.y - ref[1]), n.id))
            return Point(best.position.x, best.position.y), best.id
        shapes = shapes_of(view)
        sa, sb = shapes.of(a.node_id), shapes.of(b.node_id)
        if sa is None or sb is None or sa.distance(sb) > 15.0:
            return None, None
        p, q = nearest_points(sa, sb)
        return Point((p.x + q.x) / 2, (p.y + q.y) / 2), None

    # --- relations ------------------------------------------------------------------------
    async def _relation(self, view: GraphView, query: SpatialQuery, relation: Relation, model: LanguageModel, k: int,
                        location, answer: Answer) -> None:
        shapes = shapes_of(view)
        street_only = relation.kind in ("corner", "on_street")
        kinds = (NodeKind.STREET,) if street_only else ANCHOR_KINDS
        # "across Main Street from the town hall": the second anchor is the street between
        anchors = [await self.anchor(view, text, (NodeKind.STREET,) if relation.kind == "across" and i == 1 else kinds,
                                     model, answer) for i, text in enumerate(relation.anchors)]
        answer.spatial = {"anchors": [{"text": a.text, "node_id": a.node_id, "label": a.label,
                                       "score": round(a.score, 4)} for a in anchors]}
        if any(a.node_id is None for a in anchors):
            answer.reasons.append(f"no {'street' if street_only else 'place'} in the graph for "
                                  f"{', '.join(a.text for a in anchors if a.node_id is None)}")
            return
        corner_id = None
        if relation.kind == "corner":
            region, corner_id = self._corner(view, anchors[0], anchors[1], location)
            if region is None:
                answer.reasons.append(f"{anchors[0].label} and {anchors[1].label} do not meet on the map")
                return
            if not query.target and corner_id is not None:  # "the corner of A and B" itself
                answer.hits = [self.retriever._hit(view, corner_id, 1.0, 1.0, [anchors[0].node_id, corner_id], 1.0)]
                answer.summary = f"the corner of {anchors[0].label} and {anchors[1].label}"
                return
        else:
            region = shapes.of(anchors[0].node_id)
        reach = self._reach(relation, region, anchors, shapes)
        ids = self._candidates(view, reach, {a.node_id for a in anchors}, shapes, query.target)
        if not ids:
            answer.reasons.append(f"nothing mapped {relation.kind.replace('_', ' ')} {', '.join(a.label for a in anchors)}")
            if query.target:  # nothing at all there yet (a sparse or new map): the anchor is where to look
                self._look_by_the_anchor(view, query, relation, region, anchors, location, answer, k)
            return
        scores = await self.retriever._score(view, query.target or query.text, ids, model)
        self.retriever._account(answer, scores)
        street = None
        if relation.kind == "across" and len(anchors) == 2:
            street = anchors[1].node_id
        elif relation.kind in ("across", "front", "behind"):
            street = shapes.nearest_street(region)
            if street is None:
                answer.reasons.append(f"no street by {anchors[0].label}: {relation.kind} means nothing there")
        ranked = []
        top = max((scores.scores.get(n, 0.0) for n in ids), default=0.0)
        for node_id in ids:
            own = scores.scores.get(node_id, 0.0)
            g, how = self._geometry(relation, view, shapes, node_id, region, anchors, street)
            if g <= 0.0:
                continue
            kind_match = self.retriever.sharpened(own, top)
            ranked.append((self.retriever._eta(view, node_id, kind_match * g, location), own, g, how, node_id))
        ranked.sort(key=lambda r: (-r[0], r[4]))
        self._trace(answer, query.target or query.text, ids, [r[4] for r in ranked[:5]], scores, view)
        path = [a.node_id for a in anchors]
        answer.hits = [self.retriever._hit(view, n, eta, own, [*path, n], g) for eta, own, g, _, n in ranked[:k]]
        if ranked:
            answer.summary = f"{view.nodes[ranked[0][4]].label}, {ranked[0][3]}"
        if query.target and not model.is_llm and not self._kind_in_reach(view, query.target, ranked[:1]):
            self._look_by_the_anchor(view, query, relation, region, anchors, location, answer, k)

    def _kind_in_reach(self, view: GraphView, target: str, ranked: list) -> bool:
        """Whether the best of the ranked candidates (the caller passes it alone) is the kind
        of thing asked for: as relevant as the kind asked for scores (`embedded_kind_relevance`),
        or labelled with a name of the category the words name (an embedding knows "bin"
        poorly: 0.62 for a trash can, less than a tram stop's name; the category's "litter bin"
        says it is one). Only the best: a cafe 124 m off scores 0.80 for "the cafe table next to
        the mall", and had it counted, the metro entrance at the mall's wall (0.63) would have
        been the goal."""
        if max((r[1] for r in ranked), default=0.0) >= self.config.embedded_kind_relevance:
            return True
        wanted = _kinds(target)
        if not wanted:
            return False
        for *_, node_id in ranked:
            node = view.nodes[node_id]
            for label in node.attributes.get("labels") or [node.label]:
                if (category := category_for_text(str(label))) is not None and category.name in wanted:
                    return True
        return False

    def _look_by_the_anchor(self, view: GraphView, query: SpatialQuery, relation: Relation, region, anchors: list[Anchor],
                            location, answer: Answer, k: int) -> None:
        """Nothing mapped there is the kind of thing asked for (the newspaper box put up by the
        mall since the robot last went by): the goal is the anchor, where the robot can look
        for it, instead of the least unlike thing in reach (an embedding's relevance never
        drops to zero: a square scores 0.65 for "newspaper box", the best of nothing). A side
        ("north of X") goes to that side of X's outline; a street to its point nearest the
        robot; a building to the building (the planner stops on the robot's side of it). The
        hit's score and relevance are 0: whatever of the asked kind the graph maps there
        later is a better target (`goals.better_target`). Should nothing turn up there, the
        hit's `search` is where to look next: round a building's outline (`search_tour`), or
        along the side asked for. The other candidates follow it."""
        anchor = anchors[0]
        node = view.nodes[anchor.node_id]
        x, y = node.position.x, node.position.y
        if relation.kind == "side" and relation.bearing is not None and region.geom_type in ("Polygon", "MultiPolygon"):
            ux, uy = math.cos(relation.bearing), math.sin(relation.bearing)
            ring = np.asarray(shapely.segmentize(region.boundary, 1.0).coords if region.geom_type == "Polygon"
                              else [xy for g in region.geoms for xy in shapely.segmentize(g.boundary, 1.0).coords])
            far = ring[int(np.argmax(ring[:, 0] * ux + ring[:, 1] * uy))]
            x, y = float(far[0] + 2.0 * ux), float(far[1] + 2.0 * uy)  # just outside that wall
        elif relation.kind == "between" and len(anchors) > 1:
            other = view.nodes[anchors[1].node_id]
            x, y = (x + other.position.x) / 2, (y + other.position.y) / 2
        elif region.geom_type in ("LineString", "MultiLineString") and location is not None:
            near = nearest_points(region, Point(location))[0]
            x, y = near.x, near.y
        hit = self.retriever._hit(view, anchor.node_id, 0.0, 0.0, [a.node_id for a in anchors], 0.0)
        hit.x, hit.y = float(x), float(y)
        if relation.kind != "between":
            c = self.config
            hit.search = search_tour(region, (hit.x, hit.y), c.search_offset_m, c.search_spacing_m,
                                     relation.bearing if relation.kind == "side" else None, coming_from=location)
        answer.hits = [hit, *[h for h in answer.hits if h.node_id != anchor.node_id]][:k]
        where = _RELATION_WORDS.get(relation.kind, relation.kind.replace("_", " "))
        why = f"no {query.target} mapped {where} {' and '.join(a.label for a in anchors)}: going there to look for one"
        answer.reasons.append(why)
        answer.summary = why

    def _reach(self, relation: Relation, region, anchors: list[Anchor], shapes: Shapes):
        """Where the candidates may stand: a buffer around the anchors."""
        c = self.config
        if relation.kind == "between":
            other = shapes.of(anchors[1].node_id)
            return shapely.union(region, other).convex_hull.buffer(15.0)
        if relation.kind == "on_street":
            return region.buffer(STREET_REACH_M)
        if relation.kind == "across":
            return region.buffer(60.0)
        return region.buffer(c.relation_radius_m)

    def _candidates(self, view: GraphView, reach, exclude: set[str], shapes: Shapes | None = None,
                    target: str = "") -> list[str]:
        """The objects and places in `reach`, and the buildings that reach into it whose kind
        the target names ("the museum on Kaivokatu": a building, asked for by what it is)."""
        tree_ids, points = _target_index(view)
        ids = []
        if tree_ids:
            inside = shapely.contains_xy(reach, points[:, 0], points[:, 1])
            ids = [tree_ids[i] for i in np.flatnonzero(inside) if tree_ids[i] not in exclude]
        words = set(_words(target))
        if shapes is not None and words:
            for node in view.nodes.values():
                kind = str(node.attributes.get("building_kind") or "")
                if (node.kind == NodeKind.BUILDING and node.id not in exclude and kind and set(_words(kind)) <= words
                        and kind not in ("yes", "building") and shapes.of(node.id).intersects(reach)):
                    ids.append(node.id)
        return ids

    def _geometry(self, relation: Relation, view: GraphView, shapes: Shapes, node_id: str, region,
                  anchors: list[Anchor], street: str | None) -> tuple[float, str]:
        """g ∈ [0, 1] (0: not so related) and the relation in words, for the summary."""
        c = self.config
        x, y = view.position(node_id)
        p = Point(x, y)
        if view.nodes[node_id].kind == NodeKind.BUILDING:
            # a building is where its outline comes nearest the anchor: "the museum on
            # Kaivokatu" has its front on the street, its centre 30 m from it
            p = nearest_points(shapes.of(node_id), region)[0]
            x, y = p.x, p.y
        name = self._name(view, anchors[0].node_id)
        d = float(region.distance(p))
        kind = relation.kind
        if kind in ("near", "side"):
            g = _falloff(d, 20.0, c.relation_radius_m)
            how = f"{d:.0f} m from {name}"
            if kind == "side" and relation.bearing is not None:
                centre = region.centroid
                seen_at = math.atan2(y - centre.y, x - centre.x)
                g *= 0.75 + 0.25 * max(0.0, math.cos(seen_at - relation.bearing))
                how = f"{_compass(seen_at)} of {name}, {d:.0f} m away"
            return g, how
        if kind == "next_to":
            if region.geom_type in ("Polygon", "MultiPolygon") and region.contains(p):
                return 0.0, ""  # inside it is not next to it
            # "beside" a kiosk is a loose word: the map's outline is not the kiosk's front, and
            # beside a railway station can be 30 m from its outline. A soft falloff, as for
            # "near", with a tighter flat part: the parking meter 14 m from it beats a street
            # lamp 6 m from it, and a road sign 29 m from the station a bike station 4 m from
            # it (0.78 as relevant: 0.60 sharpened, against the sign's 0.68 for its distance)
            return _falloff(d, 10.0, 20.0), f"next to {name} ({d:.0f} m)"
        if kind == "corner":
            b = self._name(view, anchors[1].node_id)
            return _falloff(d, 10.0, 15.0), f"{d:.0f} m from the corner of {name} and {b}"
        if kind == "on_street":
            return (_falloff(d, 8.0, 10.0) if d <= STREET_REACH_M else 0.0), f"on {name}, {d:.0f} m from it"
        if kind == "inside":
            if region.geom_type not in ("Polygon", "MultiPolygon"):
                return (math.exp(-d / 15.0) if d <= 15.0 else 0.0), f"at {name}"
            return (1.0 if region.contains(p) else 0.5 if d <= 2.0 else 0.0), f"inside {name}"
        if kind == "between":
            other = shapes.of(anchors[1].node_id)
            a, b = region.centroid, other.centroid
            segment = LineString([(a.x, a.y), (b.x, b.y)])
            t = segment.project(p, normalized=True)
            if not 0.02 < t < 0.98:
                return 0.0, ""
            d_seg = float(segment.distance(p))
            return math.exp(-d_seg / max(8.0, segment.length / 4)), \
                f"between {name} and {self._name(view, anchors[1].node_id)}"
        if street is None:
            return 0.0, ""
        line = part_near(shapes.of(street), region.centroid)
        street_name = self._name(view, street)
        if kind == "across":
            # across: the straight line from the candidate to the anchor crosses the street, the
            # candidate is by the street, and it faces the anchor's frontage along the street
            # (what faces any of a station's 150 m front is across from the station; farther
            # along the street, or diagonally past a small building's corner, it is not)
            street_shape = shapes.of(street)
            d_street = float(street_shape.distance(p))
            if d_street > STREET_REACH_M:
                return 0.0, ""
            facing = nearest_points(region, p)[0]
            if not LineString([(x, y), (facing.x, facing.y)]).intersects(street_shape):
                return 0.0, ""
            part = part_near(street_shape, p)
            lo, hi = _along_extent(part, region)
            along = part.project(p)
            return (_falloff(max(0.0, lo - along, along - hi), 5.0, 10.0) * _falloff(d_street, 8.0, 10.0),
                    f"across {street_name} from {name}")
        # front / behind: the building's street side is its front; what is inside it is neither
        if region.geom_type in ("Polygon", "MultiPolygon") and region.contains(p):
            return 0.0, ""
        centre = region.centroid
        street_part = min(getattr(line, "geoms", [line]), key=lambda g: g.distance(centre))
        foot = street_part.interpolate(street_part.project(centre))
        fx, fy = foot.x - centre.x, foot.y - centre.y
        cx, cy = x - centre.x, y - centre.y
        norm = math.hypot(fx, fy) * math.hypot(cx, cy)
        cos = (fx * cx + fy * cy) / norm if norm > 0 else 0.0
        if d > 25.0:
            return 0.0, ""
        if kind == "front":
            if side_of(line, p)[0] != side_of(line, centre)[0]:
                return 0.0, ""  # across the street is not in front any more
            return (math.exp(-d / 10.0) * cos if cos > 0.2 else 0.0), f"in front of {name}, on the {street_name} side"
        return (math.exp(-d / 10.0) * -cos if cos < -0.2 else 0.0), f"behind {name}, away from {street_name}"

    # --- transit --------------------------------------------------------------------------
    async def _route(self, view: GraphView, query: SpatialQuery, model: LanguageModel, k: int, location,
                     answer: Answer) -> None:
        from services.retrieval.core import name_key, spelled_alike

        wanted = query.route
        ref = wanted.ref.casefold()
        served: list[tuple[str, int]] = []  # (stop, index of the route on it)
        for node in view.nodes.values():
            if node.kind != NodeKind.PLACE:
                continue
            refs = [str(r).casefold() for r in node.attributes.get("route_refs") or []]
            modes = [str(m) for m in node.attributes.get("route_modes") or []]
            for i, r in enumerate(refs):
                if r == ref and (wanted.mode is None or i >= len(modes) or not modes[i]
                                 or _same_mode(modes[i], wanted.mode)):
                    served.append((node.id, i))
        answer.spatial = {"anchors": []}
        if not served:
            answer.reasons.append(f"no stop on the map is served by line {wanted.ref}")
            return
        match: dict[tuple[str, int], float] = {key: 1.0 for key in served}
        if wanted.destination:
            texts = {key: self._route_words(view, *key) for key in served}
            scores = await model.score(wanted.destination,
                                       [Candidate(f"{s}\0{i}", t) for (s, i), t in texts.items()])
            self.retriever._account(answer, scores)
            want = name_key(wanted.destination)
            for (stop, i) in served:
                dest = str((view.nodes[stop].attributes.get("route_destinations") or [""] * (i + 1))[i])
                spelled = max((spelled_alike(want, name_key(w)) for w in dest.replace("–", " ").split(" - ") if w),
                              default=0.0)
                match[(stop, i)] = max(spelled, scores.scores.get(f"{stop}\0{i}", 0.0))
        best_of: dict[str, tuple[float, int]] = {}
        for (stop, i), m in match.items():
            if stop not in best_of or m > best_of[stop][0]:
                best_of[stop] = (m, i)
        ranked = sorted(((self.retriever._eta(view, s, m, location), m, i, s) for s, (m, i) in best_of.items()),
                        key=lambda r: (-r[0], r[3]))
        answer.hits = [self.retriever._hit(view, s, eta, m, [s], 1.0) for eta, m, _, s in ranked[:k]]
        eta, m, i, stop = ranked[0]
        routes = view.nodes[stop].attributes.get("routes") or []
        answer.summary = f"{view.nodes[stop].label}, served by {routes[i] if i < len(routes) else 'line ' + wanted.ref}"

    @staticmethod
    def _route_words(view: GraphView, stop: str, i: int) -> str:
        a = view.nodes[stop].attributes
        words = a.get("routes") or []
        return str(words[i]) if i < len(words) else str((a.get("route_refs") or [""])[i])

    # --- words ----------------------------------------------------------------------------
    @staticmethod
    def _name(view: GraphView, node_id: str) -> str:
        """A node's label, with its name in the map's own language when that differs:
        "Town Hall (Raatihuone)"."""
        node = view.nodes[node_id]
        names = [str(n) for n in node.attributes.get("names") or []]
        tags = [str(t) for t in node.attributes.get("name_tags") or []]
        local = names[tags.index("name")] if "name" in tags and tags.index("name") < len(names) else (
            names[0] if names else None)
        return f"{node.label} ({local})" if local and local != node.label else node.label

    @staticmethod
    def _trace(answer: Answer, asked: str, ids: list[str], top: list[str], scores, view: GraphView) -> None:
        from services.retrieval.core import LevelTrace

        answer.levels.append(LevelTrace(
            depth=len(answer.levels), candidates=len(ids),
            top=[{"id": n, "label": view.nodes[n].label, "relevance": round(scores.scores.get(n, 0.0), 4)} for n in top],
            opened=[], backend=scores.backend, degraded=scores.degraded, reason=scores.reason or asked))


def search_tour(region, start: tuple[float, float], offset_m: float, spacing_m: float, bearing: float | None = None,
                coming_from: tuple[float, float] | None = None, max_places: int = 40) -> list[tuple[float, float]]:
    """Places round an outline to look for something not mapped by it, in the order to visit
    them from `start`: points `spacing_m` apart on the outline pushed `offset_m` out (a
    building of several parts: round their convex hull), each next the nearest not yet
    visited, so the robot walks round the building rather than to and fro. With a `bearing`
    ("on the north side of"), only those on that side: seen from the outline's centre within
    67.5° of it. The point nearest `start` is left out: the robot looks there first. Which way
    round is a guess; arriving from `coming_from`, it goes on the way it came rather than
    turning back. Empty for a shape with no outline (a street, a point)."""
    if region.geom_type not in ("Polygon", "MultiPolygon") or region.is_empty:
        return []
    grown = region.buffer(offset_m)
    if grown.geom_type != "Polygon":
        grown = grown.convex_hull
    ring = grown.exterior
    count = min(max(3, math.ceil(ring.length / spacing_m)), max_places)
    places = np.array([ring.interpolate(i * ring.length / count).coords[0] for i in range(count)])
    if bearing is not None:
        centre = region.centroid
        seen = np.arctan2(places[:, 1] - centre.y, places[:, 0] - centre.x)
        places = places[np.cos(seen - bearing) >= math.cos(math.radians(67.5))]
    if len(places) == 0:
        return []
    left = [tuple(map(float, p)) for p in places]
    here = min(left, key=lambda p: math.hypot(p[0] - start[0], p[1] - start[1]))
    left.remove(here)
    tour = []
    if coming_from is not None and len(left) >= 2:
        ux, uy = here[0] - coming_from[0], here[1] - coming_from[1]
        # of the two places beside this one, the one ahead
        x0, y0 = here
        two = sorted(left, key=lambda p: math.hypot(p[0] - x0, p[1] - y0))[:2]
        here = max(two, key=lambda p: (p[0] - x0) * ux + (p[1] - y0) * uy)
        left.remove(here)
        tour.append(here)
    while left:
        here = min(left, key=lambda p: math.hypot(p[0] - here[0], p[1] - here[1]))
        left.remove(here)
        tour.append(here)
    return tour


def _along_extent(line, region) -> tuple[float, float]:
    """Where along `line` the region lies: the range of its outline's feet on the line (a point's
    foot, twice, for a point)."""
    points = shapely.get_coordinates(region.boundary if region.geom_type in ("Polygon", "MultiPolygon") else region)
    along = [line.project(Point(px, py)) for px, py in points] or [line.project(region.centroid)]
    return min(along), max(along)


def _falloff(d: float, flat_m: float, scale_m: float) -> float:
    """1 within `flat_m` (anything there is "at" it), then down to one half: a wrong kind
    of thing nearer never outweighs the right kind a little farther."""
    return 1.0 if d <= flat_m else 0.5 + 0.5 * math.exp(-(d - flat_m) / scale_m)


def _words(text: str) -> list[str]:
    return [w for w in re.split(r"[^\w]+", text.casefold().replace("_", " ")) if w]


def _target_index(view: GraphView) -> tuple[list[str], np.ndarray]:
    index = getattr(view, "_targets", None)
    if index is None:
        ids = sorted(n.id for n in view.nodes.values() if n.kind in TARGET_KINDS)
        index = (ids, np.array([view.position(i) for i in ids], float).reshape(-1, 2))
        view._targets = index
    return index


def _same_mode(have: str, want: str) -> bool:
    aliases = {"metro": "subway", "underground": "subway", "tube": "subway", "light rail": "light_rail"}
    return aliases.get(have, have) == aliases.get(want, want)


def _compass(angle: float) -> str:
    names = ["east", "north-east", "north", "north-west", "west", "south-west", "south", "south-east"]
    return names[int(round(math.degrees(angle) / 45.0)) % 8]
