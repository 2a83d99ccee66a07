"""Hierarchical retrieval over the Embodied Graph (paper §III-C3): a query in words, the node
it means out, with the reasons.

The graph's top level is its roots: the map's buildings and whatever no building took (top
clusters, lone objects). One call to the language model scores every candidate of a level
(`LanguageModel.score`, relevance s ∈ [0, 1]); the level's selection probabilities are

    π(n | q) = softmax over the level's candidates of γ · s(n)

taken over the candidates that share a parent (a container is weighed against its siblings,
never against the leaves of another branch), and the `beam` candidates with the best path
score that have children open the next level: their children, scored in one more call. So a query costs one call per level (depth + 1 at most),
not one per node. The path score of a node reached down ζ = (n_1 … n_l) is

    Λ(ζ) = Π π(n_i | q) · φ(n_i, n_{i−1})      (φ = 1: every edge of the hierarchy is "contains")

Λ shrinks with depth by construction (a product of probabilities), so it cannot rank a
building against an object inside it: it chooses the beam (with the robot's position known,
nearer candidates open first) and explains the answer. The answer ranks every node the search
visited by its own relevance s(n), so "the library" is answered by the library and "the
mailbox" by the mailbox wherever it stands; with the robot's position known, the objects
around it (`local_radius_m`, `embedded_local_radius_m` for the embedded scorer) are
candidates too, in one more call. A query with a relation
("the bench near the library") is split (`split_relation`) for the embedded scorer: the
anchor is found among the roots (one call), the head among the objects within
`relation_radius_m` of the anchor's outline (one more call) — nearness in the world, not the
hierarchy's attachments, decides what is "by" a building. (A chat model gets the whole query
and reads the relation itself; its candidates carry the building they are by.) When the
robot's position L is known, the ranking is

    η(n) = β · exp(−d(n, L) / θ) + (1 − β) · score(n),   score(n) = (s(n) / max s) ** p

with p = `relevance_power` (see `Retriever.sharpened`: an embedding's relevance is flat, and
nearness would otherwise choose the wrong kind of thing nearby).

`flat()` scores every node in one call: the baseline the hierarchy saves calls and prompt
tokens against. Pure: a graph (nodes and edges, e.g. a `GraphReplica`) and a model in,
answers out.
"""

from __future__ import annotations

import difflib
import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.llm import Candidate, LanguageModel, Scores
from shared.messages import GraphEdge, GraphNode, NodeKind
from shared.spatial_phrases import SpatialQuery, clean, normalise, parse_spatial

CHILD_EDGES = ("cluster_child", "building_child", "building_place")
SEARCHABLE = (NodeKind.BUILDING, NodeKind.CLUSTER, NodeKind.OBJECT, NodeKind.PLACE)
NAMED = (NodeKind.BUILDING, NodeKind.PLACE, NodeKind.STREET, NodeKind.INTERSECTION)  # scored by their names too
# a building scored by a place inside it: enough to be opened, never above the place itself
PLACE_IN_BUILDING = 0.95
KIND = "kind"  # the candidate key suffix of a place's kind scored alone
WORDS_ASKED = 0.85  # an object labelled with the words asked for: at least this relevant (embedded scorer)


class RetrievalConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")

    beta: float = Field(0.3, ge=0, le=1, description="weight of nearness to the robot in the final ranking (η)")
    gamma: float = Field(10.0, gt=0, description="sharpness of a level's softmax over relevance (π)")
    theta_m: float = Field(100.0, gt=0, description="distance scale of nearness to the robot, metres")
    beam: int = Field(5, ge=1, description="candidates per level whose children are opened")
    max_depth: int = Field(6, ge=1, description="levels at most (the graph has buildings, up to 3 cluster levels, objects)")
    relation_radius_m: float = Field(40.0, gt=0, description='"X by Y": X within this of Y\'s outline')
    relevance_power: float = Field(2.0, ge=0, description="the final ranking takes each hit's relevance relative to the "
                                   "best hit's, to this power (0: relevance ignored)")
    local_radius_m: float = Field(80.0, gt=0, description="with the robot's position known, objects this near it are always "
                                  "candidates (a chat model: each costs prompt tokens)")
    embedded_local_radius_m: float = Field(
        200.0, gt=0, description="the same for the embedded scorer, whose candidates cost a dot product each: the "
                                 "hierarchy's beam misses a fire extinguisher 150 m away among a building's objects")
    embedded_kind_relevance: float = Field(
        0.78, ge=0, le=1, description='"X by Y" with the embedded scorer: when nothing in reach of Y is at least this '
                                      "relevant to X (the kind asked for scores 0.82 and more, other things 0.6-0.72), "
                                      "the goal is Y itself, to look for X there")
    search_offset_m: float = Field(
        3.0, gt=0, description='"X by Y" gone to Y to look for X: the places to look next lie this far outside '
                               "Y's outline")
    search_spacing_m: float = Field(12.0, gt=0, description="and this far apart along it")
    evidence_observations: float = Field(
        0.5, ge=0, description="an object observed n times is n / (n + this) as relevant as its words make it: one "
                               "false detection is not a potted plant seen 125 times (0: every node as sure)")


