"""Temporal-window removal with the simulator's own camera (320x240, 90° HFOV, 0.85 m up, at
the front of the robot): what the camera should see from a pose, and when an object it keeps
not seeing leaves the graph."""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import box as shapely_box

from services.graph.temporal_window import CameraView, TemporalWindow, TemporalWindowConfig
from services.sim.sensors.camera import Camera
from services.sim.sensors.lidar import default_T_base_lidar
from shared.messages import Box3D, Pose, Vec3

DT = 0.1  # 10 Hz camera
ORIGIN = Pose()  # at (0, 0), facing east
BIN = (1.0, 1.0, 1.5)  # 30 px tall at 8 m


def obj(x: float, y: float, size: tuple[float, float, float] = BIN) -> tuple[np.ndarray, np.ndarray]:
    """A node standing on the ground at (x, y): its box centre and size."""
    return np.array([x, y, size[2] / 2]), np.array(size, float)


# The figures these tests reason with (a 5 s window of 10 frames, 20 px tall, 100 px area),
# pinned so that tuning the defaults does not rewrite every case.
PINNED = TemporalWindowConfig(window_s=5.0, min_misses=10, min_height_px=20.0, min_area_px=100.0)


def window(config: TemporalWindowConfig | None = None, buildings=()) -> TemporalWindow:
    tw = TemporalWindow(config or PINNED, buildings)
    tw.set_camera(Camera().info(), default_T_base_lidar())
    return tw


def run(tw: TemporalWindow, stamps, candidates, observed_at=lambda k: set(), pose=ORIGIN, occluders=()):
    """Frames at `stamps`; returns {id: stamp it was first removed at} (the candidates stay, as
    if the graph ignored the removal: a second one comes a window later)."""
    removed: dict[str, float] = {}
    for k, t in enumerate(stamps):
        for node_id in tw.frame(t, pose, candidates, observed_at(k), occluders):
            removed.setdefault(node_id, t)
    return removed


def test_camera_view_matches_the_simulator_projection():
    camera = Camera()
    view = CameraView(camera.info(), default_T_base_lidar())
    pose = Pose(x=3.0, y=-2.0, z=0.1, yaw=0.7)
    points = np.array([[10.0, 4.0, 1.0], [5.0, 1.0, 0.2], [12.0, -3.0, 2.5]])
    np.testing.assert_allclose(view.T_map_camera(pose), camera.pose_in_map(pose), atol=1e-12)
    uv, z = view.project(pose, points)
    uv_sim, z_sim = camera.project(points, camera.pose_in_map(pose))
    np.testing.assert_allclose(uv, uv_sim, atol=1e-9)
    np.testing.assert_allclose(z, z_sim, atol=1e-9)
    # straight ahead at the camera's height lands on the principal point
    uv, z = view.project(ORIGIN, np.array([[8.0, 0.0, 0.85]]))
    np.testing.assert_allclose(uv[0], (160.0, 120.0), atol=1e-9)
    assert z[0] == pytest.approx(7.9)


def test_an_object_taken_away_is_removed_after_the_window_and_not_before():
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    assert tw.expected(ORIGIN, candidates) == {"bin"}
    for k in range(50):  # 0.0 .. 4.9 s: 50 misses, but the window is not spanned yet
        assert tw.frame(k / 10, ORIGIN, candidates, set()) == []
    assert tw.pending == {"bin": (0.0, 50)}
    assert tw.frame(5.0, ORIGIN, candidates, set()) == ["bin"]
    assert tw.verdicts["bin"].startswith("51 misses over 5.0 s, seen 0 / missed 0 before")
    assert tw.pending == {}
    tw.frame(5.1, ORIGIN, {}, set())
    assert tw.verdicts == {}  # a frame's verdicts are its own


def test_the_window_also_needs_enough_frames():
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    # at 1 Hz, 5 s is only 6 frames: the 10th miss (at 9 s) decides
    removed = run(tw, [float(t) for t in range(20)], candidates)
    assert removed == {"bin": 9.0}


def test_an_object_the_detector_sees_now_and_then_is_never_removed():
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    stamps = [k * DT for k in range(600)]  # a minute
    assert run(tw, stamps, candidates, observed_at=lambda k: {"bin"} if k % 4 == 0 else set()) == {}
    # seen 1 frame in 40 (every 4 s), still less than a window between sightings
    tw = window()
    assert run(tw, stamps, candidates, observed_at=lambda k: {"bin"} if k % 40 == 0 else set()) == {}
    assert tw.pending["bin"][1] == 39  # misses since the last sighting at 56 s


