"""The PX4 parameters the simulated vehicle uses, and the MAVLink parameter protocol.

Values are PX4 v1.15.4 SIH defaults as recorded (``px4-reference/params.json`` and
``px4-reference/project-mission-flight/ulog/params.json``) plus the camera/gimbal settings of
``sitl/px4_params.txt``. The simulated vehicle reads its behaviour from this table: waypoint
acceptance (NAV_ACC_RAD, NAV_MC_ALT_RAD, MIS_YAW_ERR, MIS_YAW_TMT), speed and its limits
(MPC_XY_CRUISE, MPC_ACC_HOR, MPC_JERK_AUTO, MPC_XY_TRAJ_P) and the yaw rate
(MPC_YAWRAUTO_MAX). The autopilot announces MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE, as
PX4 does, so an INT32 parameter travels as its four bytes inside the float ``param_value``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable

from pymavlink.dialects.v20 import development as mavlink

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32

DEFAULTS: dict[str, tuple[float, int]] = {
    "BAT_CRIT_THR": (0.07, REAL32),
    "BAT_EMERGEN_THR": (0.05, REAL32),
    "BAT_LOW_THR": (0.15, REAL32),
    "COM_DISARM_LAND": (2.0, REAL32),
    "COM_DISARM_PRFLT": (10.0, REAL32),
    "COM_DL_LOSS_T": (10, INT32),
    "COM_LOW_BAT_ACT": (2, INT32),
    "MAV_SYS_ID": (1, INT32),
    "MIS_DIST_1WP": (900.0, REAL32),
    "MIS_TAKEOFF_ALT": (2.5, REAL32),
    "MIS_YAW_ERR": (12.0, REAL32),
    "MIS_YAW_TMT": (-1.0, REAL32),
    "MNT_MODE_IN": (4, INT32),
    "MNT_MODE_OUT": (0, INT32),
    "MPC_ACC_DOWN_MAX": (3.0, REAL32),
    "MPC_ACC_HOR": (3.0, REAL32),
    "MPC_ACC_UP_MAX": (4.0, REAL32),
    "MPC_JERK_AUTO": (4.0, REAL32),
    "MPC_LAND_ALT1": (10.0, REAL32),
    "MPC_LAND_ALT2": (5.0, REAL32),
    "MPC_LAND_SPEED": (0.7, REAL32),
    "MPC_TKO_SPEED": (1.5, REAL32),
    "MPC_XY_CRUISE": (5.0, REAL32),
    "MPC_XY_TRAJ_P": (0.5, REAL32),
    "MPC_XY_VEL_MAX": (12.0, REAL32),
    "MPC_YAWRAUTO_MAX": (45.0, REAL32),
    "MPC_Z_P": (1.0, REAL32),
    "MPC_Z_VEL_MAX_DN": (1.5, REAL32),
    "MPC_Z_VEL_MAX_UP": (3.0, REAL32),
    "NAV_ACC_RAD": (2.0, REAL32),
    "NAV_DLL_ACT": (0, INT32),
    "NAV_MC_ALT_RAD": (0.8, REAL32),
    "RTL_DESCEND_ALT": (10.0, REAL32),
    "RTL_MIN_DIST": (10.0, REAL32),
    "RTL_RETURN_ALT": (30.0, REAL32),
    "SYS_AUTOSTART": (10040, INT32),
    "TRIG_INTERFACE": (3, INT32),
    "TRIG_MODE": (1, INT32),
}
"""name -> (value, MAV_PARAM_TYPE)."""


def encode_value(value: float, param_type: int) -> float:
    """The float that carries ``value`` on the wire (bytewise for INT32)."""
    if param_type == INT32:
        return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])
    return float(value)


def decode_value(wire: float, param_type: int) -> float:
    """Inverse of :func:`encode_value`."""
    if param_type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


class Params:
    """A PX4-like parameter store answering PARAM_REQUEST_LIST / _READ and PARAM_SET."""

    def __init__(self, overrides: dict[str, float] | None = None) -> None:
        self._values = {name: [value, ptype] for name, (value, ptype) in DEFAULTS.items()}
        for name, value in (overrides or {}).items():
            self._values[name][0] = value
        self._names = sorted(self._values)

    def __getitem__(self, name: str) -> float:
        return float(self._values[name][0])

    def set(self, name: str, value: float) -> None:
        """Set a known parameter (INT32 values are rounded)."""
        entry = self._values[name]
        entry[0] = round(value) if entry[1] == INT32 else float(value)

    def _message(self, name: str) -> mavlink.MAVLink_message:
        value, ptype = self._values[name]
        return mavlink.MAVLink_param_value_message(
            name.encode(),
            encode_value(value, int(ptype)),
            int(ptype),
            len(self._names),
            self._names.index(name),
        )

    def handle(
        self, msg: mavlink.MAVLink_message, send: Callable[[mavlink.MAVLink_message], None]
    ) -> bool:
        """Answer one parameter-protocol message; True if it was one."""
        name = msg.get_type()
        if name not in ("PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET"):
            return False
        if msg.target_system not in (0, 1) or msg.target_component not in (0, 1):
            return True
        if name == "PARAM_REQUEST_LIST":
            for pname in self._names:
                send(self._message(pname))
            return True
        pid = msg.param_id.decode() if isinstance(msg.param_id, bytes) else msg.param_id
        pid = pid.rstrip("\x00")
        if name == "PARAM_REQUEST_READ":
            if pid in self._values:
                send(self._message(pid))
            elif 0 <= msg.param_index < len(self._names):
                send(self._message(self._names[msg.param_index]))
            return True
        if pid in self._values:
            value = decode_value(msg.param_value, int(self._values[pid][1]))
            if math.isfinite(value):
                self.set(pid, value)
            send(self._message(pid))
        return True
