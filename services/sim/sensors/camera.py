"""Pinhole camera and an open-vocabulary detector model (pure core: deterministic given the
scene, the pose and a Generator).

**Camera.** The camera frame is the optical one: x right, y down, z forward. Intrinsics K
come from the image size and the horizontal field of view (square pixels, principal point at
the image centre); pixel (u, v) covers [u, u+1) × [v, v+1), so a point at camera coordinates
(x, y, z) lands at u = fx·x/z + cx, v = fy·y/z + cy. The camera sits at `T_lidar_camera` in the
LiDAR frame; `CameraInfo.T_camera_lidar` (H) is its inverse, so p = K·H·P for a LiDAR point P.
`Camera.render` casts one ray per pixel centre and returns the instance-id image (`NO_HIT`
beyond `max_range` or into the sky) and the z-depth image.

**Detector.** `Detector` turns an id image into what YOLO-World would output. For every
instance in view that the catalog names (a category and its paraphrases; the ground and
anything the catalog does not know are background):

* visible pixels, their tight box (x1, y1, x2, y2) in pixels and their mask;
* the projected footprint: the convex hull of the instance's vertices projected into the
  image (vertices behind the camera are pulled onto the near plane), i.e. the unoccluded,
  untruncated silhouette of its convex hull, exact for boxes; its part inside the image;
* truncation = 1 − footprint inside the image / footprint; occlusion = 1 − visible pixels /
  footprint inside the image; visible fraction = visible pixels / footprint (both together);
* detection probability p = (1 − p_miss) · size factor · visibility factor, each factor a
  ramp from 0 (at `min_pixels`, `min_visible_fraction`) to 1 (at `full_size_px`,
  `full_visible_fraction`): a large, fully visible object is missed with probability exactly
  `p_miss`; a tiny, heavily occluded or mostly truncated one always;
* a detected instance gets its label drawn uniformly among its paraphrases, a confidence
  growing with its size and visible fraction (plus noise), its box jittered by
  `box_jitter_std` of its size (clipped to the image: truncated objects keep a clipped box);
* false positives: Poisson(`fp_per_frame`) per frame, random boxes with an elliptic mask, a
  label from `fp_vocabulary` (or from every paraphrase in the catalog) and a low score.

`DetectorOutput.truth` is aligned with the message's detections (the instance behind each, or
None for a false positive); `DetectorOutput.visible` lists every candidate, detected or missed.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from shapely.geometry import box as shapely_box

from services.sim.scene import NO_HIT, Scene, pose_to_matrix
from services.sim.sensors.lidar import default_T_base_lidar
from shared.messages import CameraInfo, Detection2D, Detections2D

# Optical frame (x right, y down, z forward) in the LiDAR frame (x forward, y left, z up).
R_LIDAR_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

DEFAULT_FP_VOCABULARY = (
    "person", "bench", "trash can", "bicycle", "car", "sign", "pole", "tree", "box", "chair",
)  # fmt: skip


def default_T_lidar_camera() -> np.ndarray:
    """Camera 10 cm ahead of and 15 cm below the LiDAR, looking forward, level."""
    T = np.eye(4)
    T[:3, :3] = R_LIDAR_OPTICAL
    T[:3, 3] = (0.10, 0.0, -0.15)
    return T


def intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """K of a pinhole camera with a horizontal field of view `fov_deg` and square pixels."""
    f = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    return np.array([[f, 0.0, width / 2], [0.0, f, height / 2], [0.0, 0.0, 1.0]])


@dataclass(frozen=True, eq=False)
class CameraConfig:
    width: int = 320
    height: int = 240
    fov_deg: float = 90.0  # horizontal
    max_range: float = 60.0
    near: float = 0.05  # metres: vertices nearer than this are pulled onto this plane
    rate_hz: float = 10.0
    T_lidar_camera: np.ndarray = field(default_factory=default_T_lidar_camera)

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError("image size must be positive")
        if not 0.0 < self.fov_deg < 180.0:
            raise ValueError("fov_deg must be in (0, 180)")
        if self.max_range <= 0 or self.near <= 0 or self.rate_hz <= 0:
            raise ValueError("max_range, near and rate_hz must be positive")
        T = np.array(self.T_lidar_camera, dtype=np.float64)
        if T.shape != (4, 4):
            raise ValueError("T_lidar_camera is a 4x4 matrix")
        object.__setattr__(self, "T_lidar_camera", T)

    @property
    def K(self) -> np.ndarray:
        return intrinsics(self.width, self.height, self.fov_deg)


@dataclass(frozen=True, eq=False)
class CameraFrame:
    """One rendered frame: instance ids (H, W) int32, z-depth (H, W) float32 (inf where
    nothing was hit), and the camera's pose in the map."""

    ids: np.ndarray
    depth: np.ndarray
    T_map_camera: np.ndarray


