"""The planner's hashed voxel map: walls stay, movers leave no ghosts, memory follows the robot."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.planner.voxel_map import HashedVoxelMap, NaiveVoxelMap, VoxelMapConfig
from shared.messages import Box3D, MotionState, MoverTrack, MoverTracks, Vec3

SENSOR_Z = 1.0
WALL_X = 10.1  # the middle of a voxel column: floor(10.1 / 0.2) is 50 without rounding doubt
WALL_Y = 8.0  # wide enough that rays to it pass behind the whole crossing
WALL_TOP = 2.5
PED_X = 5.0
PED_R = 0.25
PED_H = 1.7


def beams(n_az: int = 640, n_el: int = 32) -> np.ndarray:
    """(n_az * n_el, 3) unit directions of a spinning LiDAR, -16..15 degrees elevation."""
    az = np.linspace(-math.pi, math.pi, n_az, endpoint=False)
    el = np.radians(np.arange(n_el) - 16.0)
    a, e = np.meshgrid(az, el, indexing="ij")
    return np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)


def sweep(origin: np.ndarray, ped_y: float | None, max_range: float = 30.0,
          beams_: np.ndarray | None = None) -> np.ndarray:
    """Ray-cast returns of a scene: flat ground at z=0, a wall at x=WALL_X (|y| <= WALL_Y,
    z <= WALL_TOP), and optionally a pedestrian cylinder standing at (PED_X, ped_y)."""
    d = beams() if beams_ is None else beams_
    t = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        tg = np.where(d[:, 2] < 0, -origin[2] / d[:, 2], np.inf)
        t = np.minimum(t, tg)
        tw = np.where(d[:, 0] > 0, (WALL_X - origin[0]) / d[:, 0], np.inf)
        hit = origin + tw[:, None] * d
        ok = (np.abs(hit[:, 1]) <= WALL_Y) & (hit[:, 2] >= 0) & (hit[:, 2] <= WALL_TOP)
        t = np.minimum(t, np.where(ok, tw, np.inf))
        if ped_y is not None:
            ox, oy = origin[0] - PED_X, origin[1] - ped_y
            a = d[:, 0] ** 2 + d[:, 1] ** 2
            b = 2 * (ox * d[:, 0] + oy * d[:, 1])
            cc = ox * ox + oy * oy - PED_R ** 2
            disc = b * b - 4 * a * cc
            tp = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
            z = origin[2] + tp * d[:, 2]
            ok = (disc >= 0) & (tp > 0) & (z >= 0) & (z <= PED_H)
            t = np.minimum(t, np.where(ok, tp, np.inf))
    keep = t <= max_range
    return origin + t[keep, None] * d[keep]


def ped_tracks(ped_y: float | None) -> MoverTracks:
    if ped_y is None:
        return MoverTracks()
    box = Box3D(center=Vec3(x=PED_X, y=ped_y, z=PED_H / 2), size=Vec3(x=2 * PED_R, y=2 * PED_R, z=PED_H))
    return MoverTracks(tracks=[MoverTrack(track_id=1, label="person", box=box,
                                          motion_state=MotionState.DYNAMIC)])


ORIGIN = np.array([0.0, 0.0, SENSOR_Z])


def crossing(m: HashedVoxelMap, with_tracks: bool, after: int = 15) -> None:
    """A pedestrian crosses 5 m in front of the robot, y -3 to +3 over 3 s
    at 10 Hz, then is gone; the robot keeps sweeping `after` more times."""
    for _ in range(5):  # the wall first, before anyone walks by
        m.insert(sweep(ORIGIN, None), ORIGIN, 0.0)
    for k in range(31):
        y = -3.0 + 6.0 * k / 30
        m.insert(sweep(ORIGIN, y), ORIGIN, 0.0, ped_tracks(y) if with_tracks else None)
    for _ in range(after):
        m.insert(sweep(ORIGIN, None), ORIGIN, 0.0, MoverTracks() if with_tracks else None)


def ghosts(m: HashedVoxelMap) -> int:
    """Occupied 2D cells where nothing stands at the end: anything off the wall's column."""
    v = m.config.voxel_m
    wall_ix = math.floor(WALL_X / v)
    return sum(1 for ix, _ in m.occupied_cells_2d() if abs(ix - wall_ix) > 1)


