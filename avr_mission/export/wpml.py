"""DJI WPML KMZ (``mission.kmz``): the mission as DJI Pilot 2 and FlightHub 2 import it.

The file follows DJI's Cloud API documentation, "DJI WPML" (cited below by its pages:
*Overview*, *Template.kml*, *Waylines.wpml*, *Common Elements*). A KMZ is a ZIP holding
``wpmz/template.kml`` (the editable waypoint template) and ``wpmz/waylines.wpml`` (what the
aircraft executes); both use the namespaces ``http://www.opengis.net/kml/2.2`` and
``http://www.dji.com/wpmz/1.0.2`` (Overview; the samples of both pages).

The wayline is the ``.plan``'s path, waypoint for waypoint: the take-off point above home,
then every view and transit point, then the take-off point again (DJI's ``finishAction``
``goHome`` then lands). Each view's waypoint stops there
(``toPointAndStopWithDiscontinuityCurvature``) and runs one action group on arrival
(``reachPoint``, ``sequence``): ``rotateYaw`` to the view's heading, ``gimbalRotate`` to its
pitch with the rotate time the gimbal's slew rate needs, ``hover`` for ``dji.settle_s``, then
``takePhoto`` (file suffix ``view<id>``). The heading is held from a view to the next waypoint
(``fixed``); transit points face along the leg (``followWayline``); the gimbal pitch is held
between waypoints (``gimbalPitchMode`` ``manual``).

Heights: a mission relative to home is written ``relativeToStartPoint`` (template
``heightMode``, waylines ``executeHeightMode``) with the ``.plan``'s altitudes above home, the
take-off point being home; an AMSL mission is written ``EGM96`` in the template (its AMSL
altitudes, with ``site.geoid_separation_m`` as N) and ``WGS84`` ellipsoidal heights (AMSL + N)
in the waylines, the only absolute mode there. Every template waypoint carries both
``wpml:height`` and ``wpml:ellipsoidHeight``.
"""

from __future__ import annotations

import math
import zipfile
from dataclasses import dataclass
from io import BytesIO
from pathlib import Path
from xml.etree import ElementTree as ET

from avr_mission.config import Config
from avr_mission.config_dji import preset
from avr_mission.errors import MissionValidationError
from avr_mission.export.items import BuiltMission, PhotoPose
from avr_mission.fileio import atomic_write_bytes
from avr_mission.geo import LocalFrame

KML_NS = "http://www.opengis.net/kml/2.2"
WPML_NS = "http://www.dji.com/wpmz/1.0.2"
TEMPLATE_PATH = "wpmz/template.kml"
WAYLINES_PATH = "wpmz/waylines.wpml"
"""Overview: the archive's layout, names fixed ("must match", or the file is not read)."""
MAX_WAYPOINTS = 65536
"""Template.kml / Waylines.wpml, Waypoint Info: ``wpml:index`` is in [0, 65535]."""
MAX_ACTION_GROUPS = 65536
"""Common Elements, ``<wpml:actionGroup>``: ``wpml:actionGroupId`` in [0, 65535], unique in a
KMZ (one group per photo)."""
HEADING_RANGE_DEG = (-180.0, 180.0)
"""Common Elements, rotateYaw: ``wpml:aircraftHeading`` in [-180, 180], 0 = north, 90 = east."""
TURN_MODE = "toPointAndStopWithDiscontinuityCurvature"
"""Common Elements, ``<wpml:waypointTurnParam>``: fly straight, stop at the point."""
PITCH_TOLERANCE_DEG = 1e-6
XML_DECLARATION = '<?xml version="1.0" encoding="UTF-8"?>\n'
"""As in the reference's sample files."""
ZIP_DATE = (1980, 1, 1, 0, 0, 0)
"""Fixed member dates, so the same mission gives the same bytes."""

ET.register_namespace("wpml", WPML_NS)


