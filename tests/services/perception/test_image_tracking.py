"""2D tracking with ByteTrack: stable ids through crossings and short gaps, paraphrased labels
on one id, no jumping from one object onto another, bounded memory; then the simulator's
detections, scored against its ground truth."""

from __future__ import annotations

import time
from collections import Counter, defaultdict

import numpy as np
import pytest

from services.perception.detectors import SimulatorDetections
from services.perception.image_tracking import ImageTracker, ImageTrackerConfig
from services.sim.agents import CrowdConfig
from services.sim.core import Simulation, SimulationConfig
from services.sim.robot import RobotState
from shared.messages import Detection2D, Detections2D
from shared.world import load_world
from tests.campus import CAMPUS, campus_file  # noqa: F401  (a fixture)

W, H = 320, 240
DT = 0.1


def box_at(cx, cy, w, h):
    return (cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2)


def message(k, boxes, labels=None, scores=None, masks=None, stamp=None):
    n = len(boxes)
    detections = [
        Detection2D(
            label=(labels or ["person"] * n)[i],
            score=(scores or [0.9] * n)[i],
            box=tuple(float(v) for v in boxes[i]),
            mask=None if masks is None else masks[i],
        )
        for i in range(n)
    ]
    return Detections2D(stamp=(k + 1) * DT if stamp is None else stamp, width=W, height=H, detections=detections)


def ids_by_truth(frames):
    """frames: lists of (truth name, Detection2D with track id); name → Counter of ids."""
    seen: dict[str, Counter] = defaultdict(Counter)
    for frame in frames:
        for name, det in frame:
            if det.track_id is not None:
                seen[name][det.track_id] += 1
    return seen


def test_crossing_objects_and_a_short_disappearance_keep_their_ids():
    rng = np.random.default_rng(0)
    tracker = ImageTracker()
    frames = []
    for k in range(60):
        objects = {
            "east": box_at(40 + 4 * k, 100, 30, 70),  # walks right
            "west": box_at(280 - 4 * k, 120, 30, 70),  # walks left, crosses "east" at k = 30
            "diagonal": box_at(60 + 2 * k, 30 + 2 * k, 40, 40),
            "still": box_at(250, 200, 50, 30),
        }
        if 20 <= k < 25:
            del objects["diagonal"]  # unseen for 0.5 s, then back where its motion has taken it
        names = list(objects)
        order = rng.permutation(len(names))  # the detector's order means nothing
        boxes = [np.asarray(objects[names[i]]) + rng.normal(0, 0.8, 4) for i in order]
        out = tracker.update(message(k, boxes))
        frames.append([(names[i], det) for i, det in zip(order, out.detections, strict=True)])
    seen = ids_by_truth(frames)
    assert set(seen) == {"east", "west", "diagonal", "still"}
    assert all(len(ids) == 1 for ids in seen.values()), seen  # one id each, crossing or not
    assert len({next(iter(ids)) for ids in seen.values()}) == 4  # and four different ones
    assert sum(seen["diagonal"].values()) >= 60 - 5 - 2  # tracked again right after its gap
    assert tracker.track_ids == {next(iter(ids)) for ids in seen.values()}


def test_the_first_frame_is_tentative_then_ids_start_at_one_and_detections_keep_order_and_masks():
    tracker = ImageTracker()
    m = np.zeros((H, W), bool)
    m[20:60, 10:40] = True
    boxes = [box_at(25, 40, 30, 40), box_at(200, 100, 40, 40)]
    first = tracker.update(message(0, boxes, labels=["bench", "car"], masks=[m, None]))
    assert [x.track_id for x in first.detections] == [None, None]
    second = tracker.update(message(1, boxes, labels=["bench", "car"], masks=[m, None]))
    assert sorted(x.track_id for x in second.detections) == [1, 2]
    assert [x.label for x in second.detections] == ["bench", "car"]
    assert second.detections[0].mask is m and second.detections[1].mask is None
    assert second.stamp == pytest.approx(0.2) and (second.width, second.height) == (W, H)


