"""Scene geometry of the simulated campus, for ray casting (pure core: no I/O, no clock).

Everything is in the local ENU frame of the map: metres, x east, y north, z up, yaw
counter-clockwise from east. Every piece of geometry is an *instance* with an integer id;
`cast` answers, per ray, the distance to the first hit and the id of what was hit, and
`Scene.instances` maps each id back to what the caller registered (its kind and its key).

Two kinds of geometry, cast together and merged per ray (the nearer hit wins):

* **Static**: extruded building footprints (holes become courtyard walls), boxes, cylinders,
  arbitrary meshes and the ground plane (instance `GROUND_ID`, a grid of 50 m tiles). They
  are merged into one triangle mesh in one open3d `t.geometry.RaycastingScene` (Embree),
  built lazily on the first cast after a change. Adding or removing static geometry is
  allowed at any time but rebuilds the whole BVH (~20 ms for a 1000-object town), so it is
  meant for setup and for changes between "days", not for every tick.
* **Movers** (people, cars, carts): geometry that changes every tick. A `RaycastingScene` is
  static once committed, so the movers live in a *second, small* `RaycastingScene`, rebuilt
  from scratch on the first cast after any mover moved: each mover is a template mesh (a
  faceted cylinder or a box, a few dozen triangles) placed at its pose with one vectorised
  numpy transform over all movers, merged into one mesh (an absent mover's vertices collapse
  to a point far below the ground). Every cast goes to both scenes and keeps the nearer hit.
  Measured on the 2-core dev machine with 50 people: rebuild ~0.8 ms per tick, a 32×1024
  sweep against the movers ~1 ms. The alternative, an analytic ray–cylinder test in numpy,
  costs O(rays × movers) work: ~28 ms for the same sweep and 50 people (1.6 M ray–mover
  pairs), since numpy has no BVH to cull with; Embree also gives boxes (cars) and the same
  triangle normals as the static scene for free.

Ids: `GROUND_ID` (0) is the ground, `NO_HIT` (-1) is a ray that hit nothing; caller geometry
gets ids from 1 up (chosen by the scene, or given by the caller).

Cylinders are faceted (`segments` sides: 16 by default, 12 for movers) with their vertex
radius chosen so the facet polygon has the area of the true circle: ranges to a cylinder of
radius r are within 1.3 % of r of the analytic answer with 16 sides, 2.3 % with 12.
"""

from __future__ import annotations

import math
from collections.abc import Hashable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d
import shapely
from shapely.geometry import MultiPolygon, Polygon

GROUND_ID = 0
NO_HIT = -1
GROUND_TILE_M = 50.0
# corner k of a box takes x, y, z from its high corner where bits 2, 1, 0 of k are set: the
# corners that differ in one bit share an edge
_CORNER_BITS = np.array([[k >> 2 & 1, k >> 1 & 1, k & 1] for k in range(8)], bool)


# --------------------------------------------------------------------------------------------
# Transforms