@dataclass
class Hit:
    node_id: str
    kind: str
    label: str
    x: float
    y: float
    z: float
    lat: float | None
    lon: float | None
    score: float  # the ranking value (η with a location, else score(n))
    relevance: float  # s(n): the model's relevance of the node itself
    path: list[str]  # from the root down to the node
    path_score: float  # Λ(ζ)
    # where to look next, in order, if what was asked for is not found at x, y: round the
    # anchor of "X by Y" when nothing of X's kind is mapped by it (`spatial.search_tour`)
    search: list[tuple[float, float]] = field(default_factory=list)


@dataclass
class LevelTrace:
    depth: int
    candidates: int
    top: list[dict]  # the best few: id, label, relevance, probability
    opened: list[str]  # the beam: candidates whose children came next
    backend: str
    degraded: bool
    reason: str


@dataclass
class Answer:
    query: str
    hits: list[Hit]
    levels: list[LevelTrace] = field(default_factory=list)
    calls: int = 0
    prompt_tokens: int = 0
    backend: str = ""
    degraded: bool = False
    reasons: list[str] = field(default_factory=list)
    latency_ms: float = 0.0
    mode: str = "hierarchical"
    summary: str = ""  # the answer in words, with the anchors and relations it used
    spatial: dict | None = None  # the parsed phrase and the anchors found


