"""The executor's checks before it arms: a vehicle on the ground, at the planned home, charged.

Pure functions of the telemetry the executor holds (:class:`VehicleState`): they raise
:class:`VehicleError` with what to do, and never command the vehicle.
"""

from __future__ import annotations

import numpy as np

from avr_mission.config import Config
from avr_mission.errors import VehicleError
from avr_mission.flight.items import MissionFile
from avr_mission.flight.link import VehicleState
from avr_mission.geo import LocalFrame


def check_ready(vs: VehicleState, mission: MissionFile, frame: LocalFrame, cfg: Config) -> float:
    """Refuse to fly unless the vehicle is disarmed on the ground, its home lies within
    ``flight.home_mismatch_limit_m`` of the mission's planned home and its battery is above
    ``flight.low_battery_percent``. Returns the home's AMSL height (relative altitudes are
    judged against it)."""
    if vs.armed or vs.in_air:
        raise VehicleError(
            "the vehicle is already armed or in the air; land and disarm it "
            "before flying a mission (the executor never takes over a "
            "flying vehicle)"
        )
    if vs.home is None:  # pragma: no cover (the health wait requires it)
        raise VehicleError("the vehicle reports no home position")
    home_enu = frame.latlon_amsl_to_enu([vs.home[0], vs.home[1], vs.home[2]])[0]
    planned = frame.latlon_amsl_to_enu(
        [mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_amsl_m]
    )[0]
    dist = float(np.hypot(*(home_enu - planned)[:2]))
    limit = cfg.flight.home_mismatch_limit_m
    if dist > limit:
        raise VehicleError(
            f"the vehicle's home ({vs.home[0]:.7f}, {vs.home[1]:.7f}) is {dist:.1f} m from "
            f"{mission.path.name}'s plannedHomePosition ({mission.home_lat_deg:.7f}, "
            f"{mission.home_lon_deg:.7f}), more than flight.home_mismatch_limit_m = {limit:g}; "
            "take off from the planned home"
        )
    low = cfg.flight.low_battery_percent
    if vs.battery_percent is not None and vs.battery_percent <= low:
        raise VehicleError(
            f"battery at {vs.battery_percent:.0f} %, at or below "
            f"flight.low_battery_percent = {low:g}; charge or swap it"
        )
    return float(vs.home[2])


def heading_warning(cfg: Config) -> str | None:
    """Why the photos may be taken still turning with ``flight.vehicle_params``, or None.

    PX4 v1.15 waits for a waypoint's heading (within MIS_YAW_ERR) only while MIS_YAW_TMT is
    off: with a timeout set it accepts at once every heading it does not force itself
    (``mission_block.cpp``, ``is_mission_item_reached_or_completed``), and a mission
    waypoint's is never forced.
    """
    yaw_timeout_s = dict(cfg.flight.vehicle_params).get("MIS_YAW_TMT", -1.0)
    if yaw_timeout_s <= 0:
        return None
    return (
        f"flight.vehicle_params MIS_YAW_TMT = {yaw_timeout_s:g} s: PX4 v1.15 then accepts a "
        "waypoint's heading at once (it waits only for headings it forces), so photos can be "
        "taken still turning; set it to -1"
    )
