"""Mission items between our files and MAVSDK's MissionRaw, and the executor's small records.

MissionRaw items are MAVLink MISSION_ITEM_INT: in a global frame x and y are degE7 integers;
:class:`~avr_mission.flight.items.RawItem` keeps degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from mavsdk.plugins.mission_raw import MissionItem as MavMissionItem

from avr_mission import config as cfgmod
from avr_mission.config import Config
from avr_mission.errors import AvrMissionError, MissionValidationError
from avr_mission.flight.items import (
    DO_CHANGE_SPEED,
    GLOBAL_FRAMES,
    MissionFile,
    PlannedPhoto,
    RawItem,
)
from avr_mission.geo import LocalFrame


@dataclass
class LegPlan:
    """A mission to upload: its items and photos (``source_index`` = original photo)."""

    name: str
    items: list[RawItem]
    photos: list[PlannedPhoto]
    from_file: Path | None = None
    """Upload through MAVSDK's QGroundControl importer from this file."""


@dataclass
class ExecutorReport:
    """What the state machine did (the caller turns it into a FlightResult)."""

    outcome: str = "failed"
    states: list[str] = field(default_factory=list)
    retake_rounds: int = 0
    link_outages: list[float] = field(default_factory=list)
    """Length of every link outage, seconds (wall clock)."""
    uploads: list[tuple[str, int, float]] = field(default_factory=list)
    """(leg, item count, upload seconds)."""
    parameters_set: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Vehicle parameters the executor changed: name -> (value before, value flown with)."""
    callback_drops: int = 0
    """Telemetry callbacks MAVSDK dropped during the flight (its "Dropping subscription
    callbacks" warnings)."""


def to_mavsdk(items: list[RawItem]) -> list[MavMissionItem]:
    """MissionRaw items (MISSION_ITEM_INT: degE7 in global frames)."""
    out = []
    for it in items:
        p = it.params
        if it.frame in GLOBAL_FRAMES:
            x, y = round(p[4] * 1e7), round(p[5] * 1e7)
        else:
            x = 0 if math.isnan(p[4]) else int(p[4])
            y = 0 if math.isnan(p[5]) else int(p[5])
        out.append(
            MavMissionItem(
                seq=it.seq,
                frame=it.frame,
                command=it.command,
                current=1 if it.seq == 0 else 0,
                autocontinue=1 if it.autocontinue else 0,
                param1=p[0],
                param2=p[1],
                param3=p[2],
                param4=p[3],
                x=x,
                y=y,
                z=p[6],
                mission_type=0,
            )
        )
    return out


def from_mavsdk(items: list[MavMissionItem]) -> list[RawItem]:
    """Our :class:`RawItem` from MissionRaw items (degE7 back to degrees)."""
    out = []
    for i, m in enumerate(items):
        if m.frame in GLOBAL_FRAMES:
            x, y = m.x / 1e7, m.y / 1e7
        else:
            x, y = float(m.x), float(m.y)
        out.append(
            RawItem(
                seq=i,
                frame=m.frame,
                command=m.command,
                params=(m.param1, m.param2, m.param3, m.param4, x, y, m.z),
                autocontinue=bool(m.autocontinue),
            )
        )
    return out


LEG_TIME_FALLBACK_S = 3600.0
"""A leg's flight time when its items give no estimate."""


def leg_flight_time_s(leg: LegPlan, mission: MissionFile, cfg: Config, frame: LocalFrame) -> float:
    """The flight-time estimate of a leg's items in vehicle seconds: the one the mission checks
    use (:func:`~avr_mission.export.validate.estimated_flight_time_s`), at the leg's own cruise
    speed (its DO_CHANGE_SPEED, as PX4 flies it)."""
    from avr_mission.export.items import MissionItem
    from avr_mission.export.validate import estimated_flight_time_s

    speeds = [it.params[1] for it in leg.items if it.command == DO_CHANGE_SPEED]
    speed = next((v for v in speeds if v > 0), None)
    if speed is not None:
        cfg = cfgmod.replace(cfg, "planning", cruise_speed_m_s=speed)
    t = estimated_flight_time_s(
        [MissionItem(it.command, it.frame, it.params, it.autocontinue) for it in leg.items],
        (mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_amsl_m),
        cfg,
        frame,
    )
    return t if math.isfinite(t) else LEG_TIME_FALLBACK_S


def same_items(a: list[RawItem], b: list[RawItem], where: Path) -> None:
    """The items MAVSDK imported must be the file's items (commands, frames, positions)."""
    if len(a) != len(b):
        raise MissionValidationError(
            f"{where}: MAVSDK imported {len(a)} items, the file has {len(b)}; re-export the mission"
        )
    for x, y in zip(a, b, strict=True):
        same_pos = x.frame not in GLOBAL_FRAMES or (
            abs(x.params[4] - y.params[4]) < 2e-7
            and abs(x.params[5] - y.params[5]) < 2e-7
            and abs(x.params[6] - y.params[6]) < 1e-3
        )
        if x.command != y.command or not same_pos:
            raise MissionValidationError(
                f"{where}: item {x.seq}: MAVSDK imported command "
                f"{x.command} at {x.params[4:7]}, the file says "
                f"{y.command} at {y.params[4:7]}"
            )


def result_name(exc: BaseException) -> str:
    """The MAVSDK result of a failed request, readable ("COMMAND_DENIED", "no answer")."""
    res = getattr(exc, "result", None)
    name = getattr(res, "name", None)
    if name == "TIMEOUT":
        return "no answer from the vehicle (TIMEOUT)"
    return name or str(exc)


def first_error(group: BaseExceptionGroup) -> BaseException:
    for exc in group.exceptions:
        if isinstance(exc, BaseExceptionGroup):
            return first_error(exc)
        if isinstance(exc, AvrMissionError):
            return exc
    return group.exceptions[0]
