"""The simulated MAVLink camera (component 100) and the capture records.

PX4 forwards each mission photo as IMAGE_START_CAPTURE to camera components 100-105; this
camera acks it, records the pose at that instant, hands the record to every
:class:`CaptureSink` (the hook where rendering the photo from the scene mesh plugs in: a sink
returns the image's path or URL) and answers with its own CAMERA_IMAGE_CAPTURED (compid 100,
``image_index`` counting its own photos, ``q`` the camera's attitude in the NED earth frame,
unlike the autopilot's copy whose ``q`` is the commanded gimbal angle; its position is the
true one, :func:`camera_reported_pose`, where the autopilot's is the estimate). It also answers the
camera protocol's requests (CAMERA_INFORMATION, CAMERA_SETTINGS, CAMERA_CAPTURE_STATUS,
STORAGE_INFORMATION) so MAVSDK's Camera plugin lists it.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Protocol

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.config import CameraConfig
from avr_mission.sim.gimbal import euler_to_quaternion

log = logging.getLogger(__name__)

CAMERA_COMPID = 100
SENSOR_WIDTH_MM = 13.2
"""Simulated sensor width (a 1-inch sensor); the height follows the image aspect."""
STORAGE_MIB = 65536.0


@dataclass(frozen=True)
class Pose:
    """Vehicle and gimbal state at one instant (what a photo is taken from)."""

    t_s: float
    """Sim seconds since boot."""
    time_boot_ms: int
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    alt_rel_m: float
    """Metres above home."""
    pos_enu_m: tuple[float, float, float]
    """Estimated position (what PX4 reports), ENU metres from the simulation origin."""
    true_pos_enu_m: tuple[float, float, float]
    """True position (differs by the simulated GPS/estimator error)."""
    vehicle_roll_deg: float
    vehicle_pitch_deg: float
    vehicle_yaw_deg: float
    """Heading, degrees clockwise from north."""
    gimbal_pitch_deg: float
    """Actual gimbal pitch, negative = down."""
    gimbal_yaw_deg: float
    """Actual gimbal yaw relative to the nose."""
    commanded_pitch_deg: float
    commanded_yaw_deg: float
    mission_seq: int | None
    """Mission item that asked for the photo, when one did."""
    true_geodetic: tuple[float, float, float] | None = None
    """True (latitude_deg, longitude_deg, alt_amsl_m); the camera component reports it."""

    @property
    def camera_yaw_deg(self) -> float:
        """Camera heading in the world, degrees clockwise from north."""
        return (self.vehicle_yaw_deg + self.gimbal_yaw_deg) % 360.0


@dataclass(frozen=True)
class Capture:
    """One photo as a component reported it."""

    image_index: int
    """``image_index`` of its CAMERA_IMAGE_CAPTURED."""
    compid: int
    """1 = the autopilot's capture feedback, 100 = the camera component."""
    pose: Pose
    q: tuple[float, float, float, float]
    """(w, x, y, z) as sent in CAMERA_IMAGE_CAPTURED."""
    file_url: str = ""
    time_utc_us: int = 0
    """``time_utc`` sent in CAMERA_IMAGE_CAPTURED (0: the time of sending)."""


def camera_reported_pose(pose: Pose) -> Pose:
    """The pose the camera component reports: its true position where the vehicle knows it.

    The simulated camera carries its own precise positioning (like an RTK camera), so its
    CAMERA_IMAGE_CAPTURED is where the photo was really taken; the autopilot's copy (compid 1)
    carries the estimator's position, the prior a real flight log has.
    """
    if pose.true_geodetic is None:
        return pose
    lat, lon, amsl = pose.true_geodetic
    rel = pose.alt_rel_m + (amsl - pose.alt_amsl_m)
    return replace(pose, lat_deg=lat, lon_deg=lon, alt_amsl_m=amsl, alt_rel_m=rel)


def camera_captured_message(capture: Capture, url: str = "") -> mavlink.MAVLink_message:
    """The camera component's CAMERA_IMAGE_CAPTURED for ``capture`` (what a sink can rebuild)."""
    return captured_message(
        camera_reported_pose(capture.pose),
        capture.q,
        0,
        capture.image_index,
        url,
        time_utc_us=capture.time_utc_us or None,
    )


class CaptureSink(Protocol):
    """Called for every photo the camera takes; returns the image's path/URL or None.

    It runs in the simulator's thread: a slow renderer should queue the work and return.
    """

    def __call__(self, capture: Capture) -> str | None: ...


def captured_message(
    pose: Pose,
    q: tuple[float, float, float, float],
    camera_id: int,
    index: int,
    url: str = "",
    time_utc_us: int | None = None,
) -> mavlink.MAVLink_message:
    """CAMERA_IMAGE_CAPTURED for a photo taken at ``pose`` (as PX4 and cameras send it)."""
    return mavlink.MAVLink_camera_image_captured_message(
        pose.time_boot_ms,
        int(time.time() * 1e6) if time_utc_us is None else time_utc_us,
        camera_id,
        round(pose.lat_deg * 1e7),
        round(pose.lon_deg * 1e7),
        round(pose.alt_amsl_m * 1000),
        round(pose.alt_rel_m * 1000),
        q,
        index,
        1,
        url.encode()[:205],
    )


def _chars(text: str, size: int) -> list[int]:
    return list(text.encode()[:size].ljust(size, b"\0"))


