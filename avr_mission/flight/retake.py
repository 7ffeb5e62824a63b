"""Retakes: the photos a flight is missing, flown again along the planned route.

Three callers, one route (:func:`route_with_photos`), each wanted photo made to settle:

- the executor, before landing: the route backwards from where the leg ended (:func:`air_leg`),
  only when the vehicle holds near the leg's last view (:func:`off_route_m`);
- ``fly`` after landing: the ``.retake.plan`` / ``.remainder.plan`` file of what is missing;
- ``fly --resume``: the photos an earlier log lacks, forwards from take-off.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from avr_mission.flight.items import PlannedPhoto, RawItem, route_with_photos
from avr_mission.flight.mavitems import LegPlan
from avr_mission.geo import LocalFrame

RETAKE_START_LIMIT_M = 5.0
"""A retake is flown in the air only when the vehicle holds this close to the last view."""
RETAKE_SETTLE_S = 2.0
"""Least hold at a retaken photo's waypoint and NAV_DELAY after its capture (seconds of vehicle
time). A retake flies the route backwards, so a view can follow a 180 deg turn. PX4 accepts
the arrive waypoint as the heading first crosses the view's, overshoots it by up to 14 deg
0.5 s later and is back within 2 deg 1.3 s after the crossing (the recording); a 1 s hold
let the trigger fire at 8 deg off heading (a stress run of
test_dropped_triggers_are_reflown_before_landing)."""


def route(
    items: tuple[RawItem, ...],
    photos: list[PlannedPhoto],
    wanted: set[int],
    in_air: bool = False,
    reverse: bool = False,
) -> tuple[list[RawItem], list[PlannedPhoto]]:
    """The route that takes only the ``wanted`` photos (indices), each settling
    :data:`RETAKE_SETTLE_S` (see :func:`route_with_photos`)."""
    return route_with_photos(
        items, photos, wanted, in_air=in_air, reverse=reverse, settle_s=RETAKE_SETTLE_S
    )


def air_leg(leg: LegPlan, missing: list[PlannedPhoto], round_no: int) -> LegPlan:
    """Retake round ``round_no`` of ``leg``'s ``missing`` photos, flown before landing: from the
    leg's end back along its route to the earliest missing photo, no take-off."""
    wanted = {p.index for p in missing}
    items, photos = route(tuple(leg.items), leg.photos, wanted, in_air=True, reverse=True)
    return LegPlan(f"retake-{round_no}", items, photos)


def off_route_m(
    frame: LocalFrame, position: Sequence[float], last: PlannedPhoto, home_amsl_m: float
) -> float:
    """How far (m) the vehicle at ``position`` (lat, lon, m AMSL, ...) holds from the leg's ``last``
    view; a relative-altitude view is taken above ``home_amsl_m``."""
    here = frame.latlon_amsl_to_enu([position[0], position[1], position[2]])[0]
    alt = last.alt_m + (home_amsl_m if last.alt_reference == "relative" else 0.0)
    there = frame.latlon_amsl_to_enu([last.latitude_deg, last.longitude_deg, alt])[0]
    return float(np.linalg.norm(here - there))