# the 12 edges of a box: pairs of corners (numbered as in `Scene.mover_corners`) one bit apart
_BOX_EDGES = np.array([(i, i | bit) for i in range(8) for bit in (1, 2, 4) if not i & bit])


def _rect(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(4, M) int pixel bounds u0, u1, v0, v1 of each row's points (NaN: no point)."""
    return np.array([np.floor(np.nanmin(u, axis=1)), np.ceil(np.nanmax(u, axis=1)),
                     np.floor(np.nanmin(v, axis=1)), np.ceil(np.nanmax(v, axis=1))]).reshape(4, -1).astype(int)


class Camera:
    def __init__(self, config: CameraConfig | None = None, T_base_lidar: np.ndarray | None = None):
        self.config = config = config or CameraConfig()
        self.K = config.K
        self.T_base_lidar = (
            default_T_base_lidar() if T_base_lidar is None else np.asarray(T_base_lidar, float)
        )
        self.T_lidar_camera = config.T_lidar_camera
        self.T_camera_lidar = np.linalg.inv(self.T_lidar_camera)
        self.T_base_camera = self.T_base_lidar @ self.T_lidar_camera
        u, v = np.meshgrid(np.arange(config.width) + 0.5, np.arange(config.height) + 0.5)
        d = np.stack(
            [(u - self.K[0, 2]) / self.K[0, 0], (v - self.K[1, 2]) / self.K[1, 1], np.ones_like(u)],
            axis=-1,
        )
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        self.directions = d  # (H, W, 3) unit rays, camera frame
        self._directions32 = d.astype(np.float32)
        self._z_of_ray = d[..., 2].astype(np.float32)

    def info(self, stamp: float = 0.0) -> CameraInfo:
        c = self.config
        return CameraInfo(
            stamp=stamp,
            width=c.width,
            height=c.height,
            K=self.K.copy(),
            T_camera_lidar=self.T_camera_lidar.copy(),
        )

    def pose_in_map(self, robot_pose: Any) -> np.ndarray:
        """T_map_camera for a robot pose (see `scene.pose_to_matrix`)."""
        return pose_to_matrix(robot_pose) @ self.T_base_camera

    def render(self, scene: Scene, robot_pose: Any, only: Sequence[int] | None = None) -> CameraFrame:
        """Cast every pixel; or, with `only` (static instance ids), just the pixels that can
        show one of those instances or a mover, the rest read `NO_HIT` and inf. A detector
        that reports nothing else sees exactly the same frame, for a fraction of the rays."""
        T = self.pose_in_map(robot_pose)
        # (H, W, 3) @ (3, 3) on purpose: the flat (N, 3) product goes to multithreaded BLAS,
        # whose spinning threads then slow the next ray cast by a third (measured)
        directions = self._directions32 @ T[:3, :3].T.astype(np.float32)
        movers = self.box_pixels(scene.mover_corners(), T)
        if only is None:
            t, ids = scene.cast(T[:3, 3], directions, mover_rays=np.flatnonzero(movers))
        else:
            wanted = movers | self.box_pixels(scene.static_corners(only), T)
            pixels = np.flatnonzero(wanted)
            t = np.full(wanted.size, np.inf, np.float32)
            ids = np.full(wanted.size, NO_HIT, np.int32)
            t[pixels], ids[pixels] = scene.cast(
                T[:3, 3], directions.reshape(-1, 3)[pixels], mover_rays=np.flatnonzero(movers.ravel()[pixels])
            )
            t, ids = t.reshape(wanted.shape), ids.reshape(wanted.shape)
        beyond = ~(t <= self.config.max_range)
        ids = np.where(beyond, NO_HIT, ids).astype(np.int32)
        depth = np.where(beyond, np.float32(np.inf), t * self._z_of_ray).astype(np.float32)
        return CameraFrame(ids=ids, depth=depth, T_map_camera=T)

    def box_pixels(self, corners: np.ndarray, T: np.ndarray) -> np.ndarray:
        """(H, W) mask of the pixels whose rays can meet one of the (M, 8, 3) boxes (corners
        ordered as `Scene.mover_corners`) within `max_range`: each box's projection, cut at
        the near plane where it reaches behind the camera, bounded by a rectangle."""
        c = self.config
        mask = np.zeros((c.height, c.width), bool)
        if len(corners) == 0:
            return mask
        # first by each box's bounding sphere (corners 0 and 7 are opposite): most of a
        # town's boxes are out of range or behind
        centre = (corners[:, 0] + corners[:, 7]) / 2 - T[:3, 3]
        radius = np.linalg.norm(corners[:, 7] - corners[:, 0], axis=1) / 2
        near = (np.linalg.norm(centre, axis=1) - radius <= c.max_range) & (centre @ T[:3, 2] + radius > c.near)
        corners = corners[near]
        p = ((corners.reshape(-1, 3) - T[:3, 3]) @ T[:3, :3]).reshape(-1, 8, 3)
        z = p[..., 2]
        # z-depth is at most the distance: a box whose every corner is deeper than the range,
        # or behind the near plane, shows nowhere
        z_min, z_max = z.min(axis=1), z.max(axis=1)
        keep = (z_max > c.near) & (z_min <= c.max_range)
        whole = keep & (z_min > c.near)
        cut = keep & ~whole
        rects = [_rect(*self._uv(p[whole]))]
        if cut.any():
            # the part of a box in front of the near plane is the hull of its corners in front
            # and of the points where its edges cross the plane
            q, zq = p[cut], z[cut]
            a, b = _BOX_EDGES[:, 0], _BOX_EDGES[:, 1]
            za, zb = zq[:, a], zq[:, b]
            crosses = (za - c.near) * (zb - c.near) < 0
            with np.errstate(divide="ignore", invalid="ignore"):
                s = np.where(crosses, (c.near - za) / (zb - za), 0.0)
            crossing = q[:, a] + s[..., None] * (q[:, b] - q[:, a])
            crossing[..., 2] = c.near
            points = np.concatenate([q, crossing], axis=1)  # (M, 20, 3)
            points[~np.concatenate([zq > c.near, crosses], axis=1)] = np.nan
            rects.append(_rect(*self._uv(points)))
        u0, u1, v0, v1 = np.concatenate(rects, axis=1)
        seen = (u1 >= 0) & (v1 >= 0) & (u0 < c.width) & (v0 < c.height)
        for x0, x1, y0, y1 in zip(u0[seen].tolist(), u1[seen].tolist(), v0[seen].tolist(), v1[seen].tolist(), strict=True):
            mask[max(y0, 0) : min(y1, c.height - 1) + 1, max(x0, 0) : min(x1, c.width - 1) + 1] = True
        return mask

    def _uv(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates of camera-frame points (..., 3) in front of it."""
        return self.K[0, 0] * p[..., 0] / p[..., 2] + self.K[0, 2], self.K[1, 1] * p[..., 1] / p[..., 2] + self.K[1, 2]

    def project(
        self, points_map: np.ndarray, T_map_camera: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and camera z (N,) of map points (z <= 0: behind)."""
        p = (np.asarray(points_map, float).reshape(-1, 3) - T_map_camera[:3, 3]) @ T_map_camera[
            :3, :3
        ]
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.column_stack(
                [
                    self.K[0, 0] * p[:, 0] / z + self.K[0, 2],
                    self.K[1, 1] * p[:, 1] / z + self.K[1, 2],
                ]
            )
        return uv, z


# --------------------------------------------------------------------------------------------
# Detector model

Catalog = (
    Mapping[int, tuple[str, Sequence[str]]] | Callable[[int], tuple[str, Sequence[str]] | None]
)


@dataclass(frozen=True)
class DetectorConfig:
    p_miss: float = 0.05  # for a large, fully visible object
    fp_per_frame: float = 0.1  # mean false positives per frame (Poisson)
    min_pixels: int = 20  # fewer visible pixels: never detected
    full_size_px: int = 400  # this many or more: no size penalty
    min_visible_fraction: float = 0.15  # less of the footprint visible: never detected
    full_visible_fraction: float = 0.6  # this much or more: no visibility penalty
    score_min: float = 0.25
    score_max: float = 0.95
    score_noise_std: float = 0.03
    box_jitter_std: float = 0.02  # of the box's width / height, per edge
    fp_vocabulary: tuple[str, ...] = ()  # empty: every paraphrase in a dict catalog
    fp_size_px: tuple[float, float] = (12.0, 80.0)  # false-positive box width, log-uniform
    fp_score: tuple[float, float] = (0.1, 0.4)
    masks: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.p_miss <= 1.0 or self.fp_per_frame < 0:
            raise ValueError("need 0 <= p_miss <= 1 and fp_per_frame >= 0")
        if not 0 <= self.min_pixels < self.full_size_px:
            raise ValueError("need 0 <= min_pixels < full_size_px")
        if not 0.0 <= self.min_visible_fraction < self.full_visible_fraction <= 1.0:
            raise ValueError("need 0 <= min_visible_fraction < full_visible_fraction <= 1")


@dataclass(frozen=True, eq=False)
class VisibleInstance:
    """A catalogued instance in view, with what the detector model made of it."""

    instance_id: int
    category: str
    paraphrases: tuple[str, ...]
    pixels: int
    box: tuple[float, float, float, float]  # tight box of the visible pixels
    mask: np.ndarray  # (H, W) bool
    footprint_px: float  # projected hull area, whole (inside and outside the image)
    in_image_px: float  # the part of it inside the image
    truncation: float
    occlusion: float
    visible_fraction: float
    p_detect: float
    depth_m: float  # mean z-depth of its visible pixels


@dataclass(frozen=True)
class DetectionTruth:
    """What lies behind one output detection: an instance, or None for a false positive."""

    instance_id: int | None
    category: str | None
    visible: VisibleInstance | None = None


@dataclass(frozen=True)
class DetectorOutput:
    message: Detections2D
    truth: list[DetectionTruth]  # aligned with message.detections
    visible: list[VisibleInstance]  # every candidate in view, detected or not

    @property
    def missed(self) -> list[VisibleInstance]:
        detected = {t.instance_id for t in self.truth}
        return [v for v in self.visible if v.instance_id not in detected]


def _ramp(x: float, lo: float, hi: float) -> float:
    return float(min(1.0, max(0.0, (x - lo) / (hi - lo))))


class Detector:
    def __init__(
        self, catalog: Catalog, config: DetectorConfig | None = None, camera: Camera | None = None
    ) -> None:
        self.config = config = config or DetectorConfig()
        self.camera = camera or Camera()
        if isinstance(catalog, Mapping):
            table = {int(k): (str(c), tuple(p)) for k, (c, p) in catalog.items()}
            self._lookup: Callable[[int], tuple[str, Sequence[str]] | None] = table.get
            words = sorted({w for _, ps in table.values() for w in ps})
        else:
            self._lookup = catalog
            words = []
        self.fp_vocabulary = tuple(config.fp_vocabulary or words or DEFAULT_FP_VOCABULARY)

    def detect(
        self, frame: CameraFrame, scene: Scene, rng: np.random.Generator, stamp: float = 0.0
    ) -> DetectorOutput:
        return self.sample(self.visible_instances(frame, scene), rng, stamp)

    # ---- deterministic part: what is in view, how much of it -----------------------------

    def visible_instances(self, frame: CameraFrame, scene: Scene) -> list[VisibleInstance]:
        cfg, cam = self.config, self.camera
        H, W = frame.ids.shape
        flat = frame.ids.ravel()
        hit = flat[flat > 0]
        if hit.size == 0:
            return []
        top = int(hit.max())
        if top <= 8 * flat.size:
            counts = np.bincount(hit, minlength=top + 1)
            present = np.flatnonzero(counts)
            present_counts = counts[present]
        else:
            present, present_counts = np.unique(hit, return_counts=True)
        image = shapely_box(0.0, 0.0, float(W), float(H))
        out: list[VisibleInstance] = []
        for iid, pixels in zip(present.tolist(), present_counts.tolist(), strict=True):
            entry = self._lookup(iid)
            if entry is None:
                continue
            category, paraphrases = entry
            vertices = scene.vertices(iid)
            if vertices is None:
                continue
            mask = frame.ids == iid
            cols = np.flatnonzero(mask.any(axis=0))
            rows = np.flatnonzero(mask.any(axis=1))
            box = (float(cols[0]), float(rows[0]), float(cols[-1] + 1), float(rows[-1] + 1))
            p = (vertices - frame.T_map_camera[:3, 3]) @ frame.T_map_camera[:3, :3]
            z = np.maximum(p[:, 2], cam.config.near)
            uv = np.column_stack(
                [cam.K[0, 0] * p[:, 0] / z + cam.K[0, 2], cam.K[1, 1] * p[:, 1] / z + cam.K[1, 2]]
            )
            hull = shapely.MultiPoint(uv).convex_hull
            footprint = max(float(hull.area), float(pixels))
            in_image = min(max(float(hull.intersection(image).area), float(pixels)), footprint)
            visible_fraction = pixels / footprint
            p_detect = (
                (1.0 - cfg.p_miss)
                * _ramp(pixels, cfg.min_pixels, cfg.full_size_px)
                * _ramp(visible_fraction, cfg.min_visible_fraction, cfg.full_visible_fraction)
            )
            out.append(
                VisibleInstance(
                    instance_id=iid,
                    category=category,
                    paraphrases=tuple(paraphrases),
                    pixels=int(pixels),
                    box=box,
                    mask=mask,
                    footprint_px=footprint,
                    in_image_px=in_image,
                    truncation=1.0 - in_image / footprint,
                    occlusion=1.0 - pixels / in_image,
                    visible_fraction=visible_fraction,
                    p_detect=p_detect,
                    depth_m=float(frame.depth[mask].mean()),
                )
            )
        return out

    # ---- stochastic part: misses, labels, scores, jitter, false positives ------------------

    def sample(
        self, visible: Sequence[VisibleInstance], rng: np.random.Generator, stamp: float = 0.0
    ) -> DetectorOutput:
        cfg = self.config
        W, H = self.camera.config.width, self.camera.config.height
        n = len(visible)
        u_detect = rng.random(n)
        u_label = rng.random(n)
        score_noise = rng.standard_normal(n) * cfg.score_noise_std
        jitter = rng.standard_normal((n, 4)) * cfg.box_jitter_std
        pairs: list[tuple[Detection2D, DetectionTruth]] = []
        for k, v in enumerate(visible):
            if not u_detect[k] < v.p_detect or not v.paraphrases:
                continue
            x1, y1, x2, y2 = v.box
            w, h = x2 - x1, y2 - y1
            jx1, jy1, jx2, jy2 = jitter[k] * (w, h, w, h)
            bx1 = float(np.clip(x1 + jx1, 0.0, W - 1.0))
            by1 = float(np.clip(y1 + jy1, 0.0, H - 1.0))
            bx2 = float(np.clip(x2 + jx2, bx1 + 1.0, W))
            by2 = float(np.clip(y2 + jy2, by1 + 1.0, H))
            quality = math.sqrt(min(1.0, v.pixels / cfg.full_size_px)) * min(
                1.0, v.visible_fraction
            )
            score = cfg.score_min + (cfg.score_max - cfg.score_min) * quality + score_noise[k]
            label = v.paraphrases[min(int(u_label[k] * len(v.paraphrases)), len(v.paraphrases) - 1)]
            pairs.append(
                (
                    Detection2D(
                        label=label,
                        score=float(np.clip(score, 0.01, 0.99)),
                        box=(bx1, by1, bx2, by2),
                        mask=v.mask if cfg.masks else None,
                    ),
                    DetectionTruth(v.instance_id, v.category, v),
                )
            )
        for _ in range(int(rng.poisson(cfg.fp_per_frame))):
            lo, hi = cfg.fp_size_px
            w = min(float(W), math.exp(rng.uniform(math.log(lo), math.log(hi))))
            h = min(float(H), w * math.exp(rng.uniform(math.log(0.5), math.log(2.0))))
            x1 = rng.uniform(0.0, W - w)
            y1 = rng.uniform(0.0, H - h)
            label = self.fp_vocabulary[int(rng.integers(len(self.fp_vocabulary)))]
            score = rng.uniform(*cfg.fp_score)
            mask = None
            if cfg.masks:
                yy, xx = np.ogrid[0:H, 0:W]
                cx, cy = x1 + w / 2, y1 + h / 2
                mask = ((xx + 0.5 - cx) / (w / 2)) ** 2 + ((yy + 0.5 - cy) / (h / 2)) ** 2 <= 1.0
            pairs.append(
                (
                    Detection2D(
                        label=label, score=float(score), box=(x1, y1, x1 + w, y1 + h), mask=mask
                    ),
                    DetectionTruth(None, None, None),
                )
            )
        pairs.sort(key=lambda pair: -pair[0].score)
        message = Detections2D(stamp=stamp, width=W, height=H, detections=[d for d, _ in pairs])
        return DetectorOutput(message=message, truth=[t for _, t in pairs], visible=list(visible))
