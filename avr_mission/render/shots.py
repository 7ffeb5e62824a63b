"""Shots: what one photo is rendered from, derived only from values that end up in the log.

A photo is rendered from the camera component's CAMERA_IMAGE_CAPTURED (compid 100): its
position (1e-7 deg, mm, the true one in simulation) and ``q`` (float32, the camera's attitude
in the NED earth frame), exactly as transmitted. The tags written into the JPEG use the same
report (capture time, camera attitude) and the autopilot's report of the same photo (compid 1:
the estimated position, the prior a real flight has). The capture hook rebuilds those reports
from the simulator's capture record (:func:`reports_from_capture`), ``render`` reads them from
``/camera/image_captured`` (:func:`shots_from_log`): one derivation, so the two give the same
bytes.
"""

from __future__ import annotations

import math
import struct
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from avr_mission.flight.captures import quat_to_euler_deg
from avr_mission.flight.link import matrix_to_quat, quat_to_matrix
from avr_mission.geo import LocalFrame
from avr_mission.render.camera import (
    ENU_FROM_NED,
    FRD_FROM_CV,
    CameraPose,
    quat_ned_to_r_enu_from_cam,
    yaw_pitch_roll_deg,
)
from avr_mission.render.photo import PhotoTags

CAMERA_COMPIDS = (100, 105)
AUTOPILOT_COMPID = 1
CV_FROM_FLU_COLUMNS = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
"""(3, 3) camera body FLU (x forward, y left, z up) from OpenCV, as ``/camera/capture``'s
``camera_orientation_enu`` is given in FLU."""


def photo_name(image_index: int) -> str:
    """``IMG_00001.jpg`` for the camera's image_index 0."""
    return f"IMG_{image_index + 1:05d}.jpg"


@dataclass(frozen=True)
class CameraReport:
    """One CAMERA_IMAGE_CAPTURED, values as transmitted."""

    component_id: int
    image_index: int
    time_boot_ms: int
    time_utc_us: int
    lat_e7: int
    lon_e7: int
    alt_mm: int
    relative_alt_mm: int
    q: tuple[float, float, float, float]
    """(w, x, y, z) float32 values."""

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CameraReport:
        """From a ``/camera/image_captured`` message."""
        q = tuple(float(np.float32(v if v is not None else math.nan)) for v in d["q"])
        return cls(
            int(d["component_id"]),
            int(d["image_index"]),
            int(d.get("time_boot_ms") or 0),
            int(d.get("time_utc_us") or 0),
            int(d["lat_e7"]),
            int(d["lon_e7"]),
            int(d["alt_mm"]),
            int(d.get("relative_alt_mm") or 0),
            q,  # type: ignore[arg-type]
        )

    @classmethod
    def from_message(cls, component_id: int, msg: Any) -> CameraReport:
        """From a pymavlink CAMERA_IMAGE_CAPTURED, quantised as its wire format does."""
        q = struct.unpack("<4f", struct.pack("<4f", *msg.q))
        return cls(
            component_id,
            int(msg.image_index),
            int(msg.time_boot_ms),
            int(msg.time_utc),
            int(msg.lat),
            int(msg.lon),
            int(msg.alt),
            int(msg.relative_alt),
            (float(q[0]), float(q[1]), float(q[2]), float(q[3])),
        )

    @property
    def is_camera(self) -> bool:
        return CAMERA_COMPIDS[0] <= self.component_id <= CAMERA_COMPIDS[1]

    @property
    def latlon_amsl(self) -> tuple[float, float, float]:
        return (self.lat_e7 / 1e7, self.lon_e7 / 1e7, self.alt_mm / 1000.0)

    def to_json(self) -> dict[str, Any]:
        d = asdict(self)
        d["q"] = list(self.q)
        return d


