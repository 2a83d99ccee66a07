import math

import numpy as np
import pytest

from services.sim.scene import GROUND_ID, NO_HIT, Scene
from services.sim.sensors import Camera, CameraConfig, Detector, DetectorConfig, intrinsics
from shared.messages import CameraInfo, Detections2D

# Default mounting: LiDAR 1 m above the base, camera 10 cm ahead of and 15 cm below it, looking
# forward. With the robot at the origin facing east the camera sits at (0.1, 0, 0.85) in the map
# and, for the default 320×240 image with a 90° field of view (f = 160 px):
CAMERA_XYZ = np.array([0.1, 0.0, 0.85])
EXACT = DetectorConfig(p_miss=0.0, fp_per_frame=0.0, box_jitter_std=0.0, score_noise_std=0.0)


def expected_pixel(point):
    """Hand projection: right is -y (north is left), down is -z."""
    x, y, z = np.asarray(point, float) - CAMERA_XYZ
    return 160.0 - 160.0 * y / x, 120.0 - 160.0 * z / x


def box_corners(center, size):
    c, s = np.asarray(center, float), np.asarray(size, float) / 2
    return np.array([c + s * [i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)])


def frame_of(scene, robot=(0.0, 0.0, 0.0), camera=None):
    camera = camera or Camera()
    return camera, camera.render(scene, robot)


def test_K_matches_the_field_of_view():
    assert Camera().K == pytest.approx(np.array([[160.0, 0, 160.0], [0, 160.0, 120.0], [0, 0, 1]]))
    K = Camera(CameraConfig(width=640, height=480, fov_deg=60.0)).K
    assert K[0, 0] == pytest.approx(320.0 / math.tan(math.radians(30.0))) and K[1, 1] == K[0, 0]
    assert intrinsics(320, 240, 90.0)[0, 2] == 160.0
    camera = Camera()
    # the outermost pixel centres look half a pixel inside the ±45° edges
    edge = math.degrees(math.atan2(camera.directions[120, 319, 0], camera.directions[120, 319, 2]))
    assert edge == pytest.approx(math.degrees(math.atan(159.5 / 160.0)))
    uv, z = camera.project(np.array([[10.1, -10.0, 0.85]]), camera.pose_in_map((0, 0, 0)))
    assert uv[0] == pytest.approx([320.0, 120.0]) and z[0] == pytest.approx(10.0)


def test_camera_info_holds_K_and_H_and_K_H_projects_lidar_points_onto_their_pixels():
    scene = Scene()
    iid = scene.add_box((8.0, 1.0, 1.0), (1.0, 1.5, 1.2))
    camera, frame = frame_of(scene)
    info = camera.info(stamp=3.5)
    assert (
        isinstance(info, CameraInfo)
        and info.stamp == 3.5
        and (info.width, info.height) == (320, 240)
    )
    assert info.K == pytest.approx(camera.K)
    assert info.T_camera_lidar @ camera.config.T_lidar_camera == pytest.approx(np.eye(4))
    P = np.array([7.5, 1.0, 1.0 - 1.0, 1.0])  # the box's front face centre, in the LiDAR frame
    u, v, w = info.K @ (info.T_camera_lidar @ P)[:3]
    assert (u / w, v / w) == pytest.approx(expected_pixel([7.5, 1.0, 1.0]))
    assert frame.ids[int(v / w), int(u / w)] == iid
    assert frame.depth[int(v / w), int(u / w)] == pytest.approx(7.4, abs=0.01)


def test_a_box_in_front_gives_the_2d_box_its_projection_says():
    scene = Scene()
    center, size = (8.0, 1.0, 1.0), (1.0, 1.5, 1.2)
    iid = scene.add_box(center, size, key="crate")
    camera, frame = frame_of(scene)
    detector = Detector({iid: ("box", ["box", "crate"])}, EXACT, camera)
    out = detector.detect(frame, scene, np.random.default_rng(0), stamp=1.0)
    assert isinstance(out.message, Detections2D) and out.message.stamp == 1.0
    assert len(out.message.detections) == 1
    det, truth = out.message.detections[0], out.truth[0]
    uv = np.array([expected_pixel(c) for c in box_corners(center, size)])
    expected = (uv[:, 0].min(), uv[:, 1].min(), uv[:, 0].max(), uv[:, 1].max())
    assert det.box == pytest.approx(expected, abs=1.0)
    assert truth.instance_id == iid and truth.category == "box"
    v = truth.visible
    assert v.truncation == pytest.approx(0.0, abs=1e-9) and v.occlusion < 0.05
    assert v.visible_fraction == pytest.approx(1.0, abs=0.05)
    assert det.mask.shape == (240, 320) and det.mask.sum() == v.pixels
    assert v.depth_m == pytest.approx(7.4, abs=0.1)


