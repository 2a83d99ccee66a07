import math

import numpy as np
import pytest

from services.perception.tracking import Detection3D, MoverTracker, TrackerConfig
from shared.messages import MotionState


def det(x, y, size=(0.6, 0.6, 1.7), label="person"):
    return Detection3D(x, y, size[2] / 2, size, 0.0, label)


def run(tracker, frames, dt=0.1, t0=0.0):
    out = None
    for k, detections in enumerate(frames):
        out = tracker.update(t0 + (k + 1) * dt, detections)
    return out


def test_two_people_crossing_keep_their_ids_and_velocities():
    rng = np.random.default_rng(0)
    tracker = MoverTracker()
    east_ids, north_ids = set(), set()
    for k in range(60):
        t = (k + 1) * 0.1
        a = (-6 + 1.2 * t + rng.normal(0, 0.05), 0.0 + rng.normal(0, 0.05))  # east
        b = (0.0 + rng.normal(0, 0.05), -6 + 1.2 * t + rng.normal(0, 0.05))  # north: they cross at t=5
        out = tracker.update(t, [det(*a), det(*b)])
        for tr in out.tracks:
            # whose is it, by where the truth puts each person now
            to_a = math.hypot(tr.box.center.x - (-6 + 1.2 * t), tr.box.center.y)
            to_b = math.hypot(tr.box.center.x, tr.box.center.y - (-6 + 1.2 * t))
            if abs(to_a - to_b) > 0.5:  # not at the crossing itself, where both are one spot
                (east_ids if to_a < to_b else north_ids).add(tr.track_id)
    assert len(east_ids) == 1 and len(north_ids) == 1 and east_ids != north_ids  # no id switch
    final = {tr.track_id: tr for tr in out.tracks}
    assert len(final) == 2
    east = next(tr for tr in final.values() if tr.velocity.x > 0.6)
    north = next(tr for tr in final.values() if tr.velocity.y > 0.6)
    assert east.velocity.x == pytest.approx(1.2, abs=0.15) and abs(east.velocity.y) < 0.15
    assert north.velocity.y == pytest.approx(1.2, abs=0.15)
    assert east.track_id != north.track_id
    assert east.motion_state == north.motion_state == MotionState.DYNAMIC
    assert 5 <= len(east.history) <= TrackerConfig().history  # boxes, oldest first
    assert east.history[0, 0] < east.history[-1, 0]
    assert east.boxes()[-1].box.center.x == pytest.approx(east.history[-1, 1])


def test_a_pole_is_static_and_noise_does_not_make_it_move():
    rng = np.random.default_rng(1)
    tracker = MoverTracker()
    out = run(tracker, [[det(3 + rng.normal(0, 0.08), 2 + rng.normal(0, 0.08), label="pole")] for _ in range(80)])
    (pole,) = out.tracks
    assert pole.motion_state == MotionState.STATIC
    assert math.hypot(pole.velocity.x, pole.velocity.y) < 0.2


def test_a_car_that_stops_at_a_crossing_is_quasi_static_not_static():
    tracker = MoverTracker()
    frames = [[det(-20 + 6 * 0.1 * k, 0, (4.2, 1.8, 1.5), "car")] for k in range(30)]  # drives 6 m/s
    frames += [[det(-20 + 6 * 0.1 * 29, 0, (4.2, 1.8, 1.5), "car")] for _ in range(40)]  # waits 4 s
    states = []
    for k, f in enumerate(frames):
        out = tracker.update((k + 1) * 0.1, f)
        states.append(out.tracks[0].motion_state if out.tracks else None)
    assert MotionState.DYNAMIC in states[:30]
    assert states[-1] == MotionState.QUASI_STATIC
    assert MotionState.STATIC not in states


def test_tracks_are_confirmed_before_publishing_and_dropped_when_gone():
    tracker = MoverTracker(TrackerConfig(confirm_hits=3, max_missed_s=0.35))
    assert tracker.update(0.1, [det(0, 0)]).tracks == []  # tentative
    assert tracker.update(0.2, [det(0, 0)]).tracks == []
    assert len(tracker.update(0.3, [det(0, 0)]).tracks) == 1
    assert tracker.update(0.4, []).tracks == []  # not seen this scan: not published
    assert len(tracker.tracks) == 1  # but still kept
    for t in (0.5, 0.6, 0.7, 0.8):
        tracker.update(t, [])
    assert tracker.tracks == []
    new = [tracker.update(0.9 + k * 0.1, [det(0, 0)]) for k in range(3)][-1]
    assert new.tracks[0].track_id != 1  # a new track, not the old one revived


def test_scans_must_move_forward_in_time():
    tracker = MoverTracker()
    tracker.update(1.0, [])
    with pytest.raises(ValueError):
        tracker.update(1.0, [])


