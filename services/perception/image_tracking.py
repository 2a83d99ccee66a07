"""2D multi-object tracking of open-vocabulary detections: one stable id per object across
camera frames (paper eq. 1–2), and per id the labels the detector has given it.

Association is ByteTrack (`trackers.ByteTrackTracker`): a constant-velocity Kalman filter per
box, then IoU matching in two stages, the confident detections first and the low-score ones
after, to keep tracks alive through a partly occluded, blurred or distant object instead of
dropping them at the detector's threshold. A track gets an id once it has been seen
`minimum_consecutive_frames` frames in a row (until then its detections carry `track_id`
None) and survives `lost_track_buffer` unseen (trackers' unit: frames at 30 fps, i.e.
`lost_track_buffer / 30` seconds, counted in seconds because every update passes the frame's
`stamp`: a dropped camera frame is a longer Kalman step, not a missed detection).

Labels do not take part in ByteTrack's association, on purpose: an open-vocabulary detector
names one object differently from frame to frame ("car", "vehicle"), and tracking per label
would cut that object into several tracks. But class-agnostic IoU matching lets a track jump
onto a neighbour when its own object vanishes: on simulator frames a person's track went on
with the car the person walked past. So labels check the result instead: a detection whose
label the track has never been given *and* whose box has another shape than the track's last
box (width, height or width-to-height ratio off by more than `relabel_size_ratio`) is another
object, and the track goes on under a new id (`splits` counts them). The ratio of the sides is
there because width and height alone miss a car cut short by the image edge or by the person in
front of it: its box can be within 2× of a pedestrian's both ways and still twice as wide for
its height (26 × 34 px against 14 × 38 on simulator frames). A paraphrase alone never splits: it keeps the
box's shape; and a label the track already has never splits either. (Box overlap is no test
here: a far pedestrian's box is a few pixels wide and its IoU with itself a frame later is
often below 0.3, as low as a person's box against a car's.)

Each track's label memory counts the labels it has been given (its paraphrases) since it got
its id (a tentative track's labels are not kept): `labels(id)` most frequent first, `label(id)`
the most frequent. The memory of a track is forgotten when the track ends, and holds at most
`label_memory` distinct labels per track (the rarest go first): bounded on any input.

ByteTrack returns detections in its own order, so each detection carries its index through
`sv.Detections.data` and comes back to its place. Ids are this tracker's own, mapped from
ByteTrack's: they start at 1 and never repeat within one `ImageTracker`, across splits and
`reset()` too.

Pure: detections in, the same detections with ids out; time only from the messages' stamps.
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
import supervision as sv
from trackers import ByteTrackTracker

from shared.messages import Detections2D


@dataclass
class ImageTrackerConfig:
    lost_track_buffer: int = 30  # 30-fps frames (trackers' unit): 30 → an unseen track lives 1 s
    frame_rate: float = 10.0  # nominal camera rate: elapsed seconds × rate = Kalman steps
    track_activation_threshold: float = 0.5  # a detection this confident may start a track
    high_conf_det_threshold: float = 0.5  # first association stage at or above; second below
    minimum_iou_threshold: float = 0.1  # a match needs at least this overlap with the prediction
    minimum_consecutive_frames: int = 2  # frames in a row before a track gets an id
    # a label new to a track, on a box whose width, height or width-to-height ratio is off from
    # the track's last box by more than this factor: another object the track jumped onto, given
    # a new id
    relabel_size_ratio: float = 2.0
    label_memory: int = 16  # distinct labels remembered per track

    def __post_init__(self) -> None:
        if self.lost_track_buffer < 0 or not self.frame_rate > 0:
            raise ValueError("need lost_track_buffer >= 0 and frame_rate > 0")
        if self.minimum_consecutive_frames < 1 or self.label_memory < 1:
            raise ValueError("need minimum_consecutive_frames >= 1 and label_memory >= 1")

    @property
    def lost_track_s(self) -> float:
        return self.lost_track_buffer / 30.0


def _size_ratio(a: np.ndarray, b: np.ndarray) -> float:
    """How much two boxes differ in shape: the largest of their width, height and
    width-to-height ratios (>= 1)."""
    wa, ha, wb, hb = a[2] - a[0], a[3] - a[1], b[2] - b[0], b[3] - b[1]
    if min(wa, ha, wb, hb) <= 0.0:
        return math.inf
    aspect = (wa * hb) / (ha * wb)
    return float(max(wa / wb, wb / wa, ha / hb, hb / ha, aspect, 1.0 / aspect))


class ImageTracker:
    def __init__(self, config: ImageTrackerConfig | None = None) -> None:
        self.config = config or ImageTrackerConfig()
        self._tracker = self._new_tracker()
        self._ids: dict[int, int] = {}  # ByteTrack's id → ours
        self._labels: dict[int, Counter[str]] = {}  # our id → labels given
        self._next_id = 1
        self.stamp: float | None = None
        self.splits = 0  # tracks cut in two because they jumped onto another object

    def _new_tracker(self) -> ByteTrackTracker:
        c = self.config
        return ByteTrackTracker(
            lost_track_buffer=c.lost_track_buffer,
            frame_rate=c.frame_rate,
            track_activation_threshold=c.track_activation_threshold,
            minimum_consecutive_frames=c.minimum_consecutive_frames,
            minimum_iou_threshold=c.minimum_iou_threshold,
            high_conf_det_threshold=c.high_conf_det_threshold,
        )

    def reset(self) -> None:
        """Forget every track (a new episode, a jump back in time); later ids stay new ones."""
        self._tracker = self._new_tracker()
        self._ids.clear()
        self._labels.clear()
        self.stamp = None

    def update(self, detections: Detections2D) -> Detections2D:
        """The frame's detections, in their order, with `track_id` set where a confirmed track
        took them (None where not yet). Stamps must increase (`reset()` to go back)."""
        stamp = float(detections.stamp)
        if not math.isfinite(stamp):
            raise ValueError(f"detections stamp {stamp} is not finite")
        if self.stamp is not None and stamp <= self.stamp:
            raise ValueError(f"detections stamp {stamp} is not after the last one ({self.stamp})")
        self.stamp = stamp
        dets = detections.detections
        n = len(dets)
        boxes = np.array([d.box for d in dets], dtype=np.float64).reshape(n, 4)
        scores = np.array([d.score for d in dets], dtype=np.float32)
        last = {t.tracker_id: t.get_state_bbox() for t in self._tracker.tracks if t.tracker_id >= 0}
        out = self._tracker.update(
            sv.Detections(xyxy=boxes, confidence=scores, data={"index": np.arange(n)}), timestamp=stamp
        )
        ids: list[int | None] = [None] * n
        if len(out) > 0:
            for index, bt_id in zip(out.data["index"].tolist(), out.tracker_id.tolist(), strict=True):
                if bt_id >= 0:
                    ids[index] = self._our_id(bt_id, dets[index].label, boxes[index], last.get(bt_id))
        alive = {t.tracker_id for t in self._tracker.tracks if t.tracker_id >= 0}
        self._ids = {bt_id: ours for bt_id, ours in self._ids.items() if bt_id in alive}
        kept = set(self._ids.values())
        self._labels = {ours: counts for ours, counts in self._labels.items() if ours in kept}
        tracked = [d.model_copy(update={"track_id": i}) for d, i in zip(dets, ids, strict=True)]
        return detections.model_copy(update={"detections": tracked})

    def _our_id(self, bt_id: int, label: str, box: np.ndarray, last_box: np.ndarray | None) -> int:
        """Our id for a detection ByteTrack gave to its track `bt_id`, and its label noted. A
        label the track was never given, on a box of another shape than the track's last one,
        is another object the track jumped onto (a person's track onto the car it walked past):
        the track goes on under a new id. A paraphrase alone does not change a box's shape."""
        ours = self._ids.get(bt_id)
        if ours is not None and label not in self._labels.get(ours, ()) and last_box is not None:
            if _size_ratio(box, last_box) > self.config.relabel_size_ratio:
                ours = None
                self.splits += 1
        if ours is None:
            ours = self._ids[bt_id] = self._next_id
            self._next_id += 1
        self._remember(ours, label)
        return ours

    def _remember(self, track_id: int, label: str) -> None:
        counts = self._labels.setdefault(track_id, Counter())
        if label not in counts and len(counts) >= self.config.label_memory:
            del counts[min(counts, key=counts.__getitem__)]  # the rarest (the oldest of ties)
        counts[label] += 1

    @property
    def track_ids(self) -> set[int]:
        """Ids of the confirmed tracks alive now, seen this frame or not."""
        return {self._ids[t.tracker_id] for t in self._tracker.tracks if t.tracker_id in self._ids}

    def label_counts(self, track_id: int) -> dict[str, int]:
        """How often each label was given to the track, most frequent first; {} if none."""
        return dict(self._labels.get(track_id, Counter()).most_common())

    def labels(self, track_id: int) -> list[str]:
        """The labels the track has been given, most frequent first; [] for an unknown id."""
        return list(self.label_counts(track_id))

    def label(self, track_id: int) -> str | None:
        """The track's most frequent label (the first given among equals); None if unknown."""
        labels = self.labels(track_id)
        return labels[0] if labels else None
