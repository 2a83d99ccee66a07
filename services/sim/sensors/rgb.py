"""An RGB picture of what the camera sees, for people watching (not for the detector).

Colours come from what each pixel hit (ground, building, object, person, vehicle), a little
variation per instance so neighbours stay apart, and fog with distance; misses are sky. The
image is the camera's id and depth image painted, so it costs no extra ray casting.
"""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

from services.sim.scene import GROUND_ID, NO_HIT, Scene
from services.sim.sensors.camera import CameraFrame

SKY = np.array([170, 200, 235], np.float32)
FOG = np.array([205, 215, 225], np.float32)
KIND_COLOURS = {
    "ground": (120, 135, 110),
    "polygon": (205, 185, 150),  # buildings
    "box": (70, 110, 170),  # objects
    "cylinder": (200, 60, 50),  # people
    "mesh": (150, 150, 150),
}


def render_rgb(frame: CameraFrame, scene: Scene, fog_range_m: float = 120.0) -> np.ndarray:
    """(H, W, 3) uint8."""
    ids = frame.ids
    table_ids = np.unique(ids)
    colours = np.empty((len(table_ids), 3), np.float32)
    for k, iid in enumerate(table_ids):
        if iid == NO_HIT:
            colours[k] = SKY
            continue
        kind = "ground" if iid == GROUND_ID else scene.instance(int(iid)).kind
        base = np.array(KIND_COLOURS.get(kind, KIND_COLOURS["mesh"]), np.float32)
        if scene.instance(int(iid)).dynamic and kind == "box":
            base = np.array((230, 160, 40), np.float32)  # vehicles and carts
        jitter = ((int(iid) * 2654435761) % 41 - 20) if iid != GROUND_ID else 0  # stable per id
        colours[k] = np.clip(base + jitter, 0, 255)
    rgb = colours[np.searchsorted(table_ids, ids)]
    depth = np.where(np.isfinite(frame.depth), frame.depth, 0.0)
    fog = np.clip(depth / fog_range_m, 0.0, 1.0)[..., None] * (ids != NO_HIT)[..., None]
    return (rgb * (1 - 0.7 * fog) + FOG * 0.7 * fog).astype(np.uint8)


def write_png(path: str | Path, rgb: np.ndarray) -> Path:
    """A plain 8-bit RGB PNG (no imaging library needed)."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    height, width, channels = rgb.shape
    if channels != 3:
        raise ValueError(f"expected (H, W, 3), got {rgb.shape}")
    raw = b"".join(b"\x00" + rgb[row].tobytes() for row in range(height))

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0))
    png += chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b"")
    path = Path(path)
    path.write_bytes(png)
    return path