class GraphView:
    """The hierarchy of a graph as retrieval walks it: children, parents, roots, and each
    node in words."""

    def __init__(self, nodes: Mapping[str, GraphNode], edges: Mapping[tuple, GraphEdge] | list[GraphEdge]) -> None:
        self.nodes = nodes
        self.children: dict[str, list[str]] = {}
        self.parent: dict[str, str] = {}
        for edge in edges.values() if isinstance(edges, Mapping) else edges:
            if edge.kind in CHILD_EDGES and edge.source in nodes and edge.target in nodes:
                self.children.setdefault(edge.source, []).append(edge.target)
                self.parent[edge.target] = edge.source
        for kids in self.children.values():
            kids.sort()
        self.roots = sorted(n.id for n in nodes.values() if n.kind in SEARCHABLE and n.id not in self.parent)
        self._texts: dict[str, str] = {}

    def building_of(self, node_id: str) -> GraphNode | None:
        seen = set()
        while node_id in self.parent and node_id not in seen:
            seen.add(node_id)
            node_id = self.parent[node_id]
        node = self.nodes.get(node_id)
        return node if node is not None and node.kind == NodeKind.BUILDING else None

    def text(self, node_id: str, context: bool = True) -> str:
        """The node in words, for the model: what it is, and (with `context`) the building it
        is by. A chat model reads "bench, by Main Hall" as a bench; a sentence embedding
        matches it to "Main Hall" nearly as well as the hall itself, so the embedded scorer
        gets the node alone and the hierarchy carries the "by" (a bench under the best
        building is backed by it)."""
        key = f"{node_id}\0{context}"
        if key in self._texts:
            return self._texts[key]
        node = self.nodes[node_id]
        names = [n for n in node.attributes.get("names") or [] if n != node.label]
        also = f" (also {', '.join(names[:3])})" if names else ""
        if node.kind == NodeKind.BUILDING:
            kind = node.attributes.get("building_kind") or ""
            what = "building" if kind in ("", "yes", "building") else f"{kind} building"
            text = f"{node.label}, {what}{also}"
        elif node.kind == NodeKind.PLACE:
            text = f"{node.label}, {node.attributes.get('place_kind') or 'place'}{also}"
            routes = node.attributes.get("routes") or []
            if routes:
                text += f"; {', '.join(str(r) for r in routes[:4])}"
        elif node.kind == NodeKind.STREET:
            text = f"{node.label}, street{also}"
        elif node.kind == NodeKind.INTERSECTION:
            text = f"the corner of {' and '.join(node.attributes.get('street_names') or [node.label])}"
        else:
            labels = [str(v) for v in node.attributes.get("labels") or [node.label]]
            text = ", ".join(labels[:3]) if node.kind == NodeKind.OBJECT else node.label
            if not context and node.kind == NodeKind.CLUSTER:
                text = split_relation(text)[0]  # "three benches by Library": the benches
            building = self.building_of(node_id) if context else None
            if building is not None and (node.kind == NodeKind.OBJECT or building.label not in text):
                text += f", by {building.label}"
        self._texts[key] = text
        return text

    def is_name(self, text: str) -> bool:
        """Whether a building, place or street of the graph has exactly this name."""
        if not hasattr(self, "_name_keys"):
            self._name_keys = {name_key(str(v)) for n in self.nodes.values() if n.kind in NAMED
                               for v in [n.label, *(n.attributes.get("names") or [])]}
        return name_key(text) in self._name_keys

    def named_texts(self) -> list[str]:
        """Every text the embedded scorer gets for the named nodes (their descriptions, every
        name, the places in each building): what warming its cache takes."""
        texts: dict[str, None] = {}
        for node in self.nodes.values():
            if node.kind in NAMED:
                texts[self.text(node.id, False)] = None
                texts.update(dict.fromkeys(str(v) for v in node.attributes.get("names") or []))
        return list(texts)

    def places_in(self, node_id: str) -> list[str]:
        """The map's places inside a building (its `building_place` children)."""
        return [c for c in self.children.get(node_id, []) if self.nodes[c].kind == NodeKind.PLACE]

    def position(self, node_id: str) -> tuple[float, float]:
        p = self.nodes[node_id].position
        return p.x, p.y

    def _objects(self) -> tuple[list[str], np.ndarray]:
        if not hasattr(self, "_object_index"):
            ids = sorted(n.id for n in self.nodes.values() if n.kind == NodeKind.OBJECT)
            xy = np.array([self.position(i) for i in ids]).reshape(-1, 2)
            self._object_index = (ids, xy)
        return self._object_index

    def objects_near(self, x: float, y: float, radius_m: float) -> list[tuple[str, float]]:
        """Object nodes within `radius_m` of (x, y), with their distances, nearest first."""
        ids, xy = self._objects()
        if not ids:
            return []
        d = np.hypot(xy[:, 0] - x, xy[:, 1] - y)
        near = np.flatnonzero(d <= radius_m)
        return [(ids[i], float(d[i])) for i in near[np.argsort(d[near], kind="stable")]]

    def extent_m(self, node_id: str) -> float:
        """How far a node reaches from its centre: a building's outline (from its lon/lat
        ring), 0 for anything else."""
        node = self.nodes[node_id]
        ring = node.attributes.get("footprint_lonlat")
        if node.kind != NodeKind.BUILDING or not isinstance(ring, list) or len(ring) < 4 or node.lat is None:
            return 0.0
        lon, lat = np.array(ring[0::2], float), np.array(ring[1::2], float)
        east = (lon - node.lon) * 111_320.0 * math.cos(math.radians(node.lat))
        north = (lat - node.lat) * 110_574.0
        return float(np.hypot(east, north).max())


def split_relation(text: str) -> tuple[str, str | None]:
    """"the bench near the library" → ("bench", "library"); no relation → (text, None).
    A sentence embedding scores a whole relational phrase by its loudest noun; split, the
    head is what to find and the anchor where to look."""
    parsed = parse_spatial(text)
    if not parsed.relations or not parsed.target:
        return text, None
    return parsed.target, parsed.relations[0].anchors[0]


ARTICLES = ("the ", "a ", "an ")


def name_key(text: str) -> str:
    key = " ".join(text.casefold().split())
    for article in ARTICLES:
        if key.startswith(article):
            key = key[len(article):]
    return key


def place_kind_of(node: GraphNode) -> str:
    """A place's kind in words ("bus stop", "cafe"); "" when the map gave none."""
    kind = str(node.attributes.get("place_kind") or "").strip()
    return "" if kind in ("", "place", "yes") else kind.replace("_", " ")


