"""How people would ask for a target: descriptions of several families, each checked against the
map to fit the target and nothing else.

A person asking a robot for the fire hydrant does not say "take me to the fire hydrant" when
three stand in the area: they say "the hydrant at the corner of Kaivokatu and Keskuskatu", "the
one across Mikonkatu from Ateneum", or only "I need cash". The task maker draws one family per
task (with the task seed) among those that fit its target, and writes the family and the
evidence (why the words fit it alone) into the task.

Families (what each needs of the map):
- `plain`: "go to the bench" — the only one of its kind in the area.
- `landmark`: "the bench by Ateneum" — the only one of its kind within `NEAR_M` of the building.
- `direction`: "the bench north-east of Ateneum" — as landmark, with the compass bearing.
- `street`: "the bench on Kaivokatu" — the only one of its kind whose nearest named street,
  within `ON_STREET_M`, is that street.
- `corner`: "the bench at the corner of Kaivokatu and Keskuskatu" — the only one within
  `CORNER_M` of where the two named streets meet.
- `across`: "the bench across Kaivokatu from Ateneum" — by that street (its nearest, within
  `ACROSS_STREET_M`), the only one of its kind within `ACROSS_M` of the building whose line
  of sight to it crosses that street.
- `line`: "the stop for the 7 to Pasila" — a stop by a line that serves it, from the map's
  route relations, when no other stop in the area serves that line in that direction.
- `named`: "the Aleksis Kivi Memorial", "the Rautatientori bus stop", "the Otto ATM by the
  station" — a name (or brand) the map records, English first, with a landmark when the
  name alone is shared.
- `attribute`: "bus stop 2047" — a stop's code, which the robot's map knowledge keeps and no
  other stop in the area has (a parking meter's number, a statue's artist, a building's
  architect or year are in the map but not in the robot's graph: not asked for).
- `purpose`: "I need cash", "where can I lock my bike" — what the target is for, when it is
  the only thing in the area for it (or near a landmark: "I need cash, somewhere near Ateneum").
- `question`: "is there a post box near Ateneum? take me there".
- Buildings also by `english_name`, `local_name` (the map's own, often Finnish, name when
  it has an English one too), `other_name` (alt_name, loc_name, short_name, official_name,
  old_name: "Steissi" for the central station) and `kind_on_street` ("the museum on
  Kaivokatu", when no place of the map's knowledge of that kind is by the street either).

Shops by brand are hardly in this map's data (few carry `brand`): an ATM is asked for by its
operator's name. Pure: the map comes in as a `World` and its `MapKnowledge`.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import LineString, Point
from shapely.ops import nearest_points

from services.sim.tasks import Phrasing, direction_word
from shared.world.knowledge import MapKnowledge
from shared.world.model import Building, MapObject, World

NEAR_M = 30.0  # "by the library": within this of its outline
ON_STREET_M = 15.0  # "on Kaivokatu": its nearest named street, this near
CORNER_M = 20.0  # "at the corner of A and B": this near to where they meet
ACROSS_M = 40.0  # "across A from B": this near to B, the street between them
ACROSS_STREET_M = 12.0  # and the thing this near to the street (on its far pavement)
STOP_M = 10.0  # a stop of the map's knowledge this near a bus-stop object is its stop
SAME_PLACE_M = 3.0  # another of the kind this near is the same place for a robot with a 10 m radius

# what a thing is for, as people say it: category (objects) or kind word (buildings)
PURPOSES: dict[str, tuple[str, ...]] = {
    "atm": ("I need cash", "where can I get some cash", "I need to withdraw money"),
    "post_box": ("I need to post a letter", "where can I mail this letter"),
    "public_toilet": ("I need a toilet", "somewhere to wash my hands", "I need the restroom"),
    "bus_stop": ("where can I catch a bus", "I need to take the bus"),
    "bicycle_rack": ("where can I lock my bike", "somewhere to park my bicycle"),
    "bike_share_station": ("where can I rent a city bike", "I want to borrow a city bike"),
    "ticket_machine": ("I need to buy a transit ticket", "where can I buy a bus ticket"),
    "parking_meter": ("I need to pay for my parking", "where do I pay for parking"),
    "trash_can": ("where can I throw this away", "I need to get rid of some litter"),
    "waste_basket": ("where can I throw this away", "I need to get rid of some litter"),
    "bench": ("I need to sit down for a moment", "somewhere to sit"),
    "drinking_water": ("I'm thirsty, where can I get some water",),
    "charging_station": ("where can I charge my car", "I need to charge my electric car"),
    "vending_machine": ("I want a snack from a machine",),
    "museum": ("I'd like to visit a museum", "I want to see an exhibition"),
    "theatre": ("I want to see a play", "where can I watch a play tonight"),
    "railway station": ("I need to catch a train", "where can I take the train"),
    "library": ("I want to borrow a book", "I need a quiet place to read"),
    "café": ("I need a coffee", "where can I get a coffee"),
    "fast-food kiosk": ("I'm hungry, somewhere for a quick bite", "where can I grab something to eat"),
    "shopping centre": ("I need to do some shopping", "where can I go shopping"),
    "hotel": ("I need a room for the night",),
    "church": ("I'd like to visit a church",),
    "cathedral": ("I'd like to visit the cathedral",),
    "pharmacy": ("I need a pharmacy", "where can I buy some medicine"),
}

# a building's kind as people name it, from its tags (the first that says)
KIND_WORDS: tuple[tuple[str, str, str], ...] = (
    ("tourism", "museum", "museum"), ("amenity", "theatre", "theatre"), ("amenity", "library", "library"),
    ("amenity", "cafe", "café"), ("amenity", "fast_food", "fast-food kiosk"), ("amenity", "pharmacy", "pharmacy"),
    ("amenity", "place_of_worship", "church"), ("tourism", "hotel", "hotel"), ("shop", "mall", "shopping centre"),
    ("public_transport", "station", "railway station"), ("building", "train_station", "railway station"),
    ("building", "cathedral", "cathedral"), ("building", "church", "church"), ("building", "museum", "museum"),
    ("building", "hotel", "hotel"), ("building", "mall", "shopping centre"), ("building", "kiosk", "kiosk"),
    ("building", "university", "university building"), ("building", "school", "school"),
)

# the map knowledge's place kinds a building's kind word also names
PLACE_KINDS_OF: dict[str, set[str]] = {
    "fast-food kiosk": {"fast food", "kiosk shop"}, "café": {"cafe"}, "museum": {"museum"}, "theatre": {"theatre"},
    "library": {"library"}, "railway station": {"station"}, "hotel": {"hotel", "hostel"}, "church": {"church"},
    "pharmacy": {"pharmacy"}, "shopping centre": {"mall", "department store shop"}, "kiosk": {"kiosk shop"},
}

OTHER_NAME_TAGS = ("alt_name", "loc_name", "short_name", "official_name", "old_name")


def article(word: str) -> str:
    return "an" if word[:1].lower() in "aeiou" else "a"


def kind_word(building: Building) -> str | None:
    tags = {**building.osm_tags, "building": building.osm_tags.get("building", building.kind)}
    for key, value, word in KIND_WORDS:
        if tags.get(key) == value:
            return word
    return None


def english_name(building: Building) -> str | None:
    return building.names.get("name:en") or building.name


@dataclass(frozen=True)
class _Street:
    name: str
    geometry: object  # a shapely line or lines, map frame


class MapIndex:
    """The map's named streets, corners, places, buildings and objects, as the phrasing reads
    them: the streets, corners and places (stops with the lines that serve them) are the map
    knowledge the graph service gives the robot (`shared.world.knowledge`), so a description
    names only what the robot's graph can know. `scope(x, y)`: what counts as the area when a
    description is checked to fit one thing only (a margin beyond the task area, so that a twin
    just outside it counts)."""

    def __init__(self, world: World, knowledge: MapKnowledge | None = None,
                 scope: Callable[[float, float], bool] = lambda x, y: True):
        self.world = world
        knowledge = knowledge or MapKnowledge()
        self.objects = [o for o in world.objects if not o.indoor and scope(o.position[0], o.position[1])]
        self.xy = np.array([o.position[:2] for o in self.objects], float).reshape(-1, 2)
        self.categories = np.array([o.category for o in self.objects])
        self.buildings = [b for b in world.buildings if b.name]
        self.scoped_buildings = [b for b in self.buildings if scope(*b.centroid_xy)]
        # one part per line, so that "the nearest street" is measured to the nearest part
        self.streets = [_Street(street.label, part) for street in knowledge.streets
                        for part in getattr(street.geometry, "geoms", [street.geometry])]
        self.street_tree = shapely.STRtree([s.geometry for s in self.streets]) if self.streets else None
        labels = {street.id: street.label for street in knowledge.streets}
        corners: dict[tuple[str, str], list[tuple[float, float]]] = {}
        for corner in knowledge.intersections:
            a, b = sorted(labels.get(i, i) for i in corner.streets)
            corners.setdefault((a, b), []).append(corner.xy)
        self.corners = {k: np.array(v, float) for k, v in corners.items()}
        self.stops = [p for p in knowledge.places if p.is_stop and scope(*p.xy)]
        self.places = [p for p in knowledge.places if scope(*p.xy)]
        self.building_tree = shapely.STRtree([b.footprint for b in self.buildings]) if self.buildings else None

    # --- what is where ---------------------------------------------------------------------
    def same_kind(self, obj: MapObject) -> np.ndarray:
        """Indices of the objects of obj's kind, not obj itself nor at its place."""
        gap = np.hypot(*(self.xy - obj.position[:2]).T) if len(self.xy) else np.zeros(0)
        return np.flatnonzero((self.categories == obj.category) & (gap > SAME_PLACE_M))

    def nearest_street(self, x: float, y: float, within: float) -> str | None:
        if self.street_tree is None:
            return None
        point = Point(x, y)
        hits = self.street_tree.query(point, predicate="dwithin", distance=within)
        if not len(hits):
            return None
        best = min(hits, key=lambda i: (self.streets[int(i)].geometry.distance(point), self.streets[int(i)].name))
        return self.streets[int(best)].name

    def street_between(self, a: tuple[float, float], b: tuple[float, float]) -> str | None:
        """The named street the straight line from a to b crosses (the first on the way)."""
        if self.street_tree is None:
            return None
        line = LineString([a, b])
        hits = [int(i) for i in self.street_tree.query(line, predicate="intersects")]
        if not hits:
            return None
        start = Point(a)
        return min((start.distance(line.intersection(self.streets[i].geometry)), self.streets[i].name) for i in hits)[1]

    def nearest_building(self, x: float, y: float, within: float) -> tuple[Building, float] | None:
        if self.building_tree is None:
            return None
        point = Point(x, y)
        hits = self.building_tree.query(point, predicate="dwithin", distance=within)
        if not len(hits):
            return None
        found = min((self.buildings[int(i)].footprint.distance(point), self.buildings[int(i)].id, int(i)) for i in hits)
        return self.buildings[found[2]], float(found[0])

    def places_of_kind(self, word: str, building: Building) -> list:
        """The map's places (not in `building`) of the kind `word` names: what else the robot's
        graph would take "the museum" or "a coffee" for."""
        kinds = PLACE_KINDS_OF.get(word, {word})
        return [p for p in self.places if p.kind in kinds and not building.footprint.buffer(2.0).contains(Point(p.xy))]

    def places_of_kind_on(self, word: str, street: str, building: Building) -> list:
        lines = [s.geometry for s in self.streets if s.name == street]
        return [p for p in self.places_of_kind(word, building)
                if any(line.distance(Point(p.xy)) <= ON_STREET_M * 2 for line in lines)]

    def kind_near(self, obj: MapObject, building: Building, within: float) -> list[int]:
        """Others of obj's kind within `within` of the building's outline."""
        return [int(i) for i in self.same_kind(obj)
                if building.footprint.distance(Point(*self.xy[int(i)])) <= within]


