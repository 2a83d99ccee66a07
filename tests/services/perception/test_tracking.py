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