@pytest.mark.parametrize(
    "where",
    [
        obj(-8.0, 0.0),  # behind
        obj(8.0 * math.cos(math.radians(85)), 8.0 * math.sin(math.radians(85))),  # 40° outside the 45° half FOV
        obj(30.0, 0.0, (2.0, 2.0, 4.0)),  # 30 m: beyond range (though 21 px tall)
        obj(14.0, 0.0, (0.5, 0.5, 0.3)),  # 0.3 m tall at 14 m: 3 px
        obj(0.6, 0.0, (0.3, 0.3, 0.3)),  # nearer than min range
        obj(1.6, 0.0, (1.8, 0.6, 0.9)),  # a bench the robot stands at: more of it outside the image than in
        obj(10.0, 0.0, (0.1, 0.1, 3.0)),  # a thin pole: 48 px tall, 1.6 px wide
    ],
    ids=["behind", "outside-fov", "too-far", "too-small", "too-near", "at-the-bench", "too-thin"],
)
def test_objects_out_of_view_are_not_expected_and_never_removed(where):
    tw = window()
    candidates = {"x": where}
    assert tw.expected(ORIGIN, candidates) == set()
    assert run(tw, [k * DT for k in range(600)], candidates) == {}
    assert tw.pending == {}


def test_the_field_of_view_edge():
    tw = window()
    inside = {f"{deg}": obj(8 * math.cos(math.radians(deg)), 8 * math.sin(math.radians(deg))) for deg in (-30, 0, 30)}
    outside = {f"{deg}": obj(8 * math.cos(math.radians(deg)), 8 * math.sin(math.radians(deg))) for deg in (-50, 50)}
    assert tw.expected(ORIGIN, inside | outside) == set(inside)


def test_buildings_hide_objects_behind_them_and_inside_them():
    tw = window(buildings=[shapely_box(3.0, -1.0, 5.0, 1.0)])  # a block between
    assert tw.expected(ORIGIN, {"behind": obj(8.0, 0.0), "beside": obj(8.0, 5.0)}) == {"beside"}
    assert run(tw, [k * DT for k in range(600)], {"behind": obj(8.0, 0.0)}) == {}

    tw = window(buildings=[shapely_box(6.0, -3.0, 10.0, 3.0)])
    assert tw.expected(ORIGIN, {"indoors": obj(8.0, 0.0)}) == set()
    # against the near wall, outside the footprint: still not expected (it may be part of it)
    tw = window(buildings=[shapely_box(8.5, -3.0, 10.0, 3.0)])
    assert tw.expected(ORIGIN, {"against": obj(8.0, 0.0)}) == set()
    # a wall well behind does not hide it
    tw = window(buildings=[shapely_box(10.0, -3.0, 12.0, 3.0)])
    assert tw.expected(ORIGIN, {"in-front-of-wall": obj(8.0, 0.0)}) == {"in-front-of-wall"}


def test_a_building_corner_that_hides_half_of_it_hides_it():
    # the corner cuts the ray to the object's left half but not the one to its centre
    tw = window(buildings=[shapely_box(3.0, 0.1, 5.0, 4.0)])
    assert tw.expected(ORIGIN, {"half": obj(8.0, 0.0)}) == set()


def test_a_pedestrian_in_front_hides_an_object():
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    walker = Box3D(center=Vec3(x=4.0, y=0.0, z=0.85), size=Vec3(x=0.5, y=0.5, z=1.7))
    assert tw.expected(ORIGIN, candidates, [walker]) == set()
    assert run(tw, [k * DT for k in range(600)], candidates, occluders=[walker]) == {}
    aside = Box3D(center=Vec3(x=4.0, y=3.0, z=0.85), size=Vec3(x=0.5, y=0.5, z=1.7))
    assert tw.expected(ORIGIN, candidates, [aside]) == {"bin"}
    # a car across the view, turned
    car = Box3D(center=Vec3(x=5.0, y=1.0, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5), yaw=math.radians(60))
    assert tw.expected(ORIGIN, candidates, [car]) == set()
    # a car behind the object does not hide it
    car_behind = Box3D(center=Vec3(x=12.0, y=0.0, z=0.75), size=Vec3(x=4.2, y=1.8, z=1.5))
    assert tw.expected(ORIGIN, candidates, [car_behind]) == {"bin"}


def test_an_occluder_over_part_of_the_object_hides_it():
    """Occlusion is judged on the object's whole width, not on the ray to its centre: a walker
    that leaves the centre ray clear but covers one side of the bin hides it (a half-hidden
    object is often missed)."""
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    side = Box3D(center=Vec3(x=4.0, y=0.5, z=0.85), size=Vec3(x=0.5, y=0.5, z=1.7))
    assert tw.expected(ORIGIN, candidates, [side]) == set()
    clear = Box3D(center=Vec3(x=4.0, y=1.5, z=0.85), size=Vec3(x=0.5, y=0.5, z=1.7))
    assert tw.expected(ORIGIN, candidates, [clear]) == {"bin"}
    # a box around the camera (a mover box laid over the robot itself) hides everything
    around = Box3D(center=Vec3(x=0.0, y=0.0, z=0.85), size=Vec3(x=1.0, y=1.0, z=1.7))
    assert tw.expected(ORIGIN, candidates | {"left": obj(8.0, 3.0)}, [around]) == set()


