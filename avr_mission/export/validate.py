"""Mission validation: run on the items before they are written and again before upload.

Rules (each :class:`Violation` names one): ``coordinates`` (finite, in range, not 0/0),
``altitude`` (within planning.min_altitude_m .. max_altitude_m above home), ``geofence``
(every waypoint and every leg inside the configured inclusion polygon), ``clearance`` (the
optional ``path_check`` on the proxy), ``item_count`` (at most mission.max_items),
``flight_time`` (the estimate of :mod:`avr_mission.export.timing` within
flight_time_budget_s * (1 - battery_reserve_fraction)), ``layout`` (take-off first, gimbal
control taken before any gimbal command, no photo directly before return to launch, return to
launch last, one view id per photo) and ``home`` (the file's home is the config's home).

"Waypoint k" in messages is the k-th position of the flown path: 0 is the take-off point,
then every NAV_WAYPOINT in item order.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
from numpy.typing import NDArray

from avr_mission.config import Config
from avr_mission.errors import MissionValidationError
from avr_mission.export.items import (
    AMSL_FRAMES,
    MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    MAV_CMD_IMAGE_START_CAPTURE,
    MAV_CMD_NAV_DELAY,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
    BuiltMission,
    MissionItem,
)
from avr_mission.export.qgc import QgcMission, read_plan
from avr_mission.export.timing import flight_time_s
from avr_mission.geo import LocalFrame, Origin, geofence_enu

log = logging.getLogger(__name__)

PathCheck = Callable[[NDArray[np.float64]], list[tuple[int, str]]]
"""``(enu (n, 3) float) -> [(waypoint index, violated rule), ...]``, e.g. safety.check_path."""

LegRouter = Callable[
    [tuple[float, float, float], tuple[float, float, float]], list[tuple[float, float, float]]
]
"""``(a, b) -> intermediate points`` of a safe leg from a to b (empty when the straight leg is
safe), e.g. the planner's wrapper of routing.route_tour."""

MAX_LISTED = 8
HOME_TOLERANCE_M = 1.0
GEOFENCE_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class Violation:
    """One failed check."""

    rule: str
    message: str
    item_index: int | None = None
    waypoint_index: int | None = None

    def describe(self, name: str) -> str:
        if self.item_index is None:
            return f"{name}: {self.message}"
        where = f"item {self.item_index}"
        if self.waypoint_index is not None:
            where += f" (waypoint {self.waypoint_index})"
        return f"{name} {where}: {self.message}"


class MissionChecksFailed(MissionValidationError):
    """A mission failed validation; ``violations`` lists every failed check."""

    def __init__(self, name: str, violations: Sequence[Violation]) -> None:
        self.violations = list(violations)
        shown = [v.describe(name) for v in self.violations[:MAX_LISTED]]
        more = len(self.violations) - MAX_LISTED
        text = "; ".join(shown) + (f"; ... and {more} more" if more > 0 else "")
        super().__init__(text + "; nothing was written or uploaded")


ALT_TOLERANCE_M = 0.01
"""Altitude limits are checked to 1 cm: the planner keeps them on local ENU z, while a
relative mission altitude is an ellipsoidal height difference from home, which differs by the
Earth's curvature (a tenth of a millimetre over 40 m)."""


@dataclass(frozen=True)
class FlownPath:
    """The positions a mission flies, in ENU, with their items."""

    enu_m: NDArray[np.float64]
    """(n, 3) float, ENU metres: take-off point, then each NAV_WAYPOINT."""
    item_index: list[int]
    hold_s: NDArray[np.float64]
    """(n,) float, time spent at each position: its hold and the NAV_DELAYs after it."""
    yaw_deg: NDArray[np.float64]
    """(n,) float, heading each position sets (NaN where none)."""
    alt_above_home_m: NDArray[np.float64]
    """(n,) float, ellipsoidal height above home (what a relative altitude means)."""


