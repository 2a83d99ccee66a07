"""The simulator's static world from an offline map: buildings, small objects, the walking and
road networks, in the local ENU frame (`shared.geodesy.EnuFrame`). A pure core: it reads the
map file and nothing else; synthetic objects are deterministic given a seed."""

from services.sim.world.labels import (
    CATEGORIES,
    SYNTHETIC,
    Category,
    category_for_tags,
    category_for_text,
)
from services.sim.world.load import default_map_path, load_world
from services.sim.world.model import Building, EdgePoint, MapObject, WalkNetwork, World
from services.sim.world.synthetic import place_synthetic, with_synthetic

__all__ = [
    "CATEGORIES", "SYNTHETIC", "Building", "Category", "EdgePoint", "MapObject", "WalkNetwork", "World",
    "category_for_tags", "category_for_text", "default_map_path", "load_world", "place_synthetic",
    "with_synthetic",
]
