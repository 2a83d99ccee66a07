"""A hashed 2D grid of ids by position: the graph's neighbour lookups cost the same with a
hundred nodes or a hundred thousand (no O(N) scan, no O(N²) distance matrix)."""

from __future__ import annotations

import math
from collections.abc import Callable, Hashable


class Grid:
    def __init__(self, cell_m: float) -> None:
        if cell_m <= 0:
            raise ValueError("cell_m must be positive")
        self.cell_m = cell_m
        self._cells: dict[tuple[int, int], set[Hashable]] = {}

    def cell(self, x: float, y: float) -> tuple[int, int]:
        return math.floor(x / self.cell_m), math.floor(y / self.cell_m)

    def add(self, item: Hashable, x: float, y: float) -> None:
        self._cells.setdefault(self.cell(x, y), set()).add(item)

    def discard(self, item: Hashable, x: float, y: float) -> None:
        cell = self._cells.get(self.cell(x, y))
        if cell is not None:
            cell.discard(item)
            if not cell:
                del self._cells[self.cell(x, y)]

    def move(self, item: Hashable, old: tuple[float, float], new: tuple[float, float]) -> None:
        if self.cell(*old) != self.cell(*new):
            self.discard(item, *old)
            self.add(item, *new)

    def within(self, x: float, y: float, radius_m: float, position: Callable[[Hashable], tuple[float, float]]) -> list[Hashable]:
        """Items within `radius_m` of (x, y) (radius at most one cell), `position(item)` giving
        each one's (x, y)."""
        if radius_m > self.cell_m:
            raise ValueError("radius larger than a cell: make the cells larger")
        cx, cy = self.cell(x, y)
        found = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for item in self._cells.get((cx + dx, cy + dy), ()):
                    px, py = position(item)
                    if math.hypot(px - x, py - y) <= radius_m:
                        found.append(item)
        return found

    def around(self, x: float, y: float, radius_m: float, position: Callable[[Hashable], tuple[float, float]]) -> list[Hashable]:
        """Items within `radius_m` of (x, y), for any radius (the cells it spans are visited)."""
        x0, y0 = self.cell(x - radius_m, y - radius_m)
        x1, y1 = self.cell(x + radius_m, y + radius_m)
        found = []
        for cx in range(x0, x1 + 1):
            for cy in range(y0, y1 + 1):
                for item in self._cells.get((cx, cy), ()):
                    px, py = position(item)
                    if math.hypot(px - x, py - y) <= radius_m:
                        found.append(item)
        return found
