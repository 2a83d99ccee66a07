"""The detector interface: ready-made detections checked and normalised, YOLO-World refusing
to start without what it needs, its result converter, and the factory."""

from __future__ import annotations

import sys
import types
from types import SimpleNamespace

import numpy as np
import pytest
from pydantic import ValidationError

from services.perception.detectors import (
    CAMPUS_VOCABULARY,
    DetectorSettings,
    DetectorUnavailable,
    SimulatorDetections,
    YoloWorldDetector,
    detections_from_result,
    make_detector,
    normalize_label,
)
from shared.messages import Detection2D, Detections2D, Image

W, H = 320, 240


def mask(box=(10, 10, 50, 60), shape=(H, W)):
    m = np.zeros(shape, bool)
    x1, y1, x2, y2 = box
    m[y1:y2, x1:x2] = True
    return m


def d(label="person", score=0.8, box=(10.0, 10.0, 50.0, 60.0), m=None):
    return Detection2D(label=label, score=score, box=box, mask=m)


def frame(*detections, stamp=1.5):
    return Detections2D(stamp=stamp, width=W, height=H, detections=list(detections))


def test_good_detections_pass_with_their_labels_normalised():
    detector = SimulatorDetections()
    out = detector.detect(frame(d("  Trash\tCAN  ", m=mask()), d("car", 0.3, (100.0, 50.0, 200.0, 120.0))))
    assert out.stamp == 1.5 and (out.width, out.height) == (W, H)
    assert [x.label for x in out.detections] == ["trash can", "car"]
    assert out.detections[0].mask is not None and out.detections[0].mask.sum() == 40 * 50
    assert out.detections[1].box == (100.0, 50.0, 200.0, 120.0)
    assert detector.counts["kept"] == 2 and detector.counts["received"] == 2


