"""The spatial query set on a real map: requests as people make them, each with the answer the
map's geometry gives, worked out here without the retriever.

    queries = spatial_queries(world, knowledge, objects, seed, n_per_kind)

Kinds (each query is kept only when its answer is unambiguous on the map):
* `corner`: "the {object} at the corner of {A} and {B}": the nearest of that category is
  within 20 m of the intersection and the next one at least 40 m from it;
* `on_street`: "the {object} on {S}": the only one of its category within 15 m of the street;
* `across`: "the {object} across the street from {building}": the building's nearest street
  lies within 30 m of it, and the only one of the category on the other side of that street,
  within 20 m of it and 40 m along it of the building, is the answer;
* `near_fi`: "the {object} near {the building's Finnish name}", the only one within 30 m;
* `place_en`, `place_fi`: a named place of the map by its English, then its Finnish name
  ("Amos Anderson Art Museum", "Amos Andersonin taidemuseo"), where the two differ;
* `transit`: "the stop for the {line} to {destination}" with the robot somewhere in the
  area: the nearest stop served by that line in that direction.

A query's answer is right when it lies within 10 m of an answering instance (as the paper's
success). Pure: a world, its knowledge and the objects in the graph in, queries out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.spatial import cKDTree
from shapely.geometry import Point

from services.retrieval.spatial import part_near, side_of
from shared.world.labels import CATEGORIES


@dataclass
class SpatialQuery:
    kind: str
    text: str
    targets: list[tuple[float, float]]  # what answers it (any within 10 m is right)
    category: str | None = None  # an object's, or None for a place
    location: tuple[float, float] | None = None
    why: str = ""
    extra: dict = field(default_factory=dict)


def _label(category: str, rng: np.random.Generator) -> str:
    names = CATEGORIES[category].names
    return names[int(rng.integers(len(names)))]


def spatial_queries(world, knowledge, objects, seed: int, per_kind: int = 6) -> list[SpatialQuery]:
    rng = np.random.default_rng(seed + 7)
    usable = [o for o in objects if o.category in CATEGORIES and not o.indoor]
    by_cat: dict[str, list] = {}
    for o in usable:
        by_cat.setdefault(o.category, []).append(o)
    trees = {c: (cKDTree(np.array([o.position[:2] for o in objs])), objs) for c, objs in by_cat.items()}
    out: list[SpatialQuery] = []
    out += _corners(knowledge, trees, rng, per_kind)
    out += _on_street(knowledge, by_cat, rng, per_kind)
    out += _across(world, knowledge, by_cat, rng, per_kind)
    out += _near_finnish(world, trees, rng, per_kind)
    out += _places(knowledge, rng, per_kind)
    out += _transit(world, knowledge, rng, per_kind)
    return out


def _corners(knowledge, trees, rng, n) -> list[SpatialQuery]:
    found = []
    for corner in knowledge.intersections:
        a, b = corner.label.split(" & ", 1)
        for category, (tree, objs) in sorted(trees.items()):
            d, i = tree.query(corner.xy, k=2)
            d, i = np.atleast_1d(d), np.atleast_1d(i)
            if d[0] <= 20.0 and (len(d) < 2 or d[1] >= 40.0):
                found.append(SpatialQuery("corner", f"the {_label(category, rng)} at the corner of {a} and {b}",
                                          [tuple(objs[int(i[0])].position[:2])], category,
                                          why=f"{d[0]:.0f} m from the corner, the next {d[-1]:.0f} m"))
    return _pick(found, rng, n)


def _on_street(knowledge, by_cat, rng, n) -> list[SpatialQuery]:
    found = []
    for street in knowledge.streets:
        if street.geometry.length < 60.0:
            continue
        for category, objs in sorted(by_cat.items()):
            on = [o for o in objs if street.geometry.distance(Point(*o.position[:2])) <= 15.0]
            if len(on) == 1:
                found.append(SpatialQuery("on_street", f"the {_label(category, rng)} on {street.label}",
                                          [tuple(on[0].position[:2])], category, why="the only one within 15 m"))
    return _pick(found, rng, n)


def _unique_names(world) -> set[str]:
    """Names only one building has: "Hallintorakennus" (administration building) is many."""
    counts: dict[str, int] = {}
    for b in world.buildings:
        for v in set(b.names.values()):
            counts[v.casefold()] = counts.get(v.casefold(), 0) + 1
    return {k for k, n in counts.items() if n == 1}


def _across(world, knowledge, by_cat, rng, n) -> list[SpatialQuery]:
    if not knowledge.streets:
        return []
    tree = shapely.STRtree([s.geometry for s in knowledge.streets])
    unique = _unique_names(world)
    found = []
    for b in world.buildings:
        name = b.names.get("name:en") or b.name
        if not name or name.casefold() not in unique:
            continue
        near = tree.query(b.footprint, predicate="dwithin", distance=30.0)
        if len(near) == 0:
            continue
        street = min((knowledge.streets[i] for i in near), key=lambda s: s.geometry.distance(b.footprint))
        line = part_near(street.geometry, b.footprint.centroid)
        side_b, along_b, _ = side_of(line, b.footprint.centroid)
        for category, objs in sorted(by_cat.items()):
            across = []
            for o in objs:
                side, along, d = side_of(line, Point(*o.position[:2]))
                if side != side_b and d <= 20.0 and abs(along - along_b) <= 40.0:
                    across.append(o)
            if len(across) == 1:
                found.append(SpatialQuery("across", f"the {_label(category, rng)} across the street from {name}",
                                          [tuple(across[0].position[:2])], category,
                                          why=f"the only one across {street.label}"))
    return _pick(found, rng, n)


def _near_finnish(world, trees, rng, n) -> list[SpatialQuery]:
    unique = _unique_names(world)
    found = []
    for b in world.buildings:
        fi = b.names.get("name:fi") or b.names.get("name")
        if not fi or fi == b.names.get("name:en") or fi.casefold() not in unique:
            continue
        c = b.footprint.centroid
        for category, (tree, objs) in sorted(trees.items()):
            near = [objs[i] for i in tree.query_ball_point((c.x, c.y), 80.0)
                    if b.footprint.distance(Point(*objs[i].position[:2])) <= 30.0]
            if len(near) == 1:
                found.append(SpatialQuery("near_fi", f"the {_label(category, rng)} near {fi}",
                                          [tuple(near[0].position[:2])], category, why="the only one within 30 m"))
    return _pick(found, rng, n)


def _places(knowledge, rng, n) -> list[SpatialQuery]:
    both = [p for p in knowledge.places if p.names.get("name:en") and p.names.get("name")
            and p.names["name:en"].casefold() != p.names["name"].casefold() and not p.is_stop]
    # a name two places share is not a query with one answer
    counts: dict[str, int] = {}
    for p in knowledge.places:
        for v in set(p.names.values()):
            counts[v.casefold()] = counts.get(v.casefold(), 0) + 1
    both = [p for p in both if counts[p.names["name:en"].casefold()] == 1 and counts[p.names["name"].casefold()] == 1]
    picked = _pick(both, rng, n)
    out = []
    for p in picked:
        out.append(SpatialQuery("place_en", f"take me to {p.names['name:en']}", [p.xy], why=p.kind))
        out.append(SpatialQuery("place_fi", f"take me to {p.names['name']}", [p.xy], why=p.kind))
    return out


def _transit(world, knowledge, rng, n) -> list[SpatialQuery]:
    stops = [p for p in knowledge.places if p.is_stop and p.routes]
    served: dict[tuple[str, str], list] = {}
    for p in stops:
        for r in p.routes:
            if r.ref and r.destination and r.mode in ("bus", "tram"):
                served.setdefault((r.ref, r.destination), []).append(p)
    x0, y0, x1, y1 = world.bounds
    out = []
    for (ref, destination), at in _pick(sorted(served.items()), rng, n):
        cx, cy = np.mean([p.xy for p in at], axis=0)
        angle, r = rng.uniform(0, 2 * math.pi), rng.uniform(50.0, 300.0)
        location = (float(np.clip(cx + r * math.cos(angle), x0, x1)), float(np.clip(cy + r * math.sin(angle), y0, y1)))
        nearest = min(at, key=lambda p: math.dist(p.xy, location))
        out.append(SpatialQuery("transit", f"the stop for the {ref} to {destination}", [nearest.xy],
                                location=location, why=f"the nearest of {len(at)} stops served"))
    return out


def _pick(items: list, rng: np.random.Generator, n: int) -> list:
    if len(items) <= n:
        return list(items)
    return [items[int(i)] for i in sorted(rng.permutation(len(items))[:n])]