@dataclass(frozen=True)
class _Point:
    """One wayline waypoint: position, heights, and the photo taken there (if any)."""

    latitude_deg: float
    longitude_deg: float
    height_m: float
    """Height in the template's ``heightMode``: above home (relative) or AMSL (EGM96)."""
    ellipsoid_height_m: float
    """WGS84 ellipsoidal height."""
    photo: PhotoPose | None
    heading_in_deg: float
    """The aircraft's heading as it arrives, degrees clockwise from north (chooses the
    direction of the turn to the photo's heading)."""


def _k(tag: str) -> str:
    return f"{{{KML_NS}}}{tag}"


def _w(tag: str) -> str:
    return f"{{{WPML_NS}}}{tag}"


def _num(v: float, digits: int) -> str:
    text = f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def _sub(parent: ET.Element, tag: str, text: str | float | int | None = None) -> ET.Element:
    el = ET.SubElement(parent, _w(tag))
    if text is not None:
        el.text = text if isinstance(text, str) else _num(float(text), 6)
    return el


def heading_wpml_deg(yaw_deg: float) -> float:
    """A heading clockwise from north, as ``wpml:aircraftHeading`` takes it: [-180, 180)."""
    return (yaw_deg + 180.0) % 360.0 - 180.0


def _bearing_deg(a: _Point, b: _Point) -> float | None:
    """Bearing from ``a`` to ``b`` (clockwise from north), None when they are < 1 mm apart."""
    lat = math.radians(0.5 * (a.latitude_deg + b.latitude_deg))
    dn = math.radians(b.latitude_deg - a.latitude_deg) * 6378137.0
    de = math.radians(b.longitude_deg - a.longitude_deg) * 6378137.0 * math.cos(lat)
    if math.hypot(de, dn) < 1e-3:
        return None
    return math.degrees(math.atan2(de, dn)) % 360.0


@dataclass(frozen=True)
class _Wayline:
    """The wayline of one mission and its height reference."""

    points: list[_Point]
    relative: bool
    """Heights above home (``relativeToStartPoint``), else AMSL (EGM96) / WGS84."""
    home_ellipsoid_height_m: float
    """WGS84 ellipsoidal height of home (the take-off point on the ground)."""
    home_lat_lon_deg: tuple[float, float]


def wayline(mission: BuiltMission, frame: LocalFrame) -> _Wayline:
    """The wayline: the path's points as the ``.plan`` writes them (take-off point, then each
    NAV_WAYPOINT, the last of which is the take-off point again), with heights and the photo
    at each."""
    relative = mission.alt_reference == "relative"
    n_sep = frame.origin.geoid_separation_m
    h_home = mission.home_lat_lon_amsl[2] + n_sep
    photo_at = {p.item_index - 1: p for p in mission.photos}  # the settle waypoint's item
    raw: list[tuple[float, float, float, PhotoPose | None]] = []
    for idx in mission.path_item_index:
        lat, lon, alt = mission.items[idx].params[4:7]
        raw.append((lat, lon, alt, photo_at.get(idx)))
    if raw[-1][:3] != raw[0][:3]:
        raw.append((*raw[0][:3], None))  # back above home before goHome
    out: list[_Point] = []
    heading = math.nan
    for lat, lon, alt, photo in raw:
        ell = alt + (h_home if relative else n_sep)
        p = _Point(lat, lon, alt, ell, photo, heading)
        if out:
            course = _bearing_deg(out[-1], p)
            if out[-1].photo is None and course is not None:
                heading = course  # followWayline: the nose along the leg
                p = _Point(lat, lon, alt, ell, photo, heading)
        out.append(p)
        if photo is not None:
            heading = photo.yaw_deg  # fixed: held after the photo's rotateYaw
    home = mission.home_lat_lon_amsl
    return _Wayline(out, relative, h_home, (home[0], home[1]))


