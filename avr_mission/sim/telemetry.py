"""The periodic messages of the simulated autopilot, at PX4's API-link (onboard) rates.

Rates are PX4's in simulated time (recorded on the API link: ATTITUDE 100 Hz,
GLOBAL_POSITION_INT / ATTITUDE_QUATERNION 50 Hz, LOCAL_POSITION_NED 30 Hz, a 10 Hz group,
GPS_RAW_INT 8 Hz, SYS_STATUS 5 Hz, a 1 Hz and a 0.5 Hz group), each capped in wall-clock
time so a large speed factor does not flood two CPU cores. Streams PX4 starts only once the
estimator is ready (attitude, global position, home) start at ``ekf_ready_s``.
Not simulated: HIGHRES_IMU, ODOMETRY, SERVO_OUTPUT_RAW, DISTANCE_SENSOR, TIMESYNC requests,
OPEN_DRONE_ID_*, EVENT / CURRENT_EVENT_SEQUENCE (MAVSDK needs none of them).
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.sim.battery import battery_level
from avr_mission.sim.gimbal import euler_to_quaternion
from avr_mission.sim.modes import STANDARD_MODES

if TYPE_CHECKING:
    from avr_mission.sim.vehicle import SimVehicle

SENSORS_PRESENT_BOOT = 0x0220000D
SENSORS_ENABLED_BOOT = 0x0221000D
SENSORS_HEALTH_BOOT = 0x2220803F
GPS_SENSOR_BIT = 0x20
PREARM_BIT = 0x10000000
"""MAV_SYS_STATUS_PREARM_CHECK: MAVSDK's ``is_armable``."""
BATTERY_CELLS = 4
CELL_EMPTY_V, CELL_FULL_V = 3.6, 4.05
POSE_WALL_CAP_HZ = 120.0
"""Wall-clock cap of GLOBAL_POSITION_INT and ATTITUDE_QUATERNION (the pose a log needs)."""
FAST_WALL_CAP_HZ = 50.0
OTHER_WALL_CAP_HZ = 25.0


def register_streams(v: SimVehicle) -> None:
    """Add every periodic message of ``v`` to its scheduler."""
    s = v.streams
    ready = v.ekf_ready
    s.add("HEARTBEAT", 1.0, lambda: [heartbeat(v)], OTHER_WALL_CAP_HZ)
    s.add("CAMERA_HEARTBEAT", 1.0, lambda: [v.camera.heartbeat()], OTHER_WALL_CAP_HZ, compid=100)
    s.add("SYS_STATUS", 5.0, lambda: [sys_status(v)], OTHER_WALL_CAP_HZ)
    s.add(
        "EXTENDED_SYS_STATE",
        1.0,
        lambda: [mavlink.MAVLink_extended_sys_state_message(0, v.nav.landed_state)],
        OTHER_WALL_CAP_HZ,
    )
    s.add(
        "GLOBAL_POSITION_INT",
        50.0,
        lambda: [global_position(v)] if ready() else [],
        POSE_WALL_CAP_HZ,
    )
    s.add(
        "ATTITUDE_QUATERNION",
        50.0,
        lambda: [attitude_quaternion(v)] if ready() else [],
        POSE_WALL_CAP_HZ,
    )
    s.add("ATTITUDE", 100.0, lambda: [attitude(v)] if ready() else [], FAST_WALL_CAP_HZ)
    s.add("LOCAL_POSITION_NED", 30.0, lambda: [local_position(v)], FAST_WALL_CAP_HZ)
    s.add("GPS_RAW_INT", 8.0, lambda: [gps_raw(v)], OTHER_WALL_CAP_HZ)
    s.add("VFR_HUD", 10.0, lambda: [vfr_hud(v)], OTHER_WALL_CAP_HZ)
    s.add("ALTITUDE", 10.0, lambda: [altitude(v)], OTHER_WALL_CAP_HZ)
    s.add(
        "MOUNT_ORIENTATION",
        10.0,
        lambda: [v.gimbal.mount_orientation(v.time_boot_ms, v.body.yaw_deg)],
        OTHER_WALL_CAP_HZ,
    )
    s.add("POSITION_TARGET_GLOBAL_INT", 10.0, lambda: position_target(v), OTHER_WALL_CAP_HZ)
    s.add("MISSION_CURRENT", 1.0, lambda: [v.nav.mission_current()], OTHER_WALL_CAP_HZ)
    s.add("MISSION_ITEM_REACHED", 1.0, lambda: repeated_reached(v), OTHER_WALL_CAP_HZ)
    s.add(
        "GIMBAL_DEVICE_ATTITUDE_STATUS",
        1.0,
        lambda: [v.gimbal.device_attitude_status(v.time_boot_ms)],
        OTHER_WALL_CAP_HZ,
    )
    s.add("ESTIMATOR_STATUS", 1.0, lambda: [estimator_status(v)], OTHER_WALL_CAP_HZ)
    s.add(
        "SYSTEM_TIME",
        1.0,
        lambda: [mavlink.MAVLink_system_time_message(int(time.time() * 1e6), v.time_boot_ms)],
        OTHER_WALL_CAP_HZ,
    )
    s.add("PING", 1.0, lambda: [ping(v)], OTHER_WALL_CAP_HZ)
    s.add("HOME_POSITION", 0.5, lambda: [home_position(v)] if ready() else [], OTHER_WALL_CAP_HZ)
    s.add("BATTERY_STATUS", 0.5, lambda: [battery_status(v)], OTHER_WALL_CAP_HZ)
    s.add("CURRENT_MODE", 0.5, lambda: [current_mode(v)], OTHER_WALL_CAP_HZ)
    s.add(
        "GIMBAL_MANAGER_STATUS",
        0.5,
        lambda: [v.gimbal.manager_status(v.time_boot_ms)],
        OTHER_WALL_CAP_HZ,
    )


