"""The goal book's re-grounding rule: a goal follows a clearly better target, not a tie."""

from __future__ import annotations

from services.retrieval.core import Hit
from services.retrieval.goals import GoalBook, GoalRecord, better_target
from shared.messages import NavState, NavStatus


def hit(node_id: str, score: float) -> Hit:
    return Hit(node_id=node_id, kind="object", label=node_id, x=0.0, y=0.0, z=0.0, lat=None, lon=None,
               score=score, relevance=score, path=[node_id], path_score=1.0)


def record(node_id: str = "object/1", score: float = 0.6) -> GoalRecord:
    return GoalRecord("g", "the mailbox", 0.0, {"node_id": node_id, "score": score})


def test_a_clearly_better_new_match_takes_over():
    assert better_target(record(), [hit("object/9", 0.8), hit("object/1", 0.62)], 0.05).node_id == "object/9"


def test_a_near_tie_or_the_same_target_keeps_the_goal():
    assert better_target(record(), [hit("object/9", 0.65), hit("object/1", 0.62)], 0.05) is None
    assert better_target(record(), [hit("object/1", 0.9)], 0.05) is None
    assert better_target(record(), [], 0.05) is None


def test_a_target_gone_from_the_answer_is_weighed_by_the_score_it_was_chosen_with():
    assert better_target(record(score=0.6), [hit("object/9", 0.63)], 0.05) is None
    assert better_target(record(score=0.6), [hit("object/9", 0.7)], 0.05).node_id == "object/9"


def test_a_target_that_left_the_graph_gives_way_to_the_best_hit():
    # seen gone (or moved and mapped anew): even a weaker match beats a target that is not there
    assert better_target(record(score=0.6), [hit("object/9", 0.5)], 0.05, still_there=False).node_id == "object/9"
    assert better_target(record(score=0.6), [hit("object/9", 0.5)], 0.05, still_there=True) is None


def near_start(node_id: str, score: float, relevance: float) -> Hit:
    """A hit that ranks by nearness to where the goal was given, not by its words."""
    return Hit(node_id=node_id, kind="place", label=node_id, x=0.0, y=0.0, z=0.0, lat=None, lon=None,
               score=score, relevance=relevance, path=[node_id], path_score=1.0)


def test_a_target_that_left_the_graph_gives_way_only_to_the_same_kind_of_thing():
    potted_plant = GoalRecord("g", "find the potted plant", 0.0,
                              {"node_id": "object/29", "score": 0.7, "relevance": 0.9})
    platform = near_start("place/platform-6", score=0.8, relevance=0.6)
    assert better_target(potted_plant, [platform], 0.05, still_there=False) is None
    another_plant = near_start("object/40", score=0.5, relevance=0.85)
    assert better_target(potted_plant, [another_plant, platform], 0.05, still_there=False).node_id == "object/40"
    # a goal recorded before relevance was kept: the best hit, as before
    old = GoalRecord("g", "find the potted plant", 0.0, {"node_id": "object/29", "score": 0.7})
    assert better_target(old, [platform], 0.05, still_there=False).node_id == "place/platform-6"


def test_the_same_target_moved_by_the_graph_is_followed():
    moved = Hit(node_id="object/1", kind="object", label="bench", x=4.0, y=0.0, z=0.0, lat=None, lon=None,
                score=0.6, relevance=0.6, path=["object/1"], path_score=1.0)
    here = {"node_id": "object/1", "score": 0.6, "x": 0.0, "y": 0.0}
    assert better_target(GoalRecord("g", "the bench", 0.0, here), [moved], 0.05).x == 4.0
    near = {"node_id": "object/1", "score": 0.6, "x": 3.5, "y": 0.0}
    assert better_target(GoalRecord("g", "the bench", 0.0, near), [moved], 0.05) is None


def test_a_new_goal_replaces_the_one_under_way():
    """The planner follows one goal: the one it was following is over, and is never asked
    again (a goal left under way once sent the robot back to it in the middle of the next)."""
    book = GoalBook()
    first = book.create("the mailbox", {"node_id": "object/1"}, {}, 10.0)
    book.on_status(NavStatus(stamp=11.0, goal_id=first.goal_id, state=NavState.NAVIGATING))
    second = book.create("the bench", {"node_id": "object/2"}, {}, 12.0)
    assert book.active() == [second]
    assert first.state == NavState.CANCELLED and first.reason == f"replaced by goal {second.goal_id}"
    book.on_status(NavStatus(stamp=13.0, goal_id=first.goal_id, state=NavState.NAVIGATING))  # a late word
    assert book.active() == [second]


def test_a_better_placed_hit_of_another_kind_does_not_take_over():
    """Scores mix the words with where things stand: a thing newly seen by the anchor may
    outscore the target while being less what was asked for. It takes over only if it is as
    relevant to the words (within the margin)."""
    planter = GoalRecord("g", "the planter box beside Topelia", 0.0,
                         {"node_id": "object/3", "score": 0.5, "relevance": 0.8})
    newspaper_box = near_start("object/9", score=0.9, relevance=0.7)
    plant_pot = near_start("object/3", score=0.5, relevance=0.8)
    assert better_target(planter, [newspaper_box, plant_pot], 0.05) is None
    assert better_target(planter, [newspaper_box], 0.05) is None  # the target's own, as it was chosen
    planter_box = near_start("object/12", score=0.9, relevance=0.97)
    assert better_target(planter, [planter_box, newspaper_box, plant_pot], 0.05).node_id == "object/12"
