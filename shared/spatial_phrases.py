"""How people point at places, parsed: "the mailbox at the corner of Main Street and Fifth
Avenue", "the bin across the road from the town hall", "the stop where I catch the 4 to the
harbour" become a target description, its relations to anchors, and a transit route wanted.

    query = parse_spatial("the bench in front of the Town Hall")
    query.target      -> "bench"
    query.relations   -> [Relation(kind="front", anchors=["Town Hall"])]

Rules, no model: the left-most relation phrase splits the instruction (the longest where two
start at the same word: "in front of" before "in", "on the corner of" before "on"); the head
before it is the target, the rest names the anchors. Relation kinds:

    near        near X, by X, close to X, at X, around X, outside X
    next_to     next to X, beside X
    corner      at the corner of A and B, the intersection of A and B, where A meets B
    on_street   on S, along S, down S
    across      across the street / road from X, across from X, opposite X; across S from X,
                on the other side of S from X (anchors X and the street S)
    front       in front of X
    behind      behind X, at the back of X
    between     between X and Y
    inside      inside X, in X, within X
    side        on the north side of X, north-east of X (with `bearing`: radians
                counter-clockwise from east, where the target lies seen from X)

A chat model may give the same structure (`SpatialQuery` is its schema); this is also its
fallback. Pure.
"""

from __future__ import annotations

import math
import re
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

RelationKind = Literal["near", "next_to", "corner", "on_street", "across", "front", "behind", "between", "inside",
                       "side"]
RELATION_KINDS: tuple[str, ...] = RelationKind.__args__  # type: ignore[attr-defined]
TWO_ANCHORS = ("corner", "between")

COMPASS = {"east": 0.0, "north-east": 45.0, "northeast": 45.0, "north": 90.0, "north-west": 135.0, "northwest": 135.0,
           "west": 180.0, "south-west": 225.0, "southwest": 225.0, "south": 270.0, "south-east": 315.0,
           "southeast": 315.0}