# words that may follow a noun and leave it the head of its phrase ("the cafe near the
# station", "a cafe, please"): after anything else the noun names a part of something
_PHRASE_ENDS = frozenset("""
    a an the and or of in on at by to from for with near beside behind opposite across along
    around past next close closest nearest north south east west north-east north-west
    south-east south-west northeast northwest southeast southwest side corner between
    that which where please there here
""".split())


def modifies(kind: str, query: str) -> bool:
    """Whether `query` has the words of `kind` only as a modifier of another noun: "cafe
    table" asks for a table, not a cafe, as "parking meter" for a meter and "bus stop sign"
    for a sign, where "the cafe near the station" asks for the cafe."""
    words = [w.strip(",.;:!?()'\"") for w in query.casefold().split()]
    kind_words = kind.casefold().split()
    n = len(kind_words)
    if not n:
        return False
    found = False
    for i in range(len(words) - n + 1):
        if words[i:i + n] == kind_words:
            after = words[i + n] if i + n < len(words) else ""
            if not after or after in _PHRASE_ENDS:
                return False  # the head of its phrase somewhere
            found = True
    return found


WHOLE_NAME = 0.9  # a name spelled out in full in the query scores at least this (`Speller`)
PART_OF_NAME = 0.85  # a name "A, B" of which the query says only A: another "A, ..." may be meant
INSIDE_A_NAME = 0.5  # a name inside a longer one the query spells out ("A" in "A, B"): not what is asked for
MORE_NAMES = 0.05  # each more name of a node the query spells out (its name and its code)


class Speller:
    """How alike a query is spelled to names: 1 for the name itself, near 1 for a typo of it,
    low for anything else (difflib's ratio, squared so that a few shared letters do not
    count). One per query: difflib analyses its second sequence once, so the query is that
    one and the thousands of names of a level are the first."""

    def __init__(self, query: str) -> None:
        self.query = query
        self._padded = f" {' '.join(query.replace(',', ' ').split())} "
        self._matcher = difflib.SequenceMatcher(None, "", query, autojunk=False)
        self._known: dict[str, float] = {}

    @classmethod
    @functools.lru_cache(maxsize=16)
    def of(cls, query: str) -> Speller:
        """The speller of a query asked before, with what it has spelled: an active goal is
        asked again every few seconds, and spelling every name of a level was a quarter of it."""
        return cls(query)

    def __call__(self, name: str) -> float:
        known = self._known.get(name)
        if known is None:
            known = self._known[name] = self._spell(name)
        return known

    def _spell(self, name: str) -> float:
        query = self.query
        if not query or not name:
            return 0.0
        if query == name:
            return 1.0
        if self.mentions(name):
            # the name within a longer phrase ("the national library, kansalliskirjasto"), the
            # more of the phrase it is the better: "Erottaja" in "Synsam Erottaja" is not it
            return 0.9 + 0.07 * min(1.0, len(name) / max(len(query), 1))
        m = self._matcher
        m.set_seq1(name)
        if m.real_quick_ratio() < 0.5 or m.quick_ratio() < 0.5:
            return 0.0  # not even the letters agree (cheap bounds first)
        return m.ratio() ** 2


    def mentions(self, name: str, min_chars: int = 4) -> bool:
        """Whether `name` stands in the query as whole words."""
        return len(name) >= min_chars and f" {name} " in self._padded


def spelled_alike(query: str, name: str) -> float:
    """`Speller(query)(name)`, for one name."""
    return Speller(query)(name)


def softmax(values: np.ndarray, gamma: float) -> np.ndarray:
    z = gamma * (values - values.max())
    e = np.exp(z)
    return e / e.sum()


