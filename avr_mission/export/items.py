"""Mission items: a plan's tour turned into the fixed item layout of ``docs/ARCHITECTURE.md``.

The tour between take-off and return to launch is a list of :class:`Stop` (a view, where a
photo is taken, or a transit point). :func:`tour_stops` derives them from a :class:`Plan`:
vehicle heading from each view's look direction (gimbal yaw 0 relative to the vehicle), gimbal
pitch from its pitch, and views the gimbal cannot point at are dropped with a reason.
:func:`build_mission` lays the items out and converts ENU to WGS84 through
:class:`~avr_mission.geo.LocalFrame`.

Altitudes: relative ones are ellipsoidal-height differences to home (what PX4 measures, so
the Earth's curvature is accounted for); AMSL ones are ellipsoidal height minus the geoid
separation N of the site.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import NDArray

from avr_mission.config import Config
from avr_mission.errors import MissionFormatError
from avr_mission.export.timing import flight_time_s, leg_times_s
from avr_mission.geo import LocalFrame
from avr_mission.model import Plan

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_NAV_DELAY = 93
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW = 1000
MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE = 1001
MAV_CMD_IMAGE_START_CAPTURE = 2000

FRAME_GLOBAL = 0
"""MAV_FRAME_GLOBAL: latitude, longitude, altitude AMSL."""
FRAME_MISSION = 2
"""MAV_FRAME_MISSION: a command without a position."""
FRAME_GLOBAL_RELATIVE_ALT = 3
"""MAV_FRAME_GLOBAL_RELATIVE_ALT: altitude relative to home."""
RELATIVE_FRAMES = frozenset({3, 6})
"""Frames whose altitude is relative to home (6 is the _INT variant PX4 returns)."""
AMSL_FRAMES = frozenset({0, 5})

GIMBAL_FLAGS_ROLL_PITCH_LOCK = 12
"""GIMBAL_MANAGER_FLAGS ROLL_LOCK | PITCH_LOCK: yaw follows the vehicle."""
POSITION_COMMANDS = frozenset({MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_TAKEOFF})

NADIR_HORIZONTAL_EPS = 1e-6
"""A look direction with a smaller horizontal component is straight down (heading free)."""
PITCH_LIMIT_TOLERANCE_DEG = 1e-6

AltReference = Literal["relative", "amsl"]


@dataclass(frozen=True)
class MissionItem:
    """One MAVLink mission item, as in a QGC ``SimpleItem`` or a WPL 110 line.

    ``params`` are the seven MISSION_ITEM parameters: param1..param4, then x = latitude_deg,
    y = longitude_deg, z = altitude_m for position commands (0 for the others). NaN means
    "not set" (QGC writes it as null).
    """

    command: int
    frame: int
    params: tuple[float, float, float, float, float, float, float]
    autocontinue: bool = True

    @property
    def is_position(self) -> bool:
        return self.command in POSITION_COMMANDS


@dataclass(frozen=True)
class PhotoPose:
    """Where and how one photo of a mission is taken (as flown from the mission file)."""

    latitude_deg: float
    longitude_deg: float
    alt_m: float
    alt_reference: AltReference
    """"relative" (metres above home) or "amsl"."""
    yaw_deg: float
    """Vehicle heading at the photo, degrees clockwise from north."""
    gimbal_pitch_deg: float
    """Gimbal pitch, degrees, negative = down."""
    gimbal_yaw_deg: float
    """Gimbal yaw relative to the vehicle nose, degrees."""
    view_id: int | None
    """Id of the plan's view, from the .plan's ``avrMission.photoViewIds`` (None if absent)."""
    item_index: int
    """Index of the photo's IMAGE_START_CAPTURE item in the mission."""


@dataclass(frozen=True)
class Stop:
    """One flown position between take-off and return to launch."""

    position_enu_m: tuple[float, float, float]
    view_id: int | None = None
    """The view photographed here, or None for a transit point."""
    yaw_deg: float = math.nan
    """Vehicle heading at a view, degrees clockwise from north; NaN at transit points."""
    pitch_deg: float = math.nan
    """Gimbal pitch at a view, degrees (negative = down); NaN at transit points."""


