"""The Embodied Graph: Algorithm 1 of the paper as one pure object.

    graph = EmbodiedGraph(config, embedder, frame, buildings)
    graph.on_ego(ego)            # ego nodes: the trajectory (ego_trail)
    graph.on_movers(tracks)      # dynamic filter: corridors of movers leave the graph (corridor)
    graph.on_objects(frame)      # eq. 5 (association) + temporal-window removal (temporal_window)
    delta = graph.cycle(stamp)   # at 1 Hz: the hierarchy over what changed, and one GraphDelta

Between cycles the changes pile up; `cycle` re-clusters the regions they touched, turns
everything into one `GraphDelta` with the next sequence number and applies it to the graph it
publishes (`nodes`, `edges`). The service persists that delta before publishing it, so a
replica never sees what a restart would lose; `EmbodiedGraph.restore` rebuilds the core from
a stored snapshot, and the first cycle after it changes nothing that did not change.

What is not stored is what heals by itself within seconds of a restart: the movers'
corridors, the temporal window's miss counts, the 2D-track-to-node hints.

Node ids: `object/<n>`, `ego/<n>`, `cluster/<n>`, `building/<map id>`, and from the map's
knowledge (`map_layer`) `street/<name>`, `intersection/<a>+<b>`, `place/<map id>`. Edge kinds:
`ego_ego` (the trajectory, weight = metres), `seen_from` (object → the ego node it was seen
nearest from, weight = metres), `cluster_child`, `building_child`, and `map_layer`'s
`on_street`, `at_corner`, `street_corner`, `building_place`. An observation of a place the map
has (a bus stop sign at the map's bus stop) confirms the place (its `observations`,
`last_seen` and a position refined from the map's by what was seen) instead of becoming an
object; the map's places and streets are never removed by what is not seen.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import shapely

from services.graph.association import ObjectAssociator, ObjectNode
from services.graph.config import GraphCoreConfig
from services.graph.corridor import CorridorFilter, VelocityFilter, inside
from services.graph.ego_trail import EgoEdge, EgoNode, EgoTrail
from services.graph.hierarchy import Building, Cluster, Hierarchy
from services.graph.map_layer import MAP_EDGES, MapLayer, PlaceMatcher
from services.graph.temporal_window import TemporalWindow
from shared.embedding import Embedder
from shared.geodesy import EnuFrame
from shared.llm import ClusterBrief
from shared.messages import (
    Box3D,
    CameraInfo,
    EgoState,
    GraphDelta,
    GraphEdge,
    GraphNode,
    GraphSnapshot,
    MotionState,
    MoverTracks,
    NodeKind,
    ObjectObservation,
    ObjectObservations,
    Vec3,
)
from shared.world.knowledge import MapKnowledge

EdgeKey = tuple[str, str, str]
EGO_EGO = "ego_ego"
SEEN_FROM = "seen_from"
ELEVATED_M = 1.0  # an object box's bottom this far above the ground: it does not stand on it


@dataclass(frozen=True)
class Removal:
    """An object node the graph removed: when, which, where, and why (`reason` is the count's
    name, `detail` the evidence)."""

    stamp: float
    node_id: str
    label: str
    reason: str
    x: float
    y: float
    observations: int
    detail: str = ""


@dataclass(frozen=True)
class MapBuilding:
    """A building of the offline map, as the graph takes it (see `buildings_from_world`)."""

    id: str
    name: str | None
    kind: str
    names: tuple[str, ...]
    footprint: shapely.Geometry  # map frame
    height_m: float = 10.0

    @property
    def label(self) -> str:
        if self.name:
            return self.name
        return "a building" if self.kind in ("", "yes", "building") else f"a {self.kind} building"


@dataclass(frozen=True)
class MapObjectPrior:
    """A small object of the offline map (a bench, a post box), for `object_priors`."""

    map_id: str
    label: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw: float = 0.0


def object_priors_from_world(world) -> list[MapObjectPrior]:
    """The map's own small objects of a `shared.world.World` (not the synthetic ones, not indoors)."""
    return [MapObjectPrior(o.id, o.label, tuple(o.position), tuple(o.size), o.yaw)
            for o in world.objects if o.source == "map" and not o.indoor]


def buildings_from_world(world) -> list[MapBuilding]:
    """The buildings of a `shared.world.World`, each shown by its English name where the map
    has one (every name stays searchable)."""
    return [MapBuilding(f"building/{b.id}", b.names.get("name:en") or b.name, b.kind,
                        tuple(dict.fromkeys(b.names.values())), b.footprint, b.height_m) for b in world.buildings]


