"""The planner's local map: a region-wise hashed voxel map that removes what moves (the RH-Map idea).

Voxels (`voxel_m`) live in dense cubes of `region_m` side, the **regions**, found through a dict
keyed by integer region coordinates (the hash) that gives each region a slot of one pooled
array; a region exists only once something was hit in it, and regions whose footprint lies
farther than `keep_radius_m` from the sensor are dropped after each sweep (their slots reused),
so memory follows the robot instead of growing with the distance driven.

The map keeps one **slice** of the world: the obstacle column the 2D queries look at
(`min_z_m`..`max_z_m` above the ground) grown by `band_margin_m` up and down. What lies above
(facades, canopies the robot passes under) or below can never block the robot, so returns
there are not stored and rays are traced only along their stretch inside the slice: a ray
climbing a facade or diving to the ground costs a few samples, not a hundred.

Each voxel holds an occupancy level in [0, `max_level`]: a return adds `hit`, a ray passing
through subtracts `miss` (once per sweep per voxel; a voxel hit in the sweep is not also
missed), and a voxel at or above `occupied_threshold` is occupied. Rays run from the sensor
origin to every `ray_stride`-th return (a different share each sweep), truncated at
`max_range_m`, sampled every `voxel_m * ray_step` and stopping `end_margin_m` short of the
return so a wall seen at a grazing angle does not erode itself; returns sharing an end voxel share one ray, and the samples are deduplicated in a
dense block around the sensor, which is then applied region by region as block operations,
so a sweep costs O(samples), with no sort of them. The per-ray and per-sample loops are
compiled (numba, `warm_up` before the first sweep); the rest is numpy.

What moves leaves no trail:
  * returns inside the box (grown by `mover_margin_m`) of any mover track that is not STATIC
    are not inserted (their rays still clear the space in front of them);
  * voxels inside the current box of a DYNAMIC track are reset to free;
  * and with no tracks at all, ray casting alone frees the space a mover left once later
    rays pass through it.

Ground: returns below `ground_z + ground_clearance_m` are not obstacles (they still clear the
space their rays cross). The 2D queries look at the column between `ground_z + min_z_m` and
`ground_z + max_z_m`, with the ground height of the last sweep unless one is given.

`NaiveVoxelMap` (or `HashedVoxelMap(clear=False, remove_movers=False)`) accumulates every
non-ground return and never clears: the baseline ghost cells are counted against.

Pure: points, origin, ground height and tracks in; occupancy answers out. No bus, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from shared.geometry import in_boxes
from shared.messages import Box3D, MotionState, MoverTracks

_KEY_OFFSET = 1 << 20  # voxel coordinates (within ±2**20) are packed into one int64, 21 bits each
_KEY_BITS = 21


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _one_ray_per_end_voxel(offset: np.ndarray, rng: np.ndarray, origin: np.ndarray, max_range_m: float,
                           voxel_m: float, thin_within_m: float, thin_levels: int):
    """The rays to trace: of the returns at `offset` (from the sensor, `rng` long) the first
    to end in each voxel, as (unit direction (M, 3), length (M,), where its clearing starts
    (M,)), and the voxel box (lo, hi) holding their ends and the sensor, a voxel to spare.

    A ray is truncated at `max_range_m`. Clearing starts at `thin_within_m`, halved for every
    power of two up to 2**`thin_levels` that a hash of the ray's rank (among the returns)
    is a multiple of, and at the sensor for multiples of 2**`thin_levels`: near the sensor
    the rays crowd, so most of them need not start there. The end voxels are told apart by a
    small open-addressing hash set of their packed coordinates (one pass, no sort)."""
    n = len(rng)
    direction = np.empty((n, 3))
    length = np.empty(n)
    start = np.empty(n)
    lo = np.empty(3, np.int64)
    hi = np.empty(3, np.int64)
    for a in range(3):
        lo[a] = hi[a] = np.int64(math.floor(origin[a] / voxel_m))
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    size = 1 << bits
    table = np.full(size, -1, np.int64)
    rank = kept = 0
    for i in range(n):
        if not rng[i] > 0:
            continue
        d0, d1, d2 = offset[i, 0] / rng[i], offset[i, 1] / rng[i], offset[i, 2] / rng[i]
        reach = min(rng[i], max_range_m)
        e0 = np.int64(math.floor((origin[0] + d0 * reach) / voxel_m))
        e1 = np.int64(math.floor((origin[1] + d1 * reach) / voxel_m))
        e2 = np.int64(math.floor((origin[2] + d2 * reach) / voxel_m))
        lo[0], lo[1], lo[2] = min(lo[0], e0), min(lo[1], e1), min(lo[2], e2)
        hi[0], hi[1], hi[2] = max(hi[0], e0), max(hi[1], e1), max(hi[2], e2)
        # Knuth's multiplicative hash of the rank: consecutive ranks spread over the bits kept
        hashed = ((np.uint64(rank) * np.uint64(2654435761)) >> np.uint64(8)) & np.uint64(0xFFFFFF)
        rank += 1
        key = (((e0 + _KEY_OFFSET) << (2 * _KEY_BITS)) | ((e1 + _KEY_OFFSET) << _KEY_BITS)) | (e2 + _KEY_OFFSET)
        # Fibonacci hashing: the product's top bits depend on all of the key's
        slot = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))
        while table[slot] != -1 and table[slot] != key:
            slot = (slot + 1) & (size - 1)
        if table[slot] == key:
            continue
        table[slot] = key
        begin = thin_within_m if thin_levels > 0 else 0.0
        for level in range(1, thin_levels + 1):
            if hashed % np.uint64(1 << level) == 0:
                begin = thin_within_m / (1 << level) if level < thin_levels else 0.0
        direction[kept, 0], direction[kept, 1], direction[kept, 2] = d0, d1, d2
        length[kept], start[kept] = reach, begin
        kept += 1
    return direction[:kept], length[:kept], start[:kept], lo - 1, hi + 1


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _trace_rays(window: np.ndarray, shape: np.ndarray, corner: np.ndarray, origin: np.ndarray,
                direction: np.ndarray, length: np.ndarray, start: np.ndarray, band_lo: float,
                band_hi: float, step: float, voxel_m: float, end_margin_m: float) -> int:
    """Set `window` (flat, C order of `shape`; `corner` the sensor's place in it, in voxels)
    at every sample of every ray, and return how many samples there were.

    A ray (unit `direction`, `length` to its return) is sampled every `step` along its stretch
    inside the band [`band_lo`, `band_hi`) (a slab in z: most of a ray that climbs a facade or
    dives to the ground is outside it, and is never sampled), from `start` on (thinned near
    the sensor: from there, the samples it had unthinned; a shifted comb of samples would
    step over other voxels, a change and not a saving) to `end_margin_m` short of its return.

    Compiled (numba), without the GIL: a sweep's few hundred thousand samples never become
    arrays. The positions are float32, in voxel units relative to the window's corner, all
    positive (so the int cast floors) and all inside it: the window has a voxel to spare round
    the rays' ends and the band, far more than float32's rounding."""
    s1, s2 = shape[1], shape[2]
    inside = band_lo <= origin[2] < band_hi
    scale = step / voxel_m
    total = 0
    for r in range(len(length)):
        dz = direction[r, 2]
        if dz == 0.0:
            t_in, t_out = (0.0, np.inf) if inside else (np.inf, -np.inf)
        else:
            ta, tb = (band_lo - origin[2]) / dz, (band_hi - origin[2]) / dz
            t_in, t_out = max(min(ta, tb), 0.0), max(ta, tb)
        if start[r] > t_in:
            t_in = t_in + math.ceil((start[r] - t_in) / step) * step
        t_end = min(length[r] - end_margin_m, t_out)
        if not t_end >= t_in:
            continue
        count = int(math.floor((t_end - t_in) / step)) + 1
        total += count
        first = np.float32(t_in / step)
        dx = np.float32(direction[r, 0] * scale)
        dy = np.float32(direction[r, 1] * scale)
        dzs = np.float32(dz * scale)
        for k in range(count):
            t = np.float32(k) + first
            window[(int(dx * t + corner[0]) * s1 + int(dy * t + corner[1])) * s2 + int(dzs * t + corner[2])] = True
    return total


@numba.njit(cache=True, nogil=True)
def _subtract_where(block: np.ndarray, mask: np.ndarray, amount: np.float32) -> None:
    """`block` less `amount` where `mask` is set, floored at 0, in place (strided views of a
    region and of the sweep's window; numpy's masked forms of it copy both)."""
    for i in range(block.shape[0]):
        for j in range(block.shape[1]):
            for k in range(block.shape[2]):
                if mask[i, j, k]:
                    level = block[i, j, k] - amount
                    block[i, j, k] = level if level > 0 else np.float32(0.0)



@dataclass
class VoxelMapConfig:
    voxel_m: float = 0.2
    region_m: float = 8.0  # a multiple of voxel_m
    keep_radius_m: float = 40.0  # regions whose footprint is farther than this are evicted
    max_range_m: float = 30.0  # returns beyond: their ray clears up to here, no hit
    hit: float = 1.0
    miss: float = 0.4
    occupied_threshold: float = 1.5
    max_level: float = 5.0
    min_z_m: float = 0.2  # obstacle column, above ground
    max_z_m: float = 2.0
    ground_clearance_m: float = 0.15  # returns below ground_z + this are ground
    mover_margin_m: float = 0.3
    ray_step: float = 1.0  # ray sample spacing, in voxels
    # sweep n clears with every `ray_stride`-th return, starting at n mod stride: the rays of
    # one sweep overlap near the sensor, so half of them clear nearly the same voxels there,
    # and the next sweep's other half reaches the far ones in between. The update costs 0.75 of
    # what it did (18.4 -> 13.8 ms a sweep on 2 cores, `bench.planner --quick`; no more ghost
    # cells) for clearing far space a sweep later
    ray_stride: int = 2
    end_margin_m: float = 0.2  # rays stop this short of their return
    # near the sensor the rays crowd (32 x 512 of them meet in one voxel), so most of a
    # sweep's samples fell within a few metres of it, on voxels many other rays also cross.
    # Half the rays start at `thin_within_m`, a quarter at half that, ..., and one in
    # 2**`thin_levels` at the sensor, drawn by a hash of their rank (so whatever order the
    # driver gives the points in: ring by ring or column by column). On the simulator's LiDAR
    # a fifth fewer samples (422 000 -> 325 000 a sweep); of the voxels all the rays would
    # clear, 0.15 % wait for a later sweep (at 5 m: 303 000, 0.4 %)
    thin_within_m: float = 4.0
    thin_levels: int = 3  # 0: every ray from the sensor
    band_margin_m: float = 0.4  # the slice kept: the obstacle column grown by this, up and down


def warm_up() -> None:
    """Compile the map's kernels now (from numba's cache when it has them: a few tenths of a
    second; else about two seconds), not in the first sweep's cycle."""
    ring = np.array([(5.0, 0.0, 0.5), (0.0, 5.0, 0.5), (-5.0, 0.0, 1.0)])
    local_map = HashedVoxelMap()
    for _ in range(2):  # the second clears in the regions the first made
        local_map.insert(ring, (0.0, 0.0, 1.0), 0.0)