@dataclass
class BuiltMission:
    """A mission ready to be validated and written."""

    items: list[MissionItem]
    home_lat_lon_amsl: tuple[float, float, float]
    """Home: latitude_deg, longitude_deg, height AMSL in metres."""
    path_enu_m: NDArray[np.float64]
    """(n, 3) float, ENU metres: the take-off point, then every NAV_WAYPOINT in order."""
    path_item_index: list[int]
    """Item index of each ``path_enu_m`` row."""
    photo_view_ids: list[int]
    """View id of the k-th IMAGE_START_CAPTURE."""
    photos: list[PhotoPose]
    """The planned photo poses, as written."""
    estimated_flight_time_s: float
    alt_reference: AltReference
    index: int = 1
    """1-based number of this mission among ``count``."""
    count: int = 1
    dropped_views: list[dict[str, object]] = field(default_factory=list)


def home_air_enu(home_enu_m: Sequence[float], cfg: Config) -> tuple[float, float, float]:
    """The take-off point: home raised by ``mission.takeoff_altitude_m``."""
    return (
        float(home_enu_m[0]),
        float(home_enu_m[1]),
        float(home_enu_m[2]) + cfg.mission.takeoff_altitude_m,
    )


def _bearing_deg(a: Sequence[float], b: Sequence[float]) -> float | None:
    de, dn = b[0] - a[0], b[1] - a[1]
    if math.hypot(de, dn) < 1e-3:
        return None
    return math.degrees(math.atan2(de, dn)) % 360.0


def tour_stops(plan: Plan, cfg: Config) -> tuple[list[Stop], list[dict[str, object]]]:
    """The stops of ``plan``'s tour between take-off and the return home, and dropped views.

    The first and last waypoints (home) are replaced by the take-off point (see
    :func:`home_air_enu`); a home waypoint already in the air above that stays as a transit.
    A view whose pitch lies outside ``[gimbal.pitch_min_deg, gimbal.pitch_max_deg]`` cannot
    be taken by turning the vehicle (heading only changes yaw): it becomes a transit point of
    the same path and is reported as ``{"id", "position_enu_m", "reason"}``. A view looking
    straight down has no heading of its own: it takes the bearing of the leg flown into it
    (or out of it when that leg has no length).

    Returns
    -------
    stops : list of Stop
        In flight order; the trailing return to the take-off point is not included.
    dropped : list of dict
    """
    views = plan.view_by_id()
    gim = cfg.gimbal
    home_air = home_air_enu(plan.home_enu_m, cfg)
    wps = list(plan.waypoints)
    min_alt = cfg.planning.min_altitude_m
    for end in (0, -1):
        if not wps or wps[end].view_id is not None:
            continue
        w = wps[end]
        airborne = w.position_enu_m[2] - plan.home_enu_m[2] >= min_alt
        if not airborne or np.allclose(w.position_enu_m, home_air, atol=1e-3):
            wps.pop(end)
    positions = [w.position_enu_m for w in wps]
    stops: list[Stop] = []
    dropped: list[dict[str, object]] = []
    for i, w in enumerate(wps):
        if w.view_id is None:
            stops.append(Stop(w.position_enu_m))
            continue
        view = views.get(w.view_id)
        if view is None:
            raise MissionFormatError(
                f"plan waypoint {i}: view id {w.view_id} is not among "
                "the plan's views; re-run avr-mission plan"
            )
        pitch = view.pitch_deg
        reason = ""
        if pitch > gim.pitch_max_deg + PITCH_LIMIT_TOLERANCE_DEG:
            reason = (
                f"needs gimbal pitch {pitch:.1f} deg above gimbal.pitch_max_deg {gim.pitch_max_deg}"
            )
        elif pitch < gim.pitch_min_deg - PITCH_LIMIT_TOLERANCE_DEG:
            reason = (
                f"needs gimbal pitch {pitch:.1f} deg below gimbal.pitch_min_deg {gim.pitch_min_deg}"
            )
        if reason:
            dropped.append(
                {"id": view.id, "position_enu_m": list(w.position_enu_m), "reason": reason}
            )
            stops.append(Stop(w.position_enu_m))
            continue
        e, n, _ = view.look_enu
        if math.hypot(e, n) >= NADIR_HORIZONTAL_EPS:
            yaw = view.yaw_deg
        else:
            prev = positions[i - 1] if i > 0 else home_air
            nxt = positions[i + 1] if i + 1 < len(positions) else home_air
            yaw_in = _bearing_deg(prev, w.position_enu_m)
            yaw_out = _bearing_deg(w.position_enu_m, nxt)
            yaw = yaw_in if yaw_in is not None else yaw_out if yaw_out is not None else 0.0
        stops.append(Stop(w.position_enu_m, view.id, yaw, max(min(pitch, 90.0), -90.0)))
    return stops, dropped


