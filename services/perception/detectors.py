"""Open-vocabulary 2D detectors: what YOLO-World outputs (label, box, optional mask, score),
from whichever producer the configuration names.

Two producers, one interface (`Detector`):

* `SimulatorDetections` (`backend: simulator`): detections that arrive ready-made on the bus,
  from the simulator's detector model or any external detector. Perception does not trust
  them blindly: a message from another process may hold a NaN box, a box outside the image, a
  mask of the wrong size, a score of 7. Each detection is checked, repaired where that is
  unambiguous (a box partly outside the image is clipped; a label is stripped, lowercased and
  its spaces collapsed, so that "Trash  can " and "trash can" are one word) and dropped
  otherwise, with a count per reason in `counts`. Bad input never raises: one broken
  detection must not cost the frame, and one broken frame must not stop the service.
* `YoloWorldDetector` (`backend: yolo_world`): ultralytics YOLO-World on camera images. It
  loads weights only from a configured local file and never downloads: without weights,
  with a path that does not exist or without ultralytics (the optional extra `yolo`),
  constructing it raises `DetectorUnavailable` saying what to do. Nothing stands in for it:
  a perception service without a detector says so instead of publishing made-up objects.
  Its output goes through the same checks as ready-made detections.

How a shell uses either:

    detector = make_detector(settings.perception.detector)
    key = keys.camera_image if detector.needs_image else keys.camera_detections
    ...  # on each message from `key`:
    detections = detector.detect(message)   # an Image or a Detections2D, as needs_image says

YOLO-World embeds its vocabulary with the CLIP ViT-B/32 text encoder, which ultralytics
downloads on first use. To stay offline either bake the vocabulary into the weights once
(`model.set_classes(classes); model.save("campus-world.pt")`, then `classes` equal to the
baked ones or empty) or point `text_encoder` at a local copy of CLIP's `ViT-B-32.pt`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import Counter
from pathlib import Path
from typing import Any, ClassVar, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from shared.config import ConfigError
from shared.messages import Detection2D, Detections2D, Image, Message

INSTALL_HINT = "pip install 'causalnav[yolo]'"
WEIGHTS_HINT = "set perception.detector.weights to a local YOLO-World .pt file (e.g. yolov8s-worldv2.pt)"
TEXT_ENCODER_HINT = (
    "set perception.detector.text_encoder to a local CLIP ViT-B/32 checkpoint (ViT-B-32.pt), or bake "
    "the vocabulary into the weights once (model.set_classes(classes); model.save(path)) and point "
    "perception.detector.weights at that file"
)

# What a robot meets on a campus walk: one plain word per kind of thing (paraphrases are the
# detector's business; the tracker's label memory gathers them per object).
CAMPUS_VOCABULARY = (
    "person", "bicycle", "car", "bus", "truck", "motorcycle", "scooter", "stroller",
    "shopping cart", "wheelchair", "dog", "bench", "trash can", "recycling bin", "dumpster",
    "wheelie bin", "bicycle rack", "street lamp", "utility pole", "bollard", "traffic cone",
    "construction barrier", "fire hydrant", "post box", "bus stop", "street sign",
    "information board", "sandwich board", "vending machine", "parking meter", "parcel locker",
    "ticket machine", "ATM", "phone booth", "drinking fountain", "fountain", "sculpture",
    "picnic table", "cafe table", "chair", "potted plant", "planter box", "tree", "door",
    "stairs", "utility cabinet", "EV charger", "cardboard box", "suitcase",
)  # fmt: skip


class DetectorUnavailable(ConfigError):
    """The configured detector cannot run here; the message says what to do about it. A
    configuration error: the service exits with status 2 and this message."""


class DetectorSettings(BaseModel):
    """`perception.detector` in the configuration."""

    model_config = ConfigDict(extra="forbid")

    backend: Literal["simulator", "yolo_world"] = Field(
        "simulator", description="simulator: detections ready-made on the bus; yolo_world: run YOLO-World on images"
    )
    weights: Path | None = Field(None, description="local YOLO-World .pt file (never downloaded)")
    text_encoder: Path | None = Field(
        None, description="local CLIP ViT-B/32 checkpoint, needed only when `classes` differ from the weights' own"
    )
    classes: list[str] = Field(
        default_factory=lambda: list(CAMPUS_VOCABULARY),
        description="open vocabulary; empty: the classes baked into the weights",
    )
    confidence: float = Field(
        0.1, ge=0.0, le=1.0,
        description="detections scoring lower are dropped; keep it low: ByteTrack keeps tracks alive on low scores",
    )
    iou: float = Field(0.7, gt=0.0, le=1.0, description="YOLO-World's non-maximum suppression IoU")
    agnostic_nms: bool = Field(
        True, description="suppress overlapping boxes across labels: one object, one box, whichever paraphrase won"
    )
    image_size: int = Field(640, ge=32, description="YOLO-World's inference size (pixels, long side)")
    max_detections: int = Field(100, ge=1)
    device: str = Field("cpu", description="torch device for YOLO-World: cpu, cuda, cuda:0, ...")


def normalize_label(label: str) -> str:
    """Strip, lowercase and collapse runs of whitespace: "  Trash\tCan " → "trash can"."""
    return " ".join(str(label).split()).lower()


class DetectionValidator:
    """The checks every detection passes, whoever produced it; counts what it drops by reason
    (`bad_frame`, `bad_box`, `outside_image`, `bad_mask`, `empty_mask`, `bad_score`,
    `low_score`, `empty_label`, `malformed`) and what it repaired (`clipped`)."""

    def __init__(self, min_score: float = 0.0, counts: Counter[str] | None = None) -> None:
        self.min_score = min_score
        self.counts: Counter[str] = Counter() if counts is None else counts

    def validate(self, message: Detections2D) -> Detections2D:
        self.counts["frames"] += 1
        self.counts["received"] += len(message.detections)
        width, height = message.width, message.height
        if not (isinstance(width, int) and isinstance(height, int) and width > 0 and height > 0):
            self.counts["bad_frame"] += len(message.detections)
            return message.model_copy(update={"detections": []})
        kept: list[Detection2D] = []
        for detection in message.detections:
            try:
                checked = self._check(detection, width, height)
            except Exception:  # a detection built without validation: anything can be wrong
                checked = "malformed"
            if isinstance(checked, str):
                self.counts[checked] += 1
            else:
                kept.append(checked)
        self.counts["kept"] += len(kept)
        return message.model_copy(update={"detections": kept})

    def _check(self, d: Detection2D, width: int, height: int) -> Detection2D | str:
        box = tuple(float(v) for v in d.box)
        if len(box) != 4 or not all(math.isfinite(v) for v in box):
            return "bad_box"
        x1, y1, x2, y2 = box
        if x2 <= x1 or y2 <= y1:
            return "bad_box"
        cx1, cy1 = min(max(x1, 0.0), float(width)), min(max(y1, 0.0), float(height))
        cx2, cy2 = min(max(x2, 0.0), float(width)), min(max(y2, 0.0), float(height))
        if cx2 - cx1 <= 0.0 or cy2 - cy1 <= 0.0:
            return "outside_image"
        score = float(d.score)
        if not (math.isfinite(score) and 0.0 <= score <= 1.0):
            return "bad_score"
        if score < self.min_score:
            return "low_score"
        mask = d.mask
        if mask is not None:
            if not isinstance(mask, np.ndarray) or mask.shape != (height, width):
                return "bad_mask"
            if not mask.any():
                return "empty_mask"
        label = normalize_label(d.label)
        if not label:
            return "empty_label"
        clipped = (cx1, cy1, cx2, cy2)
        if clipped != box:
            self.counts["clipped"] += 1
        return Detection2D(label=label, score=score, box=clipped, mask=mask, track_id=None)


class Detector(ABC):
    """Produces open-vocabulary detections. `needs_image` says what `detect` takes: an `Image`
    (subscribe to the camera image) or a `Detections2D` (subscribe to ready-made detections).
    `counts` holds what was dropped or repaired, by reason, for the health report."""

    needs_image: ClassVar[bool]
    input_type: ClassVar[type[Message]]

    def __init__(self) -> None:
        self.counts: Counter[str] = Counter()

    @abstractmethod
    def detect(self, message: Any) -> Detections2D:
        """Detections for one camera frame, stamped with the frame's stamp."""


