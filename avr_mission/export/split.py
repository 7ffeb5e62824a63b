"""Splitting a long tour into missions that each fit the flight-time budget.

The photo sequence is cut into consecutive runs, each flown as its own mission from home and
back. The first run keeps the tour's own way out and the last its own way home (the planner
routed them); the runs in between fly straight from the take-off point to their first view and
from their last view back. When a straight leg fails ``path_check``, it goes over the top
instead: up to the highest altitude of the tour, across, and straight down; or, when a
``route`` is given (the planner passes its obstacle router), along the route it returns.
Greedy cutting (each mission as long as the budget allows) gives the fewest missions for a
consecutive split.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from avr_mission.config import Config
from avr_mission.errors import MissionValidationError
from avr_mission.export.items import (
    BuiltMission,
    Stop,
    build_mission,
    home_air_enu,
    path_times_s,
    photo_holds_s,
    stop_yaws_deg,
)
from avr_mission.export.timing import flight_time_s, leg_times_s
from avr_mission.export.validate import LegRouter, PathCheck
from avr_mission.geo import LocalFrame

log = logging.getLogger(__name__)

Point = tuple[float, float, float]


def usable_budget_s(cfg: Config) -> float:
    """Flight time one mission may take: the budget less the battery reserve, seconds."""
    return cfg.mission.flight_time_budget_s * (1.0 - cfg.mission.battery_reserve_fraction)


class _Legs:
    """Straight or over-the-top legs between the take-off point and a stop, cached."""

    def __init__(
        self,
        home_air: Point,
        top_z: float,
        path_check: PathCheck | None,
        route: LegRouter | None = None,
    ) -> None:
        self.home_air = home_air
        self.top_z = top_z
        self.path_check = path_check
        self.route = route
        self._cache: dict[tuple[Point, bool], list[Point]] = {}

    def via(self, stop: Point, outbound: bool) -> list[Point]:
        """Intermediate points of the leg (excluding both ends)."""
        key = (stop, outbound)
        if key not in self._cache:
            ends = [self.home_air, stop] if outbound else [stop, self.home_air]
            via: list[Point] = []
            if self.route is not None:
                via = self.route(ends[0], ends[1])
            elif self.path_check is not None and self.path_check(np.array(ends)):
                hx, hy, _ = self.home_air
                sx, sy, _ = stop
                via = [(hx, hy, self.top_z), (sx, sy, self.top_z)]
                if not outbound:
                    via.reverse()
                log.info(
                    "straight leg %s %s is blocked; going over the top at z = %.1f m",
                    "to" if outbound else "from",
                    stop,
                    self.top_z,
                )
            self._cache[key] = via
        return self._cache[key]


def split_stops(
    stops: Sequence[Stop],
    cfg: Config,
    home_enu_m: Sequence[float],
    path_check: PathCheck | None = None,
    route: LegRouter | None = None,
) -> list[list[Stop]]:
    """Cut the tour's stops into missions; each list ends with the take-off point.

    Raises
    ------
    MissionValidationError
        When a single view cannot be flown within the budget from home.
    """
    home_air = home_air_enu(home_enu_m, cfg)
    whole = [*stops, Stop(home_air)]
    usable = usable_budget_s(cfg)
    photos = [i for i, s in enumerate(stops) if s.view_id is not None]
    if not photos or _estimate(whole, cfg, home_enu_m) <= usable:
        return [whole]
    pos = np.array([home_air, *[s.position_enu_m for s in stops]], dtype=np.float64)
    top_z = min(float(pos[:, 2].max()), float(home_enu_m[2]) + cfg.planning.max_altitude_m)
    legs = _Legs(home_air, top_z, path_check, route)
    yaw = stop_yaws_deg(stops)
    leg_in = leg_times_s(pos, cfg, yaw)  # leg_in[i]: into stop i
    cum = np.concatenate([[0.0], np.cumsum(leg_in[1:])])  # cum[i]: stop 0 -> stop i
    hold_bound = _hold_bounds(stops, cfg, leg_in)
    hold_cum = np.concatenate([[0.0], np.cumsum([hold_bound[i] for i in photos])])
    fixed = (
        cfg.mission.takeoff_altitude_m / cfg.mission.climb_speed_m_s
        + cfg.mission.rtl_delay_s
        + cfg.mission.takeoff_altitude_m / cfg.mission.descent_speed_m_s
    )

    def bound(a: int, b: int, routed: bool = True) -> float:
        """Upper bound of the time of a mission over photos a..b (indices into ``photos``).

        With ``routed`` False the way home is taken straight, which gives a lower bound of the
        routed value, cheap enough to find the candidate cut before routing it.
        """
        first, last = photos[a], photos[b]
        out = _approach(a, first)
        back = _return(b, last) if routed or b == len(photos) - 1 else []
        nan = [math.nan] * (len(out) + 1)
        t_out = float(
            leg_times_s(
                np.array([home_air, *out, stops[first].position_enu_m]),
                cfg,
                [*nan, stops[first].yaw_deg],
            ).sum()
        )
        t_back = float(
            leg_times_s(np.array([stops[last].position_enu_m, *back, home_air]), cfg).sum()
        )
        holds = float(hold_cum[b + 1] - hold_cum[a + 1])  # photos a+1..b as in the tour
        holds += cfg.mission.hold_s + abs(stops[first].pitch_deg) / cfg.gimbal.slew_rate_deg_s
        holds += 0.1 + cfg.mission.capture_delay_s
        return fixed + t_out + float(cum[last] - cum[first]) + t_back + holds

    def _approach(a: int, first: int) -> list[Point]:
        if a == 0:
            return [s.position_enu_m for s in stops[:first]]
        return legs.via(stops[first].position_enu_m, True)

    def _return(b: int, last: int) -> list[Point]:
        if b == len(photos) - 1:
            return [s.position_enu_m for s in stops[last + 1 :]]
        return legs.via(stops[last].position_enu_m, False)

    missions: list[list[Stop]] = []
    a = 0
    while a < len(photos):
        if bound(a, a) > usable:
            s = stops[photos[a]]
            raise MissionValidationError(
                f"view {s.view_id} at {tuple(round(c, 1) for c in s.position_enu_m)} alone "
                f"needs {bound(a, a):.0f} s from home and back, more than the usable "
                f"{usable:.0f} s of mission.flight_time_budget_s; raise the budget"
            )
        b = a
        while b + 1 < len(photos) and bound(a, b + 1, routed=False) <= usable:
            b += 1
        while b > a and bound(a, b) > usable:  # a routed way home may not fit: cut earlier
            b -= 1
        first, last = photos[a], photos[b]
        head = (
            [s for s in stops[:first]]
            if a == 0
            else [Stop(p) for p in legs.via(stops[first].position_enu_m, True)]
        )
        tail = (
            [s for s in stops[last + 1 :]]
            if b == len(photos) - 1
            else [Stop(p) for p in legs.via(stops[last].position_enu_m, False)]
        )
        missions.append([*head, *stops[first : last + 1], *tail, Stop(home_air)])
        a = b + 1
    log.info("tour split into %d missions to fit %.0f s each", len(missions), usable)
    return missions


def _hold_bounds(stops: Sequence[Stop], cfg: Config, leg_in_s: NDArray[np.float64]) -> list[float]:
    """Per stop, an upper bound of its hold within the tour (see photo_holds_s; + rounding)."""
    out = [0.0] * len(stops)
    prev = 0.0
    for i, s in enumerate(stops):
        if s.view_id is None:
            continue
        slew = abs(s.pitch_deg - prev) / cfg.gimbal.slew_rate_deg_s
        out[i] = (
            cfg.mission.hold_s
            + max(0.0, slew - float(leg_in_s[i]))
            + 0.1
            + cfg.mission.capture_delay_s
        )
        prev = s.pitch_deg
    return out


def _estimate(stops: Sequence[Stop], cfg: Config, home_enu_m: Sequence[float]) -> float:
    """Flight time of one mission over ``stops``, exactly as :func:`build_mission` finds it."""
    home_air = home_air_enu(home_enu_m, cfg)
    path = np.array([home_air, *[s.position_enu_m for s in stops]], dtype=np.float64)
    holds = path_times_s(photo_holds_s(path, stops, cfg), stops, cfg)
    return flight_time_s(path, holds, cfg, home_enu_m, stop_yaws_deg(stops))


def build_missions(
    stops: Sequence[Stop],
    cfg: Config,
    frame: LocalFrame,
    home_enu_m: Sequence[float],
    path_check: PathCheck | None = None,
    route: LegRouter | None = None,
) -> list[BuiltMission]:
    """Split the tour for the budget and build every mission, numbered 1..n."""
    runs = split_stops(stops, cfg, home_enu_m, path_check, route)
    built = [build_mission(run, cfg, frame, home_enu_m) for run in runs]
    for k, m in enumerate(built, start=1):
        m.index, m.count = k, len(built)
        log.info(
            "mission %d/%d: %d photos, %d items, estimated %.0f s",
            k,
            len(built),
            len(m.photo_view_ids),
            len(m.items),
            m.estimated_flight_time_s,
        )
    if any(math.isnan(m.estimated_flight_time_s) for m in built):
        raise MissionValidationError("flight time could not be estimated; check the plan")
    return built