def test_a_thin_box_is_as_wide_as_the_face_it_turns_to_the_camera():
    """The LiDAR fits a bench seen from the front a box 1.3 m long and 6 cm deep. Facing the
    camera it is 35 px wide at 6 m and expected; edge-on, or with no yaw to tell (its
    smaller side), it is 2 px wide and not."""
    tw = window()
    centre, size = obj(6.0, 0.0, (1.3, 0.06, 0.8))
    assert tw.expected(ORIGIN, {"bench": (centre, size, math.pi / 2)}) == {"bench"}
    assert tw.expected(ORIGIN, {"bench": (centre, size, 0.0)}) == set()
    assert tw.expected(ORIGIN, {"bench": (centre, size)}) == set()
    assert tw.expected(ORIGIN, {"bench": (centre, size, math.pi / 4)}) == {"bench"}  # 0.96 m of it


def test_a_nearer_tall_object_hides_the_one_behind_it():
    tw = window()
    candidates = {"front": obj(4.0, 0.0, (1.0, 1.0, 2.0)), "back": obj(8.0, 0.0)}
    assert tw.expected(ORIGIN, candidates) == {"front"}
    # the front one gone from the world goes first; then the back one comes into view
    removed = run(tw, [k * DT for k in range(60)], candidates)
    assert removed == {"front": 5.0}
    removed = run(tw, [6.0 + k * DT for k in range(60)], {"back": candidates["back"]})
    assert removed == {"back": 11.0}


def test_a_low_object_in_front_does_not_hide_a_tall_one():
    tw = window()
    candidates = {"bench": obj(4.0, 0.0, (1.6, 0.5, 0.5)), "sign": obj(8.0, 0.0, (0.5, 0.5, 2.0))}
    assert "sign" in tw.expected(ORIGIN, candidates)


def test_the_window_counts_one_episode_of_looking():
    """Expected for 3 s, out of view for a minute, expected again for 3 s, never seen: two
    short glimpses do not add up to a window (a record whose last miss is more than window_s
    old is dropped, and the next miss starts a new one)."""
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    away = Pose(yaw=math.pi)
    assert run(tw, [k * DT for k in range(30)], candidates) == {}
    assert tw.pending == {"bin": (0.0, 30)}
    assert run(tw, [3.0 + k * DT for k in range(600)], candidates, pose=away) == {}
    assert tw.pending == {}  # forgotten once its last miss was window_s old
    assert run(tw, [63.0 + k * DT for k in range(30)], candidates) == {}
    assert tw.pending["bin"] == (63.0, 30)


def test_a_short_look_away_does_not_break_the_episode():
    """The same with a 2 s gap: the record stands still while the node is not expected, and
    the gap's time counts toward the window (3 + 2 + 3 s spanned, 60 misses)."""
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    assert run(tw, [k / 10 for k in range(30)], candidates) == {}
    assert run(tw, [k / 10 for k in range(30, 50)], candidates, pose=Pose(yaw=math.pi)) == {}
    assert tw.pending == {"bin": (0.0, 30)}
    removed = run(tw, [k / 10 for k in range(50, 80)], candidates)
    assert removed == {"bin": 5.0}


def test_seeing_it_while_not_expected_still_clears_the_record():
    tw = window()
    candidates = {"bin": obj(8.0, 0.0)}
    run(tw, [k * DT for k in range(20)], candidates)
    walker = Box3D(center=Vec3(x=4.0, y=0.0, z=0.85), size=Vec3(x=0.5, y=0.5, z=1.7))
    assert tw.frame(2.0, ORIGIN, candidates, {"bin"}, [walker]) == []
    assert tw.pending == {}


def test_turning_turns_the_view():
    tw = window()
    north = Pose(yaw=math.pi / 2)
    candidates = {"north": obj(0.0, 8.0), "east": obj(8.0, 0.0)}
    assert tw.expected(north, candidates) == {"north"}
    assert tw.expected(ORIGIN, candidates) == {"east"}
    removed = run(tw, [k * DT for k in range(60)], candidates, pose=north)
    assert removed == {"north": 5.0}


def test_the_robot_elsewhere_in_the_map():
    tw = window()
    pose = Pose(x=100.0, y=-50.0, z=2.0, yaw=math.radians(-135))
    d = 8.0
    x, y = 100.0 + d * math.cos(pose.yaw), -50.0 + d * math.sin(pose.yaw)
    here = (np.array([x, y, 2.0 + 0.75]), np.array(BIN))
    sunk = (np.array([x, y, 2.0 - 8.0]), np.array(BIN))  # below the image
    assert tw.expected(pose, {"here": here, "sunk": sunk, "origin": obj(8.0, 0.0)}) == {"here"}


