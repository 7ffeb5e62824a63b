"""PX4's battery levels (BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR) and their warnings."""

from __future__ import annotations

from avr_mission.sim.params import Params

OK, LOW, CRITICAL, EMERGENCY = 0, 1, 2, 3
WARNINGS = {
    LOW: "Low battery level! Return advised",
    CRITICAL: "Critical battery level! Land now",
    EMERGENCY: "Dangerous battery level! Landing",
}
"""STATUSTEXT sent when the level is first reached."""


def battery_level(fraction: float, params: Params) -> int:
    """OK, LOW, CRITICAL or EMERGENCY for the remaining charge ``fraction`` (0..1).

    ``level + 1`` is the MAV_BATTERY_CHARGE_STATE that BATTERY_STATUS reports.
    """
    if fraction <= params["BAT_EMERGEN_THR"]:
        return EMERGENCY
    if fraction <= params["BAT_CRIT_THR"]:
        return CRITICAL
    if fraction <= params["BAT_LOW_THR"]:
        return LOW
    return OK
