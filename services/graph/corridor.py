"""Which object observations belong to things that move: the spatial-temporal corridor filter
(paper eq. 6–7) and, for comparison, the plain velocity-threshold filter it improves on.

A mover track's **corridor** is its history of boxes with their times (`MoverTrack.history`,
accumulated here beyond the tracker's short window). A track whose box centre moved more than
`displacement_m` within any `k_steps` consecutive entries is **dynamic**, and from then on its
whole corridor, the boxes from before it moved included, is excluded from the graph: a car
that stood at a crossing and then drove off takes its "parked car" node with it. A corridor
is forgotten `memory_s` after its last box.

The **velocity filter** excludes only the current box of a track faster than `speed_mps`: it
keeps the node an intermittent mover left behind while it stood still — the false node the
corridor filter removes.

Pure: mover tracks in, membership answers out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from shared.messages import Box3D, MoverTracks, StampedBox


def inside(box: Box3D, x: float, y: float, margin_m: float = 0.0) -> bool:
    """(x, y) within the box's footprint grown by `margin_m` on every side."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = x - box.center.x, y - box.center.y
    along, across = c * dx + s * dy, -s * dx + c * dy
    return abs(along) <= box.size.x / 2 + margin_m and abs(across) <= box.size.y / 2 + margin_m


@dataclass
class CorridorConfig:
    k_steps: int = 5  # displacement is measured over this many consecutive boxes
    displacement_m: float = 1.0  # more than this within k steps: the track is dynamic
    margin_m: float = 0.3  # a node this close outside a corridor box is still in it
    memory_s: float = 120.0  # corridors of tracks unseen this long are forgotten
    max_boxes: int = 600  # per corridor (a minute at 10 Hz)


@dataclass
class Corridor:
    boxes: list[StampedBox] = field(default_factory=list)
    dynamic: bool = False
    last_seen: float = -math.inf


class CorridorFilter:
    def __init__(self, config: CorridorConfig | None = None) -> None:
        self.config = config or CorridorConfig()
        self.corridors: dict[int, Corridor] = {}

    def update(self, tracks: MoverTracks) -> list[int]:
        """Take a MoverTracks message; returns the ids of tracks that became dynamic now."""
        c = self.config
        turned = []
        for track in tracks.tracks:
            corridor = self.corridors.setdefault(track.track_id, Corridor())
            newest = corridor.boxes[-1].stamp if corridor.boxes else -math.inf
            new = [b for b in track.history if b.stamp > newest] or (
                [] if track.history else [StampedBox(stamp=tracks.stamp, box=track.box)])
            corridor.boxes.extend(new)
            del corridor.boxes[:-c.max_boxes]
            corridor.last_seen = tracks.stamp
            if not corridor.dynamic and new and self._moved(corridor.boxes, len(new)):
                corridor.dynamic = True
                turned.append(track.track_id)
        for track_id in [t for t, cor in self.corridors.items() if tracks.stamp - cor.last_seen > c.memory_s]:
            del self.corridors[track_id]
        return turned

    def _moved(self, boxes: list[StampedBox], new: int) -> bool:
        """Whether a window of k steps ending at one of the `new` boxes spans > displacement_m."""
        k, limit = self.config.k_steps, self.config.displacement_m
        centres = [(b.box.center.x, b.box.center.y) for b in boxes[-(new + k):]]
        for j in range(max(1, len(centres) - new), len(centres)):
            if any(math.dist(centres[i], centres[j]) > limit for i in range(max(0, j - k), j)):
                return True
        return False

    def excludes(self, x: float, y: float) -> bool:
        """Whether a node at (x, y) lies in the corridor of a dynamic track."""
        m = self.config.margin_m
        return any(cor.dynamic and any(inside(b.box, x, y, m) for b in cor.boxes) for cor in self.corridors.values())


@dataclass
class VelocityConfig:
    speed_mps: float = 0.5
    margin_m: float = 0.3


class VelocityFilter:
    """The baseline: only what moves now, where it is now."""

    def __init__(self, config: VelocityConfig | None = None) -> None:
        self.config = config or VelocityConfig()
        self._moving: list[Box3D] = []

    def update(self, tracks: MoverTracks) -> None:
        self._moving = [t.box for t in tracks.tracks if math.hypot(t.velocity.x, t.velocity.y) > self.config.speed_mps]

    def excludes(self, x: float, y: float) -> bool:
        return any(inside(box, x, y, self.config.margin_m) for box in self._moving)
