"""Which offline map a process is on: the file's SHA-256 is its identity.

Every service that loads the map (the simulator or a robot driver, the graph, the planner,
retrieval) must load the same file: a planner routing over central Helsinki while the robot
drives through another town sends it kilometres away from goals that retrieval resolved right.
A path says little (the same file sits at different paths on two hosts; two files can share a
name), so the map is known by the SHA-256 of its bytes, which the map's publisher puts on
`map/info` and every other loader compares with its own.

Pure but for reading the file (cached by path, size and modification time: a 9 MB extract is
hashed once per process).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

from shared.world.load import default_map_path

_CHUNK = 1 << 20


@dataclass(frozen=True)
class MapIdentity:
    """A map file: where this process found it and the SHA-256 of its bytes (hex)."""

    path: str
    sha256: str

    @property
    def short(self) -> str:
        return self.sha256[:12]

    def describe(self) -> str:
        return f"{self.path} (sha256 {self.short})"


def map_file(path: str | Path | None) -> Path:
    """The map file a setting names: the path, or the bundled central Helsinki for None."""
    return default_map_path() if path is None else Path(path)


@lru_cache(maxsize=16)
def _digest(resolved: str, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(resolved, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


def file_sha256(path: str | Path) -> str:
    """The SHA-256 of a file's bytes (hex); FileNotFoundError if there is none."""
    resolved = Path(path).resolve()
    stat = resolved.stat()
    return _digest(str(resolved), stat.st_size, stat.st_mtime_ns)


def identify(path: str | Path | None) -> MapIdentity:
    """The identity of the map a setting names (None: the bundled central Helsinki)."""
    file = map_file(path)
    return MapIdentity(str(file), file_sha256(file))


def mismatch(service: str, own: MapIdentity, published_path: str, published_sha256: str) -> str | None:
    """One line saying why `service`, on the map `own`, cannot run beside the robot's map as
    `map/info` publishes it; None when they are the same file (or the publisher names no
    sha256, as an older robot driver would: nothing to compare)."""
    if not published_sha256 or published_sha256 == own.sha256:
        return None
    return (f"{service} loaded the map {own.describe()}, but the robot's map on map/info is "
            f"{published_path or '?'} (sha256 {published_sha256[:12]}): every service must load the same file "
            f"(set `map:` once, or CAUSALNAV_MAP)")