class Phrasings(list):
    """The phrasings found for one target, each family's wordings without repeats."""

    def add(self, family: str, texts: Iterable[str], evidence: str) -> None:
        texts = tuple(dict.fromkeys(texts))
        if texts:
            self.append(Phrasing(family=family, texts=texts, evidence=evidence))


def _label_words(obj: MapObject, paraphrases: dict[str, tuple[str, ...]]) -> tuple[str, ...]:
    return tuple(dict.fromkeys((obj.label, *paraphrases.get(obj.label.lower(), ()))))


def object_phrasings(obj: MapObject, index: MapIndex, roaming: bool,
                     paraphrases: dict[str, tuple[str, ...]]) -> list[Phrasing]:
    """Every family that describes `obj` and nothing else in the index's area. `roaming`: a
    kind the crowd parks anywhere (only a description by a place can say which one is meant)."""
    x, y = obj.position[0], obj.position[1]
    labels = _label_words(obj, paraphrases)
    kind_count = 1 + len(index.same_kind(obj))
    out = Phrasings()
    add = out.add

    alone = kind_count == 1 and not roaming
    if alone:
        add("plain", (t.format(label=label) for label in labels
                      for t in ("go to the {label}", "find the {label}", "take me to the {label}")),
            f"the only {obj.label} in the area")
    near = index.nearest_building(x, y, NEAR_M)
    landmark = None
    if near is not None and not index.kind_near(obj, near[0], NEAR_M):
        landmark = english_name(near[0])
        others = kind_count - 1
        evidence = f"the only {obj.label} within {NEAR_M:.0f} m of {landmark} ({others} more in the area)"
        add("landmark", (t.format(label=label, near=landmark) for label in labels
                         for t in ("go to the {label} near {near}", "find the {label} by {near}",
                                   "take me to the {label} next to {near}", "head for the {label} beside {near}")),
            evidence)
        cx, cy = near[0].centroid_xy
        if math.hypot(x - cx, y - cy) >= 1.0:
            direction = direction_word(x - cx, y - cy)
            add("direction", (t.format(label=label, near=landmark, direction=direction) for label in labels
                              for t in ("go to the {label} {direction} of {near}",
                                        "find the {label} on the {direction} side of {near}")),
                evidence + f"; it is {direction} of the building's centre")
        add("question", (t.format(a=article(label), label=label, near=landmark) for label in labels[:2]
                         for t in ("is there {a} {label} near {near}? take me there",
                                   "is there {a} {label} by {near}? I'd like to go to it")), evidence)
    if roaming:  # the crowd parks its own anywhere along the streets: only a building says which is meant
        return out
    street = index.nearest_street(x, y, ON_STREET_M)
    if street is not None:
        rivals = [i for i in index.same_kind(obj)
                  if index.nearest_street(*index.xy[i], ON_STREET_M) == street]
        if not rivals:
            add("street", (t.format(label=label, street=street) for label in labels
                           for t in ("go to the {label} on {street}", "find the {label} along {street}")),
                f"the only {obj.label} whose nearest named street, within {ON_STREET_M:.0f} m, is {street}")
            if landmark is None:
                add("question", (f"is there {article(label)} {label} on {street}? take me there" for label in labels[:2]),
                    f"the only {obj.label} on {street}")
    corner = _nearest_corner(index, x, y)
    if corner is not None:
        (a, b), points = corner
        rivals = [i for i in index.same_kind(obj)
                  if np.min(np.hypot(*(points - index.xy[i]).T)) <= CORNER_M]
        if not rivals:
            add("corner", (t.format(label=label, a=a, b=b) for label in labels
                           for t in ("go to the {label} at the corner of {a} and {b}",
                                     "the {label} where {a} meets {b}, please")),
                f"the only {obj.label} within {CORNER_M:.0f} m of where {a} and {b} meet")
    across = _across(index, obj)
    if across is not None:
        street_name, building = across
        name = english_name(building)
        add("across", (t.format(label=label, street=street_name, near=name) for label in labels
                       for t in ("go to the {label} across {street} from {near}",
                                 "find the {label} on the other side of {street} from {near}")),
            f"the only {obj.label} within {ACROSS_M:.0f} m of {name} with {street_name} between them")
    name = obj.osm_tags.get("name:en") or obj.name
    if name:
        _named(obj, name, index, landmark, add)
    _object_attributes(obj, index, add)
    _lines(obj, index, add)
    purposes = PURPOSES.get(obj.category, ())
    if purposes and alone:
        add("purpose", purposes, f"the only {obj.label} in the area")
    elif purposes and landmark is not None:
        add("purpose", (f"{p}, somewhere near {landmark}" for p in purposes),
            f"the only {obj.label} within {NEAR_M:.0f} m of {landmark}")
    return out