class SimulatorDetections(Detector):
    """Ready-made detections from the bus, checked and normalised (see the module docstring)."""

    needs_image = False
    input_type = Detections2D

    def __init__(self, settings: DetectorSettings | None = None) -> None:
        super().__init__()
        settings = settings or DetectorSettings()
        self._validator = DetectionValidator(settings.confidence, self.counts)

    def detect(self, message: Detections2D) -> Detections2D:
        if not isinstance(message, Detections2D):
            raise TypeError(f"SimulatorDetections takes Detections2D, not {type(message).__name__}")
        return self._validator.validate(message)


def _numpy(value: Any) -> np.ndarray:
    """A torch tensor (any device) or an array-like as a numpy array."""
    if hasattr(value, "detach"):
        value = value.detach()
    if hasattr(value, "cpu"):
        value = value.cpu()
    if hasattr(value, "numpy"):
        return np.asarray(value.numpy())
    return np.asarray(value)


def detections_from_result(result: Any, stamp: float = 0.0, frame: str = "camera") -> Detections2D:
    """One ultralytics `Results` (of one image) as Detections2D, unchecked: boxes `.boxes.xyxy`
    in original-image pixels, scores `.boxes.conf`, class indices `.boxes.cls` into `.names`
    (a dict or a list), masks `.masks.data` (N, H, W) if a segmentation model made them. A mask
    not at the image's size (predicted without `retina_masks`, so letterboxed) is left out
    rather than misplaced; the box stays."""
    height, width = (int(v) for v in result.orig_shape[:2])
    names = result.names
    detections: list[Detection2D] = []
    boxes = result.boxes
    if boxes is not None and len(boxes) > 0:
        xyxy = _numpy(boxes.xyxy).reshape(-1, 4).astype(float)
        conf = _numpy(boxes.conf).reshape(-1).astype(float)
        cls = _numpy(boxes.cls).reshape(-1).astype(int)
        masks = None
        if getattr(result, "masks", None) is not None:
            data = _numpy(result.masks.data)
            if data.ndim == 3 and data.shape[1:] == (height, width) and len(data) == len(xyxy):
                masks = data > 0.5
        for k in range(len(xyxy)):
            c = int(cls[k])
            label = names.get(c, str(c)) if isinstance(names, dict) else (names[c] if 0 <= c < len(names) else str(c))
            detections.append(
                Detection2D(
                    label=normalize_label(label),
                    score=float(conf[k]),
                    box=tuple(float(v) for v in xyxy[k]),
                    mask=None if masks is None else masks[k],
                )
            )
    return Detections2D(stamp=stamp, frame=frame, width=width, height=height, detections=detections)