@dataclass(frozen=True)
class Shot:
    """One photo to render: the report it is rendered from and the autopilot's (the prior)."""

    name: str
    render: CameraReport
    """The camera component's report (or the autopilot's, when no camera reported)."""
    prior: CameraReport | None
    """The autopilot's report of the same photo (same ``time_boot_ms``), when there is one."""

    def pose(self, frame: LocalFrame) -> CameraPose:
        """The camera pose the photo is rendered from (ENU of ``frame``)."""
        position = frame.latlon_amsl_to_enu(self.render.latlon_amsl)[0]
        if self.render.is_camera:
            r = quat_ned_to_r_enu_from_cam(self.render.q)
        else:
            r = _r_from_autopilot(self.render)
        return CameraPose.from_arrays(position, r)

    def tags(self, frame: LocalFrame, focal_mm: float, sensor_width_mm: float) -> PhotoTags:
        """EXIF / XMP content: the prior's position, the camera's time and attitude."""
        gps = self.prior if self.prior is not None else self.render
        lat, lon, amsl = gps.latlon_amsl
        yaw, pitch, roll = yaw_pitch_roll_deg(self.pose(frame).rotation)
        flight_yaw = None
        if self.prior is not None and self.render.is_camera:
            # PX4's q carries the gimbal yaw relative to the nose (DEPENDENCIES.md)
            rel_yaw = quat_to_euler_deg(*self.prior.q)[2]
            flight_yaw = (yaw - rel_yaw) % 360.0
        t_us = self.render.time_utc_us or (self.prior.time_utc_us if self.prior else 0)
        return PhotoTags(
            latitude_deg=lat,
            longitude_deg=lon,
            alt_amsl_m=amsl,
            alt_rel_m=gps.relative_alt_mm / 1000.0,
            t_utc_us=t_us,
            focal_mm=focal_mm,
            sensor_width_mm=sensor_width_mm,
            camera_yaw_deg=yaw,
            camera_pitch_deg=pitch,
            camera_roll_deg=roll,
            vehicle_yaw_deg=flight_yaw,
        )


def _r_from_autopilot(report: CameraReport) -> NDArray[np.float64]:
    """PX4's own report: q is the commanded gimbal (pitch, yaw relative to the nose), so
    without the heading only the pitch is known; the yaw is taken as given."""
    roll, pitch, yaw = quat_to_euler_deg(*report.q)
    from avr_mission.render.camera import r_enu_from_cam_yaw_pitch_roll

    return r_enu_from_cam_yaw_pitch_roll(yaw, pitch, roll)


def report_from_capture_entry(entry: dict[str, Any]) -> CameraReport:
    """A report rebuilt from a ``/camera/capture`` entry (logs without the raw channel)."""
    o = entry.get("camera_orientation_enu") or {}
    r_enu_flu = quat_to_matrix(
        float(o.get("w", 1.0)), float(o.get("x", 0.0)), float(o.get("y", 0.0)), float(o["z"])
    )
    r_ned_frd = ENU_FROM_NED.T @ (r_enu_flu @ CV_FROM_FLU_COLUMNS) @ FRD_FROM_CV.T
    q = matrix_to_quat(r_ned_frd)
    return CameraReport(
        component_id=100 if CAMERA_COMPIDS[0] <= int(entry["component_id"]) else 1,
        image_index=int(entry["image_index"]),
        time_boot_ms=int(entry.get("time_boot_ms") or 0),
        time_utc_us=0,
        lat_e7=round(float(entry["latitude_deg"]) * 1e7),
        lon_e7=round(float(entry["longitude_deg"]) * 1e7),
        alt_mm=round(float(entry["alt_amsl_m"]) * 1000),
        relative_alt_mm=round(float(entry["alt_rel_m"]) * 1000),
        q=(q[0], q[1], q[2], q[3]),
    )


def pair_reports(reports: list[CameraReport]) -> list[Shot]:
    """One shot per photo: each camera report with the autopilot's of the same instant.

    Without any camera component report, every autopilot report is a shot of its own.
    Duplicates (the same component and image_index) count once.
    """
    seen: set[tuple[int, int]] = set()
    unique: list[CameraReport] = []
    for r in reports:
        key = (r.component_id, r.image_index)
        if key not in seen:
            seen.add(key)
            unique.append(r)
    camera = [r for r in unique if r.is_camera]
    autopilot = [r for r in unique if r.component_id == AUTOPILOT_COMPID]
    if not camera:
        return [Shot(photo_name(r.image_index), r, r) for r in autopilot]
    by_boot: dict[int, CameraReport] = {}
    for r in autopilot:
        by_boot.setdefault(r.time_boot_ms, r)
    return [
        Shot(photo_name(r.image_index), r, by_boot.get(r.time_boot_ms))
        for r in sorted(camera, key=lambda r: r.image_index)
    ]
