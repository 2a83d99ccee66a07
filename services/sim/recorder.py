"""The simulator's flight recorder: the last seconds of a run, kept so that a contact can be
told with how it came about, not only how it ended.

    recorder = FlightRecorder(seconds=3.0)
    recorder.record(stamp, state, (v, omega, reason), crowd.agents, tracks, planner_status)  # each tick
    lines = recorder.story(("agent", 1000040))   # on a contact: one line every 0.5 s up to it

A contact report (`Simulation.contact_report`) says where the robot and the mover were when
they touched. In a long benchmark that is rarely enough to tell why: a car that stopped
across the robot's way a second before, or one the perception still tracked as driving off,
looks the same at the moment of contact. So each tick keeps the robot's true state, the
command it drove on and the controller's reason, the planner's state and reason, every agent
near the robot as it truly was, and the tracks the perception last published near it; a
contact with an agent is told with the agent as it was and as it was tracked (the nearest
track to its true centre), tick by tick. Pure: no bus, no clock; the shell feeds it.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Hashable, Iterable
from dataclasses import dataclass

from services.sim.agents import Agent
from services.sim.robot import RobotState
from shared.messages import MoverTracks, NavStatus


def in_robot_frame(state: RobotState, x: float, y: float) -> tuple[float, float]:
    """A map point as (ahead, left) of the robot."""
    dx, dy = x - state.x, y - state.y
    c, s = math.cos(state.yaw), math.sin(state.yaw)
    return c * dx + s * dy, -s * dx + c * dy


@dataclass(frozen=True)
class TrackSeen:
    """One of perception's tracks as the recorder keeps it."""

    track_id: int
    label: str
    state: str
    x: float
    y: float
    vx: float
    vy: float
    length: float
    width: float


@dataclass(frozen=True)
class Frame:
    stamp: float
    robot: RobotState
    command: tuple[float, float, str]  # what the robot drove on this step, and why
    planner: str | None  # the planner's state and reason; None where it is not followed
    agents: dict[Hashable, tuple[float, float, float, float]]  # id → x, y, vx, vy (the truth)
    tracks: tuple[TrackSeen, ...] | None  # None where perception's tracks are not followed


def _heading(vx: float, vy: float) -> str:
    speed = math.hypot(vx, vy)
    return f"{speed:.1f} m/s heading {math.degrees(math.atan2(vy, vx)):.0f} deg" if speed > 0.05 else "standing"


class FlightRecorder:
    """The last `seconds` of ticks; agents and tracks within `radius_m` of the robot."""

    def __init__(self, seconds: float = 3.0, radius_m: float = 15.0) -> None:
        if seconds <= 0 or radius_m <= 0:
            raise ValueError("seconds and radius_m must be positive")
        self.seconds, self.radius_m = seconds, radius_m
        self.frames: deque[Frame] = deque()

    def record(self, stamp: float, state: RobotState, command: tuple[float, float, str], agents: Iterable[Agent],
               tracks: MoverTracks | None = None, planner: NavStatus | None = None) -> None:
        r2 = self.radius_m ** 2
        near = {a.id: (a.x, a.y, a.vx, a.vy) for a in agents if (a.x - state.x) ** 2 + (a.y - state.y) ** 2 <= r2}
        seen = None
        if tracks is not None:
            seen = tuple(
                TrackSeen(t.track_id, t.label, t.motion_state.value, t.box.center.x, t.box.center.y,
                          t.velocity.x, t.velocity.y, max(t.box.size.x, t.box.size.y), min(t.box.size.x, t.box.size.y))
                for t in tracks.tracks
                if (t.box.center.x - state.x) ** 2 + (t.box.center.y - state.y) ** 2 <= r2)
        said = None
        if planner is not None:
            said = planner.state.value + (f" ({planner.reason})" if planner.reason else "")
        self.frames.append(Frame(stamp, state, command, said, near, seen))  # RobotState is frozen: kept as it is
        while self.frames and stamp - self.frames[0].stamp > self.seconds + 1e-9:
            self.frames.popleft()

    def story(self, obstacle_id: Hashable, every_s: float = 0.5, what: str = "it") -> list[str]:
        """The recorded seconds up to now, one line every `every_s` (the last tick's first,
        then back in time, shown oldest first): the robot, its command, the planner and, for an
        agent (`("agent", id)`), where the agent was from the robot, how it moved and how
        perception tracked it."""
        if not self.frames:
            return []
        kind, key = obstacle_id if isinstance(obstacle_id, tuple) and len(obstacle_id) == 2 else ("", obstacle_id)
        picked, due = [], self.frames[-1].stamp
        for frame in reversed(self.frames):
            if frame.stamp <= due + 1e-6:
                picked.append(frame)
                due = frame.stamp - every_s
        end = self.frames[-1].stamp
        return [self._line(f, end, key if kind == "agent" else None, what) for f in reversed(picked)]

    @staticmethod
    def _line(frame: Frame, end: float, agent_id: Hashable | None, what: str) -> str:
        r = frame.robot
        v, omega, why = frame.command
        parts = [f"{frame.stamp - end:+.1f} s: robot ({r.x:.2f}, {r.y:.2f}) v {r.v:.2f} heading "
                 f"{math.degrees(r.yaw):.0f} deg, command v {v:.2f} w {omega:.2f} ({why or 'tracking'})"]
        if frame.planner is not None:
            parts.append(f"planner {frame.planner}")
        if agent_id is not None:
            truth = frame.agents.get(agent_id)
            if truth is None:
                parts.append(f"{what} not within the recorder's radius")
            else:
                x, y, vx, vy = truth
                ahead, left = in_robot_frame(r, x, y)
                parts.append(f"{what} {ahead:+.2f} m ahead {left:+.2f} m left, {_heading(vx, vy)}")
                parts.append(FlightRecorder._tracked(frame.tracks, x, y))
        return "; ".join(parts)

    @staticmethod
    def _tracked(tracks: tuple[TrackSeen, ...] | None, x: float, y: float) -> str:
        if tracks is None:
            return "perception's tracks not followed"
        best = min(tracks, key=lambda t: math.hypot(t.x - x, t.y - y), default=None)
        if best is None or math.hypot(best.x - x, best.y - y) > max(2.0, best.length):
            return "not tracked"
        off = math.hypot(best.x - x, best.y - y)
        return (f"tracked as {best.track_id} ({best.label}, {best.state}, {_heading(best.vx, best.vy)}, "
                f"{best.length:.1f} x {best.width:.1f} m, {off:.2f} m off)")
