"""Long-term change between "days": some objects are removed, some moved, some new ones
appear, so that a graph built yesterday is partly stale today.

Only movable things change (benches and bins get moved, hydrants and post boxes stay); the
buildings and the networks are the same every day. Pure and seeded: day `d` of seed `s` is
always the same world.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from shared.world.labels import CATEGORIES
from shared.world.model import World
from shared.world.synthetic import place_synthetic


@dataclass(frozen=True)
class DayChange:
    removed: tuple[str, ...]
    moved: tuple[str, ...]
    added: tuple[str, ...]


def next_day(
    world: World,
    seed: int,
    day: int = 1,
    *,
    remove_fraction: float = 0.1,
    move_fraction: float = 0.1,
    add_density_per_100m: float = 0.05,
    move_distance_m: tuple[float, float] = (2.0, 8.0),
) -> tuple[World, DayChange]:
    """The world on `day` after `world`, and what changed."""
    for name, value in (("remove_fraction", remove_fraction), ("move_fraction", move_fraction)):
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be within [0, 1], not {value}")
    rng = np.random.default_rng([seed, day])
    movable = [o for o in world.objects if CATEGORIES[o.category].movable and not o.indoor]
    order = rng.permutation(len(movable))
    n_remove = int(round(remove_fraction * len(movable)))
    n_move = int(round(move_fraction * len(movable)))
    removed = {movable[i].id for i in order[:n_remove]}
    moved_ids = [movable[i].id for i in order[n_remove : n_remove + n_move]]

    objects = []
    moved = []
    for obj in world.objects:
        if obj.id in removed:
            continue
        if obj.id in moved_ids:
            new_xy = _nearby_free_spot(world, obj, rng, move_distance_m)
            if new_xy is not None:
                obj = dataclasses.replace(obj, position=(new_xy[0], new_xy[1], obj.position[2]), yaw=float(rng.uniform(-math.pi, math.pi)))
                moved.append(obj.id)
        objects.append(obj)
    kept = dataclasses.replace(world, objects=tuple(objects))
    fresh = place_synthetic(kept, seed * 1000 + day, density_per_100m=add_density_per_100m)
    fresh = tuple(dataclasses.replace(o, id=f"day{day}/{o.id}") for o in fresh)
    changed = dataclasses.replace(kept, objects=kept.objects + fresh)
    return changed, DayChange(tuple(sorted(removed)), tuple(sorted(moved)), tuple(o.id for o in fresh))


def _nearby_free_spot(world: World, obj, rng: np.random.Generator, distance_m: tuple[float, float]):
    """A spot a few metres away that is neither in a building nor on a path."""
    for _ in range(20):
        r = rng.uniform(*distance_m)
        a = rng.uniform(-math.pi, math.pi)
        x, y = obj.position[0] + r * math.cos(a), obj.position[1] + r * math.sin(a)
        if world.building_at(x, y) is not None:
            continue
        if world.walk_network.snap(x, y)[1] < 0.5 + max(obj.size[:2]) / 2:
            continue
        return x, y
    return None