def _nearest_corner(index: MapIndex, x: float, y: float):
    best = None
    for names, points in index.corners.items():
        d = float(np.min(np.hypot(*(points - (x, y)).T)))
        if d <= CORNER_M and (best is None or (d, names) < (best[0], best[1][0])):
            best = (d, (names, points))
    return None if best is None else best[1]


def _across(index: MapIndex, obj: MapObject):
    """(street, building): a named building within ACROSS_M whose nearest point is across a
    named street from obj, and no other of obj's kind so placed."""
    if index.building_tree is None:
        return None
    x, y = obj.position[0], obj.position[1]
    point = Point(x, y)
    hits = sorted(index.building_tree.query(point, predicate="dwithin", distance=ACROSS_M),
                  key=lambda i: (index.buildings[int(i)].footprint.distance(point), index.buildings[int(i)].id))
    for i in hits:
        building = index.buildings[int(i)]
        if building.footprint.distance(point) < 8.0:
            continue  # beside it, not across anything
        nearest = nearest_points(building.footprint, point)[0]
        street = index.street_between((x, y), (nearest.x, nearest.y))
        if street is None or index.nearest_street(x, y, ACROSS_STREET_M) != street:
            continue
        rivals = []
        for j in index.same_kind(obj):
            p = Point(*index.xy[j])
            if building.footprint.distance(p) <= ACROSS_M:
                q = nearest_points(building.footprint, p)[0]
                if index.street_between(tuple(index.xy[j]), (q.x, q.y)) == street:
                    rivals.append(j)
        if not rivals:
            return street, building
    return None


