"""The local path: around a new obstacle with the robot's clearance, smooth (bounded
curvature), headings along it, stamped at 10 Hz; and clear refusals when there is no way."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.local_path import FreeSpace, LocalPlanner, LocalPlannerConfig, curvature

CELL = 0.1


def grid_with(walls: list[tuple[float, float, float, float]], size_m: float = 20.0):
    """A grid of `size_m` around (0, 0) with rectangular obstacles (x0, y0, x1, y1)."""
    n = int(size_m / CELL)
    grid = np.zeros((n, n), bool)
    origin = (-size_m / 2, -size_m / 2)
    for x0, y0, x1, y1 in walls:
        c0, c1 = int((x0 - origin[0]) / CELL), int((x1 - origin[0]) / CELL)
        r0, r1 = int((y0 - origin[1]) / CELL), int((y1 - origin[1]) / CELL)
        grid[r0:r1, c0:c1] = True
    return grid, origin


def test_free_space_is_the_obstacles_inflated_by_the_robot():
    grid, origin = grid_with([(0.0, -1.0, 1.0, 1.0)])
    space = FreeSpace(grid, origin, CELL, radius_m=0.4)
    assert not space.free(0.5, 0.0) and not space.free(-0.3, 0.0) and space.free(-0.6, 0.0)
    assert not space.free(50.0, 0.0)  # outside the grid is not free


def test_the_path_goes_around_a_new_obstacle_smooth_with_headings_and_times():
    grid, origin = grid_with([(-0.5, -3.0, 0.5, 3.0)])  # a 6 m wall across the straight line
    plan = LocalPlanner(LocalPlannerConfig(time_budget_s=0.2)).plan(grid, origin, CELL, (-6.0, 0.0), (6.0, 0.0))
    assert plan.ok, plan.reason
    space = FreeSpace(grid, origin, CELL, radius_m=0.4)
    xy = plan.states[:, :2]
    assert space.free_points(xy).all()  # clear of the wall by the robot's radius all along
    assert np.abs(xy[:, 1]).max() > 3.0  # it went round the end of the wall
    assert np.hypot(*(xy[-1] - (6.0, 0.0))) < 0.3 and np.hypot(*(xy[0] - (-6.0, 0.0))) < 1e-6
    # stamped at 10 Hz, never faster than the cruise speed
    assert np.allclose(np.diff(plan.times)[:-1], 0.1)
    step = np.hypot(*np.diff(xy, axis=0).T)
    assert step.max() <= 1.2 * 0.1 + 1e-6
    # headings follow the path, and it turns no tighter than a 0.5 m radius where it is smoothed
    direction = np.arctan2(*np.diff(xy, axis=0).T[::-1])
    moving = step > 1e-3
    diff = np.abs(np.angle(np.exp(1j * (plan.states[:-1, 3][moving] - direction[moving]))))
    assert np.median(diff) < 0.05
    if plan.smoothed:  # a smooth curve: headings along it everywhere, and no tight turns
        assert diff.max() < 0.35 and np.percentile(curvature(xy[np.r_[True, moving]]), 95) < 2.0
    else:  # the straight-segment fallback turns at its corners: half the turn there, at most
        legs = np.diff(plan.path, axis=0)
        legs = legs[np.hypot(*legs.T) > 1e-6]
        turns = np.abs(np.angle(np.exp(1j * np.diff(np.arctan2(legs[:, 1], legs[:, 0])))))
        assert diff.max() <= turns.max() / 2 + 0.05
    assert plan.planner in ("InformedRRTstar", "RRTConnect") and plan.solve_ms > 0


def test_no_way_gives_a_reason_not_a_path():
    boxed = grid_with([(3.0, -3.0, 3.5, 3.0), (-3.5, -3.0, -3.0, 3.0), (-3.5, 3.0, 3.5, 3.5), (-3.5, -3.5, 3.5, -3.0)])
    plan = LocalPlanner(LocalPlannerConfig(time_budget_s=0.05)).plan(*boxed, CELL, (0.0, 0.0), (8.0, 0.0))
    assert not plan.ok and "no free path" in plan.reason
    wall = grid_with([(-0.5, -3.0, 0.5, 3.0)])
    assert "obstacle" in LocalPlanner().plan(*wall, CELL, (0.0, 0.0), (6.0, 0.0)).reason
    assert "look-ahead" in LocalPlanner().plan(*wall, CELL, (-6.0, 0.0), (0.2, 0.0)).reason


@pytest.mark.parametrize("goal", [(5.0, 0.0), (3.0, 4.0), (-4.0, -3.0)])
def test_in_open_space_the_path_is_nearly_straight(goal):
    grid, origin = grid_with([])
    # Informed-RRT* improves its path for a wall-clock budget: 0.2 s, not the service's
    # 0.03, so that a busy machine (a fresh-clone run beside a benchmark got a 14.8 m path
    # for 5 m) still gives it the iterations to straighten the path
    plan = LocalPlanner(LocalPlannerConfig(time_budget_s=0.2)).plan(grid, origin, CELL, (0.0, 0.0), goal)
    length = float(np.hypot(*np.diff(plan.states[:, :2], axis=0).T).sum())
    assert plan.ok and length < 1.1 * math.hypot(*goal) + 0.3


def test_a_passage_too_narrow_for_the_search_margin_is_still_taken():
    """A 1.0 m gap: free for a 0.4 m robot (0.2 m to spare), not with the search's margin."""
    grid, origin = grid_with([(-0.5, -10.0, 0.5, -0.5), (-0.5, 0.5, 0.5, 10.0)])
    # (the search is anytime and the budget wall-clock: 0.1 s was at times too little on a busy machine)
    plan = LocalPlanner(LocalPlannerConfig(time_budget_s=0.5)).plan(grid, origin, CELL, (-5.0, 0.0), (5.0, 0.0))
    assert plan.ok, plan.reason
    assert FreeSpace(grid, origin, CELL, radius_m=0.4).free_points(plan.states[:, :2]).all()


def test_a_robot_inside_a_clearance_leaves_it_the_shortest_way_then_plans():
    """A wall seen only now, 0.3 m from the robot (its radius is 0.4): the path starts at the
    robot, leaves the clearance straight away, and is free from there on."""
    grid, origin = grid_with([(0.5, -3.0, 1.0, 3.0)])
    config = LocalPlannerConfig()
    plan = LocalPlanner(config).plan(grid, origin, CELL, (0.2, 0.0), (-5.0, 2.0))
    assert plan.ok, plan.reason
    states = plan.states[:, :2]
    assert np.allclose(states[0], (0.2, 0.0), atol=1e-6)
    space = FreeSpace(grid, origin, CELL, config.robot_radius_m)
    outside = np.hypot(states[:, 0] - 0.2, states[:, 1]) > config.escape_m + CELL
    assert space.free_points(states[outside]).all() and outside.sum() > 10
    assert states[:, 0].max() <= 0.2 + 1e-6  # away from the wall, never toward it
