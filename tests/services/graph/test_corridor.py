"""The corridor filter against the velocity filter: a car that stops and then leaves, a bench,
and people walking by."""

from __future__ import annotations

import math

from services.graph.corridor import CorridorConfig, CorridorFilter, VelocityFilter, inside
from shared.messages import Box3D, MotionState, MoverTrack, MoverTracks, StampedBox, Vec3

DT = 0.1
CAR = Vec3(x=4.2, y=1.8, z=1.5)
BENCH = Vec3(x=1.6, y=0.5, z=0.8)


def box(x: float, y: float, size: Vec3, yaw: float = 0.0) -> Box3D:
    return Box3D(center=Vec3(x=x, y=y, z=size.z / 2), size=size, yaw=yaw)


class Scene:
    """A tracker's output over time: each track's current box, velocity and last 20 boxes."""

    def __init__(self) -> None:
        self.history: dict[int, list[StampedBox]] = {}

    def message(self, t: float, states: dict[int, tuple[float, float, float, Vec3]]) -> MoverTracks:
        tracks = []
        for track_id, (x, y, vx, size) in states.items():
            b = box(x, y, size)
            h = self.history.setdefault(track_id, [])
            h.append(StampedBox(stamp=t, box=b))
            del h[:-20]
            tracks.append(MoverTrack(track_id=track_id, box=b, velocity=Vec3(x=vx), history=list(h),
                                     motion_state=MotionState.DYNAMIC if vx else MotionState.STATIC))
        return MoverTracks(stamp=t, tracks=tracks)


def run(filters) -> dict[str, list[bool]]:
    """A car parked at (10, 0) for 20 s drives off east at 5 m/s; a bench stands at (0, 5)
    throughout. Returns, per moment, whether each filter excludes the parked car's spot and
    the bench's."""
    scene = Scene()
    seen = {"car spot while parked": [], "car spot after it left": [], "bench": []}
    for n in range(400):
        t = n * DT
        car_x = 10.0 if t < 20.0 else 10.0 + 5.0 * (t - 20.0)
        message = scene.message(t, {1: (car_x, 0.0, 5.0 if t >= 20.0 else 0.0, CAR), 2: (0.0, 5.0, 0.0, BENCH)})
        for f in filters:
            f.update(message)
        phase = "car spot while parked" if t < 20.0 else "car spot after it left"
        seen[phase].append([f.excludes(10.0, 0.0) for f in filters])
        seen["bench"].append([f.excludes(0.0, 5.0) for f in filters])
    return seen


def test_the_corridor_filter_removes_a_stopped_then_leaving_car_and_keeps_the_bench():
    corridor, velocity = CorridorFilter(), VelocityFilter()
    seen = run([corridor, velocity])
    after = seen["car spot after it left"][30:]  # a few steps to pass the displacement test
    assert all(c for c, _ in after), "the corridor filter kept the left car's node"
    assert not any(v for _, v in after), "the velocity filter should keep it (its known flaw)"
    assert not any(c or v for c, v in seen["bench"])
    assert not any(c for c, _ in seen["car spot while parked"])  # nothing moved yet: it looked parked
    assert corridor.corridors[1].dynamic and not corridor.corridors[2].dynamic


def test_slow_jitter_of_a_static_box_is_not_motion():
    corridor = CorridorFilter(CorridorConfig(k_steps=5, displacement_m=1.0))
    scene = Scene()
    for n in range(100):  # ±0.2 m of centroid noise
        jitter = 0.2 * math.sin(1.7 * n)
        corridor.update(scene.message(n * DT, {7: (3.0 + jitter, -2.0 - jitter, 0.0, BENCH)}))
    assert not corridor.corridors[7].dynamic and not corridor.excludes(3.0, -2.0)


