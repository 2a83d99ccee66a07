"""Waiting at the kerb: the trajectory ends before a lane a car will be in, and goes on once
it has passed, when it is far enough off, or when the robot is in the lane already."""

from __future__ import annotations

import numpy as np
import pytest

from services.planner.traffic import (
    Standing,
    TrafficConfig,
    along_the_road,
    strips,
    wait_before,
    ways_out,
)
from shared.messages import Box3D, MotionState, MoverTrack, StampedBox, Vec3, history_rows

ROBOT_RADIUS, SPEED = 0.4, 1.2
CAR = Vec3(x=4.2, y=1.8, z=1.5)


def trajectory(x0: float, x1: float) -> tuple[np.ndarray, np.ndarray]:
    """Straight along +x at 1.2 m/s, a state every 0.1 s."""
    n = int(round((x1 - x0) / (SPEED * 0.1))) + 1
    x = np.linspace(x0, x1, n)
    states = np.stack([x, np.zeros(n), np.zeros(n), np.zeros(n)], axis=1)
    return states, (x - x0) / SPEED


def car(y: float, vy: float, x: float = 4.0, motion: MotionState = MotionState.DYNAMIC, label: str = "car",
        size: Vec3 = CAR) -> MoverTrack:
    """A car in the lane along x = 4 (the tracker's box along its heading, +y or -y)."""
    box = Box3D(center=Vec3(x=x, y=y, z=0.75), size=size, yaw=np.pi / 2)
    return MoverTrack(track_id=3, label=label, box=box, velocity=Vec3(y=vy), motion_state=motion)


def wait(states, times, *tracks, in_road=None, **config):
    return wait_before(states, times, list(tracks), TrafficConfig(**config), ROBOT_RADIUS, SPEED, in_road)


def test_the_strip_of_a_car_is_its_box_along_its_way_grown_by_the_robot_and_the_margin():
    (way,) = strips([car(-30.0, 10.0)], TrafficConfig(), ROBOT_RADIUS)
    assert (way.ux, way.uy) == pytest.approx((0.0, 1.0))
    assert way.half_width == pytest.approx(0.9 + 0.4 + 0.5) and way.half_length == pytest.approx(2.1 + 0.4 + 0.5)
    # a box whose yaw is off its heading by a quarter turn is measured along its way all the same
    turned = car(-30.0, 10.0).model_copy(update={"box": Box3D(center=Vec3(x=4.0, y=-30.0), size=Vec3(x=1.8, y=4.2, z=1.5))})
    (same,) = strips([turned], TrafficConfig(), ROBOT_RADIUS)
    assert same.half_width == pytest.approx(way.half_width) and same.half_length == pytest.approx(way.half_length)


def test_the_robot_stops_before_the_lane_of_a_car_that_will_be_there():
    states, times = trajectory(0.0, 6.0)  # in the lane (x 2.2 .. 5.8 with the margins) from 1.8 s on
    stop, waited = wait(states, times, car(-30.0, 10.0))  # its front there at about 2.7 s
    assert waited is not None and waited.track_id == 3
    assert 1.6 < states[stop, 0] < 4.0 - waited.half_width  # as near the lane as it may stand


def test_a_car_far_enough_off_is_crossed_in_front_of_and_one_past_is_not_waited_for():
    states, times = trajectory(0.0, 6.0)  # out of the lane at 4.8 s
    assert wait(states, times, car(-80.0, 10.0)) == (None, None)  # there at 7.7 s: 2.9 s to spare
    assert wait(states, times, car(-60.0, 10.0))[0] is not None  # there at 5.7 s: less than gap_s
    assert wait(states, times, car(2.0, 10.0)) == (None, None)  # across it now, gone when the robot gets there
    assert wait(states, times, car(6.0, 10.0)) == (None, None)  # gone by
    assert wait(states, times, car(6.0, -10.0))[0] is not None  # the other way: coming