class HashedVoxelMap:
    def __init__(self, config: VoxelMapConfig | None = None, clear: bool = True,
                 remove_movers: bool = True) -> None:
        self.config = c = config or VoxelMapConfig()
        self.clear = clear
        self.remove_movers = remove_movers
        self.side = int(round(c.region_m / c.voxel_m))  # voxels per region side
        if not math.isclose(self.side * c.voxel_m, c.region_m):
            raise ValueError("region_m must be a multiple of voxel_m")
        if c.ray_stride < 1:
            raise ValueError("ray_stride must be at least 1")
        if c.thin_levels < 0 or c.thin_within_m < 0:
            raise ValueError("thin_levels and thin_within_m must be at least 0")
        self._sweeps = 0  # sweeps inserted: which share of the rays clears this one
        self.last_ray_samples = 0  # the points the last sweep's rays were sampled at
        # the hash: region coordinates -> a slot of one pooled array, so that a sweep's
        # updates are one vectorised operation over all the regions it touches
        self._regions: dict[tuple[int, int, int], int] = {}
        self._pool = np.zeros((0, self.side, self.side, self.side), dtype=np.float32)
        self._spare: list[int] = []
        self.ground_z = 0.0

    # ---------------------------------------------------------------------------------------
    # Update

    def insert(self, points_map: np.ndarray, origin_map, ground_z: float,
               movers: MoverTracks | None = None) -> None:
        """One sweep: (N, 3) returns and the (3,) sensor origin, both in the map frame."""
        c = self.config
        self.ground_z = float(ground_z)
        band = self._band(ground_z)
        origin = np.asarray(origin_map, dtype=np.float64).reshape(3)
        pts = np.asarray(points_map, dtype=np.float64).reshape(-1, 3)
        if not np.isfinite(pts).all():  # (one pass over the sweep; the row test only when needed)
            pts = pts[np.isfinite(pts).all(axis=1)]

        offset = pts - origin
        rng = np.sqrt(np.einsum("ij,ij->i", offset, offset))
        hit_mask = ((rng <= c.max_range_m) & (pts[:, 2] >= ground_z + c.ground_clearance_m)
                    & (pts[:, 2] >= band[0]) & (pts[:, 2] < band[1]))
        # only the movers the sweep can reach matter (a robot's tracker sees only those; the
        # simulator's truth lists the whole crowd)
        reach = c.max_range_m + 5.0
        tracks = [t for t in (movers.tracks if movers is not None else [])
                  if math.hypot(t.box.center.x - origin[0], t.box.center.y - origin[1]) <= reach]
        if self.remove_movers and tracks:
            moving = [t.box for t in tracks if t.motion_state != MotionState.STATIC]
            if moving:
                hit_mask &= ~in_boxes(pts, moving, c.mover_margin_m)

        hits = self._voxel_index(pts[hit_mask])
        if len(hits):
            lo = hits.min(axis=0)
            shape = hits.max(axis=0) - lo + 1
            flat = np.unique(np.ravel_multi_index((hits - lo).T, shape))
            hits = np.stack(np.unravel_index(flat, shape), axis=1) + lo
        if self.clear and len(pts):
            first = self._sweeps % c.ray_stride
            passed = self._rays(origin, offset[first::c.ray_stride], rng[first::c.ray_stride], hits, band)
            if passed is not None:
                self._miss(*passed)
        self._sweeps += 1
        if len(hits):
            self._apply(hits, c.hit, create=True)
        if self.remove_movers:
            for t in tracks:
                if t.motion_state == MotionState.DYNAMIC:
                    self._clear_box(t.box, c.mover_margin_m)
        self._evict(origin)

    def _band(self, ground_z: float) -> tuple[float, float]:
        """The z slice the map keeps: nothing above or below it can touch the 2D queries."""
        c = self.config
        return ground_z + c.min_z_m - c.band_margin_m, ground_z + c.max_z_m + c.band_margin_m

    def _voxel_index(self, pts: np.ndarray) -> np.ndarray:
        return np.floor(pts / self.config.voxel_m).astype(np.int64)

    def _rays(self, origin: np.ndarray, offset: np.ndarray, rng: np.ndarray, hits: np.ndarray,
              band: tuple[float, float]) -> tuple[np.ndarray, np.ndarray] | None:
        """The voxels the rays pass through inside the band this sweep, less the hit ones: a
        dense bool block around the sensor and the global index of its (0, 0, 0) corner."""
        c = self.config
        v = c.voxel_m
        step = v * c.ray_step
        self.last_ray_samples = 0
        # one ray per end voxel: returns that share a voxel clear (almost) the same voxels
        direction, length, start, lo, hi = _one_ray_per_end_voxel(
            offset, rng, origin, c.max_range_m, v, c.thin_within_m, c.thin_levels)
        if len(length) == 0:
            return None
        # the dense window the samples can fall in: the rays' xy extent, the band's z extent
        lo[2] = max(lo[2], int(math.floor(band[0] / v)) - 1)
        hi[2] = min(hi[2], int(math.floor(band[1] / v)) + 1)
        shape = hi - lo + 1
        window = np.zeros(int(np.prod(shape)), dtype=bool)
        total = self.last_ray_samples = _trace_rays(
            window, shape.astype(np.int64), (origin / v - lo).astype(np.float32), origin, direction, length, start,
            band[0], band[1], step, v, c.end_margin_m)
        if total == 0:
            return None
        if len(hits):
            within = np.all((hits >= lo) & (hits <= hi), axis=1)
            window[np.ravel_multi_index((hits[within] - lo).T, shape)] = False
        return window.reshape(shape), lo

    def _miss(self, window: np.ndarray, lo: np.ndarray) -> None:
        """Subtract `miss` from the voxels set in the dense block whose corner is `lo`, region
        by region (only regions that exist: free space alone creates nothing)."""
        s, miss = self.side, np.float32(self.config.miss)
        hi = lo + np.array(window.shape) - 1
        r_lo, r_hi = lo // s, hi // s
        for key, slot in self._regions.items():
            if not all(r_lo[a] <= key[a] <= r_hi[a] for a in range(3)):
                continue
            base = [key[a] * s for a in range(3)]
            g0 = [max(base[a], int(lo[a])) for a in range(3)]
            g1 = [min(base[a] + s, int(hi[a]) + 1) for a in range(3)]
            w = window[g0[0] - lo[0]:g1[0] - lo[0], g0[1] - lo[1]:g1[1] - lo[1], g0[2] - lo[2]:g1[2] - lo[2]]
            block = self._pool[slot, g0[0] - base[0]:g1[0] - base[0], g0[1] - base[1]:g1[1] - base[1],
                               g0[2] - base[2]:g1[2] - base[2]]
            _subtract_where(block, w, miss)

    def _allocate(self, key: tuple[int, int, int]) -> int:
        if not self._spare:
            grow = max(len(self._pool), 16)
            s = self.side
            self._pool = np.concatenate([self._pool, np.zeros((grow, s, s, s), dtype=np.float32)])
            self._spare = list(range(len(self._pool) - 1, len(self._pool) - grow - 1, -1))
        slot = self._spare.pop()
        self._pool[slot] = 0.0
        self._regions[key] = slot
        return slot

    def _apply(self, idx: np.ndarray, delta: float, create: bool) -> None:
        """Add `delta` to the (M, 3) unique voxel indices, clipped to [0, max_level]."""
        s = self.side
        region = idx // s
        local = idx - region * s
        # the regions touched, numbered in their small bounding box: one dict lookup per
        # region, then a table lookup per voxel (no sort of the voxels)
        r_lo = region.min(axis=0)
        r_shape = region.max(axis=0) - r_lo + 1
        r_flat = np.ravel_multi_index((region - r_lo).T, r_shape)
        table = np.full(int(np.prod(r_shape)), -1, dtype=np.int64)
        for f in np.flatnonzero(np.bincount(r_flat, minlength=len(table))):
            rx, ry, rz = np.unravel_index(f, r_shape)
            key = (int(rx + r_lo[0]), int(ry + r_lo[1]), int(rz + r_lo[2]))
            slot = self._regions.get(key)
            if slot is None and create:
                slot = self._allocate(key)
            if slot is not None:
                table[f] = slot
        slots = table[r_flat]
        ok = slots >= 0
        cell = ((slots[ok] * s + local[ok, 0]) * s + local[ok, 1]) * s + local[ok, 2]
        pool = self._pool.reshape(-1)
        pool[cell] = np.clip(pool[cell] + delta, 0.0, self.config.max_level)

    def _clear_box(self, box: Box3D, margin_m: float) -> None:
        """Reset to free the voxels whose centres lie in the box grown by `margin_m`."""
        v = self.config.voxel_m
        c, s = abs(math.cos(box.yaw)), abs(math.sin(box.yaw))
        hl, hw, hh = box.size.x / 2 + margin_m, box.size.y / 2 + margin_m, box.size.z / 2 + margin_m
        ex, ey = c * hl + s * hw, s * hl + c * hw
        lo = np.floor(np.array([box.center.x - ex, box.center.y - ey, box.center.z - hh]) / v)
        hi = np.floor(np.array([box.center.x + ex, box.center.y + ey, box.center.z + hh]) / v)
        axes = [np.arange(int(a), int(b) + 1) for a, b in zip(lo, hi, strict=True)]
        idx = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        centres = (idx + 0.5) * v
        idx = idx[in_boxes(centres, [box], margin_m)]
        if len(idx):
            self._apply(idx, -2 * self.config.max_level, create=False)

    def _evict(self, origin: np.ndarray) -> None:
        r = self.config.region_m
        keep = self.config.keep_radius_m
        for rk in list(self._regions):
            x0, y0 = rk[0] * r, rk[1] * r
            dx = max(x0 - origin[0], 0.0, origin[0] - (x0 + r))
            dy = max(y0 - origin[1], 0.0, origin[1] - (y0 + r))
            if dx * dx + dy * dy > keep * keep:
                self._spare.append(self._regions.pop(rk))

    # ---------------------------------------------------------------------------------------
    # Queries

    def _z_band(self, ground_z: float | None) -> tuple[int, int]:
        g = self.ground_z if ground_z is None else ground_z
        v = self.config.voxel_m
        return (int(math.floor((g + self.config.min_z_m) / v)),
                int(math.floor((g + self.config.max_z_m) / v)))

    def _columns(self, rk: tuple[int, int, int], arr: np.ndarray, z0: int, z1: int) -> np.ndarray | None:
        """(side, side) bool: this region's columns with an occupied voxel in [z0, z1]."""
        s = self.side
        a, b = max(z0 - rk[2] * s, 0), min(z1 - rk[2] * s, s - 1)
        if a > b:
            return None
        return (arr[:, :, a:b + 1] >= self.config.occupied_threshold).any(axis=2)

    def occupied_xy(self, x: float, y: float, ground_z: float | None = None) -> bool:
        v, s = self.config.voxel_m, self.side
        ix, iy = int(math.floor(x / v)), int(math.floor(y / v))
        z0, z1 = self._z_band(ground_z)
        rx, ry = ix // s, iy // s
        for rz in range(z0 // s, z1 // s + 1):
            slot = self._regions.get((rx, ry, rz))
            if slot is None:
                continue
            a, b = max(z0 - rz * s, 0), min(z1 - rz * s, s - 1)
            if (self._pool[slot, ix - rx * s, iy - ry * s, a:b + 1] >= self.config.occupied_threshold).any():
                return True
        return False

    def _occupied_columns(self, ground_z: float | None,
                          bounds: tuple[float, float, float, float] | None = None) -> np.ndarray:
        """(M, 2) global voxel (ix, iy) of occupied columns, optionally within an xy box."""
        z0, z1 = self._z_band(ground_z)
        s, r = self.side, self.config.region_m
        out = []
        for rk, slot in self._regions.items():
            if bounds is not None:
                x0, y0 = rk[0] * r, rk[1] * r
                if x0 > bounds[2] or x0 + r < bounds[0] or y0 > bounds[3] or y0 + r < bounds[1]:
                    continue
            cols = self._columns(rk, self._pool[slot], z0, z1)
            if cols is None:
                continue
            ij = np.argwhere(cols)
            if len(ij):
                out.append(ij + np.array([rk[0] * s, rk[1] * s]))
        if not out:
            return np.empty((0, 2), dtype=np.int64)
        return np.unique(np.concatenate(out), axis=0)

    def obstacle_grid(self, center_xy, half_size_m: float, cell_m: float = 0.2,
                      ground_z: float | None = None) -> tuple[np.ndarray, tuple[float, float]]:
        """A square bool grid around `center_xy`, indexed [ix, iy] (x first), cell (i, j)
        covering [ox + i*cell_m, ox + (i+1)*cell_m) x [oy + j*cell_m, ...); returns it and its
        origin (ox, oy), the corner of cell (0, 0). A cell is occupied if an occupied column
        (voxel) centre falls in it."""
        cx, cy = float(center_xy[0]), float(center_xy[1])
        n = max(int(math.ceil(2 * half_size_m / cell_m)), 1)
        ox, oy = cx - half_size_m, cy - half_size_m
        grid = np.zeros((n, n), dtype=bool)
        cols = self._occupied_columns(ground_z, (ox, oy, ox + n * cell_m, oy + n * cell_m))
        if len(cols):
            centres = (cols + 0.5) * self.config.voxel_m
            ij = np.floor((centres - np.array([ox, oy])) / cell_m).astype(np.int64)
            ok = np.all((ij >= 0) & (ij < n), axis=1)
            grid[ij[ok, 0], ij[ok, 1]] = True
        return grid, (ox, oy)

    def occupied_cells_2d(self, ground_z: float | None = None) -> set[tuple[int, int]]:
        """Every occupied column, as global voxel (ix, iy): cell centre ((ix+.5)v, (iy+.5)v)."""
        return {(int(i), int(j)) for i, j in self._occupied_columns(ground_z)}

    @property
    def regions(self) -> int:
        return len(self._regions)

    def _live(self) -> np.ndarray:
        return self._pool[sorted(self._regions.values())]

    @property
    def voxels(self) -> int:
        """Voxels holding any evidence (level > 0)."""
        return int(np.count_nonzero(self._live()))

    @property
    def occupied_voxels(self) -> int:
        return int(np.count_nonzero(self._live() >= self.config.occupied_threshold))


def mark_boxes(grid: np.ndarray, origin: tuple[float, float], cell_m: float, boxes: list[Box3D],
               margin_m: float = 0.0) -> int:
    """Set the cells of `obstacle_grid`'s grid ([ix, iy], corner `origin`) whose centres lie in
    a box's footprint grown by `margin_m`, in place; how many cells were set."""
    n_x, n_y = grid.shape
    marked = 0
    for box in boxes:
        reach = math.hypot(box.size.x, box.size.y) / 2 + margin_m
        i0, i1 = (max(int((box.center.x - reach - origin[0]) / cell_m), 0),
                  min(int((box.center.x + reach - origin[0]) / cell_m) + 1, n_x))
        j0, j1 = (max(int((box.center.y - reach - origin[1]) / cell_m), 0),
                  min(int((box.center.y + reach - origin[1]) / cell_m) + 1, n_y))
        if i0 >= i1 or j0 >= j1:
            continue
        ii, jj = np.meshgrid(np.arange(i0, i1), np.arange(j0, j1), indexing="ij")
        centres = np.stack([origin[0] + (ii.ravel() + 0.5) * cell_m, origin[1] + (jj.ravel() + 0.5) * cell_m,
                            np.full(ii.size, box.center.z)], axis=1)
        inside = in_boxes(centres, [box], margin_m).reshape(ii.shape)
        marked += int(np.count_nonzero(inside & ~grid[i0:i1, j0:j1]))
        grid[i0:i1, j0:j1] |= inside
    return marked


class NaiveVoxelMap(HashedVoxelMap):
    """Every non-ground return accumulates; nothing is ever cleared (the ghost baseline)."""

    def __init__(self, config: VoxelMapConfig | None = None) -> None:
        super().__init__(config, clear=False, remove_movers=False)