def _vocabulary(classes: list[str]) -> list[str]:
    """Normalised, without empties and repeats, in the given order."""
    return list(dict.fromkeys(label for label in (normalize_label(c) for c in classes) if label))


class YoloWorldDetector(Detector):
    """ultralytics YOLO-World on camera images, from local weights only (see the module
    docstring). Raises `DetectorUnavailable` if it cannot run here."""

    needs_image = True
    input_type = Image

    def __init__(self, settings: DetectorSettings) -> None:
        super().__init__()
        self.settings = settings
        if settings.weights is None:
            raise DetectorUnavailable(f"no YOLO-World weights configured: {WEIGHTS_HINT}; nothing is downloaded")
        weights = Path(settings.weights).expanduser()
        if not weights.is_file():
            raise DetectorUnavailable(f"YOLO-World weights {weights} do not exist: {WEIGHTS_HINT}")
        try:
            from ultralytics import YOLOWorld
        except ImportError as exc:
            raise DetectorUnavailable(
                f"ultralytics is not installed ({exc}); YOLO-World needs the optional extra: {INSTALL_HINT}"
            ) from exc
        try:
            self.model = YOLOWorld(str(weights))
        except Exception as exc:
            raise DetectorUnavailable(f"could not load YOLO-World weights {weights}: {exc}") from exc
        names = self.model.names
        baked = _vocabulary(list(names.values()) if isinstance(names, dict) else list(names))
        wanted = _vocabulary(settings.classes)
        if wanted and wanted != baked:
            self._set_vocabulary(wanted, settings.text_encoder)
        self.classes = wanted or baked
        self._validator = DetectionValidator(settings.confidence, self.counts)

    def _set_vocabulary(self, classes: list[str], text_encoder: Path | None) -> None:
        """Embed the vocabulary with a local CLIP ViT-B/32 (ultralytics would download one)."""
        if text_encoder is None or not Path(text_encoder).expanduser().is_file():
            where = "none is configured" if text_encoder is None else f"{text_encoder} does not exist"
            raise DetectorUnavailable(
                f"the vocabulary differs from the one in the weights and needs the CLIP text encoder, but {where}: "
                f"{TEXT_ENCODER_HINT}"
            )
        try:
            import clip  # noqa: F401  (ultralytics' text model would pip-install it if missing)
            from ultralytics.nn.text_model import CLIP
        except ImportError as exc:
            raise DetectorUnavailable(
                f"the CLIP package is missing ({exc}): pip install git+https://github.com/ultralytics/CLIP.git"
            ) from exc
        try:
            # clip.load accepts a checkpoint path; with clip_model set, set_classes uses it
            self.model.model.clip_model = CLIP(str(Path(text_encoder).expanduser()), "cpu")
            self.model.set_classes(list(classes))
        except Exception as exc:
            raise DetectorUnavailable(f"could not embed the vocabulary with {text_encoder}: {exc}") from exc

    def detect(self, image: Image) -> Detections2D:
        if not isinstance(image, Image):
            raise TypeError(f"YoloWorldDetector takes Image, not {type(image).__name__}")
        rgb = image.rgb
        if rgb.size == 0:
            self.counts["bad_image"] += 1
            return Detections2D(stamp=image.stamp, frame=image.frame, width=max(rgb.shape[1], 1), height=max(rgb.shape[0], 1))
        s = self.settings
        bgr = np.ascontiguousarray(rgb[..., ::-1])  # ultralytics reads numpy images as OpenCV BGR
        results = self.model.predict(
            bgr, conf=s.confidence, iou=s.iou, imgsz=s.image_size, max_det=s.max_detections,
            agnostic_nms=s.agnostic_nms, retina_masks=True, device=s.device, verbose=False,
        )  # fmt: skip
        return self._validator.validate(detections_from_result(results[0], stamp=image.stamp, frame=image.frame))


def make_detector(settings: DetectorSettings | None = None) -> Detector:
    """The detector that `settings.backend` names (pydantic has already refused other names)."""
    settings = settings or DetectorSettings()
    if settings.backend == "simulator":
        return SimulatorDetections(settings)
    if settings.backend == "yolo_world":
        return YoloWorldDetector(settings)
    raise ValueError(f"unknown detector backend {settings.backend!r}")  # only via model_construct