def test_walkers_standing_cars_and_cars_beyond_the_horizon_are_the_controllers():
    states, times = trajectory(0.0, 6.0)
    assert wait(states, times, car(-3.0, 1.4, label="person", size=Vec3(x=0.6, y=0.6, z=1.7))) == (None, None)
    assert wait(states, times, car(-3.0, 0.0, motion=MotionState.QUASI_STATIC)) == (None, None)
    assert wait(states, times, car(-3.0, 10.0, motion=MotionState.STATIC)) == (None, None)
    assert wait(states, times, car(-120.0, 10.0)) == (None, None)  # 12 s off
    assert wait(states, times, car(-30.0, 10.0), enabled=False) == (None, None)


def test_a_robot_in_the_lane_already_gets_out_of_it():
    states, times = trajectory(3.0, 9.0)  # it starts in the lane
    assert wait(states, times, car(-10.0, 10.0)) == (None, None)


def out_of(xy, *tracks, **config):
    return ways_out(xy, list(tracks), TrafficConfig(**config), ROBOT_RADIUS)


def test_a_robot_in_the_lane_is_given_the_points_beside_it_its_own_side_first():
    # the lane along x = 4, its strip x 2.2 .. 5.8; the robot 0.5 m right of the car's line
    # (east of a car driving north), the car 20 m behind it at 6 m/s: there in about 2.8 s
    points, coming = out_of((4.5, 0.0), car(-20.0, 6.0))
    assert coming is not None and coming.track_id == 3
    (x1, y1), (x2, y2) = points
    assert (x1, y1) == pytest.approx((4.0 + 1.8 + 0.3, 0.0))  # beside the strip, to the right
    assert (x2, y2) == pytest.approx((4.0 - 1.8 - 0.3, 0.0))  # the far side after it
    # a car driving south: its right is the west, and the robot is to its left now
    points, _ = out_of((4.5, 0.0), car(20.0, -6.0))
    assert points[0] == pytest.approx((6.1, 0.0))


def test_a_robot_walking_down_the_lane_veers_out_of_it_ahead_of_itself():
    # facing north, the car behind it: 2 m on along the lane first, then square beside it
    points, _ = ways_out((4.5, 0.0), [car(-20.0, 6.0)], TrafficConfig(), ROBOT_RADIUS, heading=np.pi / 2)
    assert points == [pytest.approx((6.1, 2.0)), pytest.approx((6.1, 0.0)), pytest.approx((1.9, 2.0)), pytest.approx((1.9, 0.0))]
    # facing south, the car head on: on along the lane is south
    points, _ = ways_out((4.5, 0.0), [car(20.0, -6.0)], TrafficConfig(), ROBOT_RADIUS, heading=-np.pi / 2)
    assert points[0] == pytest.approx((6.1, -2.0))
    # crossing the lane square to it: the way it faces has no share along the lane
    points, _ = ways_out((4.5, 0.0), [car(-20.0, 6.0)], TrafficConfig(), ROBOT_RADIUS, heading=0.0)
    assert points == [pytest.approx((6.1, 0.0)), pytest.approx((1.9, 0.0))]


def lane_x4(x: float, y: float, within_m: float) -> list[tuple[float, float]]:
    """The road along x = 4, north-south."""
    return [(0.0, 1.0)] if abs(x - 4.0) <= within_m else []


def test_a_car_in_a_road_goes_the_roads_way_unless_it_turns_off_it():
    config = TrafficConfig()
    south_8 = (-np.sin(np.radians(8.0)), -np.cos(np.radians(8.0)))
    assert along_the_road(4.0, 20.0, *south_8, config, lane_x4) == pytest.approx((0.0, -1.0))  # the sign its own
    assert along_the_road(4.0, 20.0, *south_8, config, None) == pytest.approx(south_8)  # no roads known
    assert along_the_road(9.0, 20.0, *south_8, config, lane_x4) == pytest.approx(south_8)  # off the road
    turning = (-np.sin(np.radians(40.0)), -np.cos(np.radians(40.0)))
    assert along_the_road(4.0, 20.0, *turning, config, lane_x4) == pytest.approx(turning)
    assert along_the_road(4.0, 20.0, *south_8, TrafficConfig(road_snap_deg=0.0), lane_x4) == pytest.approx(south_8)


