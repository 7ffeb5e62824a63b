"""QGC WPL 110 (``.waypoints``) files, as QGroundControl, MAVProxy and pymavlink's ``mavwp``
read them.

Line 0 is the home position (frame 0, AMSL), as every WPL reader expects; mission item k is
line k + 1. Latitudes and longitudes are float degrees (not degE7), NaN is written ``nan``.
"""

from __future__ import annotations

import math
from pathlib import Path

from avr_mission.errors import MissionFormatError
from avr_mission.export.items import FRAME_GLOBAL, MAV_CMD_NAV_WAYPOINT, MissionItem
from avr_mission.fileio import atomic_write_text

HEADER = "QGC WPL 110"


def _fmt(v: float, digits: int) -> str:
    if math.isnan(v):
        return "nan"
    text = f"{v:.{digits}f}".rstrip("0").rstrip(".")
    return "0" if text in ("", "-0") else text


def wpl_text(items: list[MissionItem], home_lat_lon_amsl: tuple[float, float, float]) -> str:
    """The WPL 110 text of a mission: home line, then one line per item."""
    lat, lon, alt = home_lat_lon_amsl
    rows = [
        HEADER,
        f"0\t1\t{FRAME_GLOBAL}\t{MAV_CMD_NAV_WAYPOINT}\t0\t0\t0\t0\t{_fmt(lat, 10)}\t"
        f"{_fmt(lon, 10)}\t{_fmt(alt, 4)}\t1",
    ]
    for seq, it in enumerate(items, start=1):
        p = it.params
        cells = [
            str(seq),
            "0",
            str(it.frame),
            str(it.command),
            *(_fmt(v, 7) for v in p[:4]),
            _fmt(p[4], 10),
            _fmt(p[5], 10),
            _fmt(p[6], 4),
            "1" if it.autocontinue else "0",
        ]
        rows.append("\t".join(cells))
    return "\n".join(rows) + "\n"


def write_wpl(
    path: str | Path, items: list[MissionItem], home_lat_lon_amsl: tuple[float, float, float]
) -> Path:
    """Write a ``.waypoints`` file atomically."""
    return atomic_write_text(path, wpl_text(items, home_lat_lon_amsl))


def read_wpl(path: str | Path) -> tuple[tuple[float, float, float], list[MissionItem]]:
    """Read a WPL 110 file: (home latitude, longitude, AMSL altitude) and the mission items.

    Raises
    ------
    MissionFormatError
        Naming the file and line when it is not WPL 110 or a line is malformed.
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise MissionFormatError(f"{p}: waypoint file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise MissionFormatError(f"{p}: cannot read waypoint file ({exc})") from None
    if not lines or lines[0].strip() != HEADER:
        raise MissionFormatError(f"{p}: line 1: expected '{HEADER}'")
    rows = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip() or line.startswith("#"):
            continue
        cells = line.split()
        if len(cells) != 12:
            raise MissionFormatError(f"{p}: line {n}: expected 12 values, got {len(cells)}")
        try:
            rows.append(
                (int(cells[2]), int(cells[3]), tuple(float(c) for c in cells[4:11]), int(cells[11]))
            )
        except ValueError as exc:
            raise MissionFormatError(f"{p}: line {n}: {exc}") from None
    if not rows:
        raise MissionFormatError(f"{p}: no home line")
    home = rows[0][2]
    items = [
        MissionItem(cmd, frame, (v[0], v[1], v[2], v[3], v[4], v[5], v[6]), bool(ac))
        for frame, cmd, v, ac in rows[1:]
    ]
    return (home[4], home[5], home[6]), items
