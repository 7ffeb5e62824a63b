"""Mission items as the executor sees them: read from a ``.plan``, planned photos, sub-missions.

The executor derives every planned photo from the items it uploads (see
``docs/ARCHITECTURE.md``): the k-th ``IMAGE_START_CAPTURE`` photographs from the position of the
last ``NAV_WAYPOINT`` before it, with the gimbal angles of the last
``DO_GIMBAL_MANAGER_PITCHYAW`` before it. It depends on the file, not on our exporter.

Sub-missions (the in-flight retake, the remainder after a low battery or an abort, ``--resume``)
reuse the planned route's own items, so every segment flown is one the planner checked: views
that need no photo become pass-through waypoints.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Literal

from avr_mission.errors import MissionFormatError, MissionValidationError
from avr_mission.fileio import atomic_write_text
from avr_mission.geo import Origin

NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
NAV_DELAY = 93
DO_CHANGE_SPEED = 178
DO_GIMBAL_MANAGER_PITCHYAW = 1000
DO_GIMBAL_MANAGER_CONFIGURE = 1001
IMAGE_START_CAPTURE = 2000

FRAME_GLOBAL = 0
FRAME_MISSION = 2
FRAME_GLOBAL_RELATIVE_ALT = 3
FRAME_GLOBAL_INT = 5
FRAME_GLOBAL_RELATIVE_ALT_INT = 6
GLOBAL_FRAMES = {
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    FRAME_GLOBAL_INT,
    FRAME_GLOBAL_RELATIVE_ALT_INT,
}
RELATIVE_FRAMES = {FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT}
GIMBAL_FLAG_YAW_LOCK = 16


@dataclass(frozen=True)
class RawItem:
    """One MAVLink mission item. ``params`` are param1..param7; in a global frame param5 and
    param6 are latitude and longitude in degrees (not degE7) and param7 the altitude in metres."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    autocontinue: bool = True

    @property
    def is_global(self) -> bool:
        return self.frame in GLOBAL_FRAMES

    def to_qgc(self, do_jump_id: int) -> dict[str, Any]:
        """As a QGroundControl SimpleItem (NaN written as null, like QGC)."""
        return {
            "type": "SimpleItem",
            "autoContinue": self.autocontinue,
            "command": self.command,
            "doJumpId": do_jump_id,
            "frame": self.frame,
            "params": [None if math.isnan(p) else p for p in self.params],
        }


