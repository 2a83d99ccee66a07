import json
import math

import networkx as nx
import numpy as np
import pytest
import shapely
import yaml

from services.sim.tasks import (
    LABEL_PARAPHRASES,
    StartCandidate,
    TargetCandidate,
    Task,
    TaskCandidates,
    TaskFileError,
    direction_word,
    dump_tasks,
    generate_tasks,
    load_tasks,
    snap_start,
)

TASK = {
    "id": "q1",
    "instruction": "go to the bench near the main library",
    "target": {
        "lat": 60.1699,
        "lon": 24.9384,
        "name": "bench",
        "category": "bench",
        "colour": "green",
    },
    "start": {"lat": 60.1702, "lon": 24.9371, "yaw": 1.5},
    "range": "small",
    "author": "someone else's tool",
}


def test_load_json_list_ignores_unknown_fields(tmp_path):
    path = tmp_path / "tasks.json"
    second = dict(TASK, id=7, range="large", instruction="take me to the library")
    path.write_text(json.dumps([TASK, second]))
    tasks = load_tasks(path)
    assert [t.id for t in tasks] == ["q1", "7"]
    first = tasks[0]
    assert (
        first.target.lat == 60.1699
        and first.target.name == "bench"
        and first.target.category == "bench"
    )
    assert first.start.yaw == 1.5 and first.range == "small"
    assert not hasattr(first, "author") and "colour" not in first.target.model_dump()
    assert tasks[1].range == "large"


def test_load_yaml_mapping_form(tmp_path):
    path = tmp_path / "tasks.yaml"
    entry = {k: v for k, v in TASK.items() if k != "start"} | {
        "start": {"lat": 60.17, "lon": 24.93}
    }
    path.write_text(yaml.safe_dump({"tasks": [entry], "version": 3}))
    (task,) = load_tasks(path)
    assert task.id == "q1" and task.start.yaw == 0.0 and task.target.lon == 24.9384


def test_errors_name_the_task_and_the_field(tmp_path):
    path = tmp_path / "bad.json"
    ok = dict(TASK, id="fine")
    path.write_text(json.dumps([ok, {k: v for k, v in TASK.items() if k != "target"}]))
    with pytest.raises(TaskFileError, match=r"task 'q1' \(index 1\): target: Field required"):
        load_tasks(path)
    path.write_text(json.dumps([dict(TASK, range="huge")]))
    with pytest.raises(TaskFileError, match=r"task 'q1' \(index 0\): range:"):
        load_tasks(path)
    path.write_text(json.dumps([dict(TASK, target={"lat": 95.0, "lon": 24.9})]))
    with pytest.raises(TaskFileError, match=r"target\.lat"):
        load_tasks(path)
    path.write_text(json.dumps([TASK, TASK]))
    with pytest.raises(TaskFileError, match="duplicate id"):
        load_tasks(path)
    path.write_text("[{]")
    with pytest.raises(TaskFileError, match="not valid JSON"):
        load_tasks(path)
    with pytest.raises(TaskFileError, match="unknown task file type"):
        load_tasks(tmp_path / "tasks.txt")


def fake_enu(lat, lon):
    return ((lon - 24.9) * 1000.0, (lat - 60.1) * 1000.0)


def fake_latlon(x, y):
    return (60.1 + y / 1000.0, 24.9 + x / 1000.0)


def test_snap_start_calls_the_snapper_and_applies_it():
    task = Task.model_validate(TASK)
    calls = []

    def snap(x, y):
        calls.append((x, y))
        return (round(x), 0.0), math.hypot(x - round(x), y)

    placed = snap_start(task, snap, fake_enu)
    assert calls == [pytest.approx((37.1, 70.2))]
    assert placed.requested_start_xy == pytest.approx((37.1, 70.2))
    assert placed.start_xy == (37.0, 0.0)
    assert placed.start_snap_m == pytest.approx(math.hypot(0.1, 70.2))
    assert placed.target_xy == pytest.approx((38.4, 69.9))
    assert placed.start_yaw == 1.5
    with pytest.raises(TaskFileError, match="'q1'.*70.2 m from the walking network"):
        snap_start(task, snap, fake_enu, max_snap_m=50.0)