def test_one_object_called_by_paraphrases_keeps_one_id_and_remembers_them_all():
    rng = np.random.default_rng(1)
    tracker = ImageTracker()
    ids = Counter()
    for k in range(40):
        label = ["car", "vehicle", "car", "parked car"][k % 4]  # car 20, vehicle 10, parked car 10
        car = np.asarray(box_at(60 + 3 * k, 120, 90, 40)) + rng.normal(0, 1.0, 4)
        person = np.asarray(box_at(250, 110, 20, 60)) + rng.normal(0, 1.0, 4)
        out = tracker.update(message(k, [car, person], labels=[label, "person"]))
        if out.detections[0].track_id is not None:
            ids[out.detections[0].track_id] += 1
    assert len(ids) == 1
    (car_id,) = ids
    assert tracker.labels(car_id) == ["car", "vehicle", "parked car"]
    assert tracker.label(car_id) == "car"
    assert tracker.label_counts(car_id) == {"car": 19, "vehicle": 10, "parked car": 10}  # frame 1 was tentative
    assert tracker.splits == 0
    assert tracker.labels(999) == [] and tracker.label(999) is None


def test_a_track_does_not_carry_its_id_onto_another_object():
    # a person stands by a car's spot; the person goes (hidden), the car drives in over where
    # the person stood: class-agnostic IoU matching gives the car the person's track
    tracker = ImageTracker()
    person = box_at(110, 130, 20, 60)
    for k in range(10):
        out = tracker.update(message(k, [person], labels=["pedestrian" if k % 3 else "person"]))
    (person_id,) = {x.track_id for x in out.detections}
    car = box_at(140, 142, 100, 45)  # overlaps the person's box by IoU 0.15: ByteTrack matches it
    out = tracker.update(message(10, [car], labels=["car"]))
    car_id = out.detections[0].track_id
    assert car_id is not None and car_id != person_id
    assert tracker.splits == 1
    assert tracker.labels(car_id) == ["car"]
    assert person_id not in tracker.track_ids  # the person's track went on as the car's
    # a new paraphrase on the same box is no other object
    out = tracker.update(message(11, [car], labels=["vehicle"]))
    assert out.detections[0].track_id == car_id and tracker.labels(car_id) == ["car", "vehicle"]


def test_a_car_cut_short_is_not_taken_for_the_person_by_it():
    # the case from simulator frames: a car half hidden behind the pedestrian who stood in front
    # of it; its box (26 × 34 px) is within 2× of the person's (14 × 38) in width and in height,
    # but twice as wide for its height
    tracker = ImageTracker()
    for k in range(10):
        out = tracker.update(message(k, [box_at(300, 120, 14, 38)], labels=["pedestrian" if k % 3 else "person"]))
    (person_id,) = {x.track_id for x in out.detections}
    out = tracker.update(message(10, [box_at(296, 122, 26, 34)], labels=["car"]))
    car_id = out.detections[0].track_id
    assert car_id is not None and car_id != person_id and tracker.splits == 1
    # the same person, turned so that the box is a little wider, is no other object
    tracker = ImageTracker()
    for k in range(10):
        out = tracker.update(message(k, [box_at(300, 120, 14, 38)], labels=["person"]))
    (person_id,) = {x.track_id for x in out.detections}
    out = tracker.update(message(10, [box_at(300, 120, 20, 37)], labels=["pedestrian"]))
    assert out.detections[0].track_id == person_id and tracker.splits == 0


def test_a_dropped_frame_is_a_longer_step_not_a_lost_track():
    # 12 px per frame, 20 px wide: after a 0.4 s gap the object is 48 px on, where only a
    # motion model stepped by the stamps still overlaps it
    tracker = ImageTracker()
    ids = set()
    for k in [*range(10), *range(14, 24)]:
        out = tracker.update(message(k, [box_at(20 + 12 * k, 120, 20, 50)]))
        if k > 0:
            ids.add(out.detections[0].track_id)
    assert ids == {1}


def test_ended_tracks_are_forgotten_and_memory_stays_bounded():
    tracker = ImageTracker(ImageTrackerConfig(label_memory=4))
    for k in range(12):
        tracker.update(message(k, [box_at(100, 100, 40, 40)], labels=[f"thing {k}"]))
    (track_id,) = tracker.track_ids
    assert len(tracker.labels(track_id)) == 4 and tracker.labels(track_id)[-1] == "thing 11"
    for k in range(12, 12 + 12):  # 1.2 s unseen: past the 1 s buffer
        tracker.update(message(k, []))
    assert tracker.track_ids == set() and tracker.labels(track_id) == []
    assert tracker._labels == {} and tracker._ids == {}


def test_stamps_must_increase_and_reset_keeps_ids_new():
    tracker = ImageTracker()
    for k in range(3):
        tracker.update(message(k, [box_at(100, 100, 40, 40)]))
    with pytest.raises(ValueError, match="not after"):
        tracker.update(message(0, []))
    with pytest.raises(ValueError, match="not finite"):
        tracker.update(message(0, [], stamp=float("nan")))
    first_ids = set(tracker.track_ids)
    tracker.reset()
    for k in range(3):
        out = tracker.update(message(k, [box_at(100, 100, 40, 40)]))
    assert out.detections[0].track_id is not None and out.detections[0].track_id not in first_ids


