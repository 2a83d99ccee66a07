"""The graph store: what was committed comes back (across a reopen and a SIGKILL) exactly as
`GraphReplica` builds it from the same deltas; out-of-order deltas, pruned logs and foreign files
are refused with a StoreError."""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from services.graph.store import GraphStore, StoreError, node_json
from shared.codec import EncodeError, encode
from shared.graph_replica import GraphReplica
from shared.messages import (
    GraphDelta,
    GraphEdge,
    GraphNode,
    GraphSnapshot,
    MotionState,
    NodeKind,
    Vec3,
)

REPO = Path(__file__).resolve().parents[3]
DIM = 16


def embedding(k: int, dim: int = DIM) -> np.ndarray:
    vector = np.random.default_rng(k).standard_normal(dim).astype(np.float32)
    return vector / np.linalg.norm(vector)


def object_node(k: int, observations: int = 1) -> GraphNode:
    return GraphNode(
        id=f"obj/{k}",
        kind=NodeKind.OBJECT,
        label=["bench", "trash can", "bicycle"][k % 3],
        position=Vec3(x=0.1 * k, y=-0.3 * k, z=0.25),
        first_seen=float(k),
        last_seen=k + 0.5,
        observations=observations,
        motion_state=[MotionState.STATIC, MotionState.QUASI_STATIC][k % 2],
        embedding=embedding(k),
        attributes={"labels": ["bench", "seat"], "score": 0.1 * k, "parked": k % 2 == 0, "note": None},
    )


def ego_node(k: int) -> GraphNode:
    return GraphNode(
        id=f"ego/{k}", kind=NodeKind.EGO, position=Vec3(x=2.0 * k), lat=60.17 + 1e-5 * k, lon=24.94,
        first_seen=float(k), last_seen=float(k),
    )  # fmt: skip


def make_delta(seq: int) -> GraphDelta:
    """Delta `seq` of a deterministic history (the crash test's child builds the same ones).

    Each adds an ego node joined to the previous one and an object seen from it (edges both
    ways), re-observes the previous object, and now and then removes an old object (taking its
    edges, even one this same delta upserts), an edge, or the whole ego node of three steps ago."""
    k = seq
    nodes = [ego_node(k), object_node(k)]
    edges = [
        GraphEdge(source=f"ego/{k}", target=f"obj/{k}", kind="sees", weight=1.0 / k),
        GraphEdge(source=f"obj/{k}", target=f"ego/{k}", kind="near", weight=0.5),
    ]
    if k > 1:
        nodes.append(object_node(k - 1, observations=2))  # an upsert of an existing node
        edges.append(GraphEdge(source=f"ego/{k - 1}", target=f"ego/{k}", kind="trail", weight=2.0))
    removed_nodes: list[str] = []
    removed_edges: list[tuple[str, str, str]] = []
    if k % 5 == 0 and k > 3:
        removed_nodes.append(f"obj/{k - 3}")
        edges.append(GraphEdge(source=f"obj/{k - 3}", target=f"ego/{k}", kind="sees"))  # dies with it
    if k % 7 == 0:
        removed_edges.append((f"ego/{k - 1}", f"ego/{k}", "trail"))
    if k % 11 == 0:
        removed_nodes.append(f"ego/{k - 3}")  # takes the trail edges on both sides
    return GraphDelta(
        stamp=float(k), seq=seq, upserted_nodes=nodes, removed_nodes=removed_nodes,
        upserted_edges=edges, removed_edges=removed_edges,
    )  # fmt: skip


def replica_of(deltas: list[GraphDelta]) -> GraphReplica:
    replica = GraphReplica()
    replica.load(GraphSnapshot(seq=0))
    for delta in deltas:
        replica.apply(delta)
    assert replica.seq == (deltas[-1].seq if deltas else 0)
    return replica


def assert_nodes_equal(got: GraphNode, want: GraphNode) -> None:
    for name in GraphNode.model_fields:
        a, b = getattr(got, name), getattr(want, name)
        if name == "embedding":
            assert (a is None) == (b is None), got.id
            if a is not None:
                assert a.dtype == np.float32 and np.array_equal(a, b), got.id
        else:
            assert a == b, (got.id, name)
            assert type(a) is type(b), (got.id, name)