def test_corridors_of_tracks_long_gone_are_forgotten():
    corridor = CorridorFilter(CorridorConfig(memory_s=5.0))
    scene = Scene()
    for n in range(30):
        corridor.update(scene.message(n * DT, {1: (n * 0.5, 0.0, 5.0, CAR)}))
    assert corridor.excludes(5.0, 0.0)
    corridor.update(scene.message(20.0, {2: (0.0, 5.0, 0.0, BENCH)}))
    assert 1 not in corridor.corridors and not corridor.excludes(5.0, 0.0)


def test_inside_respects_yaw_and_margin():
    b = box(0.0, 0.0, CAR, yaw=math.pi / 2)  # long side along y
    assert inside(b, 0.0, 2.0) and not inside(b, 2.0, 0.0)
    assert inside(b, 1.1, 0.0, margin_m=0.3) and not inside(b, 1.3, 0.0, margin_m=0.3)


def test_a_named_pedestrian_corridor_keeps_the_bench_it_passed_but_not_a_person_node():
    def same_kind(node_labels, track_names) -> bool:
        return bool(set(node_labels) & {"person", "pedestrian"}) and "person" in track_names

    corridor = CorridorFilter(same_kind=same_kind)
    scene = Scene()
    for n in range(60):  # a person walks east along y = 0, right past a bench at (3, 0)
        message = scene.message(n * DT, {5: (n * 0.15, 0.0, 1.5, Vec3(x=0.6, y=0.6, z=1.75))})
        message.tracks[0].label = "person"
        corridor.update(message)
    assert corridor.corridors[5].dynamic
    assert corridor.excludes(3.0, 0.0, ["person"]) and corridor.excluding(3.0, 0.0) == [5]
    assert not corridor.excludes(3.0, 0.0, ["bench"])
    assert not corridor.excludes(3.0, 2.0, ["person"])  # beside the corridor, not in it


def test_trimmed_and_forgotten_boxes_leave_the_index():
    corridor = CorridorFilter(CorridorConfig(max_boxes=20, memory_s=5.0))
    scene = Scene()
    for n in range(100):
        corridor.update(scene.message(n * DT, {1: (n * 0.5, 0.0, 5.0, CAR)}))
    assert not corridor.excludes(5.0, 0.0) and corridor.excludes(48.0, 0.0)  # only the newest 20 boxes
    assert len(corridor._boxes) == 20
    corridor.update(scene.message(30.0, {}))
    assert not corridor.corridors and not corridor._boxes


def test_an_unnamed_walker_does_not_take_a_much_larger_thing_it_passed():
    corridor = CorridorFilter()
    scene = Scene()
    for n in range(60):  # an unnamed track, person-sized, walks past a bike-share station at (3, 0)
        corridor.update(scene.message(n * DT, {5: (n * 0.15, 0.0, 1.5, Vec3(x=0.6, y=0.6, z=1.75))}))
    assert corridor.excludes(3.0, 0.0, ["person"], Vec3(x=0.5, y=0.5, z=1.7))  # what it could be
    assert not corridor.excludes(3.0, 0.0, ["bike-share station"], Vec3(x=6.0, y=1.0, z=1.2))
    assert not corridor.excludes(3.0, 0.0, ["bicycle"], Vec3(x=1.8, y=0.6, z=1.0))
    assert corridor.excludes(3.0, 0.0)  # nothing known about the node: the corridor decides


