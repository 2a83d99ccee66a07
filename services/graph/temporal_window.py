"""Temporal-window removal: object nodes of things taken away in the world leave the graph, so
a graph built yesterday heals today.

Association only ever adds and refines nodes; nothing in it notices that a bench is gone. The
evidence that it is gone is *negative*: frames in which the camera should have seen it and the
detector reported nothing there. A node is **expected** in a frame when its centre projects
inside the image (less `image_margin_px`) in front of the camera, lies within
[`min_range_m`, `max_range_m`] horizontally, is big enough in pixels for a detector
(`min_height_px`, `min_area_px`), and nothing stands between: no building footprint, no mover
box (pedestrians, cars), no other node that is nearer and at least half as tall. A node inside
or touching a building footprint is never expected (indoors, or a sign on a wall that the
map's outline swallows).

Every test leans one way on purpose: expecting an object that could not be seen deletes a real
one, while failing to expect a gone one only delays its removal to a later pass. So:

* occlusion is judged on the node's whole width, not on the ray to its centre: in the ground
  plane each node spans an angle seen from the camera (a disc of half its larger side: its yaw
  is unknown here), and a nearer occluder overlapping any part of that span hides it; a
  half-hidden object is often missed by a detector;
* every occluder grows by `occluder_margin_m` (node positions are means of noisy fits, mover
  boxes lag the movers), and a mover box counts when any part of it may be nearer;
* a node's projected width is that of its box's face turned to the camera where the box has
  a yaw (a candidate's optional third value), and its smaller horizontal side where it has
  none. A LiDAR sees the faces turned to it, so a bench seen from the front fits a box 1.3 m
  long and 6 cm deep: by its smaller side it was 2 px wide at 5 m and never expected, and a
  bench taken away was never removed. Seen edge-on it is still its thin side;

**The window.** A node expected but not observed records a miss: the stamp of its first miss
and how many. Once the misses span `window_s` of camera time, number `min_misses`, *and* are
unlikely for a node that is still there (below), it is removed (returned, and its record
dropped): the count keeps a low frame rate from deciding on a handful of frames, the span
keeps a high one from deciding in a blink. Observing the node, expected or not, clears its
record. A frame in which the node is not expected leaves its record alone, but a record
whose last miss is more than `window_s` old is dropped: the misses must come from one episode
of looking. Two glimpses of 3 s a minute apart do not add up to a
5 s window (the world may have changed in between, and neither glimpse alone is long enough
to trust), while a pedestrian crossing the view or a short look away does not break an
episode, and the time it lasts counts toward the window. Stamps that go back (a replayed log,
a restarted simulation) drop every record.

**How often the detector sees it.** Some things the detector finds in most frames it should,
others (a security camera on a pole, a bike dock seen edge-on) once in twenty; fifteen misses
in a row say a bin is gone and say nothing of those. Each node keeps a detection history: the
frames it was expected and observed in (`seen`), and the misses that a later sighting proved
to be the detector's (`missed`: a record cleared by an observation; a record that lapses
proves nothing either way and is not counted). With a Beta(`prior_seen`, `prior_missed`)
prior on its detection rate p, the chance of k misses in a row while it is still there is
E[(1 - p)^k] = B(a, b + k) / B(a, b) with a = prior_seen + seen and b = prior_missed + missed;
the node goes only once that is below `max_miss_chance`. The optimistic prior keeps a node
with no history (new, or restored from a graph stored before the history was kept) to the
counts above, while one seen once in forty expected frames needs about sixty misses. The
history travels with the node (`seen_when_expected`, `missed_when_expected` in its
attributes), so a graph restored tomorrow still knows which of its objects are hard to see.

**Vouched for.** A detection the graph does not use can still say a node is there: one with
too few LiDAR points to place, or one inside a mover's corridor (a trolley pushed past a
stroller: the stroller's own detections there look like the trolley's, and the corridor filter
drops them). The graph passes the nodes such detections would have updated as `excused`: that
frame neither sees nor misses them. Counted as misses, a trolley's passing deleted a stroller
seen in every frame.

Pure: a camera, poses, candidates and what was observed in; node ids to remove out. All
candidates of a frame are judged at once (numpy for the projection and the angular spans, one
vectorised STRtree query for the buildings): a few tenths of a millisecond for 50.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import shapely
from shapely.geometry import Polygon

from shared.geometry import pose_matrix
from shared.messages import Box3D, CameraInfo, Pose

_EPS = 1e-9
_CORNERS = np.array([(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)])
_CENTRE_TOP_BOTTOM = np.array([0.0, 1.0, -1.0])[:, None, None]


def _signed(angle: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (angle + np.pi) % (2 * np.pi) - np.pi


def _angle_gap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a - b| wrapped into [0, pi]."""
    return np.abs(_signed(a - b))