class Relation(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: RelationKind
    anchors: list[str] = Field(min_length=1, max_length=2)
    bearing: float | None = None  # side: where the target lies seen from the anchor (radians)


class RouteWanted(BaseModel):
    """A transit line asked for: "the 4 to the harbour" → ref "4", destination "the harbour"."""

    model_config = ConfigDict(extra="forbid")

    ref: str
    mode: str | None = None
    destination: str | None = None


class SpatialQuery(BaseModel):
    model_config = ConfigDict(extra="forbid")

    text: str
    target: str  # what is wanted ("post box"); "" when the anchor is the place itself ("the corner of A and B")
    relations: list[Relation] = Field(default_factory=list)
    route: RouteWanted | None = None

    @property
    def spatial(self) -> bool:
        return bool(self.relations) or self.route is not None


_COMMAND = re.compile(
    r"^(?:please\s+)?(?:(?:can|could)\s+you\s+)?(?:take\s+me\s+(?:to|towards?)|bring\s+me\s+to|get\s+me\s+to|"
    r"go\s+(?:to|towards?)|head\s+(?:for|to|towards?)|navigate\s+to|drive\s+to|walk\s+to|lead\s+me\s+to|"
    r"find(?:\s+me)?|show\s+me|i\s+(?:want|need)\s+to\s+go\s+to|i'm\s+looking\s+for|where\s+is)(?:\s+|$)",
    re.IGNORECASE)
_ARTICLE = re.compile(r"^(?:the|a|an|some|any)\s+", re.IGNORECASE)
_TAIL = re.compile(r"[\s,.;:!?]+$")
_SIDES = "|".join(sorted((re.escape(k) for k in COMPASS), key=len, reverse=True))

# (kind, pattern): each pattern's groups `a` (and `b`) are the anchors
_RELATIONS: tuple[tuple[str, re.Pattern], ...] = tuple((kind, re.compile(p, re.IGNORECASE)) for kind, p in (
    ("corner", r"\b(?:(?:at|on|by|near|around)\s+)?the\s+(?:street\s+)?corner\s+(?:of|between)\s+(?P<a>.+?)\s+(?:and|&)\s+(?P<b>.+)"),
    ("corner", r"\b(?:(?:at|near|by)\s+)?the\s+(?:intersection|crossing|junction)\s+(?:of|between)\s+(?P<a>.+?)\s+(?:and|&)\s+(?P<b>.+)"),
    ("corner", r"\bwhere\s+(?P<a>.+?)\s+(?:meets|crosses|joins)\s+(?P<b>.+)"),
    ("between", r"\bbetween\s+(?P<a>.+?)\s+and\s+(?P<b>.+)"),
    # "across Main Street from the town hall": the street named, a second anchor
    ("across", r"\b(?:(?:right\s+|just\s+)?across|on\s+the\s+other\s+side\s+of)\s+"
               r"(?P<b>(?!(?:the\s+)?(?:street|road|way)\s+from\b)(?!from\b)[^,]+?)\s+from\s+(?P<a>.+)"),
    ("across", r"\b(?:(?:right\s+|just\s+)?across\s+(?:the\s+)?(?:street|road|way)\s+from|across\s+from|"
               r"on\s+the\s+other\s+side\s+of\s+the\s+(?:street|road)\s+from|opposite(?:\s+to|\s+of)?)\s+(?P<a>.+)"),
    ("front", r"\b(?:right\s+|just\s+)?in\s+front\s+of\s+(?P<a>.+)"),
    ("behind", r"\b(?:(?:right|just)\s+)?(?:behind|at\s+the\s+back\s+of|in\s+the\s+back\s+of|round\s+the\s+back\s+of)\s+(?P<a>.+)"),
    ("side", r"\b(?:on\s+the\s+)?(?P<side>" + _SIDES + r")(?:\s+side)?\s+of\s+(?P<a>.+)"),
    ("next_to", r"\b(?:right\s+|just\s+)?(?:next\s+to|beside|alongside)\s+(?P<a>.+)"),
    ("inside", r"\b(?:inside(?:\s+of)?|within|in)\s+(?P<a>.+)"),
    ("on_street", r"\b(?:on|along|down|up)\s+(?P<a>.+)"),
    ("near", r"\b(?:near(?:\s+to)?|nearby|close\s+to|by|at|around|outside(?:\s+of)?)\s+(?P<a>.+)"),
))

_ROUTE = re.compile(
    r"\b(?:for|of|served\s+by|where\s+(?:i|we|you|one)\s+(?:can\s+)?(?:catch|take|get|board)|"
    r"to\s+(?:catch|take|get|board))\s+(?:the\s+)?(?:(?P<mode>bus|tram|train|metro|subway|ferry)\s+)?"
    r"(?:(?:number|line|no\.?|nr\.?)\s*)?(?P<ref>\d+[a-z]?|[a-z])(?:\s+(?:bus|tram|train|line))?"
    r"(?:\s+(?:to|towards?|for|heading\s+(?:to|for)|going\s+to|bound\s+for)\s+(?P<dest>.+))?$",
    re.IGNORECASE)
_STOP_WORDS = re.compile(r"\b(?:stop|station|platform)\b", re.IGNORECASE)


_POLITE_TAIL = re.compile(r"[\s,;]*\b(?:please|thanks|thank\s+you)[\s.!]*$", re.IGNORECASE)
# what follows a question to make it a request: "is there a bin by the hall? take me there"
_FOLLOW_UP = re.compile(
    r"^\s*(?:(?:and\s+|then\s+)?(?:please\s+)?(?:(?:can|could)\s+you\s+)?(?:take|bring|get|lead|guide)\s+me\s+"
    r"(?:there|to\s+(?:it|them|one|the\s+stop|that\s+one))|i'?d\s+like\s+to\s+go\s+(?:there|to\s+it)|"
    r"(?:let'?s\s+)?go\s+there|i\s+(?:want|need)\s+to\s+go\s+there)[\s.!,]*(?:please)?[\s.!]*$", re.IGNORECASE)
_QUESTIONS: tuple[tuple[re.Pattern, str], ...] = tuple((re.compile(p, re.IGNORECASE), r) for p, r in (
    (r"^(?:(?:do\s+you\s+know\s+)?(?:if\s+)?)?(?:is|are)\s+there\s+(?:a|an|any|some)\s+", ""),
    (r"^where\s+(?:do|can|could|should|would)\s+(?:i|we)\s+(catch|take|get|board)\s+", r"the stop where I \1 "),
    (r"^(?:do\s+you\s+know\s+)?where\s+(?:i|we)\s+can\s+find\s+", ""),
    (r"^(?:do\s+you\s+know\s+)?where\s+(?:is|are)\s+", ""),
))


def normalise(text: str) -> str:
    """A request as an order: "is there a bin by the hall? take me there" → "bin by the hall",
    "where is the museum? take me there" → "the museum", "where do I catch the 4? take me to
    the stop" → "the stop where I catch the 4"; and "..., please" without its please."""
    flat = " ".join(text.split())
    head, mark, rest = flat.partition("?")
    if mark and (not rest.strip() or _FOLLOW_UP.match(rest)):
        flat = head
    flat = _POLITE_TAIL.sub("", flat)
    for pattern, replacement in _QUESTIONS:
        flat, n = pattern.subn(replacement, flat, count=1)
        if n:
            break
    return flat.strip()


def clean(text: str) -> str:
    """A phrase without the command, the article or the trailing punctuation."""
    text = _TAIL.sub("", " ".join(text.split()))
    text = _COMMAND.sub("", text)
    return _ARTICLE.sub("", text).strip()


def _anchor(text: str) -> str:
    return _ARTICLE.sub("", _TAIL.sub("", text.strip())).strip()


def parse_spatial(text: str) -> SpatialQuery:
    """The instruction's target, relations and route (see the module's doc)."""
    flat = normalise(text)
    route = _parse_route(flat)
    if route is not None:
        return route
    best = None
    for order, (kind, pattern) in enumerate(_RELATIONS):
        for m in pattern.finditer(flat):
            head = flat[: m.start()]
            if kind not in ("corner",) and not clean(head):
                continue  # "near the library": a phrase with no target before it is no relation
            # left-most first; at the same word, the longer relation phrase ("in front of" over "in")
            rank = (m.start(), -m.start("a"), order)
            if best is None or rank < best[0]:
                best = (rank, kind, m)
            break  # the left-most match of each pattern is enough
    if best is None:
        return SpatialQuery(text=text, target=clean(flat))
    _, kind, m = best
    second = m.groupdict().get("b")
    anchors = [_anchor(m.group("a"))] + ([_anchor(second)] if second is not None else [])
    if not all(anchors):
        return SpatialQuery(text=text, target=clean(flat))
    bearing = math.radians(COMPASS[m.group("side").casefold()]) if kind == "side" else None
    target = clean(flat[: m.start()])
    return SpatialQuery(text=text, target=target, relations=[Relation(kind=kind, anchors=anchors, bearing=bearing)])


def _parse_route(flat: str) -> SpatialQuery | None:
    m = _ROUTE.search(flat)
    if m is None:
        return None
    head = flat[: m.start()]
    asks_for_stop = _STOP_WORDS.search(head) is not None or re.search(r"\bwhere\s+\w+\s+(?:can\s+)?(?:catch|take|get|board)\b",
                                                                       m.group(0), re.IGNORECASE)
    ref = m.group("ref")
    if not asks_for_stop or (len(ref) == 1 and ref.isalpha() and m.group("mode") is None and
                             not re.match(r"(?i)(?:for|of)\s+the\s+", m.group(0))):
        return None
    target = clean(head) if _STOP_WORDS.search(head) else "stop"
    dest = m.group("dest")
    return SpatialQuery(text=flat, target=target, route=RouteWanted(
        ref=ref.upper() if ref.isalpha() else ref, mode=(m.group("mode") or "").casefold() or None,
        destination=_anchor(dest) if dest else None))
