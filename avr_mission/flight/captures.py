"""Confirmed photos: each CAMERA_IMAGE_CAPTURED matched to its planned view, with its errors.

A capture is matched within the mission leg being flown (the mission, a retake, a resume) to
the not yet photographed planned photo that is nearest to where it was taken, preferring those
whose capture item the mission is at (``MISSION_CURRENT``), so a dropped trigger does not shift
the photos after it. Its gimbal error is the angle between the planned and the flown optical
axes. A photo further than the tolerance from its pose counts as missed.

Its position error is measured in the mission's own frame. For relative-altitude items that is
the height above the home the vehicle flies them against: the captured AMSL altitude minus the
home the vehicle reports (HOME_POSITION, :attr:`PhotoTracker.home_amsl_m`, kept current by the
executor). PX4 sets that home from its GPS at arming and again at take-off, and it wanders by
+-0.5 m from the planned home (the recorded flight: 487.55 m against 488.0 m planned), so a
photo judged against the plan's home reads 0.45 m low although PX4 flew it right. The message's
own ``relative_alt`` is not used: PX4 v1.15 puts its distance to the ground there.

Two kinds of source report photos. PX4 itself (compid 1) puts the commanded gimbal angles into
the capture's quaternion and applies the yaw relative to the vehicle (``DEPENDENCIES.md``), so
the camera heading is the vehicle heading at the capture plus that yaw. A MAVLink camera
(compid 100-105) reports its own earth-frame attitude, as the camera protocol defines ``q``.
Where both report a photo, the first report is judged and the second is an "extra", except
where a camera's report finds good a photo the autopilot's had off: its attitude is measured,
where the autopilot's is reconstructed from attitude samples that a vehicle still swinging
about its waypoint yaw outruns. The second report is paired with the first, not matched
afresh: views closer together than the tolerance (greedy view selection's, 1 m apart) would
otherwise take it for the next view's photo. The pair is the other source's recent report
nearest in ``time_utc`` (within :data:`PAIR_S`), else, where a clock is missing or off, the
nearest in position (within :data:`PAIR_M`).

Another photo of a view (not the other source's report of the same photo) is judged as a photo
of its own while the view has no good one; once it has, it is an "extra". Real PX4 takes a
view again after a pause: a paused mission continued goes back to the position item before
the pause and replays the cached capture item beside the capture item itself, two photos
within 52 ms, after the executor had judged the first photo off and moved on (the 149-photo
flight of issue 24: both good, never credited).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from avr_mission.flight.items import PlannedPhoto
from avr_mission.flight.link import camera_matrix_enu, look_enu, matrix_to_quat
from avr_mission.geo import LocalFrame

WINDOW_BEHIND = 3
"""A capture may arrive while MISSION_CURRENT is up to this many items past its capture item."""
WINDOW_AHEAD = 1
WINDOW_PENALTY_M = 1000.0
GIMBAL_TOLERANCE_DEG = 2.0
"""A photo aimed further than this from its planned optical axis counts as missed."""
PAIR_S = 0.3
"""Two sources' reports this close in ``time_utc`` (seconds) can be of one photo: the two of one
trigger lie a millisecond apart in the simulation, the next trigger a second or more of vehicle
time later (at a speed factor of 20, 0.2 s: the nearest is taken)."""
PAIR_M = 0.5
"""Without comparable clocks, two sources' reports this close together (metres) are of one
photo; the two of one trigger lie 0.1-0.7 m apart in the simulation (the autopilot's estimate
against the camera's true position), two views a metre or more."""
PAIR_LOOKBACK = 6
"""The other source's report of a photo is among the latest this many captures."""


def quat_to_euler_deg(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees, aerospace ZYX convention."""
    roll = math.degrees(math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))))
    yaw = math.degrees(math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)))
    return roll, pitch, yaw


def axis_angle_deg(
    yaw_a: float | None, pitch_a: float, yaw_b: float | None, pitch_b: float
) -> float:
    """Angle between two optical axes; without a planned heading only the pitch counts."""
    if yaw_a is None or yaw_b is None:
        return abs(pitch_a - pitch_b)
    c = float(np.clip(look_enu(yaw_a, pitch_a) @ look_enu(yaw_b, pitch_b), -1.0, 1.0))
    return math.degrees(math.acos(c))


def camera_report_fields(
    system_id: int, component_id: int, fields: dict[str, Any]
) -> dict[str, Any] | None:
    """One CAMERA_IMAGE_CAPTURED as ``/camera/image_captured`` logs it (values as transmitted).

    None when the decoded message lacks a position or its quaternion.
    """
    try:
        q = [float(v) for v in fields["q"]]
        return {
            "system_id": int(system_id),
            "component_id": int(component_id),
            "image_index": int(fields.get("image_index", -1)),
            "camera_id": int(fields.get("camera_id", 0)),
            "time_boot_ms": int(fields.get("time_boot_ms", 0)),
            "time_utc_us": int(fields.get("time_utc", 0)),
            "lat_e7": int(fields["lat"]),
            "lon_e7": int(fields["lon"]),
            "alt_mm": int(fields["alt"]),
            "relative_alt_mm": int(fields.get("relative_alt", 0)),
            "q": q,
            "capture_result": int(fields.get("capture_result", 1)),
            "file_url": str(fields.get("file_url") or ""),
        }
    except (KeyError, TypeError, ValueError):
        return None


@dataclass
class Capture:
    """One confirmed photo, as written to ``/camera/capture``."""

    t_ns: int
    capture_index: int
    image_index: int
    component_id: int
    time_boot_ms: int | None
    leg: str
    planned_photo: int | None
    """Index of the planned photo in the original mission (None: matched nothing)."""
    view_id: int | None
    latitude_deg: float
    longitude_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    position_enu_m: list[float]
    camera_orientation_enu: dict[str, float]
    gimbal_pitch_deg: float
    gimbal_yaw_deg: float
    camera_yaw_deg: float | None
    vehicle_yaw_deg: float | None
    position_error_m: float | None
    gimbal_error_deg: float | None
    status: str
    """"ok", "off" (further than the tolerance from its pose, or aimed wrong) or "extra"."""
    image_file: str

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out.pop("t_ns")
        return out


@dataclass
class Leg:
    """A mission being flown: its name and its planned photos (``source_index`` = original)."""

    name: str
    photos: list[PlannedPhoto]


class PhotoTracker:
    """Which planned photos are confirmed, over every leg of a flight (and earlier flights).

    Parameters
    ----------
    photos
        The original mission's planned photos.
    frame
        The local frame of the flight log.
    planned_home_amsl_m
        Planned home altitude, used until the vehicle reports its home (then set
        :attr:`home_amsl_m` to the reported one).
    tolerance_m, gimbal_tolerance_deg
        A capture further than this from its pose, or aimed further off, is "off".
    already_taken
        Original photo indices confirmed by earlier flights (``--resume``).
    """

    def __init__(
        self,
        photos: list[PlannedPhoto],
        frame: LocalFrame,
        planned_home_amsl_m: float,
        tolerance_m: float,
        gimbal_tolerance_deg: float = GIMBAL_TOLERANCE_DEG,
        already_taken: set[int] | None = None,
    ) -> None:
        self.photos = photos
        self.frame = frame
        self._home_amsl_m = float(planned_home_amsl_m)
        self.tolerance_m = tolerance_m
        self.gimbal_tolerance_deg = gimbal_tolerance_deg
        self.previously_taken = set(already_taken or ())
        self.ok: set[int] = set()
        self.off: set[int] = set()
        self.captures: list[Capture] = []
        self.leg = Leg("mission", photos)
        self._leg_done: set[int] = set()
        self._seen: set[tuple[int, int]] = set()
        self._paired: set[int] = set()
        self._utc_us: dict[int, int] = {}
        """capture_index -> its report's ``time_utc`` (0 and absent: unknown)."""
        self._matched: dict[int, PlannedPhoto] = {}
        """capture_index -> the leg photo the capture was matched to (or is a report of)."""
        self._planned_cache: tuple[float, str, np.ndarray] | None = None

    @property
    def home_amsl_m(self) -> float:
        """Home altitude AMSL that relative altitudes are measured from, metres."""
        return self._home_amsl_m

    @home_amsl_m.setter
    def home_amsl_m(self, value: float) -> None:
        self._home_amsl_m = float(value)
        self._planned_cache = None

    def start_leg(self, leg: Leg) -> None:
        self.leg = leg
        self._leg_done = set()
        self._planned_cache = None

    def _leg_planned_enu(self) -> np.ndarray:
        """(n, 3) float, ENU metres: the current leg's planned photo positions (cached, so a
        capture costs one vectorised conversion, not one per photo)."""
        key = (self._home_amsl_m, self.leg.name)
        if self._planned_cache is None or self._planned_cache[:2] != key:
            lla = np.array(
                [
                    [
                        p.latitude_deg,
                        p.longitude_deg,
                        p.alt_m + (self._home_amsl_m if p.alt_reference == "relative" else 0.0),
                    ]
                    for p in self.leg.photos
                ],
                dtype=np.float64,
            ).reshape(-1, 3)
            enu = self.frame.latlon_amsl_to_enu(lla) if len(lla) else np.zeros((0, 3))
            self._planned_cache = (*key, enu)
        return self._planned_cache[2]

    @property
    def confirmed(self) -> set[int]:
        """Original photo indices with a good photo (this flight or earlier ones)."""
        return self.ok | self.previously_taken

    @property
    def missing(self) -> list[int]:
        """Original photo indices still without a good photo, in mission order."""
        done = self.confirmed
        return [p.index for p in self.photos if p.index not in done]

    def leg_pending(self) -> list[PlannedPhoto]:
        """Photos of the current leg without any capture in this leg yet."""
        return [p for p in self.leg.photos if p.index not in self._leg_done]

    def leg_missing(self) -> list[PlannedPhoto]:
        """Photos of the current leg without a good photo (none, or only off ones)."""
        done = self.confirmed
        return [p for p in self.leg.photos if p.original_index not in done]

    def is_duplicate(self, component_id: int, image_index: int) -> bool:
        return (component_id, image_index) in self._seen

    def _partner(self, component_id: int, pos_enu: np.ndarray, utc_us: int) -> Capture | None:
        """The other source's report of the photo this one reports: of the latest captures of
        this leg from another component, not yet paired, the nearest in ``time_utc`` within
        :data:`PAIR_S`, else the nearest in position within :data:`PAIR_M`."""
        others = [
            c
            for c in self.captures[-PAIR_LOOKBACK:]
            if c.leg == self.leg.name
            and c.component_id != component_id
            and c.capture_index not in self._paired
        ]
        timed = [
            (abs(self._utc_us[c.capture_index] - utc_us) / 1e6, c)
            for c in others
            if utc_us and self._utc_us.get(c.capture_index)
        ]
        near = [(float(np.linalg.norm(np.asarray(c.position_enu_m) - pos_enu)), c) for c in others]
        for pairs, limit in ((timed, PAIR_S), (near, PAIR_M)):
            within = [(d, c.capture_index, c) for d, c in pairs if d <= limit]
            if within:
                return min(within)[2]
        return None

    def add(
        self,
        t_ns: int,
        component_id: int,
        fields: dict[str, Any],
        mission_current: int,
        heading_deg: float | None,
        gimbal_fallback: tuple[float, float] | None = None,
        q_is_earth: bool = False,
    ) -> Capture:
        """Match one CAMERA_IMAGE_CAPTURED (its decoded ``fields``) and record it.

        ``gimbal_fallback`` is (pitch_deg, yaw_deg relative to the nose) from the gimbal stream,
        used when the message carries no quaternion. ``q_is_earth``: the quaternion is the
        camera's earth-frame attitude (a camera component), not PX4's commanded gimbal angles.
        """
        image_index = int(fields.get("image_index", -1))
        self._seen.add((component_id, image_index))
        lat = float(fields["lat"]) / 1e7
        lon = float(fields["lon"]) / 1e7
        alt_amsl = float(fields["alt"]) / 1000.0
        alt_rel = alt_amsl - self._home_amsl_m  # not fields["relative_alt"] (see the module)
        q = fields.get("q") or [math.nan] * 4
        if all(isinstance(v, int | float) and math.isfinite(v) for v in q) and any(q):
            _, g_pitch, g_yaw = quat_to_euler_deg(*[float(v) for v in q])
        elif gimbal_fallback is not None:
            g_pitch, g_yaw = gimbal_fallback
        else:
            g_pitch, g_yaw = math.nan, math.nan
        if q_is_earth and not math.isnan(g_yaw):
            cam_yaw: float | None = g_yaw % 360.0
            g_yaw = (
                (g_yaw - heading_deg + 180.0) % 360.0 - 180.0
                if heading_deg is not None
                else math.nan
            )
        elif heading_deg is None or math.isnan(g_yaw):
            cam_yaw = None
        else:
            cam_yaw = (heading_deg + g_yaw) % 360.0
        pos_enu = self.frame.latlon_amsl_to_enu([lat, lon, alt_amsl])[0]
        r = camera_matrix_enu(
            cam_yaw if cam_yaw is not None else 0.0, 0.0 if math.isnan(g_pitch) else g_pitch
        )
        cw, cx, cy, cz = matrix_to_quat(r)
        best, best_err, best_score = None, math.inf, math.inf
        dup, dup_err = None, math.inf
        errs = np.linalg.norm(self._leg_planned_enu() - pos_enu, axis=1)
        for p, err_np in zip(self.leg.photos, errs, strict=True):
            err = float(err_np)
            if p.index in self._leg_done:
                if err < dup_err:
                    dup, dup_err = p, err
                continue
            in_window = (
                mission_current < 0
                or p.item_index - WINDOW_AHEAD <= mission_current <= p.item_index + WINDOW_BEHIND
            )
            score = err + (0.0 if in_window else WINDOW_PENALTY_M)
            if score < best_score:
                best, best_err, best_score = p, err, score
        success = int(fields.get("capture_result", 1)) == 1

        def judged(p: PlannedPhoto, err: float) -> tuple[float | None, bool]:
            """(gimbal error, good) of this report as a photo of ``p``."""
            g_err = None
            if p.gimbal_pitch_deg is not None and not math.isnan(g_pitch):
                g_err = axis_angle_deg(p.camera_yaw_deg, p.gimbal_pitch_deg, cam_yaw, g_pitch)
            good = err <= self.tolerance_m and (g_err is None or g_err <= self.gimbal_tolerance_deg)
            return g_err, good and success

        duplicate_of = None
        utc_us = int(fields.get("time_utc") or 0)
        self._utc_us[len(self.captures)] = utc_us
        partner = self._partner(component_id, pos_enu, utc_us)
        twin = None if partner is None else self._matched.get(partner.capture_index)
        if partner is not None:
            self._paired |= {partner.capture_index, len(self.captures)}
        if twin is not None:  # the other source's report of this photo came first
            dup, dup_err = twin, float(errs[self.leg.photos.index(twin)])
        elif dup_err > self.tolerance_m or best_err <= self.tolerance_m:
            dup = None
        if dup is not None:
            # a second report of a view this leg already has a photo of
            best, duplicate_of = None, dup
            if twin is None and dup.original_index not in self.confirmed:
                # another photo of a view without a good one yet, not the other source's report
                # of the same photo: PX4 takes the view again when a paused mission continues
                # (it goes back to the position item before the pause and replays the capture
                # item beside running it again), and fires twice at times. It is judged.
                best, best_err, duplicate_of = dup, dup_err, None
            elif q_is_earth and dup.original_index in self.off and judged(dup, dup_err)[1]:
                # the camera's own attitude of a photo the autopilot's report had off: that
                # was the vehicle heading (interpolated between attitude samples) plus the
                # commanded gimbal angles; the camera's is measured, and it decides
                best, best_err, duplicate_of = dup, dup_err, None
        gimbal_err = None
        status = "extra"
        source = None
        view_id = None
        if best is not None:
            self._leg_done.add(best.index)
            source = best.original_index
            view_id = best.view_id
            gimbal_err, good = judged(best, best_err)
            status = "ok" if good else "off"
            if status == "ok":
                self.ok.add(source)
                self.off.discard(source)
            elif source not in self.ok:
                self.off.add(source)
        elif duplicate_of is not None:
            source = duplicate_of.original_index
            view_id = duplicate_of.view_id
        matched = best if best is not None else duplicate_of
        if matched is not None:
            self._matched[len(self.captures)] = matched
        boot = fields.get("time_boot_ms")
        cap = Capture(
            t_ns=t_ns,
            capture_index=len(self.captures),
            image_index=image_index,
            component_id=component_id,
            time_boot_ms=None if boot is None else int(boot),
            leg=self.leg.name,
            planned_photo=source,
            view_id=view_id,
            latitude_deg=lat,
            longitude_deg=lon,
            alt_amsl_m=alt_amsl,
            alt_rel_m=alt_rel,
            position_enu_m=[float(v) for v in pos_enu],
            camera_orientation_enu={"x": cx, "y": cy, "z": cz, "w": cw},
            gimbal_pitch_deg=g_pitch,
            gimbal_yaw_deg=g_yaw,
            camera_yaw_deg=cam_yaw,
            vehicle_yaw_deg=heading_deg,
            position_error_m=best_err
            if best is not None
            else (dup_err if duplicate_of is not None else None),
            gimbal_error_deg=gimbal_err,
            status=status,
            image_file=str(fields.get("file_url") or ""),
        )
        self.captures.append(cap)
        return cap
