"""The joined simulation step on a small campus: deterministic, sensors in their frames,
contacts counted, truth kept apart."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from services.sim.agents import CrowdConfig
from services.sim.core import Simulation, SimulationConfig
from services.sim.robot import RobotState
from shared.messages import Detections2D, GnssFix, Imu, MoverTracks, PointCloud, WheelOdometry
from shared.world import load_world
from shared.world.model import MapObject
from tests.campus import CAMPUS


@pytest.fixture
def campus(campus_file):
    # in the file's own frame, so the coordinates below are the fixture's
    return load_world(campus_file, seed=0, synthetic_density=2.0, origin=(CAMPUS.lat0, CAMPUS.lon0))


def config(**crowd) -> SimulationConfig:
    return SimulationConfig(crowd=CrowdConfig(**{"pedestrians": 6, "vehicles": 1, "quasi_static": 2, **crowd}))


# between the walking loop's nodes, clear of buildings
START = RobotState(-10.0, -20.0, 0.0, 0.0, 0.0)


def run(sim: Simulation, ticks: int, v: float = 1.0, omega: float = 0.0):
    return [sim.step(v, omega) for _ in range(ticks)]


def test_a_step_publishes_every_sensor_stamped_with_sim_time(campus):
    sim = Simulation(campus, config(), seed=1, start=START)
    out = sim.step(0.5, 0.0)
    assert out.tick == 1 and out.stamp == pytest.approx(0.1)
    m = out.messages
    assert isinstance(m["lidar"], PointCloud) and m["lidar"].points.shape[0] > 1000
    assert isinstance(m["camera_detections"], Detections2D)
    assert isinstance(m["gnss"], GnssFix) and isinstance(m["imu"], Imu) and isinstance(m["wheel_odometry"], WheelOdometry)
    assert all(msg.stamp == out.stamp for msg in m.values())
    assert isinstance(out.truth_agents, MoverTracks) and len(out.truth_agents.tracks) == 9
    assert out.truth_robot.sources == ["truth"]
    assert set(out.timings_ms) >= {"tick_ms", "lidar_ms", "camera_ms", "agents_ms"}


def test_the_truth_of_a_tick_is_the_crowd_as_it_stood_then_however_late_it_is_asked_for(campus):
    """The tracks are built only when asked for, from what each agent was at that tick."""
    sim = Simulation(campus, config(), seed=4, start=START)
    outs = run(sim, 10)
    now = [(a.id, a.x, a.y) for a in sim.crowd.agents]
    first = [(t.track_id, t.box.center.x, t.box.center.y) for t in outs[0].truth_agents.tracks]
    assert outs[0].truth_agents.stamp == outs[0].stamp
    assert len(first) == len(now) and first != now  # the walkers moved on since
    assert first == [(t.track_id, t.box.center.x, t.box.center.y) for t in outs[0].truth_agents.tracks]


def test_same_seed_same_run(campus):
    a = run(Simulation(campus, config(), seed=4, start=START), 15, 1.0, 0.2)
    b = run(Simulation(campus, config(), seed=4, start=START), 15, 1.0, 0.2)
    c = run(Simulation(campus, config(), seed=5, start=START), 15, 1.0, 0.2)
    def fingerprint(outs):
        return [(o.truth_robot.pose.x, o.messages["lidar"].points.tobytes(), o.messages["gnss"].lat,
                 [(t.box.center.x, t.box.center.y) for t in o.truth_agents.tracks]) for o in outs]
    assert fingerprint(a) == fingerprint(b)
    assert fingerprint(a) != fingerprint(c)


def test_the_camera_casts_less_but_the_detections_are_those_of_a_full_frame(campus):
    """Without images, the camera casts only the pixels that can show a catalogued object or a
    mover; the detections are exactly those of the frames cast whole (images on)."""
    culled = run(Simulation(campus, config(), seed=6, start=START), 30, 1.0, 0.3)
    whole = run(Simulation(campus, SimulationConfig(crowd=config().crowd, camera_images=True), seed=6, start=START),
                30, 1.0, 0.3)

    def detections(outs):
        return [[(d.label, d.score, d.box) for d in o.messages["camera_detections"].detections] for o in outs]
    assert detections(culled) == detections(whole)
    assert sum(map(len, detections(culled))) > 5  # the test does see things
    assert [len(o.detection_truth) for o in culled] == [len(o.detection_truth) for o in whole]


def test_the_robot_obeys_the_command_within_its_limits(campus):
    sim = Simulation(campus, config(), seed=2, start=RobotState(-60.0, -20.0, 0.0, 0.0, 0.0))
    run(sim, 30, v=5.0)  # asked for more than v_max
    assert sim.state.v == pytest.approx(sim.config.limits.v_max)
    assert sim.state.x > -60.0 + 1.0 and sim.state.y == pytest.approx(-20.0)
    assert sim.path.length_m == pytest.approx(sim.state.x + 60.0, rel=1e-6)


def test_driving_into_a_building_counts_one_contact_event(campus):
    # Main Hall spans x -50..-20, y -10..20: start below it, heading north into its wall
    sim = Simulation(campus, config(pedestrians=0, vehicles=0, quasi_static=0), seed=3, start=RobotState(-35.0, -13.0, np.pi / 2, 0.0, 0.0))
    events = []
    for _ in range(60):
        events += sim.step(1.0, 0.0).new_contacts
    assert ("building", campus.building("Main Hall").id) in events
    assert sim.contacts.count >= 1
    assert events.count(("building", campus.building("Main Hall").id)) == 1  # pressing on is one event
    # what it was with, in words, for the episode's score
    assert sim.describe(("building", campus.building("Main Hall").id)) == "building"


def test_a_contact_says_what_it_was_with(campus):
    sim = Simulation(campus, config(pedestrians=2, vehicles=1, quasi_static=1), seed=3)
    outdoor = next(o for o in campus.objects if not o.indoor)
    assert sim.describe(("object", outdoor.id)) == outdoor.label
    kinds = {a.kind.value: a for a in sim.crowd.agents}
    assert sim.describe(("agent", kinds["pedestrian"].id)) == "pedestrian"
    assert sim.describe(("agent", kinds["vehicle"].id)) == "vehicle"
    assert sim.describe(("agent", kinds["quasi_static"].id)) == kinds["quasi_static"].label  # "parked car", ...


def test_a_contact_report_says_how_a_mover_came(campus):
    sim = Simulation(campus, config(pedestrians=0, vehicles=1, quasi_static=0), seed=3, start=RobotState(0.0, 0.0, 0.0, 1.0, 0.0))
    car = sim.crowd.agents[0]
    # the car 1.5 m behind the robot and 0.5 m to its left, driving the robot's way at 6 m/s
    car.x, car.y, car.vx, car.vy = -1.5, 0.5, 6.0, 0.0
    report = sim.contact_report(("agent", car.id))
    assert report.startswith("vehicle at (0.00, 0.00), robot v 1.00 m/s heading 0 deg")
    assert "6.0 m/s heading 0 deg, -1.50 m ahead and +0.50 m to the left" in report
    assert report.endswith(f"closing at {5.0 * 1.5 / np.hypot(1.5, 0.5):.1f} m/s")
    car.vx = 0.0
    assert "standing" in sim.contact_report(("agent", car.id))
    assert sim.contact_report(("building", campus.building("Main Hall").id)).startswith("building at (0.00, 0.00)")


def test_an_episode_start_gets_room_from_every_mover_and_the_rest_of_the_crowd_starts_as_it_would(campus):
    plain = Simulation(campus, config(), seed=9, start=START)
    plain.reseed(4)
    car = next(a for a in plain.crowd.agents if a.kind.value == "vehicle")
    where = (car.x + 0.5, car.y)  # a start on the car (a task starting on a crossing)
    cleared = Simulation(campus, config(), seed=9, start=START)
    cleared.reseed(4, clear_of=where)
    crowd = cleared.config.crowd
    moved = 0
    for before, after in zip(plain.crowd.agents, cleared.crowd.agents, strict=True):
        assert (after.id, after.label, after.radius, after.kind) == (before.id, before.label, before.radius, before.kind)
        room = (crowd.vehicle_start_clearance_m if after.kind.value == "vehicle" else crowd.start_clearance_m) + after.radius
        assert np.hypot(after.x - where[0], after.y - where[1]) >= room
        if (after.x, after.y) != (before.x, before.y):
            moved += 1
            assert np.hypot(before.x - where[0], before.y - where[1]) < room  # only those too near
    assert moved >= 1 and (car.x, car.y) != next((a.x, a.y) for a in cleared.crowd.agents if a.id == car.id)
    again = Simulation(campus, config(), seed=9, start=START)
    again.reseed(4, clear_of=where)  # reproducible
    assert [(a.x, a.y) for a in again.crowd.agents] == [(a.x, a.y) for a in cleared.crowd.agents]


def test_lidar_sees_the_building_in_front(campus):
    sim = Simulation(campus, config(pedestrians=0, vehicles=0, quasi_static=0), seed=3, start=RobotState(-35.0, -15.0, np.pi / 2, 0.0, 0.0))
    points = sim.step(0.0, 0.0).messages["lidar"].points
    # points straight ahead (x forward in the sensor frame) within a narrow cone, near the wall 5 m away
    ahead = points[(np.abs(points[:, 1]) < 0.2) & (points[:, 0] > 0) & (np.abs(points[:, 2]) < 0.5)]
    assert len(ahead) and np.median(ahead[:, 0]) == pytest.approx(5.0, abs=0.3)


def test_a_map_object_stands_on_its_base_and_the_lidar_sees_its_whole_height(campus):
    """A map object's position is the centre of its base: its box rises from there to its
    height. Placed by its centre instead, it was half underground and half of it unseen."""
    sim = Simulation(campus, config(pedestrians=0, vehicles=0, quasi_static=0), seed=3, start=START)
    by_key = {inst.key: iid for iid, inst in sim.scene.instances.items()}
    outdoor = [o for o in campus.objects if not o.indoor]
    assert outdoor
    for o in outdoor:
        z = sim.scene.vertices(by_key[("object", o.id)])[:, 2]
        assert z.min() == pytest.approx(o.position[2]) and z.max() == pytest.approx(o.position[2] + o.size[2])
    # a 1 m box on the ground 4 m ahead of the LiDAR (1 m up): its returns reach up near its top
    pot = MapObject("test/pot", "potted_plant", "potted plant", (-6.0, -20.0, 0.0), (0.6, 0.6, 1.0), 0.0, "synthetic")
    world = dataclasses.replace(campus, objects=(pot,))
    sim = Simulation(world, config(pedestrians=0, vehicles=0, quasi_static=0), seed=3, start=START)
    points = sim.step(0.0, 0.0).messages["lidar"].points
    on_it = points[(np.abs(points[:, 0] - 3.7) < 0.1) & (np.abs(points[:, 1]) < 0.3)]
    heights = on_it[:, 2] + 1.0  # the sensor frame's z, the LiDAR 1 m above the ground
    assert len(on_it) > 10 and heights.min() < 0.3 and heights.max() > 0.8


def test_reseed_gives_each_episode_the_same_start_whatever_ran_before(campus):
    a = Simulation(campus, config(), seed=9, start=START)
    run(a, 25, 1.0, 0.3)  # something else ran first
    a.reseed(4)
    b = Simulation(campus, config(), seed=9, start=START)
    b.reseed(4)
    kinds = [(x.id, x.label) for x in a.crowd.agents]
    assert kinds == [(x.id, x.label) for x in b.crowd.agents]
    a.reset_robot(START)
    b.reset_robot(START)
    outs_a, outs_b = run(a, 10), run(b, 10)
    assert [[(t.box.center.x, t.box.center.y) for t in o.truth_agents.tracks] for o in outs_a] == \
           [[(t.box.center.x, t.box.center.y) for t in o.truth_agents.tracks] for o in outs_b]
    assert [o.messages["lidar"].points.tobytes() for o in outs_a] == [o.messages["lidar"].points.tobytes() for o in outs_b]
