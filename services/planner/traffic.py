"""Waiting at the kerb: the robot does not step into the way of a car that will be there.

The controller's barriers look at movers within a few metres and two seconds: enough to step
round a person, not to get off a road before a car at 10 m/s arrives (it is in range less than
a second before it hits, and crossing a lane takes the robot a few seconds). So the planner
looks further, before the robot steps off the kerb: each fast mover (`fast_mps` and more, a
car or a cyclist, moving) sweeps a strip ahead of it, its box grown by the robot's radius and
`margin_m`; where the robot's trajectory, continued `extend_m` straight on past its end (a road
wider than the local path), enters a strip within `gap_s` of the mover passing there, the
trajectory ends before it, at the last of its points that lies in no strip: the robot stands
there until the mover has passed, and the next cycle's trajectory goes on. A robot already in
a strip is not stopped there: getting out of the lane is the way out, the barriers' business.

**A car standing in the road** after it has moved (quasi-static: stopped at a junction, in a
queue) has no strip, and drives off the moment it goes, into any of the junction's roads (the
simulator's cars pull away at 2.5 m/s², 8 m in 2.5 s): a robot crossing the side road right
beside it is hit before the tracker has seen it move (a car stopped at the junction node with
the robot's crossing 1.5 m off, twice in one task, when the cars drove off at full speed).
So, where the planner knows the roads (`in_road`), the road within `stopped_reach_m` of such a
vehicle (a mover at least `vehicle_length_m` long; the half-plane ahead of it when its recent
boxes show which way it came, else all round) counts as its way until it has gone:
the robot waits at the kerb, and walks on along the kerb, which is not in the road.
A car **creeping** (moving, but slower than `fast_mps`: braking to its stop at a junction, or
pulling off from it) counts the same, its way ahead the way it moves: it is the same car a
second before it stands or after it goes, and a robot that crossed in front of it then would
be in its way when it stops there or drives on.

**A car pulling away** is tracked slower than it goes (a velocity is a few boxes old) and
goes faster every second: timed at its tracked speed, a car 9 m from the robot's crossing at
1.4 m/s is 6 s off, and is there in 2. So a vehicle moving at `creep_heading_mps` or more has
a strip too, and while it is slower than `pull_away_top_mps` its strip is timed as a car's
speeding up at `pull_away_mps2` to that speed (`Strip.time_to`); faster vehicles, and movers
smaller than a vehicle (a cyclist), at their speed. A car braking to its stop is timed the same:
the track's velocity does not tell the two apart, and waiting for a car that stops is the
cheaper mistake (two contacts in 65 episodes at 80b475b, cars pulling away from a junction
with the robot crossing 9 and 14 m ahead of them, once the simulator's cars sped up as cars do).

**A robot in the lane already** (walking down a street with no room at its side, a long
diagonal across a square the cars drive through, a crossing it is halfway over) with a fast
mover coming that gets to it within `clear_within_s`: the barriers alone step it aside only
once the car is inside their two-second horizon, half a metre from its box at best. So the
planner gives it `ways_out`: the nearest points beside the strip (`clear_extra_m` past its
edge, on the side the robot is on, then the other), outside every strip that comes soon, and
the robot goes there and waits as at the kerb; not when the mover is under `clear_min_s`
away, when walking across its way is worse than standing.

**A car drives along its road.** A track's heading is a few degrees to fifteen off while its
box grows (a car coming head on shows its side as it nears, and the box's centre slides
across): at 10 m, 14° puts its line 2.5 m off, the robot beside the true way is judged in it,
and its step "out" to its own side of the wrong line is a step into the way (a contact so at
15a6a01). Where the planner knows the roads (`road_directions(x, y, within_m)`: the directions
of the centrelines near a point), a fast mover in a road whose heading is within
`road_snap_deg` of one of them goes that road's way, at its tracked speed. A car turning at a
junction, off every road's direction by more than that, keeps its own heading.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from shared.messages import MotionState, MoverTrack


@dataclass
class TrafficConfig:
    enabled: bool = True
    fast_mps: float = 2.5  # faster than a walker: what the robot cannot step out of the way of
    margin_m: float = 0.5  # kept between the robot's footprint and a mover's strip
    gap_s: float = 1.5  # the robot is out of a strip this long before the mover gets there, or waits
    horizon_s: float = 8.0  # movers farther away than this, in time, are not waited for
    extend_m: float = 8.0  # the trajectory is checked this far on past its end, straight on
    # a vehicle standing in the road after it has moved: the road this far round it is its way
    stopped_vehicles: bool = True
    stopped_reach_m: float = 8.0  # 2.5 s for a car pulling away at 2.5 m/s² (the simulator's)
    vehicle_length_m: float = 2.5  # a mover's box this long (its larger side) is a vehicle's
    # a creeping vehicle's way is the way its velocity points from this speed on (slower, a
    # tracked velocity's direction is mostly noise: the way its recent boxes came)
    creep_heading_mps: float = 0.5
    # a vehicle slower than this may be pulling away (from a stop, a queue, a turn): its strip's
    # times are those of a car speeding up at `pull_away_mps2` to this speed (the module's doc)
    pull_away_top_mps: float = 6.0  # the simulator's cars' mean speed; faster ones keep theirs
    pull_away_mps2: float = 2.5  # a car pulling away briskly (the simulator's do so)
    # a point this near a road's centreline is in the road; the kerbside route keeps 2.5 m off
    in_road_m: float = 1.75
    # a robot in a strip whose mover gets to it this soon steps out of it: turning and 2 m
    # sideways take it about 3 s, and a car's track is a second or so old when it is trusted
    clear_lane: bool = True
    clear_within_s: float = 6.0
    # a mover nearer in time than this is the barriers' business: a step out begun a second
    # before the car has the robot walk into where a track a few tenths of a metre off put
    # it beside the way (3 of 41 episodes touched a car so, at 43ee43c, the step begun 0.7 to
    # 1.5 s before the contact), where standing still at the kerb it would have been passed
    clear_min_s: float = 2.0
    clear_extra_m: float = 0.3  # past the strip's edge
    # and this far on along the lane the way the robot faces (times the cosine between them):
    # a unicycle walking down a lane veers out of it, where a point square beside it would
    # have it stop and turn on the spot first (a car head on got to it while it turned)
    clear_ahead_m: float = 2.0
    # a fast mover within `in_road_m` of a road whose heading is this near the road's goes the
    # road's way (0: the tracked heading always)
    road_snap_deg: float = 25.0


@dataclass
class Strip:
    """A mover's way ahead: its centre, direction of travel, speed and half extents."""
    track_id: int
    x: float
    y: float
    ux: float
    uy: float
    speed: float
    half_length: float
    half_width: float
    accel: float = 0.0  # speeding up at this rate (0: at its speed)...
    top_speed: float = 0.0  # ...up to this speed

    def time_to(self, d: np.ndarray) -> np.ndarray:
        """When the mover will have gone `d` metres on (negative: how long ago it was `-d`
        metres back, at its speed now)."""
        d = np.asarray(d, dtype=float)
        v, a, top = self.speed, self.accel, self.top_speed
        if a <= 0.0 or top <= v:
            return d / v
        t_top = (top - v) / a  # at its top speed from then on, `d_top` metres on
        d_top = v * t_top + 0.5 * a * t_top * t_top
        on = np.clip(d, 0.0, None)
        speeding_up = (np.sqrt(v * v + 2.0 * a * np.minimum(on, d_top)) - v) / a
        return np.where(d < 0.0, d / v, np.where(on <= d_top, speeding_up, t_top + (on - d_top) / top))

    def across(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        return np.abs((px - self.x) * self.uy - (py - self.y) * self.ux)

    def along(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        return (px - self.x) * self.ux + (py - self.y) * self.uy

    def right_of(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        """How far to the right of the mover's line of travel (negative: to its left)."""
        return (px - self.x) * self.uy - (py - self.y) * self.ux

    def comes_within(self, px: np.ndarray, py: np.ndarray, seconds: float) -> np.ndarray:
        """Which points it covers, its front there within `seconds` (or alongside them now)."""
        s = self.along(px, py)
        return ((self.across(px, py) <= self.half_width) & (s >= -self.half_length)
                & (self.time_to(s - self.half_length) <= seconds))


@dataclass
class Standing:
    """A vehicle standing in the road after it has moved (or creeping in it), and the way it
    came or moves (None: unknown)."""
    track_id: int
    x: float
    y: float
    heading: tuple[float, float] | None
    reach: float  # its reach from its centre, its own half length included
    speed: float = 0.0

    def covers(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        dx, dy = px - self.x, py - self.y
        near = np.hypot(dx, dy) <= self.reach
        if self.heading is None:
            return near
        # ahead of its middle, and beside it: it turns out of a junction, it does not reverse
        return near & (dx * self.heading[0] + dy * self.heading[1] >= 0.0)


def is_vehicle(track: MoverTrack, config: TrafficConfig) -> bool:
    """Whether a mover's box is a vehicle's: its larger side `vehicle_length_m` or more."""
    return max(track.box.size.x, track.box.size.y) >= config.vehicle_length_m


def standing_vehicles(tracks: Sequence[MoverTrack], config: TrafficConfig, robot_radius_m: float) -> list[Standing]:
    """The vehicles that stand now after they have moved, or creep (moving slower than
    `fast_mps`: a creeping one has a strip too, but may stop in the way before it goes)."""
    out = []
    for t in tracks:
        side = max(t.box.size.x, t.box.size.y)
        speed = math.hypot(t.velocity.x, t.velocity.y)
        if (t.motion_state not in (MotionState.QUASI_STATIC, MotionState.DYNAMIC) or not is_vehicle(t, config)
                or speed >= config.fast_mps):
            continue
        heading = None
        if t.motion_state == MotionState.DYNAMIC and speed >= config.creep_heading_mps:
            heading = (t.velocity.x / speed, t.velocity.y / speed)  # the way it moves
        elif len(t.history) >= 2:  # which way it came: its recent boxes, oldest first
            dx, dy = (float(d) for d in t.history[-1, 1:3] - t.history[0, 1:3])
            if (n := math.hypot(dx, dy)) >= 1.0:
                heading = (dx / n, dy / n)
        out.append(Standing(t.track_id, t.box.center.x, t.box.center.y, heading,
                            config.stopped_reach_m + side / 2 + robot_radius_m, speed))
    return out


RoadDirections = Callable[[float, float, float], Sequence[tuple[float, float]]]


def along_the_road(x: float, y: float, ux: float, uy: float, config: TrafficConfig,
                   road_directions: RoadDirections | None) -> tuple[float, float]:
    """The heading (ux, uy) of a mover at (x, y), turned onto the road it drives along when one
    runs within `road_snap_deg` of it (the module's doc); else as it is."""
    if road_directions is None or config.road_snap_deg <= 0.0:
        return ux, uy
    best, best_cos = (ux, uy), math.cos(math.radians(config.road_snap_deg))
    for rx, ry in road_directions(x, y, config.in_road_m):
        cos = rx * ux + ry * uy
        if abs(cos) >= best_cos:  # either way along it: the sign is the mover's
            best, best_cos = ((rx, ry) if cos >= 0.0 else (-rx, -ry)), abs(cos)
    return best


def strips(tracks: Sequence[MoverTrack], config: TrafficConfig, robot_radius_m: float,
           road_directions: RoadDirections | None = None) -> list[Strip]:
    """The strips of the tracks moving at `fast_mps` or more, and of the vehicles moving at
    `creep_heading_mps` or more, grown by the robot and the margin, each along its road where
    `road_directions` knows one (`along_the_road`); a vehicle's slower than `pull_away_top_mps`
    timed as one pulling away."""
    out = []
    grow = robot_radius_m + config.margin_m
    for t in tracks:
        speed = math.hypot(t.velocity.x, t.velocity.y)
        vehicle = is_vehicle(t, config)
        if t.motion_state != MotionState.DYNAMIC or speed < (config.creep_heading_mps if vehicle else config.fast_mps):
            continue
        ux, uy = along_the_road(t.box.center.x, t.box.center.y, t.velocity.x / speed, t.velocity.y / speed,
                                config, road_directions)
        c, s = math.cos(t.box.yaw), math.sin(t.box.yaw)
        hx, hy = t.box.size.x / 2, t.box.size.y / 2
        # the box's half extents along and across its direction of travel (a box's yaw from
        # the tracker need not be its heading)
        along = abs(hx * (c * ux + s * uy)) + abs(hy * (-s * ux + c * uy))
        across = abs(hx * (c * uy - s * ux)) + abs(hy * (s * uy + c * ux))
        pull_away = config.pull_away_mps2 if vehicle else 0.0
        out.append(Strip(t.track_id, t.box.center.x, t.box.center.y, ux, uy, speed, along + grow, across + grow,
                         pull_away, config.pull_away_top_mps))
    return out


def extended(states: np.ndarray, times: np.ndarray, extend_m: float, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
    """The (N, 2) points and times of a trajectory and of its continuation straight on past its
    end, a point every 0.2 m for `extend_m`, at `speed_mps`."""
    xy, t = states[:, :2], times
    if len(xy) < 2 or extend_m <= 0.0:
        return xy, t
    d = xy[-1] - xy[-2]
    n = float(np.hypot(*d))
    if n < 1e-6:
        heading = states[-1, 3]
        d, n = np.array([math.cos(heading), math.sin(heading)]), 1.0
    s = np.arange(0.2, extend_m + 1e-9, 0.2)
    more = xy[-1] + np.outer(s, d / n)
    return np.vstack([xy, more]), np.r_[t, t[-1] + s / max(speed_mps, 1e-3)]


def wait_before(states: np.ndarray, times: np.ndarray, tracks: Sequence[MoverTrack], config: TrafficConfig,
                robot_radius_m: float, speed_mps: float,
                in_road: Callable[[np.ndarray, float], np.ndarray] | None = None,
                road_directions: RoadDirections | None = None,
                ) -> tuple[int | None, Strip | Standing | None]:
    """Where the robot should stop for traffic: the index of the trajectory's last state to
    keep and the mover waited for, or (None, None) to go on as planned. `in_road(points,
    within_m)` says which points lie in a road (without it, standing vehicles are not judged);
    `road_directions` which way the roads run (`strips`)."""
    if not config.enabled or len(states) < 2:
        return None, None
    ways = strips(tracks, config, robot_radius_m, road_directions)
    standing = standing_vehicles(tracks, config, robot_radius_m) if config.stopped_vehicles and in_road else []
    if not ways and not standing:
        return None, None
    xy, t = extended(states, times - times[0], config.extend_m, speed_mps)
    inside = np.zeros(len(xy), bool)  # in a strip whose mover has not passed yet
    first, waited = len(xy), None
    if standing:
        road = None
        for car in standing:
            covered = car.covers(xy[:, 0], xy[:, 1])
            if not covered.any():
                continue
            if road is None:
                road = in_road(xy, config.in_road_m)
            covered &= road
            inside |= covered  # it may go any moment: every covered point is a clash
            if covered.any() and (k := int(np.argmax(covered))) < first:
                first, waited = k, car
    for way in ways:
        across = way.across(xy[:, 0], xy[:, 1]) <= way.half_width
        s = way.along(xy[:, 0], xy[:, 1])
        ahead = s >= -way.half_length  # behind the mover's tail (and the margins) it has passed
        arrives = way.time_to(s - way.half_length)  # when the mover's front gets to each point
        leaves = way.time_to(s + way.half_length)  # and its tail has gone by
        in_way = across & ahead
        if not in_way.any() or arrives[in_way].min() > config.horizon_s:
            continue
        inside |= in_way
        clash = in_way & (t >= arrives - config.gap_s) & (t <= leaves + config.gap_s)
        if clash.any() and (k := int(np.argmax(clash))) < first:
            first, waited = k, way
    if waited is None or inside[0]:
        return None, None  # nothing in the way, or the robot is in a lane already: it gets out
    stop = int(np.flatnonzero(~inside[:first])[-1])  # the point before it where it may stand
    if stop >= len(states) - 1:
        return None, None  # that lies past the trajectory's end: it can all be driven
    return stop, waited


def ways_out(xy: tuple[float, float], tracks: Sequence[MoverTrack], config: TrafficConfig,
             robot_radius_m: float, heading: float | None = None,
             road_directions: RoadDirections | None = None) -> tuple[list[tuple[float, float]], Strip | None]:
    """A robot in the way of a fast mover that gets to it within `clear_within_s`: the points
    to step out to, best first (beside the strip of the soonest such mover, the robot's side
    first; with the robot's `heading`, each first `clear_ahead_m` on along the lane the way it
    faces, then square beside it), each outside every strip whose mover comes within that
    time; ([], None) when the robot is in no such way (or `clear_lane` is off)."""
    if not (config.enabled and config.clear_lane):
        return [], None
    x, y = np.array([xy[0]]), np.array([xy[1]])
    ways = strips(tracks, config, robot_radius_m, road_directions)
    coming = [w for w in ways if w.comes_within(x, y, config.clear_within_s)[0]]
    if not coming:
        return [], None
    soonest = min(coming, key=lambda w: float(w.time_to(w.along(x, y))[0]))
    if float(soonest.time_to(soonest.along(x, y) - soonest.half_length)[0]) < config.clear_min_s:
        return [], None  # too late to walk out: the barriers hold the robot
    right = float(soonest.right_of(x, y)[0])
    first = 1.0 if right >= 0.0 else -1.0
    # along the lane, the way the robot faces: its heading's share of the lane's direction
    on = config.clear_ahead_m * (math.cos(heading) * soonest.ux + math.sin(heading) * soonest.uy) \
        if heading is not None else 0.0
    points = []
    for side in (first, -first):
        shift = side * (soonest.half_width + config.clear_extra_m) - right
        beside = (xy[0] + soonest.uy * shift, xy[1] - soonest.ux * shift)
        if abs(on) > 1e-3:
            points.append((beside[0] + soonest.ux * on, beside[1] + soonest.uy * on))
        points.append(beside)
    px, py = np.array([p[0] for p in points]), np.array([p[1] for p in points])
    clear = np.ones(len(points), bool)
    for w in ways:  # not out of one car's way into another's
        clear &= ~w.comes_within(px, py, config.clear_within_s)
    return [p for p, ok in zip(points, clear, strict=True) if ok], soonest
