"""Property tests of the geodesy module (avr_mission.geo): true topocentric ENU on WGS84."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pyproj import Transformer

from avr_mission.config import SiteConfig
from avr_mission.geo import LocalFrame, Origin, geofence_enu

WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

origins = st.builds(
    Origin,
    latitude_deg=st.floats(-85.0, 85.0),
    longitude_deg=st.floats(-180.0, 180.0),
    height_ellipsoid_m=st.floats(-100.0, 4000.0),
    geoid_separation_m=st.floats(-100.0, 100.0),
)
enu_points = st.lists(
    st.tuples(st.floats(-5000.0, 5000.0), st.floats(-5000.0, 5000.0), st.floats(-200.0, 1000.0)),
    min_size=1,
    max_size=20,
)


def ecef(lat_deg: np.ndarray, lon_deg: np.ndarray, h_m: np.ndarray) -> np.ndarray:
    """Geodetic -> ECEF by the closed formula, independent of pyproj."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)
    n = WGS84_A / np.sqrt(1.0 - WGS84_E2 * np.sin(lat) ** 2)
    return np.column_stack(
        [
            (n + h_m) * np.cos(lat) * np.cos(lon),
            (n + h_m) * np.cos(lat) * np.sin(lon),
            (n * (1.0 - WGS84_E2) + h_m) * np.sin(lat),
        ]
    )


def reference_enu(origin: Origin, lat_lon_h: np.ndarray) -> np.ndarray:
    """Textbook ECEF -> ENU rotation about the origin."""
    o = ecef(
        np.array([origin.latitude_deg]),
        np.array([origin.longitude_deg]),
        np.array([origin.height_ellipsoid_m]),
    )[0]
    p = ecef(lat_lon_h[:, 0], lat_lon_h[:, 1], lat_lon_h[:, 2]) - o
    lat, lon = math.radians(origin.latitude_deg), math.radians(origin.longitude_deg)
    r = np.array(
        [
            [-math.sin(lon), math.cos(lon), 0.0],
            [-math.sin(lat) * math.cos(lon), -math.sin(lat) * math.sin(lon), math.cos(lat)],
            [math.cos(lat) * math.cos(lon), math.cos(lat) * math.sin(lon), math.sin(lat)],
        ]
    )
    return p @ r.T


@settings(max_examples=60, deadline=None)
@given(origin=origins, pts=enu_points)
def test_enu_wgs84_enu_round_trip_within_1mm_over_5km(origin: Origin, pts: list) -> None:
    frame = LocalFrame(origin)
    enu = np.array(pts)
    back = frame.geodetic_to_enu(frame.enu_to_geodetic(enu))
    assert np.abs(back - enu).max() < 1e-3


@settings(max_examples=60, deadline=None)
@given(origin=origins, pts=enu_points)
def test_amsl_round_trip_and_datum(origin: Origin, pts: list) -> None:
    frame = LocalFrame(origin)
    enu = np.array(pts)
    amsl = frame.enu_to_latlon_amsl(enu)
    ell = frame.enu_to_geodetic(enu)
    np.testing.assert_allclose(ell[:, 2] - amsl[:, 2], origin.geoid_separation_m, atol=1e-9)
    np.testing.assert_allclose(frame.latlon_amsl_to_enu(amsl), enu, atol=1e-3)


@settings(max_examples=60, deadline=None)
@given(origin=origins, pts=enu_points)
def test_enu_is_true_topocentric(origin: Origin, pts: list) -> None:
    """The frame agrees with an independent ECEF rotation to 1 mm (a map projection would
    be tens of centimetres off at kilometres)."""
    frame = LocalFrame(origin)
    enu = np.array(pts)
    g = frame.enu_to_geodetic(enu)
    assert np.abs(reference_enu(origin, g) - enu).max() < 1e-3


