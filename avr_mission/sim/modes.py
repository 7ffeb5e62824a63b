"""PX4 flight modes (custom_mode = main << 16 | sub << 24) and landed states."""

from __future__ import annotations

TAKEOFF_MODE = 0x02040000
HOLD_MODE = 0x03040000
MISSION_MODE = 0x04040000
RTL_MODE = 0x05040000
LAND_MODE = 0x06040000
POSCTL_MODE = 0x00030000
MODE_NAMES = {
    TAKEOFF_MODE: "TAKEOFF",
    HOLD_MODE: "HOLD",
    MISSION_MODE: "MISSION",
    RTL_MODE: "RTL",
    LAND_MODE: "LAND",
    POSCTL_MODE: "POSCTL",
}
STANDARD_MODES = {TAKEOFF_MODE: 9, MISSION_MODE: 7, RTL_MODE: 5, LAND_MODE: 8}
"""custom_mode -> MAV_STANDARD_MODE, as CURRENT_MODE reports it (others 0)."""

ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4
"""MAV_LANDED_STATE values."""
REACHED_REPEATS = 11
"""PX4 sends each MISSION_ITEM_REACHED 11 times, once a second."""
CMD_CHANGE_SPEED, CMD_CONFIGURE, CMD_PITCHYAW = 178, 1001, 1000
CMD_IMAGE_START, CMD_DIGICAM = 2000, 203


def custom_mode(main: int, sub: int) -> int:
    """PX4 custom_mode from main and sub mode."""
    return (int(main) << 16) | (int(sub) << 24)
