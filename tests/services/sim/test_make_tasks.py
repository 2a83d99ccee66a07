import json

from services.sim.make_tasks import candidates_from_world, main
from shared.world import load_world


def test_candidates_cover_objects_and_named_buildings(campus_file):
    world = load_world(campus_file, seed=0, synthetic_density=0.0)
    candidates = candidates_from_world(world)
    kinds = {t.kind for t in candidates.targets}
    assert kinds == {"object", "building"}
    names = {t.label for t in candidates.targets if t.kind == "building"}
    assert {"Main Hall", "Library"} <= names
    hall = next(t for t in candidates.targets if t.label == "Main Hall")
    assert "Päätalo" in hall.aliases
    # a building's goal lies on the walking network, not inside the footprint
    assert world.walk_network.snap(*hall.xy)[1] < 1e-6
    bench = next(t for t in candidates.targets if t.category == "bench")
    assert bench.near is not None and bench.lat is not None
    assert candidates.starts


def test_the_command_writes_tasks_in_their_ranges(campus_file, tmp_path):
    out = tmp_path / "tasks.json"
    assert main(["--map", str(campus_file), "--out", str(out), "--per-range", "2"]) == 0
    data = json.loads(out.read_text())
    tasks = data["tasks"] if isinstance(data, dict) else data
    assert tasks and all({"id", "instruction", "target", "start", "range"} <= set(t) for t in tasks)
    nominal = {"small": 40, "medium": 85, "large": 140}
    for t in tasks:
        assert abs(t["shortest_path_m"] - nominal[t["range"]]) <= 0.25 * nominal[t["range"]] + 1e-6


def test_a_task_area_keeps_targets_and_starts_near_the_origin(campus_file):
    import math

    world = load_world(campus_file, seed=0, synthetic_density=0.0)
    everywhere = candidates_from_world(world)
    area = candidates_from_world(world, area_m=70.0)
    assert 0 < len(area.targets) < len(everywhere.targets)
    assert all(math.hypot(*t.xy) <= 70.0 for t in area.targets if t.kind == "building")
    assert all(math.hypot(*s.xy) <= 70.0 for s in area.starts) and area.starts


def test_no_description_fits_a_look_alike(campus_file):
    """What each family claims, checked here by plain geometry: "the bench" with no other bench
    about, "the bench by the Library" with no other within NEAR_M of it, "at the corner of A
    and B" with no other that near to where they meet. A thing no description singles out is
    no target."""
    import math

    from shapely.geometry import Point

    from services.sim.phrasing import CORNER_M, NEAR_M, SAME_PLACE_M
    from shared.world.knowledge import load_knowledge

    world = load_world(campus_file, seed=0, synthetic_density=10.0)
    knowledge = load_knowledge(campus_file, world.frame)
    objects = [o for o in world.objects if not o.indoor]
    targets = [t for t in candidates_from_world(world, knowledge=knowledge).targets if t.kind == "object"]
    assert targets and len(targets) < len(objects)  # the synthetic objects make look-alikes
    by_id = {o.id: o for o in objects}

    def others(o):
        return [p for p in objects if p.category == o.category and math.dist(p.position[:2], o.position[:2]) > SAME_PLACE_M]

    families = set()
    for t in targets:
        o = by_id[t.id]
        assert t.phrasings
        for phrasing in t.phrasings:
            families.add(phrasing.family)
            if phrasing.family == "plain":
                assert not others(o), (t.id, phrasing)
            if phrasing.family in ("landmark", "direction"):
                building = next(b for b in world.buildings if b.names.get("name:en", b.name) == t.near)
                assert building.footprint.distance(Point(*t.xy)) <= NEAR_M + 1e-6
                assert all(building.footprint.distance(Point(*p.position[:2])) > NEAR_M for p in others(o)), t.id
            if phrasing.family == "corner":
                a, b = phrasing.evidence.split("where ")[1].split(" meet")[0].split(" and ")
                labels = {street.id: street.label for street in knowledge.streets}
                meet = [Point(c.xy) for c in knowledge.intersections if sorted(labels[i] for i in c.streets) == sorted((a, b))]
                assert meet and min(m.distance(Point(*t.xy)) for m in meet) <= CORNER_M + 1e-6
                assert all(min(m.distance(Point(*p.position[:2])) for m in meet) > CORNER_M - 1e-6 for p in others(o))
    assert {"landmark", "direction", "question", "street"} <= families  # the campus has no two named streets that meet


def test_tasks_say_how_they_ask_and_why_it_fits_in_many_families(tmp_path):
    """Central Helsinki's task area, as the benchmark makes it: each task carries its family and
    its evidence, and at least eight families are drawn."""
    from collections import Counter

    out = tmp_path / "tasks.json"
    assert main(["--out", str(out), "--per-range", "25", "--area-m", "150", "--seed", "0"]) == 0
    tasks = json.loads(out.read_text())
    assert len(tasks) == 75 and all(t.get("family") and t.get("evidence") for t in tasks)
    families = Counter(t["family"] for t in tasks)
    assert len(families) >= 8, families
    assert max(families.values()) <= 0.35 * len(tasks), families  # no family stands for the rest
    # the same seed, the same file; another seed, other wordings
    again = tmp_path / "again.json"
    main(["--out", str(again), "--per-range", "25", "--area-m", "150", "--seed", "0"])
    assert again.read_bytes() == out.read_bytes()