def check_limits(mission: BuiltMission, cfg: Config, name: str) -> None:
    """DJI WPML's limits on one mission, before anything is written.

    Raises
    ------
    MissionValidationError
        One line naming the file, the photo and the limit: too many waypoints or photos for
        ``wpml:index`` / ``wpml:actionGroupId``, a gimbal pitch outside the preset's range, or
        a heading that is not a number.
    """
    spec = preset(cfg.dji)
    n_wp = len(mission.path_item_index) + 1
    if n_wp > MAX_WAYPOINTS or len(mission.photos) > MAX_ACTION_GROUPS:
        raise MissionValidationError(
            f"{name}: {n_wp} waypoints and {len(mission.photos)} photos, more than DJI WPML's "
            f"{MAX_WAYPOINTS} (wpml:index / wpml:actionGroupId in [0, 65535]); lower "
            "mission.flight_time_budget_s so the tour is split into shorter missions"
        )
    lo, hi = spec.pitch_range_deg
    for k, ph in enumerate(mission.photos):
        pitch = ph.gimbal_pitch_deg
        if not lo - PITCH_TOLERANCE_DEG <= pitch <= hi + PITCH_TOLERANCE_DEG:
            fix = (
                f"gimbal.pitch_max_deg <= {hi:g}"
                if pitch > hi
                else f"gimbal.pitch_min_deg >= {lo:g}"
            )
            raise MissionValidationError(
                f"{name}: photo {k} (view {ph.view_id}) needs gimbal pitch {pitch:.1f} deg, "
                f"outside the {spec.label}'s [{lo:g}, {hi:g}] deg (DJI WPML "
                f"gimbalPitchRotateAngle, dji.preset = {cfg.dji.preset!r}); set {fix} (the "
                "planner then drops such views), choose another dji.preset, or set "
                'dji.preset = "none" to write no KMZ'
            )
        if not math.isfinite(ph.yaw_deg):
            raise MissionValidationError(
                f"{name}: photo {k} (view {ph.view_id}) has no heading ({ph.yaw_deg}); "
                "DJI WPML rotateYaw needs wpml:aircraftHeading in [-180, 180]; re-plan"
            )


def _speed_m_s(cfg: Config) -> float:
    return cfg.dji.speed_m_s if cfg.dji.speed_m_s is not None else cfg.planning.cruise_speed_m_s


def _mission_config(doc: ET.Element, cfg: Config, line: _Wayline, template: bool) -> None:
    """``<wpml:missionConfig>`` (Template.kml / Waylines.wpml, Mission information)."""
    dji = cfg.dji
    spec = preset(dji)
    mc = _sub(doc, "missionConfig")
    _sub(mc, "flyToWaylineMode", dji.fly_to_wayline_mode)
    _sub(mc, "finishAction", dji.finish_action)
    _sub(mc, "exitOnRCLost", dji.exit_on_rc_lost)
    _sub(mc, "executeRCLostAction", dji.rc_lost_action)
    security = dji.takeoff_security_height_m
    if security is None:
        security = cfg.mission.takeoff_altitude_m
    _sub(mc, "takeOffSecurityHeight", security)
    if template and spec.takeoff_ref_point:
        # Template.kml: "latitude,longitude,height" with the ellipsoid height of home (for
        # planning only: the aircraft flies from where it takes off)
        lat, lon = line.home_lat_lon_deg
        ref = f"{_num(lat, 10)},{_num(lon, 10)},{_num(line.home_ellipsoid_height_m, 4)}"
        _sub(mc, "takeOffRefPoint", ref)
    transit = dji.transitional_speed_m_s
    _sub(mc, "globalTransitionalSpeed", transit if transit is not None else _speed_m_s(cfg))
    if not template:
        # Waylines.wpml: wpml:globalRTHHeight, the height a return to home climbs to first
        rth = dji.rth_height_m
        if rth is None:
            rth = max(p.ellipsoid_height_m for p in line.points) - line.home_ellipsoid_height_m
        _sub(mc, "globalRTHHeight", math.ceil(rth * 10.0 - 1e-9) / 10.0)
    drone = _sub(mc, "droneInfo")  # Common Elements, <wpml:droneInfo>
    _sub(drone, "droneEnumValue", str(spec.drone_enum_value))
    _sub(drone, "droneSubEnumValue", str(spec.drone_sub_enum_value))
    payload = _sub(mc, "payloadInfo")  # Common Elements, <wpml:payloadInfo>
    _sub(payload, "payloadEnumValue", str(spec.payload_enum_value))
    _sub(payload, "payloadPositionIndex", str(dji.payload_position_index))