def wall_cells(m: HashedVoxelMap) -> int:
    return sum(m.occupied_xy(WALL_X, y) for y in np.arange(-4.0, 4.01, 0.2))


def test_static_wall_stays_occupied_over_many_sweeps() -> None:
    m = HashedVoxelMap()
    for k in range(60):
        m.insert(sweep(ORIGIN, None), ORIGIN, 0.0)
        if k >= 2:
            assert wall_cells(m) == 41, k
    assert ghosts(m) == 0
    assert not m.occupied_xy(5.0, 0.0) and not m.occupied_xy(WALL_X + 1.0, 0.0)


def test_naive_map_keeps_the_pedestrian_trail() -> None:
    naive = NaiveVoxelMap()
    crossing(naive, with_tracks=True)
    assert ghosts(naive) > 20  # a 6 m trail of ghost cells
    assert wall_cells(naive) == 41


def test_tracks_leave_no_ghost_cells() -> None:
    m = HashedVoxelMap()
    crossing(m, with_tracks=True, after=0)
    assert ghosts(m) == 0  # never inserted: nothing to clear even right after it has gone
    assert wall_cells(m) == 41  # the wall it occluded is intact


def test_ray_casting_alone_clears_the_trail() -> None:
    naive, m = NaiveVoxelMap(), HashedVoxelMap()
    crossing(naive, with_tracks=False)
    crossing(m, with_tracks=False)
    assert ghosts(m) < ghosts(naive)
    assert ghosts(m) == 0  # fifteen sweeps through the freed space wipe it out
    assert wall_cells(m) == 41


def test_ray_casting_clears_while_the_pedestrian_walks() -> None:
    """Without tracks, the pedestrian is in the map where it stands, not where it was."""
    m = HashedVoxelMap()
    for _ in range(3):
        m.insert(sweep(ORIGIN, None), ORIGIN, 0.0)
    for k in range(31):
        y = -3.0 + 6.0 * k / 30
        m.insert(sweep(ORIGIN, y), ORIGIN, 0.0)
    # the start of the trail (2 s and more ago) is free again
    assert not any(m.occupied_xy(PED_X + dx, y) for dx in (-0.2, 0.0, 0.2)
                   for y in np.arange(-3.0, -1.0, 0.2))


def test_static_mover_points_are_kept_and_dynamic_boxes_cleared() -> None:
    m = HashedVoxelMap()
    for _ in range(3):
        m.insert(sweep(ORIGIN, None), ORIGIN, 0.0)
    pts = sweep(ORIGIN, 0.0)
    box = ped_tracks(0.0).tracks[0].box
    parked = MoverTracks(tracks=[MoverTrack(track_id=2, box=box, motion_state=MotionState.STATIC)])
    for _ in range(3):
        m.insert(pts, ORIGIN, 0.0, parked)
    assert m.occupied_xy(PED_X - PED_R + 0.05, 0.0)  # a standing thing is an obstacle
    # the same track turns dynamic: its box is cleared at once, even if the sweep still sees it
    moving = MoverTracks(tracks=[MoverTrack(track_id=2, box=box, motion_state=MotionState.DYNAMIC)])
    m.insert(pts, ORIGIN, 0.0, moving)
    assert not m.occupied_xy(PED_X - PED_R + 0.05, 0.0)
    assert wall_cells(m) == 41