# The tracker's boxes of a 2.1 m construction barrier as the robot came near (recorded from an
# exploration of the default map): the LiDAR saw it in pieces first, one end, then the middle,
# each a cluster of its own and all one track, whose centre so went 1.2 m in 1.3 s; then whole.
# (stamp, x, y, length, width, yaw, vx, vy)
BARRIER_TRACK = [
    (31.1, -88.26, -29.99, 0.60, 0.23, -0.21, 0.0, 0.0), (31.2, -88.23, -29.98, 0.60, 0.22, -0.22, 0.0, 0.0),
    (31.3, -88.28, -29.96, 0.60, 0.22, -0.22, 0.0, 0.0), (31.4, -88.25, -29.95, 0.58, 0.22, -0.19, 0.0, 0.0),
    (31.5, -88.19, -29.95, 0.58, 0.23, -0.21, 0.1, 0.3), (31.7, -88.16, -29.79, 0.61, 0.31, 1.41, 0.17, 0.4),
    (31.8, -88.16, -29.76, 0.62, 0.37, 1.36, 0.15, 0.39), (32.0, -88.15, -29.65, 0.67, 0.41, 1.33, 0.12, 0.44),
    (32.2, -88.18, -29.27, 0.70, 0.48, 1.53, 0.04, 0.86), (32.3, -88.16, -29.08, 0.71, 0.52, 1.52, 0.05, 1.01),
    (32.4, -88.15, -28.98, 0.72, 0.55, 1.51, 0.06, 1.0), (32.5, -88.09, -28.84, 0.70, 0.49, 1.44, 0.14, 1.07),
    (32.6, -88.08, -28.91, 0.89, 0.52, 1.40, 0.14, 0.8), (32.7, -88.08, -28.95, 1.07, 0.54, 1.38, 0.11, 0.61),
    (32.8, -88.07, -28.97, 1.24, 0.56, 1.37, 0.11, 0.48), (32.9, -88.08, -28.97, 1.40, 0.57, 1.37, 0.08, 0.4),
    (33.0, -88.06, -28.96, 1.54, 0.59, 1.37, 0.1, 0.35), (33.1, -88.05, -28.98, 1.63, 0.59, 1.37, 0.1, 0.27),
    (33.2, -88.04, -28.99, 1.71, 0.59, 1.37, 0.09, 0.21), (33.3, -88.05, -28.98, 1.79, 0.60, 1.37, 0.06, 0.19),
    (33.4, -88.05, -29.01, 1.83, 0.61, 1.37, 0.06, 0.11), (33.5, -88.05, -29.02, 1.86, 0.61, 1.37, 0.05, 0.07),
    (33.6, -88.04, -29.03, 1.91, 0.62, 1.37, 0.06, 0.05), (33.7, -88.03, -29.04, 1.94, 0.62, 1.37, 0.06, 0.01),
    (33.8, -88.02, -29.04, 1.98, 0.63, 1.37, 0.06, 0.02), (33.9, -88.01, -29.05, 2.00, 0.63, 1.37, 0.08, -0.01),
    (34.0, -88.01, -29.05, 2.04, 0.63, 1.37, 0.07, 0.0), (34.1, -88.00, -29.06, 2.05, 0.63, 1.37, 0.07, -0.01),
    (34.2, -88.00, -29.07, 2.05, 0.63, 1.37, 0.05, -0.04), (34.3, -88.00, -29.08, 2.08, 0.63, 1.37, 0.05, -0.04),
    (34.4, -87.99, -29.08, 2.11, 0.64, 1.37, 0.05, -0.04), (34.5, -87.98, -29.09, 2.10, 0.64, 1.37, 0.06, -0.05),
    (34.6, -87.98, -29.11, 2.09, 0.64, 1.37, 0.05, -0.07), (34.7, -87.99, -29.11, 2.10, 0.64, 1.37, 0.04, -0.06),
]


def replay(track, track_id=31, label="road barrier"):
    """MoverTracks messages of one recorded track (its last 20 boxes as history)."""
    history: list[StampedBox] = []
    for t, x, y, length, width, yaw, vx, vy in track:
        b = Box3D(center=Vec3(x=x, y=y, z=0.5), size=Vec3(x=length, y=width, z=1.0), yaw=yaw)
        history = [*history, StampedBox(stamp=t, box=b)][-20:]
        yield MoverTracks(stamp=t, tracks=[MoverTrack(track_id=track_id, label=label, box=b, velocity=Vec3(x=vx, y=vy),
                                                      history=history)])


