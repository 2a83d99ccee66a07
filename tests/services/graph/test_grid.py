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