def test_a_nearer_object_occludes_half_then_all_of_another():
    scene = Scene()
    far = scene.add_box((12.0, 0.0, 1.0), (1.0, 2.0, 2.0))
    cover = scene.add_box((6.0, 0.5, 1.5), (0.4, 1.0, 3.0))  # covers the far box's left half
    catalog = {far: ("box", ["box"]), cover: ("sign", ["sign"])}
    camera, frame = frame_of(scene)
    detector = Detector(catalog, EXACT, camera)
    visible = {v.instance_id: v for v in detector.visible_instances(frame, scene)}
    half = visible[far]
    assert half.visible_fraction == pytest.approx(0.5, abs=0.06)
    assert half.occlusion == pytest.approx(0.5, abs=0.06) and half.truncation == pytest.approx(0.0)
    # the visible part starts where the cover's edge projects (the optical axis: u = 160)
    assert half.box[0] == pytest.approx(160.0, abs=1.0)

    alone = Scene()
    alone_far = alone.add_box((12.0, 0.0, 1.0), (1.0, 2.0, 2.0))
    _, alone_frame = frame_of(alone)
    whole = Detector({alone_far: ("box", ["box"])}, EXACT, camera).visible_instances(
        alone_frame, alone
    )[0]
    assert whole.visible_fraction > 0.95
    assert half.p_detect < whole.p_detect
    rng = np.random.default_rng(1)
    half_score = detector.sample([half], rng).message.detections[0].score
    whole_score = detector.sample([whole], rng).message.detections[0].score
    assert half_score < whole_score - 0.2  # less visible: lower confidence

    hidden = Scene()
    hidden_far = hidden.add_box((12.0, 0.0, 1.0), (1.0, 2.0, 2.0))
    hidden.add_box((6.0, 0.0, 1.5), (0.4, 3.0, 3.0))
    _, hidden_frame = frame_of(hidden)
    hidden_detector = Detector({hidden_far: ("box", ["box"])}, EXACT, camera)
    assert hidden_detector.visible_instances(hidden_frame, hidden) == []
    assert hidden_far not in hidden_frame.ids


def test_truncated_at_the_border_box_is_clipped_and_still_detected():
    scene = Scene()
    # front face from y = 7 to 9 at 8 m from the camera: the left image edge (45°) cuts it at y = 8
    iid = scene.add_box((8.35, 8.0, 1.0), (0.5, 2.0, 2.0))
    camera, frame = frame_of(scene)
    detector = Detector({iid: ("box", ["box"])}, EXACT, camera)
    (v,) = detector.visible_instances(frame, scene)
    assert 0.3 < v.truncation < 0.55 and v.occlusion < 0.05
    assert v.visible_fraction == pytest.approx(1.0 - v.truncation, abs=0.03)
    assert v.p_detect > 0.5
    det = detector.sample([v], np.random.default_rng(0)).message.detections[0]
    assert det.box[0] == 0.0
    assert det.box[2] == pytest.approx(expected_pixel((8.6, 7.0, 0.0))[0], abs=1.0)  # back corner


def test_labels_are_drawn_from_the_paraphrase_list():
    scene = Scene()
    iid = scene.add_cylinder((6.0, 0.0), 0.4, 1.0)
    paraphrases = ["trash can", "garbage bin", "waste basket"]
    camera, frame = frame_of(scene)
    detector = Detector(
        lambda i: ("waste_basket", paraphrases) if i == iid else None, EXACT, camera
    )
    visible = detector.visible_instances(frame, scene)
    rng = np.random.default_rng(2)
    labels = [detector.sample(visible, rng).message.detections[0].label for _ in range(300)]
    counts = {p: labels.count(p) for p in paraphrases}
    assert set(labels) == set(paraphrases) and min(counts.values()) > 60


def test_miss_rate_matches_its_configuration():
    scene = Scene()
    ids = [scene.add_box((7.0, y, 1.0), (1.0, 1.0, 1.6)) for y in (-3.0, -1.0, 1.0, 3.0)]
    camera, frame = frame_of(scene)
    config = DetectorConfig(p_miss=0.2, fp_per_frame=0.0, masks=False)
    detector = Detector({i: ("box", ["box"]) for i in ids}, config, camera)
    visible = detector.visible_instances(frame, scene)
    assert len(visible) == 4 and all(v.p_detect == pytest.approx(0.8) for v in visible)
    rng = np.random.default_rng(3)
    frames = 2500
    found = sum(len(detector.sample(visible, rng).message.detections) for _ in range(frames))
    trials = frames * len(visible)
    miss_rate = 1.0 - found / trials
    assert abs(miss_rate - 0.2) < 4 * math.sqrt(0.2 * 0.8 / trials)