def test_a_barrier_seen_in_pieces_loses_its_corridor_once_seen_whole():
    corridor = CorridorFilter(same_kind=lambda labels, names: True)
    turned, dynamic_at = [], []
    for message in replay(BARRIER_TRACK):
        turned += corridor.update(message)
        dynamic_at.append((message.stamp, corridor.corridors[31].dynamic))
    assert turned == [31]  # its pieces looked like motion: the graph drops what is there, then...
    assert any(d for _, d in dynamic_at)
    assert not corridor.corridors[31].dynamic and corridor.revoked == 1  # ...seen whole, it is no mover
    assert not corridor.excludes(-88.0, -29.1, ["construction barrier"])
    assert corridor.corridors[31].boxes[0].stamp > 32.5  # its pieces are forgotten: what it does now decides
    # and were it then carried off, its corridor would be dynamic again
    carried = [(34.7 + 0.1 * k, -88.0 + 0.3 * k, -29.1, 2.1, 0.64, 1.37, 3.0, 0.0) for k in range(1, 12)]
    assert 31 in [t for m in replay(carried) for t in corridor.update(m)]


def test_a_walker_who_stops_keeps_the_corridor_of_the_way_it_walked():
    corridor = CorridorFilter()
    walk = [(0.1 * k, 0.12 * min(k, 30), 0.0, 0.6, 0.5, 0.0, 1.2 if k < 30 else 0.0, 0.0) for k in range(60)]
    for message in replay(walk, 5, "person"):
        corridor.update(message)
    assert corridor.corridors[5].dynamic and corridor.revoked == 0
    assert corridor.excludes(1.8, 0.0)  # where it walked through


# A sandwich board's track that hopped onto a car driving off beside it (recorded: the board's
# LiDAR cluster merged with the car's; the board's track followed the car, the car's ended).
# (stamp, x, y, length, width, yaw, vx, vy)
HOPPED_TRACK = [
    (275.3, 44.84, -118.51, 0.79, 0.49, 0.21, 0.0, 0.0), (275.4, 44.88, -118.53, 0.78, 0.47, 0.43, 0.0, 0.0),
    (275.6, 44.03, -117.85, 1.48, 0.78, 2.47, -3.07, 2.46), (275.7, 44.02, -118.08, 2.05, 0.98, 2.7, -2.15, 1.03),
    (275.8, 44.22, -118.37, 2.56, 1.14, 3.1, -1.07, 0.01), (275.9, 44.54, -118.73, 2.98, 1.27, -1.7, -0.08, -0.85),
    (276.0, 44.97, -119.23, 3.28, 1.37, -1.1, 0.85, -1.71), (276.1, 45.45, -119.72, 3.56, 1.45, -0.97, 1.61, -2.33),
    (276.2, 45.88, -120.23, 4.03, 1.52, -0.94, 2.09, -2.84), (276.3, 46.29, -120.62, 3.79, 1.25, -0.89, 2.44, -3.02),
    (276.4, 46.41, -121.16, 3.66, 1.40, -0.99, 2.25, -3.41), (276.5, 46.56, -121.61, 3.40, 1.52, -1.04, 2.11, -3.59),
    (276.6, 46.56, -121.97, 3.20, 1.47, -1.04, 1.78, -3.6),
]


def test_a_track_that_hopped_onto_a_car_keeps_out_only_where_the_car_is_now():
    corridor = CorridorFilter()  # unnamed: it could be anything its size
    turned = [t for m in replay(HOPPED_TRACK, 238, "") for t in corridor.update(m)]
    assert turned == [238]
    board = Vec3(x=0.8, y=0.57, z=1.0)
    # the whole corridor starts on the board (what was mapped there when it turned goes)...
    assert corridor.excludes(44.8, -118.45, ["sandwich board"], board)
    # ...but the board seen again a second later, the car 4 m on, is the board
    assert not corridor.excludes(44.8, -118.45, ["sandwich board"], board, stamp=277.7)
    # while what is seen where the car is now stays out
    assert corridor.excludes(46.56, -121.97, ["car"], Vec3(x=3.2, y=1.5, z=1.5), stamp=276.7)


