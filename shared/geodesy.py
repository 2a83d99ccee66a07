"""WGS84 ↔ the local ENU frame every position in the system is in (`frame="map"`).

The frame is a local tangent plane at a documented origin `(lat0, lon0, h0)` on the WGS84
ellipsoid: x east, y north, z up, metres. The simulator's world puts the origin at the centre
of the map's bounding box (in latitude/longitude) at h0 = 0 unless told otherwise; a robot
uses the same origin so that map positions and GNSS fixes agree. Conversions go through
Earth-centred coordinates (ECEF), exactly (no small-area approximation): numpy arrays in,
arrays out; scalars in, floats out, on a plain-float path (an ego estimate, a GNSS fix: a
numpy round trip of a single point costs a millisecond, this some microseconds). The tests
hold both to pymap3d's.

Over a campus (a few km) the plane is treated as flat ground: z of a point at h = 0 drops by
about d²/2R (8 cm at 1 km) and the world ignores it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

EARTH_MEAN_RADIUS_M = 6_371_008.8  # IUGG mean radius R1, what haversine_m uses
WGS84_A = 6_378_137.0  # semi-major axis, m
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
# Bowring-style fixed-point iterations for the latitude from ECEF: within 1e-12 rad after
# three for any point within tens of km of the surface; one more for margin
_LATITUDE_ITERATIONS = 4


def _is_scalar(*values) -> bool:
    return all(isinstance(v, int | float | np.floating | np.integer) for v in values)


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
        # the origin in ECEF and the sines and cosines of its rotation, once
        phi, lam = math.radians(self.lat0), math.radians(self.lon0)
        trig = (math.sin(phi), math.cos(phi), math.sin(lam), math.cos(lam))
        object.__setattr__(self, "_trig", trig)
        object.__setattr__(self, "_origin_ecef", _geodetic_to_ecef(self.lat0, self.lon0, self.h0))

    def to_enu(self, lat, lon, h=0.0):
        """Geodetic degrees (and ellipsoidal height, m) → `(x east, y north, z up)` metres."""
        sp, cp, sl, cl = self._trig
        x0, y0, z0 = self._origin_ecef
        if _is_scalar(lat, lon, h):
            x, y, z = _geodetic_to_ecef(float(lat), float(lon), float(h))
        else:
            x, y, z = _geodetic_to_ecef(np.asarray(lat, dtype=float), np.asarray(lon, dtype=float),
                                        np.asarray(h, dtype=float), _ON_ARRAYS)
        dx, dy, dz = x - x0, y - y0, z - z0
        return (-sl * dx + cl * dy,
                -sp * cl * dx - sp * sl * dy + cp * dz,
                cp * cl * dx + cp * sl * dy + sp * dz)

    def to_wgs84(self, x, y, z=0.0):
        """ENU metres → `(lat, lon, h)` in degrees and metres."""
        sp, cp, sl, cl = self._trig
        x0, y0, z0 = self._origin_ecef
        scalar = _is_scalar(x, y, z)
        if scalar:
            e, n, u = float(x), float(y), float(z)
        else:
            e, n, u = np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(z, dtype=float)
        ex = x0 - sl * e - sp * cl * n + cp * cl * u
        ey = y0 + cl * e - sp * sl * n + cp * sl * u
        ez = z0 + cp * n + sp * u
        return _ecef_to_geodetic(ex, ey, ez, _ON_FLOATS if scalar else _ON_ARRAYS)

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



# the same formulas on floats (math: microseconds for one point) or on arrays (numpy)
_ON_FLOATS = SimpleNamespace(sin=math.sin, cos=math.cos, sqrt=math.sqrt, atan2=math.atan2, hypot=math.hypot,
                             radians=math.radians, degrees=math.degrees)
_ON_ARRAYS = SimpleNamespace(sin=np.sin, cos=np.cos, sqrt=np.sqrt, atan2=np.arctan2, hypot=np.hypot,
                             radians=np.radians, degrees=np.degrees)


def _geodetic_to_ecef(lat, lon, h, m=_ON_FLOATS):
    phi, lam = m.radians(lat), m.radians(lon)
    sp = m.sin(phi)
    n = WGS84_A / m.sqrt(1.0 - WGS84_E2 * sp * sp)  # the prime vertical's radius of curvature
    r = (n + h) * m.cos(phi)
    return r * m.cos(lam), r * m.sin(lam), (n * (1.0 - WGS84_E2) + h) * sp


def _ecef_to_geodetic(x, y, z, m=_ON_FLOATS):
    p = m.hypot(x, y)
    phi = m.atan2(z, p * (1.0 - WGS84_E2))
    for _ in range(_LATITUDE_ITERATIONS):
        sp = m.sin(phi)
        n = WGS84_A / m.sqrt(1.0 - WGS84_E2 * sp * sp)
        phi = m.atan2(z + WGS84_E2 * n * sp, p)
    sp, cp = m.sin(phi), m.cos(phi)
    # the height along the normal, well defined at the poles too (no division by cos)
    h = p * cp + z * sp - WGS84_A * m.sqrt(1.0 - WGS84_E2 * sp * sp)
    return m.degrees(phi), m.degrees(m.atan2(y, x)), h