# --- generator on a 5 m grid -----------------------------------------------------------------

SPACING = 5.0
N = 31  # 150 m x 150 m


@pytest.fixture(scope="module")
def grid():
    g = nx.grid_2d_graph(N, N)
    nx.set_edge_attributes(g, SPACING, "length")
    return g


def _node(xy):
    return tuple(min(N - 1, max(0, round(c / SPACING))) for c in xy)


@pytest.fixture(scope="module")
def path_fn(grid):
    def shortest(a, b):
        return nx.shortest_path_length(grid, _node(a), _node(b), weight="length")

    return shortest


@pytest.fixture(scope="module")
def candidates():
    targets = [
        TargetCandidate(id="b1", label="Main Library", kind="building", xy=(75.0, 75.0)),
        TargetCandidate(id="b2", label="Physics Hall", kind="building", xy=(10.0, 140.0)),
        TargetCandidate(id="b3", label="Chemistry Hall", kind="building", xy=(140.0, 10.0)),
        TargetCandidate(
            id="o1",
            label="bench",
            kind="object",
            category="bench",
            xy=(77.5, 82.5),
            near="Main Library",
            near_xy=(75.0, 75.0),
        ),
        TargetCandidate(
            id="o2",
            label="trash can",
            kind="object",
            category="trash can",
            xy=(12.5, 132.5),
            near="Physics Hall",
        ),
        TargetCandidate(
            id="o3",
            label="post box",
            kind="object",
            category="post box",
            xy=(135.0, 15.0),
            near="Chemistry Hall",
            near_xy=(140.0, 10.0),
        ),
        TargetCandidate(
            id="o4", label="fire hydrant", kind="object", category="fire hydrant", xy=(20.0, 20.0)
        ),
    ]
    starts = [
        StartCandidate(xy=(i * SPACING, j * SPACING))
        for i in range(0, N, 2)
        for j in range(0, N, 2)
    ]
    return TaskCandidates(targets=targets, starts=starts)


def _generate(candidates, path_fn, seed):
    return generate_tasks(
        candidates, path_fn, rng_seed=seed, per_range=3, max_per_target=1, to_latlon=fake_latlon
    )


def test_generator_is_deterministic_and_buckets_by_range(candidates, path_fn, tmp_path):
    tasks = _generate(candidates, path_fn, 7)
    assert [t.id for t in tasks] == [
        f"{r}-{k:03d}" for r in ("small", "medium", "large") for k in (1, 2, 3)
    ]
    windows = {"small": (30.0, 50.0), "medium": (63.75, 106.25), "large": (105.0, 175.0)}
    by_target = {c.id: c for c in candidates.targets}
    for t in tasks:
        low, high = windows[t.range]
        assert low <= t.shortest_path_m <= high
        # the recorded l* is the network distance between the task's own start and target
        start_xy = fake_enu(t.start.lat, t.start.lon)
        assert path_fn(start_xy, by_target[t.target.id].xy) == pytest.approx(t.shortest_path_m)
        target = by_target[t.target.id]
        assert (t.target.lat, t.target.lon) == pytest.approx(fake_latlon(*target.xy))
        assert t.target.kind == target.kind
        assert -math.pi <= t.start.yaw <= math.pi
        if target.kind == "building":
            assert t.target.category == "building" and target.label in t.instruction
        else:
            names = {target.label, *LABEL_PARAPHRASES.get(target.label, ())}
            assert any(n in t.instruction for n in names)
            if target.near:
                assert target.near in t.instruction
    for r in windows:  # distinct targets within a range (max_per_target=1)
        ids = [t.target.id for t in tasks if t.range == r]
        assert len(ids) == len(set(ids)) == 3
    assert {t.target.kind for t in tasks} == {"object", "building"}

    again = _generate(candidates, path_fn, 7)
    assert [t.model_dump() for t in again] == [t.model_dump() for t in tasks]
    other = _generate(candidates, path_fn, 8)
    assert [t.model_dump() for t in other] != [t.model_dump() for t in tasks]

    for name in ("out.json", "out.yaml"):
        dump_tasks(tasks, tmp_path / name)
        assert load_tasks(tmp_path / name) == tasks