def _named(obj: MapObject, name: str, index: MapIndex, landmark: str | None, add) -> None:
    """By the name (or operator's brand) the map gives it: alone if no other of its kind has it."""
    label = obj.label
    twins = [i for i in index.same_kind(obj)
             if (index.objects[i].osm_tags.get("name:en") or index.objects[i].name or "").casefold() == name.casefold()]
    bare = re.sub(r"\s*\(.*?\)\s*", " ", name).strip()
    if not twins:
        if obj.category in ("sculpture", "artwork", "memorial", "statue") or label.lower() in name.lower():
            texts = (f"take me to the {bare}", f"go to {bare}")
        else:
            texts = (f"take me to the {bare} {label}", f"go to the {label} called {bare}")
        add("named", texts, f"the only {label} named {name!r} in the area")
        return
    ref = obj.osm_tags.get("ref") or obj.osm_tags.get("local_ref")
    if ref and not any(index.objects[i].osm_tags.get("ref") == ref or index.objects[i].osm_tags.get("local_ref") == ref
                       for i in twins):
        add("named", (f"go to the {bare} {label}, number {ref}", f"take me to {label} {ref} at {bare}"),
            f"{len(twins) + 1} {label}s are named {name!r}; only this one is number {ref}")
    elif landmark is not None:
        add("named", (f"go to the {bare} {label} near {landmark}", f"the {bare} {label} by {landmark}, please"),
            f"the only {label} named {name!r} within {NEAR_M:.0f} m of {landmark}")