def test_no_camera_no_removal():
    tw = TemporalWindow()
    candidates = {"bin": obj(8.0, 0.0)}
    assert tw.expected(ORIGIN, candidates) == set()
    assert run(tw, [k * DT for k in range(600)], candidates) == {}
    assert tw.pending == {}


def test_forget_and_time_going_back():
    tw = window()
    candidates = {"a": obj(8.0, 0.0), "b": obj(8.0, 2.0)}
    run(tw, [k * DT for k in range(20)], candidates)
    assert set(tw.pending) == {"a", "b"}
    tw.forget("a")
    tw.forget("never-there")
    assert set(tw.pending) == {"b"}
    tw.frame(0.5, ORIGIN, candidates, set())  # a replayed log: records from the future are dropped
    assert tw.pending == {"a": (0.5, 1), "b": (0.5, 1)}


def test_empty_frames():
    tw = window(buildings=[shapely_box(3.0, -2.0, 5.0, 2.0)])
    assert tw.expected(ORIGIN, {}) == set()
    assert tw.frame(0.0, ORIGIN, {}, set()) == []
    assert tw.frame(0.1, ORIGIN, {}, {"unknown"}) == []


# ---- the detection history ---------------------------------------------------------------

DEFAULTS = TemporalWindowConfig()


def first_removal(tw: TemporalWindow, node_id: str) -> int:
    """The miss count at which a node with its present history would go (the rule alone)."""
    c = tw.config
    return next(k for k in range(c.min_misses, 10_000) if tw.miss_chance(node_id, k) <= c.max_miss_chance)


def test_the_history_counts_sightings_in_view_and_misses_a_sighting_proves():
    tw = window(DEFAULTS)
    candidates = {"bin": obj(8.0, 0.0)}
    away = Pose(yaw=math.pi)
    tw.frame(0.0, ORIGIN, candidates, {"bin"})
    assert tw.history("bin") == (1, 0)
    tw.frame(0.1, away, candidates, {"bin"})  # seen while not expected: it is there, but no rate
    assert tw.history("bin") == (1, 0)
    run(tw, [0.2 + k * DT for k in range(7)], candidates)  # 7 misses, then seen: the detector's
    tw.frame(1.0, ORIGIN, candidates, {"bin"})
    assert tw.history("bin") == (2, 7)
    run(tw, [1.1 + k * DT for k in range(5)], candidates)  # 5 misses that lapse: proof of nothing
    run(tw, [k * DT for k in range(20, 60)], candidates, pose=away)
    assert tw.pending == {} and tw.history("bin") == (2, 7)


def test_a_node_the_detector_rarely_sees_needs_more_misses_to_go():
    """Seen in one expected frame of ten for a minute, then taken away: fifteen misses (what
    take a well-seen bin) are no evidence, forty-odd are."""
    candidates = {"bin": obj(8.0, 0.0)}
    stamps = [k * DT for k in range(600)]
    rare = window(DEFAULTS)
    assert run(rare, stamps, candidates, observed_at=lambda k: {"bin"} if k % 10 == 0 else set()) == {}
    assert rare.history("bin") == (60, 59 * 9)
    need = first_removal(rare, "bin")
    assert 30 <= need <= 100
    removed = run(rare, [60.0 + k * DT for k in range(400)], candidates)
    # the record open since the last sighting at 59.0 s (9 misses) goes on into this one
    assert removed == {"bin": pytest.approx(60.0 + (need - 10) * DT)}

    often = window(DEFAULTS)
    run(often, stamps, candidates, observed_at=lambda k: {"bin"} if k % 2 == 0 else set())
    assert first_removal(often, "bin") == DEFAULTS.min_misses
    # the window decides: 1.5 s from the miss at 59.9 s
    assert run(often, [60.0 + k * DT for k in range(400)], candidates) == {"bin": pytest.approx(61.5)}
    assert often.history("bin") == (0, 0)  # removed: its history goes with it


def test_a_restored_history_and_no_history():
    tw = window(DEFAULTS)
    assert tw.history("new") == (0, 0)
    assert first_removal(tw, "new") == DEFAULTS.min_misses  # the prior alone: the counts decide
    tw.seed("hard", 1, 39)
    assert tw.history("hard") == (1, 39)
    assert first_removal(tw, "hard") > 50
    assert tw.miss_chance("hard", 0) == pytest.approx(1.0)
    tw.forget("hard")
    assert tw.history("hard") == (0, 0)
    with pytest.raises(ValueError, match="negative"):
        tw.seed("x", -1, 0)
    with pytest.raises(ValueError, match="max_miss_chance"):
        TemporalWindowConfig(max_miss_chance=0.0)
