"""WGS84 ↔ local ENU and great-circle distances."""

from __future__ import annotations

import numpy as np
import pymap3d
import pymap3d.vincenty
import pytest

from shared.geodesy import EnuFrame, haversine_m

HELSINKI = EnuFrame(60.1716, 24.9443)


def test_round_trip_below_a_millimetre_vectorised():
    rng = np.random.default_rng(0)
    x, y, z = rng.uniform(-3000, 3000, 500), rng.uniform(-3000, 3000, 500), rng.uniform(-20, 50, 500)
    lat, lon, h = HELSINKI.to_wgs84(x, y, z)
    assert lat.shape == (500,)
    x2, y2, z2 = HELSINKI.to_enu(lat, lon, h)
    assert np.max(np.abs(np.stack([x2 - x, y2 - y, z2 - z]))) < 1e-3
    lat2, lon2, _ = HELSINKI.to_wgs84(*HELSINKI.to_enu(lat, lon, h))
    assert np.max(haversine_m(lat, lon, lat2, lon2)) < 1e-3


@pytest.mark.parametrize("origin", [(60.1716, 24.9443, 3.0), (-33.9, 151.2, 40.0), (0.0, 179.99, 0.0), (89.9999, 10.0, 0.0)])
def test_the_conversions_agree_with_pymap3d_on_arrays_and_scalars(origin):
    frame = EnuFrame(*origin)
    rng = np.random.default_rng(1)
    x, y, z = rng.uniform(-5000, 5000, 300), rng.uniform(-5000, 5000, 300), rng.uniform(-50, 300, 300)
    ours, theirs = frame.to_wgs84(x, y, z), pymap3d.enu2geodetic(x, y, z, *origin)
    for a, b, tolerance in zip(ours, theirs, (1e-11, 1e-11, 1e-6), strict=True):  # degrees, degrees, metres
        assert np.max(np.abs(a - b)) < tolerance
    lat, lon, h = theirs
    for a, b in zip(frame.to_enu(lat, lon, h), pymap3d.geodetic2enu(lat, lon, h, *origin), strict=True):
        assert np.max(np.abs(a - b)) < 1e-6
    # one point at a time: plain floats, the same values
    for i in range(0, 300, 37):
        point = frame.to_wgs84(float(x[i]), float(y[i]), float(z[i]))
        assert all(type(v) is float for v in point)
        assert point == pytest.approx((ours[0][i], ours[1][i], ours[2][i]), abs=1e-9)
        back = frame.to_enu(*point)
        assert back == pytest.approx((x[i], y[i], z[i]), abs=1e-6)


def test_lonlat_array_helpers_round_trip():
    lonlat = np.array([[24.9443, 60.1716], [24.95, 60.17], [24.93, 60.18]])
    xy = HELSINKI.xy_from_lonlat(lonlat)
    assert xy.shape == (3, 2)
    assert np.allclose(xy[0], 0.0, atol=1e-6)
    assert np.abs(HELSINKI.lonlat_from_xy(xy) - lonlat).max() < 1e-9  # ~0.1 mm


def test_enu_axes_point_east_north_up():
    e, n, u = HELSINKI.to_enu(60.1716, 24.9543)  # 0.01° east
    assert e == pytest.approx(555.4, abs=1.0) and abs(n) < 1.0 and u < 0  # the ground curves away
    e, n, _ = HELSINKI.to_enu(60.1616, 24.9443)  # 0.01° south
    assert n == pytest.approx(-1113.6, abs=1.0) and abs(e) < 1e-6
    _, _, u = HELSINKI.to_enu(60.1716, 24.9443, 10.0)
    assert u == pytest.approx(10.0)
    lat, lon, _ = HELSINKI.to_wgs84(-100.0, 100.0)
    assert lat > HELSINKI.lat0 and lon < HELSINKI.lon0


def test_known_distances():
    assert haversine_m(60.0, 25.0, 61.0, 25.0) == pytest.approx(111_195, abs=1)  # 1° of latitude
    assert haversine_m(60.0, 25.0, 60.0, 26.0) == pytest.approx(55_597, abs=2)  # cos 60° of that
    assert haversine_m(0.0, 0.0, 0.0, 180.0) == pytest.approx(np.pi * 6_371_008.8)
    # Helsinki: the cathedral (Tuomiokirkko) to the railway station, against the ellipsoid
    d = haversine_m(60.17040, 24.95220, 60.17150, 24.94140)
    ref, _ = pymap3d.vincenty.vdist(60.17040, 24.95220, 60.17150, 24.94140)
    assert d == pytest.approx(606, abs=5) and d == pytest.approx(ref, rel=5e-3)
    # over a km the ENU plane agrees with the ground distance to a few mm
    x, y, _ = HELSINKI.to_enu(np.array([60.17040, 60.17150]), np.array([24.95220, 24.94140]))
    assert np.hypot(x[1] - x[0], y[1] - y[0]) == pytest.approx(ref, abs=0.05)


def test_haversine_vectorised_and_frame_from_bounds():
    lat = np.array([60.0, 60.1, 60.2])
    assert haversine_m(lat, 25.0, lat + 1.0, 25.0) == pytest.approx([111_195] * 3, abs=1)
    f = EnuFrame.centred_on(24.9, 60.1, 25.0, 60.2)
    assert (f.lat0, f.lon0, f.h0) == pytest.approx((60.15, 24.95, 0.0))
    assert isinstance(f.lat0, float)
    with pytest.raises(ValueError):
        EnuFrame(95.0, 0.0)
