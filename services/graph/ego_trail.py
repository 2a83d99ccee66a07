"""Ego nodes: the trajectory the robot drove, as the global planner reuses it (paper §III-B2).

A new ego node is placed each time the robot has moved more than `spacing_m` from the last
one, holding its position, velocity and time, joined to the previous node by an edge whose
weight is the distance between them. A jump larger than `max_step_m` (a relocalisation, a
GNSS fix after a long outage, a robot carried elsewhere) starts a new trail without an edge:
the planner must not route through a segment the robot never drove. A revisit near an older
node (within `join_m`) adds an edge to it too, so trails that cross become a graph.

Pure: ego states in, nodes and edges out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from services.graph.grid import Grid
from shared.messages import EgoState


@dataclass
class EgoTrailConfig:
    spacing_m: float = 2.0
    max_step_m: float = 10.0
    join_m: float = 1.5  # a new node this close to an older one (not its predecessor) joins it


@dataclass(frozen=True)
class EgoNode:
    id: str
    x: float
    y: float
    vx: float
    vy: float
    stamp: float
    lat: float | None = None
    lon: float | None = None


@dataclass(frozen=True)
class EgoEdge:
    source: str
    target: str
    length_m: float


@dataclass
class EgoTrail:
    config: EgoTrailConfig = field(default_factory=EgoTrailConfig)
    nodes: dict[str, EgoNode] = field(default_factory=dict)
    edges: list[EgoEdge] = field(default_factory=list)
    _last: EgoNode | None = None
    _next: int = 1

    def __post_init__(self) -> None:
        self._grid = Grid(self.config.join_m)

    def update(self, ego: EgoState) -> tuple[EgoNode | None, list[EgoEdge]]:
        """The node and edges this state adds (None and [] while the robot is within spacing)."""
        x, y = ego.pose.x, ego.pose.y
        last = self._last
        step = math.hypot(x - last.x, y - last.y) if last is not None else math.inf
        if last is not None and step < self.config.spacing_m:
            return None, []
        node = EgoNode(f"ego/{self._next}", x, y, ego.velocity.x, ego.velocity.y, ego.stamp, ego.lat, ego.lon)
        self._next += 1
        edges = []
        if last is not None and step <= self.config.max_step_m:
            edges.append(EgoEdge(last.id, node.id, step))
        for other in self._near(x, y):
            if last is None or other.id != last.id:
                edges.append(EgoEdge(other.id, node.id, math.hypot(other.x - x, other.y - y)))
        self.nodes[node.id] = node
        self._grid.add(node.id, x, y)
        self.edges.extend(edges)
        self._last = node
        return node, edges

    @property
    def last(self) -> EgoNode | None:
        """The newest ego node: where the robot is on its trail."""
        return self._last

    def _near(self, x: float, y: float) -> list[EgoNode]:
        ids = self._grid.within(x, y, self.config.join_m, lambda i: (self.nodes[i].x, self.nodes[i].y))
        return [self.nodes[i] for i in sorted(ids, key=lambda i: int(i.split("/")[1]))]

    def restore(self, nodes: list[EgoNode], edges: list[EgoEdge]) -> None:
        """Put back a trail read from the store; the newest node is where it goes on from."""
        for node in nodes:
            self.nodes[node.id] = node
            self._grid.add(node.id, node.x, node.y)
        self.edges.extend(edges)
        if nodes:
            self._last = max(nodes, key=lambda n: int(n.id.split("/")[1]))
            self._next = max(self._next, int(self._last.id.split("/")[1]) + 1)
