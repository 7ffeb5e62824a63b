"""KML for Google Earth: the 3D flight path and one placemark per photo.

The path runs from home on the ground up to the take-off point, through every waypoint, and
down again at home. Each photo placemark carries a ``Camera`` (heading = vehicle yaw, tilt =
90 + gimbal pitch, so 0 looks straight down) and an icon turned to the heading. Relative
missions use ``relativeToGround`` (exact over flat ground at home height); AMSL missions use
``absolute``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import simplekml

from avr_mission.errors import MissionFormatError
from avr_mission.export.items import BuiltMission
from avr_mission.fileio import atomic_write_text
from avr_mission.geo import LocalFrame


@dataclass(frozen=True)
class KmlPhoto:
    """A photo placemark read back from a KML file."""

    name: str
    longitude_deg: float
    latitude_deg: float
    alt_m: float
    heading_deg: float
    tilt_deg: float
    altitude_mode: str


def kml_text(mission: BuiltMission, frame: LocalFrame, name: str) -> str:
    """The KML document of one mission."""
    relative = mission.alt_reference == "relative"
    mode = simplekml.AltitudeMode.relativetoground if relative else simplekml.AltitudeMode.absolute
    doc = simplekml.Kml(name=name)
    lat0, lon0, amsl0 = mission.home_lat_lon_amsl
    ground = 0.0 if relative else amsl0
    path = [(lon0, lat0, ground)]
    h_home = amsl0 + frame.origin.geoid_separation_m
    geo = frame.enu_to_geodetic(mission.path_enu_m)
    for lat, lon, h in geo:
        alt = h - h_home if relative else h - frame.origin.geoid_separation_m
        path.append((float(lon), float(lat), float(alt)))
    path.append((lon0, lat0, ground))
    line = doc.newlinestring(name=f"{name} flight path", coords=path)
    line.altitudemode = mode
    line.style.linestyle.width = 3
    line.style.linestyle.color = simplekml.Color.yellow
    for k, ph in enumerate(mission.photos):
        tilt = 90.0 + ph.gimbal_pitch_deg
        pt = doc.newpoint(
            name=f"photo {k} (view {ph.view_id})",
            coords=[(ph.longitude_deg, ph.latitude_deg, ph.alt_m)],
        )
        pt.altitudemode = mode
        pt.description = (
            f"heading {ph.yaw_deg:.1f} deg, gimbal pitch "
            f"{ph.gimbal_pitch_deg:.1f} deg, item {ph.item_index}"
        )
        pt.camera = simplekml.Camera(
            longitude=ph.longitude_deg,
            latitude=ph.latitude_deg,
            altitude=ph.alt_m,
            heading=ph.yaw_deg,
            tilt=tilt,
            roll=0.0,
            altitudemode=mode,
        )
        pt.style.iconstyle.heading = ph.yaw_deg
    return str(doc.kml())


def write_kml(path: str | Path, mission: BuiltMission, frame: LocalFrame, name: str) -> Path:
    """Write a mission's KML atomically."""
    return atomic_write_text(path, kml_text(mission, frame, name))


def read_kml(path: str | Path) -> tuple[list[tuple[float, float, float]], str, list[KmlPhoto]]:
    """Read our KML back with fastkml: path (lon, lat, alt), its altitude mode, photos."""
    from fastkml import kml

    p = Path(path)
    try:
        doc = kml.KML.parse(p, strict=False)
    except (OSError, ValueError) as exc:
        raise MissionFormatError(f"{p}: not a readable KML file ({exc})") from None
    line: list[tuple[float, float, float]] = []
    line_mode = ""
    photos: list[KmlPhoto] = []
    stack = list(doc.features)
    while stack:
        f = stack.pop(0)
        stack.extend(getattr(f, "features", []) or [])
        geom = getattr(f, "kml_geometry", None)
        if geom is None:
            continue
        kind = type(geom).__name__
        mode = str(getattr(geom.altitude_mode, "value", geom.altitude_mode))
        if kind == "LineString" and not line:
            line = [(float(c[0]), float(c[1]), float(c[2])) for c in geom.geometry.coords]
            line_mode = mode
        elif kind == "Point" and getattr(f, "view", None) is not None:
            cam: Any = f.view
            vals = [cam.longitude, cam.latitude, cam.altitude, cam.heading, cam.tilt]
            lon, lat, alt, heading, tilt = (math.nan if v is None else float(v) for v in vals)
            photos.append(
                KmlPhoto(getattr(f, "name", "") or "", lon, lat, alt, heading, tilt, mode)
            )
    if not line:
        raise MissionFormatError(f"{p}: no LineString flight path in the KML")
    return line, line_mode, photos
