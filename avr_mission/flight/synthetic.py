"""Synthetic photo missions in the exporter's item layout, for the executor's tests and benchmark.

:func:`write_grid_mission` lays ``n_views`` views on a serpentine grid around home (each with
its gimbal item, waypoint and capture, optional transit points between them) and writes a
QGroundControl ``.plan`` exactly as ``docs/ARCHITECTURE.md`` describes, so the executor can be
exercised on any number of views without the planner.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from avr_mission.fileio import atomic_write_text
from avr_mission.flight.items import (
    DO_CHANGE_SPEED,
    DO_GIMBAL_MANAGER_CONFIGURE,
    DO_GIMBAL_MANAGER_PITCHYAW,
    FRAME_MISSION,
    IMAGE_START_CAPTURE,
    NAV_DELAY,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    RawItem,
)
from avr_mission.geo import LocalFrame, Origin

NAN = math.nan


def grid_views_enu(n_views: int, spacing_m: float, alt_m: float) -> np.ndarray:
    """(n, 3) float, ENU metres: a serpentine grid of view positions north-east of home."""
    cols = max(1, math.ceil(math.sqrt(n_views)))
    out = []
    for k in range(n_views):
        row, col = divmod(k, cols)
        if row % 2:
            col = cols - 1 - col
        out.append((spacing_m * (col + 1), spacing_m * (row + 1), alt_m + 2.0 * (k % 3)))
    return np.asarray(out, dtype=np.float64)


def grid_mission_items(
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_amsl_m: float,
    n_views: int,
    spacing_m: float = 10.0,
    alt_m: float = 10.0,
    speed_m_s: float = 5.0,
    hold_s: float = 1.0,
    transits: bool = False,
    rtl_delay_s: float = 1.0,
    settle_s: float = 0.0,
) -> list[RawItem]:
    """The items of a grid mission (relative altitudes), in the architecture's layout.

    ``settle_s`` > 0 adds a NAV_DELAY after every capture (not in the architecture's layout):
    PX4 fires the trigger about 0.2 s after the capture item, by which time the vehicle is
    already turning and the gimbal slewing towards the next view.
    """
    views = grid_views_enu(n_views, spacing_m, alt_m)
    yaws = [(90.0 * k) % 360.0 for k in range(n_views)]
    return views_mission_items(
        home_lat_deg,
        home_lon_deg,
        home_alt_amsl_m,
        views,
        yaws,
        alt_m=alt_m,
        speed_m_s=speed_m_s,
        hold_s=hold_s,
        transits=transits,
        rtl_delay_s=rtl_delay_s,
        settle_s=settle_s,
    )


def views_mission_items(
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_amsl_m: float,
    views_enu_m: np.ndarray,
    yaws_deg: list[float],
    alt_m: float = 10.0,
    speed_m_s: float = 5.0,
    hold_s: float = 1.0,
    transits: bool = False,
    rtl_delay_s: float = 1.0,
    settle_s: float = 0.0,
    transit_fractions: list[float] | None = None,
    arrive: bool = False,
) -> list[RawItem]:
    """The items of a mission of the given views ((n, 3) ENU metres, the height above home)
    with the given headings, in the layout of :func:`grid_mission_items`; the transit point
    before view k lies ``transit_fractions[k]`` of the way from the view before (default
    half way). ``arrive``: each view's waypoint follows an arrive waypoint (the same place and
    heading, no hold), as the exporter writes them (docs/ARCHITECTURE.md: arrive, then
    settle)."""
    frame = LocalFrame(Origin(home_lat_deg, home_lon_deg, home_alt_amsl_m))
    views = np.asarray(views_enu_m, dtype=np.float64).reshape(-1, 3)
    n_views = len(views)
    geo = frame.enu_to_geodetic(views)
    items: list[tuple[int, int, tuple[float, ...]]] = [
        (NAV_TAKEOFF, 3, (0, 0, 0, NAN, home_lat_deg, home_lon_deg, alt_m)),
        (DO_CHANGE_SPEED, FRAME_MISSION, (1, speed_m_s, -1, 0, 0, 0, 0)),
        (DO_GIMBAL_MANAGER_CONFIGURE, FRAME_MISSION, (-2, -2, -1, -1, 0, 0, 0)),
    ]
    prev = np.array([0.0, 0.0, alt_m])
    for k, (p, g) in enumerate(zip(views, geo, strict=True)):
        if transits and k > 0:
            frac = 0.5 if transit_fractions is None else float(transit_fractions[k])
            mid = prev + frac * (p - prev)
            mg = frame.enu_to_geodetic(mid)[0]
            items.append((NAV_WAYPOINT, 3, (0, 1.0, 0, NAN, mg[0], mg[1], float(mid[2]))))
        yaw_deg = float(yaws_deg[k])
        pitch_deg = -90.0 + 15.0 * (k % 5)
        items.append(
            (DO_GIMBAL_MANAGER_PITCHYAW, FRAME_MISSION, (pitch_deg, 0.0, NAN, NAN, 12, 0, 0))
        )
        if arrive:
            items.append((NAV_WAYPOINT, 3, (0, 0.5, 0, yaw_deg, g[0], g[1], float(p[2]))))
        items.append((NAV_WAYPOINT, 3, (hold_s, 0.5, 0, yaw_deg, g[0], g[1], float(p[2]))))
        items.append((IMAGE_START_CAPTURE, FRAME_MISSION, (0, 0, 1, 0, 0, 0, NAN)))
        if settle_s > 0 and k < n_views - 1:
            items.append((NAV_DELAY, FRAME_MISSION, (settle_s, -1, -1, -1, 0, 0, 0)))
        prev = p
    items.append((NAV_DELAY, FRAME_MISSION, (rtl_delay_s, -1, -1, -1, 0, 0, 0)))
    items.append((DO_GIMBAL_MANAGER_CONFIGURE, FRAME_MISSION, (-3, -3, -1, -1, 0, 0, 0)))
    items.append((NAV_RETURN_TO_LAUNCH, FRAME_MISSION, (0, 0, 0, 0, 0, 0, 0)))
    return [
        RawItem(seq=i, frame=f, command=c, params=tuple(float(v) for v in prm))  # type: ignore[arg-type]
        for i, (c, f, prm) in enumerate(items)
    ]


def write_grid_mission(
    path: str | Path,
    home_lat_deg: float = 47.3977419,
    home_lon_deg: float = 8.5455938,
    home_alt_amsl_m: float = 488.0,
    n_views: int = 6,
    **kwargs: float | bool,
) -> Path:
    """Write a grid mission as a QGroundControl ``.plan`` (see :func:`grid_mission_items`)."""
    items = grid_mission_items(home_lat_deg, home_lon_deg, home_alt_amsl_m, n_views, **kwargs)  # type: ignore[arg-type]
    return write_items_plan(path, items, home_lat_deg, home_lon_deg, home_alt_amsl_m, **kwargs)


def write_items_plan(
    path: str | Path,
    items: list[RawItem],
    home_lat_deg: float,
    home_lon_deg: float,
    home_alt_amsl_m: float,
    **kwargs: float | bool,
) -> Path:
    """Write the items of :func:`grid_mission_items` or :func:`views_mission_items` as a
    QGroundControl ``.plan`` (view ids 100, 101, ...)."""
    n_views = sum(1 for it in items if it.command == IMAGE_START_CAPTURE)
    plan = {
        "fileType": "Plan",
        "version": 1,
        "groundStation": "avr-mission",
        "mission": {
            "version": 2,
            "firmwareType": 12,
            "vehicleType": 2,
            "cruiseSpeed": float(kwargs.get("speed_m_s", 5.0)),
            "hoverSpeed": float(kwargs.get("speed_m_s", 5.0)),
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [home_lat_deg, home_lon_deg, home_alt_amsl_m],
            "items": [it.to_qgc(i + 1) for i, it in enumerate(items)],
        },
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "avrMission": {
            "photoViewIds": [100 + k for k in range(n_views)],
            "origin": Origin(home_lat_deg, home_lon_deg, home_alt_amsl_m).to_json(),
        },
    }
    return atomic_write_text(path, json.dumps(plan, indent=2, allow_nan=False) + "\n")