def test_a_robot_beside_the_road_is_not_sent_into_it_by_a_heading_a_few_degrees_off():
    """A car 20 m up the road along x = 4, driving south at 4.5 m/s, tracked 8° off toward the
    west: its line passes 2.8 m west of the road at the robot, 2 m west of the road and
    outside the car's true strip. By the track the robot is in the strip, on its east side,
    and its first way out is east: into the road. Along the road it is in no way at all."""
    heading = (-np.sin(np.radians(8.0)), -np.cos(np.radians(8.0)))
    track = car(20.0, 0.0).model_copy(update={"velocity": Vec3(x=4.5 * heading[0], y=4.5 * heading[1])})
    points, coming = ways_out((2.0, 0.0), [track], TrafficConfig(), ROBOT_RADIUS)
    assert coming is not None and abs(points[0][0] - 4.0) < 1.8  # the track alone: into the road
    assert ways_out((2.0, 0.0), [track], TrafficConfig(), ROBOT_RADIUS, road_directions=lane_x4) == ([], None)
    states, times = trajectory(0.0, 6.0)  # walking east across the road, it stops before it
    stop, waited = wait_before(states, times, [track], TrafficConfig(), ROBOT_RADIUS, SPEED, None, lane_x4)
    assert waited is not None and states[stop, 0] <= 2.2


def test_no_way_out_is_asked_for_a_car_not_coming_soon_gone_by_or_beside_the_robot():
    assert out_of((4.0, 0.0), car(-45.0, 6.0)) == ([], None)  # there in 7 s
    assert out_of((4.0, 0.0), car(-45.0, 6.0), clear_within_s=8.0)[0]  # a longer horizon takes it
    assert out_of((4.0, 0.0), car(6.0, 6.0)) == ([], None)  # its tail past the robot and the margins
    assert out_of((4.0, 0.0), car(-12.0, 6.0)) == ([], None)  # there in 1.5 s: too late to walk out
    assert out_of((4.0, 0.0), car(-12.0, 6.0), clear_min_s=1.0)[0]
    assert out_of((1.0, 0.0), car(-20.0, 6.0)) == ([], None)  # beside the lane already
    assert out_of((4.0, 0.0), car(-20.0, 1.4, label="person", size=Vec3(x=0.6, y=0.6, z=1.7))) == ([], None)
    assert out_of((4.0, 0.0), car(-20.0, 6.0), clear_lane=False) == ([], None)
    assert out_of((4.0, 0.0), car(-20.0, 6.0), enabled=False) == ([], None)


def test_a_way_out_does_not_lead_into_the_lane_of_another_car():
    other = car(-20.0, 6.0, x=7.5).model_copy(update={"track_id": 4})  # the next lane east, x 5.7 .. 9.3
    points, coming = out_of((4.5, 0.0), car(-20.0, 6.0), other)
    assert coming.track_id == 3 and points == [pytest.approx((4.0 - 2.1, 0.0))]  # only the west side
    # both sides in a lane of a car coming soon: none
    third = car(-20.0, 6.0, x=0.5).model_copy(update={"track_id": 5})
    assert out_of((4.5, 0.0), car(-20.0, 6.0), other, third)[0] == []


def test_the_way_past_the_trajectorys_end_is_looked_at_too():
    """A short local path that ends just inside the lane: the car is there only after the
    path's end, when the robot would still be crossing."""
    states, times = trajectory(0.0, 3.0)  # ends at 2.5 s, 0.8 m into the lane
    stop, waited = wait(states, times, car(-45.0, 10.0))  # its front there at 4.2 s
    assert waited is not None and states[stop, 0] < 4.0 - waited.half_width
    assert wait(states, times, car(-45.0, 10.0), extend_m=0.0) == (None, None)


