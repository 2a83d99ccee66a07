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