@settings(max_examples=40, deadline=None)
@given(origin=origins, pts=enu_points)
def test_distances_match_pyproj_ecef(origin: Origin, pts: list) -> None:
    """ENU is a rigid motion of ECEF: pairwise distances agree with pyproj's own geocentric
    conversion (EPSG:4979 -> EPSG:4978)."""
    frame = LocalFrame(origin)
    enu = np.array(pts)
    g = frame.enu_to_geodetic(enu)
    to_ecef = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True)
    x, y, z = to_ecef.transform(g[:, 1], g[:, 0], g[:, 2])
    xyz = np.column_stack([x, y, z])
    d_enu = np.linalg.norm(enu[:, None] - enu[None], axis=-1)
    d_ecef = np.linalg.norm(xyz[:, None] - xyz[None], axis=-1)
    assert np.abs(d_enu - d_ecef).max() < 1e-3


@settings(max_examples=40, deadline=None)
@given(origin=origins, up=st.floats(-100.0, 1000.0), north=st.floats(500.0, 5000.0))
def test_axes_point_up_and_north(origin: Origin, up: float, north: float) -> None:
    frame = LocalFrame(origin)
    g = frame.enu_to_geodetic([[0.0, 0.0, up], [0.0, north, 0.0]])
    assert g[0, 0] == pytest.approx(origin.latitude_deg, abs=1e-9)
    assert g[0, 1] == pytest.approx(origin.longitude_deg, abs=1e-9)
    assert g[0, 2] == pytest.approx(origin.height_ellipsoid_m + up, abs=1e-6)
    assert g[1, 0] > origin.latitude_deg
    assert g[1, 1] == pytest.approx(origin.longitude_deg, abs=1e-9)
    # Earth's curvature: the tangent plane rises above the ellipsoid by about d^2 / (2 R)
    rise = north**2 / (2 * 6.37e6)
    assert g[1, 2] - origin.height_ellipsoid_m == pytest.approx(rise, rel=0.02, abs=1e-5)


def test_origin_from_site_datums_and_json_round_trip() -> None:
    amsl = SiteConfig(
        origin_latitude_deg=45.0,
        origin_longitude_deg=-73.0,
        origin_height_m=30.0,
        origin_height_datum="amsl",
        geoid_separation_m=-32.5,
    )
    ell = SiteConfig(
        origin_latitude_deg=45.0,
        origin_longitude_deg=-73.0,
        origin_height_m=-2.5,
        origin_height_datum="ellipsoid",
        geoid_separation_m=-32.5,
    )
    a, e = Origin.from_site(amsl), Origin.from_site(ell)
    assert a.height_ellipsoid_m == pytest.approx(-2.5)
    assert a.height_amsl_m == pytest.approx(30.0)
    assert e == a
    assert Origin.from_json(a.to_json()) == a
    # a plan.json that recorded the AMSL height instead
    d = {
        "latitude_deg": 45.0,
        "longitude_deg": -73.0,
        "height_m": 30.0,
        "datum": "amsl",
        "geoid_separation_m": -32.5,
    }
    assert Origin.from_json(d) == a


def test_geofence_from_latlon_and_enu() -> None:
    site = SiteConfig()
    frame = LocalFrame(Origin.from_site(site))
    en = np.array([[-100.0, -50.0], [200.0, -50.0], [200.0, 300.0], [-100.0, 300.0]])
    lat_lon = frame.enu_to_geodetic(np.column_stack([en, np.zeros(4)]))[:, :2]
    from_ll = SiteConfig(geofence_latlon_deg=tuple((float(a), float(b)) for a, b in lat_lon))
    fence = geofence_enu(from_ll, frame)
    assert fence is not None
    np.testing.assert_allclose(fence, en, atol=1e-3)
    from_en = SiteConfig(geofence_enu_m=tuple((float(a), float(b)) for a, b in en))
    np.testing.assert_array_equal(geofence_enu(from_en, frame), en)
    assert geofence_enu(site, frame) is None