class Retriever:
    def __init__(self, config: RetrievalConfig | None = None) -> None:
        self.config = config or RetrievalConfig()
        from services.retrieval.spatial import SpatialResolver

        self.spatial = SpatialResolver(self)

    async def query(self, view: GraphView, text: str, model: LanguageModel, k: int = 3,
                    location: tuple[float, float] | None = None) -> Answer:
        """Top-k nodes for `text`, down the hierarchy."""
        c = self.config
        started = time.perf_counter()
        answer = Answer(query=text, hits=[], backend=model.name)
        # "the bin across the road from the town hall": anchors and geometry (`spatial`)
        parsed = await self.parse(text, model, answer)
        if parsed.spatial and not view.is_name(clean(normalise(text))):  # "Austrian embassy in Finland" is a name
            return await self.spatial.answer(view, parsed, model, k, location, answer, started)
        # "where is the museum? take me there" is the museum to an embedding; a chat model reads it whole
        head = text if model.is_llm else normalise(text)
        relevance: dict[str, float] = {}
        lam: dict[str, float] = {}  # Λ of the path down to the node
        paths: dict[str, list[str]] = {}
        level = list(view.roots)
        depth = 0
        while level and depth < c.max_depth:
            asked = head
            scores = await self._score(view, asked, level, model)
            self._account(answer, scores)
            s = np.array([scores.scores.get(n, 0.0) for n in level])
            # π over each parent's children (a hierarchical softmax): a container is weighed
            # against its siblings, never against the leaves of another branch
            pi = np.zeros(len(level))
            groups: dict[str | None, list[int]] = {}
            for i, node_id in enumerate(level):
                groups.setdefault(view.parent.get(node_id), []).append(i)
            for members in groups.values():
                pi[members] = softmax(s[members], c.gamma)
            for node_id, own, p in zip(level, s, pi, strict=True):
                parent = view.parent.get(node_id)
                relevance[node_id] = float(own)
                lam[node_id] = (lam.get(parent, 1.0) if parent is not None else 1.0) * float(p)
                paths[node_id] = [*paths.get(parent, []), node_id] if parent is not None else [node_id]
            best_lam = max(lam[n] for n in level)
            order = sorted(range(len(level)), key=lambda i: (-self._eta(view, level[i], lam[level[i]] / best_lam, location),
                                                             level[i]))
            opened = [level[i] for i in order if view.children.get(level[i])][: c.beam]
            answer.levels.append(LevelTrace(
                depth=depth, candidates=len(level),
                top=[{"id": level[i], "label": view.nodes[level[i]].label, "relevance": round(float(s[i]), 4),
                      "probability": round(float(pi[i]), 4), "path_score": round(lam[level[i]], 6)} for i in order[:5]],
                opened=opened, backend=scores.backend, degraded=scores.degraded, reason=scores.reason))
            level = sorted({child for parent in opened for child in view.children[parent]})
            depth += 1
        if location is not None:
            # the robot's surroundings are always candidates: "a bench" means a near one, and
            # the beam may have gone down other branches
            radius = c.local_radius_m if model.is_llm else c.embedded_local_radius_m
            local = [n for n, _ in view.objects_near(*location, radius) if n not in relevance]
            if local:
                scores = await self._score(view, head, local, model)
                self._account(answer, scores)
                for node_id in local:
                    relevance[node_id] = scores.scores.get(node_id, 0.0)
                    lam[node_id], paths[node_id] = 0.0, self._path(view, node_id)
        ranked = []
        top = max(relevance.values(), default=0.0)
        for node_id in relevance:
            score = relevance[node_id]
            ranked.append((self._eta(view, node_id, self.sharpened(score, top), location), score, node_id))
        ranked.sort(key=lambda r: (-r[0], r[2]))
        answer.hits = [self._hit(view, node_id, eta, relevance[node_id], paths[node_id], lam[node_id])
                       for eta, _, node_id in ranked[:k]]
        answer.latency_ms = round((time.perf_counter() - started) * 1e3, 3)
        return answer

    @staticmethod
    async def parse(text: str, model: LanguageModel, answer: Answer) -> SpatialQuery:
        """The instruction's target, relations and route: from a chat model when it gives a
        valid structure, else by the rules (`shared.spatial_phrases`), saying why."""
        parsed = await model.parse_spatial(text)
        answer.calls += parsed.calls
        answer.prompt_tokens += parsed.prompt_tokens
        if parsed.reason:
            answer.degraded = True
            if parsed.reason not in answer.reasons:
                answer.reasons.append(parsed.reason)
        return parsed.query

    @staticmethod
    def _path(view: GraphView, node_id: str) -> list[str]:
        path = [node_id]
        while path[-1] in view.parent and len(path) < 16:
            path.append(view.parent[path[-1]])
        return path[::-1]

    async def flat(self, view: GraphView, text: str, model: LanguageModel, k: int = 3,
                   location: tuple[float, float] | None = None) -> Answer:
        """Every searchable node in one call: the baseline."""
        started = time.perf_counter()
        answer = Answer(query=text, hits=[], backend=model.name, mode="flat")
        ids = sorted(n.id for n in view.nodes.values() if n.kind in SEARCHABLE)
        scores = await self._score(view, text, ids, model)
        self._account(answer, scores)
        top = max(scores.scores.values(), default=0.0)
        ranked = sorted(((self._eta(view, n, self.sharpened(scores.scores.get(n, 0.0), top), location), n) for n in ids),
                        key=lambda r: (-r[0], r[1]))
        answer.hits = [self._hit(view, n, eta, scores.scores.get(n, 0.0), [n], 1.0) for eta, n in ranked[:k]]
        answer.latency_ms = round((time.perf_counter() - started) * 1e3, 3)
        return answer

    async def _score(self, view: GraphView, query: str, ids: list[str], model: LanguageModel) -> Scores:
        """One call for these nodes. The embedded scorer also gets each building's other names
        as candidates of their own (a name in Finnish drowns in an English description) and a
        building scores its best name."""
        candidates = [Candidate(n, view.text(n, model.is_llm)) for n in ids]
        if not model.is_llm:
            for n in ids:
                node = view.nodes[n]
                if node.kind in NAMED:
                    names = dict.fromkeys(str(v) for v in node.attributes.get("names") or [])
                    candidates += [Candidate(f"{n}\0{k}", name) for k, name in enumerate(names) if name != node.label]
                if node.kind == NodeKind.PLACE and (kind := place_kind_of(node)) and not modifies(kind, query):
                    # what the place is, alone: its name drowns it ("Rautatientori, bus stop"
                    # scores 0.70 for "bus shelter", "bus stop" 0.90, a rubbish bin 0.70); not
                    # where the query has the kind's words only before another noun ("cafe" is
                    # 0.85 for "cafe table", more than a cafe table seen 7 times)
                    candidates.append(Candidate(f"{n}\0{KIND}", kind))
                if node.kind == NodeKind.BUILDING:
                    # the places in it speak for it too: "the Consulate of Haiti" opens the
                    # building it is in, and the next level finds the consulate
                    for place in view.places_in(n):
                        candidates.append(Candidate(f"{n}\0{place}", view.text(place, False)))
                        names = dict.fromkeys(str(v) for v in view.nodes[place].attributes.get("names") or [])
                        candidates += [Candidate(f"{n}\0{place}\0{k}", name) for k, name in enumerate(names)]
        scores = await model.score(query, candidates)
        folded: dict[str, float] = {}
        for key, value in scores.scores.items():
            node_id = key.split("\0", 1)[0]
            folded[node_id] = max(folded.get(node_id, 0.0), value * (PLACE_IN_BUILDING if "\0place/" in key else 1.0))
        if not model.is_llm:
            # a sentence embedding knows words, not proper names ("Kasvimuseo" scores like any
            # Finnish word): a building whose name is spelled in the query scores by spelling
            speller = Speller.of(name_key(query))
            said: dict[str, str] = {}  # node → the longest of its names the query spells out
            spelled_out: dict[str, set[str]] = {}  # node → every name of it the query spells out
            for c in candidates:
                node_id = c.id.split("\0", 1)[0]
                if view.nodes[node_id].kind in NAMED and not c.id.endswith(f"\0{KIND}"):  # names, not kinds
                    via_place = "\0place/" in c.id
                    text = c.text if "\0" in c.id and not (via_place and c.id.count("\0") == 1) else None
                    name = name_key(text if text is not None else c.text.split(",")[0])
                    spelled = speller(name)
                    label = view.nodes[node_id].label if text is None and not via_place else ""
                    if "," in label:
                        # the whole name spelled out beats its first part: "Rautatientori, laituri 11"
                        # is not "Rautatientori, laituri 1", which shares "Rautatientori" with it
                        whole_name = " ".join(name_key(label).replace(",", " ").split())
                        whole = speller(whole_name)
                        spelled, name = (whole, whole_name) if whole >= WHOLE_NAME else (spelled * PART_OF_NAME, "")
                    if spelled >= WHOLE_NAME and not via_place:
                        spelled_out.setdefault(node_id, set()).add(name)
                        if len(name) > len(said.get(node_id, "")):
                            said[node_id] = name
                    spelled *= PLACE_IN_BUILDING if via_place else 1.0
                    folded[node_id] = max(folded.get(node_id, 0.0), spelled)
            # a name that is part of a longer one the query spells out is not what it names: the
            # square "Rautatientori" when "Rautatientori, laituri 1" is asked for
            for node_id, name in said.items():
                if any(other != name and f" {name} " in f" {other} " for other in said.values()):
                    folded[node_id] *= INSIDE_A_NAME
            # and one the query names twice over ("the Rautatientori stop, number 2040": its name
            # and its code) is that one of the many of the name
            apart = {node_id: frozenset(n for n in names if not any(n != m and f" {n} " in f" {m} " for m in names))
                     for node_id, names in spelled_out.items()}
            fullest = [names for names in apart.values() if len(names) > 1]
            for node_id, names in apart.items():
                if len(names) > 1:
                    folded[node_id] = min(1.0, folded[node_id] + MORE_NAMES * (len(names) - 1))
                elif any(names < other for other in fullest):  # one of the many "Rautatientori" stops
                    folded[node_id] *= INSIDE_A_NAME
            # and an object the detector called by the very words asked for ("traffic cone"
            # among "safety cone, pylon, road cone", whose embedding scores 0.72 for it, less
            # than a street sign's) is that thing, the more so the more often it was called so
            for node_id in ids:
                node = view.nodes[node_id]
                if node.kind != NodeKind.OBJECT:
                    continue
                labels = [name_key(str(v)) for v in node.attributes.get("labels") or [node.label]]
                counts = list(node.attributes.get("label_counts") or [1] * len(labels))
                total = float(sum(counts[:len(labels)])) or 1.0
                share = max((c / total for label, c in zip(labels, counts, strict=False)
                             if speller.mentions(label, min_chars=3)), default=None)
                if share is not None:
                    folded[node_id] = max(folded.get(node_id, 0.0), WORDS_ASKED + (1.0 - WORDS_ASKED) * share)
        # how sure the graph is the object is there: the detector names a random box now and
        # then (a "potted plant" on a street sign's points, once), and a one-off name scores
        # as well as a thing seen every tick for minutes. Map objects (no observations) are sure.
        if (half := self.config.evidence_observations) > 0:
            for node_id in ids:
                node = view.nodes[node_id]
                if node.kind == NodeKind.OBJECT and node.observations > 0 and node_id in folded:
                    folded[node_id] *= node.observations / (node.observations + half)
        scores.scores = folded
        return scores

    def sharpened(self, relevance: float, top: float) -> float:
        """A hit's relevance for the final ranking: relative to the best hit's, to the power
        `relevance_power`. A sentence embedding's relevance is flat (a hydrant scores 0.89 for
        "fire extinguisher", the extinguisher 1.0; a tram stop's name 0.65 for "potted plant",
        the flower pot 0.76), so nearness, mixed in at β, would pick the wrong kind of thing
        that is nearer; squared, those are 0.78 and 0.73 of the best, and nearness ranks
        things of the asked kind. Squared, not more: paraphrases of one kind score apart
        too ("seat" against "bench" and "park bench"), and a higher power lets a farther
        instance of the kind beat the nearest (`bench.retrieval`, 125 queries at 1k:
        accuracy 0.942 at power 1, 0.904 at 2, 0.837 at 4; on the 65 tasks of the full
        navigation run: 84.6 % of goals right at 1, 95.4 % at 2 and at 4)."""
        if top <= 0.0:
            return 0.0
        return (max(relevance, 0.0) / top) ** self.config.relevance_power

    def _eta(self, view: GraphView, node_id: str, score: float, location: tuple[float, float] | None) -> float:
        if location is None:
            return score
        x, y = view.position(node_id)
        near = math.exp(-math.hypot(x - location[0], y - location[1]) / self.config.theta_m)
        return self.config.beta * near + (1.0 - self.config.beta) * score

    @staticmethod
    def _account(answer: Answer, scores: Scores) -> None:
        answer.calls += scores.calls
        answer.prompt_tokens += scores.prompt_tokens
        if scores.degraded:
            answer.degraded = True
            if scores.reason and scores.reason not in answer.reasons:
                answer.reasons.append(scores.reason)

    @staticmethod
    def _hit(view: GraphView, node_id: str, score: float, relevance: float, path: list[str], lam: float) -> Hit:
        node = view.nodes[node_id]
        return Hit(node_id=node_id, kind=node.kind.value, label=node.label, x=node.position.x, y=node.position.y,
                   z=node.position.z, lat=node.lat, lon=node.lon, score=round(score, 6), relevance=round(relevance, 6),
                   path=path, path_score=round(lam, 8))
