"""The graph service's persistent store: the Embodied Graph and its recent deltas in one SQLite
file, so a restarted service carries on from exactly the graph it had.

Durability model. The service persists every `GraphDelta` with `GraphStore.commit` *before* it
publishes it, so "published" implies "on disk": no replica can ever have seen a delta the store
forgets, even when the service is SIGKILLed or the machine loses power the instant after. That
rests on three things:

* one SQLite transaction per delta: the node and edge changes, the delta itself (appended to the
  log), the new seq and the pruned log commit together or not at all, so the file always holds
  the graph at exactly one seq, never half a delta;
* `journal_mode=WAL` with `synchronous=FULL`: a commit appends to the write-ahead log and fsyncs
  it before `commit()` returns, so a returned commit survives a process kill and an OS crash
  (WAL also keeps a commit to one sequential write plus one fsync: cheap at one delta a second);
* the seq check inside the write transaction: a delta is only accepted as the next one
  (`seq == store.seq + 1`), so the stored graph is always the fold of a gapless run of deltas
  and equals what `shared.graph_replica.GraphReplica` builds from the same deltas.

On restart `load()` gives the graph (a `GraphSnapshot` at `store.seq`); `deltas_since(seq)` gives
a replica that fell behind the deltas it missed, while the log (the newest `keep_deltas`) still
reaches back that far. The log keeps each delta as its bus payload (`shared.codec.encode`), so
what is replayed is byte for byte what was published.

Layout (schema version in `PRAGMA user_version`):

    nodes(id TEXT PRIMARY KEY, kind TEXT, data TEXT, embedding BLOB)  -- data: node JSON without
                                                                       -- the embedding, which is
                                                                       -- raw little-endian float32
    edges(source, target, kind, weight, PRIMARY KEY(source, target, kind)), index on target
    deltas(seq INTEGER PRIMARY KEY, data BLOB)                         -- codec payloads
    meta(key PRIMARY KEY, value)                                       -- seq, stamp, frame

A file that is not a SQLite database, or one of another schema version, is refused with a
`StoreError` naming it: the store never guesses at (or overwrites) a file it did not write.
"""

from __future__ import annotations

import json
import sqlite3
import threading
from enum import Enum
from pathlib import Path
from types import TracebackType

import numpy as np
from pydantic import BaseModel

from shared.codec import CodecError, decode, encode
from shared.messages import GraphDelta, GraphEdge, GraphNode, GraphSnapshot

SCHEMA_VERSION = 1
_EMBEDDING_DTYPE = np.dtype("<f4")

_SCHEMA = """
CREATE TABLE nodes (
    id TEXT PRIMARY KEY,
    kind TEXT NOT NULL,
    data TEXT NOT NULL,
    embedding BLOB
);
CREATE TABLE edges (
    source TEXT NOT NULL,
    target TEXT NOT NULL,
    kind TEXT NOT NULL,
    weight REAL NOT NULL,
    PRIMARY KEY (source, target, kind)
);
CREATE INDEX edges_by_target ON edges (target);
CREATE TABLE deltas (
    seq INTEGER PRIMARY KEY,
    data BLOB NOT NULL
);
CREATE TABLE meta (
    key TEXT PRIMARY KEY,
    value
);
"""

_UPSERT_NODE = (
    "INSERT INTO nodes (id, kind, data, embedding) VALUES (?, ?, ?, ?) "
    "ON CONFLICT (id) DO UPDATE SET kind = excluded.kind, data = excluded.data, "
    "embedding = excluded.embedding"
)
_UPSERT_EDGE = (
    "INSERT INTO edges (source, target, kind, weight) VALUES (?, ?, ?, ?) "
    "ON CONFLICT (source, target, kind) DO UPDATE SET weight = excluded.weight"
)
_SET_META = "INSERT INTO meta (key, value) VALUES (?, ?) ON CONFLICT (key) DO UPDATE SET value = excluded.value"


class StoreError(RuntimeError):
    """The store cannot do what was asked: a delta out of sequence, a file it does not own,
    or a log that no longer reaches back far enough."""


