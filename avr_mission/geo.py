"""All geodesy: local ENU (topocentric) <-> WGS84, through one pyproj pipeline.

The local frame is a true topocentric ENU frame on the WGS84 ellipsoid at the site origin
(not a map projection: a local tmerc/aeqd differs by tens of centimetres at 2 km).
Heights: the pipeline works on ellipsoidal heights; AMSL = ellipsoidal - geoid separation N.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pyproj import Transformer

from avr_mission.config import SiteConfig


@dataclass(frozen=True)
class Origin:
    """The site origin: where ENU (0, 0, 0) is on the globe."""

    latitude_deg: float
    longitude_deg: float
    height_ellipsoid_m: float
    """WGS84 ellipsoidal height of the origin, metres."""
    geoid_separation_m: float = 0.0
    """N at the origin: ellipsoidal height = AMSL height + N."""

    @property
    def height_amsl_m(self) -> float:
        return self.height_ellipsoid_m - self.geoid_separation_m

    @classmethod
    def from_site(cls, site: SiteConfig) -> Origin:
        h = site.origin_height_m
        if site.origin_height_datum == "amsl":
            h = h + site.geoid_separation_m
        return cls(site.origin_latitude_deg, site.origin_longitude_deg, h, site.geoid_separation_m)

    def to_json(self) -> dict[str, Any]:
        """As recorded in plan.json's ``origin``."""
        return {
            "latitude_deg": self.latitude_deg,
            "longitude_deg": self.longitude_deg,
            "height_m": self.height_ellipsoid_m,
            "datum": "WGS84 ellipsoid",
            "height_amsl_m": self.height_amsl_m,
            "geoid_separation_m": self.geoid_separation_m,
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> Origin:
        n = float(d.get("geoid_separation_m", 0.0))
        h = float(d["height_m"])
        if d.get("datum", "WGS84 ellipsoid") != "WGS84 ellipsoid":
            h = h + n
        return cls(float(d["latitude_deg"]), float(d["longitude_deg"]), h, n)


class LocalFrame:
    """Converts between local ENU metres and WGS84 (lat, lon, ellipsoidal/AMSL height)."""

    def __init__(self, origin: Origin) -> None:
        self.origin = origin
        pipeline = (
            "+proj=pipeline +step +proj=unitconvert +xy_in=deg +xy_out=rad "
            "+step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lat_0={origin.latitude_deg!r} "
            f"+lon_0={origin.longitude_deg!r} +h_0={origin.height_ellipsoid_m!r}"
        )
        self._to_enu = Transformer.from_pipeline(pipeline)

    def enu_to_geodetic(self, enu_m: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) ENU metres -> (n, 3) (latitude_deg, longitude_deg, height_ellipsoid_m)."""
        p = np.atleast_2d(np.asarray(enu_m, dtype=np.float64))
        lon, lat, h = self._to_enu.transform(p[:, 0], p[:, 1], p[:, 2], direction="INVERSE")
        return np.column_stack([lat, lon, h])

    def geodetic_to_enu(self, lat_lon_h: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) (latitude_deg, longitude_deg, height_ellipsoid_m) -> (n, 3) ENU metres."""
        g = np.atleast_2d(np.asarray(lat_lon_h, dtype=np.float64))
        e, n, u = self._to_enu.transform(g[:, 1], g[:, 0], g[:, 2])
        return np.column_stack([e, n, u])

    def enu_to_latlon_amsl(self, enu_m: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) ENU -> (n, 3) (latitude_deg, longitude_deg, height_amsl_m)."""
        g = self.enu_to_geodetic(enu_m)
        g[:, 2] -= self.origin.geoid_separation_m
        return g

    def latlon_amsl_to_enu(self, lat_lon_amsl: ArrayLike) -> NDArray[np.float64]:
        """(n, 3) (latitude_deg, longitude_deg, height_amsl_m) -> (n, 3) ENU metres."""
        g = np.array(np.atleast_2d(lat_lon_amsl), dtype=np.float64)
        g[:, 2] += self.origin.geoid_separation_m
        return self.geodetic_to_enu(g)

    def latlon_to_en(self, lat_lon_deg: ArrayLike) -> NDArray[np.float64]:
        """(n, 2) (latitude_deg, longitude_deg) at origin height -> (n, 2) (east, north) m."""
        ll = np.atleast_2d(np.asarray(lat_lon_deg, dtype=np.float64))
        h = np.full(len(ll), self.origin.height_ellipsoid_m)
        return self.geodetic_to_enu(np.column_stack([ll, h]))[:, :2]


def geofence_enu(site: SiteConfig, frame: LocalFrame) -> NDArray[np.float64] | None:
    """The configured geofence as an (n, 2) (east, north) polygon, or None when there is none."""
    if site.geofence_enu_m:
        return np.asarray(site.geofence_enu_m, dtype=np.float64)
    if site.geofence_latlon_deg:
        return frame.latlon_to_en(site.geofence_latlon_deg)
    return None