def _lines(obj: MapObject, index: MapIndex, add) -> None:
    """A stop by a line that serves it ("the stop for the 7 to Pasila"): a line and direction
    that stop alone serves in the area."""
    if not index.stops or obj.category not in ("bus_stop", "tram_stop", "platform"):
        return
    x, y = obj.position[0], obj.position[1]
    gaps = [math.hypot(p.xy[0] - x, p.xy[1] - y) for p in index.stops]
    mine = int(np.argmin(gaps))
    if gaps[mine] > STOP_M:
        return
    stop = index.stops[mine]
    others = [p for i, p in enumerate(index.stops) if i != mine and gaps[i] > SAME_PLACE_M]
    for route in sorted(stop.routes, key=lambda r: (r.ref, r.destination)):
        if not route.ref or not re.fullmatch(r"\d+[A-Za-z]?|[A-Za-z]", route.ref) or not route.destination:
            continue
        if any(r.ref == route.ref and r.destination == route.destination for p in others for r in p.routes):
            continue
        mode = route.mode.replace("_", " ")
        add("line", (f"take me to the stop for the {route.ref} to {route.destination}",
                     f"where do I catch the {mode} {route.ref} to {route.destination}? take me to the stop",
                     f"go to the stop where I catch the {route.ref} to {route.destination}"),
            f"the only stop in the area served by {mode} {route.ref} to {route.destination} (the map's route relations)")
        return