def assert_graph(snapshot: GraphSnapshot, nodes: dict[str, GraphNode], edges: dict) -> None:
    got_nodes = {n.id: n for n in snapshot.nodes}
    assert len(got_nodes) == len(snapshot.nodes)  # no id twice
    assert got_nodes.keys() == nodes.keys()
    for node_id, node in nodes.items():
        assert_nodes_equal(got_nodes[node_id], node)
    assert {(e.source, e.target, e.kind): e for e in snapshot.edges} == edges
    assert [n.id for n in snapshot.nodes] == sorted(got_nodes)  # deterministic order
    keys = [(e.source, e.target, e.kind) for e in snapshot.edges]
    assert keys == sorted(keys)


def assert_matches_replica(snapshot: GraphSnapshot, replica: GraphReplica) -> None:
    assert snapshot.seq == replica.seq
    assert_graph(snapshot, replica.nodes, replica.edges)


# --- round trip -----------------------------------------------------------------------------


def test_an_empty_store_is_at_seq_zero(tmp_path):
    with GraphStore(tmp_path / "deep" / "er" / "graph.db") as store:
        assert store.seq == 0
        snapshot = store.load()
        assert (snapshot.seq, snapshot.nodes, snapshot.edges) == (0, [], [])
        assert store.deltas_since(0) == []


def test_what_was_committed_comes_back_after_a_reopen(tmp_path):
    deltas = [make_delta(seq) for seq in range(1, 31)]
    path = tmp_path / "graph.db"
    with GraphStore(path) as store:
        for delta in deltas:
            store.commit(delta)
        assert store.seq == 30
    with GraphStore(path) as store:
        assert store.seq == 30
        snapshot = store.load()
    replica = replica_of(deltas)
    assert_matches_replica(snapshot, replica)
    assert snapshot.stamp == 30.0 and snapshot.frame == "map"
    # the history did what it says: removals happened, both kinds of node remain
    assert "obj/7" not in replica.nodes and "ego/19" not in replica.nodes
    assert {n.kind for n in snapshot.nodes} == {NodeKind.OBJECT, NodeKind.EGO}
    assert all(n.embedding is not None for n in snapshot.nodes if n.kind is NodeKind.OBJECT)
    assert all(n.embedding is None for n in snapshot.nodes if n.kind is NodeKind.EGO)


def test_odd_values_survive_exactly(tmp_path):
    odd = GraphNode(
        id="odd/ü ✓", kind=NodeKind.PLACE, label="Café \"x\"\n", level=-2,
        position=Vec3(x=1 / 3, y=-1e-300, z=1e300), lat=math.inf, lon=-0.0,
        observations=2**40, embedding=np.zeros(0, np.float32),
        attributes={"big": 2**62, "float_int": 1.0, "mixed": [1, 2.5, True, None, "s"], "empty": []},
    )  # fmt: skip
    with GraphStore(tmp_path / "graph.db") as store:
        store.commit(GraphDelta(seq=1, upserted_nodes=[odd]))
        (node,) = store.load().nodes
    assert_nodes_equal(node, odd)
    assert node.embedding is not None and node.embedding.shape == (0,)  # empty, not None
    assert math.copysign(1.0, node.lon) == -1.0


def test_nan_survives(tmp_path):
    with GraphStore(tmp_path / "graph.db") as store:
        store.commit(GraphDelta(seq=1, upserted_nodes=[GraphNode(id="a", kind="object", lat=math.nan)]))
        assert math.isnan(store.load().nodes[0].lat)


def test_the_node_json_is_what_pydantic_would_write():
    odd = GraphNode(
        id="ö", kind=NodeKind.STREET, lat=math.nan, lon=-math.inf, level=3, embedding=embedding(1),
        attributes={"a": [None, 1, 1.5, "x", False], "b": 2**62},
    )  # fmt: skip
    for node in [object_node(3), ego_node(4), odd, GraphNode(id="bare", kind="cluster")]:
        want = json.dumps(node.model_dump(mode="json", exclude={"embedding"}), separators=(",", ":"))
        assert node_json(node) == want


# --- the delta semantics --------------------------------------------------------------------


