"""JSON schemas of the flight log's channels (MCAP ``jsonschema`` encoding).

Two are Foxglove well-known schemas, so Foxglove's 3D panel shows the path and its Map panel the
track: ``foxglove.PoseInFrame`` (vehicle pose in the local ``enu`` frame) and
``foxglove.LocationFix`` (WGS84 fix). The others are ours, named ``avr_mission.*``.
Every message carries ``timestamp`` {sec, nsec} like Foxglove's, the time the executor received
the data.
"""

from __future__ import annotations

from typing import Any

_TIME: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}
_VEC3: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.Vector3",
    "properties": {"x": {"type": "number"}, "y": {"type": "number"}, "z": {"type": "number"}},
}
_QUAT: dict[str, Any] = {
    "type": "object",
    "title": "foxglove.Quaternion",
    "properties": {
        "x": {"type": "number"},
        "y": {"type": "number"},
        "z": {"type": "number"},
        "w": {"type": "number"},
    },
}
_NUM_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}

POSE_IN_FRAME: dict[str, Any] = {
    "title": "foxglove.PoseInFrame",
    "description": "A timestamped pose for an object or reference frame in 3D space",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "pose": {
            "type": "object",
            "title": "foxglove.Pose",
            "properties": {"position": _VEC3, "orientation": _QUAT},
        },
    },
}

LOCATION_FIX: dict[str, Any] = {
    "title": "foxglove.LocationFix",
    "description": "A navigation satellite fix for any Global Navigation Satellite System",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "frame_id": {"type": "string"},
        "latitude": {"type": "number"},
        "longitude": {"type": "number"},
        "altitude": {"type": "number"},
        "position_covariance": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 9,
            "maxItems": 9,
        },
        "position_covariance_type": {"type": "integer", "minimum": 0, "maximum": 3},
    },
}

GIMBAL_ATTITUDE: dict[str, Any] = {
    "title": "avr_mission.GimbalAttitude",
    "description": "Gimbal angles as the autopilot reports them; yaw_absolute_deg is the "
    "camera heading clockwise from north",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "roll_deg": {"type": "number"},
        "pitch_deg": {"type": "number", "description": "negative = down"},
        "yaw_deg": {"type": "number", "description": "relative to the vehicle nose"},
        "yaw_absolute_deg": _NUM_OR_NULL,
        "source": {"type": "string"},
    },
    "required": ["timestamp", "pitch_deg", "yaw_deg"],
}

CAMERA_CAPTURE: dict[str, Any] = {
    "title": "avr_mission.CameraCapture",
    "description": "One confirmed photo, matched to its planned view",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "capture_index": {"type": "integer", "description": "index in this flight, from 0"},
        "image_index": {"type": "integer", "description": "the autopilot's image index"},
        "component_id": {"type": "integer"},
        "time_boot_ms": {"type": ["integer", "null"]},
        "leg": {"type": "string", "description": "mission, retake-N or resume"},
        "planned_photo": {
            "type": ["integer", "null"],
            "description": "index of the planned photo in the mission file",
        },
        "view_id": {"type": ["integer", "null"], "description": "planned view id"},
        "latitude_deg": {"type": "number"},
        "longitude_deg": {"type": "number"},
        "alt_amsl_m": {"type": "number"},
        "alt_rel_m": {"type": "number"},
        "position_enu_m": {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 3,
            "maxItems": 3,
        },
        "camera_orientation_enu": _QUAT,
        "gimbal_pitch_deg": {"type": "number"},
        "gimbal_yaw_deg": {"type": "number"},
        "camera_yaw_deg": _NUM_OR_NULL,
        "vehicle_yaw_deg": _NUM_OR_NULL,
        "position_error_m": _NUM_OR_NULL,
        "gimbal_error_deg": _NUM_OR_NULL,
        "status": {"type": "string", "enum": ["ok", "off", "extra"]},
        "image_file": {"type": "string"},
    },
    "required": ["timestamp", "capture_index", "image_index", "status"],
}

CAMERA_REPORT: dict[str, Any] = {
    "title": "avr_mission.CameraImageCaptured",
    "description": "Every CAMERA_IMAGE_CAPTURED as received, quantised as transmitted (lat/lon "
    "1e-7 deg, altitudes mm, q float32): the autopilot's (compid 1) and a camera "
    "component's (compid 100-105, q = the camera's attitude in the NED earth frame)",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "system_id": {"type": "integer"},
        "component_id": {"type": "integer"},
        "image_index": {"type": "integer"},
        "camera_id": {"type": "integer"},
        "time_boot_ms": {"type": "integer"},
        "time_utc_us": {"type": "integer"},
        "lat_e7": {"type": "integer"},
        "lon_e7": {"type": "integer"},
        "alt_mm": {"type": "integer", "description": "AMSL"},
        "relative_alt_mm": {"type": "integer"},
        "q": {"type": "array", "items": {"type": "number"}, "minItems": 4, "maxItems": 4},
        "capture_result": {"type": "integer"},
        "file_url": {"type": "string"},
    },
    "required": ["timestamp", "component_id", "image_index", "lat_e7", "lon_e7", "alt_mm", "q"],
}

MISSION_PROGRESS: dict[str, Any] = {
    "title": "avr_mission.MissionProgress",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "leg": {"type": "string"},
        "current_item": {"type": "integer"},
        "total_items": {"type": "integer"},
        "photos_taken": {"type": "integer"},
        "photos_planned": {"type": "integer"},
        "state": {"type": "string", "description": "executor state"},
    },
}

FLIGHT_MODE: dict[str, Any] = {
    "title": "avr_mission.FlightMode",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "flight_mode": {"type": "string"},
        "armed": {"type": ["boolean", "null"]},
        "in_air": {"type": ["boolean", "null"]},
    },
}

BATTERY: dict[str, Any] = {
    "title": "avr_mission.Battery",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "remaining_percent": _NUM_OR_NULL,
        "voltage_v": _NUM_OR_NULL,
    },
}

LINK_STATE: dict[str, Any] = {
    "title": "avr_mission.LinkState",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "connected": {"type": "boolean"},
        "reason": {"type": "string"},
        "down_for_s": _NUM_OR_NULL,
    },
}

EVENT: dict[str, Any] = {
    "title": "avr_mission.Event",
    "description": "Executor state transitions, warnings and vehicle status texts",
    "type": "object",
    "properties": {
        "timestamp": _TIME,
        "kind": {"type": "string", "description": "state, warning, status_text, command"},
        "text": {"type": "string"},
        "state": {"type": ["string", "null"]},
    },
}

# topic -> schema
CHANNELS: dict[str, dict[str, Any]] = {
    "/vehicle/pose": POSE_IN_FRAME,
    "/vehicle/fix": LOCATION_FIX,
    "/gimbal/attitude": GIMBAL_ATTITUDE,
    "/camera/capture": CAMERA_CAPTURE,
    "/camera/image_captured": CAMERA_REPORT,
    "/mission/progress": MISSION_PROGRESS,
    "/vehicle/flight_mode": FLIGHT_MODE,
    "/vehicle/battery": BATTERY,
    "/link/state": LINK_STATE,
    "/events": EVENT,
}

METADATA_NAME = "avr_mission.flight"
"""Name of the MCAP metadata record written at the start of every flight log."""
RESULT_METADATA_NAME = "avr_mission.flight.result"
"""Name of the metadata record written when a flight ends (absent after a crash)."""