def flown_path(
    items: Sequence[MissionItem], home_lat_lon_amsl: Sequence[float], frame: LocalFrame
) -> tuple[FlownPath, list[Violation]]:
    """Convert the position items to ENU; positions with invalid coordinates are reported."""
    n_sep = frame.origin.geoid_separation_m
    home_h = float(home_lat_lon_amsl[2]) + n_sep
    rows: list[tuple[float, float, float]] = []
    idx: list[int] = []
    holds: list[float] = []
    yaws: list[float] = []
    bad: list[Violation] = []
    for i, it in enumerate(items):
        if it.command == MAV_CMD_NAV_DELAY and holds and math.isfinite(it.params[0]):
            holds[-1] += max(it.params[0], 0.0)  # waited where the last position left it
        if not it.is_position:
            continue
        lat, lon, alt = it.params[4], it.params[5], it.params[6]
        wp = len(idx)
        if not all(math.isfinite(v) for v in (lat, lon, alt)):
            bad.append(
                Violation(
                    "coordinates",
                    f"latitude/longitude/altitude ({lat}, {lon}, {alt}) is not a finite number",
                    i,
                    wp,
                )
            )
        elif not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            bad.append(
                Violation(
                    "coordinates", f"({lat}, {lon}) is not a valid latitude, longitude", i, wp
                )
            )
        elif abs(lat) < 1e-7 and abs(lon) < 1e-7:
            bad.append(Violation("coordinates", "position is 0/0 (unset coordinates)", i, wp))
        else:
            h = alt + n_sep if it.frame in AMSL_FRAMES else home_h + alt
            rows.append((lat, lon, h))
            idx.append(i)
            holds.append(it.params[0] if it.command == MAV_CMD_NAV_WAYPOINT else 0.0)
            yaws.append(it.params[3] if it.command == MAV_CMD_NAV_WAYPOINT else math.nan)
            continue
        # keep numbering aligned even for invalid rows
        idx.append(i)
        rows.append((math.nan, math.nan, math.nan))
        holds.append(0.0)
        yaws.append(math.nan)
    geo = np.array(rows, dtype=np.float64).reshape(-1, 3)
    enu = frame.geodetic_to_enu(geo) if len(geo) else np.zeros((0, 3))
    hold_arr = np.nan_to_num(np.array(holds, dtype=np.float64))
    path = FlownPath(enu, idx, hold_arr, np.array(yaws, dtype=np.float64), geo[:, 2] - home_h)
    return path, bad


def _layout(items: Sequence[MissionItem], n_view_ids: int | None) -> list[Violation]:
    out: list[Violation] = []
    if not items:
        return [Violation("layout", "the mission has no items")]
    if items[0].command != MAV_CMD_NAV_TAKEOFF:
        out.append(
            Violation(
                "layout", f"first item is command {items[0].command}, not NAV_TAKEOFF (22)", 0
            )
        )
    if items[-1].command != MAV_CMD_NAV_RETURN_TO_LAUNCH:
        out.append(
            Violation(
                "layout",
                f"last item is command {items[-1].command}, not NAV_RETURN_TO_LAUNCH (20)",
                len(items) - 1,
            )
        )
    in_control = False
    for i, it in enumerate(items):
        if it.command == MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            in_control = it.params[0] == -2.0
        elif it.command == MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW and not in_control:
            out.append(
                Violation(
                    "layout",
                    "gimbal pitch/yaw before the mission takes gimbal "
                    "control (DO_GIMBAL_MANAGER_CONFIGURE -2); PX4 ignores it",
                    i,
                )
            )
        if (
            it.command == MAV_CMD_NAV_RETURN_TO_LAUNCH
            and i > 0
            and items[i - 1].command == MAV_CMD_IMAGE_START_CAPTURE
        ):
            out.append(
                Violation(
                    "layout",
                    "photo directly before return to launch (PX4 drops it); add a NAV_DELAY",
                    i - 1,
                )
            )
    n_photos = sum(it.command == MAV_CMD_IMAGE_START_CAPTURE for it in items)
    if n_view_ids is not None and n_view_ids != n_photos:
        out.append(Violation("layout", f"{n_photos} photos but {n_view_ids} view ids"))
    return out