def altitudes_m(
    frame: LocalFrame,
    enu_m: NDArray[np.float64],
    home_enu_m: Sequence[float],
    alt_reference: AltReference,
) -> tuple[NDArray[np.float64], tuple[float, float, float]]:
    """Latitude, longitude and mission altitude of ENU points, and home.

    Parameters
    ----------
    enu_m : (n, 3) float, ENU metres

    Returns
    -------
    lat_lon_alt : (n, 3) float
        latitude_deg, longitude_deg, altitude in metres relative to home or AMSL.
    home : (latitude_deg, longitude_deg, height_amsl_m)
    """
    g = frame.enu_to_geodetic(enu_m)
    h = frame.enu_to_geodetic(np.asarray(home_enu_m, dtype=np.float64))[0]
    n_sep = frame.origin.geoid_separation_m
    out = g.copy()
    out[:, 2] = g[:, 2] - h[2] if alt_reference == "relative" else g[:, 2] - n_sep
    return out, (float(h[0]), float(h[1]), float(h[2] - n_sep))


def photo_holds_s(
    path_enu_m: NDArray[np.float64], stops: Sequence[Stop], cfg: Config
) -> NDArray[np.float64]:
    """Hold time at every stop: ``mission.hold_s`` plus what the gimbal still needs.

    The pitch command goes out when the previous position is reached, so the gimbal slews
    during the leg; a view waits ``|delta pitch| / gimbal.slew_rate_deg_s`` minus that leg's
    flight time more. Transit points do not hold.

    Parameters
    ----------
    path_enu_m : (len(stops) + 1, 3) float, the take-off point then the stops.
    """
    legs = leg_times_s(path_enu_m, cfg, stop_yaws_deg(stops))
    holds = np.zeros(len(stops))
    pitch_prev = 0.0
    for i, s in enumerate(stops):
        if s.view_id is None:
            continue
        slew = abs(s.pitch_deg - pitch_prev) / cfg.gimbal.slew_rate_deg_s
        extra = max(0.0, slew - float(legs[i]))
        holds[i] = math.ceil((cfg.mission.hold_s + extra) * 10.0 - 1e-9) / 10.0
        pitch_prev = s.pitch_deg
    return holds


def stop_yaws_deg(stops: Sequence[Stop]) -> NDArray[np.float64]:
    """(len(stops) + 1,) float: NaN for the take-off point, then each stop's heading (NaN at
    transits), as :func:`~avr_mission.export.timing.leg_times_s` takes them."""
    return np.array([math.nan, *[s.yaw_deg for s in stops]], dtype=np.float64)


def path_times_s(
    holds_s: NDArray[np.float64], stops: Sequence[Stop], cfg: Config
) -> NDArray[np.float64]:
    """(len(stops) + 1,) float: the time spent at the take-off point (none) and at each stop,
    as :func:`~avr_mission.export.timing.flight_time_s` takes it: the stop's hold
    (``holds_s``, from :func:`photo_holds_s`), the capture delay after a photo and, after the
    last stop, the delay before return to launch."""
    out = np.concatenate([[0.0], holds_s + photo_mask(stops) * cfg.mission.capture_delay_s])
    out[-1] += cfg.mission.rtl_delay_s
    return out


def photo_mask(stops: Sequence[Stop]) -> NDArray[np.float64]:
    """(len(stops),) float, 1 at photo stops and 0 at transits (for per-photo time terms)."""
    return np.array([s.view_id is not None for s in stops], dtype=np.float64)


def capture_delay_item(delay_s: float) -> MissionItem:
    """NAV_DELAY after a photo item: PX4 triggers 4-52 ms (rarely 0.36 s) after
    IMAGE_START_CAPTURE but runs the DO items that follow at once, so the next view's gimbal
    command must wait."""
    return MissionItem(MAV_CMD_NAV_DELAY, FRAME_MISSION, (delay_s, -1.0, -1.0, -1.0, 0.0, 0.0, 0.0))