def test_changed_world_tasks_are_only_for_what_appeared_that_day(campus_file, tmp_path):
    import pytest

    from services.sim.change import next_day

    out = tmp_path / "tasks.json"
    assert main(["--map", str(campus_file), "--out", str(out), "--per-range", "3", "--day", "1", "--new-only"]) == 0
    data = json.loads(out.read_text())
    tasks = data["tasks"] if isinstance(data, dict) else data
    _, change = next_day(load_world(campus_file, seed=0), 0, 1)
    assert all(t["target"]["id"] in set(change.added) for t in tasks)
    with pytest.raises(SystemExit):
        main(["--map", str(campus_file), "--out", str(out), "--new-only"])


def test_a_kind_the_crowd_parks_anywhere_is_a_target_only_by_a_building():
    from services.sim.make_tasks import ROAMING

    # the crowd's scooters and carts: "go to the scooter" could mean any of them
    assert {"scooter", "shopping_cart"} <= ROAMING
    from shared.world.knowledge import load_knowledge

    world = load_world(None, seed=0)  # its task area holds scooters a street or a corner would name
    knowledge = load_knowledge(None, world.frame)
    unanchored = {t.id for t in candidates_from_world(world, area_m=150.0, roaming=frozenset(), knowledge=knowledge).targets
                  if t.category in ROAMING and t.near is None}
    assert unanchored
    kept = candidates_from_world(world, area_m=150.0, knowledge=knowledge).targets
    assert not [t for t in kept if t.category in ROAMING and t.near is None]
    assert not unanchored & {t.id for t in kept}


def test_no_task_starts_the_robot_on_a_road(campus_file):
    """A start on a crossing can have a car on it as the robot is put there."""
    import shapely
    from shapely.geometry import Point

    from services.sim.make_tasks import ROAD_CLEARANCE_M

    world = load_world(campus_file, seed=0, synthetic_density=0.0)
    roads = shapely.union_all([shapely.LineString([world.road_network.node_xy(a), world.road_network.node_xy(b)])
                               for a, b in world.road_network.graph.edges()])
    walk = world.walk_network.largest_component()
    assert any(roads.distance(Point(walk.node_xy(n))) < ROAD_CLEARANCE_M for n in walk.graph.nodes)  # there are such
    starts = candidates_from_world(world).starts
    assert starts and all(roads.distance(Point(s.xy)) >= ROAD_CLEARANCE_M for s in starts)


def test_a_building_task_is_as_long_as_the_way_to_the_nearest_side_of_it(campus_file, tmp_path):
    from shapely.geometry import Point

    from services.sim.tasks import load_tasks

    world = load_world(campus_file, seed=0)
    walk = world.walk_network.largest_component()
    out = tmp_path / "tasks.json"
    assert main(["--map", str(campus_file), "--out", str(out), "--per-range", "4"]) == 0
    buildings = [t for t in load_tasks(out) if t.target.kind == "building"]
    assert buildings
    hall = next(t for t in candidates_from_world(world).targets if t.kind == "building")
    assert hall.outline and hall.footprint().equals(world.building(hall.label).footprint)
    for t in buildings:
        footprint = next(b.footprint for b in world.buildings if b.id == t.target.id)
        start = tuple(world.frame.xy_from_lonlat([[t.start.lon, t.start.lat]])[0])
        assert t.shortest_path_m == round(walk.path_length_to_area(start, footprint), 3)
        assert footprint.distance(Point(start)) >= 15.0  # not beside it from the start
        assert t.shortest_path_m <= walk.shortest_path(start, world.frame.xy_from_lonlat(
            [[t.target.lon, t.target.lat]])[0])[1] + 10.0


def test_no_task_starts_the_robot_in_or_against_a_building():
    """Central Helsinki's footpaths run along the railway station's walls and under platform
    roofs: no start is there."""
    import shapely
    from shapely.geometry import Point

    from services.sim.make_tasks import BUILDING_CLEARANCE_M

    world = load_world(None, seed=0, synthetic_density=0.0)
    walk = world.walk_network.largest_component()
    walls = shapely.STRtree([b.footprint for b in world.buildings])
    assert any(len(walls.query(Point(walk.node_xy(n)), predicate="dwithin", distance=0.5))
               for n in walk.graph.nodes)  # there are such nodes
    starts = candidates_from_world(world, area_m=150.0).starts
    assert starts and all(min(b.footprint.distance(Point(s.xy)) for b in world.buildings) >= BUILDING_CLEARANCE_M
                          for s in starts)
