"""WGS84 ↔ the local ENU frame every position in the system is in (`frame="map"`).

The frame is a local tangent plane at a documented origin `(lat0, lon0, h0)` on the WGS84
ellipsoid: x east, y north, z up, metres. The simulator's world puts the origin at the centre
of the map's bounding box (in latitude/longitude) at h0 = 0 unless told otherwise; a robot
uses the same origin so that map positions and GNSS fixes agree. Conversions go through
pymap3d and work on scalars or numpy arrays alike (arrays in, arrays out).

Over a campus (a few km) the plane is treated as flat ground: z of a point at h = 0 drops by
about d²/2R (8 cm at 1 km) and the world ignores it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

EARTH_MEAN_RADIUS_M = 6_371_008.8  # IUGG mean radius R1, what haversine_m uses


@dataclass(frozen=True)
class EnuFrame:
    """A local East-North-Up frame with its origin at geodetic `(lat0, lon0, h0)` (degrees, m)."""

    lat0: float
    lon0: float
    h0: float = 0.0

    def __post_init__(self) -> None:
        for name in ("lat0", "lon0", "h0"):
            object.__setattr__(self, name, float(getattr(self, name)))
        if not (-90.0 <= self.lat0 <= 90.0 and -180.0 <= self.lon0 <= 180.0):
            raise ValueError(f"origin out of range: lat0={self.lat0}, lon0={self.lon0}")

    def to_enu(self, lat, lon, h=0.0):
        """Geodetic degrees (and ellipsoidal height, m) → `(x east, y north, z up)` metres."""
        return pymap3d.geodetic2enu(
            np.asarray(lat, dtype=float), np.asarray(lon, dtype=float), np.asarray(h, dtype=float),
            self.lat0, self.lon0, self.h0,
        )

    def to_wgs84(self, x, y, z=0.0):
        """ENU metres → `(lat, lon, h)` in degrees and metres."""
        return pymap3d.enu2geodetic(
            np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(z, dtype=float),
            self.lat0, self.lon0, self.h0,
        )

    def xy_from_lonlat(self, lonlat: np.ndarray) -> np.ndarray:
        """An (N, 2) array of `(lon, lat)` (GeoJSON / shapely order) → (N, 2) of `(x, y)`."""
        lonlat = np.asarray(lonlat, dtype=float).reshape(-1, 2)
        x, y, _ = self.to_enu(lonlat[:, 1], lonlat[:, 0])
        return np.column_stack([x, y])

    def lonlat_from_xy(self, xy: np.ndarray) -> np.ndarray:
        """An (N, 2) array of `(x, y)` → (N, 2) of `(lon, lat)` (on the ground plane z = 0)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        lat, lon, _ = self.to_wgs84(xy[:, 0], xy[:, 1])
        return np.column_stack([lon, lat])

    @classmethod
    def centred_on(cls, min_lon: float, min_lat: float, max_lon: float, max_lat: float) -> EnuFrame:
        """The frame at the centre of a `(min_lon, min_lat, max_lon, max_lat)` box, h0 = 0."""
        return cls(lat0=float(min_lat + max_lat) / 2.0, lon0=float(min_lon + max_lon) / 2.0, h0=0.0)


def haversine_m(lat1, lon1, lat2, lon2):
    """Great-circle distance in metres on a sphere of the Earth's mean radius (degrees in).

    Within 0.5 % of the ellipsoidal distance anywhere; vectorised over numpy arrays.
    """
    p1, p2 = np.radians(lat1), np.radians(lat2)
    dp = p2 - p1
    dl = np.radians(np.asarray(lon2, dtype=float) - np.asarray(lon1, dtype=float))
    a = np.sin(dp / 2.0) ** 2 + np.cos(p1) * np.cos(p2) * np.sin(dl / 2.0) ** 2
    return 2.0 * EARTH_MEAN_RADIUS_M * np.arcsin(np.sqrt(np.clip(a, 0.0, 1.0)))