def test_a_removed_node_takes_its_edges_both_ways(tmp_path):
    nodes = [GraphNode(id=name, kind="object") for name in "abcd"]
    edges = [
        GraphEdge(source="a", target="b", kind="near"),
        GraphEdge(source="b", target="c", kind="near"),
        GraphEdge(source="c", target="b", kind="sees"),
        GraphEdge(source="c", target="d", kind="near"),
        GraphEdge(source="b", target="b", kind="self"),
    ]
    deltas = [
        GraphDelta(seq=1, upserted_nodes=nodes, upserted_edges=edges),
        # b goes, and an edge to it upserted in the same delta goes with it; a new one survives
        GraphDelta(
            seq=2, removed_nodes=["b"],
            upserted_edges=[GraphEdge(source="d", target="b", kind="near"), GraphEdge(source="d", target="a", kind="x")],
        ),  # fmt: skip
    ]
    with GraphStore(tmp_path / "graph.db") as store:
        for delta in deltas:
            store.commit(delta)
        snapshot = store.load()
    assert [n.id for n in snapshot.nodes] == ["a", "c", "d"]
    assert [(e.source, e.target, e.kind) for e in snapshot.edges] == [("c", "d", "near"), ("d", "a", "x")]
    assert_matches_replica(snapshot, replica_of(deltas))


def test_removing_and_upserting_a_node_in_one_delta_keeps_the_new_node_without_edges(tmp_path):
    deltas = [
        GraphDelta(
            seq=1, upserted_nodes=[GraphNode(id="a", kind="object"), GraphNode(id="b", kind="object")],
            upserted_edges=[GraphEdge(source="a", target="b", kind="near")],
        ),
        GraphDelta(
            seq=2, removed_nodes=["a"], upserted_nodes=[GraphNode(id="a", kind="ego", label="new")],
            upserted_edges=[GraphEdge(source="b", target="a", kind="near")],
        ),
    ]  # fmt: skip
    with GraphStore(tmp_path / "graph.db") as store:
        for delta in deltas:
            store.commit(delta)
        snapshot = store.load()
    assert {n.id: n.label for n in snapshot.nodes} == {"a": "new", "b": ""}
    assert snapshot.edges == []
    assert_matches_replica(snapshot, replica_of(deltas))


def test_an_upsert_replaces_the_node_and_its_embedding(tmp_path):
    with GraphStore(tmp_path / "graph.db") as store:
        store.commit(GraphDelta(seq=1, upserted_nodes=[object_node(1)]))
        store.commit(GraphDelta(seq=2, upserted_nodes=[object_node(1).model_copy(update={"embedding": None})]))
        store.commit(
            GraphDelta(seq=3, upserted_edges=[GraphEdge(source="obj/1", target="obj/1", kind="k", weight=3.0)])
        )
        store.commit(
            GraphDelta(seq=4, upserted_edges=[GraphEdge(source="obj/1", target="obj/1", kind="k", weight=4.0)])
        )
        snapshot = store.load()
    assert snapshot.nodes[0].embedding is None
    assert [e.weight for e in snapshot.edges] == [4.0]


# --- sequence -------------------------------------------------------------------------------


@pytest.mark.parametrize("bad_seq", [0, 1, 2, 4, 5, -1])
def test_a_delta_out_of_sequence_is_refused_and_writes_nothing(tmp_path, bad_seq):
    path = tmp_path / "graph.db"
    with GraphStore(path) as store:
        store.commit(make_delta(1))
        store.commit(make_delta(2))
        before = store.load()
        with pytest.raises(StoreError, match=f"delta seq {bad_seq} does not follow the store's seq 2"):
            store.commit(make_delta(bad_seq) if bad_seq > 0 else GraphDelta(seq=bad_seq))
        assert store.seq == 2
        assert [d.seq for d in store.deltas_since(0)] == [1, 2]
        store.commit(make_delta(3))  # the right one still goes in
    with GraphStore(path) as store:
        assert store.seq == 3
    with GraphStore(path) as store:
        assert_matches_replica(store.load(), replica_of([make_delta(s) for s in (1, 2, 3)]))
    assert_matches_replica(before, replica_of([make_delta(1), make_delta(2)]))


def test_a_delta_that_cannot_be_encoded_writes_nothing(tmp_path):
    with GraphStore(tmp_path / "graph.db") as store:
        store.commit(make_delta(1))
        bad = GraphDelta(seq=2, upserted_nodes=[GraphNode(id="x", kind="object", attributes={"n": 2**70})])
        with pytest.raises(EncodeError):
            store.commit(bad)
        assert store.seq == 1
        assert "x" not in {n.id for n in store.load().nodes}
        store.commit(make_delta(2))


def test_a_second_writer_on_the_same_file_is_caught(tmp_path):
    path = tmp_path / "graph.db"
    with GraphStore(path) as first, GraphStore(path) as second:
        first.commit(make_delta(1))
        with pytest.raises(StoreError, match="another writer"):
            second.commit(make_delta(1))
        assert [d.seq for d in second.deltas_since(0)] == [1]


# --- the log --------------------------------------------------------------------------------