def test_regions_far_behind_are_evicted() -> None:
    """Driving 200 m past posts every 4 m: the map keeps only what is near the robot."""
    cfg = VoxelMapConfig()
    m = HashedVoxelMap(cfg)
    post_x = np.arange(0.0, 240.0, 4.0)
    zs = np.arange(0.0, 2.0, 0.1)
    counts = []
    for x in np.arange(0.0, 200.1, 2.0):
        near = post_x[np.abs(post_x - x) < cfg.max_range_m - 1]
        pts = np.array([(px, side, z) for px in near for side in (-4.0, 4.0) for z in zs])
        origin = np.array([x, 0.0, SENSOR_Z])
        m.insert(pts, origin, 0.0)
        counts.append(m.regions)
        r = cfg.region_m
        for rx, ry, _ in m._regions:
            dx = max(rx * r - x, 0.0, x - (rx + 1) * r)
            dy = max(ry * r, 0.0, -(ry + 1) * r)
            assert math.hypot(dx, dy) <= cfg.keep_radius_m
    assert max(counts) <= counts[len(counts) // 3] + 2  # flat after the first 60 m
    assert m.regions <= 2 * (2 * math.ceil(cfg.keep_radius_m / cfg.region_m) + 1)
    assert not m.occupied_xy(0.0, 4.0)  # the first post has been forgotten
    assert m.occupied_xy(200.0, 4.0)


def test_obstacle_grid_marks_the_wall_and_not_free_space_or_ground() -> None:
    m = HashedVoxelMap()
    for _ in range(5):
        m.insert(sweep(ORIGIN, None), ORIGIN, 0.0)
    grid, (ox, oy) = m.obstacle_grid((6.0, 0.0), half_size_m=6.0, cell_m=0.2)
    assert grid.shape == (60, 60)
    assert (ox, oy) == pytest.approx((0.0, -6.0))
    i_wall = math.floor((WALL_X - ox) / 0.2)
    j = np.arange(math.floor((-4.0 - oy) / 0.2), math.floor((4.0 - oy) / 0.2))
    assert grid[i_wall, j].all()
    assert grid.sum() == grid[i_wall].sum()  # nothing but the wall: not the free space, not the ground
    assert not grid[i_wall + 2:].any() and not grid[:i_wall - 1].any()
    # the ground is dense in these sweeps (every downward beam hits it) but never an obstacle
    ground = np.stack([np.linspace(2, 9, 500), np.linspace(-3, 3, 500), np.full(500, 0.05)], axis=1)
    for _ in range(5):
        m.insert(ground, ORIGIN, 0.0)
    assert not any(m.occupied_xy(x, y) for x, y in ground[::25, :2])
    # a coarser grid: a 1 m cell is occupied if any wall voxel falls in it
    coarse, _ = m.obstacle_grid((6.0, 0.0), half_size_m=6.0, cell_m=1.0)
    assert coarse.shape == (12, 12) and coarse[10, 2:10].all() and coarse.sum() == coarse[10].sum()


def test_ground_points_on_a_raised_base_are_not_obstacles() -> None:
    """ground_z is the robot's base height: the same scene 3 m up is mapped the same."""
    lift = np.array([0.0, 0.0, 3.0])
    m = HashedVoxelMap()
    for _ in range(3):
        m.insert(sweep(ORIGIN, None) + lift, ORIGIN + lift, 3.0)
    assert wall_cells(m) == 41 and ghosts(m) == 0


def test_each_sweep_clears_with_its_share_of_the_rays() -> None:
    """ray_stride 2: a return alone in its sweep clears on every other sweep only (the other
    share of that sweep's rays is empty), so a ghost takes twice the sweeps to clear."""
    origin = np.array([0.0, 0.0, SENSOR_Z])
    ghost = np.array([[3.1, 0.1, SENSOR_Z]])
    beyond = np.array([[6.1, 0.1, SENSOR_Z]])  # one ray through the ghost

    def sweeps_to_clear(stride: int) -> int:
        m = HashedVoxelMap(VoxelMapConfig(ray_stride=stride))
        for _ in range(5):  # to the top level, 5: (5 - 1.5) / 0.4 -> nine misses to clear
            m.insert(ghost, origin, 0.0)
        assert m.occupied_xy(3.1, 0.1)
        for n in range(1, 40):
            m.insert(beyond, origin, 0.0)
            if not m.occupied_xy(3.1, 0.1):
                return n
        return -1

    assert sweeps_to_clear(1) == 9
    assert sweeps_to_clear(2) in (17, 18)


def test_ray_stride_must_be_positive() -> None:
    with pytest.raises(ValueError, match="ray_stride"):
        HashedVoxelMap(VoxelMapConfig(ray_stride=0))


def cleared_by_one_sweep(config: VoxelMapConfig, beams_: np.ndarray) -> tuple[set, int]:
    """The voxels the rays of one sweep of the scene (the wall, no pedestrian) clear, and the
    samples it took."""
    m = HashedVoxelMap(config)
    points = sweep(ORIGIN, None, beams_=beams_)
    offset = points - ORIGIN
    window, lo = m._rays(ORIGIN, offset, np.linalg.norm(offset, axis=1), np.empty((0, 3), np.int64), m._band(0.0))
    return {tuple(v) for v in np.argwhere(window) + lo}, m.last_ray_samples


@pytest.mark.parametrize("columns", [640, 1024, 2048])
@pytest.mark.parametrize("order", ["ring by ring", "column by column"])
def test_thinning_the_rays_near_the_sensor_clears_nearly_all_that_every_ray_does(columns, order):
    """Rays are thinned where they crowd, near the sensor: the voxels they clear are a subset
    of those every ray clears, all but a sliver of them, for far fewer samples, whatever the
    LiDAR's resolution and the order of its points."""
    directions = beams(columns)  # column by column
    if order == "ring by ring":
        directions = directions.reshape(columns, 32, 3).transpose(1, 0, 2).reshape(-1, 3)
    every, samples_every = cleared_by_one_sweep(VoxelMapConfig(thin_levels=0), directions)
    thinned, samples_thinned = cleared_by_one_sweep(VoxelMapConfig(), directions)
    assert thinned <= every
    assert len(thinned) >= 0.98 * len(every), (len(thinned), len(every))
    assert samples_thinned <= 0.85 * samples_every


def reference_rays(config: VoxelMapConfig, origin: np.ndarray, offset: np.ndarray, band: tuple[float, float]):
    """What `_rays` marks, spelled out one ray at a time with numpy's unique and plain loops:
    the first return in each end voxel, clearing from its thinned start to `end_margin_m`
    short of its return, within the band, every `voxel_m * ray_step`."""
    v, step = config.voxel_m, config.voxel_m * config.ray_step
    rng = np.linalg.norm(offset, axis=1)
    ok = rng > 0
    direction, length = offset[ok] / rng[ok, None], np.minimum(rng[ok], config.max_range_m)
    ends = np.floor((origin + direction * length[:, None]) / v).astype(np.int64)
    starts = []
    for rank in range(len(direction)):
        hashed = ((rank * 2654435761) >> 8) & 0xFFFFFF
        start = config.thin_within_m if config.thin_levels > 0 else 0.0
        for level in range(1, config.thin_levels + 1):
            if hashed % (1 << level) == 0:
                start = config.thin_within_m / (1 << level) if level < config.thin_levels else 0.0
        starts.append(start)
    _, first = np.unique(ends, axis=0, return_index=True)
    marked = set()
    for r in first:
        d = direction[r]
        if d[2] == 0:
            t_in, t_out = (0.0, math.inf) if band[0] <= origin[2] < band[1] else (math.inf, -math.inf)
        else:
            ta, tb = (band[0] - origin[2]) / d[2], (band[1] - origin[2]) / d[2]
            t_in, t_out = max(min(ta, tb), 0.0), max(ta, tb)
        if starts[r] > t_in:
            t_in += math.ceil((starts[r] - t_in) / step) * step
        t_end = min(length[r] - config.end_margin_m, t_out)
        k = 0
        while t_end >= t_in and k <= math.floor((t_end - t_in) / step):
            marked.add(tuple(np.floor((origin + d * (t_in + k * step)) / v).astype(int)))
            k += 1
    return marked


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("thin_levels", [0, 3])
def test_the_compiled_ray_tracing_marks_what_each_ray_passes(seed: int, thin_levels: int) -> None:
    """The kernels (numba) against the rule written out: the same end-voxel choice, thinning,
    band and margins. Float32 positions in the kernel may put a sample on the other side of a
    voxel face the float64 reference computes exactly: a handful of voxels at most."""
    rng = np.random.default_rng(seed)
    origin = np.array([3.3, -1.7, 0.9])
    # a crowded scene: the wall sweep, clutter near the sensor (rays that share end voxels)
    # and returns far off and above the band (truncated, climbing a facade)
    points = np.concatenate([sweep(origin, 0.5), origin + rng.uniform(-2.0, 2.0, (400, 3)),
                             origin + rng.normal(0.0, 25.0, (300, 3)), origin + [[0.0, 0.0, 0.0]]])
    config = VoxelMapConfig(thin_levels=thin_levels)
    m = HashedVoxelMap(config)
    offset = points - origin
    band = m._band(0.0)
    window, lo = m._rays(origin, offset, np.linalg.norm(offset, axis=1), np.empty((0, 3), np.int64), band)
    got = {tuple(v) for v in np.argwhere(window) + lo}
    want = reference_rays(config, origin, offset, band)
    assert len(want) > 5000
    assert len(got ^ want) <= 0.001 * len(want), (len(got - want), len(want - got))