def test_ms_per_50_detection_frame():
    rng = np.random.default_rng(2)
    tracker = ImageTracker()
    centers = rng.uniform([20, 20], [W - 20, H - 20], (50, 2))
    velocity = rng.normal(0, 1.5, (50, 2))
    frames = []
    for k in range(100):
        c = centers + velocity * k
        boxes = [box_at(x, y, 16, 30) for x, y in c]
        frames.append(message(k, boxes, labels=["person"] * 50, scores=list(rng.uniform(0.3, 0.95, 50))))
    started = time.perf_counter()
    for m in frames:
        out = tracker.update(m)
    ms = (time.perf_counter() - started) * 1e3 / len(frames)
    tracked = sum(x.track_id is not None for x in out.detections)
    print(f"\nImageTracker: {ms:.2f} ms per frame of 50 detections ({tracked} tracked in the last)")


# --- the simulator's detections against its ground truth ----------------------------------


def drive_and_track(campus_file, seed=1, ticks=100):  # noqa: F811
    world = load_world(campus_file, seed=0, synthetic_density=2.0, origin=(CAMPUS.lat0, CAMPUS.lon0))
    # the camera is driven here, not by step(), to keep the detector's truth (DetectorOutput)
    config = SimulationConfig(camera_every=10**9, crowd=CrowdConfig(pedestrians=40, vehicles=2, quasi_static=3))
    # on the campus walk, 10 m short of the corner where walkers and the road meet
    sim = Simulation(world, config, seed=seed, start=RobotState(30.0, -20.0, 0.0, 0.0, 0.0))
    detector, tracker = SimulatorDetections(), ImageTracker()
    rows = []  # (tick, instance id or None, category, track id)
    for _ in range(ticks):
        out = sim.step(0.3, 0.0)
        frame = sim.camera.render(sim.scene, (sim.state.x, sim.state.y, sim.state.yaw))
        seen = sim.detector.detect(frame, sim.scene, sim.rng_camera, out.stamp)
        tracked = tracker.update(detector.detect(seen.message))
        assert len(tracked.detections) == len(seen.truth)  # nothing dropped: the model is sane
        rows += [(out.tick, t.instance_id, t.category, x.track_id) for x, t in zip(tracked.detections, seen.truth, strict=True)]
    return rows, detector, tracker


def test_on_simulator_frames_each_object_keeps_mostly_one_id(campus_file):  # noqa: F811
    rows, detector, tracker = drive_and_track(campus_file)
    assert sum(detector.counts[k] for k in detector.counts if k not in ("frames", "received", "kept")) == 0
    by_instance = defaultdict(list)
    categories_of_track = defaultdict(set)
    for _, iid, category, track_id in rows:
        if iid is not None:
            by_instance[iid].append(track_id)
            if track_id is not None:
                categories_of_track[track_id].add(category)
    detections = sum(len(v) for v in by_instance.values())
    assigned = [[t for t in ids if t is not None] for ids in by_instance.values()]
    switches = sum(sum(a != b for a, b in zip(ids, ids[1:], strict=False)) for ids in assigned)
    on_main_id = sum(Counter(ids).most_common(1)[0][1] for ids in assigned if ids)
    n_assigned = sum(len(ids) for ids in assigned)
    false_positives = [t for _, iid, _, t in rows if iid is None]
    print(
        f"\nsimulator, 10 s: {len(by_instance)} objects, {detections} true detections, {n_assigned} with an id; "
        f"{switches} id switches ({switches / max(n_assigned, 1):.1%} of tracked detections), "
        f"{on_main_id / max(n_assigned, 1):.1%} on their object's main id; {len(categories_of_track)} tracks, "
        f"{sum(len(c) > 1 for c in categories_of_track.values())} spanning two categories; splits {tracker.splits}; "
        f"false positives {len(false_positives)}, {sum(t is not None for t in false_positives)} tracked"
    )
    assert len(by_instance) >= 6 and detections >= 250
    assert n_assigned >= 0.8 * detections
    assert on_main_id >= 0.9 * n_assigned
    assert switches <= 0.02 * n_assigned
    assert all(len(c) == 1 for c in categories_of_track.values())  # no track spans a person and a car