def test_deltas_since_gives_the_tail_in_order_until_pruned(tmp_path):
    deltas = [make_delta(seq) for seq in range(1, 11)]
    with GraphStore(tmp_path / "graph.db", keep_deltas=4) as store:
        for delta in deltas[:4]:
            store.commit(delta)
        assert [encode(d) for d in store.deltas_since(0)] == [encode(d) for d in deltas[:4]]
        for delta in deltas[4:]:
            store.commit(delta)
        tail = store.deltas_since(6)
        assert [d.seq for d in tail] == [7, 8, 9, 10]
        assert [encode(d) for d in tail] == [encode(d) for d in deltas[6:]]  # byte for byte
        assert [d.seq for d in store.deltas_since(8)] == [9, 10]
        assert store.deltas_since(10) == []
        assert store.deltas_since(11) == []
        with pytest.raises(StoreError, match="reaches back to seq 6 only"):
            store.deltas_since(5)
        with pytest.raises(StoreError, match="load()"):
            store.deltas_since(0)


def test_a_store_keeping_no_deltas_still_knows_its_seq(tmp_path):
    with GraphStore(tmp_path / "graph.db", keep_deltas=0) as store:
        for seq in range(1, 4):
            store.commit(make_delta(seq))
        assert store.deltas_since(3) == []
        with pytest.raises(StoreError):
            store.deltas_since(2)


# --- replace --------------------------------------------------------------------------------


def test_replace_overwrites_everything_and_clears_the_log(tmp_path):
    path = tmp_path / "graph.db"
    other = replica_of([make_delta(seq) for seq in range(1, 21)])
    nodes = list(reversed(other.nodes.values()))  # order does not matter going in
    snapshot = GraphSnapshot(stamp=123.5, frame="map", seq=500, nodes=nodes, edges=list(other.edges.values()))
    with GraphStore(path) as store:
        for seq in range(1, 6):
            store.commit(make_delta(seq))
        store.commit(GraphDelta(seq=6, upserted_nodes=[GraphNode(id="only/here", kind="place")]))
        store.replace(snapshot)
        assert store.seq == 500
    with GraphStore(path) as store:
        assert store.seq == 500
        loaded = store.load()
        assert (loaded.seq, loaded.stamp, loaded.frame) == (500, 123.5, "map")
        assert_graph(loaded, other.nodes, other.edges)
        assert store.deltas_since(500) == []
        with pytest.raises(StoreError):
            store.deltas_since(499)
        with pytest.raises(StoreError, match="expected 501"):
            store.commit(make_delta(7))
        store.commit(GraphDelta(seq=501, removed_nodes=["obj/20"]))
        assert [d.seq for d in store.deltas_since(500)] == [501]
        assert "obj/20" not in {n.id for n in store.load().nodes}


def test_replace_with_an_empty_snapshot_empties_the_store(tmp_path):
    with GraphStore(tmp_path / "graph.db") as store:
        store.commit(make_delta(1))
        store.replace(GraphSnapshot(seq=0))
        loaded = store.load()
        assert (loaded.seq, loaded.nodes, loaded.edges) == (0, [], [])
        store.commit(make_delta(1))


# --- files ----------------------------------------------------------------------------------


def test_a_garbage_file_is_refused_and_left_alone(tmp_path):
    path = tmp_path / "graph.db"
    garbage = b"this is not a database, just some bytes\n" * 200
    path.write_bytes(garbage)
    with pytest.raises(StoreError) as error:
        GraphStore(path)
    assert str(path) in str(error.value) and "move it away" in str(error.value)
    assert path.read_bytes() == garbage


def test_a_foreign_sqlite_file_is_refused(tmp_path):
    path = tmp_path / "other.db"
    with sqlite3.connect(path) as db:
        db.execute("CREATE TABLE things (x)")
    with pytest.raises(StoreError, match="things"):
        GraphStore(path)


def test_a_store_of_another_schema_version_is_refused(tmp_path):
    path = tmp_path / "graph.db"
    GraphStore(path).close()
    db = sqlite3.connect(path)
    db.execute("PRAGMA user_version = 99")
    db.close()
    with pytest.raises(StoreError, match=r"schema version 99.*move it away") as error:
        GraphStore(path)
    assert str(path) in str(error.value)


def test_the_file_is_wal_and_synchronous_full(tmp_path):
    path = tmp_path / "graph.db"
    with GraphStore(path) as store:
        store.commit(make_delta(1))
        db = store._connection()
        assert db.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
        assert db.execute("PRAGMA synchronous").fetchone()[0] == 2  # FULL
        assert (tmp_path / "graph.db-wal").exists()