@dataclass
class TemporalWindowConfig:
    # unseen-while-expected this long (camera time) and over this many frames: removed. A robot
    # walking past a bench at 1.5 m/s has it in view and big enough for two or three seconds.
    window_s: float = 1.5
    min_misses: int = 15
    # nearer than 2 m nothing is expected: a robot at its goal stands beside its target for
    # many frames, and there a detector sees too little of it (the simulator's never detects
    # a bench nearer than 1.3 m, the image cuts off most of it) and the LiDAR's lowest ring
    # passes over the foot of a bin; with 1 m, a potted plant the robot had just reached was
    # removed under it and its goal sent elsewhere. Farther frames judge a gone object anyway
    min_range_m: float = 2.0
    max_range_m: float = 15.0
    image_margin_px: float = 8.0  # the object's centre must project this far inside the image
    min_height_px: float = 12.0  # its projected height must be at least this (tiny things are missed by detectors)
    # and its projected area (height x width) this: a thin pole can be tall in
    # pixels and still cover too few of them (the simulator's detector finds a fully visible
    # 150 px object about one frame in three; it has to miss 15 in a row here)
    min_area_px: float = 150.0
    occluder_margin_m: float = 0.2
    # the detection-rate prior, Beta(seen, missed): mean 0.8, worth five frames of history
    prior_seen: float = 4.0
    prior_missed: float = 1.0
    max_miss_chance: float = 0.01  # 1.0: the counts alone decide

    def __post_init__(self) -> None:
        if self.window_s < 0 or self.min_misses < 1:
            raise ValueError("need window_s >= 0 and min_misses >= 1")
        if self.prior_seen <= 0 or self.prior_missed <= 0 or not 0.0 < self.max_miss_chance <= 1.0:
            raise ValueError("need prior_seen, prior_missed > 0 and 0 < max_miss_chance <= 1")
        if not 0.0 < self.min_range_m < self.max_range_m:
            raise ValueError("need 0 < min_range_m < max_range_m")
        if min(self.image_margin_px, self.min_height_px, self.min_area_px, self.occluder_margin_m) < 0:
            raise ValueError("margins and pixel sizes cannot be negative")