def test_a_named_corridor_keeps_its_kind_out_along_all_of_it_but_nothing_else():
    corridor = CorridorFilter()
    # a car stands at the kerb for 5 s, then drives off east at 5 m/s
    drive = [(0.1 * k, 10.0 + 5.0 * max(0.0, 0.1 * k - 5.0), 0.0, 4.2, 1.8, 0.0, 5.0 if k > 50 else 0.0, 0.0)
             for k in range(90)]
    assert 7 in [t for m in replay(drive, 7, "car") for t in corridor.update(m)]
    later = 9.0 + 3.0  # three seconds after its last box, long past `exclude_recent_s`
    # a car sighting where it stood (its detection late, or its track lost and found) is that car
    assert corridor.excludes(10.0, 0.0, ["car"], CAR, stamp=later)
    # a sandwich board put down there is not the car
    assert not corridor.excludes(10.0, 0.0, ["sandwich board"], Vec3(x=0.8, y=0.6, z=1.0), stamp=later)
    # an unnamed track of the same drive keeps out only where it is now
    unnamed = CorridorFilter()
    for m in replay(drive, 8, ""):
        unnamed.update(m)
    assert not unnamed.excludes(10.0, 0.0, ["car"], CAR, stamp=later)
    assert unnamed.excludes(30.0, 0.0, ["car"], CAR, stamp=8.95)


def test_a_track_whose_top_jumps_is_another_thing_from_there_on():
    """A cafe table's track (named after it) stands for a minute; a walker's cluster joins it
    (the box 1.75 m tall now, its centre 0.6 m on) and the track follows the walker off. The
    corridor starts again at the jump: the table's minute of boxes is not the walker's way,
    so a table node seen since before the jump was there first. Kept whole (no restart), the
    corridor would reach back over the table's minute."""
    table, merged, walker = Vec3(x=1.2, y=0.7, z=0.6), Vec3(x=1.6, y=0.8, z=1.75), Vec3(x=0.6, y=0.5, z=1.75)

    def states(n: int) -> dict[int, tuple[float, float, float, Vec3]]:
        t = n * DT
        if t < 60.0:
            return {4: (0.0, 0.0, 0.0, table)}
        if t < 61.0:
            return {4: (0.6, 0.0, 0.0, merged)}
        return {4: (1.2 + 0.15 * (n - 610), 0.0, 1.5, walker)}

    for config, restarts in ((CorridorConfig(), True), (CorridorConfig(restart_top_m=10.0), False)):
        corridor, scene = CorridorFilter(config), Scene()
        turned = []
        for n in range(700):
            message = scene.message(n * DT, states(n))
            message.tracks[0].label = "cafe table"
            turned += corridor.update(message)
        assert turned == [4] and corridor.corridors[4].dynamic
        first = corridor.stamped_boxes(4)[0].stamp
        if restarts:
            assert first >= 60.0 and corridor.restarted == 1
        else:
            assert first < 60.0 - 1e-9 and corridor.restarted == 0
    # a flagpole's cluster (cut at 3 m) that a walker's joined and left: another thing too
    pole, corridor = Vec3(x=0.3, y=0.3, z=3.0), CorridorFilter()
    for n in range(40):
        corridor.update(Scene().message(n * DT, {6: (0.0, 0.0, 0.0, pole if n < 20 else walker)}))
    assert corridor.restarted == 1
    # a car that stood and drove off keeps its height: its corridor is whole
    corridor = CorridorFilter()
    run([corridor])
    assert corridor.restarted == 0 and corridor.stamped_boxes(1)[0].stamp == 0.0
