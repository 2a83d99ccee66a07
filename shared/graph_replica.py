"""A local copy of the Embodied Graph, kept from the graph service's deltas (retrieval and the
planner read the graph through one of these).

Deltas carry consecutive sequence numbers. `GraphReplica` (pure) applies the next one, ignores
one it has already seen, and on a gap — a lost delta, or a replica that started late — stops
applying and waits for a snapshot; deltas that arrive meanwhile are held and the ones newer
than the snapshot applied after it, so nothing is applied twice or out of order.

`follow_graph(bus, keys, replica)` runs it on the bus: it subscribes to the deltas, asks the
snapshot queryable on start and after every gap, and retries a snapshot that did not come.

A big graph does not fit one payload, so a snapshot travels in pages (`snapshot_pages`): the
first answer says how many there are and at which seq, and `fetch_snapshot` asks for the rest
of that seq (`?seq=<seq>;page=<k>`); the graph service keeps the pages of its last few seqs,
and a seq gone meanwhile means asking again from the first page.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from enum import StrEnum
from typing import Any

from shared.messages import GraphDelta, GraphEdge, GraphNode, GraphSnapshot

log = logging.getLogger("causalnav.graph_replica")

EdgeKey = tuple[str, str, str]


class Applied(StrEnum):
    APPLIED = "applied"
    DUPLICATE = "duplicate"  # seen already (seq at or before the replica's)
    HELD = "held"  # after a gap, or before the first snapshot: kept until a snapshot comes


class GraphReplica:
    def __init__(self, max_held: int = 10_000) -> None:
        self.nodes: dict[str, GraphNode] = {}
        self.edges: dict[EdgeKey, GraphEdge] = {}
        self.seq: int | None = None  # the last delta applied (or the snapshot's)
        self.in_sync = False
        self.max_held = max_held
        self._held: dict[int, GraphDelta] = {}
        self.counts = {"applied": 0, "duplicate": 0, "gaps": 0, "snapshots": 0, "held_dropped": 0}

    # --- deltas ---------------------------------------------------------------------------
    def apply(self, delta: GraphDelta) -> Applied:
        if self.seq is not None and delta.seq <= self.seq:
            self.counts["duplicate"] += 1
            return Applied.DUPLICATE
        if not self.in_sync or delta.seq != self.seq + 1:
            if self.in_sync:  # the first gap since the last sync
                self.counts["gaps"] += 1
                self.in_sync = False
            self._hold(delta)
            return Applied.HELD
        self._apply(delta)
        return Applied.APPLIED

    def _apply(self, delta: GraphDelta) -> None:
        for node_id in delta.removed_nodes:
            self.nodes.pop(node_id, None)
        for key in delta.removed_edges:
            self.edges.pop(tuple(key), None)
        for node in delta.upserted_nodes:
            self.nodes[node.id] = node
        for edge in delta.upserted_edges:
            self.edges[(edge.source, edge.target, edge.kind)] = edge
        if delta.removed_nodes:  # an edge never outlives its ends
            gone = set(delta.removed_nodes)
            for key in [k for k in self.edges if k[0] in gone or k[1] in gone]:
                del self.edges[key]
        self.seq = delta.seq
        self.counts["applied"] += 1

    def _hold(self, delta: GraphDelta) -> None:
        self._held[delta.seq] = delta
        while len(self._held) > self.max_held:  # the snapshot will cover the oldest
            del self._held[min(self._held)]
            self.counts["held_dropped"] += 1

    # --- snapshots ------------------------------------------------------------------------
    def load(self, snapshot: GraphSnapshot) -> None:
        """Take the whole graph from a snapshot, then the held deltas that follow it."""
        self.nodes = {n.id: n for n in snapshot.nodes}
        self.edges = {(e.source, e.target, e.kind): e for e in snapshot.edges}
        self.seq = snapshot.seq
        self.in_sync = True
        self.counts["snapshots"] += 1
        held, self._held = self._held, {}
        for seq in sorted(s for s in held if s > snapshot.seq):
            if self.apply(held[seq]) is Applied.HELD:  # a gap among the held ones: keep the rest
                for later in (s for s in held if s > seq):
                    self._hold(held[later])
                break

    def snapshot(self) -> GraphSnapshot:
        """The replica as a snapshot (for export, or to compare with the graph service's)."""
        return GraphSnapshot(seq=self.seq or 0, nodes=list(self.nodes.values()), edges=list(self.edges.values()))


def snapshot_pages(snapshot: GraphSnapshot, nodes_per_page: int = 5_000, edges_per_page: int = 20_000) -> list[GraphSnapshot]:
    """The snapshot cut into pages of at most so many nodes and edges (a few MB each)."""
    pages = max(1, -(-len(snapshot.nodes) // nodes_per_page), -(-len(snapshot.edges) // edges_per_page))
    return [GraphSnapshot(stamp=snapshot.stamp, frame=snapshot.frame, seq=snapshot.seq, page=k, pages=pages,
                          nodes=snapshot.nodes[k * nodes_per_page:(k + 1) * nodes_per_page],
                          edges=snapshot.edges[k * edges_per_page:(k + 1) * edges_per_page]) for k in range(pages)]


def join_pages(pages: list[GraphSnapshot]) -> GraphSnapshot:
    pages = sorted(pages, key=lambda p: p.page)
    if not pages or {p.seq for p in pages} != {pages[0].seq} or [p.page for p in pages] != list(range(pages[0].pages)):
        raise ValueError("pages of different seqs, or some missing")
    return GraphSnapshot(stamp=pages[0].stamp, frame=pages[0].frame, seq=pages[0].seq,
                         nodes=[n for p in pages for n in p.nodes], edges=[e for p in pages for e in p.edges])


async def fetch_snapshot(bus: Any, snapshot_key: str, timeout: float = 2.0) -> GraphSnapshot | None:
    """The whole graph from the snapshot queryable (every page of one seq), or None when no
    answer came or the seq went away while paging (ask again)."""
    replies = [r.message for r in await bus.get(snapshot_key, GraphSnapshot, timeout=timeout) if r.message is not None]
    if not replies:
        return None
    first = max(replies, key=lambda s: s.seq)
    pages = [first]
    for k in range(1, first.pages):
        got = [r.message for r in await bus.get(f"{snapshot_key}?seq={first.seq};page={k}", GraphSnapshot, timeout=timeout)
               if r.message is not None and r.message.seq == first.seq and r.message.page == k]
        if not got:
            log.info("graph snapshot seq %d went away while paging: asking again", first.seq)
            return None
        pages.append(got[0])
    return join_pages(pages)


async def follow_graph(
    bus: Any,
    deltas_key: str,
    snapshot_key: str,
    replica: GraphReplica,
    on_change: Callable[[GraphReplica], Awaitable[None] | None] | None = None,
    retry_s: float = 1.0,
) -> None:
    """Keep `replica` in step with the graph service until cancelled."""
    deltas = bus.subscribe(deltas_key, GraphDelta, queue_size=1024)

    async def sync() -> None:
        while not replica.in_sync:
            snapshot = await fetch_snapshot(bus, snapshot_key, timeout=retry_s)
            if snapshot is not None:
                replica.load(snapshot)
                log.info("graph replica synced at seq %d: %d nodes", replica.seq, len(replica.nodes))
                return
            await asyncio.sleep(retry_s)

    syncing: asyncio.Task | None = asyncio.ensure_future(sync())
    try:
        async for received in deltas:
            result = replica.apply(received.message)
            if result is Applied.HELD and (syncing is None or syncing.done()):
                syncing = asyncio.ensure_future(sync())
            if result is Applied.APPLIED and on_change is not None:
                outcome = on_change(replica)
                if asyncio.iscoroutine(outcome):
                    await outcome
    finally:
        if syncing is not None:
            syncing.cancel()
        deltas.close()
