"""QGroundControl ``.plan`` files (JSON, version 1, mission version 2, SimpleItems only).

Besides QGC's own keys the file holds a top-level ``"avrMission"`` block (QGC and MAVSDK's
``mission_raw.import_qgroundcontrol_mission`` ignore unknown top-level keys)::

    {"version": 1, "photoViewIds": [...], "planSha256": "...", "missionIndex": i,
     "missionCount": n, "estimatedFlightTime_s": t, "altitudeReference": "relative",
     "droppedViews": [...], "distanceBand": {"d_m": d, "eps_d_m": eps}}

``distanceBand`` (a plan with a quality model's band, not a survey): the d +- eps_d the views
were planned in (after ``planning.fit_distance_to_budget``), so ``next`` judges the photos in
the band they were taken for.

The k-th IMAGE_START_CAPTURE photographs view ``photoViewIds[k]``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from avr_mission.errors import MissionFormatError
from avr_mission.export.items import (
    AMSL_FRAMES,
    MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    MAV_CMD_IMAGE_START_CAPTURE,
    MAV_CMD_NAV_WAYPOINT,
    AltReference,
    BuiltMission,
    MissionItem,
    PhotoPose,
)
from avr_mission.fileio import atomic_write_text

__all__ = ["PhotoPose", "QgcMission", "photo_poses", "plan_to_dict", "read_plan", "write_plan"]

FIRMWARE_PX4 = 12
VEHICLE_QUADROTOR = 2
AVR_KEY = "avrMission"
AVR_VERSION = 1


@dataclass
class QgcMission:
    """A ``.plan`` read back: its items, photos, home, geofence and our metadata."""

    path: Path
    items: list[MissionItem]
    photos: list[PhotoPose]
    home_lat_lon_amsl: tuple[float, float, float]
    """plannedHomePosition: latitude_deg, longitude_deg, height AMSL in metres."""
    geofence_lat_lon_deg: list[list[tuple[float, float]]] = field(default_factory=list)
    """Inclusion polygons, each a list of (latitude_deg, longitude_deg)."""
    meta: dict[str, Any] = field(default_factory=dict)
    """The ``avrMission`` block (empty when the file was written by another tool)."""
    cruise_speed_m_s: float = math.nan

    @property
    def photo_view_ids(self) -> list[int | None]:
        return [p.view_id for p in self.photos]


def _json_float(v: float) -> float | None:
    return None if math.isnan(v) else float(v)


def plan_to_dict(
    mission: BuiltMission,
    *,
    cruise_speed_m_s: float,
    geofence_lat_lon_deg: list[tuple[float, float]] | None,
    plan_sha256: str,
    band: dict[str, float] | None = None,
) -> dict[str, Any]:
    """The ``.plan`` JSON document of a mission (``band``: ``avrMission.distanceBand``)."""
    relative = mission.alt_reference == "relative"
    items = []
    for i, it in enumerate(mission.items):
        d: dict[str, Any] = {
            "autoContinue": it.autocontinue,
            "command": it.command,
            "doJumpId": i + 1,
            "frame": it.frame,
            "params": [_json_float(p) for p in it.params],
            "type": "SimpleItem",
        }
        if it.is_position:
            d["AMSLAltAboveTerrain"] = None
            d["Altitude"] = it.params[6]
            d["AltitudeMode"] = 1 if relative else 2
        items.append(d)
    fence = []
    if geofence_lat_lon_deg:
        fence.append(
            {
                "inclusion": True,
                "version": 1,
                "polygon": [[float(lat), float(lon)] for lat, lon in geofence_lat_lon_deg],
            }
        )
    doc: dict[str, Any] = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "avr-mission",
        "mission": {
            "version": 2,
            "firmwareType": FIRMWARE_PX4,
            "vehicleType": VEHICLE_QUADROTOR,
            "cruiseSpeed": cruise_speed_m_s,
            "hoverSpeed": cruise_speed_m_s,
            "globalPlanAltitudeMode": 1 if relative else 2,
            "plannedHomePosition": list(mission.home_lat_lon_amsl),
            "items": items,
        },
        "geoFence": {"version": 2, "circles": [], "polygons": fence},
        "rallyPoints": {"version": 2, "points": []},
        AVR_KEY: {
            "version": AVR_VERSION,
            "photoViewIds": list(mission.photo_view_ids),
            "planSha256": plan_sha256,
            "missionIndex": mission.index,
            "missionCount": mission.count,
            "estimatedFlightTime_s": round(mission.estimated_flight_time_s, 1),
            "altitudeReference": mission.alt_reference,
            "droppedViews": mission.dropped_views,
        },
    }
    if band is not None:
        doc[AVR_KEY]["distanceBand"] = dict(band)
    return doc


def write_plan(
    path: str | Path,
    mission: BuiltMission,
    *,
    cruise_speed_m_s: float,
    geofence_lat_lon_deg: list[tuple[float, float]] | None,
    plan_sha256: str,
    band: dict[str, float] | None = None,
) -> Path:
    """Write a ``.plan`` file atomically."""
    doc = plan_to_dict(
        mission,
        cruise_speed_m_s=cruise_speed_m_s,
        geofence_lat_lon_deg=geofence_lat_lon_deg,
        band=band,
        plan_sha256=plan_sha256,
    )
    return atomic_write_text(path, json.dumps(doc, indent=2, allow_nan=False) + "\n")


def _num(v: Any, where: str) -> float:
    if v is None:
        return math.nan
    if isinstance(v, bool) or not isinstance(v, int | float):
        raise MissionFormatError(f"{where}: expected a number or null, got {v!r}")
    return float(v)


def _int(v: Any, where: str) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise MissionFormatError(f"{where}: expected an integer, got {v!r}")
    return v


def photo_poses(items: list[MissionItem], view_ids: list[Any] | None) -> list[PhotoPose]:
    """Photo poses of a mission: each IMAGE_START_CAPTURE with the NAV_WAYPOINT and the
    gimbal pitch/yaw command in force when it fires."""
    photos: list[PhotoPose] = []
    wp: MissionItem | None = None
    pitch, gyaw = math.nan, math.nan
    for i, it in enumerate(items):
        if it.command == MAV_CMD_NAV_WAYPOINT:
            wp = it
        elif it.command == MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            pitch, gyaw = it.params[0], it.params[1]
        elif it.command == MAV_CMD_IMAGE_START_CAPTURE and wp is not None:
            k = len(photos)
            vid = view_ids[k] if view_ids is not None and k < len(view_ids) else None
            ref: AltReference = "amsl" if wp.frame in AMSL_FRAMES else "relative"
            photos.append(
                PhotoPose(
                    wp.params[4],
                    wp.params[5],
                    wp.params[6],
                    ref,
                    wp.params[3],
                    pitch,
                    gyaw,
                    int(vid) if vid is not None else None,
                    i,
                )
            )
    return photos


def read_plan(path: str | Path) -> QgcMission:
    """Read a QGroundControl ``.plan`` (ours or another tool's SimpleItem mission).

    Raises
    ------
    MissionFormatError
        Naming the file and the item when the file is missing, not JSON, or malformed.
    """
    p = Path(path)
    return parse_plan(p, read_plan_bytes(p))


def read_plan_bytes(p: Path) -> bytes:
    """The bytes of a ``.plan``; :class:`MissionFormatError` when it cannot be read."""
    try:
        return p.read_bytes()
    except FileNotFoundError:
        raise MissionFormatError(f"{p}: mission file not found; pass an existing .plan") from None
    except OSError as exc:
        raise MissionFormatError(f"{p}: cannot read mission ({exc.strerror})") from None


def parse_plan(p: Path, data: bytes) -> QgcMission:
    """:func:`read_plan` on the bytes of ``p`` (already read)."""
    try:
        doc = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise MissionFormatError(f"{p}: not a JSON .plan file ({exc})") from None
    if not isinstance(doc, dict) or doc.get("fileType") != "Plan" or doc.get("version") != 1:
        raise MissionFormatError(
            f"{p}: not a QGroundControl .plan (fileType 'Plan', version 1 expected)"
        )
    mission = doc.get("mission")
    if not isinstance(mission, dict) or mission.get("version") != 2:
        raise MissionFormatError(f"{p}: 'mission' (version 2) missing")
    raw_items = mission.get("items")
    if not isinstance(raw_items, list):
        raise MissionFormatError(f"{p}: mission.items is not a list")
    items: list[MissionItem] = []
    for i, d in enumerate(raw_items):
        where = f"{p}: mission.items[{i}]"
        if not isinstance(d, dict) or d.get("type") != "SimpleItem":
            kind = d.get("type") if isinstance(d, dict) else type(d).__name__
            raise MissionFormatError(
                f"{where}: item type {kind!r} is not supported; only SimpleItems "
                "(export with avr-mission export)"
            )
        params = d.get("params")
        if not isinstance(params, list) or len(params) != 7:
            raise MissionFormatError(f"{where}: 'params' must be a list of 7 numbers")
        vals = tuple(_num(v, f"{where} params[{k}]") for k, v in enumerate(params))
        items.append(
            MissionItem(
                _int(d.get("command"), f"{where} command"),
                _int(d.get("frame"), f"{where} frame"),
                (vals[0], vals[1], vals[2], vals[3], vals[4], vals[5], vals[6]),
                bool(d.get("autoContinue", True)),
            )
        )
    home_raw = mission.get("plannedHomePosition")
    if not isinstance(home_raw, list) or len(home_raw) != 3:
        raise MissionFormatError(f"{p}: mission.plannedHomePosition must be [lat, lon, alt]")
    home = tuple(_num(v, f"{p}: plannedHomePosition") for v in home_raw)
    meta_raw = doc.get(AVR_KEY)
    meta: dict[str, Any] = meta_raw if isinstance(meta_raw, dict) else {}
    ids = meta.get("photoViewIds") if isinstance(meta.get("photoViewIds"), list) else None
    fences: list[list[tuple[float, float]]] = []
    fence_doc = doc.get("geoFence") or {}
    for poly in fence_doc.get("polygons", []) if isinstance(fence_doc, dict) else []:
        if isinstance(poly, dict) and poly.get("inclusion", True):
            fences.append([(float(a), float(b)) for a, b in poly.get("polygon", [])])
    photos = photo_poses(items, ids)
    if ids is not None and len(ids) != len(photos):
        raise MissionFormatError(
            f"{p}: avrMission.photoViewIds lists {len(ids)} views but "
            f"the mission takes {len(photos)} photos; re-export it"
        )
    return QgcMission(
        path=p,
        items=items,
        photos=photos,
        home_lat_lon_amsl=(home[0], home[1], home[2]),
        geofence_lat_lon_deg=fences,
        meta=dict(meta),
        cruise_speed_m_s=_num(mission.get("cruiseSpeed"), f"{p}: cruiseSpeed"),
    )
