"""Gimbal protocol v2 as PX4 runs it with MNT_MODE_IN=4 / MNT_MODE_OUT=0.

PX4 is both gimbal manager and (virtual) gimbal device, in compid 1. A pitch/yaw command is
obeyed only from the primary controller, set with DO_GIMBAL_MANAGER_CONFIGURE (the mission
takes control with (-2, -2) = "myself" and releases it with (-3, -3)). As in PX4 SITL the
reported quaternion carries the commanded yaw as given, treated as vehicle-relative, and
GIMBAL_DEVICE_ATTITUDE_STATUS.flags is 30 whatever was asked. Unlike SITL, which jumps to the
new angle, the simulated gimbal slews at ``SimConfig.gimbal_slew_deg_s`` as hardware does.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.sim.dynamics import wrap_180

DEVICE_FLAGS = 30
"""NEUTRAL | ROLL_LOCK | PITCH_LOCK | YAW_LOCK, what PX4 reports in every status."""
MANAGER_CAP_FLAGS = 132530
PITCH_LIMITS_DEG = (-90.0, 90.0)
YAW_LIMITS_DEG = (-180.0, 180.0)
"""Yaw range (relative to the nose); commands are wrapped into it."""
FLAG_RETRACT = 1
FLAG_NEUTRAL = 2


def euler_to_quaternion(
    roll_deg: float, pitch_deg: float, yaw_deg: float
) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the ZYX (yaw, pitch, roll) rotation given in degrees."""
    cr, sr = math.cos(math.radians(roll_deg) / 2), math.sin(math.radians(roll_deg) / 2)
    cp, sp = math.cos(math.radians(pitch_deg) / 2), math.sin(math.radians(pitch_deg) / 2)
    cy, sy = math.cos(math.radians(yaw_deg) / 2), math.sin(math.radians(yaw_deg) / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


class Gimbal:
    """Manager state, commanded and actual angles of the simulated gimbal.

    Parameters
    ----------
    slew_deg_s
        Slew rate of the actual angles towards the commanded ones, deg/s.
    """

    def __init__(self, slew_deg_s: float) -> None:
        self.slew_deg_s = slew_deg_s
        self.primary: tuple[int, int] = (0, 0)
        """(sysid, compid) in control; (0, 0) = nobody."""
        self.commanded_pitch_deg = 0.0
        self.commanded_yaw_deg = 0.0
        """Commanded yaw as given in the command (PX4 applies it vehicle-relative)."""
        self.commanded_flags = 0
        self.pitch_deg = 0.0
        """Actual pitch, degrees, negative = down."""
        self.yaw_deg = 0.0
        """Actual yaw relative to the vehicle nose, degrees."""
        self.ignored_commands = 0
        """Pitch/yaw commands dropped because the sender was not in control."""

    def configure(self, sysid: float, compid: float, sender: tuple[int, int]) -> None:
        """DO_GIMBAL_MANAGER_CONFIGURE param1/param2 from ``sender``."""
        if math.isnan(sysid) or math.isnan(compid) or sysid == -1:
            return
        if sysid == -2:
            self.primary = sender
        elif sysid == -3:
            if self.primary == sender:
                self.primary = (0, 0)
        elif sysid >= 0 and compid >= 0:
            self.primary = (int(sysid), int(compid))

    def pitch_yaw(
        self, pitch_deg: float, yaw_deg: float, flags: float, sender: tuple[int, int]
    ) -> bool:
        """DO_GIMBAL_MANAGER_PITCHYAW from ``sender``; False when ignored (not in control)."""
        if sender != self.primary:
            self.ignored_commands += 1
            return False
        flag_bits = 0 if math.isnan(flags) else int(flags)
        self.commanded_flags = flag_bits
        if flag_bits & (FLAG_RETRACT | FLAG_NEUTRAL):
            self.commanded_pitch_deg = self.commanded_yaw_deg = 0.0
            return True
        if not math.isnan(pitch_deg):
            self.commanded_pitch_deg = min(max(pitch_deg, PITCH_LIMITS_DEG[0]), PITCH_LIMITS_DEG[1])
        if not math.isnan(yaw_deg):
            self.commanded_yaw_deg = wrap_180(yaw_deg)
        return True

    def neutral(self) -> None:
        """What PX4 does at the end of a mission, on RTL and on land: level and release."""
        self.commanded_pitch_deg = self.commanded_yaw_deg = 0.0
        self.commanded_flags = FLAG_NEUTRAL
        self.primary = (0, 0)

    def step(self, dt_s: float) -> None:
        """Slew the actual angles towards the commanded ones."""
        max_step = self.slew_deg_s * dt_s
        dp = self.commanded_pitch_deg - self.pitch_deg
        self.pitch_deg += max(-max_step, min(max_step, dp))
        dy = self.commanded_yaw_deg - self.yaw_deg
        self.yaw_deg += max(-max_step, min(max_step, dy))

    # ------------------------------------------------------------------ messages
    def device_attitude_status(self, time_boot_ms: int) -> mavlink.MAVLink_message:
        q = euler_to_quaternion(0.0, self.pitch_deg, self.yaw_deg)
        return mavlink.MAVLink_gimbal_device_attitude_status_message(
            0, 0, time_boot_ms, DEVICE_FLAGS, q, 0.0, 0.0, 0.0, 0, 0.0, 0.0, 0
        )

    def manager_status(self, time_boot_ms: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_gimbal_manager_status_message(
            time_boot_ms, DEVICE_FLAGS, 1, self.primary[0], self.primary[1], 0, 0
        )

    def mount_orientation(
        self, time_boot_ms: int, vehicle_yaw_deg: float
    ) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_mount_orientation_message(
            time_boot_ms,
            0.0,
            self.pitch_deg,
            self.yaw_deg,
            (vehicle_yaw_deg + self.yaw_deg) % 360.0,
        )

    @staticmethod
    def manager_information(time_boot_ms: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_gimbal_manager_information_message(
            time_boot_ms,
            MANAGER_CAP_FLAGS,
            1,
            0.0,
            0.0,
            math.radians(PITCH_LIMITS_DEG[0]),
            math.radians(PITCH_LIMITS_DEG[1]),
            math.radians(YAW_LIMITS_DEG[0]),
            math.radians(YAW_LIMITS_DEG[1]),
        )
