"""Shell of the graph service: ego, movers and objects in; graph deltas out; the snapshot
queryable; the graph on disk.

    python -m services.graph [--config FILE]

It waits for the map frame (`map/info`) and the LiDAR mount (`sensors/lidar/info`) unless the
configuration gives them, loads the offline map's buildings, and restores the graph from its
SQLite store (`graph.store`) if there is one. Inputs go to the pure core
(`core.EmbodiedGraph`) one at a time, on the event loop. Every `cycle_s` (of the service's
clock: simulated time in simulation) the core hands out one delta; it is committed to the
store **before** it is published, so whatever a replica has seen survives a crash of this
process, and the sequence numbers go on from the store's after a restart.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path
from typing import Any

from services.graph.config import GraphSettings
from services.graph.core import EmbodiedGraph, buildings_from_world, object_priors_from_world
from services.graph.store import GraphStore
from shared.embedding import default_embedder
from shared.graph_replica import snapshot_pages
from shared.llm import EmbeddedModel, LanguageModel
from shared.llm_chat import LLMClients
from shared.messages import (
    CameraInfo,
    EgoState,
    GraphDelta,
    GraphSnapshot,
    LLMSetting,
    MoverTracks,
    ObjectObservations,
)
from shared.service import ServiceContext, frame_and_mount, run
from shared.world import load_world
from shared.world.knowledge import load_knowledge

NAME = "graph"
QUEUE = 256


def store_path(settings: GraphSettings) -> Path:
    return settings.graph.store or Path("var") / settings.robot / "graph.sqlite"


async def main(ctx: ServiceContext) -> None:
    options = ctx.settings.graph
    keys, bus = ctx.keys, ctx.bus
    store = GraphStore(store_path(ctx.settings), keep_deltas=options.keep_deltas) if options.persist else None

    identity = await asyncio.to_thread(ctx.expect_map, options.map)  # checked against map/info from now on
    frame, T_base_lidar = await frame_and_mount(ctx, options.map_origin, options.lidar_mount)
    t = time.perf_counter()
    world = await asyncio.to_thread(load_world, options.map, origin=frame, synthetic_density=0)
    buildings = buildings_from_world(world)
    layer = options.core.map_layer
    knowledge = (await asyncio.to_thread(load_knowledge, options.map, frame)
                 if layer.streets or layer.places else None)
    priors = object_priors_from_world(world) if layer.object_priors else []
    embedder = default_embedder()
    if store is not None and store.seq > 0:
        snapshot = await asyncio.to_thread(store.load)
        core = await asyncio.to_thread(EmbodiedGraph.restore, snapshot, options.core, embedder, frame, buildings,
                                       knowledge, priors)
        ctx.log.info("restored %d nodes, %d edges at seq %d from %s", len(snapshot.nodes), len(snapshot.edges),
                     snapshot.seq, store.path)
    else:
        core = await asyncio.to_thread(EmbodiedGraph, options.core, embedder, frame, buildings, knowledge, priors)
    ctx.log.info("map %s: %d buildings, %s (ready in %.1f s)", identity.describe(), len(buildings),
                 {**(knowledge.counts() if knowledge is not None else {}), "object_priors": len(priors)},
                 time.perf_counter() - t)

    deltas = bus.publisher(keys.graph_deltas, GraphDelta)

    pages: dict[int, list[GraphSnapshot]] = {}  # seq → its pages, for the last few seqs

    async def answer_snapshot(request: Any) -> GraphSnapshot:
        """Page `page` of the graph at `seq` (default: page 0 of the graph now). The published
        graph: every delta in it is committed already."""
        try:
            page = int(request.parameters.get("page", 0))
            seq = int(request.parameters["seq"]) if "seq" in request.parameters else core.seq
        except ValueError:
            raise ValueError(f"bad snapshot parameters {request.parameters}: page and seq are integers") from None
        if seq not in pages:
            if seq != core.seq:
                raise LookupError(f"the snapshot at seq {seq} is gone (now {core.seq}): start again from page 0")
            pages[seq] = snapshot_pages(core.snapshot())
            for old in sorted(pages)[:-3]:
                del pages[old]
        if not 0 <= page < len(pages[seq]):
            raise LookupError(f"no page {page}: the snapshot at seq {seq} has {len(pages[seq])}")
        return pages[seq][page]

    bus.queryable(keys.graph_snapshot, answer_snapshot)

    camera: dict[str, Any] = {}

    def on_camera_info(info: CameraInfo) -> None:
        if camera.get("info") is None or camera["info"].K.tolist() != info.K.tolist() or camera["info"].width != info.width:
            core.on_camera_info(info, T_base_lidar)
        camera["info"] = info

    inputs = [
        (keys.ego_state, EgoState, core.on_ego),
        (keys.mover_tracks, MoverTracks, core.on_movers),
        (keys.object_observations, ObjectObservations, core.on_objects),
        (keys.camera_info, CameraInfo, on_camera_info),
    ]

    if not options.online_updates:
        # frozen: what perception sees (and what it misses, the temporal window's evidence) is ignored
        inputs = [entry for entry in inputs if entry[0] == keys.camera_info]
        ctx.log.info("online updates off: the graph stays as loaded")

    async def pump(key: str, kind: type, handler: Any) -> None:
        async for received in bus.subscribe(key, kind, queue_size=QUEUE):
            handler(received.message)

    for key, kind, handler in inputs:
        ctx.spawn(pump(key, kind, handler), f"pump {key}")

    embedded = EmbeddedModel(embedder)
    profiles = ctx.settings.llm
    models = LLMClients(profiles, embedded)
    current: dict[str, LanguageModel] = {"model": models.get()}
    ctx.health_extra["llm"] = profiles.get().name

    async def follow_llm_setting() -> None:
        """The language model retrieval was told to use (PUT /v1/llm) writes the summaries too:
        by the name of one of the profiles configured here (the same `llm:` section)."""
        async for received in bus.subscribe(keys.llm_setting, LLMSetting, queue_size=4):
            name = received.message.profile
            try:
                current["model"] = models.get(name)
            except KeyError as exc:
                ctx.log.warning("ignoring an LLM setting: %s", exc.args[0])
                core.counts["llm_settings_refused"] += 1
                continue
            ctx.health_extra["llm"] = profiles.get(name).name
            ctx.log.info("cluster summaries now by profile %s (%s)", name, profiles.get(name).name)

    ctx.spawn(follow_llm_setting(), "llm setting")

    async def describe() -> None:
        """Cluster summaries from the language model, one at a time, off the cycle: a chat
        model's answer lands in a later delta; the extractive summary stands meanwhile."""
        while True:
            if not core.summary_requests:
                await asyncio.sleep(0.2)
                continue
            cluster_id = next(iter(core.summary_requests))
            brief = core.summary_requests.pop(cluster_id)
            model = current["model"]
            try:
                text = await asyncio.wait_for(model.summarize_cluster(brief), timeout=30.0)
            except Exception as exc:  # a model that fails keeps the extractive summary
                core.counts["summaries_failed"] += 1
                ctx.log.warning("summary of %s by %s failed: %s", cluster_id, model.name, exc)
                continue
            if core.set_summary(cluster_id, text, model.name):
                core.counts["summaries_by_model"] += 1

    ctx.spawn(describe(), "describe clusters")
    ctx.mark_ready()

    try:
        while True:
            now = ctx.clock.now()
            t = time.perf_counter()
            delta = core.cycle(now)
            cycle_ms = (time.perf_counter() - t) * 1e3
            for gone in core.removals:
                ctx.log.info("%s %s (%s, at %.1f %.1f, %d observations) at %.1f s: %s, %s",
                             "took back" if gone.reason == "objects_taken_back" else "removed", gone.node_id,
                             gone.label, gone.x, gone.y, gone.observations, gone.stamp, gone.reason, gone.detail)
            core.removals.clear()
            if delta is not None:
                t = time.perf_counter()
                if store is not None:
                    store.commit(delta)  # on the loop: nothing may read the graph before it is on disk
                deltas.put(delta)
                ctx.health_extra["commit_ms"] = round((time.perf_counter() - t) * 1e3, 2)
            ctx.health_extra.update(health(core, cycle_ms))
            await ctx.clock.sleep(options.cycle_s)
    finally:
        await models.aclose()
        if store is not None:
            store.close()


def health(core: EmbodiedGraph, cycle_ms: float) -> dict[str, Any]:
    return {"seq": core.seq, "cycle_ms": round(cycle_ms, 2), "edges": len(core.edges),
            **{f"nodes_{k}": n for k, n in sorted(core.kind_counts.items())}, **dict(core.counts)}


if __name__ == "__main__":
    run(NAME, main, GraphSettings)