def _json_default(value: object) -> object:
    """What `json` cannot write itself, written as `model_dump(mode="json")` writes it."""
    if isinstance(value, BaseModel):  # a nested model (the position)
        return value.__dict__
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"cannot store a {type(value).__name__} in a graph node")


# The JSON of node.model_dump(mode="json", exclude={"embedding"}), byte for byte (a test keeps it
# so), written from the node's own __dict__: pydantic's dump costs more than the JSON itself.
# `json` (not model_dump_json) so NaN and inf survive: Python's json round-trips them.
_to_json = json.JSONEncoder(separators=(",", ":"), default=_json_default).encode


def node_json(node: GraphNode) -> str:
    """A node's `data` column: its fields as JSON, without the embedding."""
    fields = dict(node.__dict__)
    del fields["embedding"]
    return _to_json(fields)


def _node_row(node: GraphNode) -> tuple[str, str, str, bytes | None]:
    embedding = None
    if node.embedding is not None:
        embedding = np.ascontiguousarray(node.embedding, dtype=_EMBEDDING_DTYPE).tobytes()
    return node.id, node.kind.value, node_json(node), embedding


def _node_from_row(data: str, embedding: bytes | None) -> GraphNode:
    fields = json.loads(data)
    if embedding is not None:  # a read-only view, like every array the codec returns
        fields["embedding"] = np.frombuffer(embedding, dtype=_EMBEDDING_DTYPE).astype(np.float32, copy=False)
    return GraphNode.model_validate(fields)


def _edge_row(edge: GraphEdge) -> tuple[str, str, str, float]:
    return edge.source, edge.target, edge.kind, edge.weight


