"""Which object observations belong to things that move: the spatial-temporal corridor filter
(paper eq. 6–7) and, for comparison, the plain velocity-threshold filter it improves on.

A mover track's **corridor** is its history of boxes with their times (`MoverTrack.history`,
accumulated here beyond the tracker's short window). A track whose box centre moved more than
`displacement_m` within any `k_steps` consecutive entries is **dynamic**, and from then on its
whole corridor, the boxes from before it moved included, is excluded from the graph: a car
that stood at a crossing and then drove off takes its "parked car" node with it. A corridor
is forgotten `memory_s` after its last box.

An unnamed corridor keeps what is seen out only where its mover is now (its boxes of the last
`exclude_recent_s`): its older boxes took out the nodes mapped there when it turned dynamic,
and what is seen there later, the mover gone, is something else that stands there. Unnamed
tracks are where the LiDAR's mistakes are: a track hops now and then (the cluster of a
sandwich board merges with a car driving off beside it, and the board's track follows the
car), so the corridor starts on the board, which, seen again a second later, must not stay
out of the graph for two minutes; a wall the LiDAR sees a piece of slides along as the robot
drives past, a corridor along the ATM in it. A named corridor keeps its kind out along all
of it (a car seen again where a car stood before it drove off, its track lost and found).

A track whose box's top jumps (by more than `restart_top_m` and `restart_top_ratio` of the
taller: a 0.6 m cafe table's cluster merged with a street lamp or a walker beside it, 1.7 m,
and split again) is another thing from then on: its corridor starts again at that box, its
older boxes and names dropped. A rigid mover keeps its height; a table's track named after
the table (perception names a track after the camera object on it) whose box slid 1 m as a
walker's cluster joined and left it turned dynamic, and its two minutes of boxes over the
table took the table out of the graph: in the changed world, whose new objects were first
seen in the episodes (none restored), 16 static objects went so in 16 episodes, and the goals
for them found the places beside them.

A corridor that all lies within its own track's box, the track standing still, was no mover's:
a 2 m barrier the LiDAR first sees in pieces (one end, then the middle, each its own cluster
and each the same track) seems to move 1 m in a second, and is then seen whole, standing, its
box covering every place it "moved" through. Such a corridor stops being dynamic (its boxes
are dropped but the last, so what the thing does from now on decides anew) and what is seen
there is mapped again.

The **velocity filter** excludes only the current box of a track faster than `speed_mps`: it
keeps the node an intermittent mover left behind while it stood still — the false node the
corridor filter removes.

A corridor is a mover's, so it only excludes what could be that mover: when the tracker has
named the track (perception names a mover after the camera object on it; every name it was
given is kept: "person" one frame, "pedestrian" the next), a node of another kind inside the
corridor — the bench a pedestrian walked past — stays; `same_kind(node labels, track names)`
decides, and an unnamed track excludes everything in it. Size decides too: a node much larger
than the mover's box (a bike-share station beside a walker) or much smaller is not it; a
smaller one may be (the camera often sees only a car's front). The boxes of dynamic
corridors sit on a hashed grid, so asking about a node costs the boxes near it, not every box
of every corridor.

Pure: mover tracks in, membership answers out.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field

from services.graph.grid import Grid
from shared.messages import Box3D, MoverTracks, StampedBox, Vec3

UNNAMED = "unknown"


def inside(box: Box3D, x: float, y: float, margin_m: float = 0.0) -> bool:
    """(x, y) within the box's footprint grown by `margin_m` on every side."""
    c, s = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy = x - box.center.x, y - box.center.y
    along, across = c * dx + s * dy, -s * dx + c * dy
    return abs(along) <= box.size.x / 2 + margin_m and abs(across) <= box.size.y / 2 + margin_m