def heartbeat(v: SimVehicle) -> mavlink.MAVLink_message:
    base = (
        mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | mavlink.MAV_MODE_FLAG_AUTO_ENABLED
        | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
        | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    )
    if v.nav.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    status = (
        mavlink.MAV_STATE_ACTIVE
        if v.nav.armed
        else mavlink.MAV_STATE_STANDBY
        if v.ekf_ready()
        else mavlink.MAV_STATE_UNINIT
    )
    return mavlink.MAVLink_heartbeat_message(
        mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, v.nav.mode, status, 3
    )


def battery_voltage_v(fraction: float) -> float:
    return BATTERY_CELLS * (CELL_EMPTY_V + (CELL_FULL_V - CELL_EMPTY_V) * fraction)


def sys_status(v: SimVehicle) -> mavlink.MAVLink_message:
    present, enabled, health = SENSORS_PRESENT_BOOT, SENSORS_ENABLED_BOOT, SENSORS_HEALTH_BOOT
    if v.ekf_ready():
        present |= GPS_SENSOR_BIT
        enabled |= GPS_SENSOR_BIT
        health |= GPS_SENSOR_BIT | PREARM_BIT
    frac = v.body.battery_fraction
    return mavlink.MAVLink_sys_status_message(
        present,
        enabled,
        health,
        115,
        int(battery_voltage_v(frac) * 1000),
        -100,
        round(frac * 100),
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        0,
        1,
    )


def battery_status(v: SimVehicle) -> mavlink.MAVLink_message:
    frac = v.body.battery_fraction
    charge = battery_level(frac, v.params) + 1  # MAV_BATTERY_CHARGE_STATE
    cells = [int(battery_voltage_v(frac) * 1000)] + [65535] * 9
    return mavlink.MAVLink_battery_status_message(
        0, 1, 1, 32767, cells, -100, 0, -1, round(frac * 100), 0, charge, [0, 0, 0, 0], 0, 0
    )


def global_position(v: SimVehicle) -> mavlink.MAVLink_message:
    lat, lon, amsl = v.geodetic()
    ve, vn, vu = v.body.vel_enu_m_s
    return mavlink.MAVLink_global_position_int_message(
        v.time_boot_ms,
        round(lat * 1e7),
        round(lon * 1e7),
        round(amsl * 1000),
        round(v.nav.alt_rel_m() * 1000),
        round(vn * 100),
        round(ve * 100),
        round(-vu * 100),
        round(v.body.yaw_deg * 100) % 36000,
    )


def attitude(v: SimVehicle) -> mavlink.MAVLink_message:
    b = v.body
    yaw = math.radians((b.yaw_deg + 180.0) % 360.0 - 180.0)
    return mavlink.MAVLink_attitude_message(
        v.time_boot_ms,
        math.radians(b.roll_deg),
        math.radians(b.pitch_deg),
        yaw,
        0.0,
        0.0,
        math.radians(b.yaw_rate_deg_s),
    )


def attitude_quaternion(v: SimVehicle) -> mavlink.MAVLink_message:
    b = v.body
    q = euler_to_quaternion(b.roll_deg, b.pitch_deg, b.yaw_deg)
    return mavlink.MAVLink_attitude_quaternion_message(
        v.time_boot_ms,
        q[0],
        q[1],
        q[2],
        q[3],
        0.0,
        0.0,
        math.radians(b.yaw_rate_deg_s),
        [0.0, 0.0, 0.0, 0.0],
    )