@pytest.mark.parametrize(
    "bad, reason",
    [
        (d(box=(float("nan"), 10.0, 50.0, 60.0)), "bad_box"),
        (d(box=(10.0, 10.0, float("inf"), 60.0)), "bad_box"),
        (d(box=(50.0, 10.0, 10.0, 60.0)), "bad_box"),  # inverted
        (d(box=(10.0, 60.0, 50.0, 60.0)), "bad_box"),  # no height
        (d(box=(400.0, 10.0, 450.0, 60.0)), "outside_image"),
        (d(box=(-80.0, -50.0, -10.0, -5.0)), "outside_image"),
        (d(m=mask(shape=(H // 2, W // 2))), "bad_mask"),
        (d(m=np.zeros((H, W), bool)), "empty_mask"),
        (d(score=1.5), "bad_score"),
        (d(score=-0.1), "bad_score"),
        (d(score=float("nan")), "bad_score"),
        (d(score=0.05), "low_score"),  # below the default confidence (0.1)
        (d(label="   "), "empty_label"),
        (Detection2D.model_construct(label="x", score=0.5, box=(1.0, 2.0, 3.0), mask=None, track_id=None), "bad_box"),
        (Detection2D.model_construct(label="x", score="high", box=(1.0, 2.0, 3.0, 4.0), mask=None, track_id=None), "malformed"),
    ],
)
def test_each_kind_of_bad_detection_is_dropped_and_counted(bad, reason):
    detector = SimulatorDetections()
    out = detector.detect(frame(d("good"), bad, d("also good", box=(60.0, 60.0, 90.0, 99.0))))
    assert [x.label for x in out.detections] == ["good", "also good"]
    assert detector.counts[reason] == 1
    assert detector.counts["kept"] == 2 and detector.counts["received"] == 3


def test_boxes_partly_outside_are_clipped_not_dropped():
    detector = SimulatorDetections()
    out = detector.detect(frame(d(box=(-10.0, 5.0, 50.0, 300.0)), d(box=(300.0, -4.0, 330.5, 20.0))))
    assert [x.box for x in out.detections] == [(0.0, 5.0, 50.0, float(H)), (300.0, 0.0, float(W), 20.0)]
    assert detector.counts["clipped"] == 2


def test_a_frame_of_impossible_size_drops_everything_without_raising():
    detector = SimulatorDetections()
    out = detector.detect(Detections2D(width=0, height=H, detections=[d(), d()]))
    assert out.detections == [] and detector.counts["bad_frame"] == 2


def test_ready_made_track_ids_are_cleared_the_tracker_gives_ids():
    out = SimulatorDetections().detect(frame(Detection2D(label="car", score=0.9, box=(1, 1, 9, 9), track_id=7)))
    assert out.detections[0].track_id is None


def test_the_wrong_message_type_is_a_programming_error():
    with pytest.raises(TypeError):
        SimulatorDetections().detect(Image(rgb=np.zeros((4, 4, 3), np.uint8)))


def test_normalize_label():
    assert normalize_label("  Parked \n  CAR ") == "parked car"
    assert normalize_label("") == ""


# --- YOLO-World: what it needs, and what it says when missing ------------------------------


def test_yolo_world_without_weights_says_what_to_set():
    with pytest.raises(DetectorUnavailable, match=r"set perception\.detector\.weights to a local YOLO-World \.pt"):
        YoloWorldDetector(DetectorSettings(backend="yolo_world"))


def test_yolo_world_with_a_missing_file_names_it(tmp_path):
    missing = tmp_path / "nowhere" / "yolov8s-worldv2.pt"
    with pytest.raises(DetectorUnavailable, match="do not exist") as info:
        YoloWorldDetector(DetectorSettings(backend="yolo_world", weights=missing))
    assert str(missing) in str(info.value)


def test_yolo_world_without_ultralytics_names_the_extra(tmp_path, monkeypatch):
    weights = tmp_path / "yolov8s-worldv2.pt"
    weights.write_bytes(b"not really weights")
    monkeypatch.setitem(sys.modules, "ultralytics", None)  # import fails, installed or not
    with pytest.raises(DetectorUnavailable, match=r"ultralytics is not installed.*pip install 'causalnav\[yolo\]'"):
        YoloWorldDetector(DetectorSettings(backend="yolo_world", weights=weights))


class FakeTensor:
    """Enough of a torch tensor for the converter: detach().cpu().numpy()."""

    def __init__(self, array):
        self.array = np.asarray(array)

    def detach(self):
        return self

    def cpu(self):
        return self

    def numpy(self):
        return self.array


class FakeBoxes:
    """`Results.boxes`: xyxy, conf, cls (tensors or arrays), and a length."""

    def __init__(self, xyxy, conf, cls, wrap):
        self.n = len(conf)
        self.xyxy = wrap(np.asarray(xyxy, np.float32).reshape(-1, 4))
        self.conf = wrap(np.asarray(conf, np.float32))
        self.cls = wrap(np.asarray(cls, np.float32))

    def __len__(self):
        return self.n


def fake_result(xyxy, conf, cls, names, masks=None, shape=(H, W), tensors=True):
    """The parts of an ultralytics `Results` the converter reads."""
    wrap = FakeTensor if tensors else np.asarray
    result = SimpleNamespace(orig_shape=shape, names=names, boxes=FakeBoxes(xyxy, conf, cls, wrap), masks=None)
    if masks is not None:
        result.masks = SimpleNamespace(data=wrap(np.asarray(masks, np.float32)))
    return result


def test_converter_turns_an_ultralytics_result_into_detections():
    masks = np.stack([mask((10, 20, 40, 80)), mask((100, 50, 200, 120))]).astype(np.float32)
    result = fake_result([[10, 20, 40, 80], [100.5, 50, 200, 120]], [0.9, 0.4], [2, 0], {0: "Trash Can", 2: "person"}, masks)
    out = detections_from_result(result, stamp=3.0)
    assert (out.stamp, out.width, out.height) == (3.0, W, H)
    assert [x.label for x in out.detections] == ["person", "trash can"]
    assert out.detections[0].box == (10.0, 20.0, 40.0, 80.0) and out.detections[1].box == (100.5, 50.0, 200.0, 120.0)
    assert out.detections[0].score == pytest.approx(0.9) and out.detections[1].score == pytest.approx(0.4)
    assert out.detections[0].mask.dtype == bool and out.detections[0].mask.sum() == 30 * 60
    assert all(x.track_id is None for x in out.detections)


def test_converter_without_masks_with_list_names_and_letterboxed_masks():
    plain = detections_from_result(fake_result([[1, 2, 3, 4]], [0.5], [1], ["a", "b"], tensors=False))
    assert plain.detections[0].label == "b" and plain.detections[0].mask is None
    letterboxed = fake_result([[1, 2, 3, 4]], [0.5], [0], ["a"], masks=np.ones((1, 160, 160)))
    assert detections_from_result(letterboxed).detections[0].mask is None  # left out, not misplaced
    empty = detections_from_result(fake_result(np.zeros((0, 4)), [], [], {}))
    assert empty.detections == [] and (empty.width, empty.height) == (W, H)


def install_fake_ultralytics(monkeypatch, names):
    """A stand-in for the ultralytics package, to check how the detector drives it: what it
    passes to predict, and when it asks for the text encoder. Not a detector."""
    calls = SimpleNamespace(predict=[], set_classes=[])

    class YOLOWorld:
        def __init__(self, path):
            calls.path = path
            self.names = dict(enumerate(names))
            self.model = SimpleNamespace()

        def set_classes(self, classes):
            calls.set_classes.append(list(classes))
            self.names = dict(enumerate(classes))

        def predict(self, image, **kwargs):
            calls.predict.append((image.copy(), kwargs))
            return [fake_result([[5, 5, 25, 45]], [0.7], [0], self.names, shape=image.shape[:2])]

    module = types.ModuleType("ultralytics")
    module.YOLOWorld = YOLOWorld
    monkeypatch.setitem(sys.modules, "ultralytics", module)
    return calls


def test_yolo_world_uses_baked_vocabulary_and_passes_bgr_to_predict(tmp_path, monkeypatch):
    weights = tmp_path / "campus-world.pt"
    weights.write_bytes(b"x")
    calls = install_fake_ultralytics(monkeypatch, ["person", "bench"])
    detector = make_detector(DetectorSettings(backend="yolo_world", weights=weights, classes=["Person", "bench"], confidence=0.2))
    assert detector.needs_image and calls.path == str(weights) and calls.set_classes == []
    rgb = np.zeros((48, 64, 3), np.uint8)
    rgb[..., 0] = 255  # red
    out = detector.detect(Image(stamp=2.0, rgb=rgb))
    image, kwargs = calls.predict[0]
    assert image[0, 0].tolist() == [0, 0, 255]  # BGR
    assert kwargs["conf"] == 0.2 and kwargs["verbose"] is False and kwargs["agnostic_nms"] is True
    assert out.stamp == 2.0 and (out.width, out.height) == (64, 48)
    assert [(x.label, x.box) for x in out.detections] == [("person", (5.0, 5.0, 25.0, 45.0))]


def test_yolo_world_with_a_new_vocabulary_needs_a_local_text_encoder(tmp_path, monkeypatch):
    weights = tmp_path / "yolov8s-worldv2.pt"
    weights.write_bytes(b"x")
    install_fake_ultralytics(monkeypatch, ["person", "bicycle"])  # the weights' own vocabulary
    with pytest.raises(DetectorUnavailable, match=r"perception\.detector\.text_encoder"):
        YoloWorldDetector(DetectorSettings(backend="yolo_world", weights=weights))  # campus vocabulary
    with pytest.raises(DetectorUnavailable, match="does not exist"):
        YoloWorldDetector(DetectorSettings(backend="yolo_world", weights=weights, text_encoder=tmp_path / "ViT-B-32.pt"))
    detector = YoloWorldDetector(DetectorSettings(backend="yolo_world", weights=weights, classes=[]))
    assert detector.classes == ["person", "bicycle"]  # empty classes: the weights' own


# --- settings and factory -----------------------------------------------------------------


def test_factory_chooses_by_name_and_rejects_unknown_names():
    assert isinstance(make_detector(), SimulatorDetections)
    simulator = make_detector(DetectorSettings.model_validate({"backend": "simulator"}))
    assert isinstance(simulator, SimulatorDetections) and not simulator.needs_image
    assert simulator.input_type is Detections2D
    with pytest.raises(DetectorUnavailable):
        make_detector(DetectorSettings.model_validate({"backend": "yolo_world"}))
    with pytest.raises(ValidationError):
        DetectorSettings.model_validate({"backend": "detectron"})
    with pytest.raises(ValidationError):
        DetectorSettings.model_validate({"backend": "simulator", "wieghts": "typo.pt"})


def test_default_settings():
    s = DetectorSettings()
    assert s.backend == "simulator" and s.weights is None and s.device == "cpu"
    assert s.classes == list(CAMPUS_VOCABULARY) and "person" in s.classes and "bench" in s.classes
