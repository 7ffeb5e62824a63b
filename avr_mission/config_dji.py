"""The ``[dji]`` config table: how a mission becomes a DJI WPML KMZ (``mission.kmz``).

Part of :mod:`avr_mission.config` (which loads it with the rest and calls :func:`check_dji`);
kept apart so each module stays one concept. Every enumeration value and limit here follows
DJI's Cloud API documentation, "DJI WPML" (Template.kml, Waylines.wpml, Common Elements);
each is cited beside it as the section it comes from.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from avr_mission.errors import ConfigError

MAX_SPEED_M_S = 15.0
"""Waylines.wpml, Mission Information: ``wpml:globalTransitionalSpeed`` is in [0, 15] m/s; the
reference gives ``wpml:autoFlightSpeed`` only as (0, the drone's maximum flight speed], so the
same 15 m/s caps the flight speed for every preset."""
TAKEOFF_SECURITY_HEIGHT_RANGE_M = (2.0, 1500.0)
"""Template.kml / Waylines.wpml, Mission Information: ``wpml:takeOffSecurityHeight`` in
[2, 1500] m, relative to the take-off point."""
LENSES = frozenset({"wide", "zoom", "ir", "narrow_band", "visible"})
"""Common Elements, ``wpml:imageFormat`` / takePhoto ``wpml:payloadLensIndex``: the lens names."""


@dataclass(frozen=True)
class DjiPreset:
    """One aircraft and camera as DJI WPML enumerates them, with its documented limits."""

    label: str
    """Aircraft and payload, for messages and the README."""
    drone_enum_value: int
    """Common Elements, ``<wpml:droneInfo>``: ``wpml:droneEnumValue``."""
    drone_sub_enum_value: int
    """Common Elements, ``<wpml:droneInfo>``: ``wpml:droneSubEnumValue``."""
    payload_enum_value: int
    """Common Elements, ``<wpml:payloadInfo>``: ``wpml:payloadEnumValue``."""
    pitch_range_deg: tuple[float, float]
    """Gimbal pitch range, degrees (negative = down): Common Elements, the
    ``wpml:gimbalPitchRotateAngle`` ranges given under orientedShoot (M30/M30T [-120, 45],
    M3E/M3T [-90, 35]) and accurateShoot (M300 RTK / M350 RTK with H20/H20T, [-120, 45])."""
    takeoff_ref_point: bool
    """Template.kml, Mission information: ``wpml:takeOffRefPoint`` is listed for M30/M30T,
    M3E/M3T/M3M and M3D/M3TD only, so it is written only for those."""


PRESETS: dict[str, DjiPreset] = {
    "m3e": DjiPreset("Mavic 3 Enterprise (M3E)", 77, 0, 66, (-90.0, 35.0), True),
    "m3t": DjiPreset("Mavic 3 Thermal (M3T)", 77, 1, 67, (-90.0, 35.0), True),
    "m30": DjiPreset("Matrice 30 (M30)", 67, 0, 52, (-120.0, 45.0), True),
    "m30t": DjiPreset("Matrice 30T (M30T)", 67, 1, 53, (-120.0, 45.0), True),
    "m300_h20": DjiPreset("Matrice 300 RTK with Zenmuse H20", 60, 0, 42, (-120.0, 45.0), False),
    "m350_h20": DjiPreset("Matrice 350 RTK with Zenmuse H20", 89, 0, 42, (-120.0, 45.0), False),
    "m350_h20t": DjiPreset("Matrice 350 RTK with Zenmuse H20T", 89, 0, 43, (-120.0, 45.0), False),
}
"""The model presets ``dji.preset`` names (enumeration values from Common Elements)."""

PresetName = Literal["m3e", "m3t", "m30", "m30t", "m300_h20", "m350_h20", "m350_h20t", "none"]


@dataclass(frozen=True)
class DjiConfig:
    """The DJI WPML KMZ written beside every mission (``mission.kmz``)."""

    preset: PresetName = "m3e"
    """Aircraft and camera: "m3e", "m3t" (Mavic 3 Enterprise / Thermal), "m30", "m30t"
    (Matrice 30 / 30T), "m300_h20", "m350_h20", "m350_h20t" (Matrice 300 / 350 RTK with a
    Zenmuse H20 / H20T). Sets the drone and payload enumeration values and the gimbal range
    the photos are checked against. "none": no KMZ is written (a fleet without DJI aircraft,
    whose gimbal may reach past every preset's range)."""
    payload_position_index: int = 0
    """Gimbal port of the camera (``wpml:payloadPositionIndex``): 0 = the main gimbal (on
    M300/M350 the front left port), 1 = front right, 2 = top (M300/M350 only)."""
    speed_m_s: float | None = None
    """Flight speed along the wayline in m/s (``wpml:autoFlightSpeed``), at most 15; None
    takes ``planning.cruise_speed_m_s`` so the flight matches the missions' time estimate."""
    transitional_speed_m_s: float | None = None
    """Speed to the first waypoint and back to a break point in m/s
    (``wpml:globalTransitionalSpeed``, at most 15); None takes the flight speed."""
    finish_action: Literal["goHome", "noAction", "autoLand", "gotoFirstWaypoint"] = "goHome"
    """What the aircraft does after the last waypoint (``wpml:finishAction``): "goHome"
    (return to home), "noAction", "autoLand" (land in place), "gotoFirstWaypoint"."""
    exit_on_rc_lost: Literal["goContinue", "executeLostAction"] = "executeLostAction"
    """On loss of the remote-controller link (``wpml:exitOnRCLost``): "goContinue" (finish the
    wayline) or "executeLostAction" (leave it and do ``rc_lost_action``)."""
    rc_lost_action: Literal["goBack", "landing", "hover"] = "goBack"
    """The RC-lost action (``wpml:executeRCLostAction``): "goBack" (fly to the take-off
    point), "landing" (land in place) or "hover"."""
    fly_to_wayline_mode: Literal["safely", "pointToPoint"] = "safely"
    """How the aircraft reaches the first waypoint (``wpml:flyToWaylineMode``): "safely"
    (climb, then level flight) or "pointToPoint" (straight, climbing). The first waypoint is
    the take-off point above home, so both climb straight up."""
    takeoff_security_height_m: float | None = None
    """Height above the take-off point the aircraft climbs to first, metres
    (``wpml:takeOffSecurityHeight``, 2..1500); None takes ``mission.takeoff_altitude_m``."""
    rth_height_m: float | None = None
    """Return-to-home height above the take-off point in metres (``wpml:globalRTHHeight``);
    None takes the mission's highest waypoint above home, the height of its legs over the
    top, so a return from anywhere on the wayline clears what the mission flew over."""
    settle_s: float = 1.0
    """Hover at each photo after the aircraft turns and the gimbal rotates, before the photo,
    seconds (the ``hover`` action's ``wpml:hoverTime``, > 0)."""
    lens: str = "wide"
    """Lens(es) each photo is stored from (``wpml:payloadLensIndex`` / ``wpml:imageFormat``):
    comma-separated among "wide", "zoom", "ir", "narrow_band", "visible"."""


def preset(cfg: DjiConfig) -> DjiPreset:
    """The :class:`DjiPreset` that ``cfg.preset`` names."""
    return PRESETS[cfg.preset]


def check_dji(
    dji: DjiConfig, src: str, *, cruise_speed_m_s: float, takeoff_altitude_m: float
) -> None:
    """Check values that types cannot, and the values the defaults take from
    ``planning.cruise_speed_m_s`` and ``mission.takeoff_altitude_m``; raise
    :class:`ConfigError` naming the key. Nothing is checked where ``dji.preset`` is "none"
    (no KMZ is written)."""
    if dji.preset == "none":
        return
    if dji.payload_position_index not in (0, 1, 2):
        raise ConfigError(
            f"{src}: dji.payload_position_index = {dji.payload_position_index}: must be 0, 1 "
            "or 2 (DJI WPML wpml:payloadPositionIndex)"
        )
    speed = dji.speed_m_s if dji.speed_m_s is not None else cruise_speed_m_s
    for key, v in (
        ("speed_m_s", speed),
        ("transitional_speed_m_s", dji.transitional_speed_m_s),
    ):
        if v is not None and not 0.0 < v <= MAX_SPEED_M_S:
            unset = key == "speed_m_s" and dji.speed_m_s is None
            raise ConfigError(
                f"{src}: dji.{key} = {v}"
                + (" (from planning.cruise_speed_m_s)" if unset else "")
                + f": must be in (0, {MAX_SPEED_M_S:g}] m/s (DJI WPML waylines.wpml speed "
                "limit); set dji.speed_m_s"
            )
    lo, hi = TAKEOFF_SECURITY_HEIGHT_RANGE_M
    h = dji.takeoff_security_height_m
    given = h is not None
    h = h if h is not None else takeoff_altitude_m
    if not lo <= h <= hi:
        raise ConfigError(
            f"{src}: dji.takeoff_security_height_m = {h}"
            + ("" if given else " (from mission.takeoff_altitude_m)")
            + f": must be in [{lo:g}, {hi:g}] m (DJI WPML wpml:takeOffSecurityHeight)"
        )
    if dji.rth_height_m is not None and dji.rth_height_m <= 0:
        raise ConfigError(f"{src}: dji.rth_height_m = {dji.rth_height_m}: must be > 0")
    if dji.settle_s <= 0:
        raise ConfigError(
            f"{src}: dji.settle_s = {dji.settle_s}: must be > 0 (DJI WPML hover wpml:hoverTime)"
        )
    lenses = [s.strip() for s in dji.lens.split(",")]
    bad = [s for s in lenses if s not in LENSES]
    if bad or not lenses:
        raise ConfigError(
            f"{src}: dji.lens = {dji.lens!r}: {bad[0]!r} is not a lens; use comma-separated "
            f"names among {', '.join(sorted(LENSES))}"
        )