class EmbodiedGraph:
    KEEP_REMOVALS = 256  # `removals` not drained by a shell stays this long

    def __init__(self, config: GraphCoreConfig, embedder: Embedder, frame: EnuFrame,
                 buildings: Sequence[MapBuilding] = (), knowledge: MapKnowledge | None = None,
                 priors: Sequence[MapObjectPrior] = ()) -> None:
        self.config = config
        self.embedder = embedder
        self.frame = frame
        self.map_buildings = {b.id: b for b in buildings}
        self.map_layer = MapLayer.build(knowledge, list(buildings), config.map_layer, level=config.hierarchy.levels + 1)
        self.places = PlaceMatcher(self.map_layer.places, embedder.embed, config.map_layer)
        # what perception made of each place: observations, first and last seen, the sum of
        # the positions seen (the map's position counts as one)
        self._place_seen: dict[str, list[float]] = {}
        self._object_links: dict[str, tuple[tuple[float, float], set[EdgeKey]]] = {}
        self.associator = ObjectAssociator(embedder, config.association)
        self.corridor = CorridorFilter(config.corridor, same_kind=self._same_kind)
        self.velocity = VelocityFilter(config.velocity)
        self.window = TemporalWindow(config.window, [b.footprint for b in buildings])
        self.trail = EgoTrail(config.ego_trail)
        self.hierarchy = Hierarchy(config.hierarchy, self._hierarchy_buildings(buildings))
        # the graph as published: what every replica holds after the last delta
        self.nodes: dict[str, GraphNode] = {}
        self.edges: dict[EdgeKey, GraphEdge] = {}
        self.seq = 0
        self.kind_counts: Counter = Counter()  # published nodes by kind
        self.counts: Counter = Counter()
        self._ego: deque[EgoState] = deque(maxlen=64)
        self._movers = MoverTracks()
        self._seen_from: dict[str, tuple[str, float]] = {}  # object → (ego node, distance)
        self._similar: dict[tuple[str, str], bool] = {}
        self._summary_source: dict[str, str] = {}
        self._touched_clusters: set[str] = set()
        # clusters (re)described extractively since a language model last looked: the shell
        # asks its model for better words, off the cycle (a chat model takes seconds)
        self.summary_requests: dict[str, ClusterBrief] = {}
        # changes since the last cycle
        self._touched: set[str] = set()
        self._removed: set[str] = set()
        # objects that came back from the store: there before any mover of this run, whatever
        # their stamps say (a simulator starts its clock at 0 again; the stored stamps are
        # from the run that mapped them)
        self._restored_objects: set[str] = set()
        self._edges_added: dict[EdgeKey, GraphEdge] = {}
        self._edges_removed: set[EdgeKey] = set()
        # object nodes removed since the shell last looked, with why: an object that a goal
        # names and the graph no longer has is the first thing to look for in a failed run
        self.removals: list[Removal] = []
        # objects the temporal window removed lately, kept to be put back if seen again
        # (`undo_removal_s`): node, detection history, when
        self._unseen_lately: dict[str, tuple[ObjectNode, tuple[int, int], float, bool]] = {}
        self._publish_buildings()
        self.seed_priors(priors)

    def seed_priors(self, priors: Sequence[MapObjectPrior]) -> None:
        """The map's small objects as nodes (with `map_layer.object_priors`), each once: a
        prior already in the graph (restored) is not seeded again."""
        if not self.config.map_layer.object_priors:
            return
        have = {n.map_id for n in self.associator.nodes.values() if n.map_id}
        for p in priors:
            if p.map_id in have:
                continue
            x, y, z = p.position
            box = Box3D(center=Vec3(x=x, y=y, z=z + p.size[2] / 2), size=Vec3(x=p.size[0], y=p.size[1], z=p.size[2]),
                        yaw=p.yaw)
            node = self.associator.seed(p.label, np.array([x, y, z + p.size[2] / 2]), box, p.map_id)
            self._touch_object(node)
            self.counts["object_priors"] += 1

    # --- inputs ---------------------------------------------------------------------------
    def on_camera_info(self, info: CameraInfo, T_base_lidar: np.ndarray) -> None:
        self.window.set_camera(info, T_base_lidar)

    def on_ego(self, ego: EgoState) -> None:
        if self._ego and ego.stamp < self._ego[-1].stamp:
            self._ego.clear()  # time went back (a restarted simulation): old states mean nothing now
        self._ego.append(ego)
        node, edges = self.trail.update(ego)
        if node is not None:
            self._touched.add(node.id)
            for edge in edges:
                self._add_edge(GraphEdge(source=edge.source, target=edge.target, kind=EGO_EGO, weight=edge.length_m))

    def on_movers(self, tracks: MoverTracks) -> None:
        self._movers = tracks
        if self.config.dynamic_filter == "corridor":
            for track_id in self.corridor.update(tracks):
                self._remove_corridor(track_id)
            if self.corridor.revoked:
                self.counts["corridors_revoked"] = self.corridor.revoked
            if self.corridor.restarted:
                self.counts["corridors_restarted"] = self.corridor.restarted
        elif self.config.dynamic_filter == "velocity":
            self.velocity.update(tracks)

    def on_objects(self, message: ObjectObservations) -> None:
        """One camera frame's objects: associate each (eq. 5), then let the temporal window
        judge the nodes the camera should have seen."""
        c = self.config
        observed: set[str] = set()
        # nodes that an observation the graph does not use still vouches for: too few LiDAR
        # points to place it, or inside a mover's corridor (a cart pushed past the stroller
        # makes the stroller's own detections look like the cart's). Something of the node's
        # kind was detected where it stands, so the frame is no evidence that it is gone
        vouched: set[str] = set()
        ego = self._ego_at(message.stamp)
        for obs in message.observations:
            if obs.points < c.min_points or obs.score < c.min_score:
                self.counts["observations_weak"] += 1
                self._vouch(obs, vouched)
                continue
            if ego is not None and math.hypot(obs.position.x - ego.pose.x, obs.position.y - ego.pose.y) > c.max_range_m:
                self.counts["observations_far"] += 1
                continue
            if self._dynamic(obs.position.x, obs.position.y, obs.labels or [obs.label], obs.box.size, message.stamp):
                self.counts["observations_dynamic"] += 1
                self._vouch(obs, vouched)
                continue
            place = self.places.match(obs.position.x, obs.position.y, obs.labels or [obs.label])
            if place is not None:
                self._confirm_place(place.id, place.xy, obs.position.x, obs.position.y, message.stamp)
                self.counts["places_confirmed"] += 1
                continue
            node, new = self.associator.observe(obs, message.stamp, self._gone_lately(message.stamp))
            if not new and node.id in self._unseen_lately:
                self._took_back(node, message.stamp)
            self.counts["objects_inserted" if new else "objects_updated"] += 1
            observed.add(node.id)
            self._touch_object(node)
            if ego is not None:
                self._note_seen_from(node)
        self.counts["frames"] += 1
        if ego is not None and c.temporal_window:
            r = c.window.max_range_m + 2.0
            candidates = {n.id: (*self._extent(n, ego.pose.z), n.box.yaw) for n in self.associator.around(ego.pose.x, ego.pose.y, r)}
            occluders = [t.box for t in self._movers.tracks]
            for node_id in self.window.frame(message.stamp, ego.pose, candidates, observed, occluders, vouched):
                (x, y, _), size, _ = candidates[node_id]
                where = (f"the robot at {ego.pose.x:.1f} {ego.pose.y:.1f}, {math.hypot(x - ego.pose.x, y - ego.pose.y):.1f} m "
                         f"off, the node judged {size[2]:.2f} m tall")
                node = self.associator.nodes.get(node_id)
                if node is not None and c.undo_removal_s > 0:
                    self._unseen_lately[node_id] = (node, self.window.histories.get(node_id, (0, 0)), message.stamp,
                                                    node_id in self._restored_objects)
                self._remove_object(node_id, "objects_unseen", message.stamp,
                                    f"{self.window.verdicts.get(node_id, '')}; {where}")

    def on_message(self, message) -> None:
        """Any of perception's outputs, by its type (others are ignored)."""
        if isinstance(message, EgoState):
            self.on_ego(message)
        elif isinstance(message, MoverTracks):
            self.on_movers(message)
        elif isinstance(message, ObjectObservations):
            self.on_objects(message)

    # --- the cycle ------------------------------------------------------------------------
    def cycle(self, stamp: float) -> GraphDelta | None:
        """Re-cluster what changed and hand out everything since the last cycle as one delta
        (None when nothing changed)."""
        changes = self.hierarchy.update()
        for key in changes.edges_removed:
            self._remove_edge(key)
        for source, target, kind in changes.edges_added:
            self._add_edge(GraphEdge(source=source, target=target, kind=kind))
        clusters = {c.id: c for c in changes.upserted}
        removed = set(self._removed) | set(changes.removed)
        upserted: list[GraphNode] = []
        for node_id in sorted(self._touched - removed):
            node = self._node_message(node_id)
            if node is not None:
                upserted.append(node)
        for cid in clusters:
            self._summary_source.pop(cid, None)  # its members changed: the extractive summary is current
            self.summary_requests[cid] = self.hierarchy.brief(clusters[cid])
        for cid in removed:
            self.summary_requests.pop(cid, None)
        while len(self.summary_requests) > 10_000:  # a model far behind: the oldest requests go
            del self.summary_requests[next(iter(self.summary_requests))]
        for cid in self._touched_clusters:
            if cid in self.hierarchy.clusters and cid not in removed:
                clusters.setdefault(cid, self.hierarchy.clusters[cid])
        self._touched_clusters.clear()
        upserted += [self._cluster_message(clusters[cid]) for cid in sorted(clusters)]
        self._place_on_earth(upserted)
        removed_nodes = sorted(r for r in removed if r in self.nodes)
        gone = set(removed_nodes)
        edges_removed = sorted(k for k in self._edges_removed if k in self.edges and k[0] not in gone and k[1] not in gone)
        edges_added = [e for k, e in sorted(self._edges_added.items()) if k[0] not in gone and k[1] not in gone]
        self._touched.clear()
        self._removed.clear()
        self._edges_added.clear()
        self._edges_removed.clear()
        if not (upserted or removed_nodes or edges_removed or edges_added):
            return None
        self.seq += 1
        delta = GraphDelta(stamp=stamp, seq=self.seq, upserted_nodes=upserted, removed_nodes=removed_nodes,
                           upserted_edges=edges_added, removed_edges=edges_removed)
        self._apply(delta)
        self.counts["deltas"] += 1
        return delta

    def _apply(self, delta: GraphDelta) -> None:
        for node_id in delta.removed_nodes:
            gone = self.nodes.pop(node_id, None)
            if gone is not None:
                self.kind_counts[gone.kind.value] -= 1
        for key in delta.removed_edges:
            self.edges.pop(tuple(key), None)
        for node in delta.upserted_nodes:
            if node.id not in self.nodes:
                self.kind_counts[node.kind.value] += 1
            self.nodes[node.id] = node
        for edge in delta.upserted_edges:
            self.edges[(edge.source, edge.target, edge.kind)] = edge
        if delta.removed_nodes:
            gone = set(delta.removed_nodes)
            for key in [k for k in self.edges if k[0] in gone or k[1] in gone]:
                del self.edges[key]

    def snapshot(self) -> GraphSnapshot:
        return GraphSnapshot(seq=self.seq, nodes=[self.nodes[k] for k in sorted(self.nodes)],
                             edges=[self.edges[k] for k in sorted(self.edges)])

    # --- objects --------------------------------------------------------------------------
    def _touch_object(self, node: ObjectNode) -> None:
        self._touched.add(node.id)
        self.hierarchy.set_object(node.id, float(node.position[0]), float(node.position[1]), node.embedding, node.label)
        self._link_object(node.id, float(node.position[0]), float(node.position[1]))

    def _link_object(self, node_id: str, x: float, y: float) -> None:
        """An object's streets and corners, looked up again once it has moved a metre."""
        before = self._object_links.get(node_id)
        if before is not None and math.hypot(before[0][0] - x, before[0][1] - y) < 1.0:
            return
        edges = self.map_layer.links(node_id, shapely.Point(x, y)) if self.map_layer.nodes else []
        keys = {(e.source, e.target, e.kind) for e in edges}
        for key in (before[1] - keys) if before is not None else ():
            self._remove_edge(key)
        for edge in edges:
            self._add_edge(edge)
        self._object_links[node_id] = ((x, y), keys)

    def _confirm_place(self, place_id: str, map_xy: tuple[float, float], x: float, y: float, stamp: float) -> None:
        seen = self._place_seen.setdefault(place_id, [0, stamp, stamp, map_xy[0], map_xy[1]])
        seen[0] += 1
        seen[2] = stamp
        seen[3] += x
        seen[4] += y
        self._touched.add(place_id)

    def _gone_lately(self, stamp: float) -> list[ObjectNode]:
        """The objects the temporal window removed in the last `undo_removal_s`: an observation
        of one of them, where it was, takes its removal back (`_took_back`)."""
        if not self._unseen_lately:
            return []
        horizon = stamp - self.config.undo_removal_s
        for node_id in [k for k, (_, _, when, _) in self._unseen_lately.items() if when < horizon or when > stamp]:
            del self._unseen_lately[node_id]  # too long ago (or a clock that went back)
        return [node for node, _, _, _ in self._unseen_lately.values()]

    def _took_back(self, node: ObjectNode, stamp: float) -> None:
        """The association put back a node the temporal window removed a moment ago: the
        misses were a passing failure to see it (the stroller, seen 146 times, removed after 16
        misses in a row and seen again 3 s later, came back as a new node with one label, and
        the goal naming it went elsewhere). It keeps its id, labels, observations and
        detection history."""
        _, (seen, missed), _, restored = self._unseen_lately.pop(node.id)
        if restored:
            self._restored_objects.add(node.id)  # there before any mover of this run, as before
        self.window.seed(node.id, seen, missed)
        self._removed.discard(node.id)
        self.counts["objects_taken_back"] += 1
        self.removals.append(Removal(stamp=stamp, node_id=node.id, label=node.label, reason="objects_taken_back",
                                     x=float(node.position[0]), y=float(node.position[1]),
                                     observations=node.observations, detail="seen again where it was removed"))

    def _vouch(self, obs: ObjectObservation, vouched: set[str]) -> None:
        node = self.associator.match(obs)
        if node is not None:
            vouched.add(node.id)
            self.counts["objects_vouched"] += 1

    def _remove_object(self, node_id: str, reason: str, stamp: float, detail: str = "") -> None:
        node = self.associator.remove(node_id)
        if node is None:
            return
        self.counts[reason] += 1
        self.removals.append(Removal(stamp=stamp, node_id=node_id, label=node.label, reason=reason,
                                     x=float(node.position[0]), y=float(node.position[1]),
                                     observations=node.observations, detail=detail))
        del self.removals[:-self.KEEP_REMOVALS]
        self.hierarchy.remove_object(node_id)
        self.window.forget(node_id)
        self._restored_objects.discard(node_id)
        self._seen_from.pop(node_id, None)
        self._object_links.pop(node_id, None)
        self._touched.discard(node_id)
        self._removed.add(node_id)

    @staticmethod
    def _extent(node: ObjectNode, ground_z: float) -> tuple[np.ndarray, np.ndarray]:
        """Centre and size of what the camera sees of a node: from the ground (the robot stands
        on it) to the top of its box. LiDAR boxes start above the ground returns and miss tops
        between beams, so they are lower than the things they fit. A box whose bottom is more
        than `ELEVATED_M` up is a thing off the ground (a security camera on a wall, a sign on
        a lamp post): it is what it is, and grown to the ground it would be a 3 m pole that the
        camera should see from 7 m, when the detector finds a 0.3 m box 3 m up in a frame in
        twenty there (and the temporal window removed it)."""
        size = node.box.size
        bottom = float(node.position[2]) - size.z / 2
        if bottom - ground_z > ELEVATED_M:
            return np.asarray(node.position, float), np.array([size.x, size.y, size.z])
        top = float(node.position[2]) + size.z / 2
        height = max(size.z, top - ground_z)
        centre = np.array([node.position[0], node.position[1], ground_z + height / 2])
        return centre, np.array([size.x, size.y, height])

    def _dynamic(self, x: float, y: float, labels: list[str], size: Vec3, stamp: float) -> bool:
        if self.config.dynamic_filter == "corridor":
            return self.corridor.excludes(x, y, labels, size, stamp)
        if self.config.dynamic_filter == "velocity":
            return self.velocity.excludes(x, y)
        return False

    def _remove_corridor(self, track_id: int) -> None:
        """A track turned dynamic: the nodes in its corridor were it, standing still, unless a
        node was seen there well before the mover first covered it (it was there first)."""
        c = self.config.corridor
        covered_from: dict[str, float] = {}
        for stamped in self.corridor.stamped_boxes(track_id):
            box = stamped.box
            reach = math.hypot(box.size.x, box.size.y) / 2 + c.margin_m
            for node in self.associator.around(box.center.x, box.center.y, reach):
                if node.id not in covered_from and inside(box, node.position[0], node.position[1], c.margin_m):
                    covered_from[node.id] = stamped.stamp
        for node_id, since in covered_from.items():
            node = self.associator.nodes.get(node_id)
            if node is None or not self.corridor.could_be(track_id, list(node.labels), node.box.size):
                continue
            there_first = node_id in self._restored_objects or node.first_seen < since - c.before_s
            if node.observations > 0 and there_first:
                self.counts["objects_kept_before_mover"] += 1
                continue
            self._remove_object(node_id, "objects_dynamic", self._movers.stamp,
                                f"in the corridor of track {track_id} from {since:.1f} s")

    def _same_kind(self, labels, names) -> bool:
        """Whether any of a node's labels means what any of a mover's names means."""
        for a in labels:
            for b in names:
                key = (a, b)
                if key not in self._similar:
                    u, v = self.embedder.embed([a, b])
                    self._similar[key] = float(u @ v) >= self.config.same_kind_similarity
                if self._similar[key]:
                    return True
        return False

    def _note_seen_from(self, node: ObjectNode) -> None:
        last = self.trail.last
        if last is None:
            return
        d = math.hypot(last.x - node.position[0], last.y - node.position[1])
        before = self._seen_from.get(node.id)
        if before is not None and (before[0] == last.id or before[1] <= d):
            return
        if before is not None:
            self._remove_edge((node.id, before[0], SEEN_FROM))
        self._seen_from[node.id] = (last.id, d)
        self._add_edge(GraphEdge(source=node.id, target=last.id, kind=SEEN_FROM, weight=round(d, 3)))

    def _ego_at(self, stamp: float) -> EgoState | None:
        best = min(self._ego, key=lambda e: abs(e.stamp - stamp), default=None)
        if best is None or abs(best.stamp - stamp) > self.config.ego_match_s:
            return None
        return best

    # --- edges ----------------------------------------------------------------------------
    def _add_edge(self, edge: GraphEdge) -> None:
        key = (edge.source, edge.target, edge.kind)
        self._edges_removed.discard(key)
        self._edges_added[key] = edge

    def _remove_edge(self, key: EdgeKey) -> None:
        self._edges_added.pop(key, None)
        self._edges_removed.add(key)

    # --- messages -------------------------------------------------------------------------
    def _place_on_earth(self, nodes: list[GraphNode]) -> None:
        """lat/lon of every node still without, in one conversion (one at a time, WGS84 costs
        a third of a millisecond a node)."""
        todo = [n for n in nodes if n.lat is None]
        if todo:
            lat, lon, _ = self.frame.to_wgs84(*np.array([[n.position.x, n.position.y, n.position.z] for n in todo]).T)
            for node, a, b in zip(todo, np.atleast_1d(lat).tolist(), np.atleast_1d(lon).tolist(), strict=True):
                node.lat, node.lon = a, b

    def _node_message(self, node_id: str) -> GraphNode | None:
        kind = node_id.split("/", 1)[0]
        if kind == "object":
            node = self.associator.nodes.get(node_id)
            return None if node is None else self._object_message(node)
        if kind == "ego":
            ego = self.trail.nodes.get(node_id)
            return None if ego is None else self._ego_message(ego)
        if kind == "building":
            building = self.map_buildings.get(node_id)
            return None if building is None else self._building_message(building)
        return self._map_message(node_id)

    def _map_message(self, node_id: str) -> GraphNode | None:
        node = self.map_layer.nodes.get(node_id)
        seen = self._place_seen.get(node_id)
        if node is None or seen is None:
            return node
        n, first, last, sx, sy = seen
        return node.model_copy(update={"observations": int(n), "first_seen": first, "last_seen": last,
                                       "position": Vec3(x=sx / (n + 1), y=sy / (n + 1)), "lat": None, "lon": None})

    def _object_message(self, node: ObjectNode) -> GraphNode:
        x, y, z = (float(v) for v in node.position)
        labels = node.labels.most_common()
        box = node.box
        attributes = {
            "labels": [label for label, _ in labels], "label_counts": [n for _, n in labels],
            "box_center": [box.center.x, box.center.y, box.center.z],
            "box_size": [box.size.x, box.size.y, box.size.z], "box_yaw": box.yaw,
        }
        if node.source == "map":
            attributes.update(source="map", map_id=node.map_id or "")
        seen_when_expected, missed_when_expected = self.window.history(node.id)
        if seen_when_expected or missed_when_expected:
            # how hard it is to see goes into the store with it (temporal_window's doc)
            attributes.update(seen_when_expected=seen_when_expected, missed_when_expected=missed_when_expected)
        seen = node.observations > 0
        return GraphNode(
            id=node.id, kind=NodeKind.OBJECT, label=node.label, level=0, position=Vec3(x=x, y=y, z=z),
            first_seen=node.first_seen if seen else None, last_seen=node.last_seen if seen else None,
            observations=node.observations, motion_state=self._motion_state(x, y), attributes=attributes,
        )

    def _motion_state(self, x: float, y: float) -> MotionState:
        """Quasi-static where a mover the LiDAR tracks stands now (a parked car), else static."""
        for track in self._movers.tracks:
            if track.motion_state != MotionState.DYNAMIC and inside(track.box, x, y, 0.3):
                return MotionState.QUASI_STATIC
        return MotionState.STATIC

    def _ego_message(self, ego: EgoNode) -> GraphNode:
        return GraphNode(id=ego.id, kind=NodeKind.EGO, label="ego", level=0, position=Vec3(x=ego.x, y=ego.y),
                         lat=ego.lat, lon=ego.lon, first_seen=ego.stamp, last_seen=ego.stamp,
                         attributes={"velocity": [ego.vx, ego.vy]})

    def _cluster_message(self, cluster: Cluster) -> GraphNode:
        labels = sorted(cluster.labels.items(), key=lambda kv: (-kv[1], kv[0]))
        return GraphNode(
            id=cluster.id, kind=NodeKind.CLUSTER, label=cluster.summary, level=cluster.level,
            position=Vec3(x=cluster.x, y=cluster.y), observations=cluster.count,
            attributes={"labels": [label for label, _ in labels], "label_counts": [n for _, n in labels],
                        "summary_source": self._summary_source.get(cluster.id, "embedded-extractive")},
        )

    def _hierarchy_buildings(self, buildings: Sequence[MapBuilding]) -> list[Building]:
        if not buildings:
            return []
        vectors = self.embedder.embed([b.label if b.kind in ("", "yes") else f"{b.label}, {b.kind}" for b in buildings])
        return [Building(b.id, b.label, b.footprint, v) for b, v in zip(buildings, vectors, strict=True)]

    def _publish_buildings(self) -> None:
        """Building nodes come from the map, at the top level, in the first delta; so do the
        streets, corners and places, and their edges."""
        self._touched.update(self.map_buildings)
        self._touched.update(self.map_layer.nodes)
        for edge in self.map_layer.edges:
            self._add_edge(edge)

    def _building_message(self, b: MapBuilding) -> GraphNode:
        c = b.footprint.centroid
        outline = max(getattr(b.footprint, "geoms", [b.footprint]), key=lambda g: g.area).exterior.simplify(0.5)
        lonlat = self.frame.lonlat_from_xy(np.asarray(outline.coords)[:, :2])
        return GraphNode(
            id=b.id, kind=NodeKind.BUILDING, label=b.label, level=self.config.hierarchy.levels + 1,
            position=Vec3(x=c.x, y=c.y),
            attributes={"names": list(b.names), "building_kind": b.kind, "height_m": b.height_m,
                        "footprint_lonlat": [round(float(v), 7) for v in lonlat.reshape(-1)]},
        )

    # --- restart --------------------------------------------------------------------------
    @classmethod
    def restore(cls, snapshot: GraphSnapshot, config: GraphCoreConfig, embedder: Embedder, frame: EnuFrame,
                buildings: Sequence[MapBuilding] = (), knowledge: MapKnowledge | None = None,
                priors: Sequence[MapObjectPrior] = ()) -> EmbodiedGraph:
        """The core as it was when `snapshot` was taken (the graph, its ids and its clusters)."""
        graph = cls(config, embedder, frame, buildings, knowledge)
        graph.seq = snapshot.seq
        graph.nodes = {n.id: n for n in snapshot.nodes}
        graph.kind_counts = Counter(n.kind.value for n in snapshot.nodes)
        graph.edges = {(e.source, e.target, e.kind): e for e in snapshot.edges}
        graph._touched.clear()
        graph._edges_added = {k: e for k, e in graph._edges_added.items() if k not in graph.edges}
        # what perception made of the places comes back with them
        for node in snapshot.nodes:
            if node.kind == NodeKind.PLACE and node.id in graph.map_layer.nodes and node.observations:
                n = node.observations  # the sums hold the map's position and n sightings
                graph._place_seen[node.id] = [n, node.first_seen or 0.0, node.last_seen or 0.0,
                                              node.position.x * (n + 1), node.position.y * (n + 1)]
        # buildings, streets and places of the map the stored graph lacks, or holds otherwise
        # (a new map, a new way of naming them), go out again next cycle
        for node_id in [*graph.map_buildings, *graph.map_layer.nodes]:
            stored, fresh = graph.nodes.get(node_id), graph._node_message(node_id)
            if stored is None or fresh is None or stored.label != fresh.label or stored.attributes != fresh.attributes:
                graph._touched.add(node_id)
        map_kinds = (NodeKind.BUILDING, NodeKind.STREET, NodeKind.INTERSECTION, NodeKind.PLACE)
        graph._removed |= {n.id for n in snapshot.nodes if n.kind in map_kinds
                           and n.id not in graph.map_buildings and n.id not in graph.map_layer.nodes}
        by_kind: dict[NodeKind, list[GraphNode]] = {}
        for node in snapshot.nodes:
            by_kind.setdefault(node.kind, []).append(node)
        map_links: dict[str, set[EdgeKey]] = {}
        for key in graph.edges:
            if key[2] in MAP_EDGES:
                map_links.setdefault(key[0], set()).add(key)
        for node in by_kind.get(NodeKind.OBJECT, []):
            obj = _object_from_message(node)
            graph.associator.restore(obj)
            graph.window.seed(obj.id, int(node.attributes.get("seen_when_expected") or 0),
                              int(node.attributes.get("missed_when_expected") or 0))
            graph._restored_objects.add(obj.id)
            graph._object_links[obj.id] = ((float(obj.position[0]), float(obj.position[1])), map_links.get(obj.id, set()))
            graph.hierarchy.set_object(obj.id, float(obj.position[0]), float(obj.position[1]), obj.embedding, obj.label)
        egos = [EgoNode(n.id, n.position.x, n.position.y, *(n.attributes.get("velocity") or [0.0, 0.0]),
                        n.first_seen or 0.0, n.lat, n.lon) for n in by_kind.get(NodeKind.EGO, [])]
        ego_edges = [EgoEdge(e.source, e.target, e.weight) for e in snapshot.edges if e.kind == EGO_EGO]
        graph.trail.restore(egos, ego_edges)
        for e in snapshot.edges:
            if e.kind == SEEN_FROM:
                graph._seen_from[e.source] = (e.target, e.weight)
        graph.hierarchy.adopt(
            [(n.id, n.level, n.position.x, n.position.y, n.label) for n in by_kind.get(NodeKind.CLUSTER, [])],
            [(e.source, e.target, e.kind) for e in snapshot.edges],
        )
        # re-clustered at the first cycle, which sends what changed (nothing, unless the
        # hierarchy's settings did: a graph restored with another α is clustered by it)
        graph.hierarchy.invalidate()
        graph.counts["restored_nodes"] = len(snapshot.nodes)
        graph.seed_priors(priors)  # priors the store lacks (the flag was off then)
        return graph

    def set_summary(self, cluster_id: str, text: str, source: str) -> bool:
        """A cluster's description from a language model (it goes out with the next delta);
        False when the cluster is gone or changed since it was asked for."""
        cluster = self.hierarchy.clusters.get(cluster_id)
        if cluster is None or not text.strip() or text.strip() == cluster.summary:
            return False
        cluster.summary = text.strip()
        self._summary_source[cluster_id] = source
        self._touched_clusters.add(cluster_id)
        return True


def _object_from_message(node: GraphNode) -> ObjectNode:
    a = node.attributes
    center, size = a.get("box_center") or [node.position.x, node.position.y, node.position.z], a.get("box_size") or [0, 0, 0]
    box = Box3D(center=Vec3(x=center[0], y=center[1], z=center[2]), size=Vec3(x=size[0], y=size[1], z=size[2]),
                yaw=float(a.get("box_yaw") or 0.0))
    labels = Counter(dict(zip(a.get("labels") or [node.label], a.get("label_counts") or [1], strict=True)))
    return ObjectNode(
        id=node.id, label=node.label, position=np.array([node.position.x, node.position.y, node.position.z]),
        box=box, embedding=np.zeros(0, np.float32), first_seen=node.first_seen or 0.0,
        last_seen=node.last_seen or 0.0, observations=node.observations, labels=labels, lat=node.lat, lon=node.lon,
        source=str(a.get("source") or "perception"), map_id=str(a["map_id"]) if a.get("map_id") else None,
    )