@dataclass
class CorridorConfig:
    k_steps: int = 20  # displacement is measured over this many consecutive boxes (2 s at 10 Hz:
    # a walker at 0.5 m/s covers the 1 m threshold; centroid jitter does not)
    displacement_m: float = 1.0  # more than this within k steps: the track is dynamic
    margin_m: float = 0.3  # a node this close outside a corridor box is still in it
    memory_s: float = 120.0  # corridors of tracks unseen this long are forgotten
    max_boxes: int = 600  # per corridor (a minute at 10 Hz)
    grid_m: float = 8.0  # cell of the box grid: a box's half-diagonal plus margin must fit in one
    # a node seen this long before the mover's box first covered it stood there before the
    # mover came (a parked bicycle a cyclist rode past): it is not the mover, standing still
    before_s: float = 3.0
    # a dynamic track slower than this whose box covers its whole corridor was one standing
    # thing seen in pieces: its corridor is dropped
    still_speed_mps: float = 0.3
    exclude_recent_s: float = 1.0  # an unnamed dynamic corridor keeps new observations out of its boxes this recent
    own_extent_margin_m: float = 0.1  # box noise; small, so that no walker's path fits in its box
    # a box whose top is this much higher or lower than the one before, and by this share of
    # the taller, is another thing's (the module's doc): far off, the LiDAR's rings are 0.3 m
    # apart at 15 m and a car's top jitters by that much; a flagpole's cluster, cut at the
    # clustering's 3 m, is 1.3 m above a walker's
    restart_top_m: float = 0.5
    restart_top_ratio: float = 0.3


@dataclass
class Corridor:
    boxes: list[StampedBox] = field(default_factory=list)
    dynamic: bool = False
    last_seen: float = -math.inf
    names: set[str] = field(default_factory=set)  # every label the track was given; empty: unnamed


