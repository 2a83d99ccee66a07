import math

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
