"""Object categories: the open-vocabulary label each OSM tag becomes, with paraphrases and the
physical size of the primitive the simulator ray-casts.

A category has a stable id (`name`, snake case), the plain label a detector would print
(`label`), paraphrases a person or an open-vocabulary detector might use instead, a size
`(l, w, h)` in metres (l along the object's yaw, w across it, h up), and the height of the
primitive's base above the ground (`elevation_m`: a wall-mounted camera is not on the
ground). `movable` marks what may be moved between days (quasi-static objects).

`OSM_TAGS` maps `(key, value)` to a category, first match in table order wins; `OSM_REFINE`
refines a match by a further tag (`amenity=vending_machine` + `vending=parking_tickets` is a
parking meter). `SYNTHETIC` lists the categories the synthetic placer draws from.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class Category:
    name: str
    label: str
    size: tuple[float, float, float]
    paraphrases: tuple[str, ...] = ()
    elevation_m: float = 0.0
    movable: bool = False

    @property
    def names(self) -> tuple[str, ...]:
        """The label first, then its paraphrases."""
        return (self.label, *self.paraphrases)


def _c(name, label, size, paraphrases=(), elevation_m=0.0, movable=False) -> Category:
    return Category(name, label, tuple(float(s) for s in size), tuple(paraphrases), elevation_m, movable)


_ALL = [
    # --- street furniture the map knows about ---------------------------------------------
    _c("post_box", "post box", (0.5, 0.4, 1.3), ("mailbox", "letter box", "postbox")),
    _c("fire_hydrant", "fire hydrant", (0.4, 0.4, 0.8), ("hydrant", "fire plug")),
    # an OSM bus stop is the stop's sign pole, not the shelter (often on the footway itself)
    _c("bus_stop", "bus stop", (0.3, 0.3, 2.6), ("bus stop sign", "bus stop pole")),
    _c("bench", "bench", (1.8, 0.6, 0.9), ("park bench", "seat", "bench seat")),
    _c("trash_can", "trash can", (0.5, 0.5, 1.0), ("garbage bin", "waste basket", "rubbish bin", "litter bin")),
    _c("bicycle_rack", "bicycle rack", (3.0, 0.8, 0.9), ("bike rack", "bicycle parking", "bike stand")),
    _c("street_lamp", "street lamp", (0.3, 0.3, 6.0), ("lamp post", "street light", "light pole")),
    _c("vending_machine", "vending machine", (1.0, 0.8, 1.9), ("snack machine", "drinks machine")),
    _c("parking_meter", "parking meter", (0.4, 0.3, 1.6), ("parking ticket machine", "pay station")),
    _c("parcel_locker", "parcel locker", (2.0, 0.7, 2.0), ("package locker", "parcel terminal")),
    _c("ticket_machine", "ticket machine", (0.8, 0.6, 1.8), ("ticket vending machine", "transit ticket machine")),
    _c("drinking_fountain", "drinking fountain", (0.5, 0.5, 1.0), ("water fountain", "drinking water tap")),
    _c("recycling_bin", "recycling bin", (1.5, 1.0, 1.5), ("recycling container", "recycling point")),
    _c("phone_booth", "phone booth", (1.0, 1.0, 2.3), ("telephone booth", "public telephone")),
    _c("security_camera", "security camera", (0.3, 0.3, 0.3), ("surveillance camera", "cctv camera"), elevation_m=3.0),
    _c("sculpture", "sculpture", (1.5, 1.5, 2.5), ("statue", "public artwork", "monument")),
    _c("picnic_table", "picnic table", (2.0, 1.6, 0.8), ("outdoor table", "picnic bench")),
    _c("bollard", "bollard", (0.2, 0.2, 1.0), ("traffic bollard", "bollard post")),
    _c("atm", "ATM", (0.8, 0.6, 1.8), ("cash machine", "cash point", "bank machine")),
    _c("public_toilet", "public toilet", (2.5, 2.0, 2.6), ("restroom", "toilet", "washroom")),
    _c("bike_share_station", "bike-share station", (6.0, 0.8, 1.2), ("bicycle rental", "city bike station", "bike rental dock")),
    _c("dumpster", "dumpster", (2.0, 1.5, 1.4), ("garbage container", "waste container", "skip bin")),
    _c("fountain", "fountain", (3.0, 3.0, 1.5), ("water feature", "decorative fountain")),
    _c("street_clock", "street clock", (0.5, 0.5, 4.0), ("public clock", "clock post")),
    _c("ev_charger", "EV charger", (0.6, 0.4, 1.6), ("charging station", "electric car charger")),
    _c("grit_bin", "grit bin", (1.0, 0.6, 0.8), ("salt bin", "sand box")),
    _c("life_buoy", "life buoy", (0.8, 0.2, 1.5), ("life ring", "lifebuoy stand")),
    _c("information_board", "information board", (1.2, 0.2, 2.0), ("map board", "notice board", "sign board")),
    _c("utility_pole", "utility pole", (0.3, 0.3, 8.0), ("telegraph pole", "power pole")),
    _c("flagpole", "flagpole", (0.2, 0.2, 10.0), ("flag pole", "flagstaff")),
    _c("utility_cabinet", "utility cabinet", (1.0, 0.5, 1.3), ("street cabinet", "electrical box", "junction box")),
    _c("advertising_column", "advertising column", (1.2, 1.2, 3.0), ("advertising pillar", "billboard column")),
    _c("ashtray", "ashtray", (0.3, 0.3, 1.0), ("ash bin", "cigarette bin")),
    # --- small things the map does not hold: placed by synthetic.py ------------------------
    _c("potted_plant", "potted plant", (0.6, 0.6, 1.0), ("plant pot", "flower pot", "planter")),
    _c("traffic_cone", "traffic cone", (0.4, 0.4, 0.7), ("road cone", "safety cone", "pylon"), movable=True),
    _c("scooter", "scooter", (1.1, 0.5, 1.2), ("e-scooter", "electric scooter", "kick scooter"), movable=True),
    _c("shopping_cart", "shopping cart", (0.9, 0.6, 1.0), ("shopping trolley", "grocery cart"), movable=True),
    _c("bicycle", "bicycle", (1.8, 0.6, 1.1), ("bike", "parked bike", "cycle"), movable=True),
    _c("planter_box", "planter box", (1.5, 0.6, 0.6), ("flower box", "raised planter")),
    _c("a_frame_sign", "sandwich board", (0.6, 0.5, 1.0), ("a-frame sign", "sidewalk sign", "street sign board"), movable=True),
    _c("wheelie_bin", "wheelie bin", (0.6, 0.7, 1.1), ("rolling trash bin", "garbage cart", "wheeled bin"), movable=True),
    _c("stroller", "stroller", (0.9, 0.6, 1.0), ("pram", "baby carriage", "pushchair"), movable=True),
    _c("cardboard_box", "cardboard box", (0.5, 0.5, 0.4), ("carton", "package", "parcel box"), movable=True),
    _c("motorcycle", "motorcycle", (2.1, 0.8, 1.2), ("motorbike", "moped"), movable=True),
    _c("newspaper_box", "newspaper box", (0.5, 0.45, 1.1), ("newspaper vending box", "news rack")),
    _c("construction_barrier", "construction barrier", (2.0, 0.5, 1.0), ("road barrier", "safety barrier", "barricade"), movable=True),
    _c("cafe_table", "cafe table", (0.8, 0.8, 0.75), ("bistro table", "outdoor cafe table"), movable=True),
    _c("chair", "chair", (0.5, 0.5, 0.9), ("outdoor chair", "folding chair"), movable=True),
    _c("suitcase", "suitcase", (0.5, 0.3, 0.7), ("luggage", "rolling suitcase"), movable=True),
    _c("street_sign", "street sign", (0.1, 0.6, 2.5), ("road sign", "sign post")),
    _c("fire_extinguisher", "fire extinguisher", (0.25, 0.25, 0.6), ("extinguisher",), movable=True),
]

CATEGORIES: dict[str, Category] = {c.name: c for c in _ALL}

# (key, value) → category name; first match in this order wins
OSM_TAGS: dict[tuple[str, str], str] = {
    ("amenity", "post_box"): "post_box",
    ("emergency", "fire_hydrant"): "fire_hydrant",
    ("highway", "bus_stop"): "bus_stop",
    ("amenity", "bench"): "bench",
    ("leisure", "picnic_table"): "picnic_table",
    ("amenity", "waste_basket"): "trash_can",
    ("amenity", "bicycle_parking"): "bicycle_rack",
    ("amenity", "bicycle_rental"): "bike_share_station",
    ("highway", "street_lamp"): "street_lamp",
    ("amenity", "vending_machine"): "vending_machine",
    ("amenity", "parking_entrance"): "information_board",  # what one sees at street level: its sign
    ("amenity", "drinking_water"): "drinking_fountain",
    ("amenity", "recycling"): "recycling_bin",
    ("amenity", "waste_disposal"): "dumpster",
    ("amenity", "telephone"): "phone_booth",
    ("man_made", "surveillance"): "security_camera",
    ("tourism", "artwork"): "sculpture",
    ("amenity", "artwork"): "sculpture",
    ("historic", "memorial"): "sculpture",
    ("barrier", "bollard"): "bollard",
    ("amenity", "atm"): "atm",
    ("amenity", "toilets"): "public_toilet",
    ("amenity", "fountain"): "fountain",
    ("amenity", "clock"): "street_clock",
    ("amenity", "charging_station"): "ev_charger",
    ("amenity", "grit_bin"): "grit_bin",
    ("amenity", "life_ring"): "life_buoy",
    ("emergency", "life_ring"): "life_buoy",
    ("emergency", "lifebuoy"): "life_buoy",
    ("tourism", "information"): "information_board",
    ("man_made", "utility_pole"): "utility_pole",
    ("power", "pole"): "utility_pole",
    ("man_made", "flagpole"): "flagpole",
    ("man_made", "street_cabinet"): "utility_cabinet",
    ("advertising", "column"): "advertising_column",
    ("man_made", "advertising"): "advertising_column",
    ("amenity", "ashtray"): "ashtray",
    ("amenity", "parking_meter"): "parking_meter",
    ("emergency", "fire_extinguisher"): "fire_extinguisher",
}

# a match refined by another tag: (key, value) → {(key2, value2): category name}
OSM_REFINE: dict[tuple[str, str], dict[tuple[str, str], str]] = {
    ("amenity", "vending_machine"): {
        ("vending", "parking_tickets"): "parking_meter",
        ("vending", "parcel_pickup"): "parcel_locker",
        ("vending", "parcel_pickup;parcel_mail_in"): "parcel_locker",
        ("vending", "parcel_mail_in;parcel_pickup"): "parcel_locker",
        ("vending", "public_transport_tickets"): "ticket_machine",
    },
    # not a free-standing object: an office, a plaque or a stone set in a wall or the pavement
    ("tourism", "information"): {("information", "office"): ""},
    ("historic", "memorial"): {("memorial", "plaque"): "", ("memorial", "stolperstein"): "", ("memorial", "blue_plaque"): ""},
}

SYNTHETIC: tuple[str, ...] = (
    "potted_plant", "traffic_cone", "scooter", "shopping_cart", "bicycle", "planter_box",
    "a_frame_sign", "wheelie_bin", "stroller", "cardboard_box", "motorcycle", "newspaper_box",
    "construction_barrier", "cafe_table", "chair", "suitcase", "street_sign", "fire_extinguisher",
)


def osm_filter() -> dict[str, list[str]]:
    """The `{key: [values]}` filter that selects every mapped OSM tag (pyrosm's custom_filter)."""
    out: dict[str, list[str]] = {}
    for key, value in OSM_TAGS:
        out.setdefault(key, []).append(value)
    return out


def category_for_tags(tags: Mapping[str, object]) -> Category | None:
    """The category of an OSM feature from its tags, or None when it is not an object we model."""
    for (key, value), name in OSM_TAGS.items():
        if str(tags.get(key, "")) != value:
            continue
        for (key2, value2), refined in OSM_REFINE.get((key, value), {}).items():
            if str(tags.get(key2, "")) == value2:
                name = refined
                break
        return CATEGORIES[name] if name else None
    return None


def category_for_text(text: str) -> Category | None:
    """The category a label, a paraphrase or a category id names (case-insensitive), if any."""
    t = text.strip().lower().replace("_", " ")
    for c in _ALL:
        if t == c.name.replace("_", " ") or t in (n.lower() for n in c.names):
            return c
    return None


def map_categories() -> tuple[str, ...]:
    """The categories some OSM tag maps to."""
    return tuple(dict.fromkeys(n for n in (*OSM_TAGS.values(), *(v for r in OSM_REFINE.values() for v in r.values())) if n))