class CorridorFilter:
    def __init__(self, config: CorridorConfig | None = None,
                 same_kind: Callable[[Sequence[str], Iterable[str]], bool] | None = None) -> None:
        self.config = config or CorridorConfig()
        self.same_kind = same_kind or (lambda node_labels, track_names: True)
        self.corridors: dict[int, Corridor] = {}
        self._grid = Grid(self.config.grid_m)  # boxes of dynamic corridors, by (track, stamp)
        self._boxes: dict[tuple[int, float], Box3D] = {}
        self.revoked = 0  # corridors dropped as one standing thing's (the module's doc)
        self.restarted = 0  # corridors begun again where their box's top jumped

    def update(self, tracks: MoverTracks) -> list[int]:
        """Take a MoverTracks message; returns the ids of tracks that became dynamic now."""
        c = self.config
        turned = []
        for track in tracks.tracks:
            corridor = self.corridors.setdefault(track.track_id, Corridor())
            newest = corridor.boxes[-1].stamp if corridor.boxes else -math.inf
            new = track.boxes(after=newest) or (
                [] if len(track.history) else [StampedBox(stamp=tracks.stamp, box=track.box)])
            new = self._restart_at_a_jump(track.track_id, corridor, new)
            corridor.boxes.extend(new)
            if corridor.dynamic:
                self._index(track.track_id, new)
            if len(corridor.boxes) > c.max_boxes:
                self._unindex(track.track_id, corridor.boxes[: -c.max_boxes])
                del corridor.boxes[: -c.max_boxes]
            corridor.last_seen = tracks.stamp
            if track.label and track.label != UNNAMED:
                corridor.names.add(track.label)
            if corridor.dynamic and new and self._own_extent(corridor, track.box, track.velocity):
                self._unindex(track.track_id, corridor.boxes)
                del corridor.boxes[:-1]
                corridor.dynamic = False
                self.revoked += 1
            elif not corridor.dynamic and new and self._moved(corridor.boxes, len(new)):
                corridor.dynamic = True
                self._index(track.track_id, corridor.boxes)
                turned.append(track.track_id)
        for track_id in [t for t, cor in self.corridors.items() if tracks.stamp - cor.last_seen > c.memory_s]:
            self._unindex(track_id, self.corridors.pop(track_id).boxes)
        return turned

    def _restart_at_a_jump(self, track_id: int, corridor: Corridor, new: list[StampedBox]) -> list[StampedBox]:
        """The new boxes to add: all of them, or, where one's top jumps from the box before it
        (the module's doc), those from the last such jump on, the corridor emptied."""
        c = self.config
        start = 0
        for i, b in enumerate(new):
            before = new[i - 1] if i else (corridor.boxes[-1] if corridor.boxes else None)
            if before is None:
                continue
            top, was = b.box.center.z + b.box.size.z / 2, before.box.center.z + before.box.size.z / 2
            jump = abs(top - was)
            if jump > c.restart_top_m and jump > c.restart_top_ratio * max(top, was):
                start = i
                self.restarted += 1
                if corridor.boxes:
                    self._unindex(track_id, corridor.boxes)
                    corridor.boxes.clear()
                corridor.dynamic, corridor.names = False, set()
        return new[start:]

    def _index(self, track_id: int, boxes: list[StampedBox]) -> None:
        for b in boxes:
            self._boxes[(track_id, b.stamp)] = b.box
            self._grid.add((track_id, b.stamp), b.box.center.x, b.box.center.y)

    def _unindex(self, track_id: int, boxes: list[StampedBox]) -> None:
        for b in boxes:
            if self._boxes.pop((track_id, b.stamp), None) is not None:
                self._grid.discard((track_id, b.stamp), b.box.center.x, b.box.center.y)

    def _own_extent(self, corridor: Corridor, box: Box3D, velocity: Vec3) -> bool:
        """Whether a track standing still now has a box that holds every centre of its corridor
        (the pieces of one thing, not a path: a path of more than `displacement_m` fits in no
        box shorter than that, so a walker's corridor is never taken for its box)."""
        if math.hypot(velocity.x, velocity.y) > self.config.still_speed_mps:
            return False
        m = self.config.own_extent_margin_m
        return all(inside(box, b.box.center.x, b.box.center.y, m) for b in corridor.boxes)

    def _moved(self, boxes: list[StampedBox], new: int) -> bool:
        """Whether a window of k steps ending at one of the `new` boxes spans > displacement_m."""
        k, limit = self.config.k_steps, self.config.displacement_m
        centres = [(b.box.center.x, b.box.center.y) for b in boxes[-(new + k):]]
        for j in range(max(1, len(centres) - new), len(centres)):
            if any(math.dist(centres[i], centres[j]) > limit for i in range(max(0, j - k), j)):
                return True
        return False

    def excludes(self, x: float, y: float, labels: Sequence[str] | None = None, size: Vec3 | None = None,
                 stamp: float | None = None) -> bool:
        """Whether a node at (x, y) (with these labels and box size, if known) lies in the
        corridor of a dynamic track that could be it; with `stamp`, an observation made then:
        in an unnamed corridor, in its boxes of the last `exclude_recent_s` (the module's doc)."""
        return bool(self.excluding(x, y, labels, size, stamp))

    def could_be(self, track_id: int, labels: Sequence[str] | None, size: Vec3 | None = None) -> bool:
        """Whether a node with these labels (and this box size) could be this track's mover."""
        corridor = self.corridors[track_id]
        if size is not None and corridor.boxes:
            node_side = max(size.x, size.y)
            mover_side = max(corridor.boxes[-1].box.size.x, corridor.boxes[-1].box.size.y)
            if node_side > 1.5 * mover_side + 0.5 or node_side < 0.2 * mover_side:
                return False
        return labels is None or not corridor.names or self.same_kind(labels, corridor.names)

    def excluding(self, x: float, y: float, labels: Sequence[str] | None = None, size: Vec3 | None = None,
                  stamp: float | None = None) -> list[int]:
        """The dynamic tracks whose corridors exclude a node at (x, y) (`excludes`)."""
        m = self.config.margin_m
        since = -math.inf if stamp is None else stamp - self.config.exclude_recent_s
        tracks: set[int] = set()
        for key in self._grid.within(x, y, self.config.grid_m, lambda k: (self._boxes[k].center.x, self._boxes[k].center.y)):
            track_id = key[0]
            if track_id in tracks or not inside(self._boxes[key], x, y, m):
                continue
            if key[1] < since and not self.corridors[track_id].names:
                continue
            if self.could_be(track_id, labels, size):
                tracks.add(track_id)
        return sorted(tracks)

    def boxes(self, track_id: int) -> list[Box3D]:
        return [b.box for b in self.corridors[track_id].boxes] if track_id in self.corridors else []

    def stamped_boxes(self, track_id: int) -> list[StampedBox]:
        return list(self.corridors[track_id].boxes) if track_id in self.corridors else []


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