def _object_attributes(obj: MapObject, index: MapIndex, add) -> None:
    """A stop by its code ("bus stop 2047"): the one attribute of a thing on the street that
    the robot's graph holds (its map knowledge keeps a stop's `ref`; a parking meter's number
    or a statue's artist it does not)."""
    ref = obj.osm_tags.get("ref")
    if not ref or len(ref) < 3 or obj.category not in ("bus_stop", "tram_stop") or not index.stops:
        return
    x, y = obj.position[0], obj.position[1]
    if min(math.hypot(p.xy[0] - x, p.xy[1] - y) for p in index.stops) > STOP_M:
        return
    if any(o.osm_tags.get("ref") == ref for o in (index.objects[i] for i in index.same_kind(obj))):
        return
    add("attribute", (f"go to {obj.label} number {ref}", f"take me to {obj.label} {ref}"),
        f"the only {obj.label} with the code {ref} in the area (ref)")


def building_phrasings(building: Building, index: MapIndex) -> list[Phrasing]:
    """Every family that names `building` and no other."""
    out = Phrasings()
    add = out.add

    def unique(name: str) -> bool:
        folded = name.casefold()
        return not any(b is not building and any(n.casefold() == folded for n in b.names.values())
                       for b in index.buildings)

    english, local = english_name(building), building.name
    if english and unique(english):
        add("english_name", (t.format(name=english) for t in ("take me to {name}", "go to {name}", "navigate to {name}",
                                                              "I want to go to {name}", "head to {name}")),
            f"no other building is called {english!r}")
        add("question", (f"where is {english}? take me there", f"can you take me to {english}?"),
            f"no other building is called {english!r}")
    if local and english and local != english and unique(local):
        add("local_name", (f"take me to {local}", f"go to {local}"),
            f"{local!r} is the map's own name of {english} (name), no other building's")
    for tag in OTHER_NAME_TAGS:
        other = building.osm_tags.get(tag) or building.names.get(tag)
        if other and other not in (english, local) and unique(other):
            add("other_name", (f"take me to {other}", f"go to {other}"), f"{other!r} is the map's {tag} of {english}")
    word = kind_word(building)
    street = (building.osm_tags.get("addr:street") or "").split(",")[0].strip()
    others = [b for b in index.scoped_buildings if b is not building]
    if word and street and not any(kind_word(b) == word and (b.osm_tags.get("addr:street") or "").split(",")[0].strip() == street
                                   for b in others) and not index.places_of_kind_on(word, street, building):
        add("kind_on_street", (f"go to the {word} on {street}", f"take me to the {word} on {street}"),
            f"the only {word} in the area whose address is on {street}, and no place of its kind by that street")
    purposes = PURPOSES.get(word or "", ())
    if purposes and not any(kind_word(b) == word for b in others) and not index.places_of_kind(word, building):
        add("purpose", purposes, f"the only {word} in the area")
    return out
