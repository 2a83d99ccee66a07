"""The hierarchy: κ follows α, levels stack up to the buildings, and incremental updates give
the same clusters as clustering everything afresh."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from services.graph.hierarchy import (
    BUILDING_CHILD,
    CLUSTER_CHILD,
    Building,
    Hierarchy,
    HierarchyConfig,
    agglomerate,
)

# Orthogonal label embeddings: unrelated labels have cosine 0.
LABELS = ("bench", "street lamp", "trash can", "bus stop")
EMB = {label: np.eye(8, dtype=np.float32)[i] for i, label in enumerate(LABELS)}


def add(h: Hierarchy, object_id: str, x: float, y: float, label: str) -> None:
    h.set_object(object_id, x, y, EMB[label], label)


def partition(h: Hierarchy, level: int) -> set[frozenset[str]]:
    return {frozenset(h.descendants(c.id)) for c in h.clusters.values() if c.level == level}


def test_alpha_zero_clusters_by_place_alone() -> None:
    # Two spots 40 m apart, each with a bench, a lamp and a bin side by side.
    h = Hierarchy(HierarchyConfig(alpha=0.0, levels=1))
    for spot, x0 in (("a", 0.0), ("b", 40.0)):
        for k, label in enumerate(("bench", "street lamp", "trash can")):
            add(h, f"{spot}{k}", x0 + k, 5.0, label)
    h.update()
    assert partition(h, 1) == {frozenset({"a0", "a1", "a2"}), frozenset({"b0", "b1", "b2"})}


def test_alpha_one_clusters_by_meaning_alone() -> None:
    # Benches and lamps alternate along a 20 m row: by meaning they form two groups.
    h = Hierarchy(HierarchyConfig(alpha=1.0, levels=1))
    for k in range(10):
        add(h, f"o{k}", 2.0 * k + 1, 5.0, "bench" if k % 2 else "street lamp")
    h.update()
    assert partition(h, 1) == {frozenset(f"o{k}" for k in range(1, 10, 2)), frozenset(f"o{k}" for k in range(0, 10, 2))}


def test_agglomerate_keeps_far_items_apart_and_merges_alike_neighbours() -> None:
    xy = np.array([[0.0, 0.0], [1.0, 0.0], [100.0, 0.0]])
    emb = np.array([EMB["bench"], EMB["bench"], EMB["bench"]], float)
    groups = agglomerate(xy, emb, np.ones(3), alpha=0.3, theta=10.0, min_affinity=0.55, radius=30.0)
    assert groups == [[0, 1]]


def test_levels_stack_up_and_join_the_nearest_building() -> None:
    library = Building("building/1", "the library", shapely.box(60, 0, 90, 30), np.full(8, 1 / np.sqrt(8), np.float32))
    h = Hierarchy(HierarchyConfig(alpha=0.3, levels=2, building_radius_m=40.0), [library])
    # two benches groups 15 m apart, near the library
    for k in range(3):
        add(h, f"a{k}", 30.0 + k, 10.0, "bench")
        add(h, f"b{k}", 45.0 + k, 10.0, "bench")
    changes = h.update()
    level1 = partition(h, 1)
    assert level1 == {frozenset({"a0", "a1", "a2"}), frozenset({"b0", "b1", "b2"})}
    assert partition(h, 2) == {frozenset({"a0", "a1", "a2", "b0", "b1", "b2"})}
    (top,) = [c for c in h.clusters.values() if c.level == 2]
    assert h.attachment == {top.id: "building/1"}
    assert (library.id, top.id, BUILDING_CHILD) in changes.edges_added
    assert top.summary == "six benches by the library"
    assert {(top.id, c.id, CLUSTER_CHILD) for c in h.clusters.values() if c.level == 1} <= h.edges()


def test_a_lone_object_is_passed_up_and_can_join_a_cluster_higher_up() -> None:
    h = Hierarchy(HierarchyConfig(alpha=0.3, levels=2))
    for k in range(3):
        add(h, f"a{k}", 10.0 + k, 10.0, "bench")
    add(h, "lamp", 17.0, 10.0, "street lamp")  # too far for level 1, near enough for level 2
    h.update()
    (top,) = [c for c in h.clusters.values() if c.level == 2]
    assert "lamp" in top.children and set(h.descendants(top.id)) == {"a0", "a1", "a2", "lamp"}


def test_unchanged_regions_are_not_reclustered_and_ids_stay() -> None:
    h = Hierarchy(HierarchyConfig(levels=2, tile_m=50.0))
    for k in range(3):
        add(h, f"a{k}", 10.0 + k, 10.0, "bench")
        add(h, f"far{k}", 1010.0 + k, 10.0, "bench")
    h.update()
    ids = set(h.clusters)
    add(h, "a3", 13.0, 10.0, "bench")
    changes = h.update()
    assert changes.regions == 2  # the one level-1 region and its parent, not the far ones
    assert set(h.clusters) == ids  # the grown cluster kept its id
    assert not changes.removed and changes.edges_added >= {(h.clusters[c].id, "a3", CLUSTER_CHILD) for c in h.clusters
                                                           if "a3" in h.clusters[c].children}
    assert h.update().regions == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_incremental_updates_equal_clustering_afresh(seed: int) -> None:
    rng = np.random.default_rng(seed)
    config = HierarchyConfig(levels=3, tile_m=40.0)
    h = Hierarchy(config)
    live: dict[str, tuple[float, float, str]] = {}
    for step in range(30):
        for _ in range(15):
            r = rng.random()
            if r < 0.6 or not live:
                oid = f"o{step}_{rng.integers(1_000_000)}"
                live[oid] = (float(rng.uniform(0, 300)), float(rng.uniform(0, 300)), str(rng.choice(LABELS)))
            elif r < 0.8:
                oid = str(rng.choice(sorted(live)))
                x, y, label = live[oid]
                live[oid] = (x + float(rng.normal(0, 3)), y + float(rng.normal(0, 3)), label)
            else:
                oid = str(rng.choice(sorted(live)))
                del live[oid]
                h.remove_object(oid)
                continue
            add(h, oid, *live[oid])
        h.update()
    fresh = Hierarchy(config)
    for oid, (x, y, label) in live.items():
        add(fresh, oid, x, y, label)
    fresh.update()
    for level in (1, 2, 3):
        assert partition(h, level) == partition(fresh, level)
    assert len(h.edges()) == len(fresh.edges())
    # every object lies under at most one parent, every cluster's children exist
    parents = h.parents()
    for cluster in h.clusters.values():
        assert all(c in h.objects or c in h.clusters for c in cluster.children)
    assert len(parents) == sum(len(c.children) for c in h.clusters.values())