def build_mission(
    stops: Sequence[Stop],
    cfg: Config,
    frame: LocalFrame,
    home_enu_m: Sequence[float],
    alt_reference: AltReference | None = None,
) -> BuiltMission:
    """Lay out the items of one mission flying ``stops`` (which should end above home).

    Layout (docs/ARCHITECTURE.md): NAV_TAKEOFF, DO_CHANGE_SPEED, gimbal CONFIGURE (take
    control); per view DO_GIMBAL_MANAGER_PITCHYAW, NAV_WAYPOINT (arrive: no hold, heading),
    NAV_WAYPOINT (settle: same place, hold, heading), IMAGE_START_CAPTURE, NAV_DELAY (capture
    delay); per transit a NAV_WAYPOINT with NaN
    heading; then NAV_DELAY,
    gimbal CONFIGURE (release), NAV_RETURN_TO_LAUNCH.
    """
    ref: AltReference = alt_reference or cfg.site.altitude_reference
    nav_frame = FRAME_GLOBAL_RELATIVE_ALT if ref == "relative" else FRAME_GLOBAL
    mis, gim = cfg.mission, cfg.gimbal
    dev = float(gim.gimbal_device_id)
    nan = math.nan
    takeoff = home_air_enu(home_enu_m, cfg)
    path = np.array([takeoff, *[s.position_enu_m for s in stops]], dtype=np.float64)
    lla, home = altitudes_m(frame, path, home_enu_m, ref)
    holds = photo_holds_s(path, stops, cfg)

    items: list[MissionItem] = [
        MissionItem(
            MAV_CMD_NAV_TAKEOFF, nav_frame, (0.0, 0.0, 0.0, nan, lla[0, 0], lla[0, 1], lla[0, 2])
        ),
        MissionItem(
            MAV_CMD_DO_CHANGE_SPEED,
            FRAME_MISSION,
            (1.0, cfg.planning.cruise_speed_m_s, -1.0, 0.0, 0.0, 0.0, 0.0),
        ),
        MissionItem(
            MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            FRAME_MISSION,
            (-2.0, -2.0, -1.0, -1.0, 0.0, 0.0, dev),
        ),
    ]
    path_item_index = [0]
    photo_ids: list[int] = []
    photos: list[PhotoPose] = []
    for i, s in enumerate(stops):
        lat, lon, alt = (float(v) for v in lla[i + 1])
        if s.view_id is None:
            path_item_index.append(len(items))
            items.append(
                MissionItem(
                    MAV_CMD_NAV_WAYPOINT,
                    nav_frame,
                    (0.0, mis.acceptance_radius_m, 0.0, nan, lat, lon, alt),
                )
            )
            continue
        items.append(
            MissionItem(
                MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
                FRAME_MISSION,
                (s.pitch_deg, 0.0, nan, nan, float(GIMBAL_FLAGS_ROLL_PITCH_LOCK), 0.0, dev),
            )
        )
        # Arrive, then settle: PX4 v1.15 runs a waypoint's hold from the moment the position
        # is reached, and accepts its heading within MIS_YAW_ERR (12 deg), so after a long
        # turn the photo would fire while still turning (30 photos > 5 deg off in the
        # recorded flight). A second waypoint at the same place starts its hold only when the
        # first is accepted: heading and gimbal settle for the full hold before the photo.
        items.append(
            MissionItem(
                MAV_CMD_NAV_WAYPOINT,
                nav_frame,
                (0.0, mis.acceptance_radius_m, 0.0, s.yaw_deg, lat, lon, alt),
            )
        )
        path_item_index.append(len(items))
        items.append(
            MissionItem(
                MAV_CMD_NAV_WAYPOINT,
                nav_frame,
                (float(holds[i]), mis.acceptance_radius_m, 0.0, s.yaw_deg, lat, lon, alt),
            )
        )
        photos.append(
            PhotoPose(lat, lon, alt, ref, s.yaw_deg, s.pitch_deg, 0.0, s.view_id, len(items))
        )
        photo_ids.append(s.view_id)
        items.append(
            MissionItem(
                MAV_CMD_IMAGE_START_CAPTURE, FRAME_MISSION, (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0)
            )
        )
        if mis.capture_delay_s > 0:
            items.append(capture_delay_item(mis.capture_delay_s))
    items += [
        MissionItem(
            MAV_CMD_NAV_DELAY, FRAME_MISSION, (mis.rtl_delay_s, -1.0, -1.0, -1.0, 0.0, 0.0, 0.0)
        ),
        MissionItem(
            MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
            FRAME_MISSION,
            (-3.0, -3.0, -1.0, -1.0, 0.0, 0.0, dev),
        ),
        MissionItem(MAV_CMD_NAV_RETURN_TO_LAUNCH, FRAME_MISSION, (0.0,) * 7),
    ]
    t = flight_time_s(path, path_times_s(holds, stops, cfg), cfg, home_enu_m, stop_yaws_deg(stops))
    return BuiltMission(
        items=items,
        home_lat_lon_amsl=home,
        path_enu_m=path,
        path_item_index=path_item_index,
        photo_view_ids=photo_ids,
        photos=photos,
        estimated_flight_time_s=t,
        alt_reference=ref,
    )