def _action(group: ET.Element, action_id: int, func: str) -> ET.Element:
    a = _sub(group, "action")
    _sub(a, "actionId", str(action_id))
    _sub(a, "actionActuatorFunc", func)
    return _sub(a, "actionActuatorFuncParam")


def _photo_group(
    parent: ET.Element,
    group_id: int,
    index: int,
    ph: PhotoPose,
    heading_in_deg: float,
    pitch_prev: float,
    cfg: Config,
) -> None:
    """The photo's action group (Common Elements, ``<wpml:actionGroup>`` and the
    ``<wpml:actionActuatorFuncParam>`` of rotateYaw, gimbalRotate, hover and takePhoto)."""
    dji = cfg.dji
    pos = str(dji.payload_position_index)
    g = _sub(parent, "actionGroup")
    _sub(g, "actionGroupId", str(group_id))
    _sub(g, "actionGroupStartIndex", str(index))
    _sub(g, "actionGroupEndIndex", str(index))
    _sub(g, "actionGroupMode", "sequence")
    trig = _sub(g, "actionTrigger")
    _sub(trig, "actionTriggerType", "reachPoint")
    target = heading_wpml_deg(ph.yaw_deg)
    turn = (ph.yaw_deg - heading_in_deg) % 360.0 if math.isfinite(heading_in_deg) else 0.0
    yaw = _action(g, 0, "rotateYaw")
    _sub(yaw, "aircraftHeading", target)
    _sub(yaw, "aircraftPathMode", "clockwise" if turn <= 180.0 else "counterClockwise")
    rotate_s = max(
        0.1,
        math.ceil(abs(ph.gimbal_pitch_deg - pitch_prev) / cfg.gimbal.slew_rate_deg_s * 10.0 - 1e-9)
        / 10.0,
    )
    gim = _action(g, 1, "gimbalRotate")
    _sub(gim, "gimbalHeadingYawBase", "north")
    _sub(gim, "gimbalRotateMode", "absoluteAngle")
    _sub(gim, "gimbalPitchRotateEnable", "1")
    _sub(gim, "gimbalPitchRotateAngle", ph.gimbal_pitch_deg)
    _sub(gim, "gimbalRollRotateEnable", "0")
    _sub(gim, "gimbalRollRotateAngle", "0")
    _sub(gim, "gimbalYawRotateEnable", "0")  # the gimbal's yaw follows the aircraft
    _sub(gim, "gimbalYawRotateAngle", "0")
    _sub(gim, "gimbalRotateTimeEnable", "1")
    _sub(gim, "gimbalRotateTime", rotate_s)
    _sub(gim, "payloadPositionIndex", pos)
    hover = _action(g, 2, "hover")
    _sub(hover, "hoverTime", dji.settle_s)
    photo = _action(g, 3, "takePhoto")
    _sub(photo, "payloadPositionIndex", pos)
    _sub(photo, "fileSuffix", f"view{ph.view_id}")
    _sub(photo, "payloadLensIndex", ",".join(s.strip() for s in dji.lens.split(",")))
    _sub(photo, "useGlobalPayloadLensIndex", "0")


def _heading_param(parent: ET.Element, p: _Point) -> None:
    """Common Elements, ``<wpml:waypointHeadingParam>``."""
    hp = _sub(parent, "waypointHeadingParam")
    _sub(hp, "waypointHeadingMode", "fixed" if p.photo is not None else "followWayline")
    _sub(hp, "waypointHeadingPathMode", "followBadArc")