def drive(tracker, start, velocity, size, yaw, sensor=(0.0, 0.0), frames=30, dt=0.1):
    """A mover seen as one cluster a frame (a face, `size` along `yaw`) going at `velocity`."""
    out = None
    for k in range(frames):
        t = (k + 1) * dt
        d = Detection3D(start[0] + velocity[0] * t, start[1] + velocity[1] * t, size[2] / 2, size, yaw)
        out = tracker.update(t, [d], sensor)
    return out


def footprint_corners(track):
    b = track.box
    c, s = math.cos(b.yaw), math.sin(b.yaw)
    return [(b.center.x + c * dl - s * dw, b.center.y + s * dl + c * dw)
            for dl in (-b.size.x / 2, b.size.x / 2) for dw in (-b.size.y / 2, b.size.y / 2)]


def test_a_car_driving_at_the_sensor_is_a_car_behind_the_face_it_shows():
    # its windscreen: 1.9 m wide across its way (the cluster's long side), 0.2 m deep
    out = drive(MoverTracker(), (30.0, 0.5), (-6.0, 0.0), (1.9, 0.2, 1.5), math.pi / 2)
    (car,) = out.tracks
    face_x = 30.0 - 6.0 * 3.0
    b = car.box
    assert abs(math.remainder(b.yaw - math.pi, math.pi)) < 0.05  # along its way
    assert b.size.y == pytest.approx(1.9, abs=0.05)  # its width across it, not along it
    assert b.size.x == pytest.approx(TrackerConfig().vehicle_length_m, abs=0.05)
    xs = [x for x, _ in footprint_corners(car)]
    # the front stays where it was seen; the body lies behind it, away from the sensor
    assert min(xs) == pytest.approx(face_x - 0.1, abs=0.3)
    assert max(xs) == pytest.approx(face_x - 0.1 + TrackerConfig().vehicle_length_m, abs=0.3)
    assert car.history[-1, 1] == pytest.approx(b.center.x) and car.history[-1, 4] == pytest.approx(b.size.x)


def test_a_car_driving_away_is_a_car_ahead_of_its_back():
    out = drive(MoverTracker(), (5.0, -0.3), (6.0, 0.0), (1.9, 0.2, 1.5), math.pi / 2)
    (car,) = out.tracks
    xs = [x for x, _ in footprint_corners(car)]
    back = 5.0 + 6.0 * 3.0
    assert min(xs) == pytest.approx(back - 0.1, abs=0.3)
    assert max(xs) > back + 4.0


def test_a_car_passing_beside_grows_across_away_from_the_sensor():
    # its side, 4.2 m long along its way and 0.2 m thick, 3 m to the sensor's left
    out = drive(MoverTracker(), (-12.0, 3.0), (6.0, 0.0), (4.2, 0.2, 1.5), 0.0)
    (car,) = out.tracks
    ys = [y for _, y in footprint_corners(car)]
    assert min(ys) == pytest.approx(2.9, abs=0.15)  # the side seen
    assert max(ys) == pytest.approx(2.9 + TrackerConfig().vehicle_width_m, abs=0.15)
    assert car.box.size.x == pytest.approx(TrackerConfig().vehicle_length_m, abs=0.05)


def test_a_cyclist_and_a_group_walking_abreast_keep_the_boxes_seen():
    bike = drive(MoverTracker(), (-10.0, 2.0), (5.0, 0.0), (1.7, 0.5, 1.6), 0.0).tracks[0]
    assert bike.box.size.x == pytest.approx(1.7, abs=0.05) and bike.box.size.y == pytest.approx(0.5, abs=0.05)
    # three people side by side, a cluster 1.8 m wide across their way, at a walk
    group = drive(MoverTracker(), (10.0, 0.0), (-1.4, 0.0), (1.8, 0.5, 1.7), math.pi / 2).tracks[0]
    assert group.box.size.x == pytest.approx(0.5, abs=0.05) and group.box.size.y == pytest.approx(1.8, abs=0.05)
    assert group.box.center.x == pytest.approx(10.0 - 1.4 * 3.0, abs=0.2)


def test_a_vehicle_that_stops_stays_a_vehicle_along_its_way():
    tracker = MoverTracker()
    drive(tracker, (30.0, 0.0), (-6.0, 0.0), (1.9, 0.2, 1.5), math.pi / 2, frames=20)
    out = None
    for k in range(40):  # it waits at the crossing, its windscreen still all that shows
        out = tracker.update(2.0 + (k + 1) * 0.1, [Detection3D(18.0, 0.0, 0.75, (1.9, 0.2, 1.5), math.pi / 2)], (0.0, 0.0))
    (car,) = out.tracks
    assert car.motion_state == MotionState.QUASI_STATIC
    assert max(car.box.size.x, car.box.size.y) == pytest.approx(TrackerConfig().vehicle_length_m, abs=0.05)
    assert abs(math.remainder(car.box.yaw, math.pi)) < 0.1  # still along the way it came