def estimated_flight_time_s(
    items: Sequence[MissionItem], home_lat_lon_amsl: Sequence[float], cfg: Config, frame: LocalFrame
) -> float:
    """The flight-time estimate of a mission's items, seconds (the one :func:`check_items`
    judges against the budget); NaN when an item has no valid position."""
    path, bad = flown_path(items, home_lat_lon_amsl, frame)
    if bad or not len(path.enu_m) or not np.all(np.isfinite(path.enu_m)):
        return math.nan
    home_enu = frame.latlon_amsl_to_enu([[float(v) for v in home_lat_lon_amsl]])[0]
    return flight_time_s(path.enu_m, path.hold_s, cfg, home_enu, path.yaw_deg)


def check_items(
    items: Sequence[MissionItem],
    home_lat_lon_amsl: Sequence[float],
    cfg: Config,
    frame: LocalFrame,
    *,
    path_check: PathCheck | None = None,
    n_view_ids: int | None = None,
) -> tuple[list[Violation], float]:
    """Every rule on a mission's items; returns the violations and the estimated flight time.

    Parameters
    ----------
    home_lat_lon_amsl : (latitude_deg, longitude_deg, height_amsl_m) of home
    frame : the site's local ENU frame (the one geofence and ``path_check`` work in)
    """
    pl, mis = cfg.planning, cfg.mission
    out = _layout(items, n_view_ids)
    lat0, lon0, amsl0 = (float(v) for v in home_lat_lon_amsl)
    if not (
        math.isfinite(lat0)
        and math.isfinite(lon0)
        and math.isfinite(amsl0)
        and -90 <= lat0 <= 90
        and -180 <= lon0 <= 180
    ):
        out.append(
            Violation("coordinates", f"home ({lat0}, {lon0}, {amsl0}) is not a valid position")
        )
        return out, math.nan
    path, bad = flown_path(items, home_lat_lon_amsl, frame)
    out += bad
    if len(items) > mis.max_items:
        out.append(
            Violation(
                "item_count",
                f"{len(items)} items exceed mission.max_items "
                f"{mis.max_items}; lower planning.view_budget or split",
            )
        )
    ok = np.all(np.isfinite(path.enu_m), axis=1)
    for k in np.flatnonzero(ok):
        alt = float(path.alt_above_home_m[k])
        i, wp = path.item_index[k], int(k)
        if alt > pl.max_altitude_m + ALT_TOLERANCE_M:
            out.append(
                Violation(
                    "altitude",
                    f"altitude {alt:.1f} m above max_altitude_m {pl.max_altitude_m}",
                    i,
                    wp,
                )
            )
        elif alt < pl.min_altitude_m - ALT_TOLERANCE_M:
            out.append(
                Violation(
                    "altitude",
                    f"altitude {alt:.1f} m below min_altitude_m {pl.min_altitude_m}",
                    i,
                    wp,
                )
            )
    home_enu = frame.latlon_amsl_to_enu([[lat0, lon0, amsl0]])[0]
    fence = geofence_enu(cfg.site, frame)
    if fence is not None:
        out += _geofence(fence, path, ok, home_enu)
    good = path.enu_m[ok]
    if path_check is not None and len(good):
        ok_idx = np.flatnonzero(ok)
        for wp, rule in path_check(good):
            if 0 <= wp < len(ok_idx):
                row = int(ok_idx[wp])
                out.append(Violation("clearance", rule, path.item_index[row], row))
            else:
                out.append(Violation("clearance", f"{rule} (path point {wp})"))
    t = math.nan
    if len(good) and ok.all():
        t = flight_time_s(path.enu_m, path.hold_s, cfg, home_enu, path.yaw_deg)
        usable = mis.flight_time_budget_s * (1.0 - mis.battery_reserve_fraction)
        if t > usable + 1e-6:
            out.append(
                Violation(
                    "flight_time",
                    f"estimated flight time {t:.0f} s exceeds "
                    f"{usable:.0f} s (mission.flight_time_budget_s "
                    f"{mis.flight_time_budget_s} less battery_reserve_fraction "
                    f"{mis.battery_reserve_fraction}); split the mission or raise "
                    "the budget",
                )
            )
    return out, t


