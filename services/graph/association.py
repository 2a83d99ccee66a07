"""Object nodes from object observations: the update rule of the paper (eq. 5).

Each observation either updates the object node it is of, or becomes a new node. It is *of* a
node when the node lies within `gate_m` of it and their labels mean the same thing: the cosine
of their label embeddings (`shared.embedding`) is at least `min_similarity`, so "trash can"
and "garbage bin" at one spot are one node while a bench and the bicycle leaning on it are
two. Among several such nodes the nearest wins. The 2D track an observation came from is a
hint, not a rule: a track's next observation goes to the track's node if it still passes the
gate (ByteTrack keeps ids across frames; it also, rarely, hands one over to a neighbour).

A node keeps the running mean of its positions (the LiDAR sees different faces from different
places; the mean is the estimate), the latest box, every label it was given with counts, and
the embedding of those labels (their count-weighted mean, normalised). Neighbours are found on
a hashed grid of `gate_m` cells: the cost of an observation does not grow with the graph.

Pure: observations and stamps in, nodes out.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from services.graph.grid import Grid
from shared.embedding import Embedder
from shared.messages import Box3D, ObjectObservation


@dataclass
class AssociationConfig:
    gate_m: float = 1.5
    min_similarity: float = 0.55
    position_window: int = 50  # the running mean forgets older positions at this rate


@dataclass
class ObjectNode:
    id: str
    label: str
    position: np.ndarray  # (3,) map frame
    box: Box3D
    embedding: np.ndarray
    first_seen: float
    last_seen: float
    observations: int = 1
    labels: Counter = field(default_factory=Counter)
    lat: float | None = None
    lon: float | None = None
    source: str = "perception"  # or "map": a prior from the offline map, until perception sees it
    map_id: str | None = None  # the map's id of a prior ("node/123")


class ObjectAssociator:
    def __init__(self, embedder: Embedder, config: AssociationConfig | None = None) -> None:
        self.config = config or AssociationConfig()
        self.embedder = embedder
        self.nodes: dict[str, ObjectNode] = {}
        self._grid = Grid(self.config.gate_m)
        self._track_node: dict[int, str] = {}
        self._next = 1
        # Nodes with the same labels share one embedding array: the vocabulary is small and a
        # 100k-node graph would otherwise hold 100k copies of a few hundred vectors.
        self._embeddings: dict[tuple[tuple[str, int], ...], np.ndarray] = {}
        self._label_vectors: dict[str, np.ndarray] = {}

    def near(self, x: float, y: float) -> list[ObjectNode]:
        """Nodes within `gate_m` of (x, y)."""
        ids = self._grid.within(x, y, self.config.gate_m, lambda i: tuple(self.nodes[i].position[:2]))
        return [self.nodes[i] for i in sorted(ids)]

    def remove(self, node_id: str) -> ObjectNode | None:
        node = self.nodes.pop(node_id, None)
        if node is not None:
            self._grid.discard(node_id, *node.position[:2])
            for track in [t for t, n in self._track_node.items() if n == node_id]:
                del self._track_node[track]
        return node

    # --- eq. 5 ----------------------------------------------------------------------------
    def match(self, obs: ObjectObservation) -> ObjectNode | None:
        """The node an observation would update (eq. 5), or None: it would be a new node.
        Changes nothing."""
        return self._match(obs, self._observation_embedding(obs))

    def _revive(self, obs: ObjectObservation, embedding: np.ndarray, gone: Iterable[ObjectNode]) -> ObjectNode | None:
        """Of `gone` (nodes removed before), the nearest that `obs` would have updated (eq. 5's
        gate and labels), put back as it was; None if none."""
        x, y = obs.position.x, obs.position.y
        best, best_d = None, math.inf
        for node in gone:
            d = math.hypot(node.position[0] - x, node.position[1] - y)
            if d <= self.config.gate_m and d < best_d and float(node.embedding @ embedding) >= self.config.min_similarity:
                best, best_d = node, d
        if best is not None:
            self.restore(best)
        return best

    def observe(self, obs: ObjectObservation, stamp: float, gone: Iterable[ObjectNode] = ()) -> tuple[ObjectNode, bool]:
        """Insert or update; returns the node and whether it is new. An observation that
        matches no node but one of `gone` (removed before) puts that one back and updates it."""
        embedding = self._observation_embedding(obs)
        best = self._match(obs, embedding)
        if best is None:
            best = self._revive(obs, embedding, gone)
        if best is None:
            node = self._insert(obs, stamp, embedding)
            self._track_node[obs.track_id] = node.id
            return node, True
        self._update(best, obs, stamp)
        self._track_node[obs.track_id] = best.id
        return best, False

    def _observation_embedding(self, obs: ObjectObservation) -> np.ndarray:
        return self._embedding(Counter({label: 1 for label in obs.labels or [obs.label]}))

    def _match(self, obs: ObjectObservation, embedding: np.ndarray) -> ObjectNode | None:
        x, y = obs.position.x, obs.position.y
        hinted = self._track_node.get(obs.track_id)
        best = None
        for node in self.near(x, y):
            similarity = float(node.embedding @ embedding)
            if similarity < self.config.min_similarity:
                continue
            if node.id == hinted:
                return node
            if best is None or math.hypot(node.position[0] - x, node.position[1] - y) < math.hypot(best.position[0] - x, best.position[1] - y):
                best = node
        return best

    def _embedding(self, labels: Counter) -> np.ndarray:
        # only the proportions matter: a node seen as "bench" 5 times or 50 has one embedding
        key = ((next(iter(labels)), 1),) if len(labels) == 1 else tuple(sorted(labels.items()))
        cached = self._embeddings.get(key)
        if cached is not None:
            return cached
        names = [name for name, _ in key]
        missing = [name for name in names if name not in self._label_vectors]
        if missing:
            if len(self._label_vectors) > 50_000:  # an open vocabulary is open: bound what is kept
                self._label_vectors.clear()
            self._label_vectors.update(zip(missing, self.embedder.embed(missing), strict=True))
        vectors = np.array([self._label_vectors[name] for name in names])
        weights = np.array([n for _, n in key], np.float32)[:, None]
        mean = (vectors * weights).sum(axis=0)
        unit = mean / max(float(np.linalg.norm(mean)), 1e-12)
        unit.setflags(write=False)
        if len(self._embeddings) >= 50_000:  # label histories are unbounded; the cache is not
            self._embeddings.clear()
        self._embeddings[key] = unit
        return unit

    def restore(self, node: ObjectNode) -> None:
        """Put back a node read from the store (its embedding recomputed from its labels)."""
        node.embedding = self._embedding(node.labels)
        self.nodes[node.id] = node
        self._grid.add(node.id, *node.position[:2])
        self._next = max(self._next, int(node.id.rsplit("/", 1)[1]) + 1)

    def around(self, x: float, y: float, radius_m: float) -> list[ObjectNode]:
        """Nodes within any radius of (x, y)."""
        ids = self._grid.around(x, y, radius_m, lambda i: tuple(self.nodes[i].position[:2]))
        return [self.nodes[i] for i in sorted(ids)]

    def _insert(self, obs: ObjectObservation, stamp: float, embedding: np.ndarray) -> ObjectNode:
        node_id = f"object/{self._next}"
        self._next += 1
        node = ObjectNode(
            id=node_id, label=obs.label, position=np.array([obs.position.x, obs.position.y, obs.position.z]),
            box=obs.box, embedding=embedding, first_seen=stamp, last_seen=stamp,
            labels=Counter(obs.labels or [obs.label]), lat=obs.lat, lon=obs.lon,
        )
        self.nodes[node_id] = node
        self._grid.add(node_id, *node.position[:2])
        return node

    def seed(self, label: str, position: np.ndarray, box: Box3D, map_id: str) -> ObjectNode:
        """A prior from the map: a node perception has not seen yet. Its position counts as
        one sighting; what is seen of it refines it as of any node."""
        node_id = f"object/{self._next}"
        self._next += 1
        node = ObjectNode(id=node_id, label=label, position=np.asarray(position, float), box=box,
                          embedding=self._embedding(Counter({label: 1})), first_seen=0.0, last_seen=0.0,
                          observations=0, labels=Counter({label: 1}), source="map", map_id=map_id)
        self.nodes[node_id] = node
        self._grid.add(node_id, *node.position[:2])
        return node

    def _update(self, node: ObjectNode, obs: ObjectObservation, stamp: float) -> None:
        old = (float(node.position[0]), float(node.position[1]))
        # a map prior's own position is one sighting more
        n = min(node.observations + (node.source == "map"), self.config.position_window)
        node.position = (node.position * n + np.array([obs.position.x, obs.position.y, obs.position.z])) / (n + 1)
        node.observations += 1
        node.last_seen = stamp
        node.box = obs.box
        node.lat, node.lon = obs.lat, obs.lon
        node.labels.update([obs.label])
        node.label = node.labels.most_common(1)[0][0]
        node.embedding = self._embedding(node.labels)
        self._grid.move(node.id, old, (float(node.position[0]), float(node.position[1])))
