"""The graph replica: deltas in order, duplicates ignored, a gap healed by a snapshot, and the
same over a real bus with a snapshot queryable."""

from __future__ import annotations

import asyncio

import pytest

from shared.graph_replica import (
    Applied,
    GraphReplica,
    fetch_snapshot,
    follow_graph,
    join_pages,
    snapshot_pages,
)
from shared.messages import GraphDelta, GraphEdge, GraphNode, GraphSnapshot, NodeKind


def node(i: int, label: str = "bench") -> GraphNode:
    return GraphNode(id=f"obj/{i}", kind=NodeKind.OBJECT, label=label)


class Graph:
    """A stand-in for the graph service's state: the authority the replica follows."""

    def __init__(self) -> None:
        self.replica = GraphReplica()
        self.replica.load(GraphSnapshot(seq=0))
        self.seq = 0

    def change(self, **delta) -> GraphDelta:
        self.seq += 1
        d = GraphDelta(seq=self.seq, **delta)
        assert self.replica.apply(d) is Applied.APPLIED
        return d


def test_deltas_apply_in_order_and_duplicates_are_ignored():
    graph, replica = Graph(), GraphReplica()
    replica.load(GraphSnapshot(seq=0))
    d1 = graph.change(upserted_nodes=[node(1), node(2)])
    d2 = graph.change(upserted_edges=[GraphEdge(source="obj/1", target="obj/2", kind="near")])
    d3 = graph.change(removed_nodes=["obj/2"])
    assert [replica.apply(d) for d in (d1, d2, d1, d3)] == [Applied.APPLIED, Applied.APPLIED, Applied.DUPLICATE, Applied.APPLIED]
    assert set(replica.nodes) == {"obj/1"} and replica.edges == {}  # the edge went with its end
    assert replica.seq == 3 and replica.counts["duplicate"] == 1


def test_a_dropped_delta_holds_the_rest_until_a_snapshot_then_applies_what_is_newer():
    graph, replica = Graph(), GraphReplica()
    replica.load(GraphSnapshot(seq=0))
    deltas = [graph.change(upserted_nodes=[node(i)]) for i in range(1, 7)]
    replica.apply(deltas[0])
    # delta 2 is lost; 3 and 4 arrive: held, not applied out of order
    assert replica.apply(deltas[2]) is Applied.HELD and replica.apply(deltas[3]) is Applied.HELD
    assert not replica.in_sync and set(replica.nodes) == {"obj/1"} and replica.counts["gaps"] == 1
    snapshot_at_3 = GraphSnapshot(seq=3, nodes=[node(1), node(2), node(3)])
    replica.load(snapshot_at_3)  # 4 (held) follows the snapshot
    assert replica.in_sync and replica.seq == 4 and set(replica.nodes) == {f"obj/{i}" for i in range(1, 5)}
    for d in deltas[4:]:
        assert replica.apply(d) is Applied.APPLIED
    assert replica.snapshot().model_dump() == graph.replica.snapshot().model_dump()


def test_a_replica_that_starts_late_waits_for_its_first_snapshot():
    replica = GraphReplica()
    assert replica.apply(GraphDelta(seq=41, upserted_nodes=[node(1)])) is Applied.HELD
    replica.load(GraphSnapshot(seq=40, nodes=[node(0)]))
    assert replica.seq == 41 and set(replica.nodes) == {"obj/0", "obj/1"}


async def test_over_the_bus_a_lost_delta_is_healed_from_the_snapshot_queryable(make_bus):
    publisher_bus, replica_bus = await make_bus(), await make_bus()
    graph = Graph()
    deltas_key, snapshot_key = "causalnav/replica_test/graph/deltas", "causalnav/replica_test/graph/snapshot"

    async def answer(_request):
        return graph.replica.snapshot()

    publisher_bus.queryable(snapshot_key, answer)
    pub = publisher_bus.publisher(deltas_key, GraphDelta)
    replica = GraphReplica()
    follower = asyncio.ensure_future(follow_graph(replica_bus, deltas_key, snapshot_key, replica, retry_s=0.2))
    try:
        for _ in range(100):  # the first snapshot
            if replica.in_sync:
                break
            await asyncio.sleep(0.05)
        assert replica.in_sync and replica.seq == 0
        assert await pub.wait_for_subscribers(5)
        pub.put(graph.change(upserted_nodes=[node(1)]))
        graph.change(upserted_nodes=[node(2)])  # never published: lost
        pub.put(graph.change(upserted_nodes=[node(3)]))
        for _ in range(100):
            if replica.seq == graph.seq and replica.in_sync:
                break
            await asyncio.sleep(0.05)
        assert replica.counts["gaps"] == 1 and replica.counts["snapshots"] == 2
        assert replica.snapshot().model_dump() == graph.replica.snapshot().model_dump()
    finally:
        follower.cancel()
        await asyncio.gather(follower, return_exceptions=True)


def test_a_big_snapshot_is_cut_into_pages_and_joined_back():
    snapshot = GraphSnapshot(seq=9, nodes=[node(i) for i in range(12)],
                             edges=[GraphEdge(source=f"obj/{i}", target=f"obj/{i + 1}", kind="near") for i in range(11)])
    pages = snapshot_pages(snapshot, nodes_per_page=5, edges_per_page=4)
    assert [(p.page, p.pages, len(p.nodes), len(p.edges)) for p in pages] == [(0, 3, 5, 4), (1, 3, 5, 4), (2, 3, 2, 3)]
    assert join_pages(pages[::-1]).model_dump() == GraphSnapshot(seq=9, nodes=snapshot.nodes, edges=snapshot.edges).model_dump()
    with pytest.raises(ValueError):
        join_pages(pages[:2])  # one missing
    assert len(snapshot_pages(GraphSnapshot(seq=0))) == 1  # an empty graph is one page


async def test_over_the_bus_a_paged_snapshot_is_fetched_whole_and_a_vanished_seq_asked_again(make_bus):
    server, client = await make_bus(), await make_bus()
    key = "causalnav/paging_test/graph/snapshot"
    state = {"seq": 4, "asked": [], "moving": False}

    async def answer(request):
        state["asked"].append(dict(request.parameters))
        seq = int(request.parameters.get("seq", state["seq"]))
        if seq != state["seq"]:
            raise LookupError("gone")
        reply = snapshot_pages(GraphSnapshot(seq=seq, nodes=[node(i) for i in range(7)]), nodes_per_page=3)[
            int(request.parameters.get("page", 0))]
        if state["moving"]:  # the graph moves on after every answer
            state["seq"] += 1
        return reply

    server.queryable(key, answer)
    got = None
    for _ in range(50):  # until the hub routes queries to the new queryable
        if (got := await fetch_snapshot(client, key, timeout=0.5)) is not None:
            break
    assert got is not None and got.seq == 4 and [n.id for n in got.nodes] == [f"obj/{i}" for i in range(7)]
    assert state["asked"][-3:] == [{}, {"seq": "4", "page": "1"}, {"seq": "4", "page": "2"}]

    state["moving"], state["asked"] = True, []
    assert await fetch_snapshot(client, key) is None  # page 1 of a seq that is gone: ask again
    assert state["asked"] == [{}, {"seq": "4", "page": "1"}]
