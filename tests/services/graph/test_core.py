"""The Embodied Graph core: one delta per cycle with consecutive seqs; buildings, ego and object
nodes with their edges; movers kept out (corridor vs velocity); a restore that changes nothing."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from services.graph.config import GraphCoreConfig
from services.graph.core import EGO_EGO, SEEN_FROM, EmbodiedGraph, MapBuilding
from services.graph.hierarchy import BUILDING_CHILD, CLUSTER_CHILD
from shared.embedding import default_embedder
from shared.geodesy import EnuFrame
from shared.graph_replica import GraphReplica
from shared.messages import (
    Box3D,
    EgoState,
    MotionState,
    MoverTrack,
    MoverTracks,
    NodeKind,
    ObjectObservation,
    ObjectObservations,
    Pose,
    StampedBox,
    Vec3,
)

FRAME = EnuFrame(60.2050, 24.9610)
LIBRARY = MapBuilding("building/way/1", "Kaisa-talo", "library", ("Kaisa-talo", "Kaisa House"), shapely.box(20, 10, 50, 40))


def obs(label: str, x: float, y: float, track: int, size=(0.6, 0.6, 1.0)) -> ObjectObservation:
    box = Box3D(center=Vec3(x=x, y=y, z=size[2] / 2), size=Vec3(x=size[0], y=size[1], z=size[2]))
    return ObjectObservation(track_id=track, label=label, labels=[label], score=0.9, box=box,
                             position=Vec3(x=x, y=y, z=size[2] / 2), points=20)


def ego(t: float, x: float, y: float = 0.0) -> EgoState:
    return EgoState(stamp=t, pose=Pose(x=x, y=y), velocity=Vec3(x=1.0))


def make(**config) -> EmbodiedGraph:
    core = GraphCoreConfig(temporal_window=False, **config)
    return EmbodiedGraph(core, default_embedder(), FRAME, [LIBRARY])


def drive_past_benches(graph: EmbodiedGraph, replica: GraphReplica | None = None) -> list:
    """The robot drives east along y = 0 for 20 s; three benches and a bin stand at y = 5."""
    deltas = []
    for n in range(200):
        t = n * 0.1
        graph.on_ego(ego(t, 1.0 * t))
        graph.on_objects(ObjectObservations(stamp=t, observations=[
            obs("bench", 10.0, 5.0, 1), obs("park bench" if n % 2 else "bench", 12.0, 5.0, 2),
            obs("bench", 14.0, 5.0, 3), obs("trash can", 15.5, 5.0, 4)]))
        if n % 10 == 9:
            delta = graph.cycle(t)
            if delta is not None:
                deltas.append(delta)
                if replica is not None:
                    replica.apply(delta)
    return deltas


def test_cycles_give_consecutive_deltas_that_a_replica_follows():
    graph, replica = make(), GraphReplica()
    replica.load(graph.snapshot())  # seq 0, empty
    deltas = drive_past_benches(graph, replica)
    assert [d.seq for d in deltas] == list(range(1, len(deltas) + 1))
    assert replica.nodes == graph.nodes and replica.edges == graph.edges
    assert graph.cycle(20.0) is None  # nothing changed since: no delta


def test_the_graph_has_buildings_objects_ego_and_clusters_with_their_edges():
    graph = make()
    drive_past_benches(graph)
    kinds = {k: [n for n in graph.nodes.values() if n.kind == k] for k in NodeKind}
    (building,) = kinds[NodeKind.BUILDING]
    assert building.label == "Kaisa-talo" and building.level == graph.config.hierarchy.levels + 1
    assert len(building.attributes["footprint_lonlat"]) >= 8 and building.lat == pytest.approx(60.2050, abs=1e-3)
    assert sorted(n.label for n in kinds[NodeKind.OBJECT]) == ["bench", "bench", "bench", "trash can"]  # "park bench" merged into the bench at (12, 5)
    paraphrased = next(n for n in kinds[NodeKind.OBJECT] if abs(n.position.x - 12.0) < 0.1)
    assert set(paraphrased.attributes["labels"]) == {"bench", "park bench"} and paraphrased.observations == 200
    assert paraphrased.motion_state == MotionState.STATIC and paraphrased.lat is not None
    # the trajectory: a node every 2 m, chained
    egos = kinds[NodeKind.EGO]
    assert 8 <= len(egos) <= 11
    assert sum(1 for k in graph.edges if k[2] == EGO_EGO) == len(egos) - 1
    # every object links to the ego node it was seen nearest from
    seen = {k[0]: k[1] for k in graph.edges if k[2] == SEEN_FROM}
    assert set(seen) == {n.id for n in kinds[NodeKind.OBJECT]}
    nearest = graph.nodes[seen[paraphrased.id]]
    assert abs(nearest.position.x - 12.0) <= 2.0
    # the benches and the bin 1.5-2 m apart form a cluster, described from its members and the library
    clusters = kinds[NodeKind.CLUSTER]
    assert clusters
    top = max(clusters, key=lambda c: (c.level, c.observations))
    assert top.observations == 4 and "benches" in top.label and "Kaisa-talo" in top.label
    assert any(k[2] == CLUSTER_CHILD for k in graph.edges)
    assert any(k[2] == BUILDING_CHILD and k[0] == building.id for k in graph.edges)


def mover_step(graph: EmbodiedGraph, t: float, history: list[StampedBox], track_id: int, label: str, box: Box3D,
               speed: float, moving: bool) -> list[StampedBox]:
    """One sweep's track of a mover that stood still (quasi-static) until `moving`, then off
    east at `speed`; its last 20 boxes are its history. Returns the history so far."""
    history = (history + [StampedBox(stamp=t, box=box)])[-20:]
    graph.on_movers(MoverTracks(stamp=t, tracks=[MoverTrack(
        track_id=track_id, label=label, box=box, velocity=Vec3(x=speed if moving else 0.0), history=list(history),
        motion_state=MotionState.DYNAMIC if moving else MotionState.QUASI_STATIC)]))
    return history


def parked_then_leaving(graph: EmbodiedGraph) -> None:
    """A car stands at (10, 3) for 15 s while the camera sees it, then drives off east; the robot
    is parked at the origin, a bench stands at (6, 3)."""
    history: list[StampedBox] = []
    for n in range(300):
        t = n * 0.1
        graph.on_ego(ego(t, 0.0))
        x = 10.0 if t < 15.0 else 10.0 + 4.0 * (t - 15.0)
        box = Box3D(center=Vec3(x=x, y=3.0, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5))
        history = mover_step(graph, t, history, 7, "car", box, 4.0, moving=t >= 15.0)
        seen = [obs("bench", 6.0, 3.0, 1, (1.8, 0.6, 0.9))]
        if x < 25.0:
            seen.append(obs("car", x, 3.0, 2, (4.2, 1.8, 1.5)))
        graph.on_objects(ObjectObservations(stamp=t, observations=seen))
        if n % 10 == 9:
            graph.cycle(t)


def object_labels(graph: EmbodiedGraph) -> list[str]:
    return sorted(n.label for n in graph.nodes.values() if n.kind == NodeKind.OBJECT)


def test_the_corridor_filter_takes_the_parked_car_out_and_keeps_the_bench():
    graph = make(dynamic_filter="corridor")
    parked_then_leaving(graph)
    assert object_labels(graph) == ["bench"]
    assert graph.counts["objects_dynamic"] == 1 and graph.counts["observations_dynamic"] > 0


def test_a_parked_bicycle_a_cyclist_rides_past_stays_in_the_graph():
    # the bicycle has stood at (10, 3) since t = 0; at t = 10 a cyclist (a track the camera
    # names "bicycle") stops beside it for 4 s, then rides off east: the corridor of its stop
    # covers the parked bicycle, which is of its kind, but it was there first
    graph = make(dynamic_filter="corridor")
    history: list[StampedBox] = []
    for n in range(250):
        t = n * 0.1
        graph.on_ego(ego(t, 0.0))
        seen = [obs("bicycle", 10.0, 3.0, 1, (1.7, 0.6, 1.0))]
        if t >= 10.0:
            x = 10.5 if t < 14.0 else 10.5 + 3.0 * (t - 14.0)
            box = Box3D(center=Vec3(x=x, y=3.2, z=0.8), size=Vec3(x=1.8, y=0.7, z=1.7))
            history = mover_step(graph, t, history, 9, "bicycle", box, 3.0, moving=t >= 14.0)
        graph.on_objects(ObjectObservations(stamp=t, observations=seen))
        if n % 10 == 9:
            graph.cycle(t)
    assert object_labels(graph) == ["bicycle"]
    assert graph.counts["objects_kept_before_mover"] >= 1


def test_a_restored_object_was_there_before_any_mover_whatever_the_clock_says():
    """The bench run restores the explored graph and starts its clock at 0 again: a sign post
    first seen at t = 700 in the exploration is covered at t = 10 by a pedestrian's corridor.
    It was there first; with the stamps alone it would look 690 s newer than the mover."""
    mapped = make(dynamic_filter="corridor")
    for n in range(20):
        t = 700.0 + n * 0.1
        mapped.on_ego(ego(t, 0.0))
        mapped.on_objects(ObjectObservations(stamp=t, observations=[obs("sign post", 10.0, 3.0, 1, (0.3, 0.3, 2.5))]))
    mapped.cycle(702.0)
    graph = EmbodiedGraph.restore(mapped.snapshot(), mapped.config, default_embedder(), FRAME, [LIBRARY])
    history: list[StampedBox] = []
    for n in range(120):
        t = n * 0.1
        graph.on_ego(ego(t, 0.0))
        x = 10.2 if t < 6.0 else 10.2 + 1.4 * (t - 6.0)  # stands by the sign, then walks off
        box = Box3D(center=Vec3(x=x, y=3.1, z=0.85), size=Vec3(x=0.6, y=0.6, z=1.7))
        history = mover_step(graph, t, history, 3, "", box, 1.4, moving=t >= 6.0)
        if n % 10 == 9:
            graph.cycle(t)
    assert object_labels(graph) == ["sign post"]
    assert graph.counts["objects_kept_before_mover"] >= 1


def test_the_velocity_filter_keeps_the_car_it_saw_parked():
    graph = make(dynamic_filter="velocity")
    parked_then_leaving(graph)
    assert object_labels(graph) == ["bench", "car"]  # the known flaw of the baseline
    car = next(n for n in graph.nodes.values() if n.label == "car")
    assert car.position.x == pytest.approx(10.0, abs=0.5)


def test_restore_brings_back_the_same_graph_and_the_next_cycle_changes_nothing():
    graph = make()
    drive_past_benches(graph)
    snapshot = graph.snapshot()
    again = EmbodiedGraph.restore(snapshot, graph.config, default_embedder(), FRAME, [LIBRARY])
    assert again.seq == graph.seq and again.nodes == graph.nodes and again.edges == graph.edges
    assert again.cycle(20.0) is None
    assert set(again.hierarchy.clusters) == set(graph.hierarchy.clusters)
    # it goes on where it stopped: the same bench, the trail continued, the next seq
    again.on_ego(ego(30.0, 30.0))
    again.on_objects(ObjectObservations(stamp=30.0, observations=[obs("bench", 10.05, 5.0, 99)]))
    delta = again.cycle(30.0)
    assert delta.seq == graph.seq + 1
    ids = {n.id for n in delta.upserted_nodes}
    assert any(i.startswith("object/") for i in ids) and sum(1 for n in again.nodes.values() if n.kind == NodeKind.OBJECT) == 4
    new_ego = next(n for n in delta.upserted_nodes if n.kind == NodeKind.EGO)
    assert int(new_ego.id.split("/")[1]) == max(int(n.id.split("/")[1]) for n in graph.nodes.values() if n.kind == NodeKind.EGO) + 1


def test_a_graph_restored_with_another_alpha_is_clustered_by_it_at_its_first_cycle():
    from services.graph.hierarchy import HierarchyConfig

    def members(graph: EmbodiedGraph) -> list[list[str]]:
        kids: dict[str, list[str]] = {}
        for source, target, kind in graph.edges:
            if kind == CLUSTER_CHILD and target.startswith("object/"):
                kids.setdefault(source, []).append(graph.nodes[target].label)
        return sorted(sorted(k) for k in kids.values())

    spatial = make(hierarchy=HierarchyConfig(alpha=0.0))
    drive_past_benches(spatial)
    semantic = make(hierarchy=HierarchyConfig(alpha=1.0))
    drive_past_benches(semantic)
    assert members(spatial) != members(semantic)
    restored = EmbodiedGraph.restore(spatial.snapshot(), semantic.config, default_embedder(), FRAME, [LIBRARY])
    delta = restored.cycle(30.0)
    assert delta is not None and any(n.kind == NodeKind.CLUSTER for n in delta.upserted_nodes)
    assert members(restored) == members(semantic)


def test_a_removed_object_takes_its_edges_and_its_cluster_with_it():
    graph = make()
    drive_past_benches(graph)
    victims = [n.id for n in graph.nodes.values() if n.kind == NodeKind.OBJECT and n.position.x > 13.0]
    for node_id in victims:
        graph._remove_object(node_id, "objects_removed_by_test", 20.5, "a test")
    assert [(r.node_id, r.reason, r.stamp) for r in graph.removals] == [(v, "objects_removed_by_test", 20.5) for v in victims]
    delta = graph.cycle(21.0)
    assert set(victims) <= set(delta.removed_nodes)
    assert not any(k[0] in victims or k[1] in victims for k in graph.edges)
    for cluster in (n for n in graph.nodes.values() if n.kind == NodeKind.CLUSTER):
        assert cluster.observations == 2  # the two benches left
    np.testing.assert_equal(sorted(object_labels(graph)), ["bench", "bench"])


def test_a_language_model_summary_replaces_the_extractive_one_until_the_cluster_changes():
    graph = make()
    drive_past_benches(graph)
    assert graph.summary_requests  # every described cluster is offered to the model
    cluster_id, brief = next(iter(graph.summary_requests.items()))
    assert brief.label_counts and brief.building == "Kaisa-talo"
    assert not graph.set_summary(cluster_id, graph.hierarchy.clusters[cluster_id].summary, "embedded-extractive")
    assert graph.set_summary(cluster_id, "a row of benches by the library", "test-model")
    delta = graph.cycle(25.0)
    (node,) = [n for n in delta.upserted_nodes if n.id == cluster_id]
    assert node.label == "a row of benches by the library" and node.attributes["summary_source"] == "test-model"
    assert not graph.set_summary("cluster/999", "nothing", "test-model")


def test_node_counts_by_kind_follow_every_delta_and_a_restore():
    graph = make()
    drive_past_benches(graph)
    expected = {k.value: sum(1 for n in graph.nodes.values() if n.kind == k) for k in NodeKind}
    assert {k: n for k, n in graph.kind_counts.items() if n} == {k: n for k, n in expected.items() if n}
    again = EmbodiedGraph.restore(graph.snapshot(), graph.config, default_embedder(), FRAME, [LIBRARY])
    assert again.kind_counts == graph.kind_counts


def test_a_restore_refreshes_buildings_the_store_holds_otherwise():
    graph = make()
    drive_past_benches(graph)
    snapshot = graph.snapshot()
    for node in snapshot.nodes:
        if node.kind == NodeKind.BUILDING:
            node.label = "an old name"
    again = EmbodiedGraph.restore(snapshot, graph.config, default_embedder(), FRAME, [LIBRARY])
    delta = again.cycle(30.0)
    assert [n.label for n in delta.upserted_nodes if n.kind == NodeKind.BUILDING] == ["Kaisa-talo"]


def test_how_hard_an_object_is_to_see_is_stored_with_it_and_restored():
    """The temporal window's detection history rides in the node's attributes: a graph restored
    tomorrow still needs more misses to remove a bin its detector sees one frame in four."""
    from services.sim.sensors.camera import Camera
    from services.sim.sensors.lidar import default_T_base_lidar

    graph = EmbodiedGraph(GraphCoreConfig(), default_embedder(), FRAME, [])
    graph.on_camera_info(Camera().info(), default_T_base_lidar())
    for n in range(40):
        t = n * 0.1
        graph.on_ego(EgoState(stamp=t, pose=Pose()))
        graph.on_objects(ObjectObservations(stamp=t, observations=[obs("trash can", 8.0, 0.0, 1)] if n % 4 == 0 else []))
    graph.cycle(4.0)
    (bin_id,) = [k for k, n in graph.nodes.items() if n.kind == NodeKind.OBJECT]
    seen, missed = graph.window.history(bin_id)
    assert seen == 10 and missed == 27  # the 3 misses after the last sighting are still open
    attributes = graph.nodes[bin_id].attributes
    assert (attributes["seen_when_expected"], attributes["missed_when_expected"]) == (10, 27)
    again = EmbodiedGraph.restore(graph.snapshot(), graph.config, default_embedder(), FRAME, [])
    assert again.window.history(bin_id) == (10, 27)
    assert again.cycle(5.0) is None  # nothing changed by the restore


def test_an_object_off_the_ground_is_judged_by_its_own_box_not_grown_to_the_ground():
    """A security camera (0.3 m, 3 m up) and a bin, both 7 m ahead, each seen once: the bin the
    camera keeps missing goes; the security camera is too small to be expected from there (grown
    to the ground it would have been a 3 m pole in plain view, and removed)."""
    from services.sim.sensors.camera import Camera
    from services.sim.sensors.lidar import default_T_base_lidar

    graph = EmbodiedGraph(GraphCoreConfig(), default_embedder(), FRAME, [])
    graph.on_camera_info(Camera().info(), default_T_base_lidar())
    camera_box = Box3D(center=Vec3(x=7.0, y=-1.0, z=3.15), size=Vec3(x=0.3, y=0.3, z=0.3))
    camera = ObjectObservation(track_id=1, label="security camera", labels=["security camera"], score=0.9,
                               box=camera_box, position=camera_box.center, points=20)
    graph.on_ego(EgoState(stamp=0.0, pose=Pose()))
    graph.on_objects(ObjectObservations(stamp=0.0, observations=[camera, obs("trash can", 7.0, 1.0, 2)]))
    graph.cycle(0.0)
    ids = {n.label: k for k, n in graph.nodes.items() if n.kind == NodeKind.OBJECT}
    for n in range(1, 60):
        t = n * 0.1
        graph.on_ego(EgoState(stamp=t, pose=Pose()))
        graph.on_objects(ObjectObservations(stamp=t, observations=[]))
    graph.cycle(6.0)
    left = {n.label for n in graph.nodes.values() if n.kind == NodeKind.OBJECT}
    assert left == {"security camera"} and graph.counts["objects_unseen"] == 1
    assert ids["trash can"] not in graph.nodes
    centre, size = EmbodiedGraph._extent(graph.associator.nodes[ids["security camera"]], 0.0)
    np.testing.assert_allclose(centre, (7.0, -1.0, 3.15))
    np.testing.assert_allclose(size, (0.3, 0.3, 0.3))


def trolley_past_the_stroller(stroller_seen_after: bool) -> EmbodiedGraph:
    """The robot stands at the origin looking east; a stroller stands at (6, 0), seen every
    frame for 4 s. Then a shopping trolley (a track the camera names "trolley", a word near
    enough to "stroller" to be its kind) is pushed north past it: from t = 4 at (6, -4), over
    the stroller at about t = 7, on beyond. Its corridor covers the stroller, so from then on
    the stroller's detections there look like the trolley's."""
    from services.sim.sensors.camera import Camera
    from services.sim.sensors.lidar import default_T_base_lidar

    graph = EmbodiedGraph(GraphCoreConfig(), default_embedder(), FRAME, [])
    graph.on_camera_info(Camera().info(), default_T_base_lidar())
    history: list[StampedBox] = []
    for n in range(140):
        t = n * 0.1
        graph.on_ego(EgoState(stamp=t, pose=Pose()))
        if t >= 4.0:
            box = Box3D(center=Vec3(x=6.3, y=-4.0 + 1.3 * (t - 4.0), z=0.5), size=Vec3(x=0.9, y=0.6, z=1.0))
            history = (history + [StampedBox(stamp=t, box=box)])[-20:]
            graph.on_movers(MoverTracks(stamp=t, tracks=[MoverTrack(
                track_id=5, label="trolley", box=box, velocity=Vec3(y=1.3), history=list(history),
                motion_state=MotionState.DYNAMIC)]))
        seen = t < 4.0 or stroller_seen_after
        graph.on_objects(ObjectObservations(stamp=t, observations=[obs("stroller", 6.0, 0.0, 1, (0.9, 0.6, 1.0))] if seen else []))
        if n % 10 == 9:
            graph.cycle(t)
    return graph


def test_a_stroller_detected_inside_a_trolleys_corridor_is_not_missed_and_stays():
    graph = trolley_past_the_stroller(stroller_seen_after=True)
    assert graph.counts["observations_dynamic"] > 20  # its detections were the trolley's, to the filter
    assert graph.counts["objects_vouched"] == graph.counts["observations_dynamic"]
    assert object_labels(graph) == ["stroller"] and graph.counts["objects_unseen"] == 0
    # and when it is really gone (nothing detected there once the trolley has passed), it goes
    gone = trolley_past_the_stroller(stroller_seen_after=False)
    assert object_labels(gone) == [] and gone.counts["objects_unseen"] == 1
    assert [r.label for r in gone.removals] == ["stroller"]


def stroller_missed_then_seen_again(**config) -> EmbodiedGraph:
    """A stroller 6 m ahead is seen for 4 s (as "stroller" and "baby carriage"), missed for 2 s while in
    plain view, then seen again from t = 7 s."""
    from services.sim.sensors.camera import Camera
    from services.sim.sensors.lidar import default_T_base_lidar

    graph = EmbodiedGraph(GraphCoreConfig(**config), default_embedder(), FRAME, [])
    graph.on_camera_info(Camera().info(), default_T_base_lidar())
    for n in range(100):
        t = n * 0.1
        graph.on_ego(EgoState(stamp=t, pose=Pose()))
        seen = t < 4.0 or t >= 7.0
        label = "baby carriage" if n % 2 else "stroller"
        graph.on_objects(ObjectObservations(stamp=t, observations=[obs(label, 6.0, 0.0, 1, (0.9, 0.6, 1.0))] if seen else []))
        if n % 10 == 9:
            graph.cycle(t)
    return graph


def test_an_object_seen_again_where_the_window_removed_it_comes_back_as_it_was():
    graph = stroller_missed_then_seen_again()
    assert graph.counts["objects_unseen"] == 1 and graph.counts["objects_taken_back"] == 1
    (node,) = [n for n in graph.nodes.values() if n.kind == NodeKind.OBJECT]
    assert node.id == "object/1" and node.observations == 40 + 30  # its sightings before and after
    assert set(node.attributes["labels"]) == {"stroller", "baby carriage"}
    assert graph.window.history("object/1")[0] > 30  # its detection history came back with it
    assert [r.reason for r in graph.removals] == ["objects_unseen", "objects_taken_back"]
    # without the undo, the same sightings make a new node, its history lost
    again = stroller_missed_then_seen_again(undo_removal_s=0.0)
    (fresh,) = [n for n in again.nodes.values() if n.kind == NodeKind.OBJECT]
    assert fresh.id == "object/2" and fresh.observations == 30