def test_a_robot_at_the_kerb_stands_there_till_the_car_has_gone_by():
    states, times = trajectory(1.9, 6.0)
    for y in (-20.0, -5.0, 0.0, 2.0):  # coming, in front of it, its tail going by
        stop, _ = wait(states, times, car(y, 10.0))
        assert stop is not None and states[stop, 0] < 2.2, y  # where it stands
    assert wait(states, times, car(4.0, 10.0)) == (None, None)


def lane_along_x4(points: np.ndarray, within_m: float) -> np.ndarray:
    """A road whose centreline is x = 4 (the lane the trajectories cross)."""
    return np.abs(np.asarray(points)[:, 0] - 4.0) <= within_m


def came_north_and_stopped(y: float, x: float = 4.0, size: Vec3 = CAR) -> MoverTrack:
    """A car that drove north up the lane and stands at (x, y) now (a junction's stop)."""
    track = car(y, 0.0, x=x, motion=MotionState.QUASI_STATIC, size=size)
    history = [StampedBox(stamp=k * 0.1, box=track.box.model_copy(update={"center": Vec3(x=x, y=y - 4.0 + 0.4 * k, z=0.75)}))
               for k in range(11)]
    return track.model_copy(update={"history": history_rows(history)})


def test_a_car_standing_in_the_road_ahead_of_the_crossing_is_waited_for_at_the_kerb():
    """It may drive off at full speed any moment, into the crossing a metre away: no strip
    says so (it is not moving), its reach in the road does."""
    states, times = trajectory(0.0, 6.0)  # crosses the lane x = 4 (2.25 .. 5.75 in the road)
    standing = came_north_and_stopped(-3.0)  # 3 m short of the crossing, facing it
    assert wait(states, times, standing) == (None, None)  # without knowing the road: the barriers'
    stop, waited = wait(states, times, standing, in_road=lane_along_x4)
    assert isinstance(waited, Standing) and waited.track_id == 3
    assert states[stop, 0] < 4.0 - 1.75  # at the kerb, out of the road
    assert states[stop, 0] > 1.5  # and no farther back than that


def test_a_car_creeping_toward_the_crossing_is_waited_for_as_one_standing_there_and_one_creeping_away_is_not():
    """Too slow for a strip (braking to its stop, pulling off), it is in the road and may be
    on the crossing a few seconds later: its way ahead, the way it moves, is waited for."""
    states, times = trajectory(0.0, 6.0)
    creeping = car(-3.0, 1.5)  # 3 m short of the crossing, at 1.5 m/s toward it, no history
    stop, waited = wait(states, times, creeping, in_road=lane_along_x4)
    assert isinstance(waited, Standing) and waited.speed == pytest.approx(1.5)
    assert waited.heading == pytest.approx((0.0, 1.0))
    assert 1.5 < states[stop, 0] < 4.0 - 1.75  # at the kerb
    assert wait(states, times, car(-3.0, -1.5), in_road=lane_along_x4) == (None, None)  # creeping away, south
    # without the roads, its strip: pulling away, it is at the crossing in about a second
    stop, waited = wait(states, times, car(-3.0, 1.5), in_road=None)
    assert not isinstance(waited, Standing) and waited.accel > 0.0 and states[stop, 0] < 4.0 - waited.half_width
    walker = car(-3.0, 1.5, label="person", size=Vec3(x=0.6, y=0.6, z=1.7))
    assert wait(states, times, walker, in_road=lane_along_x4) == (None, None)
    # from fast_mps on it is a strip's business: a car at 3 m/s 3 m off is past before the robot is there
    _, fast = wait(states, times, car(-3.0, 3.0), in_road=lane_along_x4)
    assert not isinstance(fast, Standing)