def test_false_positive_rate_and_vocabulary_match_the_configuration():
    vocabulary = ("fire hydrant", "post box", "bench")
    camera = Camera()
    detector = Detector({}, DetectorConfig(fp_per_frame=0.5, fp_vocabulary=vocabulary), camera)
    rng = np.random.default_rng(4)
    frames = 2000
    outs = [detector.sample([], rng) for _ in range(frames)]
    detections = [(d, t) for o in outs for d, t in zip(o.message.detections, o.truth, strict=True)]
    assert abs(len(detections) / frames - 0.5) < 4 * math.sqrt(0.5 / frames)
    assert {d.label for d, _ in detections} == set(vocabulary)
    for d, t in detections[:100]:
        assert t.instance_id is None and t.category is None
        x1, y1, x2, y2 = d.box
        assert 0.0 <= x1 < x2 <= 320.0 and 0.0 <= y1 < y2 <= 240.0
        assert 0.1 <= d.score <= 0.4
        rows, cols = np.nonzero(d.mask)
        assert rows.size > 0 and cols.min() >= math.floor(x1) and cols.max() < math.ceil(x2)


def test_tiny_objects_are_never_detected_and_background_is_ignored():
    scene = Scene()
    building = scene.add_extruded_polygon([[30, -20], [40, -20], [40, 20], [30, 20]], 10.0)
    tiny = scene.add_cylinder((20.0, 0.0), 0.1, 0.5)
    camera, frame = frame_of(scene)
    assert GROUND_ID in frame.ids and building in frame.ids
    detector = Detector(
        {tiny: ("bollard", ["bollard"])}, DetectorConfig(p_miss=0.0, fp_per_frame=0.0), camera
    )
    visible = detector.visible_instances(frame, scene)
    assert [v.instance_id for v in visible] == [tiny]
    assert visible[0].pixels < 20 and visible[0].p_detect == 0.0
    out = detector.sample(visible, np.random.default_rng(5))
    assert out.message.detections == [] and [m.instance_id for m in out.missed] == [tiny]


def test_larger_objects_score_higher_and_are_missed_less():
    scene = Scene()
    small = scene.add_box((8.0, -2.0, 0.3), (0.6, 0.6, 0.6))
    large = scene.add_box((6.0, 2.0, 0.6), (1.0, 1.0, 1.2))
    camera, frame = frame_of(scene)
    catalog = {small: ("box", ["box"]), large: ("box", ["box"])}
    detector = Detector(
        catalog, DetectorConfig(p_miss=0.0, fp_per_frame=0.0, score_noise_std=0.0), camera
    )
    visible = {v.instance_id: v for v in detector.visible_instances(frame, scene)}
    assert 20 < visible[small].pixels < 400 <= visible[large].pixels
    assert 0.0 < visible[small].p_detect < visible[large].p_detect == 1.0
    rng = np.random.default_rng(0)
    scores = {small: [], large: []}
    for _ in range(200):
        out = detector.sample(list(visible.values()), rng)
        for d, t in zip(out.message.detections, out.truth, strict=True):
            scores[t.instance_id].append(d.score)
    assert len(scores[large]) == 200
    assert len(scores[small]) == pytest.approx(200 * visible[small].p_detect, abs=30)
    assert max(scores[small]) < min(scores[large]) and min(scores[large]) > 0.9


def test_movers_appear_and_leave_and_max_range_cuts_the_view():
    scene = Scene()
    person = scene.add_mover_cylinder(0.3, 1.8, key="p1")
    far = scene.add_box((70.0, 0.0, 2.0), (1.0, 20.0, 4.0))
    camera = Camera()
    detector = Detector({person: ("person", ["person", "pedestrian"])}, EXACT, camera)
    scene.set_mover_pose(person, 5.0, 0.0)
    frame = camera.render(scene, (0, 0, 0))
    assert far not in frame.ids and NO_HIT in frame.ids  # 70 m > max_range 60 m
    assert [v.instance_id for v in detector.visible_instances(frame, scene)] == [person]
    scene.set_mover_pose(person, -5.0, 0.0)  # behind the camera
    frame = camera.render(scene, (0, 0, 0))
    assert detector.visible_instances(frame, scene) == []
    frame = camera.render(scene, (0, 0, math.pi))  # turn around
    assert [v.instance_id for v in detector.visible_instances(frame, scene)] == [person]


def test_same_seed_same_detections():
    scene = Scene()
    ids = [scene.add_box((8.0, y, 0.5), (0.8, 0.8, 1.0)) for y in (-2.0, 0.0, 2.0)]
    camera, frame = frame_of(scene)
    detector = Detector(
        {i: ("box", ["box", "crate"]) for i in ids},
        DetectorConfig(p_miss=0.3, fp_per_frame=1.0),
        camera,
    )
    a = detector.detect(frame, scene, np.random.default_rng(7))
    b = detector.detect(frame, scene, np.random.default_rng(7))
    assert [(d.label, d.score, d.box) for d in a.message.detections] == [
        (d.label, d.score, d.box) for d in b.message.detections
    ]


def test_configs_are_validated():
    with pytest.raises(ValueError):
        CameraConfig(fov_deg=180.0)
    with pytest.raises(ValueError):
        DetectorConfig(p_miss=1.5)
    with pytest.raises(ValueError):
        DetectorConfig(min_visible_fraction=0.8, full_visible_fraction=0.6)