def test_processes_opening_a_new_file_at_once_all_get_the_same_store(tmp_path):
    path = tmp_path / "graph.db"
    code = "import sys; from services.graph.store import GraphStore; print(GraphStore(sys.argv[1]).seq)"
    children = [
        subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=REPO, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
        for _ in range(2)
    ]  # fmt: skip
    for child in children:
        out, err = child.communicate(timeout=30)
        assert (child.returncode, out.strip()) == (0, "0"), err


def test_a_corrupt_node_row_is_a_store_error(tmp_path):
    path = tmp_path / "graph.db"
    with GraphStore(path) as store:
        store.commit(make_delta(1))
    db = sqlite3.connect(path)
    with db:
        db.execute("UPDATE nodes SET data = '{\"id\": \"obj/1\"}' WHERE id = 'obj/1'")
    db.close()
    with GraphStore(path) as store, pytest.raises(StoreError, match="obj/1.*corrupt"):
        store.load()


def test_a_closed_store_says_so(tmp_path):
    store = GraphStore(tmp_path / "graph.db")
    store.close()
    store.close()
    with pytest.raises(StoreError, match="closed"):
        store.load()


def test_commits_from_another_thread(tmp_path):
    with GraphStore(tmp_path / "graph.db") as store:
        worker = threading.Thread(target=lambda: [store.commit(make_delta(s)) for s in (1, 2)])
        worker.start()
        worker.join()
        assert store.seq == 2 and len(store.load().nodes) == 4


# --- a big delta ------------------------------------------------------------------------------


def test_a_delta_of_2000_nodes_commits_whole(tmp_path):
    """A delta the size of a day's mapping commits as one (how fast: `bench.graph`'s
    `commit_ms`; a wall-clock bound here failed on a busy machine)."""
    with GraphStore(tmp_path / "graph.db") as store:
        nodes = [object_node(k).model_copy(update={"embedding": embedding(k, 512)}) for k in range(2000)]
        edges = [GraphEdge(source=f"obj/{k}", target=f"obj/{k + 1}", kind="near") for k in range(1999)]
        store.commit(make_delta(1))
        store.commit(GraphDelta(seq=2, upserted_nodes=nodes, upserted_edges=edges))
        loaded = store.load()
        assert store.seq == 2 and len(loaded.nodes) == 2001 and len(loaded.edges) >= 1999


# --- crash safety ---------------------------------------------------------------------------

_CHILD = """
import sys
from services.graph.store import GraphStore
from tests.services.graph.test_store import make_delta
store = GraphStore(sys.argv[1])
print("open", store.seq, flush=True)
seq = store.seq
while True:
    seq += 1
    store.commit(make_delta(seq))
    print(seq, flush=True)
"""


def commit_until_killed(path: Path, acknowledged: int, then_s: float = 0.0) -> int:
    """Run a child committing deltas, read `acknowledged` acks, SIGKILL it `then_s` later (it
    goes on committing meanwhile, so the kill can land inside a transaction); the last acked seq."""
    child = subprocess.Popen(
        [sys.executable, "-c", _CHILD, str(path)],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert child.stdout is not None
        first = child.stdout.readline()
        assert first.startswith("open"), first + child.stderr.read()
        acked = int(first.split()[1])
        for _ in range(acknowledged):
            line = child.stdout.readline()
            assert line, child.stderr.read()
            assert int(line) == acked + 1
            acked = int(line)
        time.sleep(then_s)
        os.kill(child.pid, signal.SIGKILL)  # while it is committing the next ones
        child.wait(10)
        assert child.returncode == -signal.SIGKILL
        return acked
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)


def test_no_acknowledged_delta_is_lost_to_sigkill(tmp_path):
    path = tmp_path / "graph.db"
    last_acked = 0
    for then_s in (0.013, 0.031):  # a store reopened after a kill takes more commits, and a kill
        acked = commit_until_killed(path, 20, then_s)
        assert acked >= last_acked + 20
        with GraphStore(path) as store:
            assert store.seq >= acked
            snapshot = store.load()
            logged = store.deltas_since(0)
        expected = [make_delta(seq) for seq in range(1, snapshot.seq + 1)]
        assert_matches_replica(snapshot, replica_of(expected))
        assert [encode(d) for d in logged] == [encode(d) for d in expected]
        last_acked = snapshot.seq
