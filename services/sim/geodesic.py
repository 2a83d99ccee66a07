"""The shortest way the robot can drive between two points among the static obstacles: the
l* of SPL on the free way (`spl_free`), beside the walking route's, which goes round what the
robot may cross (an open square, a plaza the map draws no path over).

Pure: no clock, no I/O.

    free_space_path_m(static, start, target, radius_m=0.35, via=walk_polyline)
    free_space_path_m(static, start, centroid, 0.35, target_area=footprint)   # to a building

The obstacles (buildings and objects, as the contact model has them) are drawn on a grid of
`resolution_m` cells over the box of the two points and `via` (the walking route: the
shortest free path rarely strays outside it), grown by `margin_m`; cells nearer an obstacle
than the robot's radius are blocked. Dijkstra over the grid's 8 neighbours finds the way;
pulling the string tight (from each corner, the farthest later cell in straight sight)
takes out the grid's zig-zag, so the length is close to the Euclidean one (a few per cent
long at worst, never shorter than a real path by more than a cell). A target inside an
obstacle (an object) is reached at the free cell nearest it; with `target_area` (a
building's footprint: reaching its outline is reaching it) at the nearest free cell beside
that area. None when no way joins them inside the box.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import shapely
from PIL import Image, ImageDraw
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry.base import BaseGeometry

from services.sim.scoring import StaticObstacles

# the 8 neighbours of a cell and the length of each step, in cells
_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))


def free_space_path_m(
    static: StaticObstacles | None,
    start: Sequence[float],
    target: Sequence[float],
    radius_m: float,
    *,
    via: np.ndarray | Sequence[Sequence[float]] | None = None,
    target_area: BaseGeometry | None = None,
    resolution_m: float = 0.25,
    margin_m: float = 20.0,
) -> float | None:
    """Length in metres of the shortest collision-free way from `start` to `target` for a
    disc of `radius_m`, or None if none lies inside the box (see the module's docstring)."""
    points = [np.asarray(start, float)[:2], np.asarray(target, float)[:2]]
    if via is not None and len(via):
        points.extend(np.asarray(via, float).reshape(-1, 2))
    if target_area is not None:
        x_min, y_min, x_max, y_max = target_area.bounds
        points.extend([np.array([x_min, y_min]), np.array([x_max, y_max])])
    pts = np.vstack(points)
    x0, y0 = pts.min(axis=0) - margin_m
    x1, y1 = pts.max(axis=0) + margin_m
    width = int(math.ceil((x1 - x0) / resolution_m)) + 1
    height = int(math.ceil((y1 - y0) / resolution_m)) + 1

    blocked = _blocked(static, (x0, y0), resolution_m, (width, height), radius_m)

    def cell(p: Sequence[float]) -> tuple[int, int]:
        return (min(height - 1, max(0, int(round((p[1] - y0) / resolution_m)))),
                min(width - 1, max(0, int(round((p[0] - x0) / resolution_m)))))

    src = _nearest_free(blocked, cell(start))
    if target_area is None:
        dst = _nearest_free(blocked, cell(target))
        goals = None if dst is None else np.array([dst[0] * width + dst[1]])
    else:
        # the free cells that touch the area (within the robot's radius and a cell of it)
        reach = _blocked(StaticObstacles([0], [target_area]), (x0, y0), resolution_m, (width, height),
                         radius_m + 1.5 * resolution_m)
        goals = np.flatnonzero((reach & ~blocked).ravel())
        dst = None
    if src is None or goals is None or not goals.size:
        return None
    path = _grid_path(blocked, src, goals)
    if path is None:
        return None
    corners = _pull_tight(blocked, path)
    xy = np.array([(x0 + c * resolution_m, y0 + r * resolution_m) for r, c in corners])
    # the cells stand for the points: the ends are the points themselves when they are free
    if not blocked[src]:
        xy[0] = points[0]
    if dst is not None and not blocked[dst] and dst == cell(target):
        xy[-1] = points[1]
    return float(np.linalg.norm(np.diff(xy, axis=0), axis=1).sum())


def _blocked(static: StaticObstacles | None, origin: tuple[float, float], resolution_m: float,
             size: tuple[int, int], radius_m: float) -> np.ndarray:
    """(height, width) bool: cells whose centre is within `radius_m` of an obstacle."""
    width, height = size
    x0, y0 = origin
    image = Image.new("1", (width, height), 0)
    if static is not None and len(static):
        draw = ImageDraw.Draw(image)
        box = shapely.box(x0, y0, x0 + width * resolution_m, y0 + height * resolution_m)
        for i in static.tree.query(box, predicate="intersects").tolist():
            for polygon in _polygons(static.geoms[i]):
                def pixels(ring) -> list[tuple[float, float]]:
                    c = np.asarray(ring.coords)
                    return list(zip(((c[:, 0] - x0) / resolution_m).tolist(), ((c[:, 1] - y0) / resolution_m).tolist(), strict=True))
                draw.polygon(pixels(polygon.exterior), fill=1, outline=1)
                for hole in polygon.interiors:  # a courtyard is open ground
                    draw.polygon(pixels(hole), fill=0, outline=0)
    occupied = np.asarray(image, dtype=bool)
    if not occupied.any():
        return occupied
    # distance from each free cell to the nearest occupied one, in metres
    clearance = ndimage.distance_transform_edt(~occupied) * resolution_m
    return clearance < radius_m


def _polygons(geom) -> list:
    if isinstance(geom, shapely.Polygon):
        return [geom]
    if hasattr(geom, "geoms"):
        return [p for g in geom.geoms for p in _polygons(g)]
    return [shapely.Polygon(geom.buffer(0.05).exterior)] if not geom.is_empty else []


def _nearest_free(blocked: np.ndarray, cell: tuple[int, int]) -> tuple[int, int] | None:
    if not blocked[cell]:
        return cell
    if blocked.all():
        return None
    _, (rows, cols) = ndimage.distance_transform_edt(blocked, return_indices=True)
    return int(rows[cell]), int(cols[cell])


def _grid_path(blocked: np.ndarray, src: tuple[int, int], goals: np.ndarray) -> list[tuple[int, int]] | None:
    """Cells from `src` to the nearest of `goals` (flat cell indices) along the shortest
    8-connected way through free cells."""
    height, width = blocked.shape
    index = np.arange(height * width).reshape(height, width)
    rows, cols, weights = [], [], []
    for dr, dc, length in _STEPS:
        r0, r1 = max(0, -dr), height - max(0, dr)
        c0, c1 = max(0, -dc), width - max(0, dc)
        a = ~blocked[r0:r1, c0:c1]
        b = ~blocked[r0 + dr:r1 + dr, c0 + dc:c1 + dc]
        both = a & b
        if dr and dc:  # no corner cutting: both cells beside a diagonal step are free too
            both &= ~blocked[r0 + dr:r1 + dr, c0:c1] & ~blocked[r0:r1, c0 + dc:c1 + dc]
        u = index[r0:r1, c0:c1][both]
        v = index[r0 + dr:r1 + dr, c0 + dc:c1 + dc][both]
        rows.append(u)
        cols.append(v)
        weights.append(np.full(u.size, length))
    graph = coo_matrix((np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(height * width, height * width)).tocsr()
    source = int(index[src])
    distances, predecessors = dijkstra(graph, directed=False, indices=source, return_predecessors=True, limit=np.inf)
    goal = int(goals[np.argmin(distances[goals])])
    if not np.isfinite(distances[goal]):
        return None
    path = [goal]
    while path[-1] != source:
        path.append(int(predecessors[path[-1]]))
    path.reverse()
    return [(p // width, p % width) for p in path]


def _in_sight(blocked: np.ndarray, a: tuple[int, int], b: tuple[int, int]) -> bool:
    """No blocked cell on the straight segment a-b (sampled every half cell)."""
    n = int(math.ceil(2 * max(abs(b[0] - a[0]), abs(b[1] - a[1])))) + 1
    r = np.rint(np.linspace(a[0], b[0], n)).astype(int)
    c = np.rint(np.linspace(a[1], b[1], n)).astype(int)
    return not blocked[r, c].any()


def _pull_tight(blocked: np.ndarray, path: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The path's corners: from each, the farthest later cell in straight sight (found by
    doubling, then bisecting: the cells in sight of a corner along a grid path are, in
    practice, a prefix)."""
    corners = [path[0]]
    i = 0
    last = len(path) - 1
    while i < last:
        step = 1
        while i + step * 2 <= last and _in_sight(blocked, path[i], path[i + step * 2]):
            step *= 2
        lo, hi = i + step, min(last, i + step * 2)  # lo in sight; hi maybe not
        while lo < hi:
            mid = (lo + hi + 1) // 2
            if _in_sight(blocked, path[i], path[mid]):
                lo = mid
            else:
                hi = mid - 1
        i = lo
        corners.append(path[i])
    return corners