class GraphStore:
    """The Embodied Graph on disk, at one seq, with the log of its newest `keep_deltas` deltas.

    Thread-safe (one lock around the connection), so the service may commit from a worker thread
    (`asyncio.to_thread`) while the event loop keeps running. One writer per file is assumed;
    a second one is caught by the seq check, not prevented."""

    def __init__(self, path: str | Path, *, keep_deltas: int = 100_000) -> None:
        if keep_deltas < 0:
            raise ValueError(f"keep_deltas must be >= 0, not {keep_deltas}")
        self.path = Path(path)
        self.keep_deltas = keep_deltas
        self._lock = threading.Lock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: no implicit transactions; every write below is an explicit
        # BEGIN IMMEDIATE ... COMMIT
        self._db: sqlite3.Connection | None = sqlite3.connect(
            self.path, isolation_level=None, check_same_thread=False
        )
        try:
            self._open()
        except BaseException:
            self._db.close()
            self._db = None
            raise

    # --- opening --------------------------------------------------------------------------
    def _foreign(self, what: str) -> StoreError:
        return StoreError(
            f"{self.path} is not a graph store of schema version {SCHEMA_VERSION} ({what}); "
            f"move it away (or delete it) to start an empty graph, or point the graph service "
            f"at another store path"
        )

    def _open(self) -> None:
        db = self._connection()
        try:
            # under the write lock, so two processes opening a new file do not both create it
            db.execute("BEGIN IMMEDIATE")
            version = db.execute("PRAGMA user_version").fetchone()[0]
            tables = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        except sqlite3.OperationalError as exc:  # locked past the timeout, read-only, no space
            self._rollback(db)
            raise StoreError(f"{self.path}: cannot open the graph store for writing: {exc}") from None
        except sqlite3.DatabaseError as exc:  # "file is not a database", a truncated header
            self._rollback(db)
            raise self._foreign(f"not a SQLite database: {exc}") from None
        try:
            created = version == 0 and not tables
            if created:  # a new (or empty) file; executescript would commit the transaction early
                for statement in _SCHEMA.split(";"):
                    if statement.strip():
                        db.execute(statement)
                db.executemany(_SET_META, [("seq", 0), ("stamp", 0.0), ("frame", "map")])
                db.execute(f"PRAGMA user_version = {SCHEMA_VERSION}")  # written with the schema
                db.execute("COMMIT")
            else:
                db.execute("ROLLBACK")
        except BaseException:
            self._rollback(db)
            raise
        if not created:
            if version == 0:
                raise self._foreign(f"a SQLite database of something else, with tables {sorted(tables)}")
            if version != SCHEMA_VERSION:
                raise self._foreign(f"it has schema version {version}")
            if not {"nodes", "edges", "deltas", "meta"} <= tables:
                raise self._foreign(f"tables missing, it has {sorted(tables)}")
        mode = db.execute("PRAGMA journal_mode = WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise StoreError(f"{self.path}: SQLite would not use WAL here (journal mode {mode!r})")
        db.execute("PRAGMA synchronous = FULL")  # a commit that returned is on disk
        self._seq = self._meta_seq()

    def _connection(self) -> sqlite3.Connection:
        if self._db is None:
            raise StoreError(f"the graph store {self.path} is closed")
        return self._db

    def _meta_seq(self) -> int:
        row = self._connection().execute("SELECT value FROM meta WHERE key = 'seq'").fetchone()
        if row is None or type(row[0]) is not int:
            raise self._foreign(f"no valid seq in its meta table: {row!r}")
        return row[0]

    # --- reading --------------------------------------------------------------------------
    @property
    def seq(self) -> int:
        """The seq of the last committed delta (or of the snapshot `replace` wrote); 0 when empty."""
        return self._seq

    def load(self) -> GraphSnapshot:
        """The whole graph at `self.seq`: nodes by id, edges by (source, target, kind)."""
        with self._lock:
            db = self._connection()
            db.execute("BEGIN")  # one read transaction: nodes, edges and meta of the same seq
            try:
                meta = dict(db.execute("SELECT key, value FROM meta"))
                rows = db.execute("SELECT id, data, embedding FROM nodes ORDER BY id").fetchall()
                edges = [
                    GraphEdge(source=s, target=t, kind=k, weight=w)
                    for s, t, k, w in db.execute(
                        "SELECT source, target, kind, weight FROM edges ORDER BY source, target, kind"
                    )
                ]
            finally:
                db.execute("COMMIT")
        nodes = []
        for node_id, data, embedding in rows:
            try:
                nodes.append(_node_from_row(data, embedding))
            except ValueError as exc:  # not JSON, or not a GraphNode (a ValidationError)
                raise StoreError(f"{self.path}: the stored node {node_id!r} is corrupt: {exc}") from None
        return GraphSnapshot(
            stamp=meta.get("stamp", 0.0), frame=meta.get("frame", "map"), seq=meta["seq"], nodes=nodes, edges=edges
        )

    def deltas_since(self, seq: int) -> list[GraphDelta]:
        """The deltas after `seq`, oldest first ([] when `seq` is at or past `self.seq`).

        StoreError when the log no longer holds all of them (pruned, or cleared by `replace`):
        the caller needs `load()` instead."""
        with self._lock:
            db = self._connection()
            db.execute("BEGIN")
            try:
                last = self._meta_seq()  # the file's, should another instance have written
                if seq >= last:
                    return []
                oldest = db.execute("SELECT MIN(seq) FROM deltas").fetchone()[0]
                reaches = (oldest - 1) if oldest is not None else last  # the log is gapless up to seq
                if seq < reaches:
                    raise StoreError(
                        f"{self.path}: the delta log reaches back to seq {reaches} only (it keeps the "
                        f"newest {self.keep_deltas}, and a replace() clears it), not to {seq}; "
                        f"take the whole graph (load(), a snapshot) instead"
                    )
                payloads = [row[0] for row in db.execute("SELECT data FROM deltas WHERE seq > ? ORDER BY seq", (seq,))]
            finally:
                db.execute("COMMIT")
        try:
            return [decode(payload, GraphDelta) for payload in payloads]
        except CodecError as exc:
            raise StoreError(f"{self.path}: a logged delta does not decode: {exc}") from None

    # --- writing --------------------------------------------------------------------------
    def commit(self, delta: GraphDelta) -> None:
        """Apply `delta` (seq must be `self.seq + 1`) and log it, in one durable transaction.

        The same semantics as `GraphReplica`: removed nodes, removed edges, upserted nodes,
        upserted edges, and then no edge touching a removed node is left (not even one the
        same delta upserts)."""
        if delta.seq != self._seq + 1:
            raise StoreError(
                f"{self.path}: delta seq {delta.seq} does not follow the store's seq {self._seq} "
                f"(expected {self._seq + 1}); nothing written"
            )
        # everything that can fail on the delta's content fails here, before the transaction
        payload = encode(delta)
        node_rows = [_node_row(node) for node in delta.upserted_nodes]
        edge_rows = [_edge_row(edge) for edge in delta.upserted_edges]
        gone = [(node_id,) for node_id in dict.fromkeys(delta.removed_nodes)]
        removed_edges = [tuple(key) for key in delta.removed_edges]
        with self._lock:
            db = self._connection()
            db.execute("BEGIN IMMEDIATE")
            try:
                stored = self._meta_seq()
                if stored != delta.seq - 1:  # another writer on the same file
                    raise StoreError(
                        f"{self.path}: the file is at seq {stored}, not {self._seq}: another writer "
                        f"(process or GraphStore) writes to it; nothing written"
                    )
                if gone:
                    db.executemany("DELETE FROM nodes WHERE id = ?", gone)
                if removed_edges:
                    db.executemany("DELETE FROM edges WHERE source = ? AND target = ? AND kind = ?", removed_edges)
                if node_rows:
                    db.executemany(_UPSERT_NODE, node_rows)
                if edge_rows:
                    db.executemany(_UPSERT_EDGE, edge_rows)
                if gone:  # after the upserts: an edge never outlives its ends
                    db.executemany("DELETE FROM edges WHERE source = ?", gone)
                    db.executemany("DELETE FROM edges WHERE target = ?", gone)
                db.execute("INSERT INTO deltas (seq, data) VALUES (?, ?)", (delta.seq, payload))
                db.executemany(_SET_META, [("seq", delta.seq), ("stamp", delta.stamp), ("frame", delta.frame)])
                db.execute("DELETE FROM deltas WHERE seq <= ?", (delta.seq - self.keep_deltas,))
                db.execute("COMMIT")
            except BaseException:
                self._rollback(db)
                raise
            self._seq = delta.seq

    def replace(self, snapshot: GraphSnapshot) -> None:
        """Overwrite the whole store with `snapshot` (seq = `snapshot.seq`); the log is cleared."""
        node_rows = [_node_row(node) for node in snapshot.nodes]
        edge_rows = [_edge_row(edge) for edge in snapshot.edges]
        with self._lock:
            db = self._connection()
            db.execute("BEGIN IMMEDIATE")
            try:
                for table in ("nodes", "edges", "deltas"):
                    db.execute(f"DELETE FROM {table}")
                db.executemany(_UPSERT_NODE, node_rows)
                db.executemany(_UPSERT_EDGE, edge_rows)
                db.executemany(
                    _SET_META, [("seq", snapshot.seq), ("stamp", snapshot.stamp), ("frame", snapshot.frame)]
                )
                db.execute("COMMIT")
            except BaseException:
                self._rollback(db)
                raise
            self._seq = snapshot.seq

    @staticmethod
    def _rollback(db: sqlite3.Connection) -> None:
        if db.in_transaction:
            db.execute("ROLLBACK")

    # --- closing --------------------------------------------------------------------------
    def close(self) -> None:
        """Close the file (idempotent). Every returned commit is already on disk."""
        with self._lock:
            if self._db is not None:
                self._db.close()
                self._db = None

    def __enter__(self) -> GraphStore:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._db is None else f"seq {self._seq}"
        return f"GraphStore({str(self.path)!r}, {state})"


__all__ = ["SCHEMA_VERSION", "GraphStore", "StoreError", "node_json"]