class SimCamera:
    """Camera component 100 of system 1.

    Parameters
    ----------
    camera
        Image size and field of view, reported in CAMERA_INFORMATION.
    send
        Sends one message from this component.
    pose_source
        The current vehicle/gimbal pose.
    sinks
        Called with every capture.
    """

    def __init__(
        self,
        camera: CameraConfig,
        send: Callable[[mavlink.MAVLink_message], None],
        pose_source: Callable[[], Pose],
        sinks: Sequence[CaptureSink] = (),
    ) -> None:
        self.camera = camera
        self._send = send
        self._pose_source = pose_source
        self.sinks = list(sinks)
        self.captures: list[Capture] = []

    def heartbeat(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_heartbeat_message(
            mavlink.MAV_TYPE_CAMERA,
            mavlink.MAV_AUTOPILOT_INVALID,
            0,
            0,
            mavlink.MAV_STATE_STANDBY,
            3,
        )

    # ----------------------------------------------------------------- commands
    def handle_command(
        self, msg: mavlink.MAVLink_message, sender: tuple[int, int], ack: bool = True
    ) -> None:
        """A COMMAND_LONG addressed to this camera; acks it when ``ack``."""
        cmd = msg.command
        result = mavlink.MAV_RESULT_ACCEPTED
        if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE:
            result = self._answer_request(int(msg.param1))
        elif cmd == mavlink.MAV_CMD_REQUEST_CAMERA_INFORMATION:
            self._send(self.information())
        elif cmd == mavlink.MAV_CMD_REQUEST_CAMERA_SETTINGS:
            self._send(self.settings())
        elif cmd == mavlink.MAV_CMD_REQUEST_CAMERA_CAPTURE_STATUS:
            self._send(self.capture_status())
        elif cmd == mavlink.MAV_CMD_REQUEST_STORAGE_INFORMATION:
            self._send(self.storage_information())
        elif cmd == mavlink.MAV_CMD_IMAGE_START_CAPTURE:
            count = 1 if math.isnan(msg.param3) else int(msg.param3)
            if count != 1:
                result = mavlink.MAV_RESULT_UNSUPPORTED  # interval capture is not simulated
            else:
                if ack:
                    self._ack(cmd, result, sender)
                    ack = False
                self.capture()
        elif cmd in (
            mavlink.MAV_CMD_SET_CAMERA_MODE,
            mavlink.MAV_CMD_DO_DIGICAM_CONTROL,
            mavlink.MAV_CMD_IMAGE_STOP_CAPTURE,
            mavlink.MAV_CMD_STORAGE_FORMAT,
        ):
            pass
        else:
            result = mavlink.MAV_RESULT_UNSUPPORTED
        if ack:
            self._ack(cmd, result, sender)

    def _answer_request(self, msg_id: int) -> int:
        answers = {
            mavlink.MAVLINK_MSG_ID_CAMERA_INFORMATION: self.information,
            mavlink.MAVLINK_MSG_ID_CAMERA_SETTINGS: self.settings,
            mavlink.MAVLINK_MSG_ID_CAMERA_CAPTURE_STATUS: self.capture_status,
            mavlink.MAVLINK_MSG_ID_STORAGE_INFORMATION: self.storage_information,
        }
        build = answers.get(msg_id)
        if build is None:
            return mavlink.MAV_RESULT_DENIED
        self._send(build())
        return mavlink.MAV_RESULT_ACCEPTED

    def _ack(self, command: int, result: int, sender: tuple[int, int]) -> None:
        self._send(mavlink.MAVLink_command_ack_message(command, result, 0, 0, sender[0], sender[1]))

    # ----------------------------------------------------------------- capture
    def capture(self) -> Capture:
        """Take one photo now: record the pose, run the sinks, send CAMERA_IMAGE_CAPTURED."""
        pose = self._pose_source()
        # The gimbal holds roll level and pitch earth-relative; yaw adds to the heading.
        q = euler_to_quaternion(0.0, pose.gimbal_pitch_deg, pose.camera_yaw_deg)
        capture = Capture(
            image_index=len(self.captures),
            compid=CAMERA_COMPID,
            pose=pose,
            q=q,
            time_utc_us=int(time.time() * 1e6),  # fixed before the sinks, so they know it
        )
        for sink in self.sinks:
            url = sink(capture)
            if url:
                capture = replace(capture, file_url=url)
        self.captures.append(capture)
        self._send(camera_captured_message(capture, capture.file_url))
        return capture

    # ----------------------------------------------------------------- messages
    def information(self) -> mavlink.MAVLink_message:
        cam = self.camera
        focal_mm = SENSOR_WIDTH_MM / 2.0 / math.tan(math.radians(cam.hfov_deg) / 2.0)
        flags = mavlink.CAMERA_CAP_FLAGS_CAPTURE_IMAGE
        return mavlink.MAVLink_camera_information_message(
            self._boot_ms(),
            _chars("avr-mission", 32),
            _chars("simulated camera", 32),
            1,
            focal_mm,
            SENSOR_WIDTH_MM,
            SENSOR_WIDTH_MM * cam.image_height_px / cam.image_width_px,
            cam.image_width_px,
            cam.image_height_px,
            0,
            flags,
            0,
            b"",
            0,
            0,
        )

    def settings(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_camera_settings_message(
            self._boot_ms(), mavlink.CAMERA_MODE_IMAGE, 1.0, 0.0
        )

    def capture_status(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_camera_capture_status_message(
            self._boot_ms(), 0, 0, 0.0, 0, STORAGE_MIB, len(self.captures)
        )

    def storage_information(self) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_storage_information_message(
            self._boot_ms(),
            1,
            1,
            mavlink.STORAGE_STATUS_READY,
            STORAGE_MIB,
            0.0,
            STORAGE_MIB,
            0.0,
            0.0,
            0,
            b"sim",
            0,
        )

    def _boot_ms(self) -> int:
        return self._pose_source().time_boot_ms
