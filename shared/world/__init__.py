"""The simulator's static world from an offline map: buildings, small objects, the walking and
road networks, in the local ENU frame (`shared.geodesy.EnuFrame`). A pure core: it reads the
map file and nothing else; synthetic objects are deterministic given a seed."""

from shared.world.labels import (
    CATEGORIES,
    SYNTHETIC,
    Category,
    category_for_tags,
    category_for_text,
)
from shared.world.load import default_map_path, load_world
from shared.world.model import Building, EdgePoint, MapObject, WalkNetwork, World
from shared.world.synthetic import place_synthetic, with_synthetic

__all__ = [
    "CATEGORIES", "SYNTHETIC", "Building", "Category", "EdgePoint", "MapObject", "WalkNetwork", "World",
    "category_for_tags", "category_for_text", "default_map_path", "load_world", "place_synthetic",
    "with_synthetic",
]