def test_a_vehicle_slower_than_its_top_speed_is_timed_as_one_pulling_away():
    """A car pulling away from a junction at 2.5 m/s² is tracked slower than it goes (its
    velocity is a few boxes old): timed at its tracked speed, a car 20 m off at 2.6 m/s is 6.5
    s from the crossing, and the robot walked in front of it (two contacts so in 65 episodes)."""
    (way,) = strips([car(-20.0, 1.0)], TrafficConfig(), ROBOT_RADIUS)
    assert way.accel == 2.5 and way.top_speed == 6.0
    # 7 m to reach 6 m/s in 2 s, then 6 m/s: 9 m in 2 + 2 / 6 s; 4 m on the way up
    assert way.time_to(np.array([9.0, 4.0, -2.0])) == pytest.approx([2.0 + 2.0 / 6.0, (np.sqrt(1.0 + 20.0) - 1.0) / 2.5, -2.0])
    states, times = trajectory(0.0, 6.0)  # in the lane from 1.8 s to 4.8 s
    pulling_away = car(-20.0, 2.6)  # at the crossing in 3.2 s pulling away, 6.5 s at 2.6 m/s
    stop, waited = wait(states, times, pulling_away)
    assert waited is not None and states[stop, 0] < 4.0 - waited.half_width
    assert wait(states, times, pulling_away, pull_away_mps2=0.0) == (None, None)  # at its speed: crossed in front of
    cyclist = car(-20.0, 2.6, label="bicycle", size=Vec3(x=1.8, y=0.6, z=1.7))
    assert wait(states, times, cyclist) == (None, None)  # no vehicle: at its speed
    (fast,) = strips([car(-30.0, 10.0)], TrafficConfig(), ROBOT_RADIUS)
    assert fast.time_to(np.array([20.0])) == pytest.approx([2.0])  # past its top already: at its speed


def test_a_standing_car_is_not_waited_for_behind_it_far_off_or_when_it_is_no_vehicle():
    states, times = trajectory(0.0, 6.0)
    assert wait(states, times, came_north_and_stopped(3.0), in_road=lane_along_x4) == (None, None)  # past the crossing
    assert wait(states, times, came_north_and_stopped(-14.0), in_road=lane_along_x4) == (None, None)  # beyond its reach
    walker = came_north_and_stopped(-3.0, size=Vec3(x=0.6, y=0.6, z=1.7))
    assert wait(states, times, walker, in_road=lane_along_x4) == (None, None)  # a person pausing
    parked = car(-3.0, 0.0, motion=MotionState.STATIC)  # never seen to move: parked
    assert wait(states, times, parked, in_road=lane_along_x4) == (None, None)
    assert wait(states, times, came_north_and_stopped(-3.0), in_road=lane_along_x4, stopped_vehicles=False) == (None, None)


def test_a_standing_car_whose_way_is_unknown_covers_the_road_all_round_and_the_kerb_is_walked_on():
    states, times = trajectory(0.0, 6.0)
    no_history = car(7.0, 0.0, motion=MotionState.QUASI_STATIC)  # 7 m past the crossing, way unknown
    stop, waited = wait(states, times, no_history, in_road=lane_along_x4)
    assert isinstance(waited, Standing) and states[stop, 0] < 2.25
    # along the kerb (x = 1.5, 2.5 m beside the centreline) nothing is in the road
    along = np.stack([np.full(40, 1.5), np.linspace(-8.0, 8.0, 40), np.full(40, np.pi / 2), np.zeros(40)], axis=1)
    assert wait(along, np.linspace(0.0, 13.0, 40), no_history, in_road=lane_along_x4) == (None, None)
    # and a robot in the road already gets out of it
    assert wait(*trajectory(3.0, 9.0), came_north_and_stopped(-3.0), in_road=lane_along_x4) == (None, None)
