"""People, vehicles and quasi-static things that move: the world's dynamic part.

* Pedestrians walk the footpath network between random destinations at their own speed, a
  little off the centre line, pausing now and then (and so crossing roads where paths do).
* Vehicles drive the road network and stop at every intersection for a while: the
  intermittent motion that makes a velocity threshold call a stopped car "static".
* Quasi-static objects (parked cars, carts, scooters) stay put for minutes, then move a short
  way and settle again: the objects a graph built earlier must let go of.

Pure: graphs and a seeded numpy Generator in, positions out; `step(dt)` advances time.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable
from dataclasses import dataclass, field
from enum import StrEnum

import networkx as nx
import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra


class AgentKind(StrEnum):
    PEDESTRIAN = "pedestrian"
    VEHICLE = "vehicle"
    QUASI_STATIC = "quasi_static"


# label, footprint radius (m), height (m) of what each kind looks like to the sensors
QUASI_STATIC_TYPES = [("parked car", 1.1, 1.5), ("shopping cart", 0.45, 1.0), ("scooter", 0.35, 1.1)]


@dataclass
class CrowdConfig:
    pedestrians: int = 40
    vehicles: int = 8
    quasi_static: int = 10
    pedestrian_speed: tuple[float, float] = (1.3, 0.25)  # mean, std (m/s)
    pedestrian_pause_probability: float = 0.15  # at each waypoint reached
    pedestrian_pause_s: tuple[float, float] = (2.0, 10.0)
    lateral_offset_m: float = 1.0
    vehicle_speed: tuple[float, float] = (6.0, 1.5)
    intersection_stop_s: tuple[float, float] = (1.0, 6.0)
    # a car pulls away from a stop and brakes for the junction it stops at, as a town car does
    # (0 to 6 m/s in 2.4 s, 6 m/s to standing in 6 m): one that went from standing to full
    # speed in one tick gave a robot crossing in front of it a second less than a real one
    vehicle_accel_mps2: float = 2.5
    vehicle_brake_mps2: float = 3.0
    quasi_static_dwell_s: tuple[float, float] = (60.0, 600.0)
    quasi_static_move_m: tuple[float, float] = (5.0, 25.0)
    quasi_static_speed: float = 1.0
    # a robot placed for an episode gets this much room from every mover's footprint: a crowd
    # spawned afresh can put a car on a task's start (a crossing), or one a second off it
    start_clearance_m: float = 2.0
    vehicle_start_clearance_m: float = 12.0  # 2 s at the cars' 6 m/s


@dataclass
class Agent:
    id: int
    kind: AgentKind
    label: str
    radius: float
    height: float
    x: float
    y: float
    yaw: float = 0.0
    speed: float = 0.0  # cruising speed when moving
    pace: float = 0.0  # a vehicle's speed now (it speeds up to `speed` and brakes for stops)
    vx: float = 0.0
    vy: float = 0.0
    # the route ahead: (graph node, its position), nearest first
    waypoints: list[tuple[Hashable, np.ndarray]] = field(default_factory=list)
    node: Hashable | None = None  # the last graph node reached
    wait_s: float = 0.0  # paused (pedestrian), stopped (vehicle) or parked (quasi-static)
    offset: float = 0.0  # lateral offset from the path centre line

    @property
    def moving(self) -> bool:
        return self.vx != 0.0 or self.vy != 0.0


class Crowd:
    """All dynamic agents. Graph nodes are placed by `node_xy(node) -> (x, y)`; edges weigh
    their `weight` attribute (default: straight-line length)."""

    def __init__(
        self,
        walk_graph: nx.Graph,
        road_graph: nx.Graph | None,
        node_xy: Callable[[Hashable], tuple[float, float]],
        config: CrowdConfig,
        rng: np.random.Generator,
        first_id: int = 1_000_000,
    ) -> None:
        self.config = config
        self.rng = rng
        self._node_xy = node_xy
        self._walk = self._largest_component(walk_graph)
        self._road = self._largest_component(road_graph) if road_graph is not None and len(road_graph) > 1 else None
        self._walk_nodes = list(self._walk.nodes)
        self._road_nodes = list(self._road.nodes) if self._road is not None else []
        self._routes = {id(self._walk): _Routes(self._walk, self._walk_nodes, self._edge_length)}
        if self._road is not None:
            self._routes[id(self._road)] = _Routes(self._road, self._road_nodes, self._edge_length)
        self.agents: list[Agent] = []
        self.time = 0.0
        next_id = first_id
        for _ in range(config.pedestrians):
            self.agents.append(self._spawn_pedestrian(next_id))
            next_id += 1
        if self._road is not None:
            for _ in range(config.vehicles):
                self.agents.append(self._spawn_vehicle(next_id))
                next_id += 1
        for _ in range(config.quasi_static):
            self.agents.append(self._spawn_quasi_static(next_id))
            next_id += 1

    @staticmethod
    def _largest_component(graph: nx.Graph) -> nx.Graph:
        if graph.number_of_nodes() == 0:
            raise ValueError("an empty network has nowhere to walk")
        component = max(nx.connected_components(graph), key=len)
        return graph.subgraph(component).copy()

    # --- spawning -------------------------------------------------------------------------
    def _random_node(self, graph: nx.Graph) -> Hashable:
        nodes = self._walk_nodes if graph is self._walk else self._road_nodes
        return nodes[self.rng.integers(len(nodes))]

    def _route(self, graph: nx.Graph, start: Hashable, max_tries: int = 5) -> list[np.ndarray]:
        """Waypoints from `start` to a random reachable node."""
        for _ in range(max_tries):
            goal = self._random_node(graph)
            if goal == start:
                continue
            nodes = self._routes[id(graph)].path(start, goal)
            if nodes is None:
                continue
            return [(n, np.asarray(self._node_xy(n), dtype=float)) for n in nodes[1:]]
        return []

    def _edge_length(self, a: Hashable, b: Hashable, d: dict) -> float:
        return d.get("length_m", d.get("weight", self._dist(a, b)))

    def _dist(self, a: Hashable, b: Hashable) -> float:
        (ax, ay), (bx, by) = self._node_xy(a), self._node_xy(b)
        return math.hypot(bx - ax, by - ay)

    def _spawn_pedestrian(self, agent_id: int) -> Agent:
        c = self.config
        start = self._random_node(self._walk)
        x, y = self._node_xy(start)
        speed = float(np.clip(self.rng.normal(*c.pedestrian_speed), 0.5, 2.2))
        agent = Agent(agent_id, AgentKind.PEDESTRIAN, "person", 0.3, 1.75, x, y, speed=speed,
                      offset=float(self.rng.uniform(-c.lateral_offset_m, c.lateral_offset_m)))
        agent.waypoints = self._route(self._walk, start)
        agent.node = start
        return agent

    def _spawn_vehicle(self, agent_id: int) -> Agent:
        assert self._road is not None
        c = self.config
        start = self._random_node(self._road)
        x, y = self._node_xy(start)
        speed = float(np.clip(self.rng.normal(*c.vehicle_speed), 2.0, 12.0))
        agent = Agent(agent_id, AgentKind.VEHICLE, "car", 1.1, 1.5, x, y, speed=speed)
        agent.waypoints = self._route(self._road, start)
        agent.node = start
        return agent

    def _spawn_quasi_static(self, agent_id: int) -> Agent:
        c = self.config
        label, radius, height = QUASI_STATIC_TYPES[self.rng.integers(len(QUASI_STATIC_TYPES))]
        start = self._random_node(self._walk)
        x, y = self._node_xy(start)
        side = 1 if self.rng.random() < 0.5 else -1
        offset = side * (radius + 1.5)
        # parked beside the path, not on it: offset across the direction to a neighbour
        neighbours = list(self._walk.neighbors(start))
        heading = 0.0
        if neighbours:
            nx_, ny_ = self._node_xy(neighbours[self.rng.integers(len(neighbours))])
            heading = math.atan2(ny_ - y, nx_ - x)
        x, y = x - math.sin(heading) * offset, y + math.cos(heading) * offset
        agent = Agent(agent_id, AgentKind.QUASI_STATIC, label, radius, height, x, y, yaw=heading,
                      speed=c.quasi_static_speed, offset=offset)
        agent.wait_s = float(self.rng.uniform(*c.quasi_static_dwell_s))
        agent.node = start
        return agent

    def clear_around(self, x: float, y: float, rng: np.random.Generator, max_tries: int = 20) -> int:
        """Spawn afresh (from `rng`: the others keep the places the crowd's own stream gave them) every agent
        within its start clearance (`start_clearance_m`, vehicles `vehicle_start_clearance_m`)
        of (x, y), keeping its id, label and shape; returns how many were moved."""
        c = self.config
        spawn = {AgentKind.PEDESTRIAN: self._spawn_pedestrian, AgentKind.VEHICLE: self._spawn_vehicle,
                 AgentKind.QUASI_STATIC: self._spawn_quasi_static}
        own, self.rng = self.rng, rng
        moved = 0
        try:
            for i, agent in enumerate(self.agents):
                room = (c.vehicle_start_clearance_m if agent.kind is AgentKind.VEHICLE else c.start_clearance_m) + agent.radius
                if math.hypot(agent.x - x, agent.y - y) >= room:
                    continue
                for _ in range(max_tries):
                    fresh = spawn[agent.kind](agent.id)
                    if math.hypot(fresh.x - x, fresh.y - y) >= room:
                        fresh.label, fresh.radius, fresh.height = agent.label, agent.radius, agent.height
                        self.agents[i] = fresh
                        moved += 1
                        break
        finally:
            self.rng = own
        return moved

    # --- time -----------------------------------------------------------------------------
    def step(self, dt: float) -> None:
        self.time += dt
        for agent in self.agents:
            self._advance(agent, dt)

    def _advance(self, agent: Agent, dt: float) -> None:
        c = self.config
        if agent.wait_s > 0.0:
            agent.wait_s = max(0.0, agent.wait_s - dt)
            agent.vx = agent.vy = agent.pace = 0.0
            if agent.wait_s == 0.0 and agent.kind is AgentKind.QUASI_STATIC:
                agent.waypoints = self._short_move(agent)
            return
        if not agent.waypoints and agent.kind is AgentKind.QUASI_STATIC:
            agent.wait_s = float(self.rng.uniform(*c.quasi_static_dwell_s))  # nowhere to go: stay
            agent.vx = agent.vy = 0.0
            return
        if not agent.waypoints:
            graph = self._road if agent.kind is AgentKind.VEHICLE else self._walk
            agent.waypoints = self._route(graph, agent.node)
            if not agent.waypoints:
                agent.vx = agent.vy = agent.pace = 0.0
                return
        budget = (self._vehicle_pace(agent, dt) if agent.kind is AgentKind.VEHICLE else agent.speed) * dt
        x, y = agent.x, agent.y
        while budget > 0.0 and agent.waypoints:
            node, point = agent.waypoints[0]
            target = point + self._lateral(agent)
            dx, dy = target[0] - x, target[1] - y
            gap = math.hypot(dx, dy)
            if gap > 1e-9:
                agent.yaw = math.atan2(dy, dx)
            if gap <= budget:
                x, y = float(target[0]), float(target[1])
                budget -= gap
                agent.waypoints.pop(0)
                agent.node = node
                if self._arrived(agent, node):
                    break
            else:
                x, y = x + dx / gap * budget, y + dy / gap * budget
                budget = 0.0
        agent.vx, agent.vy = (x - agent.x) / dt, (y - agent.y) / dt
        agent.x, agent.y = x, y
        if agent.kind is AgentKind.QUASI_STATIC and not agent.waypoints:
            agent.wait_s = float(self.rng.uniform(*c.quasi_static_dwell_s))  # parked again

    def _vehicle_pace(self, agent: Agent, dt: float, crawl_mps: float = 0.5) -> float:
        """The vehicle's speed this tick: up from the last at `vehicle_accel_mps2`, down to
        what lets it stop at `vehicle_brake_mps2` at the next junction on its way (it stops at
        every one, `_arrived`; the last metres at `crawl_mps`, so that it gets there), never
        over its own."""
        c = self.config
        to_stop, x, y = math.inf, agent.x, agent.y
        run = 0.0
        for node, point in agent.waypoints:
            run += math.hypot(point[0] - x, point[1] - y)
            x, y = point[0], point[1]
            if self._road is not None and self._road.degree(node) >= 3:
                to_stop = run
                break
            if run * c.vehicle_brake_mps2 > agent.speed ** 2:  # farther than it needs to brake from full speed
                break
        cap = math.sqrt(2.0 * c.vehicle_brake_mps2 * to_stop) if math.isfinite(to_stop) else math.inf
        agent.pace = min(agent.speed, agent.pace + c.vehicle_accel_mps2 * dt, max(cap, crawl_mps))
        return agent.pace

    def _arrived(self, agent: Agent, node: Hashable) -> bool:
        """At a waypoint: pedestrians sometimes pause, vehicles stop at intersections."""
        c = self.config
        if agent.kind is AgentKind.PEDESTRIAN and self.rng.random() < c.pedestrian_pause_probability:
            agent.wait_s = float(self.rng.uniform(*c.pedestrian_pause_s))
            return True
        if agent.kind is AgentKind.VEHICLE and self._road is not None and self._road.degree(node) >= 3:
            agent.wait_s = float(self.rng.uniform(*c.intersection_stop_s))
            return True
        return False

    def _lateral(self, agent: Agent) -> np.ndarray:
        if agent.offset == 0.0:
            return np.zeros(2)
        c, s = math.cos(agent.yaw + math.pi / 2), math.sin(agent.yaw + math.pi / 2)
        return np.array([c * agent.offset, s * agent.offset])

    def _short_move(self, agent: Agent) -> list[np.ndarray]:
        """A quasi-static object's next spot: a few metres along the network."""
        c = self.config
        want = float(self.rng.uniform(*c.quasi_static_move_m))
        lengths = nx.single_source_dijkstra_path_length(self._walk, agent.node, cutoff=want * 2, weight=self._edge_length)
        candidates = [n for n, d in lengths.items() if d >= want * 0.5] or [n for n in lengths if n != agent.node]
        if not candidates:
            return []
        goal = candidates[self.rng.integers(len(candidates))]
        nodes = nx.shortest_path(self._walk, agent.node, goal)
        return [(n, np.asarray(self._node_xy(n), dtype=float)) for n in nodes[1:]]

    # --- what the sensors and the scorer see -------------------------------------------------
    def snapshot(self) -> list[Agent]:
        return list(self.agents)


class _Routes:
    """Shortest paths over one network, by scipy's Dijkstra on its edge lengths as a sparse
    matrix: a walker's next route across town took networkx 21 ms (its weight a Python call
    per edge), some 70 ms of every simulated second with the default crowd; this 0.6 ms, the
    same paths."""

    def __init__(self, graph: nx.Graph, nodes: list[Hashable], length: Callable[[Hashable, Hashable, dict], float]) -> None:
        self.nodes = nodes
        self.index = {n: i for i, n in enumerate(nodes)}
        rows, cols, weights = [], [], []
        for a, b, d in graph.edges(data=True):
            i, j, w = self.index[a], self.index[b], float(length(a, b, d))
            rows += [i, j]
            cols += [j, i]
            weights += [w, w]
        self.matrix = csr_matrix((weights, (rows, cols)), shape=(len(nodes), len(nodes)))

    def path(self, start: Hashable, goal: Hashable) -> list[Hashable] | None:
        """The nodes from `start` to `goal`, both included; None if no path joins them."""
        source, target = self.index[start], self.index[goal]
        distance, previous = dijkstra(self.matrix, indices=source, return_predecessors=True)
        if not np.isfinite(distance[target]):
            return None
        path = [target]
        while path[-1] != source:
            path.append(int(previous[path[-1]]))
        return [self.nodes[i] for i in reversed(path)]
