import pytest
from shapely.geometry import Polygon, box

from services.sim.scoring import (
    ContactCounter,
    EpisodeScore,
    PathMeter,
    StaticObstacles,
    aggregate,
    contacts,
    score_episode,
    spl,
)


def test_spl_hand_checked():
    assert spl(True, 40.0, 50.0) == pytest.approx(0.8)
    assert spl(True, 40.0, 38.0) == 1.0  # cutting a corner of the network does not beat 1
    assert spl(False, 40.0, 50.0) == 0.0
    assert spl(True, 0.0, 0.0) == 1.0
    with pytest.raises(ValueError):
        spl(True, float("inf"), 10.0)


def test_score_episode_success_needs_a_stop_inside_the_radius():
    common = dict(
        target_xy=(0.0, 0.0), path_length_m=50.0, shortest_path_m=40.0, collisions=2, time_s=61.5
    )
    ok = score_episode(final_xy=(6.0, 8.0), final_speed_mps=0.02, **common)
    assert (
        ok.success and ok.final_distance_m == pytest.approx(10.0) and ok.spl == pytest.approx(0.8)
    )
    moving = score_episode(final_xy=(6.0, 8.0), final_speed_mps=1.2, timed_out=True, **common)
    assert not moving.success and moving.spl == 0.0 and moving.timed_out
    done = score_episode(final_xy=(3.0, 0.0), final_speed_mps=1.2, declared_done=True, **common)
    assert done.success
    far = score_episode(final_xy=(8.0, 6.1), final_speed_mps=0.0, declared_done=True, **common)
    assert not far.success and far.final_distance_m > 10.0


def test_grazing_along_a_wall_is_one_event():
    counter = ContactCounter(separation_ticks=5)
    ticks = [{"wall"}] * 20 + [set(), set()] + [{"wall"}] * 28  # a 2-tick flicker mid-graze
    for t in ticks:
        counter.update(t)
    assert counter.count == 1
    assert counter.events[0].tick == 0


def test_separate_touches_are_separate_events_each_where_it_began():
    counter = ContactCounter(separation_ticks=5)
    ticks = [{"wall"}, {"wall"}] + [set()] * 5 + [{"wall"}]
    new = [counter.update(t, where=(float(i), 0.0)) for i, t in enumerate(ticks)]
    assert counter.count == 2
    assert new[0] == {"wall"} and new[-1] == {"wall"} and new[1] == set()
    assert [e.tick for e in counter.events] == [0, 7]
    assert [e.where for e in counter.events] == [(0.0, 0.0), (7.0, 0.0)]


def test_two_obstacles_at_once_are_two_events():
    counter = ContactCounter(separation_ticks=3)
    assert counter.update({"ped-1", "ped-2"}) == {"ped-1", "ped-2"}
    counter.update({"ped-1", "ped-2"})
    counter.update({"ped-2"})
    assert counter.count == 2
    assert counter.per_obstacle() == {"ped-1": 1, "ped-2": 1}


def test_contacts_against_a_square_building_and_a_circle_mover():
    static = StaticObstacles.from_items(
        [
            ("bldg", box(0.0, 0.0, 10.0, 10.0)),
            (
                "courtyard-bldg",
                Polygon(
                    [(20, 0), (30, 0), (30, 10), (20, 10)], [[(22, 2), (28, 2), (28, 8), (22, 8)]]
                ),
            ),
        ]
    )
    movers = [("ped", 13.0, 5.0, 0.3)]
    r = 0.35
    assert contacts((10.3, 5.0), r, static, movers) == {"bldg"}  # 0.3 m from the wall
    assert contacts((10.5, 5.0), r, static, movers) == set()  # 0.5 m from the wall, 2.5 m from ped
    assert contacts((12.4, 5.0), r, static, movers) == {"ped"}  # centres 0.6 <= 0.65 apart
    assert contacts((12.3, 5.0), r, static, movers) == set()  # 0.7 apart, 2.3 m from the wall
    assert contacts((5.0, 5.0), r, static, []) == {"bldg"}  # inside a footprint is contact
    assert contacts((25.0, 5.0), r, static, []) == set()  # inside the courtyard, clear of walls
    assert contacts((22.2, 5.0), r, static, []) == {"courtyard-bldg"}
    assert contacts((10.2, 5.0), r, None, [("car", 10.5, 5.0, 1.0), ("ped", 30, 30, 0.3)]) == {
        "car"
    }


def test_path_meter_sums_segments():
    meter = PathMeter()
    for xy in [(0, 0), (3, 4), (3, 4), (3, 0)]:
        meter.add(*xy)
    assert meter.length_m == pytest.approx(9.0)


def test_the_path_keeps_a_point_every_half_metre_and_the_last_position():
    meter = PathMeter()
    for k in range(31):  # 3 m east in 10 cm steps
        meter.add(0.1 * k, 0.0)
    path = meter.path()
    assert [round(x, 6) for x, _ in path] == [0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]
    meter.add(3.2, 0.0)
    assert meter.path()[-1] == (3.2, 0.0) and len(meter.trail) == 7


def _score(range_, success, spl_, cc, tl, timed_out=False):
    return EpisodeScore(
        task_id="t",
        range=range_,
        success=success,
        spl=spl_,
        path_length_m=tl,
        shortest_path_m=40.0,
        collisions=cc,
        time_s=10.0,
        timed_out=timed_out,
        final_distance_m=1.0,
    )


def test_aggregate_per_range_and_overall():
    scores = [
        _score("small", True, 0.8, 0, 50.0),
        _score("small", False, 0.0, 3, 70.0, timed_out=True),
        _score("large", True, 1.0, 1, 140.0),
    ]
    table = aggregate(scores)
    assert list(table) == ["small", "large", "all"]
    assert table["small"]["n"] == 2
    assert table["small"]["sr"] == pytest.approx(50.0)
    assert table["small"]["spl"] == pytest.approx(40.0)
    assert table["small"]["cc"] == pytest.approx(1.5)
    assert table["small"]["tl"] == pytest.approx(60.0)
    assert table["small"]["timeouts"] == 1
    assert table["all"]["sr"] == pytest.approx(200 / 3)
    assert table["all"]["spl"] == pytest.approx(60.0)
    assert table["all"]["tl"] == pytest.approx(260 / 3)
    assert aggregate([]) == {}