class CameraView:
    """The camera as the graph needs it: where it is for an ego pose, where map points land in
    its image. Optical frame (x right, y down, z forward); the camera sits at
    T_base_lidar · inv(T_camera_lidar) on the robot."""

    def __init__(self, info: CameraInfo, T_base_lidar: np.ndarray) -> None:
        self.width = int(info.width)
        self.height = int(info.height)
        self.K = np.array(info.K, dtype=np.float64)
        self.T_base_camera = np.asarray(T_base_lidar, np.float64) @ np.linalg.inv(info.T_camera_lidar)

    def T_map_camera(self, pose: Pose) -> np.ndarray:
        return pose_matrix(pose) @ self.T_base_camera

    def project(self, pose: Pose, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and camera z (N,) of (N, 3) map points (z <= 0: behind the
        camera, and the pixels mean nothing)."""
        T = self.T_map_camera(pose)
        p = (np.asarray(points, np.float64).reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = p[:, :2] / z[:, None] * (self.K[0, 0], self.K[1, 1]) + (self.K[0, 2], self.K[1, 2])
        return uv, z


@dataclass
class _Record:
    first: float
    misses: int
    last: float


class TemporalWindow:
    def __init__(self, config: TemporalWindowConfig | None = None, buildings: Sequence[Polygon] = ()) -> None:
        self.config = config or TemporalWindowConfig()
        self.view: CameraView | None = None
        self._tree = shapely.STRtree(list(buildings)) if len(buildings) else None
        self._records: dict[str, _Record] = {}
        self._history: dict[str, list[int]] = {}  # node id -> [seen, missed] (the module's doc)
        self._last_stamp = -math.inf
        # why each node of the last frame's removals went: its misses, their span, its history;
        # and that history itself (seen, missed), which leaves the window with the node
        self.verdicts: dict[str, str] = {}
        self.histories: dict[str, tuple[int, int]] = {}

    def set_camera(self, info: CameraInfo, T_base_lidar: np.ndarray) -> None:
        self.view = CameraView(info, T_base_lidar)

    @property
    def pending(self) -> dict[str, tuple[float, int]]:
        """Node id -> (first miss stamp, misses) of every node with misses on record."""
        return {k: (r.first, r.misses) for k, r in self._records.items()}

    def forget(self, node_id: str) -> None:
        self._records.pop(node_id, None)
        self._history.pop(node_id, None)

    def history(self, node_id: str) -> tuple[int, int]:
        """(seen, missed): frames it was expected and observed in, and proven detector misses."""
        seen, missed = self._history.get(node_id, (0, 0))
        return seen, missed

    def seed(self, node_id: str, seen: int, missed: int) -> None:
        """A restored node's detection history."""
        if seen < 0 or missed < 0:
            raise ValueError("a detection history counts frames: seen and missed cannot be negative")
        if seen or missed:
            self._history[node_id] = [int(seen), int(missed)]

    def miss_chance(self, node_id: str, misses: int) -> float:
        """The chance that a node still there goes `misses` frames in a row unseen, given its
        history: B(a, b + k) / B(a, b) (the module's doc)."""
        c = self.config
        seen, missed = self.history(node_id)
        a, b = c.prior_seen + seen, c.prior_missed + missed
        log = math.lgamma(b + misses) - math.lgamma(a + b + misses) - math.lgamma(b) + math.lgamma(a + b)
        return math.exp(log)

    # ---- the window -------------------------------------------------------------------------

    def frame(
        self,
        stamp: float,
        pose: Pose,
        candidates: Mapping[str, tuple[np.ndarray, np.ndarray]],
        observed: set[str],
        occluders: Sequence[Box3D] = (),
        excused: set[str] = frozenset(),
    ) -> list[str]:
        """One processed camera frame (`stamp` its capture time, `pose` the robot's then,
        `observed` the node ids its observations were associated with, `excused` those that
        something detected there vouches for without being used: neither seen nor missed).
        Returns the ids to remove, in candidate order; their records are dropped."""
        if self.view is None:
            return []
        c = self.config
        if stamp < self._last_stamp:
            self._records.clear()
        self._last_stamp = stamp
        self.verdicts, self.histories = {}, {}
        expected = self.expected(pose, candidates, occluders)
        for node_id in observed:
            record = self._records.pop(node_id, None)
            in_view = node_id in expected
            if record is not None or in_view:
                # it is there: the record's misses were the detector's
                history = self._history.setdefault(node_id, [0, 0])
                history[0] += in_view
                history[1] += record.misses if record is not None else 0
        removed = []
        for node_id in candidates:
            if node_id not in expected or node_id in observed or node_id in excused:
                continue
            record = self._records.get(node_id)
            if record is None or stamp - record.last > c.window_s:
                record = self._records[node_id] = _Record(stamp, 0, stamp)
            record.misses += 1
            record.last = stamp
            if (
                stamp - record.first >= c.window_s
                and record.misses >= c.min_misses
                and (chance := self.miss_chance(node_id, record.misses)) <= c.max_miss_chance
            ):
                seen, missed = self.history(node_id)
                self.histories[node_id] = (seen, missed)
                self.verdicts[node_id] = (f"{record.misses} misses over {stamp - record.first:.1f} s, "
                                          f"seen {seen} / missed {missed} before, chance {chance:.2g}")
                removed.append(node_id)
                del self._records[node_id]
                self._history.pop(node_id, None)
        for node_id in [k for k, r in self._records.items() if stamp - r.last > c.window_s]:
            del self._records[node_id]
        return removed

    # ---- which nodes the camera should see -------------------------------------------------

    def expected(
        self,
        pose: Pose,
        candidates: Mapping[str, tuple[np.ndarray, np.ndarray]],
        occluders: Sequence[Box3D] = (),
    ) -> set[str]:
        """The ids among `candidates` (id -> (position (3,), box size (3,)[, box yaw]), map
        frame) that the camera should see from `pose`, with `occluders` the mover boxes of the
        moment. Without a camera, none: nothing can be expected of it."""
        view, c = self.view, self.config
        if view is None or not candidates:
            return set()
        ids = list(candidates)
        values = list(candidates.values())
        P = np.array([v[0] for v in values], np.float64).reshape(-1, 3)
        S = np.abs(np.array([v[1] for v in values], np.float64).reshape(-1, 3))
        yaw = np.array([v[2] if len(v) > 2 and v[2] is not None else np.nan for v in values], np.float64)
        T = view.T_map_camera(pose)
        cam = T[:3, 3]
        rel = P[:, :2] - cam[:2]
        dist = np.hypot(rel[:, 0], rel[:, 1])
        bearing = np.arctan2(rel[:, 1], rel[:, 0])
        # the width of the face turned to the camera (l |sin| + w |cos| of the box's yaw against
        # the line of sight); without a yaw, the smaller side
        face = np.abs(S[:, 0] * np.sin(yaw - bearing)) + np.abs(S[:, 1] * np.cos(yaw - bearing))
        width = np.where(np.isnan(yaw), np.minimum(S[:, 0], S[:, 1]), face)
        ok = (dist >= c.min_range_m) & (dist <= c.max_range_m) & self._in_image(view, T, P, S, width)
        idx = np.flatnonzero(ok)
        if idx.size == 0:
            return set()
        radius = np.maximum(S[:, 0], S[:, 1]) / 2
        d = dist[idx]
        span = np.arcsin(np.minimum(radius[idx] / d, 1.0))  # half the angle the node subtends
        hidden = self._hidden_by_nodes(idx, bearing, span, dist, radius, S)
        if occluders:
            hidden |= self._hidden_by_boxes(cam[:2], bearing[idx], span, d, occluders)
        if self._tree is not None:
            hidden |= self._hidden_by_buildings(cam[:2], P[idx, :2], rel[idx] / d[:, None], radius[idx])
        return {ids[i] for i, h in zip(idx.tolist(), hidden.tolist(), strict=True) if not h}

    def _in_image(self, view: CameraView, T: np.ndarray, P: np.ndarray, S: np.ndarray, width_m: np.ndarray) -> np.ndarray:
        c, K = self.config, view.K
        # centre, top and bottom of each box in the camera frame, (3, N, 3)
        up = np.outer(S[:, 2] / 2, T[2, :3])  # half the box's height along map z
        p = ((P - T[:3, 3]) @ T[:3, :3])[None] + _CENTRE_TOP_BOTTOM * up[None]
        z = p[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = K[0, 0] * p[0, :, 0] / z[0] + K[0, 2]
            v = K[1, 1] * p[..., 1] / z + K[1, 2]
            m = c.image_margin_px
            inside = (u >= m) & (u <= view.width - m) & (v[0] >= m) & (v[0] <= view.height - m)
            # only the part inside the image counts: the top of a tall thing near the camera
            # is cut off, and a detector sees what is in the frame
            ends = np.clip(v[1:], 0.0, view.height)
            height_px = np.abs(ends[0] - ends[1])
            width_px = np.minimum(K[0, 0] * width_m / z[0], view.width)
            big = (height_px >= c.min_height_px) & (height_px * width_px >= c.min_area_px)
        # all of its height in front, not only the centre: a box straddling the image plane
        # projects to nonsense, and an object that close is not one to judge by
        return (z > _EPS).all(axis=0) & inside & big

    def _hidden_by_nodes(
        self, idx: np.ndarray, bearing: np.ndarray, span: np.ndarray, dist: np.ndarray,
        radius: np.ndarray, S: np.ndarray,
    ) -> np.ndarray:  # fmt: skip
        """Objects hide objects: any node nearer and at least half as tall, out of view or
        not (a low bench does not hide the sign behind it; a bin beside the camera hides a
        lot)."""
        reach = radius + self.config.occluder_margin_m
        with np.errstate(divide="ignore"):
            # the camera inside a node's grown disc: it hides every direction
            half = np.where(dist > reach, np.arcsin(np.minimum(reach / dist, 1.0)), np.pi)
        overlap = _angle_gap(bearing[None], bearing[idx, None]) <= span[:, None] + half[None]
        can = (dist[None] < dist[idx, None]) & (S[None, :, 2] >= 0.5 * S[idx, 2:3])
        return (overlap & can).any(axis=1)

    def _hidden_by_boxes(
        self, cam: np.ndarray, bearing: np.ndarray, span: np.ndarray, dist: np.ndarray,
        boxes: Sequence[Box3D],
    ) -> np.ndarray:  # fmt: skip
        """Movers (pedestrians, cars) as oriented footprints grown by the margin; one counts
        when any part of it may be nearer than the node's centre."""
        g = self.config.occluder_margin_m
        b = np.array([(o.center.x, o.center.y, o.size.x, o.size.y, o.yaw) for o in boxes], np.float64)
        hx, hy = np.abs(b[:, 2]) / 2 + g, np.abs(b[:, 3]) / 2 + g
        cos, sin = np.cos(b[:, 4]), np.sin(b[:, 4])
        ox, oy = b[:, 0] - cam[0], b[:, 1] - cam[1]  # (M,) box centres from the camera
        sx, sy = _CORNERS[:, 0:1] * hx, _CORNERS[:, 1:2] * hy  # (4, M) corners, box frame
        centre = np.arctan2(oy, ox)
        # corners' bearings relative to the centre's: a box seen from outside spans < pi
        off = _signed(np.arctan2(oy + sin * sx + cos * sy, ox + cos * sx - sin * sy) - centre)
        lo, hi = off.min(axis=0), off.max(axis=0)
        mid, half = centre + (lo + hi) / 2, (hi - lo) / 2
        # the camera in a box: it hides every direction
        along, across = -(cos * ox + sin * oy), sin * ox - cos * oy
        half = np.where((np.abs(along) <= hx) & (np.abs(across) <= hy), np.pi, half)
        nearest = np.hypot(ox, oy) - np.hypot(hx, hy)  # a lower bound of its nearest point's
        overlap = _angle_gap(mid[None], bearing[:, None]) <= span[:, None] + half[None]
        return (overlap & (nearest[None] < dist[:, None])).any(axis=1)

    def _hidden_by_buildings(
        self, cam: np.ndarray, xy: np.ndarray, along: np.ndarray, radius: np.ndarray
    ) -> np.ndarray:
        """One polygon per node, all queried against the footprints at once: the fan from the
        camera to the node's width, and a square about the node that catches a footprint it
        stands in or against, both grown by the margin."""
        assert self._tree is not None
        w = (radius + self.config.occluder_margin_m)[:, None]
        across, forward = np.column_stack([-along[:, 1], along[:, 0]]) * w, along * w
        camera = np.broadcast_to(cam, xy.shape)
        ring = np.stack(
            [camera, xy - across, xy - across + forward, xy + across + forward, xy + across, camera], axis=1
        )
        hidden = np.zeros(len(xy), bool)
        hidden[self._tree.query(shapely.polygons(ring), predicate="intersects")[0]] = True
        return hidden
