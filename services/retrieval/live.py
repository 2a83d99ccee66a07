"""What the live web map shows, as JSON: the robot, the movers, the plan, the local trajectory,
the goals (the latest on the bus, kept by the service shell); the graph, compact; the offline
map's buildings and footpaths. Every position is in the map frame, metres east and north of its
origin, rounded to what a browser draws (0.1 m). Pure: messages in, dicts out."""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Any

from services.retrieval.core import GraphView
from services.retrieval.goals import GoalBook
from shared.messages import EgoState, GlobalPlan, LocalTrajectory, MoverTracks, NodeKind

ROUND = 1  # decimals of a metre


def _r(value: float) -> float:
    return round(float(value), ROUND)


def _line(points: Iterable[Iterable[float]]) -> list[list[float]]:
    return [[_r(p[0]), _r(p[1])] for p in points]


class LiveState:
    """The latest of each input the map shows."""

    def __init__(self) -> None:
        self.ego: EgoState | None = None
        self.movers: MoverTracks | None = None
        self.plan: GlobalPlan | None = None
        self.trajectory: LocalTrajectory | None = None

    def on_ego(self, message: EgoState) -> None:
        self.ego = message

    def on_movers(self, message: MoverTracks) -> None:
        self.movers = message

    def on_plan(self, message: GlobalPlan) -> None:
        self.plan = message

    def on_trajectory(self, message: LocalTrajectory) -> None:
        self.trajectory = message

    def snapshot(self, goals: GoalBook, graph_seq: int) -> dict[str, Any]:
        """One frame of the map: everything that moves, and the graph's seq (the page fetches
        the graph again when it changes)."""
        robot = None
        if self.ego is not None:
            p = self.ego.pose
            robot = {"x": _r(p.x), "y": _r(p.y), "yaw": round(p.yaw, 3), "stamp": round(self.ego.stamp, 2),
                     "speed": _r(math.hypot(self.ego.velocity.x, self.ego.velocity.y))}
        movers = []
        for t in self.movers.tracks if self.movers is not None else []:
            b = t.box
            movers.append({"id": t.track_id, "label": t.label, "x": _r(b.center.x), "y": _r(b.center.y),
                           "l": _r(b.size.x), "w": _r(b.size.y), "yaw": round(b.yaw, 3),
                           "vx": _r(t.velocity.x), "vy": _r(t.velocity.y), "state": t.motion_state.value})
        # the newest goal still under way, else the newest of all (its outcome stays on the map)
        active = goals.active()
        record = active[-1] if active else next(reversed(goals.goals.values()), None)
        goal = None
        if record is not None:
            t = record.target
            goal = {"goal_id": record.goal_id, "instruction": record.instruction, "label": t.get("label"),
                    "x": _r(t["x"]), "y": _r(t["y"]),
                    "explanation": record.answer.get("summary") or explain(record.answer.get("explanation") or []),
                    "alternatives": [{"label": h.get("label"), "x": _r(h["x"]), "y": _r(h["y"])}
                                     for h in (record.answer.get("hits") or [])[1:]
                                     if h.get("x") is not None and h.get("y") is not None],
                    # the planner's word, as the goal book follows it
                    "state": record.state.value, "reason": record.reason,
                    "remaining_m": None if record.distance_remaining_m is None else _r(record.distance_remaining_m)}
        plan = None
        if self.plan is not None and (goal is None or self.plan.goal_id == goal["goal_id"]):
            plan = _line(self.plan.waypoints)
        trajectory = _line(self.trajectory.states) if self.trajectory is not None else None
        return {"robot": robot, "movers": movers, "goal": goal, "plan": plan, "trajectory": trajectory,
                "graph_seq": graph_seq}


def explain(levels: list[dict[str, Any]]) -> str:
    """The way down the hierarchy in words: the best candidate of each level, with its
    probability ("Kansalliskirjasto (0.82) → post boxes by Kansalliskirjasto (0.64) → post box")."""
    steps = []
    for level in levels:
        top = (level.get("top") or [None])[0]
        if top:
            p = top.get("probability")
            steps.append(f"{top.get('label')}" + (f" ({p:.2f})" if isinstance(p, int | float) else ""))
    return " → ".join(steps)


def graph_json(view: GraphView) -> dict[str, Any]:
    """The graph as the map draws it: objects, clusters (with their summaries and levels),
    places (with their kind and routes) and buildings as points with their parents; the ego
    trail as one line, oldest first."""
    nodes = []
    trail = []
    for node in view.nodes.values():
        if node.kind == NodeKind.EGO:
            trail.append((node.first_seen or 0.0, node.id, node.position.x, node.position.y))
            continue
        entry = {"id": node.id, "kind": node.kind.value, "label": node.label, "level": node.level,
                 "x": _r(node.position.x), "y": _r(node.position.y), "parent": view.parent.get(node.id)}
        if node.kind == NodeKind.OBJECT:
            entry["observations"] = node.observations
            entry["motion"] = node.motion_state.value if node.motion_state is not None else None
        if node.kind == NodeKind.CLUSTER:
            entry["members"] = len(view.children.get(node.id, []))
        if node.kind == NodeKind.PLACE:
            entry["place_kind"] = node.attributes.get("place_kind")
            if node.attributes.get("routes"):
                entry["routes"] = list(node.attributes["routes"])[:6]
        if node.kind in (NodeKind.STREET, NodeKind.INTERSECTION):
            continue  # the footpaths of /v1/map draw the streets; their names are for words
        nodes.append(entry)
    trail.sort()
    return {"nodes": sorted(nodes, key=lambda n: n["id"]), "trail": [[_r(x), _r(y)] for _, _, x, y in trail]}


def map_layers(world: Any) -> dict[str, Any]:
    """The offline map's buildings (outer rings, with their names) and footpaths, for drawing."""
    buildings = []
    for b in world.buildings:
        for poly in getattr(b.footprint, "geoms", [b.footprint]):
            buildings.append({"id": b.id, "name": b.name, "ring": _line(poly.exterior.coords)})
    walk = world.walk_network.graph
    paths = []
    for u, v, data in walk.edges(data=True):
        geometry = data.get("geometry")
        coords = list(geometry.coords) if geometry is not None else [world.walk_network.node_xy(u),
                                                                      world.walk_network.node_xy(v)]
        paths.append(_line(coords))
    xs = [p[0] for b in buildings for p in b["ring"]] + [p[0] for line in paths for p in line]
    ys = [p[1] for b in buildings for p in b["ring"]] + [p[1] for line in paths for p in line]
    bounds = [min(xs), min(ys), max(xs), max(ys)] if xs else [-100.0, -100.0, 100.0, 100.0]
    return {"buildings": buildings, "paths": paths, "bounds": bounds, "source": world.source or "default"}
