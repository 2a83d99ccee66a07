"""The α / β / γ ablation of the navigation benchmark: the goal each setting would send the
robot to, over the graph the exploration built.

For each setting (one at a time around the defaults) every task's instruction is resolved as
`POST /v1/goals` resolves it (the retrieval core with the embedded scorer, the robot's position
the task's start) and the goal is judged:

* **accuracy**: the goal lies within the success radius (10 m) of the task's target, of a
  building's outline for a building;
* **TL**: the walking distance from the start to the goal, the route the planner would be
  given (planned, not driven: driving every setting would cost an episode per task each),
  and **TL ratio**, that over the walking distance to the true target (1.0 when the goal is
  the target; more when it sends the robot farther, less when it stops short).

α changes how the hierarchy is built, so the explored graph is re-clustered with it (a
restore under another α re-clusters at its first cycle); β and γ change only the ranking. A
last row, `flat`, is the baseline that scores every node at once (`mode: flat`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import networkx as nx
import numpy as np
from shapely.geometry import Point

from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world
from services.graph.hierarchy import HierarchyConfig
from services.graph.store import GraphStore
from services.retrieval.core import GraphView, RetrievalConfig, Retriever
from services.sim.scoring import SUCCESS_RADIUS_M
from services.sim.tasks import Task
from shared.embedding import default_embedder
from shared.llm import EmbeddedModel

ALPHAS = (0.0, 0.3, 0.7, 1.0)
BETAS = (0.0, 0.3, 0.6, 0.9)
GAMMAS = (1.0, 10.0, 30.0)


def settings() -> list[tuple[str, float, RetrievalConfig]]:
    """(name, α, retrieval settings) for every row, the defaults' first."""
    default_alpha = HierarchyConfig().alpha
    base = RetrievalConfig()
    rows = [("defaults", default_alpha, base)]
    rows += [(f"alpha={a}", a, base) for a in ALPHAS if a != default_alpha]
    rows += [(f"beta={b}", default_alpha, base.model_copy(update={"beta": b})) for b in BETAS if b != base.beta]
    rows += [(f"gamma={g}", default_alpha, base.model_copy(update={"gamma": g})) for g in GAMMAS if g != base.gamma]
    return rows


class Judge:
    """Where each task starts, what counts as reaching its target, walking distances."""

    def __init__(self, world: Any, tasks: list[Task]) -> None:
        self.world = world
        self.walk = world.walk_network.largest_component()
        self.tasks = tasks
        outlines = {b.id: b.footprint for b in world.buildings}

        def enu(lat: float, lon: float) -> tuple[float, float]:
            x, y, _ = world.frame.to_enu(lat, lon, 0.0)
            return float(x), float(y)

        self.starts = [enu(t.start.lat, t.start.lon) for t in tasks]
        self.targets = [enu(t.target.lat, t.target.lon) for t in tasks]
        self.outlines = [outlines.get(t.target.id) if t.target.kind == "building" else None for t in tasks]
        self.shortest = [self.walking(s, g) for s, g in zip(self.starts, self.targets, strict=True)]

    def walking(self, a: tuple[float, float], b: tuple[float, float]) -> float:
        try:
            return float(self.walk.shortest_path(a, b)[1])
        except nx.NetworkXNoPath:
            return math.nan

    def off_m(self, i: int, x: float, y: float) -> float:
        tx, ty = self.targets[i]
        distance = math.hypot(x - tx, y - ty)
        if self.outlines[i] is not None:
            distance = min(distance, float(self.outlines[i].distance(Point(x, y))))
        return distance


async def evaluate(view: GraphView, judge: Judge, config: RetrievalConfig, flat: bool = False) -> dict[str, Any]:
    retriever, model = Retriever(config), EmbeddedModel()
    run = retriever.flat if flat else retriever.query
    right, lengths, ratios, offs = [], [], [], []
    for i, task in enumerate(judge.tasks):
        answer = await run(view, task.instruction, model, k=3, location=judge.starts[i])
        if not answer.hits:
            right.append(False)
            continue
        hit = answer.hits[0]
        off = judge.off_m(i, hit.x, hit.y)
        offs.append(off)
        right.append(off <= SUCCESS_RADIUS_M)
        length = judge.walking(judge.starts[i], (hit.x, hit.y))
        if math.isfinite(length):
            lengths.append(length)
            if judge.shortest[i] > 0:
                ratios.append(length / judge.shortest[i])
    return {"accuracy": round(100.0 * float(np.mean(right)), 1) if right else None,
            "TL": round(float(np.mean(lengths)), 1) if lengths else None,
            "TL_ratio": round(float(np.mean(ratios)), 2) if ratios else None,
            "goal_off_m_p50": round(float(np.median(offs)), 1) if offs else None,
            "tasks": len(judge.tasks)}


async def ablation(store: Path, tasks: list[Task], map_file: Path | None) -> dict[str, dict[str, Any]]:
    """Every row of the ablation over the graph in `store`, for `tasks`."""
    from shared.world import load_world
    from shared.world.knowledge import load_knowledge

    world = load_world(map_file, synthetic_density=0)
    with GraphStore(store) as db:
        snapshot = db.load()
    buildings, embedder = buildings_from_world(world), default_embedder()
    # the streets, corners and places, as the graph service restores them: without them the
    # restored graph drops the map's places (the bus stop a task asks for)
    knowledge = load_knowledge(map_file, world.frame)
    judge = Judge(world, tasks)
    views: dict[float, GraphView] = {}
    rows: dict[str, dict[str, Any]] = {}
    for name, alpha, config in settings():
        if alpha not in views:
            core = GraphCoreConfig(hierarchy=HierarchyConfig(alpha=alpha))
            graph = EmbodiedGraph.restore(snapshot, core, embedder, world.frame, buildings, knowledge)
            graph.cycle(0.0)
            views[alpha] = GraphView(graph.nodes, graph.edges)
        rows[name] = await evaluate(views[alpha], judge, config)
    # and the flat baseline (every node scored at once), with the defaults
    rows["flat"] = await evaluate(views[HierarchyConfig().alpha], judge, RetrievalConfig(), flat=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    """`python -m bench.goal_ablation --graph STORE --tasks FILE [--map FILE]`: the ablation
    alone, over a graph a benchmark explored (var/bench/cache/graph-*.sqlite)."""
    import argparse
    import asyncio
    import json

    from services.sim.tasks import load_tasks

    parser = argparse.ArgumentParser(prog="python -m bench.goal_ablation", description=__doc__.split("\n\n")[0])
    parser.add_argument("--graph", type=Path, required=True, help="a graph store (SQLite) the exploration wrote")
    parser.add_argument("--tasks", type=Path, required=True, help="the tasks it was explored for")
    parser.add_argument("--map", type=Path, help="the map (default: central Helsinki)")
    args = parser.parse_args(argv)
    if not args.graph.exists():
        parser.error(f"no graph store at {args.graph}")
    rows = asyncio.run(ablation(args.graph, load_tasks(args.tasks), args.map))
    for name, row in rows.items():
        print(f"{name}: accuracy {row['accuracy']} %, TL {row['TL']} m (ratio {row['TL_ratio']}), "
              f"goal off p50 {row['goal_off_m_p50']} m", flush=True)
    print(json.dumps({"ablation": rows}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
