"""The hierarchy over the object nodes: clusters of clusters, topped by the map's buildings
(paper §III-C2).

Two items (objects, or clusters of them) are alike by

    κ_ij = (1 − α)·exp(−d_ij / θ) + α·cos(e_i, e_j)

with d the distance between their centres (the map frame is a local tangent plane: at campus
scale its distances are the haversine distances to well under a millimetre per kilometre)
and e the normalised sum of the label embeddings of the objects below them. α = 0 clusters by
place alone, α = 1 by meaning alone.

**Levels.** Level 1 groups objects, level 2 groups level-1 clusters and the objects no level-1
cluster took, and so on up to `levels`; θ grows by `theta_growth` per level, so each level
sees farther. Within a level, clustering is agglomerative (centroid linkage on κ): the most
alike pair of items merges, the merged cluster's κ to its neighbours is recomputed, until no
pair reaches `min_affinity`. A level that merges nothing passes its items up unchanged, so
the hierarchy stops growing where the data converges. Every item left at the top is joined
to the building of the offline map it is most alike with (the building's κ uses its distance
from the item's centre to the footprint), when one is within `building_radius_m`.

**Scale.** Nothing here is O(N²): candidate pairs come from a k-d tree within
`neighbourhood · θ` of each other, and the world is cut into square regions (`tile_m` at
level 1, `tile_growth` times larger per level, each region nesting in its parent), each
clustered on its own. A change to an object marks its level-1 region dirty; `update()`
re-clusters the dirty regions and their ancestors only, so a 1 Hz cycle costs what changed,
not what is stored. The price: a group straddling a region border is split there (regions are
several θ wide, so this is rare and stable).

**Stable ids.** A re-clustered region keeps the ids of its clusters: each new group takes the
id of the old cluster it shares the most members with, so a delta carries what changed
rather than a renamed copy of the region.

Pure: positions, embeddings and labels in; clusters, edges and what changed out.
"""

from __future__ import annotations

import heapq
import math
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.spatial import cKDTree

from shared.llm import ClusterBrief, extractive_summary

Tile = tuple[int, int, int]  # (level, i, j)
EdgeKey = tuple[str, str, str]

CLUSTER_CHILD = "cluster_child"
BUILDING_CHILD = "building_child"


@dataclass
class HierarchyConfig:
    alpha: float = 0.3  # weight of meaning against place in κ
    theta_m: float = 10.0  # spatial scale of level 1
    theta_growth: float = 3.0  # θ of level l is theta_m · theta_growth^(l − 1)
    min_affinity: float = 0.55  # κ a pair must reach to merge
    levels: int = 3  # cluster levels above the objects (buildings sit above them)
    tile_m: float = 60.0  # level-1 region side
    tile_growth: int = 2  # a level-l region holds tile_growth² regions of level l − 1
    neighbourhood: float = 3.0  # candidate pairs lie within this many θ of each other ...
    neighbours_k: int = 8  # ... and among each item's k nearest
    building_radius_m: float = 60.0  # a top item joins a building at most this far away
    moved_m: float = 0.5  # a cluster whose centre moved less than this (same members) is unchanged

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ValueError(f"alpha must be within [0, 1], not {self.alpha}")
        if self.theta_m <= 0 or self.tile_m <= 0 or self.levels < 1 or self.tile_growth < 1:
            raise ValueError("theta_m, tile_m, levels and tile_growth must be positive")

    def theta(self, level: int) -> float:
        return self.theta_m * self.theta_growth ** (level - 1)

    def tile_side(self, level: int) -> float:
        return self.tile_m * self.tile_growth ** (level - 1)


@dataclass
class Item:
    """An object as the hierarchy sees it: a centre, a unit embedding, one label."""

    x: float
    y: float
    embedding: np.ndarray
    label: str


@dataclass
class Cluster:
    id: str
    level: int
    tile: Tile
    children: tuple[str, ...]
    x: float
    y: float
    embedding_sum: np.ndarray  # sum of the unit embeddings of every object below
    count: int  # objects below
    labels: Counter
    summary: str = ""

    @property
    def embedding(self) -> np.ndarray:
        return self.embedding_sum / max(float(np.linalg.norm(self.embedding_sum)), 1e-12)


@dataclass(frozen=True)
class Building:
    """A building of the offline map as the hierarchy uses it."""

    id: str
    label: str  # its name, or what it is ("a library building")
    footprint: shapely.Geometry
    embedding: np.ndarray