def test_no_task_starts_within_reach_of_its_target(candidates, path_fn):
    # a start 7 m from its target stands inside the success radius at once, however long the walk
    near = candidates.model_copy(update={"starts": tuple(candidates.starts) + tuple(
        StartCandidate(xy=(t.xy[0] + 7.0, t.xy[1])) for t in candidates.targets)})
    far_enough = generate_tasks(near, lambda a, b: 40.0, rng_seed=3, per_range=20, to_latlon=fake_latlon,
                                ranges={"small": 40.0})
    assert far_enough
    for t in far_enough:
        sx, sy = fake_enu(t.start.lat, t.start.lon)
        tx, ty = fake_enu(t.target.lat, t.target.lon)
        assert math.hypot(sx - tx, sy - ty) >= 15.0
    anything = generate_tasks(near, lambda a, b: 40.0, rng_seed=3, per_range=20, to_latlon=fake_latlon,
                              ranges={"small": 40.0}, min_start_m=0.0)
    assert any(math.hypot(*np.subtract(fake_enu(t.start.lat, t.start.lon), fake_enu(t.target.lat, t.target.lon))) < 15.0
               for t in anything)


def test_generator_comes_back_short_or_raises_when_a_range_cannot_be_filled(candidates, path_fn):
    ranges = {"small": 40.0, "large": 400.0}  # nothing on a 150 m grid is 300-500 m away
    tasks = generate_tasks(
        candidates,
        path_fn,
        1,
        per_range=2,
        ranges=ranges,
        to_latlon=fake_latlon,
        max_path_queries=30,
    )
    assert [t.range for t in tasks] == ["small", "small"]
    with pytest.raises(ValueError, match="range 'large': only 0 of 2"):
        generate_tasks(
            candidates,
            path_fn,
            1,
            per_range=2,
            ranges=ranges,
            to_latlon=fake_latlon,
            max_path_queries=30,
            strict=True,
        )


def test_direction_words():
    assert direction_word(1, 0) == "east"
    assert direction_word(0, 1) == "north"
    assert direction_word(-1, -1) == "south-west"
    assert direction_word(1, -0.1) == "east"


def test_a_building_is_reached_at_any_side_of_its_outline(path_fn):
    # a 60 m block; its door (xy) is on the south side; starts on a line to its north
    block = ((40.0, 40.0), (100.0, 40.0), (100.0, 100.0), (40.0, 100.0), (40.0, 40.0))
    museum = TargetCandidate(id="b", label="Museum", kind="building", xy=(70.0, 35.0), outline=(block,))
    starts = tuple(StartCandidate(xy=(70.0, 100.0 + d)) for d in (2.0, 10.0, 20.0, 30.0, 45.0))
    candidates = TaskCandidates(targets=(museum,), starts=starts)

    def round_the_block(a, b):  # to the door: round the block from the north
        return 60.0 + 2 * 30.0 + (a[1] - 100.0)

    def to_outline(a, footprint):
        return footprint.distance(shapely.Point(a))

    tasks = generate_tasks(candidates, round_the_block, 0, per_range=5, ranges={"small": 40.0}, tolerance=0.6,
                           max_per_target=5, to_latlon=fake_latlon, path_to_outline_fn=to_outline)
    # 2 m and 10 m from the back wall are inside the success radius at once, whatever the way
    # to the door; 20, 30 and 45 m are small tasks by their way to the wall, not 140 m ones
    assert sorted(t.shortest_path_m for t in tasks) == [20.0, 30.0, 45.0]
    # without the outline the same starts are 120-165 m ways to the door: none is small
    door_only = candidates.model_copy(update={"targets": (museum.model_copy(update={"outline": ()}),)})
    assert generate_tasks(door_only, round_the_block, 0, per_range=5, ranges={"small": 40.0}, tolerance=0.6,
                          max_per_target=5, to_latlon=fake_latlon) == []
    assert museum.footprint().area == pytest.approx(3600.0)
