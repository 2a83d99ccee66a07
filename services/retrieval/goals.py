"""The goals the API was given and what became of them (pure bookkeeping).

A goal is created resolved (its target node chosen), then follows the planner's `NavStatus`
for its id; a cancelled or finished goal stays readable. Old finished goals are forgotten
beyond `keep` so the book does not grow without end.
"""

from __future__ import annotations

import math
import uuid
from collections import OrderedDict
from dataclasses import dataclass, field

from shared.messages import NavGoal, NavState, NavStatus

FINAL = (NavState.REACHED, NavState.FAILED, NavState.CANCELLED)


@dataclass
class GoalRecord:
    goal_id: str
    instruction: str
    created: float
    target: dict
    state: NavState = NavState.PLANNING
    reason: str = ""
    distance_remaining_m: float | None = None
    updated: float = 0.0
    answer: dict = field(default_factory=dict)
    sent: NavGoal | None = None  # what went to the planner (sent again when the planner restarts)
    # where the robot was when the goal was given: "the mailbox" meant the nearest from there,
    # and asking again later weighs nearness from the same place (the graph changed, not the words)
    origin: tuple[float, float] | None = None


class GoalBook:
    def __init__(self, keep: int = 1000) -> None:
        self.keep = keep
        self.goals: OrderedDict[str, GoalRecord] = OrderedDict()

    def create(self, instruction: str, target: dict, answer: dict, now: float) -> GoalRecord:
        """A new goal. The robot follows one goal at a time: the planner drops the one it had
        for this one, so the goals still under way are over here too (else asking them again
        would send the robot back to one of them)."""
        record = GoalRecord(uuid.uuid4().hex[:12], instruction, now, target, answer=answer, updated=now)
        for old in self.active():
            old.state, old.reason, old.updated = NavState.CANCELLED, f"replaced by goal {record.goal_id}", now
        self.goals[record.goal_id] = record
        finished = [g for g, r in self.goals.items() if r.state in FINAL]
        for goal_id in finished[: max(0, len(self.goals) - self.keep)]:
            del self.goals[goal_id]
        return record

    def get(self, goal_id: str) -> GoalRecord | None:
        return self.goals.get(goal_id)

    def on_status(self, status: NavStatus) -> bool:
        """Take the planner's word for a goal; False for a goal this book does not know."""
        record = self.goals.get(status.goal_id or "")
        if record is None:
            return False
        if record.state == NavState.CANCELLED:
            return True  # cancelled here: a late "navigating" from the planner does not revive it
        record.state, record.reason = status.state, status.reason
        record.distance_remaining_m = status.distance_remaining_m
        record.updated = status.stamp
        return True

    def active(self) -> list[GoalRecord]:
        """The goals not yet reached, failed or cancelled, oldest first."""
        return [r for r in self.goals.values() if r.state not in FINAL]

    def cancel(self, goal_id: str, now: float) -> GoalRecord | None:
        record = self.goals.get(goal_id)
        if record is not None and record.state not in FINAL:
            record.state, record.reason, record.updated = NavState.CANCELLED, "cancelled over HTTP", now
        return record


def better_target(record: GoalRecord, hits: list, margin: float, still_there: bool = True,
                  moved_m: float = 1.0) -> object | None:
    """The goal asked again on a newer graph: the hit to drive to instead, or None. A new best
    hit wins only by `margin` over the current target's own score in the same answer (or the
    score it was chosen with, when it is no longer among the hits), so two near-equal
    candidates do not trade places every time the robot moves. A target that has left the
    graph (`still_there` False: the bench was seen gone, or it moved and was mapped anew)
    gives way to the best hit whatever its score, if that is the same kind of thing: its
    relevance to the words within 2 × `margin` of the target's. Otherwise the goal stays where
    the target was last seen: a tram platform near the start is no answer to "the potted
    plant" that the robot, standing beside it, no longer sees. A target still there gives way
    only to a hit at least as relevant to the words (within `margin`): a newspaper box newly
    seen by the anchor is no better answer to "the planter box beside Topelia" than the plant
    pot the goal went to, however well it stands. The same target wins again when
    the graph has moved it by `moved_m` or more, so the goal goes where it is now."""
    if not hits:
        return None
    best = hits[0]
    current = record.target.get("node_id")
    if best.node_id == current:
        # the same thing, seen better: follow it once it has moved (a refined position)
        x, y = record.target.get("x"), record.target.get("y")
        if x is None or y is None or math.hypot(best.x - x, best.y - y) < moved_m:
            return None
        return best
    if not still_there:
        relevance = record.target.get("relevance")
        if relevance is not None and best.relevance < relevance - 2 * margin:
            return None
        return best
    held = next((h for h in hits if h.node_id == current), None)
    old = held.score if held is not None else record.target.get("score", 0.0)
    relevance = held.relevance if held is not None else record.target.get("relevance")
    if relevance is not None and best.relevance < relevance - margin:
        return None  # nearer, or where the words put it, but less the thing asked for
    return best if best.score >= old + margin else None