@dataclass
class HierarchyChanges:
    upserted: list[Cluster] = field(default_factory=list)
    removed: list[str] = field(default_factory=list)
    edges_added: set[EdgeKey] = field(default_factory=set)
    edges_removed: set[EdgeKey] = field(default_factory=set)
    regions: int = 0  # regions re-clustered

    def __bool__(self) -> bool:
        return bool(self.upserted or self.removed or self.edges_added or self.edges_removed)


def agglomerate(xy: np.ndarray, embedding_sums: np.ndarray, counts: np.ndarray, *, alpha: float, theta: float,
                min_affinity: float, radius: float, neighbours_k: int = 8) -> list[list[int]]:
    """Centroid-linkage clustering on κ over each item's `neighbours_k` nearest within `radius`;
    the groups of two or more items, as lists of input indices."""
    n = len(xy)
    if n < 2:
        return []
    # Each item's k nearest within the radius: O(n·k) pairs however dense the region.
    k = min(neighbours_k + 1, n)
    distance, index = cKDTree(xy).query(xy, k=k, distance_upper_bound=radius)
    rows = np.repeat(np.arange(n), k)
    cols = index.reshape(-1)
    ok = np.isfinite(distance.reshape(-1)) & (cols != rows) & (cols < n)
    low, high = np.minimum(rows[ok], cols[ok]), np.maximum(rows[ok], cols[ok])
    codes = np.unique(low * n + high)  # each pair once, as one integer
    pairs = np.stack([codes // n, codes % n], axis=1)
    if not len(pairs):
        return []
    # Index k < n is an input item, k >= n a merged cluster (at most n - 1 of them). Centres and
    # weights are plain floats and only the embeddings are numpy (allocated once): a merge costs
    # a few microseconds of Python, not a dozen small-array numpy calls.
    size = 2 * n - 1
    sums = np.zeros((size, embedding_sums.shape[1]), np.float32)  # float32: half the memory traffic
    sums[:n] = embedding_sums
    units = np.zeros_like(sums)
    units[:n] = sums[:n] / np.maximum(np.linalg.norm(sums[:n], axis=1, keepdims=True), 1e-12)
    cx, cy = [float(v) for v in xy[:, 0]], [float(v) for v in xy[:, 1]]
    weights = [float(c) for c in counts]
    d = np.hypot(xy[pairs[:, 0], 0] - xy[pairs[:, 1], 0], xy[pairs[:, 0], 1] - xy[pairs[:, 1], 1])
    cos = np.einsum("ij,ij->i", units[pairs[:, 0]], units[pairs[:, 1]])
    kappa = (1.0 - alpha) * np.exp(-d / theta) + alpha * cos
    keep = kappa >= min_affinity
    heap = [(-k, i, j) for k, (i, j) in zip(kappa[keep].tolist(), pairs[keep].tolist(), strict=True)]
    heapq.heapify(heap)

    members: list[list[int]] = [[i] for i in range(n)]
    alive = [True] * n
    neighbours: list[set[int]] = [set() for _ in range(n)]
    for i, j in pairs.tolist():
        neighbours[i].add(j)
        neighbours[j].add(i)
    spatial, semantic, exp, hypot = 1.0 - alpha, alpha, math.exp, math.hypot
    m = n
    while heap:
        _, i, j = heapq.heappop(heap)
        if not (alive[i] and alive[j]):
            continue  # one of them merged already: this pair is stale
        wi, wj = weights[i], weights[j]
        w = wi + wj
        x, y = (cx[i] * wi + cx[j] * wj) / w, (cy[i] * wi + cy[j] * wj) / w
        cx.append(x)
        cy.append(y)
        weights.append(w)
        total = sums[i] + sums[j]
        sums[m] = total
        units[m] = total / max(float(np.linalg.norm(total)), 1e-12)
        members.append(members[i] + members[j])
        alive[i] = alive[j] = False
        alive.append(True)
        around = [q for q in (neighbours[i] | neighbours[j]) if alive[q]]
        neighbours.append(set(around))
        for q in around:
            nq = neighbours[q]
            nq.discard(i)
            nq.discard(j)
            nq.add(m)
        if around:
            cosines = (units[around] @ units[m]).tolist() if semantic else [0.0] * len(around)
            for q, c in zip(around, cosines, strict=True):
                k = spatial * exp(-hypot(cx[q] - x, cy[q] - y) / theta) + semantic * c
                if k >= min_affinity:
                    heapq.heappush(heap, (-k, q, m))
        m += 1
    return [sorted(members[k]) for k in range(n, m) if alive[k]]


class Hierarchy:
    def __init__(self, config: HierarchyConfig | None = None, buildings: Sequence[Building] = (),
                 summarize: Callable[[ClusterBrief], str] = extractive_summary) -> None:
        self.config = config or HierarchyConfig()
        self.summarize = summarize
        self.objects: dict[str, Item] = {}
        self.clusters: dict[str, Cluster] = {}
        self.buildings = {b.id: b for b in buildings}
        self._building_list = list(buildings)
        self._building_tree = shapely.STRtree([b.footprint for b in buildings]) if buildings else None
        self._object_tile: dict[str, Tile] = {}
        self._members: dict[Tile, set[str]] = {}  # level-1 region → its objects
        self._outputs: dict[Tile, list[str]] = {}  # region → what it passes up
        self._tile_clusters: dict[Tile, set[str]] = {}
        self._passed: dict[Tile, dict[str, tuple[float, float]]] = {}  # what the parent last clustered
        self._tile_attachment: dict[Tile, dict[str, str]] = {}  # top region → its items' buildings
        self._dirty: set[Tile] = set()
        self._next = 1

    # --- input ----------------------------------------------------------------------------
    def set_object(self, object_id: str, x: float, y: float, embedding: np.ndarray, label: str) -> None:
        item = self.objects.get(object_id)
        if item is not None and item.label == label and math.hypot(item.x - x, item.y - y) < 1e-3:
            return
        self.objects[object_id] = Item(float(x), float(y), np.asarray(embedding, np.float32), label)
        self._place(object_id, self.tile(1, x, y))

    def remove_object(self, object_id: str) -> None:
        if self.objects.pop(object_id, None) is not None:
            self._place(object_id, None)

    def _place(self, object_id: str, tile: Tile | None) -> None:
        old = self._object_tile.pop(object_id, None)
        if old is not None:
            self._members[old].discard(object_id)
            self._dirty.add(old)
        if tile is not None:
            self._object_tile[object_id] = tile
            self._members.setdefault(tile, set()).add(object_id)
            self._dirty.add(tile)

    def tile(self, level: int, x: float, y: float) -> Tile:
        side = self.config.tile_side(level)
        return (level, math.floor(x / side), math.floor(y / side))

    def rebuild(self) -> HierarchyChanges:
        """Re-cluster everything (after a restore, or a configuration change)."""
        self.invalidate()
        return self.update()

    def invalidate(self) -> None:
        """Everything is re-clustered at the next `update()`."""
        self._dirty.update(self._members)

    # --- the 1 Hz cycle -------------------------------------------------------------------
    def update(self) -> HierarchyChanges:
        """Re-cluster the dirty regions, bottom-up; what changed."""
        c = self.config
        changes = HierarchyChanges()
        upserted: dict[str, Cluster] = {}
        dirty, self._dirty = self._dirty, set()
        for level in range(1, c.levels + 1):
            parents: set[Tile] = set()
            for tile in sorted(dirty):
                changes.regions += 1
                if self._recluster(tile, changes, upserted) or level == c.levels:
                    g = c.tile_growth
                    parents.add((level + 1, tile[1] // g, tile[2] // g))  # floor division nests negatives too
            if level == c.levels:
                for tile in sorted(dirty):
                    self._attach(tile, changes)
            dirty = parents
        changes.upserted = [upserted[k] for k in sorted(upserted) if k in self.clusters]
        self._settle(changes)
        return changes

    def _items(self, tile: Tile) -> list[str]:
        level, i, j = tile
        if level == 1:
            return sorted(self._members.get(tile, ()))
        g = self.config.tile_growth
        out: list[str] = []
        for a in range(g):
            for b in range(g):
                out += self._outputs.get((level - 1, i * g + a, j * g + b), [])
        return out

    def _view(self, item_id: str) -> tuple[float, float, np.ndarray, int, Counter]:
        cluster = self.clusters.get(item_id)
        if cluster is not None:
            return cluster.x, cluster.y, cluster.embedding_sum, cluster.count, cluster.labels
        item = self.objects[item_id]
        return item.x, item.y, item.embedding.astype(np.float64), 1, Counter({item.label: 1})

    def _recluster(self, tile: Tile, changes: HierarchyChanges, upserted: dict[str, Cluster]) -> bool:
        """Cluster one region afresh; whether what it passes up changed (else its parent need
        not be re-clustered: a centre that crept by less than `moved_m` does not count)."""
        c = self.config
        level = tile[0]
        ids = self._items(tile)
        views = [self._view(i) for i in ids]
        groups: list[list[int]] = []
        if len(ids) >= 2:
            theta = c.theta(level)
            groups = agglomerate(
                np.array([(v[0], v[1]) for v in views]), np.array([v[2] for v in views]),
                np.array([v[3] for v in views]), alpha=c.alpha, theta=theta, min_affinity=c.min_affinity,
                radius=c.neighbourhood * theta, neighbours_k=c.neighbours_k,
            )
        old = {cid: set(self.clusters[cid].children) for cid in self._tile_clusters.get(tile, ())}
        new_groups = [[ids[k] for k in g] for g in groups]
        names = self._match(old, new_groups)
        kept: set[str] = set()
        outputs: list[str] = []
        grouped: set[str] = set()
        index = {item_id: k for k, item_id in enumerate(ids)}
        for group, cid in zip(new_groups, names, strict=True):
            grouped.update(group)
            cluster = self._make(cid, level, tile, group, [views[index[g]] for g in group])
            previous = self.clusters.get(cid)
            if previous is None or self._differs(previous, cluster):
                if previous is not None:
                    changes.edges_removed |= self.cluster_edges(previous) - self.cluster_edges(cluster)
                    changes.edges_added |= self.cluster_edges(cluster) - self.cluster_edges(previous)
                else:
                    changes.edges_added |= self.cluster_edges(cluster)
                cluster.summary = self.summarize(self.brief(cluster))
                self.clusters[cid] = cluster
                upserted[cid] = cluster
            kept.add(cid)
            outputs.append(cid)
        for cid in sorted(set(old) - kept):
            gone = self.clusters.pop(cid)
            changes.edges_removed |= self.cluster_edges(gone)
            changes.removed.append(cid)
            upserted.pop(cid, None)
        outputs += [i for i in ids if i not in grouped]
        self._tile_clusters[tile] = kept
        self._outputs[tile] = outputs
        passed = {i: self._view(i)[:2] for i in outputs}
        before = self._passed.get(tile, {})
        changed = passed.keys() != before.keys() or any(i in upserted for i in outputs) or any(
            math.hypot(x - before[i][0], y - before[i][1]) >= c.moved_m for i, (x, y) in passed.items())
        if changed:
            self._passed[tile] = passed
        if not ids:
            for table in (self._tile_clusters, self._outputs, self._passed):
                table.pop(tile, None)
        return changed

    def _match(self, old: dict[str, set[str]], groups: list[list[str]]) -> list[str]:
        """Ids for the new groups: the old cluster each overlaps most (each old id used once)."""
        scored = sorted(((len(old[cid] & set(g)), -gi, cid) for gi, g in enumerate(groups) for cid in old
                         if old[cid] & set(g)), reverse=True)
        names: list[str | None] = [None] * len(groups)
        used: set[str] = set()
        for _, neg_gi, cid in scored:
            gi = -neg_gi
            if names[gi] is None and cid not in used:
                names[gi] = cid
                used.add(cid)
        for gi, name in enumerate(names):
            if name is None:
                names[gi] = f"cluster/{self._next}"
                self._next += 1
        return names  # type: ignore[return-value]

    def _make(self, cid: str, level: int, tile: Tile, children: list[str], views: list) -> Cluster:
        weights = np.array([v[3] for v in views], float)
        x = float(np.dot([v[0] for v in views], weights) / weights.sum())
        y = float(np.dot([v[1] for v in views], weights) / weights.sum())
        labels: Counter = Counter()
        for v in views:
            labels.update(v[4])
        return Cluster(cid, level, tile, tuple(sorted(children)), x, y, np.sum([v[2] for v in views], axis=0),
                       int(weights.sum()), labels)

    def _differs(self, a: Cluster, b: Cluster) -> bool:
        return a.children != b.children or a.labels != b.labels or math.hypot(a.x - b.x, a.y - b.y) >= self.config.moved_m

    @staticmethod
    def cluster_edges(cluster: Cluster) -> set[EdgeKey]:
        return {(cluster.id, child, CLUSTER_CHILD) for child in cluster.children}

    # --- buildings ------------------------------------------------------------------------
    def _attach(self, tile: Tile, changes: HierarchyChanges) -> None:
        """Join each item the top region passes up to its most alike building."""
        before = self._tile_attachment.pop(tile, {})
        now: dict[str, str] = {}
        for item_id in self._outputs.get(tile, []):
            x, y, emb_sum, _, _ = self._view(item_id)
            building = self._best_building(x, y, emb_sum)
            if building is not None:
                now[item_id] = building
        for item_id, building in before.items():
            if now.get(item_id) != building:
                changes.edges_removed.add((building, item_id, BUILDING_CHILD))
        for item_id, building in now.items():
            if before.get(item_id) != building:
                changes.edges_added.add((building, item_id, BUILDING_CHILD))
        if now:
            self._tile_attachment[tile] = now

    @property
    def attachment(self) -> dict[str, str]:
        """Top item → the building it joins."""
        return {item: b for per_tile in self._tile_attachment.values() for item, b in per_tile.items()}

    def _settle(self, changes: HierarchyChanges) -> None:
        """An edge both removed and added this cycle (an item that changed regions but kept its
        parent) is whatever it is now."""
        for key in changes.edges_added & changes.edges_removed:
            if self._has_edge(key):
                changes.edges_removed.discard(key)
            else:
                changes.edges_added.discard(key)

    def _has_edge(self, key: EdgeKey) -> bool:
        source, target, kind = key
        if kind == CLUSTER_CHILD:
            return source in self.clusters and target in self.clusters[source].children
        return self.attachment.get(target) == source

    def _best_building(self, x: float, y: float, embedding_sum: np.ndarray) -> str | None:
        if self._building_tree is None:
            return None
        c = self.config
        point = shapely.Point(x, y)
        near = self._building_tree.query(point, predicate="dwithin", distance=c.building_radius_m)
        if not len(near):
            return None
        unit = embedding_sum / max(float(np.linalg.norm(embedding_sum)), 1e-12)
        theta = c.theta(c.levels)
        best, best_k = None, -math.inf
        for index in sorted(int(i) for i in near):
            b = self._building_list[index]
            d = float(b.footprint.distance(point))
            k = (1 - c.alpha) * math.exp(-d / theta) + c.alpha * float(b.embedding @ unit)
            if k > best_k:
                best, best_k = b.id, k
        return best

    def nearest_building(self, x: float, y: float) -> tuple[Building, float] | None:
        if self._building_tree is None:
            return None
        point = shapely.Point(x, y)
        index = self._building_tree.nearest(point)
        b = self._building_list[int(index)]
        return b, float(b.footprint.distance(point))

    def brief(self, cluster: Cluster) -> ClusterBrief:
        near = self.nearest_building(cluster.x, cluster.y)
        ordered = tuple(sorted(cluster.labels.items(), key=lambda kv: (-kv[1], kv[0])))
        return ClusterBrief(cluster.level, ordered, near[0].label if near else None, near[1] if near else None)

    def adopt(self, clusters: Sequence[tuple[str, int, float, float, str]], edges: Iterable[EdgeKey]) -> None:
        """Take back the clusters of a stored graph (id, level, x, y, summary) and their edges, so
        that the `rebuild()` after a restart keeps their ids and reports only real changes.
        Call after every object is set."""
        children: dict[str, list[str]] = {}
        attached: dict[str, str] = {}
        for source, target, kind in edges:
            if kind == CLUSTER_CHILD:
                children.setdefault(source, []).append(target)
            elif kind == BUILDING_CHILD:
                attached[target] = source
        for cid, level, x, y, summary in sorted(clusters, key=lambda c: c[1]):
            tile = self.tile(level, x, y)
            cluster = Cluster(cid, level, tile, tuple(sorted(children.get(cid, ()))), x, y,
                              np.zeros(0), 0, Counter(), summary)
            self.clusters[cid] = cluster
            self._tile_clusters.setdefault(tile, set()).add(cid)
            self._next = max(self._next, int(cid.rsplit("/", 1)[1]) + 1)
        for cluster in sorted(self.clusters.values(), key=lambda c: c.level):  # children first
            views = [self._view(child) for child in cluster.children if child in self.objects or child in self.clusters]
            if views:
                cluster.embedding_sum = np.sum([v[2] for v in views], axis=0)
                cluster.count = sum(v[3] for v in views)
                cluster.labels = sum((v[4] for v in views), Counter())
        for item_id, building in attached.items():
            if item_id in self.objects or item_id in self.clusters:
                x, y = self._view(item_id)[:2]
                self._tile_attachment.setdefault(self.tile(self.config.levels, x, y), {})[item_id] = building

    # --- reading --------------------------------------------------------------------------
    def edges(self) -> set[EdgeKey]:
        out: set[EdgeKey] = set()
        for cluster in self.clusters.values():
            out |= self.cluster_edges(cluster)
        out |= {(b, i, BUILDING_CHILD) for i, b in self.attachment.items()}
        return out

    def parents(self) -> dict[str, str]:
        return {child: c.id for c in self.clusters.values() for child in c.children}

    def descendants(self, cluster_id: str) -> Iterable[str]:
        for child in self.clusters[cluster_id].children:
            if child in self.clusters:
                yield from self.descendants(child)
            else:
                yield child