def local_position(v: SimVehicle) -> mavlink.MAVLink_message:
    e, n, u = v.body.est_pos_enu_m
    ve, vn, vu = v.body.vel_enu_m_s
    return mavlink.MAVLink_local_position_ned_message(v.time_boot_ms, n, e, -u, vn, ve, -vu)


def gps_raw(v: SimVehicle) -> mavlink.MAVLink_message:
    lat, lon, amsl = v.geodetic()
    b = v.body
    cog = math.degrees(math.atan2(b.vel_enu_m_s[0], b.vel_enu_m_s[1])) % 360.0
    alt_mm = round(amsl * 1000)
    return mavlink.MAVLink_gps_raw_int_message(
        int(v.t_s * 1e6),
        3,
        round(lat * 1e7),
        round(lon * 1e7),
        alt_mm,
        70,
        110,
        round(b.ground_speed_m_s * 100),
        round(cog * 100),
        10,
        alt_mm,
        900,
        1780,
        400,
        0,
        0,
    )


def vfr_hud(v: SimVehicle) -> mavlink.MAVLink_message:
    b = v.body
    _, _, amsl = v.geodetic()
    throttle = 0 if b.on_ground else 50
    return mavlink.MAVLink_vfr_hud_message(
        0.0, b.ground_speed_m_s, int(b.yaw_deg) % 360, throttle, amsl, b.vel_enu_m_s[2]
    )


def altitude(v: SimVehicle) -> mavlink.MAVLink_message:
    _, _, amsl = v.geodetic()
    nan = float("nan")
    return mavlink.MAVLink_altitude_message(
        int(v.t_s * 1e6), amsl, amsl, v.body.est_pos_enu_m[2], v.nav.alt_rel_m(), nan, nan
    )


def position_target(v: SimVehicle) -> list[mavlink.MAVLink_message]:
    sp = v.nav.setpoint
    if not v.nav.armed or sp is None:
        return []
    lat, lon, amsl = v.frame.enu_to_latlon_amsl(sp.pos_enu_m)[0]
    nan = float("nan")
    yaw = math.radians(sp.yaw_deg if sp.yaw_deg is not None else v.body.yaw_deg)
    return [
        mavlink.MAVLink_position_target_global_int_message(
            v.time_boot_ms,
            mavlink.MAV_FRAME_GLOBAL_INT,
            0,
            round(lat * 1e7),
            round(lon * 1e7),
            float(amsl),
            nan,
            nan,
            nan,
            0.0,
            0.0,
            0.0,
            yaw,
            0.0,
        )
    ]


def repeated_reached(v: SimVehicle) -> list[mavlink.MAVLink_message]:
    nav = v.nav
    if nav.reached_seq is None or nav.reached_repeats_left <= 0:
        return []
    nav.reached_repeats_left -= 1
    return [mavlink.MAVLink_mission_item_reached_message(nav.reached_seq)]


def estimator_status(v: SimVehicle) -> mavlink.MAVLink_message:
    flags = 895 if v.ekf_ready() else 228
    return mavlink.MAVLink_estimator_status_message(
        int(v.t_s * 1e6), flags, 0.1, 0.03, 0.04, 0.1, 0.0, 0.0, 0.3, 0.3
    )


def ping(v: SimVehicle) -> mavlink.MAVLink_message:
    v.ping_seq = (v.ping_seq + 1) % 2**32
    return mavlink.MAVLink_ping_message(int(v.t_s * 1e6), v.ping_seq, 0, 0)


def home_position(v: SimVehicle) -> mavlink.MAVLink_message:
    home = v.nav.home_enu_m
    lat, lon, amsl = v.frame.enu_to_latlon_amsl(home)[0]
    return mavlink.MAVLink_home_position_message(
        round(lat * 1e7),
        round(lon * 1e7),
        round(amsl * 1000),
        home[1],
        home[0],
        -home[2],
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        0.0,
        int(v.t_s * 1e6),
    )


def current_mode(v: SimVehicle) -> mavlink.MAVLink_message:
    mode = v.nav.mode
    return mavlink.MAVLink_current_mode_message(STANDARD_MODES.get(mode, 0), mode, mode)


def autopilot_version() -> mavlink.MAVLink_message:
    """What PX4 v1.15.4 SITL answers (capabilities 59647, version 1.15.4)."""
    custom = [0, 0, 0, 255, 7, 4, 196, 153]
    return mavlink.MAVLink_autopilot_version_message(
        59647, 17761280, 17761280, 0, 1, custom, custom, [0] * 8, 0, 0, 0x4953_4D41_5652, [0] * 18
    )
