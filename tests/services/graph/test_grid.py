"""The hashed grid: neighbours across cell borders, moves and removals."""

from __future__ import annotations

import pytest

from services.graph.grid import Grid


def test_neighbours_within_a_radius_across_cell_borders_moves_and_removals():
    grid, where = Grid(2.0), {"a": (1.9, 1.9), "b": (2.1, 2.1), "c": (5.0, 5.0)}
    for item, (x, y) in where.items():
        grid.add(item, x, y)
    assert sorted(grid.within(2.0, 2.0, 1.0, where.get)) == ["a", "b"]
    grid.move("c", where["c"], (2.5, 2.0))
    where["c"] = (2.5, 2.0)
    assert sorted(grid.within(2.0, 2.0, 1.0, where.get)) == ["a", "b", "c"]
    grid.discard("a", *where["a"])
    assert sorted(grid.within(2.0, 2.0, 1.0, where.get)) == ["b", "c"]
    with pytest.raises(ValueError):
        grid.within(0.0, 0.0, 3.0, where.get)


def test_around_reaches_past_one_cell() -> None:
    grid = Grid(1.5)
    points = {i: (float(i), 0.0) for i in range(-20, 21)}
    for i, (x, y) in points.items():
        grid.add(i, x, y)
    assert sorted(grid.around(0.0, 0.0, 10.0, points.__getitem__)) == list(range(-10, 11))
    assert grid.around(100.0, 0.0, 10.0, points.__getitem__) == []