def transform(
    x: float = 0.0,
    y: float = 0.0,
    z: float = 0.0,
    roll: float = 0.0,
    pitch: float = 0.0,
    yaw: float = 0.0,
) -> np.ndarray:
    """A 4×4 homogeneous transform: rotation R = Rz(yaw)·Ry(pitch)·Rx(roll), then translation."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ]
    T[:3, 3] = (x, y, z)
    return T


def pose_to_matrix(pose: Any) -> np.ndarray:
    """T_map_base of a planar robot pose.

    Accepts `(x, y, yaw)`, `(x, y, z, yaw)` (the order of `shared.messages.Pose`), an object
    with `x`, `y`, `yaw` (and optionally `z`) attributes, or a 4×4 matrix (returned as is).
    """
    if hasattr(pose, "yaw") and hasattr(pose, "x"):
        return transform(pose.x, pose.y, getattr(pose, "z", 0.0), yaw=pose.yaw)
    array = np.asarray(pose, dtype=np.float64)
    if array.shape == (4, 4):
        return array
    if array.shape == (3,):
        return transform(array[0], array[1], 0.0, yaw=array[2])
    if array.shape == (4,):
        return transform(array[0], array[1], array[2], yaw=array[3])
    raise ValueError(f"a pose is (x, y, yaw), (x, y, z, yaw), a Pose or a 4x4 matrix, not {pose!r}")


# --------------------------------------------------------------------------------------------
# Template meshes (vertices float64 (M, 3), triangles int64 (K, 3))


def box_mesh(size: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """A box of size (length along x, width along y, height along z), centred on the origin."""
    length, width, height = (float(s) for s in size)
    if min(length, width, height) <= 0:
        raise ValueError(f"box size must be positive, got {tuple(size)}")
    hx, hy, hz = length / 2, width / 2, height / 2
    vertices = np.array(
        [[sx * hx, sy * hy, sz * hz] for sz in (-1, 1) for sy in (-1, 1) for sx in (-1, 1)]
    )
    # vertex index = 4*top + 2*north + east
    triangles = np.array(
        [
            [0, 2, 1], [1, 2, 3],  # bottom
            [4, 5, 6], [5, 7, 6],  # top
            [0, 1, 4], [1, 5, 4],  # south
            [2, 6, 3], [3, 6, 7],  # north
            [0, 4, 2], [2, 4, 6],  # west
            [1, 3, 5], [3, 7, 5],  # east
        ]
    )  # fmt: skip
    return vertices, triangles


def cylinder_mesh(
    radius: float, height: float, segments: int = 16
) -> tuple[np.ndarray, np.ndarray]:
    """A vertical faceted cylinder standing on the origin (z from 0 to `height`).

    The vertex radius makes the facet polygon's area equal to the circle's.
    """
    if radius <= 0 or height <= 0:
        raise ValueError(f"cylinder radius and height must be positive, got {radius}, {height}")
    if segments < 3:
        raise ValueError("a cylinder needs at least 3 segments")
    n = int(segments)
    r_vertex = radius * math.sqrt(2 * math.pi / (n * math.sin(2 * math.pi / n)))
    angles = np.arange(n) * (2 * math.pi / n)
    ring = np.stack([r_vertex * np.cos(angles), r_vertex * np.sin(angles)], axis=1)
    bottom = np.column_stack([ring, np.zeros(n)])
    top = np.column_stack([ring, np.full(n, float(height))])
    centres = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, float(height)]])
    vertices = np.vstack([bottom, top, centres])
    i = np.arange(n)
    j = (i + 1) % n
    c_bottom, c_top = 2 * n, 2 * n + 1
    side = np.vstack([np.column_stack([i, j, n + i]), np.column_stack([j, n + j, n + i])])
    caps = np.vstack(
        [
            np.column_stack([np.full(n, c_bottom), j, i]),
            np.column_stack([np.full(n, c_top), n + i, n + j]),
        ]
    )
    return vertices, np.vstack([side, caps])


def extruded_polygon_mesh(
    polygon: Polygon | MultiPolygon | np.ndarray | Sequence[Sequence[float]],
    height: float,
    base_z: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Walls (of the exterior and of every hole) and a flat roof of a footprint extruded from
    `base_z` to `base_z + height`. An (N, 2) array is the exterior ring; an invalid polygon is
    repaired with `shapely.make_valid` (a self-touching footprint may become several parts)."""
    if height <= 0:
        raise ValueError(f"extrusion height must be positive, got {height}")
    if not isinstance(polygon, Polygon | MultiPolygon):
        xy = np.asarray(polygon, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or len(xy) < 3:
            raise ValueError(f"a footprint is an (N>=3, 2) array, got shape {xy.shape}")
        polygon = Polygon(xy)
    if not polygon.is_valid:
        polygon = shapely.make_valid(polygon)
    parts = [g for g in getattr(polygon, "geoms", [polygon]) if isinstance(g, Polygon)]
    parts += [
        p for g in getattr(polygon, "geoms", []) if isinstance(g, MultiPolygon) for p in g.geoms
    ]
    parts = [p for p in parts if p.area > 0]
    if not parts:
        raise ValueError("footprint has no area")
    z0, z1 = float(base_z), float(base_z) + float(height)
    vertex_blocks: list[np.ndarray] = []
    triangle_blocks: list[np.ndarray] = []
    count = 0
    for part in parts:
        for ring in [part.exterior, *part.interiors]:
            xy = np.asarray(ring.coords, dtype=np.float64)[:, :2]
            a, b = xy[:-1], xy[1:]
            keep = np.hypot(*(b - a).T) > 1e-9
            a, b = a[keep], b[keep]
            m = len(a)
            if m == 0:
                continue
            # per edge: a0, b0, a1, b1
            quad = np.stack(
                [
                    np.column_stack([a, np.full(m, z0)]),
                    np.column_stack([b, np.full(m, z0)]),
                    np.column_stack([a, np.full(m, z1)]),
                    np.column_stack([b, np.full(m, z1)]),
                ],
                axis=1,
            ).reshape(-1, 3)
            base = count + 4 * np.arange(m)[:, None]
            tris = np.vstack([base + [0, 1, 3], base + [0, 3, 2]])
            vertex_blocks.append(quad)
            triangle_blocks.append(tris)
            count += len(quad)
        roof = shapely.constrained_delaunay_triangles(part)
        corners = np.array([np.asarray(t.exterior.coords)[:3, :2] for t in roof.geoms]).reshape(
            -1, 2
        )
        if len(corners):
            vertex_blocks.append(np.column_stack([corners, np.full(len(corners), z1)]))
            triangle_blocks.append(count + np.arange(len(corners)).reshape(-1, 3))
            count += len(corners)
    return np.vstack(vertex_blocks), np.vstack(triangle_blocks)


def _place(vertices: np.ndarray, x: float, y: float, z: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty_like(vertices)
    out[:, 0] = c * vertices[:, 0] - s * vertices[:, 1] + x
    out[:, 1] = s * vertices[:, 0] + c * vertices[:, 1] + y
    out[:, 2] = vertices[:, 2] + z
    return out


# --------------------------------------------------------------------------------------------
# Scene


@dataclass(frozen=True)
class Instance:
    """What an instance id stands for: its geometry kind ('ground', 'polygon', 'box',
    'cylinder', 'mesh'), the caller's key, and whether it is a mover."""

    id: int
    kind: str
    key: Hashable | None
    dynamic: bool = False


@dataclass
class _Mover:
    template: np.ndarray  # (M, 3) vertices relative to the mover's base centre
    triangles: np.ndarray
    pose: tuple[float, float, float, float] | None = None  # x, y, z, yaw; None = absent

    def __post_init__(self) -> None:
        self.lo = self.template.min(axis=0)  # the template's bounding box, for ray culling
        self.hi = self.template.max(axis=0)


class Scene:
    """Static geometry plus movers, ray-cast together.

    `bounds` = (xmin, ymin, xmax, ymax) of the ground plane; by default the bounding box of
    the static geometry (and the origin) grown by `ground_margin` metres on every side,
    recomputed on every rebuild. `ground=False` leaves the ground out. `nthreads` goes to
    open3d (0 = all cores).
    """

    def __init__(
        self,
        bounds: Sequence[float] | None = None,
        *,
        ground: bool = True,
        ground_z: float = 0.0,
        ground_margin: float = 100.0,
        nthreads: int = 0,
    ) -> None:
        self.ground = ground
        self.ground_z = float(ground_z)
        self.ground_margin = float(ground_margin)
        self._bounds = None if bounds is None else tuple(float(b) for b in bounds)
        if self._bounds is not None and (
            len(self._bounds) != 4
            or self._bounds[2] <= self._bounds[0]
            or self._bounds[3] <= self._bounds[1]
        ):
            raise ValueError(f"bounds are (xmin, ymin, xmax, ymax), got {bounds}")
        self.nthreads = int(nthreads)
        self._instances: dict[int, Instance] = {}
        if ground:
            self._instances[GROUND_ID] = Instance(GROUND_ID, "ground", None)
        self._static: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._static_corners: dict[int, np.ndarray] = {}  # id → (8, 3) box corners, as needed
        self._corner_stack: tuple[tuple[int, ...], np.ndarray] | None = None  # the last asked for
        self._movers: dict[int, _Mover] = {}
        self._next_id = 1
        self._static_scene: o3d.t.geometry.RaycastingScene | None = None
        self._static_tri_instance = np.zeros(0, np.int32)
        self._mover_scene: o3d.t.geometry.RaycastingScene | None = None
        self._mover_tri_instance = np.zeros(0, np.int32)
        self._mover_layout: tuple | None = None
        self._static_dirty = True
        self._movers_dirty = True
        self.static_builds = 0  # how many times the static BVH was built (for tests, health)

    # ---- registry ------------------------------------------------------------------------

    @property
    def instances(self) -> Mapping[int, Instance]:
        """id → Instance for everything registered, ground included (a copy)."""
        return dict(self._instances)

    def instance(self, instance_id: int) -> Instance:
        return self._instances[int(instance_id)]

    def ids_for_key(self, key: Hashable) -> list[int]:
        return [i for i, inst in self._instances.items() if inst.key == key]

    def __len__(self) -> int:
        return len(self._static) + len(self._movers)

    def _allocate(self, instance_id: int | None) -> int:
        if instance_id is None:
            instance_id = self._next_id
        instance_id = int(instance_id)
        if instance_id <= 0:
            raise ValueError(f"instance ids start at 1 (0 is the ground), got {instance_id}")
        if instance_id in self._instances:
            raise ValueError(f"instance id {instance_id} is already registered")
        self._next_id = max(self._next_id, instance_id + 1)
        return instance_id

    # ---- static geometry ----------------------------------------------------------------

    def add_mesh(
        self,
        vertices: np.ndarray,
        triangles: np.ndarray,
        key: Hashable | None = None,
        *,
        instance_id: int | None = None,
        kind: str = "mesh",
    ) -> int:
        """A static triangle mesh in map coordinates; returns its instance id."""
        vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
        triangles = np.asarray(triangles, dtype=np.int64).reshape(-1, 3)
        if len(triangles) and (triangles.min() < 0 or triangles.max() >= len(vertices)):
            raise ValueError("triangle indices out of range")
        if not np.isfinite(vertices).all():
            raise ValueError("vertices must be finite")
        iid = self._allocate(instance_id)
        self._instances[iid] = Instance(iid, kind, key)
        self._static[iid] = (vertices, triangles)
        self._corner_stack = None
        self._static_dirty = True
        return iid

    def add_extruded_polygon(
        self,
        polygon: Polygon | MultiPolygon | np.ndarray | Sequence[Sequence[float]],
        height_m: float,
        key: Hashable | None = None,
        *,
        base_z: float | None = None,
        instance_id: int | None = None,
    ) -> int:
        """A building: footprint (shapely polygon, holes included, or an (N, 2) exterior ring)
        extruded from the ground (or `base_z`) up `height_m` metres."""
        z0 = self.ground_z if base_z is None else base_z
        v, t = extruded_polygon_mesh(polygon, height_m, z0)
        return self.add_mesh(v, t, key, instance_id=instance_id, kind="polygon")

    def add_box(
        self,
        center: Sequence[float],
        size: Sequence[float],
        yaw: float = 0.0,
        key: Hashable | None = None,
        *,
        instance_id: int | None = None,
    ) -> int:
        """An oriented box: `center` (x, y, z) of the box's middle, or (x, y) for a box resting
        on the ground; `size` (length along yaw, width, height) as in `messages.Box3D`."""
        center = [float(c) for c in center]
        v, t = box_mesh(size)
        if len(center) == 2:
            center.append(self.ground_z + float(size[2]) / 2)
        if len(center) != 3:
            raise ValueError(f"a box centre is (x, y) or (x, y, z), got {center}")
        return self.add_mesh(_place(v, *center, yaw), t, key, instance_id=instance_id, kind="box")

    def add_cylinder(
        self,
        center_xy: Sequence[float],
        radius: float,
        height: float,
        key: Hashable | None = None,
        *,
        base_z: float | None = None,
        segments: int = 16,
        instance_id: int | None = None,
    ) -> int:
        """A vertical cylinder (pole, tree trunk, bin) standing on the ground (or `base_z`)."""
        x, y = (float(c) for c in center_xy)
        z0 = self.ground_z if base_z is None else float(base_z)
        v, t = cylinder_mesh(radius, height, segments)
        return self.add_mesh(
            _place(v, x, y, z0, 0.0), t, key, instance_id=instance_id, kind="cylinder"
        )

    def remove(self, instance_id: int) -> None:
        """Forget an instance (static: the BVH is rebuilt on the next cast)."""
        iid = int(instance_id)
        if iid == GROUND_ID or iid not in self._instances:
            raise KeyError(iid)
        del self._instances[iid]
        if iid in self._static:
            del self._static[iid]
            self._static_corners.pop(iid, None)
            self._corner_stack = None
            self._static_dirty = True
        else:
            del self._movers[iid]
            self._mover_layout = None
            self._movers_dirty = True

    # ---- movers -------------------------------------------------------------------------

    def add_mover_cylinder(
        self,
        radius: float,
        height: float,
        key: Hashable | None = None,
        *,
        segments: int = 12,
        instance_id: int | None = None,
    ) -> int:
        """A mover shaped as a vertical cylinder (a person); absent until `set_mover_pose`."""
        v, t = cylinder_mesh(radius, height, segments)
        return self._add_mover(v, t, key, instance_id, "cylinder")

    def add_mover_box(
        self,
        size: Sequence[float],
        key: Hashable | None = None,
        *,
        instance_id: int | None = None,
    ) -> int:
        """A mover shaped as a box (car, cart, scooter) whose pose is its base centre."""
        v, t = box_mesh(size)
        v = v + [0.0, 0.0, float(size[2]) / 2]
        return self._add_mover(v, t, key, instance_id, "box")

    def _add_mover(self, v, t, key, instance_id, kind) -> int:
        iid = self._allocate(instance_id)
        self._instances[iid] = Instance(iid, kind, key, dynamic=True)
        self._movers[iid] = _Mover(v, t)
        self._mover_layout = None
        return iid

    def set_mover_pose(
        self, instance_id: int, x: float, y: float, yaw: float = 0.0, z: float | None = None
    ) -> None:
        """Place a mover: its base centre at (x, y, z = ground), heading `yaw`."""
        mover = self._movers[int(instance_id)]
        mover.pose = (float(x), float(y), self.ground_z if z is None else float(z), float(yaw))
        self._movers_dirty = True

    def set_mover_poses(self, poses: Mapping[int, Sequence[float] | None]) -> None:
        """Many at once: id → (x, y, yaw) or (x, y, yaw, z), or None to take it out of the scene."""
        for iid, pose in poses.items():
            if pose is None:
                self.hide_mover(iid)
            else:
                self.set_mover_pose(iid, *pose)

    def hide_mover(self, instance_id: int) -> None:
        """Take a mover out of the scene (it keeps its id; `set_mover_pose` brings it back)."""
        self._movers[int(instance_id)].pose = None
        self._movers_dirty = True

    def mover_pose(self, instance_id: int) -> tuple[float, float, float, float] | None:
        """(x, y, z, yaw) of a mover, or None when absent."""
        return self._movers[int(instance_id)].pose

    # ---- geometry queries ---------------------------------------------------------------

    def vertices(self, instance_id: int) -> np.ndarray | None:
        """Map-frame vertices of an instance now (None for an absent mover or the ground);
        the convex hull of their projection is the instance's silhouette if it is convex."""
        iid = int(instance_id)
        if iid in self._static:
            return self._static[iid][0]
        if iid in self._movers:
            mover = self._movers[iid]
            if mover.pose is None:
                return None
            x, y, z, yaw = mover.pose
            return _place(mover.template, x, y, z, yaw)
        if iid == GROUND_ID and self.ground:
            xmin, ymin, xmax, ymax = self.bounds
            z = self.ground_z
            return np.array([[xmin, ymin, z], [xmax, ymin, z], [xmax, ymax, z], [xmin, ymax, z]])
        return None

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the ground plane."""
        if self._bounds is not None:
            return self._bounds
        lo = np.zeros(2)
        hi = np.zeros(2)
        for v, _ in self._static.values():
            lo = np.minimum(lo, v[:, :2].min(axis=0))
            hi = np.maximum(hi, v[:, :2].max(axis=0))
        m = self.ground_margin
        return (float(lo[0] - m), float(lo[1] - m), float(hi[0] + m), float(hi[1] + m))

    # ---- building -----------------------------------------------------------------------

    @staticmethod
    def _merge(
        items: Iterable[tuple[int, np.ndarray, np.ndarray]],
    ) -> tuple[o3d.t.geometry.RaycastingScene | None, np.ndarray]:
        vertex_blocks, triangle_blocks, owner_blocks = [], [], []
        offset = 0
        for iid, v, t in items:
            if len(t) == 0:
                continue
            vertex_blocks.append(v)
            triangle_blocks.append(t + offset)
            owner_blocks.append(np.full(len(t), iid, np.int32))
            offset += len(v)
        if not triangle_blocks:
            return None, np.zeros(0, np.int32)
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor(np.vstack(vertex_blocks).astype(np.float32)),
            o3d.core.Tensor(np.vstack(triangle_blocks).astype(np.uint32)),
        )
        return scene, np.concatenate(owner_blocks)

    def _ground_mesh(self) -> tuple[int, np.ndarray, np.ndarray]:
        # tiles of about GROUND_TILE_M rather than one huge quad: a primitive whose box spans
        # the whole town overlaps every BVH node and slows every ray (~15 % measured)
        xmin, ymin, xmax, ymax = self.bounds
        xs = np.linspace(xmin, xmax, max(2, math.ceil((xmax - xmin) / GROUND_TILE_M) + 1))
        ys = np.linspace(ymin, ymax, max(2, math.ceil((ymax - ymin) / GROUND_TILE_M) + 1))
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        vertices = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, self.ground_z)])
        i, j = np.meshgrid(np.arange(len(xs) - 1), np.arange(len(ys) - 1), indexing="ij")
        a = (i * len(ys) + j).ravel()
        b, c, d = a + len(ys), a + len(ys) + 1, a + 1
        triangles = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
        return GROUND_ID, vertices, triangles

    def _build(self) -> None:
        if self._static_dirty:
            items = [(iid, v, t) for iid, (v, t) in self._static.items()]
            if self.ground:
                items.append(self._ground_mesh())
            self._static_scene, self._static_tri_instance = self._merge(items)
            self._static_dirty = False
            self.static_builds += 1
        if self._movers_dirty:
            self._build_movers()
            self._movers_dirty = False

    def _build_movers(self) -> None:
        if self._mover_layout is None:
            # topology of all registered movers, fixed until one is added or removed
            ids = list(self._movers)
            blocks_v, blocks_t, owner_v, owner_t, offset = [], [], [], [], 0
            for k, iid in enumerate(ids):
                mover = self._movers[iid]
                blocks_v.append(mover.template)
                blocks_t.append(mover.triangles + offset)
                owner_v.append(np.full(len(mover.template), k))
                owner_t.append(np.full(len(mover.triangles), iid, np.int32))
                offset += len(mover.template)
            if not ids:
                self._mover_layout = ([], None, None, None, None)
            else:
                self._mover_layout = (
                    ids,
                    np.vstack(blocks_v),
                    np.vstack(blocks_t).astype(np.uint32),
                    np.concatenate(owner_v),
                    np.concatenate(owner_t),
                )
        ids, template, triangles, vertex_owner, tri_owner = self._mover_layout
        poses = [self._movers[iid].pose for iid in ids]
        if not any(p is not None for p in poses):
            self._mover_scene, self._mover_tri_instance = None, np.zeros(0, np.int32)
            return
        # an absent mover's vertices all collapse onto one point far below the ground:
        # degenerate triangles, never hit, and the topology (and this code) stays the same
        table = np.array(
            [p if p is not None else (0.0, 0.0, self.ground_z - 1e4, 0.0) for p in poses]
        )
        scale = np.array([p is not None for p in poses], dtype=np.float64)[vertex_owner]
        x, y, z, yaw = (table[vertex_owner, k] for k in range(4))
        c, s = np.cos(yaw), np.sin(yaw)
        vertices = np.empty((len(template), 3), np.float32)
        vertices[:, 0] = (c * template[:, 0] - s * template[:, 1]) * scale + x
        vertices[:, 1] = (s * template[:, 0] + c * template[:, 1]) * scale + y
        vertices[:, 2] = template[:, 2] * scale + z
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(
            o3d.core.Tensor.from_numpy(vertices), o3d.core.Tensor.from_numpy(triangles)
        )
        self._mover_scene, self._mover_tri_instance = scene, tri_owner

    def _merge_culled(self, scene, owner, rays, subset, t, ids, nrm) -> None:
        """Cast only `subset` of the rays and merge nearer hits into t / ids / nrm in place."""
        if subset.size == 0:
            return
        # a few hundred rays: one thread (waking the pool costs more than the cast)
        out = scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays[subset])), nthreads=1)
        t_s = out["t_hit"].numpy()
        nearer = t_s < t[subset]
        hit = subset[nearer]
        t[hit] = t_s[nearer]
        ids[hit] = owner.take(out["primitive_ids"].numpy()[nearer], mode="clip")
        if nrm is not None:
            nrm[hit] = out["primitive_normals"].numpy()[nearer]

    def commit(self) -> None:
        """Build what changed now (otherwise the next cast does)."""
        self._build()

    # ---- casting ------------------------------------------------------------------------

    def cast(
        self, origins: np.ndarray, directions: np.ndarray, mover_rays: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """First hit along each ray: `t_hit` (float32, inf on a miss) and `instance_id` (int32,
        `NO_HIT` on a miss). `directions` (..., 3) should be unit vectors: `t_hit` is measured
        in multiples of their length. `origins` is (3,) for one shared origin or (..., 3).
        `mover_rays`, when given, is the flat indices of the only rays that can reach a mover
        (a sensor that knows where the movers are culls the rest: the camera does)."""
        t, ids, _ = self._cast(origins, directions, normals=False, mover_rays=mover_rays)
        return t, ids

    def mover_corners(self) -> np.ndarray:
        """(M, 8, 3) map-frame corners of the bounding boxes of the movers present now, for
        sensors that cull rays which cannot reach one."""
        posed = [m for m in self._movers.values() if m.pose is not None]
        if not posed:
            return np.zeros((0, 8, 3))
        lo = np.array([m.lo for m in posed])
        hi = np.array([m.hi for m in posed])
        pose = np.array([m.pose for m in posed])  # x, y, z, yaw
        local = np.where(_CORNER_BITS[None], hi[:, None, :], lo[:, None, :])  # (M, 8, 3)
        c, s_ = np.cos(pose[:, 3])[:, None], np.sin(pose[:, 3])[:, None]
        corners = np.empty_like(local)
        corners[..., 0] = c * local[..., 0] - s_ * local[..., 1] + pose[:, None, 0]
        corners[..., 1] = s_ * local[..., 0] + c * local[..., 1] + pose[:, None, 1]
        corners[..., 2] = local[..., 2] + pose[:, None, 2]
        return corners

    def static_corners(self, instance_ids: Iterable[int]) -> np.ndarray:
        """(K, 8, 3) corners of the axis-aligned boxes around those static instances that are
        still in the scene (the others are left out), for sensors that cull rays."""
        ids = tuple(instance_ids)
        if self._corner_stack is not None and self._corner_stack[0] == ids:
            return self._corner_stack[1]  # a sensor asks for the same ones every frame
        boxes = []
        for iid in ids:
            corners = self._static_corners.get(iid)
            if corners is None:
                if iid not in self._static:
                    continue
                v = self._static[iid][0]
                lo, hi = v.min(axis=0), v.max(axis=0)
                corners = np.where(_CORNER_BITS, hi[None, :], lo[None, :])
                self._static_corners[iid] = corners
            boxes.append(corners)
        stack = np.array(boxes).reshape(-1, 8, 3)
        self._corner_stack = (ids, stack)
        return stack

    def cast_with_normals(
        self, origins: np.ndarray, directions: np.ndarray, mover_rays: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`cast`, plus the unit normal (float32 (..., 3), orientation arbitrary) of each hit
        triangle (zeros on a miss)."""
        return self._cast(origins, directions, normals=True, mover_rays=mover_rays)

    def _cast(self, origins, directions, normals: bool, mover_rays: np.ndarray | None = None):
        directions = np.asarray(directions, dtype=np.float32)
        if directions.shape[-1] != 3:
            raise ValueError(f"directions are (..., 3), got {directions.shape}")
        shape = directions.shape[:-1]
        n = int(np.prod(shape))
        origins = np.asarray(origins, dtype=np.float32).reshape(-1, 3)
        directions = directions.reshape(n, 3)
        rays = np.empty((n, 6), np.float32)
        for k in range(3):  # column by column: ~4x faster than rays[:, :3] = ... in numpy
            rays[:, k] = origins[:, k]
            rays[:, 3 + k] = directions[:, k]
        self._build()
        rays_t = o3d.core.Tensor.from_numpy(rays)
        t = ids = nrm = None
        for scene, owner in (
            (self._static_scene, self._static_tri_instance),
            (self._mover_scene, self._mover_tri_instance),
        ):
            if scene is None:
                continue
            if scene is self._mover_scene and mover_rays is not None and t is not None:
                self._merge_culled(scene, owner, rays, np.asarray(mover_rays, np.int64), t, ids, nrm if normals else None)
                continue
            out = scene.cast_rays(rays_t, nthreads=self.nthreads)
            t_s = out["t_hit"].numpy()
            # misses carry INVALID_ID: clip them onto a real entry, then mark them by t = inf
            ids_s = owner.take(out["primitive_ids"].numpy(), mode="clip")
            if t is None:
                t, ids = t_s, np.where(np.isfinite(t_s), ids_s, NO_HIT).astype(np.int32)
                if normals:
                    nrm = out["primitive_normals"].numpy()
                continue
            nearer = t_s < t
            t = np.where(nearer, t_s, t)
            ids = np.where(nearer, ids_s, ids).astype(np.int32)
            if normals:
                nrm = np.where(nearer[:, None], out["primitive_normals"].numpy(), nrm)
        if t is None:
            t, ids = np.full(n, np.inf, np.float32), np.full(n, NO_HIT, np.int32)
        if normals:
            nrm = (
                np.zeros((n, 3), np.float32)
                if nrm is None
                else np.where(np.isfinite(t)[:, None], nrm, np.float32(0))
            )
            nrm = nrm.reshape(*shape, 3)
        return t.reshape(shape), ids.reshape(shape), nrm
