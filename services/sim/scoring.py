"""Per-episode navigation metrics, as the paper reports them (SR, SPL, CC, TL).

Pure core: no clock, no I/O.

* **Success**: the robot has stopped within `success_radius_m` (10 m) of the target. Stopped
  means it declared itself done (the navigation stack's status) or its speed |v| at the end of
  the episode is below `stop_speed_mps`. Passing through the target zone at speed is not a
  success; neither is declaring done 12 m away.
* **SPL** = S * l* / max(l, l*): l* the shortest walking-network path from start to target, l
  the length the robot travelled (TL).
* **SPL on the free way** (`spl_free`): the same with l* the shorter of that path and the
  robot's free way among the buildings and objects (`geodesic.free_space_path_m`; to a
  building's outline for a building). Stricter: across a square the map draws no path over
  the walking path can be several times the way a robot drives, and SPL on it calls any
  drive shorter than it optimal; a robot that keeps to the paths scores under 1 on this one.
* **CC**: collisions counted as contact *events*, not ticks (`ContactCounter`): grazing along
  one wall for 50 ticks is one event; touching two pedestrians at once is two.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from pydantic import BaseModel, ConfigDict, Field
from shapely import STRtree
from shapely.geometry.base import BaseGeometry

SUCCESS_RADIUS_M = 10.0
STOP_SPEED_MPS = 0.1
RANGES = ("small", "medium", "large")

# --------------------------------------------------------------------------------------------
# Contacts


class StaticObstacles:
    """Buildings and objects that do not move, with their ids, in a shapely STRtree.

    `ids[i]` names `geoms[i]`; one id may cover a multi-part geometry (a building with a
    courtyard is one obstacle, so scraping along it is one contact).
    """

    def __init__(self, ids: Sequence[Hashable], geoms: Sequence[BaseGeometry]) -> None:
        if len(ids) != len(geoms):
            raise ValueError(f"{len(ids)} ids for {len(geoms)} geometries")
        self.ids: list[Hashable] = list(ids)
        self.geoms: list[BaseGeometry] = list(geoms)
        self.tree = STRtree(self.geoms)

    @classmethod
    def from_items(cls, items: Iterable[tuple[Hashable, BaseGeometry]]) -> StaticObstacles:
        pairs = list(items)
        return cls([i for i, _ in pairs], [g for _, g in pairs])

    def __len__(self) -> int:
        return len(self.ids)

    def within(self, x: float, y: float, distance: float) -> set[Hashable]:
        """Ids of the obstacles at most `distance` from (x, y) (inside counts: distance 0)."""
        if not self.ids:
            return set()
        hits = self.tree.query(shapely.Point(x, y), predicate="dwithin", distance=distance)
        return {self.ids[i] for i in hits.tolist()}


Mover = tuple[Hashable, float, float, float]
"""(id, x, y, radius): a pedestrian, vehicle or other agent, as a disc."""


def contacts(
    robot_xy: Sequence[float],
    radius: float,
    static_geoms: StaticObstacles | None,
    movers: Sequence[Mover] = (),
) -> set[Hashable]:
    """Ids of everything in contact with the robot's footprint (a disc of `radius` at robot_xy).

    Touching counts as contact (distance <= radius for static geometry, centre distance <=
    radius + mover radius for movers).
    """
    x, y = float(robot_xy[0]), float(robot_xy[1])
    found: set[Hashable] = static_geoms.within(x, y, radius) if static_geoms is not None else set()
    if movers:
        pos = np.array([(m[1], m[2], m[3]) for m in movers], dtype=float).reshape(-1, 3)
        d2 = (pos[:, 0] - x) ** 2 + (pos[:, 1] - y) ** 2
        reach = (pos[:, 2] + radius) ** 2
        for i in np.flatnonzero(d2 <= reach).tolist():
            found.add(movers[i][0])
    return found


@dataclass(frozen=True, slots=True)
class ContactEvent:
    tick: int
    obstacle_id: Hashable
    where: tuple[float, float] | None = None  # the robot's position when it began


@dataclass
class ContactCounter:
    """Counts contact events from the per-tick set of obstacle ids in contact.

    An id entering contact is a new event when it was never in contact before, or has been
    out of contact for at least `separation_ticks` consecutive ticks since its last contact.
    A shorter break (the footprint flickering along a wall) continues the same event.
    """

    separation_ticks: int = 10
    tick: int = -1
    events: list[ContactEvent] = field(default_factory=list)
    _last_contact: dict[Hashable, int] = field(default_factory=dict, repr=False)

    def __post_init__(self) -> None:
        if self.separation_ticks < 1:
            raise ValueError(f"separation_ticks must be at least 1, not {self.separation_ticks}")

    @property
    def count(self) -> int:
        return len(self.events)

    def per_obstacle(self) -> dict[Hashable, int]:
        out: dict[Hashable, int] = {}
        for e in self.events:
            out[e.obstacle_id] = out.get(e.obstacle_id, 0) + 1
        return out

    def update(self, in_contact: Iterable[Hashable], where: tuple[float, float] | None = None) -> set[Hashable]:
        """Feed one tick's contact set (and where the robot is); returns the ids that started a
        new event this tick."""
        self.tick += 1
        new: set[Hashable] = set()
        for obstacle in in_contact:
            last = self._last_contact.get(obstacle)
            if last is None or self.tick - last - 1 >= self.separation_ticks:
                new.add(obstacle)
            self._last_contact[obstacle] = self.tick
        for obstacle in sorted(new, key=repr):  # a stable order for the event log
            self.events.append(ContactEvent(self.tick, obstacle, where))
        return new


# --------------------------------------------------------------------------------------------
# Path length


@dataclass
class PathMeter:
    """Travelled length (TL): the sum of the distances between successive positions; and the
    trail, a point every `trail_step_m` (for the run's picture)."""

    length_m: float = 0.0
    trail_step_m: float = 0.5
    trail: list[tuple[float, float]] = field(default_factory=list)
    _last: tuple[float, float] | None = None

    def add(self, x: float, y: float) -> float:
        here = (float(x), float(y))
        if self._last is not None:
            self.length_m += math.hypot(x - self._last[0], y - self._last[1])
        if not self.trail or math.hypot(x - self.trail[-1][0], y - self.trail[-1][1]) >= self.trail_step_m:
            self.trail.append(here)
        self._last = here
        return self.length_m

    def path(self) -> list[tuple[float, float]]:
        """The trail with the last position: where the robot went."""
        return [*self.trail, self._last] if self._last is not None and self.trail[-1] != self._last else list(self.trail)


# --------------------------------------------------------------------------------------------
# Episode score


def spl(success: bool, shortest_path_m: float, path_length_m: float) -> float:
    """Success weighted by (normalised inverse) Path Length: S * l* / max(l, l*)."""
    if not (math.isfinite(shortest_path_m) and shortest_path_m >= 0):
        raise ValueError(f"shortest path must be finite and >= 0, not {shortest_path_m}")
    if not (math.isfinite(path_length_m) and path_length_m >= 0):
        raise ValueError(f"path length must be finite and >= 0, not {path_length_m}")
    if not success:
        return 0.0
    longest = max(path_length_m, shortest_path_m)
    return 1.0 if longest == 0 else shortest_path_m / longest


class EpisodeScore(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)

    task_id: str = ""
    range: str | None = Field(None, description="small | medium | large, when the task has one")
    success: bool
    spl: float = Field(ge=0, le=1)
    path_length_m: float = Field(ge=0, description="TL: length travelled")
    shortest_path_m: float = Field(ge=0, description="l*: shortest walking-network path")
    free_path_m: float | None = Field(None, ge=0, description="the robot's shortest free way (None: not measured)")
    spl_free: float | None = Field(None, ge=0, le=1, description="SPL with l* the shorter of the two")
    collisions: int = Field(ge=0, description="CC: contact events")
    time_s: float = Field(ge=0)
    timed_out: bool = False
    final_distance_m: float = Field(ge=0, description="robot to target at the end")
    stopped: bool = True
    # for the episode's picture, in the simulator's map frame
    trail: list[tuple[float, float]] = Field(default_factory=list, description="where the robot went, every 0.5 m")
    contacts_at: list[tuple[float, float]] = Field(default_factory=list, description="where each contact began")
    contacts_with: list[str] = Field(default_factory=list, description="what each contact was with")
    target_xy: tuple[float, float] | None = None


def score_episode(
    *,
    final_xy: Sequence[float],
    target_xy: Sequence[float],
    final_speed_mps: float,
    path_length_m: float,
    shortest_path_m: float,
    collisions: int,
    time_s: float,
    timed_out: bool = False,
    declared_done: bool = False,
    task_id: str = "",
    range: str | None = None,
    success_radius_m: float = SUCCESS_RADIUS_M,
    stop_speed_mps: float = STOP_SPEED_MPS,
    distance_m: float | None = None,
    free_path_m: float | None = None,
) -> EpisodeScore:
    """The score of one finished episode.

    A timed-out episode still succeeds if the robot stands still inside the success radius
    at the end (it did stop there); one still moving at the timeout fails. `distance_m`, when
    given, is the distance to the target (a building's: to its outline), else to target_xy.
    `free_path_m`, when given, is the robot's shortest free way, for `spl_free`.
    """
    distance = distance_m if distance_m is not None else math.hypot(
        float(final_xy[0]) - float(target_xy[0]), float(final_xy[1]) - float(target_xy[1])
    )
    stopped = bool(declared_done) or abs(final_speed_mps) < stop_speed_mps
    success = stopped and distance <= success_radius_m
    return EpisodeScore(
        task_id=task_id,
        range=range,
        success=success,
        spl=spl(success, shortest_path_m, path_length_m),
        path_length_m=path_length_m,
        shortest_path_m=shortest_path_m,
        free_path_m=free_path_m,
        spl_free=None if free_path_m is None else spl(success, min(shortest_path_m, free_path_m), path_length_m),
        collisions=collisions,
        time_s=time_s,
        timed_out=timed_out,
        final_distance_m=distance,
        stopped=stopped,
    )


def _summary(scores: Sequence[EpisodeScore]) -> dict[str, Any]:
    n = len(scores)
    return {
        "n": n,
        "sr": 100.0 * sum(s.success for s in scores) / n,
        "spl": 100.0 * sum(s.spl for s in scores) / n,
        "cc": sum(s.collisions for s in scores) / n,
        "tl": sum(s.path_length_m for s in scores) / n,
        "time_s": sum(s.time_s for s in scores) / n,
        "timeouts": sum(s.timed_out for s in scores),
    }


def aggregate(scores: Iterable[EpisodeScore]) -> dict[str, dict[str, Any]]:
    """Table numbers per range and overall: SR and SPL in %, CC and TL (m) as means.

    Keys: the ranges present (in the order small, medium, large, then any other names
    sorted) and "all". An empty input gives {}.
    """
    items = list(scores)
    if not items:
        return {}
    by_range: dict[str, list[EpisodeScore]] = {}
    for s in items:
        if s.range is not None:
            by_range.setdefault(s.range, []).append(s)
    order = [r for r in RANGES if r in by_range] + sorted(r for r in by_range if r not in RANGES)
    out = {r: _summary(by_range[r]) for r in order}
    out["all"] = _summary(items)
    return out