def _geofence(
    fence: NDArray[np.float64],
    path: FlownPath,
    ok: NDArray[np.bool_],
    home_enu: NDArray[np.float64],
) -> list[Violation]:
    poly = shapely.Polygon(fence)
    zone = poly.buffer(GEOFENCE_TOLERANCE_M)
    out: list[Violation] = []
    if not zone.covers(shapely.Point(home_enu[:2])):
        out.append(Violation("geofence", "home is outside the geofence"))
    pts = shapely.points(np.nan_to_num(path.enu_m[:, :2]))
    inside = shapely.covers(zone, pts)
    for k in np.flatnonzero(ok & ~inside):
        dist = float(poly.exterior.distance(pts[k]))
        out.append(
            Violation(
                "geofence",
                f"outside the geofence ({dist:.1f} m beyond its edge)",
                path.item_index[k],
                int(k),
            )
        )
    if len(path.enu_m) >= 2:
        legs = shapely.linestrings(np.stack([path.enu_m[:-1, :2], path.enu_m[1:, :2]], axis=1))
        leg_ok = ok[:-1] & ok[1:] & inside[:-1] & inside[1:]
        crossing = leg_ok & ~shapely.covers(zone, legs)
        for k in np.flatnonzero(crossing):
            out.append(
                Violation(
                    "geofence",
                    f"the leg from waypoint {k} to {k + 1} leaves the geofence",
                    path.item_index[k + 1],
                    int(k + 1),
                )
            )
    return out


def validate_mission(
    mission: BuiltMission,
    cfg: Config,
    frame: LocalFrame,
    *,
    name: str = "mission.plan",
    path_check: PathCheck | None = None,
) -> None:
    """Raise :class:`MissionChecksFailed` when a built mission breaks any rule."""
    violations, _ = check_items(
        mission.items,
        mission.home_lat_lon_amsl,
        cfg,
        frame,
        path_check=path_check,
        n_view_ids=len(mission.photo_view_ids),
    )
    if violations:
        raise MissionChecksFailed(name, violations)


def validate_plan_file(
    path: str | Path, cfg: Config, path_check: PathCheck | None = None
) -> QgcMission:
    """Re-check a ``.plan`` file before upload; return it read when every rule holds.

    The site origin, home, limits and geofence come from ``cfg``; the .plan's home must be
    the config's home (within 1 m), since relative altitudes are measured from it.

    Raises
    ------
    MissionFormatError
        The file cannot be read.
    MissionChecksFailed
        A rule is broken; the message names the item, waypoint and rule.
    """
    qgc = read_plan(path)
    frame = LocalFrame(Origin.from_site(cfg.site))
    ids = qgc.meta.get("photoViewIds")
    violations, t = check_items(
        qgc.items,
        qgc.home_lat_lon_amsl,
        cfg,
        frame,
        path_check=path_check,
        n_view_ids=len(ids) if isinstance(ids, list) else None,
    )
    home_cfg = frame.enu_to_latlon_amsl(np.asarray(cfg.site.home_enu_m, dtype=np.float64))[0]
    if all(math.isfinite(v) for v in qgc.home_lat_lon_amsl):
        home_file = frame.latlon_amsl_to_enu([qgc.home_lat_lon_amsl])[0]
        off = float(np.linalg.norm(home_file - np.asarray(cfg.site.home_enu_m)))
        if off > HOME_TOLERANCE_M:
            violations.append(
                Violation(
                    "home",
                    f"plannedHomePosition is {off:.1f} m from the "
                    f"config's home ({home_cfg[0]:.7f}, {home_cfg[1]:.7f}); "
                    "re-export with this config",
                )
            )
    if violations:
        raise MissionChecksFailed(Path(path).name, violations)
    log.info(
        "%s: %d items, %d photos, estimated %.0f s: all checks passed",
        path,
        len(qgc.items),
        len(qgc.photos),
        t,
    )
    return qgc
