"""Retrieval: accuracy and recall@3 of goals in words over the Embodied Graph, the paper's
ablation over α, β, γ, hierarchical against flat retrieval, and latency per query.

    python -m bench.retrieval [--seed 0] [--queries 150] [--quick]

**The graph.** Central Helsinki (the default map: 483 buildings, 81 of them named) and its
objects, seen by a perfect perception: every object of the world enters the graph core
(`services.graph.core.EmbodiedGraph`, no bus) three times under paraphrases of its label
(a post box as "mailbox", "letter box"...), 10 cm of noise; the hierarchy and the buildings as
the service builds them. Two sizes: 1k objects (a sample of the map's own) and 10k (the map's
and synthetic ones, `synthetic_density` 10.8 per 100 m of path).

**Queries**, each with its target and a judge (the paper's success: within 10 m):
* building: one of a named building's names ("Kansalliskirjasto"); right when the answer is
  that building or lies within 10 m of its footprint;
* object by building: a paraphrase of an object's label and the named building within 40 m
  of it ("the mailbox by Oodi"); right when the answer is an object of that category within
  10 m of one of that category within 40 m of the building;
* nearest: a paraphrase and the robot's position 20–60 m from the target ("a drinking water
  tap", the robot's position known); right when the answer is an object of that category within
  10 m of the instance nearest to the robot.
Accuracy is the top answer's, recall@3 any of the top three's.

**Spatial queries** (`bench.spatial_queries`, made from the map's geometry alone, each kept
only where its answer is unique): the object at the corner of two streets, on a street,
across the street from a building, near a building by its Finnish name; places by their
English and by their Finnish names; the stop for a line in a direction with the robot
somewhere in the area. `spatial_accuracy` (and by kind; every miss is printed) over the 1k
graph, which holds the map's streets, corners and places as the graph service builds it;
`map_priors_only` the same over a graph of the map's own small objects as priors and no
perception (an option of the graph, reported apart).

**Ablation**: α (the hierarchy's weight of meaning against place, rebuilt per value), β (of
nearness in the final ranking), γ (the softmax's sharpness), one at a time around the
defaults, at 1k. **Hierarchical vs flat** at 1k and 10k: model calls per query, the prompt
tokens a chat model would have been sent (candidate descriptions, 4 characters a token),
accuracy, and latency with the embedded scorer (p50, p95).

The last line of stdout is one JSON object.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely

from bench.spatial_queries import spatial_queries
from services.graph.config import GraphCoreConfig
from services.graph.core import EmbodiedGraph, buildings_from_world, object_priors_from_world
from services.graph.hierarchy import HierarchyConfig
from services.graph.map_layer import MapLayerConfig
from services.retrieval.core import GraphView, RetrievalConfig, Retriever
from shared.embedding import default_embedder
from shared.llm import Candidate, ClusterBrief, EmbeddedModel, LanguageModel, Scores
from shared.messages import (
    Box3D,
    EgoState,
    ObjectObservation,
    ObjectObservations,
    Pose,
    Vec3,
)
from shared.world import load_world
from shared.world.knowledge import load_knowledge
from shared.world.labels import CATEGORIES

TARGET_LATENCY_MS = 100.0
SUCCESS_M = 10.0


class Counting(LanguageModel):
    """The embedded scorer, counting what a chat model would have been sent."""

    def __init__(self, inner: EmbeddedModel) -> None:
        self.inner = inner
        self.name = inner.name
        self.is_llm = False
        self.calls = 0
        self.tokens = 0

    async def summarize_cluster(self, brief: ClusterBrief) -> str:
        return await self.inner.summarize_cluster(brief)

    async def score(self, query: str, candidates: Sequence[Candidate]) -> Scores:
        self.calls += 1
        # a chat model is sent one description a node; the other names and the places in a
        # building ("<id>\0...") are extra candidates of the embedded scorer's own
        self.tokens += (len(query) + sum(len(c.id) + len(c.text) + 24 for c in candidates if "\0" not in c.id)) // 4
        return await self.inner.score(query, candidates)


@dataclass
class Query:
    kind: str
    text: str
    category: str | None  # the objects that answer it, or None for a building
    target_xy: tuple[float, float]
    footprint: Any = None  # a building's
    location: tuple[float, float] | None = None
    targets: tuple[tuple[float, float], ...] = ()  # every instance that answers it (default: target_xy)


def build_graph(world, objects, alpha: float, seed: int, knowledge=None) -> EmbodiedGraph:
    rng = np.random.default_rng(seed)
    config = GraphCoreConfig(temporal_window=False, dynamic_filter="none", max_range_m=1e9,
                             hierarchy=HierarchyConfig(alpha=alpha))
    graph = EmbodiedGraph(config, default_embedder(), world.frame, buildings_from_world(world), knowledge)
    track = 0
    for rep in range(3):
        for start in range(0, len(objects), 50):
            batch = objects[start:start + 50]
            seen = []
            for obj in batch:
                names = CATEGORIES[obj.category].names if obj.category in CATEGORIES else (obj.label,)
                label = names[int(rng.integers(len(names)))]
                x, y = obj.position[0] + rng.normal(0, 0.1), obj.position[1] + rng.normal(0, 0.1)
                size = obj.size
                box = Box3D(center=Vec3(x=x, y=y, z=size[2] / 2), size=Vec3(x=size[0], y=size[1], z=size[2]))
                seen.append(ObjectObservation(track_id=track, label=label, labels=[label], score=0.9, box=box,
                                              position=Vec3(x=x, y=y, z=size[2] / 2), points=20))
                track += 1
            stamp = rep * 1000.0 + start / 50.0
            graph.on_ego(EgoState(stamp=stamp, pose=Pose(x=batch[0].position[0], y=batch[0].position[1])))
            graph.on_objects(ObjectObservations(stamp=stamp, observations=seen))
    graph.cycle(5000.0)
    return graph


def make_queries(world, objects, n: int, seed: int) -> list[Query]:
    rng = np.random.default_rng(seed + 1)
    named = [b for b in world.buildings if b.name]
    tree = shapely.STRtree([b.footprint for b in named])
    queries: list[Query] = []
    for b in rng.permutation(len(named))[: n // 3]:
        building = named[int(b)]
        names = sorted(set(building.names.values()))
        c = building.footprint.centroid
        queries.append(Query("building", names[int(rng.integers(len(names)))], None, (c.x, c.y), building.footprint))
    by_category: dict[str, list] = {}
    for obj in objects:
        if obj.category in CATEGORIES and not obj.indoor:
            by_category.setdefault(obj.category, []).append(obj)
    usable = [o for o in objects if o.category in CATEGORIES and not o.indoor]
    picked = 0
    for k in rng.permutation(len(usable)):
        if picked >= n // 3:
            break
        obj = usable[int(k)]
        point = shapely.Point(obj.position[0], obj.position[1])
        near = named[int(tree.nearest(point))]
        if near.footprint.distance(point) > 40.0:
            continue
        names = CATEGORIES[obj.category].names
        # "the mailbox by Oodi" is answered by any mailbox by Oodi
        by = tuple(o.position[:2] for o in by_category[obj.category]
                   if near.footprint.distance(shapely.Point(o.position[0], o.position[1])) <= 40.0)
        queries.append(Query("object_by_building", f"the {names[int(rng.integers(len(names)))]} by {near.name}",
                             obj.category, obj.position[:2], targets=by))
        picked += 1
    picked = 0
    for k in rng.permutation(len(usable)):
        if picked >= n - len(queries) or len(queries) >= n:
            break
        obj = usable[int(k)]
        angle, r = rng.uniform(0, 2 * math.pi), rng.uniform(20.0, 60.0)
        location = (obj.position[0] + r * math.cos(angle), obj.position[1] + r * math.sin(angle))
        same = by_category[obj.category]
        nearest = min(same, key=lambda o: math.hypot(o.position[0] - location[0], o.position[1] - location[1]))
        names = CATEGORIES[obj.category].names
        queries.append(Query("nearest", f"a {names[int(rng.integers(len(names)))]}", obj.category,
                             nearest.position[:2], location=location))
        picked += 1
    return queries


def right(view: GraphView, hit, query: Query) -> bool:
    if query.category is None:
        return shapely.Point(hit.x, hit.y).distance(query.footprint) <= SUCCESS_M
    if hit.kind != "object":
        return False
    names = {n.casefold() for n in CATEGORIES[query.category].names}
    labels = {str(label).casefold() for label in view.nodes[hit.node_id].attributes.get("labels") or [hit.label]}
    near = any(math.hypot(hit.x - x, hit.y - y) <= SUCCESS_M for x, y in (query.targets or (query.target_xy,)))
    return near and bool(names & labels)


async def evaluate(view: GraphView, queries: list[Query], config: RetrievalConfig, flat: bool = False) -> dict[str, Any]:
    retriever = Retriever(config)
    model = Counting(EmbeddedModel())
    top1, top3, latency, calls = [], [], [], []
    by_kind: dict[str, list[bool]] = {}
    for q in queries:
        before = model.calls
        t = time.perf_counter()
        run = retriever.flat if flat else retriever.query
        answer = await run(view, q.text, model, k=3, location=q.location)
        latency.append((time.perf_counter() - t) * 1e3)
        calls.append(model.calls - before)
        ok = [right(view, h, q) for h in answer.hits]
        top1.append(bool(ok and ok[0]))
        top3.append(any(ok))
        by_kind.setdefault(q.kind, []).append(top1[-1])
    return {"accuracy": round(float(np.mean(top1)), 3), "recall_at_3": round(float(np.mean(top3)), 3),
            "calls_per_query": round(float(np.mean(calls)), 2), "max_calls": int(max(calls)),
            "tokens_per_query": round(model.tokens / len(queries)),
            "latency_ms_p50": round(float(np.percentile(latency, 50)), 2),
            "latency_ms_p95": round(float(np.percentile(latency, 95)), 2),
            "accuracy_by_kind": {k: round(float(np.mean(v)), 3) for k, v in sorted(by_kind.items())}}


def right_spatial(view: GraphView, hit, query) -> bool:
    """Within 10 m of an answer, and (for an object) an object of its category; a place
    query is also answered by the building the place is in."""
    near = any(math.hypot(hit.x - x, hit.y - y) <= SUCCESS_M for x, y in query.targets)
    if query.category is None:
        if hit.kind == "building" and not near:
            outline = view.nodes[hit.node_id]
            return any(math.hypot(outline.position.x - x, outline.position.y - y) <= view.extent_m(hit.node_id)
                       for x, y in query.targets)
        return near
    if hit.kind != "object":
        return False
    names = {n.casefold() for n in CATEGORIES[query.category].names}
    labels = {str(label).casefold() for label in view.nodes[hit.node_id].attributes.get("labels") or [hit.label]}
    return near and bool(names & labels)


async def evaluate_spatial(view: GraphView, queries: list, config: RetrievalConfig) -> dict[str, Any]:
    retriever = Retriever(config)
    model = EmbeddedModel()
    by_kind: dict[str, list[bool]] = {}
    misses = []
    for q in queries:
        answer = await retriever.query(view, q.text, model, k=3, location=q.location)
        ok = bool(answer.hits) and right_spatial(view, answer.hits[0], q)
        by_kind.setdefault(q.kind, []).append(ok)
        if not ok:
            got = answer.hits[0] if answer.hits else None
            off = min(math.hypot(got.x - x, got.y - y) for x, y in q.targets) if got else None
            misses.append(f"{q.text!r} -> {got.label if got else 'nothing'}"
                          + (f", {off:.0f} m off" if off is not None else "") + f" ({answer.summary or '; '.join(answer.reasons)})")
    flat = [v for vs in by_kind.values() for v in vs]
    return {"accuracy": round(float(np.mean(flat)), 3) if flat else None,
            "by_kind": {k: round(float(np.mean(v)), 3) for k, v in sorted(by_kind.items())},
            "counts": {k: len(v) for k, v in sorted(by_kind.items())}, "misses": misses}


def depth(view: GraphView) -> int:
    def down(node_id: str) -> int:
        kids = view.children.get(node_id, [])
        return 1 + max((down(k) for k in kids), default=0)
    return max((down(r) for r in view.roots), default=0)


async def run(args: argparse.Namespace) -> dict[str, Any]:
    t = time.perf_counter()
    small_world = load_world(seed=args.seed, synthetic_density=0.5)
    rng = np.random.default_rng(args.seed)
    small = [small_world.objects[int(i)] for i in sorted(rng.permutation(len(small_world.objects))[:1000])]
    print(f"world: {len(small_world.buildings)} buildings; 1k objects sampled from {len(small_world.objects)} "
          f"({time.perf_counter() - t:.1f} s)", flush=True)
    knowledge = load_knowledge(None, small_world.frame)
    print(f"map knowledge: {knowledge.counts()}", flush=True)
    queries = make_queries(small_world, small, args.queries, args.seed)
    print(f"{len(queries)} queries: " + ", ".join(f"{k} {sum(q.kind == k for q in queries)}"
                                                  for k in ("building", "object_by_building", "nearest")), flush=True)
    defaults = RetrievalConfig()
    results: dict[str, Any] = {}

    print("ablation at 1k (one parameter at a time around the defaults)", flush=True)
    ablation: dict[str, dict[str, Any]] = {}
    views: dict[float, GraphView] = {}
    for alpha in (0.0, 0.3, 0.7, 1.0):
        graph = build_graph(small_world, small, alpha, args.seed, knowledge)
        views[alpha] = GraphView(graph.nodes, graph.edges)
        r = await evaluate(views[alpha], queries, defaults)
        ablation[f"alpha={alpha}"] = r
        print(f"  α={alpha}: accuracy {r['accuracy']}, recall@3 {r['recall_at_3']} {r['accuracy_by_kind']} "
              f"(hierarchy depth {depth(views[alpha])})", flush=True)
    view = views[0.3]
    for beta in (0.0, 0.3, 0.6, 0.9):
        r = await evaluate(view, queries, defaults.model_copy(update={"beta": beta}))
        ablation[f"beta={beta}"] = r
        print(f"  β={beta}: accuracy {r['accuracy']}, recall@3 {r['recall_at_3']} {r['accuracy_by_kind']}", flush=True)
    for gamma in (1.0, 10.0, 30.0):
        r = await evaluate(view, queries, defaults.model_copy(update={"gamma": gamma}))
        ablation[f"gamma={gamma}"] = r
        print(f"  γ={gamma}: accuracy {r['accuracy']}, recall@3 {r['recall_at_3']}, {r['calls_per_query']} calls", flush=True)
    results["ablation"] = {k: {"accuracy": v["accuracy"], "recall_at_3": v["recall_at_3"]} for k, v in ablation.items()}

    spatial = spatial_queries(small_world, knowledge, small, args.seed, per_kind=4 if args.quick else 8)
    print(f"spatial queries at 1k: {len(spatial)} (" + ", ".join(
        f"{k} {sum(q.kind == k for q in spatial)}" for k in dict.fromkeys(q.kind for q in spatial)) + ")", flush=True)
    s = await evaluate_spatial(view, spatial, defaults)
    print(f"  spatial accuracy {s['accuracy']} {s['by_kind']}", flush=True)
    for miss in s["misses"]:
        print(f"    missed {miss}", flush=True)
    results.update(spatial_accuracy=s["accuracy"], spatial_accuracy_by_kind=s["by_kind"], spatial_queries=s["counts"])
    # the map's own small objects as priors, and no perception: what the map alone answers
    # (an option of the graph, never the default; its objects are the map's, not the synthetic ones)
    priors = object_priors_from_world(small_world)
    prior_graph = EmbodiedGraph(GraphCoreConfig(temporal_window=False, map_layer=MapLayerConfig(object_priors=True)),
                                default_embedder(), small_world.frame, buildings_from_world(small_world), knowledge, priors)
    prior_graph.cycle(0.0)
    p = await evaluate_spatial(GraphView(prior_graph.nodes, prior_graph.edges), spatial, defaults)
    print(f"  with map priors only ({len(priors)} objects, no perception): spatial accuracy {p['accuracy']} "
          f"{p['by_kind']}", flush=True)
    results["map_priors_only"] = {"objects": len(priors), "spatial_accuracy": p["accuracy"],
                                  "spatial_accuracy_by_kind": p["by_kind"]}

    print("hierarchical vs flat", flush=True)
    hier_1k = ablation["alpha=0.3"]
    flat_1k = await evaluate(view, queries, defaults, flat=True)
    sizes = {"1k": (hier_1k, flat_1k, depth(view))}
    if not args.quick:
        t = time.perf_counter()
        big_world = load_world(seed=args.seed, synthetic_density=10.8)
        big = list(big_world.objects[:10_000])
        graph = build_graph(big_world, big, 0.3, args.seed, knowledge)
        big_view = GraphView(graph.nodes, graph.edges)
        print(f"  10k: {len(big)} objects, {len(big_view.nodes)} nodes built in {time.perf_counter() - t:.0f} s", flush=True)
        big_queries = make_queries(big_world, big, args.queries, args.seed)
        await evaluate(big_view, big_queries[:5], defaults)  # warm the embedding cache, as a running service is
        sizes["10k"] = (await evaluate(big_view, big_queries, defaults), await evaluate(big_view, big_queries, defaults, flat=True),
                        depth(big_view))
    for size, (hier, flat, d) in sizes.items():
        print(f"  {size}: hierarchical {hier['calls_per_query']} calls (max {hier['max_calls']}, depth + 1 = {d + 1}), "
              f"~{hier['tokens_per_query']} prompt tokens, accuracy {hier['accuracy']}, latency p50 "
              f"{hier['latency_ms_p50']} / p95 {hier['latency_ms_p95']} ms; flat {flat['calls_per_query']} call, "
              f"~{flat['tokens_per_query']} tokens, accuracy {flat['accuracy']}, p95 {flat['latency_ms_p95']} ms", flush=True)
        results[f"hier_{size}"] = {k: hier[k] for k in ("accuracy", "recall_at_3", "calls_per_query", "max_calls",
                                                         "tokens_per_query", "latency_ms_p95")} | {"depth": d}
        results[f"flat_{size}"] = {k: flat[k] for k in ("accuracy", "recall_at_3", "tokens_per_query", "latency_ms_p95")}
    main_size = "10k" if "10k" in sizes else "1k"
    hier, flat, d = sizes[main_size]
    results.update({
        "accuracy": hier_1k["accuracy"], "recall_at_3": hier_1k["recall_at_3"],
        f"latency_ms_p95_{main_size}": hier["latency_ms_p95"],
        "latency_pass": hier["latency_ms_p95"] <= TARGET_LATENCY_MS,
        "llm_calls_per_query_hier": hier["calls_per_query"], "llm_calls_per_query_flat": flat["calls_per_query"],
        "calls_within_depth_plus_1": hier["max_calls"] <= d + 1,
        "prompt_tokens_per_query_hier": hier["tokens_per_query"], "prompt_tokens_per_query_flat": flat["tokens_per_query"],
        "scorer": EmbeddedModel.name,
    })
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.retrieval", description=__doc__.split("\n\n")[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--queries", type=int, default=150)
    parser.add_argument("--quick", action="store_true", help="1k only, 45 queries: a smoke run")
    args = parser.parse_args(argv)
    if args.quick:
        args.queries = 45
    print(json.dumps(asyncio.run(run(args))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