@dataclass(frozen=True)
class PlannedPhoto:
    """One photo as the mission plans it."""

    index: int
    """k: this is the k-th IMAGE_START_CAPTURE of the mission, from 0."""
    item_index: int
    """seq of the IMAGE_START_CAPTURE item."""
    waypoint_index: int
    """seq of the NAV_WAYPOINT it is taken at."""
    gimbal_index: int | None
    """seq of the DO_GIMBAL_MANAGER_PITCHYAW that aims it, None when there is none."""
    latitude_deg: float
    longitude_deg: float
    alt_m: float
    alt_reference: Literal["relative", "amsl"]
    vehicle_yaw_deg: float | None
    """Vehicle heading at the waypoint, clockwise from north; None when the item leaves it."""
    gimbal_pitch_deg: float | None
    gimbal_yaw_deg: float | None
    gimbal_flags: int
    view_id: int | None
    source_index: int | None = None
    """Index of this photo in the original mission (a sub-mission's photos keep it)."""

    @property
    def original_index(self) -> int:
        """Index of this photo in the original mission (``source_index``, else ``index``)."""
        return self.source_index if self.source_index is not None else self.index

    @property
    def camera_yaw_deg(self) -> float | None:
        """Planned camera heading clockwise from north, from the gimbal flags' meaning."""
        g = 0.0 if self.gimbal_yaw_deg is None else self.gimbal_yaw_deg
        if self.gimbal_flags & GIMBAL_FLAG_YAW_LOCK:
            return g % 360.0
        if self.vehicle_yaw_deg is None:
            return None
        return (self.vehicle_yaw_deg + g) % 360.0

    def to_json(self) -> dict[str, Any]:
        return {
            k: getattr(self, k)
            for k in (
                "index",
                "item_index",
                "waypoint_index",
                "gimbal_index",
                "latitude_deg",
                "longitude_deg",
                "alt_m",
                "alt_reference",
                "vehicle_yaw_deg",
                "gimbal_pitch_deg",
                "gimbal_yaw_deg",
                "gimbal_flags",
                "view_id",
                "source_index",
            )
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> PlannedPhoto:
        return cls(**d)


@dataclass(frozen=True)
class MissionFile:
    """A ``.plan`` as the executor uses it."""

    path: Path
    sha256: str
    items: tuple[RawItem, ...]
    home_lat_deg: float
    home_lon_deg: float
    home_alt_amsl_m: float
    origin: Origin
    """The site origin from the file's ``avrMission.origin``, else the planned home."""
    view_ids: tuple[int, ...] | None
    raw: dict[str, Any]
    """The parsed JSON, to copy into sub-missions."""


def read_mission(path: str | Path) -> MissionFile:
    """Read a QGroundControl ``.plan`` (format version 1, SimpleItems only) for flying.

    Parsing and its checks are :func:`avr_mission.export.qgc.parse_plan`'s; this adds what the
    executor needs: numbered raw items, the file's hash, the site origin, the parsed JSON.

    Raises
    ------
    MissionFormatError
        When the file is missing, not JSON, not a plan, or holds items this executor cannot fly.
    """
    from avr_mission.export.qgc import parse_plan, read_plan_bytes

    p = Path(path)
    data = read_plan_bytes(p)
    qgc = parse_plan(p, data)
    items = tuple(
        RawItem(
            seq=i,
            frame=it.frame,
            command=it.command,
            params=it.params,
            autocontinue=it.autocontinue,
        )
        for i, it in enumerate(qgc.items)
    )
    lat, lon, alt = qgc.home_lat_lon_amsl
    view_ids = qgc.meta.get("photoViewIds")
    origin_json = qgc.meta.get("origin")
    try:
        origin = (
            Origin.from_json(origin_json)
            if isinstance(origin_json, dict)
            else Origin(lat, lon, alt)
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise MissionFormatError(f"{p}: avrMission.origin is malformed ({exc!r})") from None
    return MissionFile(
        path=p,
        sha256=hashlib.sha256(data).hexdigest(),
        items=items,
        home_lat_deg=lat,
        home_lon_deg=lon,
        home_alt_amsl_m=alt,
        origin=origin,
        view_ids=tuple(int(v) for v in view_ids) if isinstance(view_ids, list) else None,
        raw=json.loads(data),
    )


def planned_photos(
    items: tuple[RawItem, ...] | list[RawItem],
    view_ids: tuple[int, ...] | list[int] | None = None,
    where: str = "mission",
) -> list[PlannedPhoto]:
    """Every photo the items take, in order (see the module docstring).

    Raises
    ------
    MissionValidationError
        For a capture with no waypoint before it, or one that asks for more than one image.
    """
    photos: list[PlannedPhoto] = []
    waypoint: RawItem | None = None
    gimbal: RawItem | None = None
    for it in items:
        if it.command in (NAV_WAYPOINT, NAV_TAKEOFF):
            waypoint = it
        elif it.command == DO_GIMBAL_MANAGER_PITCHYAW:
            gimbal = it
        elif it.command == IMAGE_START_CAPTURE:
            if waypoint is None:
                raise MissionValidationError(
                    f"{where}: item {it.seq}: IMAGE_START_CAPTURE before "
                    "any waypoint; a photo needs a position"
                )
            if it.params[2] != 1:
                raise MissionValidationError(
                    f"{where}: item {it.seq}: IMAGE_START_CAPTURE asks "
                    f"for {it.params[2]:g} images; the executor confirms "
                    "single photos (param3 = 1)"
                )
            k = len(photos)
            vid = view_ids[k] if view_ids is not None and k < len(view_ids) else None
            yaw = waypoint.params[3]
            photos.append(
                PlannedPhoto(
                    index=k,
                    item_index=it.seq,
                    waypoint_index=waypoint.seq,
                    gimbal_index=gimbal.seq if gimbal is not None else None,
                    latitude_deg=waypoint.params[4],
                    longitude_deg=waypoint.params[5],
                    alt_m=waypoint.params[6],
                    alt_reference="relative" if waypoint.frame in RELATIVE_FRAMES else "amsl",
                    vehicle_yaw_deg=None if math.isnan(yaw) else yaw % 360.0,
                    gimbal_pitch_deg=None
                    if gimbal is None or math.isnan(gimbal.params[0])
                    else gimbal.params[0],
                    gimbal_yaw_deg=None
                    if gimbal is None or math.isnan(gimbal.params[1])
                    else gimbal.params[1],
                    gimbal_flags=0
                    if gimbal is None or math.isnan(gimbal.params[4])
                    else int(gimbal.params[4]),
                    view_id=vid,
                    source_index=k,
                )
            )
    if view_ids is not None and len(view_ids) != len(photos):
        raise MissionValidationError(
            f"{where}: avrMission.photoViewIds lists {len(view_ids)} "
            f"views but the items take {len(photos)} photos; export "
            "the mission again"
        )
    return photos


def check_items(items: tuple[RawItem, ...], where: str, max_items: int = 65535) -> None:
    """The executor's own checks before an upload (the exporter's validator runs too).

    Raises
    ------
    MissionValidationError
        Naming the item and the rule.
    """
    if not items:
        raise MissionValidationError(f"{where}: the mission has no items")
    if len(items) > max_items:
        raise MissionValidationError(
            f"{where}: {len(items)} items, more than "
            f"mission.max_items = {max_items}; split the mission"
        )
    for it in items:
        if it.is_global and it.command in (NAV_WAYPOINT, NAV_TAKEOFF):
            lat, lon, alt = it.params[4], it.params[5], it.params[6]
            if not (-90 <= lat <= 90 and -180 <= lon <= 180) or math.isnan(alt):
                raise MissionValidationError(
                    f"{where}: item {it.seq}: position ({lat}, {lon}, "
                    f"{alt}) is not a valid latitude/longitude/altitude"
                )
        if it.frame not in GLOBAL_FRAMES | {FRAME_MISSION}:
            raise MissionValidationError(
                f"{where}: item {it.seq}: frame {it.frame} is not supported (use 0, 2, 3, 5 or 6)"
            )
    if not any(it.command in (NAV_RETURN_TO_LAUNCH, NAV_LAND) for it in items):
        raise MissionValidationError(
            f"{where}: the mission never returns or lands; it must "
            "end with NAV_RETURN_TO_LAUNCH or NAV_LAND"
        )


# ---------------------------------------------------------------- sub-missions


def _renumber(items: list[RawItem]) -> list[RawItem]:
    return [replace(it, seq=i) for i, it in enumerate(items)]


def _pass_through(it: RawItem) -> RawItem:
    """A view waypoint flown past without stopping (no hold, heading left to the autopilot)."""
    p = it.params
    return replace(it, params=(0.0, p[1], p[2], math.nan, p[4], p[5], p[6]))


def _is_arrive(it: RawItem, waypoint: RawItem) -> bool:
    """``it`` is the arrive waypoint of ``waypoint``: the same place and heading, no hold."""
    return (
        it.command == NAV_WAYPOINT
        and it.frame == waypoint.frame
        and (math.isnan(it.params[0]) or it.params[0] == 0.0)
        and all(
            abs(a - b) <= 1e-9 or (math.isnan(a) and math.isnan(b))
            for a, b in zip(it.params[3:], waypoint.params[3:], strict=True)
        )
    )


def _split(
    items: tuple[RawItem, ...], photos: list[PlannedPhoto]
) -> tuple[list[RawItem], list[RawItem], list[RawItem]]:
    """(header before the first photo block, route body, tail after the last capture)."""
    first = photos[0]
    start = min(
        first.waypoint_index,
        first.gimbal_index if first.gimbal_index is not None else first.waypoint_index,
    )
    # the route's waypoints before the first view (transits from home) belong to the body
    head_end = start
    while head_end > 0 and items[head_end - 1].command in (NAV_WAYPOINT,):
        head_end -= 1
    end = photos[-1].item_index + 1
    tail = [it for it in items[end:] if it.command != NAV_WAYPOINT]
    return list(items[:head_end]), list(items[head_end:end]), tail


def route_with_photos(
    items: tuple[RawItem, ...],
    photos: list[PlannedPhoto],
    wanted: set[int],
    in_air: bool = False,
    reverse: bool = False,
    settle_s: float = 0.0,
) -> tuple[list[RawItem], list[PlannedPhoto]]:
    """A mission along the planned route that photographs only the photos in ``wanted``.

    Parameters
    ----------
    items, photos
        The original mission and its planned photos.
    wanted
        Indices (``PlannedPhoto.index``) of the photos to take.
    in_air
        Start in the air: no take-off item (the retake flown before landing).
    reverse
        Fly the route backwards from its end to the earliest wanted photo (the retake: the
        vehicle is at the end of the route), else forwards from the start to the last wanted
        photo (remainder, resume).
    settle_s
        When > 0, every wanted photo is made to settle: one without a NAV_DELAY right after its
        capture gets one of this many seconds (PX4 fires the trigger up to 0.36 s after the
        capture item while already heading for the next item); its waypoint holds at least
        this long (the retake comes from the other side: PX4 runs the hold from the moment
        the position is reached, so a turn the mission did not have eats it); and one whose
        waypoint has no arrive waypoint before it (an older export) gets one, a copy without
        hold, so the hold runs after the turn (docs/ARCHITECTURE.md: arrive, then settle).

    Returns
    -------
    items, photos
        The new mission's items (renumbered from 0) and its photos, in flight order, each with
        the ``view_id`` of the original view.
    """
    if not wanted:
        raise ValueError("no photo wanted")
    header, body, tail = _split(items, photos)
    if in_air:
        header = [it for it in header if it.command != NAV_TAKEOFF]
    owner_of: dict[int, PlannedPhoto] = {}
    settle_of: dict[int, int] = {}
    arrive_of: dict[int, int] = {}
    for ph in photos:
        for seq in (ph.gimbal_index, ph.waypoint_index, ph.item_index):
            if seq is not None:
                owner_of[seq] = ph
        before = ph.waypoint_index - 1
        if before >= 0 and _is_arrive(items[before], items[ph.waypoint_index]):
            owner_of[before] = ph
            arrive_of[ph.index] = before
        nxt = ph.item_index + 1
        if nxt < len(items) and items[nxt].command == NAV_DELAY and nxt < photos[-1].item_index:
            owner_of[nxt] = ph  # the settle delay after the capture belongs to the photo
            settle_of[ph.index] = nxt
    # stops: a transit waypoint, or one view's [gimbal, waypoint, capture]
    stops: list[tuple[PlannedPhoto | None, list[RawItem]]] = []
    pre: list[RawItem] = []
    blocks: dict[int, list[RawItem]] = {}
    for it in body:
        owner = owner_of.get(it.seq)
        if owner is not None:
            if owner.index not in blocks:
                blocks[owner.index] = pre
                pre = []
                stops.append((owner, blocks[owner.index]))
            blocks[owner.index].append(it)
        elif it.command == NAV_WAYPOINT:
            stops.append((None, [*pre, it]))
            pre = []
        else:
            pre.append(it)
    tail = pre + tail

    def emit(ph: PlannedPhoto | None, blk: list[RawItem]) -> list[RawItem]:
        if ph is None:
            return blk
        if ph.index in wanted:
            if settle_s <= 0:
                return blk
            out = list(blk)
            if ph.index not in settle_of:
                at = next(i for i, it in enumerate(out) if it.seq == ph.item_index) + 1
                delay = RawItem(
                    seq=-1,
                    frame=FRAME_MISSION,
                    command=NAV_DELAY,
                    params=(settle_s, -1.0, -1.0, -1.0, 0.0, 0.0, 0.0),
                )
                out.insert(at, delay)
            at = next(i for i, it in enumerate(out) if it.seq == ph.waypoint_index)
            wp = out[at]
            p = wp.params
            if not (math.isfinite(p[0]) and p[0] >= settle_s):
                out[at] = replace(wp, params=(settle_s, *p[1:]))
            if ph.index not in arrive_of:
                out.insert(at, replace(wp, seq=-1, params=(0.0, *p[1:])))
            return out
        own = {ph.gimbal_index, ph.item_index, settle_of.get(ph.index), arrive_of.get(ph.index)}
        return [
            _pass_through(it) if it.seq == ph.waypoint_index else it
            for it in blk
            if it.seq not in own
        ]

    first = min(wanted)
    last = max(wanted)
    pos = {ph.index: i for i, (ph, _) in enumerate(stops) if ph is not None}
    route = list(reversed(stops[pos[first] :])) if reverse else stops[: pos[last] + 1]
    new_items = _renumber(header + [it for ph, blk in route for it in emit(ph, blk)] + tail)
    new_photos = planned_photos(new_items)
    order = sorted(wanted, reverse=reverse)
    mapped = [
        replace(p, view_id=photos[o].view_id, source_index=photos[o].source_index)
        for p, o in zip(new_photos, order, strict=True)
    ]
    return new_items, mapped


def write_mission(
    path: str | Path,
    source: MissionFile,
    items: list[RawItem],
    photos: list[PlannedPhoto],
    kind: str,
) -> Path:
    """Write ``items`` as a ``.plan`` beside the original's settings (home, origin, fence)."""
    raw = json.loads(json.dumps(source.raw))
    raw["mission"]["items"] = [it.to_qgc(i + 1) for i, it in enumerate(items)]
    avr = raw.get("avrMission") if isinstance(raw.get("avrMission"), dict) else {}
    avr = dict(avr)
    avr["photoViewIds"] = [p.view_id for p in photos]
    avr["derivedFrom"] = {
        "path": str(source.path),
        "sha256": source.sha256,
        "kind": kind,
        "sourcePhotoIndex": [p.source_index for p in photos],
    }
    avr.setdefault("origin", source.origin.to_json())
    raw["avrMission"] = avr
    return atomic_write_text(path, json.dumps(raw, indent=2, allow_nan=False) + "\n")