def _placemarks(folder: ET.Element, line: _Wayline, cfg: Config, template: bool) -> None:
    pitch_prev = 0.0
    group_id = 0
    speed = _speed_m_s(cfg)
    for index, p in enumerate(line.points):
        pm = ET.SubElement(folder, _k("Placemark"))
        pt = ET.SubElement(pm, _k("Point"))
        ET.SubElement(
            pt, _k("coordinates")
        ).text = f"{_num(p.longitude_deg, 10)},{_num(p.latitude_deg, 10)}"
        _sub(pm, "index", str(index))
        if template:  # Template.kml, Waypoint Info
            _sub(pm, "useGlobalHeight", "0")
            _sub(pm, "ellipsoidHeight", _num(p.ellipsoid_height_m, 4))
            _sub(pm, "height", _num(p.height_m, 4))
            _sub(pm, "useGlobalSpeed", "1")
            _sub(pm, "useGlobalHeadingParam", "0")
            _heading_param(pm, p)
            _sub(pm, "useGlobalTurnParam", "1")
        else:  # Waylines.wpml, Waypoint Info
            # relativeToStartPoint: above home; WGS84: the ellipsoidal height
            h = p.height_m if line.relative else p.ellipsoid_height_m
            _sub(pm, "executeHeight", _num(h, 4))
            _sub(pm, "waypointSpeed", speed)
            _heading_param(pm, p)
            turn = _sub(pm, "waypointTurnParam")
            _sub(turn, "waypointTurnMode", TURN_MODE)
        if p.photo is not None:
            _photo_group(pm, group_id, index, p.photo, p.heading_in_deg, pitch_prev, cfg)
            group_id += 1
            pitch_prev = p.photo.gimbal_pitch_deg


def _document(cfg: Config, line: _Wayline, template: bool) -> bytes:
    root = ET.Element(_k("kml"))
    doc = ET.SubElement(root, _k("Document"))
    if template:
        _sub(doc, "author", "avr-mission")  # Template.kml, Create information
    _mission_config(doc, cfg, line, template)
    folder = ET.SubElement(doc, _k("Folder"))
    if template:
        # Template.kml, Template common elements and Waypoint Flight Template Element
        _sub(folder, "templateType", "waypoint")
        _sub(folder, "templateId", "0")
        sys_param = _sub(folder, "waylineCoordinateSysParam")
        _sub(sys_param, "coordinateMode", "WGS84")
        _sub(sys_param, "heightMode", "relativeToStartPoint" if line.relative else "EGM96")
        _sub(sys_param, "positioningType", "GPS")
        _sub(folder, "autoFlightSpeed", _speed_m_s(cfg))
        _sub(folder, "globalWaypointTurnMode", TURN_MODE)
        _sub(folder, "gimbalPitchMode", "manual")  # held between waypoints; set per photo
        _sub(folder, "globalHeight", _num(line.points[0].height_m, 4))
        heading = _sub(folder, "globalWaypointHeadingParam")
        _sub(heading, "waypointHeadingMode", "followWayline")
        _sub(heading, "waypointHeadingPathMode", "followBadArc")
        payload = _sub(folder, "payloadParam")  # Template.kml, <wpml:payloadParam>
        _sub(payload, "payloadPositionIndex", str(cfg.dji.payload_position_index))
        _sub(payload, "imageFormat", ",".join(s.strip() for s in cfg.dji.lens.split(",")))
    else:
        # Waylines.wpml, Waylines Information
        _sub(folder, "templateId", "0")
        _sub(folder, "executeHeightMode", "relativeToStartPoint" if line.relative else "WGS84")
        _sub(folder, "waylineId", "0")
        _sub(folder, "autoFlightSpeed", _speed_m_s(cfg))
    _placemarks(folder, line, cfg, template)
    ET.indent(root)
    text = ET.tostring(root, encoding="unicode", default_namespace=KML_NS)
    return (XML_DECLARATION + text + "\n").encode("utf-8")


def kmz_bytes(mission: BuiltMission, cfg: Config, frame: LocalFrame, name: str) -> bytes:
    """The KMZ of one mission (limits checked first, see :func:`check_limits`)."""
    check_limits(mission, cfg, f"{name}.kmz")
    line = wayline(mission, frame)
    buf = BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for arc, template in ((TEMPLATE_PATH, True), (WAYLINES_PATH, False)):
            info = zipfile.ZipInfo(arc, date_time=ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, _document(cfg, line, template))
    return buf.getvalue()


def write_kmz(path: str | Path, data: bytes) -> Path:
    """Write a KMZ (from :func:`kmz_bytes`) atomically."""
    return atomic_write_bytes(path, data)
