import math

import numpy as np
import pytest

from services.sim.agents import CrowdConfig
from services.sim.core import Simulation, SimulationConfig
from services.sim.episodes import EpisodePolicy, EpisodeRunner, place_tasks
from services.sim.sensors.lidar import LidarConfig
from services.sim.tasks import parse_tasks
from shared.world import load_world
from tests.campus import CAMPUS


@pytest.fixture
def sim(campus_file):
    world = load_world(campus_file, seed=0, synthetic_density=0.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    # small sensors: these tests are about episodes, not about what the sensors see
    config = SimulationConfig(crowd=CrowdConfig(pedestrians=0, vehicles=0, quasi_static=1),
                              lidar=LidarConfig(channels=4, horizontal=64), camera_every=1000)
    return Simulation(world, config, seed=1)


def task(sim, start_xy, target_xy, **extra):
    (slat, slon, _), (tlat, tlon, _) = CAMPUS.to_wgs84(*start_xy, 0.0), CAMPUS.to_wgs84(*target_xy, 0.0)
    return {"id": extra.pop("id", "t1"), "instruction": "go", "range": "small",
            "start": {"lat": float(slat), "lon": float(slon), "yaw": 0.0},
            "target": {"lat": float(tlat), "lon": float(tlon)}, **extra}


def test_driving_to_the_target_and_stopping_succeeds_with_spl(sim):
    # along the walk from A (-60, -20) east towards B (40, -20): 50 m, straight
    placed = place_tasks(parse_tasks([task(sim, (-60.5, -20.3), (-10.0, -20.0))]), sim)
    runner = EpisodeRunner(sim, placed, EpisodePolicy(settle_s=1.0))
    started = runner.start_next()
    assert started.start_snap_m == pytest.approx(math.hypot(0.5, 0.3), abs=0.05)
    score = None
    for _ in range(2000):
        remaining = -12.0 - sim.state.x  # stop a bit short, inside the 10 m radius
        sim.step(1.0 if remaining > 0 else 0.0, 0.0)
        if (score := runner.after_step()) is not None:
            break
    assert score is not None and score.success and not score.timed_out
    assert score.shortest_path_m == pytest.approx(50.0, abs=0.5)
    assert score.spl == pytest.approx(score.shortest_path_m / max(score.path_length_m, score.shortest_path_m))
    assert 0.9 < score.spl <= 1.0
    # the picture's data: the trail from the start to where it stopped, a point every 0.5 m
    trail = np.array(score.trail)
    assert np.hypot(*(trail[0] - started.start_xy)) < 1e-6
    assert np.hypot(trail[-1, 0] - sim.state.x, trail[-1, 1] - sim.state.y) < 0.01
    assert np.all(np.hypot(*np.diff(trail[:-1], axis=0).T) >= 0.5 - 1e-9)
    assert len(trail) >= 2 * score.path_length_m * 0.8 and score.contacts_at == []
    assert score.target_xy == pytest.approx(started.target_xy, abs=0.01)
    assert runner.start_next() is None and runner.done


def test_standing_still_far_away_times_out_and_fails(sim):
    placed = place_tasks(parse_tasks([task(sim, (-60.0, -20.0), (40.0, 30.0))]), sim)
    runner = EpisodeRunner(sim, placed, EpisodePolicy(base_time_s=2.0, seconds_per_metre=0.0))
    runner.start_next()
    score = None
    for _ in range(100):
        sim.step(0.0, 0.0)
        if (score := runner.after_step()) is not None:
            break
    assert score.timed_out and not score.success and score.spl == 0.0
    assert score.time_s == pytest.approx(2.0, abs=0.11)


def test_with_start_on_goal_the_clock_waits_for_the_goal(sim):
    """A benchmark's episode starts when its goal was posted: however long that takes, the
    episode cannot time out or give up before, and its time and path count from then."""
    placed = place_tasks(parse_tasks([task(sim, (-60.0, -20.0), (40.0, 30.0))]), sim)
    runner = EpisodeRunner(sim, placed, EpisodePolicy(base_time_s=2.0, seconds_per_metre=0.0, give_up_s=1.0,
                                                      start_on_goal=True))
    runner.start_next()
    assert not runner.begun
    for _ in range(100):  # 10 s waiting for the goal: five times the episode's limit
        sim.step(0.0, 0.0)
        assert runner.after_step() is None
    runner.begin()
    assert runner.begun
    score = None
    for _ in range(100):
        sim.step(0.0, 0.0)
        if (score := runner.after_step()) is not None:
            break
    assert score is not None and not score.success
    assert score.time_s == pytest.approx(1.0, abs=0.11)  # gave up 1 s after the goal, not at once
    runner.begin()  # said again: nothing changes
    assert runner.start_next() is None


def test_spl_on_the_free_way_is_scored_beside_spl_on_the_walking_path(sim):
    # from the campus walk south of the Library to the lawn east of it: the walk goes on to B
    # and up to the target's side (40 + 45 = 85 m); a robot drives round the Library's
    # south-east corner (about 62 m)
    placed = place_tasks(parse_tasks([task(sim, (0.0, -20.0), (35.0, 25.0))]), sim)
    runner = EpisodeRunner(sim, placed, EpisodePolicy(settle_s=1.0))
    started = runner.start_next()
    corner = (30.0 + 0.35, -0.35)
    around = math.dist(started.start_xy, corner) + math.dist(corner, started.target_xy)
    score = None
    for _ in range(1500):  # drive round the corner, stop on the lawn
        x, y = sim.state.x, sim.state.y
        aim = (31.5, -1.5) if y < -1.5 else (35.0, 22.0)
        heading = math.atan2(aim[1] - y, aim[0] - x)
        turn = math.atan2(math.sin(heading - sim.state.yaw), math.cos(heading - sim.state.yaw))
        arrived = math.dist((x, y), (35.0, 22.0)) < 0.5
        sim.step(0.0 if arrived else 1.0, 0.0 if arrived else 2.0 * turn)
        if (score := runner.after_step()) is not None:
            break
    assert score is not None and score.success and score.collisions == 0
    assert score.shortest_path_m == pytest.approx(85.0, abs=0.5) and score.spl == 1.0  # shorter than the walk
    assert around <= score.free_path_m < around * 1.03
    assert score.spl_free == pytest.approx(score.free_path_m / max(score.path_length_m, score.free_path_m))


def test_a_robot_stopped_away_from_its_target_gives_up_before_the_time_limit(sim):
    placed = place_tasks(parse_tasks([task(sim, (-60.0, -20.0), (40.0, 30.0))]), sim)
    runner = EpisodeRunner(sim, placed, EpisodePolicy(give_up_s=3.0))
    runner.start_next()
    score = None
    # drives 2 s, waits 2 s (a pedestrian in the way: not given up), drives again, then stops
    plan = [1.0] * 20 + [0.0] * 20 + [1.0] * 20 + [0.0] * 200
    for speed in plan:
        sim.step(speed, 0.0)
        if (score := runner.after_step()) is not None:
            break
    assert score is not None and not score.success and not score.timed_out and score.stopped
    # the robot needs a moment to brake; the episode ends 3 s after it stood still
    assert 6.0 + 3.0 <= score.time_s <= 6.0 + 3.0 + 1.5
    assert score.time_s < runner._limit


def test_the_exploration_route_passes_every_target_from_the_first_start(sim):
    from services.sim.episodes import exploration_route

    tasks = [task(sim, (-60.0, -20.0), (-10.0, -20.0), id="a"), task(sim, (-60.0, -20.0), (40.0, 30.0), id="b"),
             task(sim, (-10.0, -20.0), (-30.0, -20.0), id="c")]
    placed = place_tasks(parse_tasks(tasks), sim)
    walk = sim.world.walk_network.largest_component()
    route = exploration_route(walk, placed)
    assert math.dist(route[0], placed[0].start_xy) < 1e-6
    for p in placed:  # every target is passed within a metre (the route runs on the network)
        target = walk.snap(*p.target_xy)[0]
        assert np.min(np.hypot(*(route - np.asarray(target)).T)) < 1.0, p.task.id
    # nearest first: from the start at x = -60 the target at x = -30 comes before x = -10
    first_c = np.argmin(np.hypot(*(route - np.asarray(walk.snap(*placed[2].target_xy)[0])).T))
    first_a = np.argmin(np.hypot(*(route - np.asarray(walk.snap(*placed[0].target_xy)[0])).T))
    assert first_c < first_a
    assert (np.hypot(*np.diff(route, axis=0).T) > 0).all()  # no repeated vertices
    with pytest.raises(ValueError):
        exploration_route(walk, [])


def test_a_building_target_is_reached_at_its_outline_not_only_at_one_door(sim):
    building = next(b for b in sim.world.buildings if b.name == "Library")
    minx, miny, maxx, maxy = building.footprint.bounds
    lat, lon, _ = CAMPUS.to_wgs84(maxx + 30.0, (miny + maxy) / 2, 0.0)  # a point 30 m off, east of it
    spec = task(sim, (-60.0, -20.0), (0.0, 0.0))
    spec["target"] = {"lat": float(lat), "lon": float(lon), "id": building.id, "kind": "building"}
    runner = EpisodeRunner(sim, place_tasks(parse_tasks([spec]), sim))
    runner.start_next()
    cx, cy = building.centroid_xy
    west = (minx - 2.0, cy)  # 2 m off the other side: far from the target point, at the building
    assert math.hypot(runner.current.target_xy[0] - west[0], runner.current.target_xy[1] - west[1]) > 20.0
    assert runner.distance_to_target(*west) == pytest.approx(2.0, abs=0.5)
    # the free way ends at the Library's west wall (x = 0), not at the target point beyond it
    start = runner.current.start_xy
    assert runner._free == pytest.approx(math.dist(start, (minx - 0.35, max(miny, min(maxy, start[1])))), rel=0.03)
    # and so does SPL's shortest path: a task file's way to the door beyond the building, here
    # 200 m, gives way to the walk to its nearest side
    walk = sim.world.walk_network.largest_component()
    to_wall = walk.path_length_to_area(start, building.footprint)
    assert to_wall < walk.shortest_path(start, runner.current.target_xy)[1]
    assert runner._shortest == pytest.approx(to_wall)
    spec["shortest_path_m"] = 200.0
    runner = EpisodeRunner(sim, place_tasks(parse_tasks([spec]), sim))
    runner.start_next()
    assert runner._shortest == pytest.approx(to_wall)
    assert runner._limit == pytest.approx(runner.policy.base_time_s + runner.policy.seconds_per_metre * 200.0)


def test_a_start_against_a_wall_is_moved_clear_of_it(sim):
    # the Main Hall's south wall runs along y = -10 from x = -50 to -20: a start against it
    (placed,) = place_tasks(parse_tasks([task(sim, (-60.0, -20.0), (40.0, 30.0))]), sim)
    against = placed.model_copy(update={"start_xy": (-35.0, -10.05)})
    radius = sim.config.limits.radius_m
    assert sim.static.within(-35.0, -10.05, radius)
    runner = EpisodeRunner(sim, [against])
    runner.start_next()
    assert not sim.static.within(sim.state.x, sim.state.y, radius)
    assert sim.state.y < -10.0 - radius and math.hypot(sim.state.x + 35.0, sim.state.y + 10.05) < radius + 0.5
    sim.step(0.0, 0.0)
    assert sim.contacts.count == 0
    # a start in the open stays where it is
    assert runner.clear_of_obstacles(-60.0, -20.0) == (-60.0, -20.0)


def test_a_run_resumed_at_a_later_task_keeps_its_indices_and_seeds(sim):
    # a benchmark cut short goes on at task 1: episode 1 is placed, numbered and seeded as it
    # would have been after episode 0
    tasks = parse_tasks([task(sim, (-60.0, -20.0), (-10.0, -20.0), id="a"), task(sim, (-50.0, -20.0), (0.0, -20.0), id="b")])
    whole = EpisodeRunner(sim, place_tasks(tasks, sim))
    whole.start_next()
    whole.start_next()
    crowd_whole = [(a.x, a.y) for a in sim.crowd.agents]
    state_whole = (sim.state.x, sim.state.y)

    resumed = EpisodeRunner(sim, place_tasks(tasks, sim), first=1)
    started = resumed.start_next()
    assert resumed.index == 1 and started.task.id == "b"
    assert [(a.x, a.y) for a in sim.crowd.agents] == crowd_whole
    assert (sim.state.x, sim.state.y) == state_whole
    assert resumed.start_next() is None and resumed.done
    with pytest.raises(ValueError, match="first task 3"):
        EpisodeRunner(sim, place_tasks(tasks, sim), first=3)


def test_an_episode_scores_where_each_contact_began_and_what_it_was_with(sim):
    # start below the Main Hall's south wall (y = -10) and drive north into it, then stop
    (placed,) = place_tasks(parse_tasks([task(sim, (-60.0, -20.0), (40.0, 30.0))]), sim)
    runner = EpisodeRunner(sim, [placed.model_copy(update={"start_xy": (-35.0, -13.0), "start_yaw": math.pi / 2})],
                           EpisodePolicy(give_up_s=2.0))
    runner.start_next()
    score = None
    for tick in range(400):
        sim.step(1.0 if tick < 60 else 0.0, 0.0)
        if (score := runner.after_step()) is not None:
            break
    assert score is not None and score.collisions == 1
    assert score.contacts_with == ["building"] and len(score.contacts_at) == 1
    assert score.contacts_at[0][1] > -11.0  # at the wall
