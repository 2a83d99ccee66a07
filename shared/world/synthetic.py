"""Small objects the map does not hold, placed from a seed beside the walking network.

Each object stands beside a walking-network edge (steps, lifts and corridors excepted): its
centre `offset_m` (1–3 m) to one side of the path, its ground rectangle at least `clearance_m`
from every walking and road edge, every building and every other object (map objects on the
ground included). Yaw follows the path (either way) with a little
jitter. Edges are drawn in proportion to their length, so `density_per_100m` objects stand per
100 m of path on average (fewer where there is no room). Same world + same seed → the same
objects; the draws come from `numpy.random.default_rng(seed)` alone.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np
import shapely

from shared.world.labels import CATEGORIES, SYNTHETIC
from shared.world.model import MapObject, World, box_footprint, world_bounds

_NO_OBJECTS_BESIDE = {"steps", "elevator", "corridor"}
_CELL_M = 4.0


class _Grid:
    """Footprints hashed into square cells, for the overlap test."""

    def __init__(self) -> None:
        self.cells: dict[tuple[int, int], list] = {}

    def _keys(self, bounds, pad: float):
        x0, y0, x1, y1 = bounds
        for i in range(math.floor((x0 - pad) / _CELL_M), math.floor((x1 + pad) / _CELL_M) + 1):
            for j in range(math.floor((y0 - pad) / _CELL_M), math.floor((y1 + pad) / _CELL_M) + 1):
                yield (i, j)

    def add(self, geom) -> None:
        for k in self._keys(geom.bounds, 0.0):
            self.cells.setdefault(k, []).append(geom)

    def near(self, geom, distance: float) -> bool:
        return any(
            geom.distance(other) < distance
            for k in self._keys(geom.bounds, distance)
            for other in self.cells.get(k, ())
        )


def place_synthetic(
    world: World,
    seed: int,
    *,
    density_per_100m: float = 0.5,
    categories: Sequence[str] = SYNTHETIC,
    offset_m: tuple[float, float] = (1.0, 3.0),
    clearance_m: float = 0.3,
    max_attempts_per_object: int = 20,
) -> tuple[MapObject, ...]:
    """The synthetic objects for `world` from `seed` (see the module docstring)."""
    if density_per_100m < 0:
        raise ValueError("density_per_100m must be >= 0")
    unknown = [c for c in categories if c not in CATEGORIES]
    if unknown or not categories:
        raise ValueError(f"unknown synthetic categories: {unknown}" if unknown else "no categories")
    walk, road = world.walk_network, world.road_network
    edges = sorted(
        ((u, v, d) for u, v, d in walk.edges() if d["kind"] not in _NO_OBJECTS_BESIDE and d["length_m"] >= 1.0),
        key=lambda e: (str(e[0]), str(e[1])),
    )
    if not edges or density_per_100m == 0:
        return ()
    lengths = np.array([d["length_m"] for _, _, d in edges])
    target = int(round(density_per_100m * lengths.sum() / 100.0))
    probs = lengths / lengths.sum()

    rng = np.random.default_rng(seed)
    buildings = shapely.STRtree([b.footprint for b in world.buildings]) if world.buildings else None
    grid = _Grid()
    for o in world.objects:
        if not o.indoor and o.position[2] < 0.5:  # on the ground: a wall camera is no obstacle here
            grid.add(o.footprint())
    cats = [CATEGORIES[c] for c in categories]

    placed: list[MapObject] = []
    for _ in range(target * max_attempts_per_object):
        if len(placed) >= target:
            break
        # every attempt makes the same draws, whatever rejects it
        e = int(rng.choice(len(edges), p=probs))
        t, side, off, ci, flip, jitter = rng.random(), rng.integers(2), rng.uniform(*offset_m), rng.integers(len(cats)), rng.integers(2), rng.normal(0.0, 0.15)
        cat = cats[int(ci)]
        line = edges[e][2]["geometry"]
        s = float(t) * line.length
        p = line.interpolate(s)
        a, b = line.interpolate(max(0.0, s - 0.05)), line.interpolate(min(line.length, s + 0.05))
        heading = math.atan2(b.y - a.y, b.x - a.x)
        normal = heading + (math.pi / 2 if side else -math.pi / 2)
        x, y = p.x + off * math.cos(normal), p.y + off * math.sin(normal)
        yaw = heading + (math.pi if flip else 0.0) + float(jitter)
        yaw = math.atan2(math.sin(yaw), math.cos(yaw))
        fp = box_footprint(x, y, cat.size[0], cat.size[1], yaw)
        if buildings is not None and len(buildings.query(fp, predicate="dwithin", distance=clearance_m)):
            continue
        if walk.edges_near(fp, clearance_m) or (len(road) and road.edges_near(fp, clearance_m)):
            continue
        if grid.near(fp, clearance_m):
            continue
        grid.add(fp)
        placed.append(MapObject(
            id=f"synthetic/{len(placed):05d}", category=cat.name, label=cat.label,
            position=(x, y, cat.elevation_m), size=cat.size, yaw=yaw, source="synthetic",
        ))
    return tuple(placed)


def with_synthetic(world: World, seed: int, **kwargs) -> World:
    """`world` with `place_synthetic(world, seed, **kwargs)` added to its objects (and its
    bounds grown to hold them)."""
    objects = world.objects + place_synthetic(world, seed, **kwargs)
    bounds = world_bounds(world.buildings, objects, world.walk_network, world.road_network)
    return replace(world, objects=objects, bounds=bounds)
