"""Make a task file for a map: `python -m services.sim.make_tasks [--map FILE] --out tasks.json`.

Targets are the map's outdoor objects and its named buildings (the robot's goal is the
walking-network point nearest the footprint, and a building is reached at any side of it: its
walking distance is to the nearest side). Each task's instruction is drawn, with the task seed,
from the ways people would ask for its target that fit it alone (`services.sim.phrasing`: by a
landmark, a street, a corner, across a street, a name, an attribute, a purpose, a question...),
and the task records its family and the evidence. Starts are walking-network nodes. Tasks fall
near the paper's 40 / 85 / 140 m walking distances.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import networkx as nx
import numpy as np
import shapely
from shapely.geometry import Point
from shapely.ops import nearest_points

from services.sim.agents import QUASI_STATIC_TYPES
from services.sim.change import next_day
from services.sim.phrasing import (
    NEAR_M,
    MapIndex,
    building_phrasings,
    english_name,
    object_phrasings,
)
from services.sim.tasks import (
    LABEL_PARAPHRASES,
    StartCandidate,
    TargetCandidate,
    TaskCandidates,
    dump_tasks,
    generate_tasks,
)
from shared.world import load_world
from shared.world.knowledge import MapKnowledge, load_knowledge
from shared.world.labels import category_for_text
from shared.world.model import World

SCOPE_MARGIN_M = 100.0  # a description must fit its target alone within the area and this much round it
# the kinds of the crowd's quasi-static things (scooters, carts): one may stand anywhere on the
# paths at any time, so "go to the scooter" never says which one the task means
# a start no nearer a road's centreline: the robot is put there with the crowd already
# moving, and a start on a crossing can have a car on it (which brakes for nothing)
ROAD_CLEARANCE_M = 4.0
BUILDING_CLEARANCE_M = 1.0  # no start nearer a building's outline (or inside it)
ROAMING = frozenset(c.name for label, *_ in QUASI_STATIC_TYPES if (c := category_for_text(label)))


def candidates_from_world(world: World, max_starts: int = 400, seed: int = 0,
                          area_m: float | None = None, roaming: frozenset[str] = ROAMING,
                          knowledge: MapKnowledge | None = None) -> TaskCandidates:
    """Targets and starts; with `area_m`, only those within that many metres of the map frame's
    origin (where the simulator's robot starts): a task area, as the paper's campus, that an
    exploration can cover. `knowledge`: the map's streets, corners and stops, as the graph
    service gives them to the robot (none: descriptions by them are not made). A target carries every way of asking for it that fits it alone
    (`services.sim.phrasing`, checked against everything within `SCOPE_MARGIN_M` of the area);
    a thing no description singles out is no target. An object of a `roaming` kind (what the
    crowd parks and moves) is asked for only by the place it stands at. No start lies within
    `ROAD_CLEARANCE_M` of a road or `BUILDING_CLEARANCE_M` of a building (or in one)."""
    walk = world.walk_network.largest_component()

    def inside(x: float, y: float) -> bool:
        return area_m is None or math.hypot(x, y) <= area_m

    def in_scope(x: float, y: float) -> bool:
        return area_m is None or math.hypot(x, y) <= area_m + SCOPE_MARGIN_M

    index = MapIndex(world, knowledge, in_scope)
    targets: list[TargetCandidate] = []
    for o in index.objects:
        x, y = o.position[0], o.position[1]
        if not inside(x, y) or walk.snap(x, y)[1] > 8.0:  # out of the area, or of reach from the paths
            continue
        phrasings = object_phrasings(o, index, o.category in roaming, LABEL_PARAPHRASES)
        if not phrasings:
            continue
        near = index.nearest_building(x, y, NEAR_M)
        lat, lon, _ = world.frame.to_wgs84(x, y, 0.0)
        targets.append(TargetCandidate(id=o.id, label=o.label, kind="object", category=o.category, xy=(x, y),
                                       lat=float(lat), lon=float(lon), phrasings=tuple(phrasings),
                                       near=english_name(near[0]) if near else None,
                                       near_xy=near[0].centroid_xy if near else None))
    for b in index.buildings:
        (px, py), distance = walk.snap(*b.centroid_xy)
        if distance > 60.0:
            continue
        # the goal: the network point nearest the footprint's boundary, where a robot stops
        edge = nearest_points(b.footprint.boundary, Point(px, py))[0]
        (gx, gy), _ = walk.snap(edge.x, edge.y)
        if not inside(gx, gy):
            continue
        phrasings = building_phrasings(b, index)
        if not phrasings:
            continue
        lat, lon, _ = world.frame.to_wgs84(gx, gy, 0.0)
        aliases = tuple(v for k, v in b.names.items() if v != b.name)
        parts = getattr(b.footprint, "geoms", [b.footprint])
        outline = tuple(tuple((float(x), float(y)) for x, y, *_ in part.exterior.coords) for part in parts)
        targets.append(TargetCandidate(id=b.id, label=english_name(b), kind="building", category=b.kind,
                                       xy=(gx, gy), lat=float(lat), lon=float(lon), aliases=aliases, outline=outline,
                                       phrasings=tuple(phrasings)))
    def off_the_road(x: float, y: float) -> bool:
        return world.road_network.distance_to(Point(x, y)) >= ROAD_CLEARANCE_M

    # a footpath can run through a station's hall or under a platform's roof: a robot put
    # there stands in a wall, and the episode begins with a contact it never made
    walls = shapely.STRtree([b.footprint for b in world.buildings]) if world.buildings else None

    def clear_of_buildings(x: float, y: float) -> bool:
        return walls is None or not len(walls.query(Point(x, y), predicate="dwithin", distance=BUILDING_CLEARANCE_M))

    nodes = [n for n in walk.graph.nodes if inside(*walk.node_xy(n)) and off_the_road(*walk.node_xy(n))
             and clear_of_buildings(*walk.node_xy(n))]
    rng = np.random.default_rng(seed)
    picked = rng.choice(len(nodes), size=min(max_starts, len(nodes)), replace=False)
    starts = []
    for i in sorted(picked):
        x, y = walk.node_xy(nodes[i])
        lat, lon, _ = world.frame.to_wgs84(x, y, 0.0)
        starts.append(StartCandidate(xy=(x, y), lat=float(lat), lon=float(lon)))
    return TaskCandidates(targets=targets, starts=starts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.sim.make_tasks", description=__doc__.split("\n\n")[0])
    parser.add_argument("--map", type=Path, help="OSM PBF or GeoJSON (default: central Helsinki)")
    parser.add_argument("--out", type=Path, required=True, help="task file to write (.json or .yaml)")
    parser.add_argument("--per-range", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--area-m", type=float, help="targets and starts within this many metres of the map's "
                                                     "origin (default, or 0: anywhere)")
    parser.add_argument("--day", type=int, default=0, help="the world on this day of change (as the simulator's --day)")
    parser.add_argument("--new-per-100m", type=float, default=0.05,
                        help="with --day: objects new by day 1 per 100 m of path (as the simulator's "
                             "sim.new_objects_per_100m)")
    parser.add_argument("--new-only", action="store_true",
                        help="with --day: only objects that appeared since day 0 are targets (a graph explored on "
                             "day 0 cannot know them: the changed-world table)")
    args = parser.parse_args(argv)
    if args.new_only and args.day < 1:
        parser.error("--new-only needs --day 1 or later")
    world = load_world(args.map, seed=args.seed)
    if args.day:
        world, change = next_day(world, args.seed, args.day, add_density_per_100m=args.new_per_100m)
    walk = world.walk_network.largest_component()
    knowledge = load_knowledge(args.map, world.frame)
    candidates = candidates_from_world(world, seed=args.seed, area_m=args.area_m or None, knowledge=knowledge)
    if args.new_only:
        new = set(change.added)
        candidates = candidates.model_copy(update={"targets": tuple(t for t in candidates.targets if t.id in new)})

    def shortest(a, b):
        try:
            return walk.shortest_path(a, b)[1]
        except Exception:  # no path between the two
            return None

    def to_outline(a, footprint):
        try:
            return walk.path_length_to_area(a, footprint)
        except nx.NetworkXNoPath:  # the building's paths are not joined to the start
            return None

    tasks = generate_tasks(candidates, shortest, args.seed, per_range=args.per_range, max_path_queries=20_000,
                           path_to_outline_fn=to_outline)
    dump_tasks(tasks, args.out)
    by_range: dict[str, int] = {}
    for t in tasks:
        by_range[t.range] = by_range.get(t.range, 0) + 1
    print(f"{len(tasks)} tasks ({by_range}) from {len(candidates.targets)} targets -> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
