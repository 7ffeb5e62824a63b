"""The flight log with photos: a copy of ``flight.mcap`` plus one downscaled photo per capture.

Where the images go, and why a copy: during ``fly --scene`` the photos are rendered in the
simulator's process while the executor writes the log in its own, so the executor never sees
an image; and ``render`` must leave its input log untouched. So the stage that has both, the
log and the rendered photos (``render``, or ``fly`` when it finishes the visit), writes
``VISIT/flight-photos.mcap``: every record of the flight log (recovered up to a torn end)
and, at each photo's capture time, on

- ``/camera/photo``: ``foxglove.CompressedImage`` (JSON schema, base64 JPEG, ``frame_id``
  ``camera``), the photo downscaled to ``render.preview_width_px``, so Foxglove's Image panel
  shows the photos along the track;
- ``/camera/photo_pose``: ``foxglove.PoseInFrame`` in ``enu``, where the photo was rendered
  from (camera frame: x right, y down, z forward);
- ``/tf`` (``foxglove.FrameTransform`` enu -> camera) and ``/camera/calibration``
  (``foxglove.CameraCalibration`` of the downscaled photo), so the 3D panel shows each photo
  in its frustum along the track.

``flight.mcap`` stays the executor's own record, readable and unchanged.
"""

from __future__ import annotations

import base64
import io
import json
import logging
import struct
from pathlib import Path
from typing import TYPE_CHECKING

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from PIL import Image
from zstandard import ZstdError

from avr_mission.fileio import atomic_open
from avr_mission.flight.link import matrix_to_quat
from avr_mission.flight.schemas import POSE_IN_FRAME
from avr_mission.geo import LocalFrame, Origin
from avr_mission.render.captures import PHOTOS_DIR, LogCaptures, capture_entry

if TYPE_CHECKING:
    from avr_mission.render.camera import Intrinsics

log = logging.getLogger(__name__)

PHOTOS_LOG_NAME = "flight-photos.mcap"
PHOTO_TOPIC = "/camera/photo"
PHOTO_POSE_TOPIC = "/camera/photo_pose"
PREVIEW_QUALITY = 80

COMPRESSED_IMAGE = {
    "title": "foxglove.CompressedImage",
    "description": "A compressed image",
    "type": "object",
    "properties": {
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": {"type": "integer", "minimum": 0},
                "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
            },
            "description": "Timestamp of image",
        },
        "frame_id": {
            "type": "string",
            "description": "Frame of reference for the image. The origin of the frame is the "
            "optical center of the camera. +x points to the right in the image, +y points down, "
            "and +z points into the plane of the image.",
        },
        "data": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Compressed image data",
        },
        "format": {
            "type": "string",
            "description": "Image format\n\nSupported values: image media types supported by "
            "Chrome, such as `webp`, `jpeg`, `png`",
        },
    },
}
"""Foxglove's CompressedImage JSON schema (foxglove/schemas)."""

_NUMBERS = {"type": "array", "items": {"type": "number"}}
CAMERA_CALIBRATION = {
    "title": "foxglove.CameraCalibration",
    "description": "Camera calibration parameters",
    "type": "object",
    "properties": {
        "timestamp": COMPRESSED_IMAGE["properties"]["timestamp"],  # type: ignore[index]
        "frame_id": {"type": "string"},
        "width": {"type": "integer", "minimum": 0},
        "height": {"type": "integer", "minimum": 0},
        "distortion_model": {"type": "string"},
        "D": _NUMBERS,
        "K": {**_NUMBERS, "minItems": 9, "maxItems": 9},
        "R": {**_NUMBERS, "minItems": 9, "maxItems": 9},
        "P": {**_NUMBERS, "minItems": 12, "maxItems": 12},
    },
}
"""Foxglove's CameraCalibration JSON schema: with it and ``/tf`` the 3D panel shows each
photo in its frustum along the track."""
FRAME_TRANSFORM = {
    "title": "foxglove.FrameTransform",
    "description": "A transform between two reference frames in 3D space",
    "type": "object",
    "properties": {
        "timestamp": COMPRESSED_IMAGE["properties"]["timestamp"],  # type: ignore[index]
        "parent_frame_id": {"type": "string"},
        "child_frame_id": {"type": "string"},
        "translation": POSE_IN_FRAME["properties"]["pose"]["properties"]["position"],
        "rotation": POSE_IN_FRAME["properties"]["pose"]["properties"]["orientation"],
    },
}


def preview_from_photo(photo: Path, width_px: int) -> bytes:
    """The photo file decoded and downscaled to ``width_px`` (JPEG, no tags)."""
    with Image.open(photo) as src:
        img = src.convert("RGB")
    if width_px < img.width:
        height = max(1, round(img.height * width_px / img.width))
        img = img.resize((width_px, height), Image.Resampling.BILINEAR)
    buf = io.BytesIO()
    img.save(buf, format="JPEG", quality=PREVIEW_QUALITY)
    return buf.getvalue()


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


def write_log_with_photos(
    log_path: Path, visit: Path, caps: LogCaptures, preview_width_px: int, intr: Intrinsics
) -> Path:
    """Write ``visit/flight-photos.mcap``: the log's records plus the photos (see module)."""
    frame = LocalFrame(Origin.from_json(caps.origin))
    out = visit / PHOTOS_LOG_NAME
    with atomic_open(out, "wb", encoding=None) as stream:
        writer = Writer(stream, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        writer.start(profile="", library="avr-mission")
        last_t = _copy_records(log_path, writer)
        img_sid = writer.register_schema(
            name="foxglove.CompressedImage",
            encoding="jsonschema",
            data=json.dumps(COMPRESSED_IMAGE).encode(),
        )
        pose_sid = writer.register_schema(
            name=POSE_IN_FRAME["title"],
            encoding="jsonschema",
            data=json.dumps(POSE_IN_FRAME).encode(),
        )
        img_ch = writer.register_channel(PHOTO_TOPIC, "json", img_sid)
        pose_ch = writer.register_channel(PHOTO_POSE_TOPIC, "json", pose_sid)
        extra = {}
        for topic, schema in (
            ("/camera/calibration", CAMERA_CALIBRATION),
            ("/tf", FRAME_TRANSFORM),
        ):
            sid = writer.register_schema(
                name=str(schema["title"]), encoding="jsonschema", data=json.dumps(schema).encode()
            )
            extra[topic] = writer.register_channel(topic, "json", sid)
        small = intr.scaled(min(preview_width_px, intr.width_px))
        fx, fy, cx, cy = small.fx_px, small.fy_px, small.cx_px, small.cy_px
        for seq, shot in enumerate(caps.shots):
            photo = visit / PHOTOS_DIR / shot.name
            if not photo.is_file():
                continue
            t_ns, _ = capture_entry(caps, shot.prior)
            if not t_ns:
                t_ns, _ = capture_entry(caps, shot.render)
            if not t_ns:
                t_ns = shot.render.time_utc_us * 1000 or last_t
            pose = shot.pose(frame)
            w, x, y, z = matrix_to_quat(pose.rotation)
            image = {
                "timestamp": _stamp(t_ns),
                "frame_id": "camera",
                "data": base64.b64encode(preview_from_photo(photo, preview_width_px)).decode(),
                "format": "jpeg",
            }
            pose_msg = {
                "timestamp": _stamp(t_ns),
                "frame_id": "enu",
                "pose": {
                    "position": dict(zip("xyz", pose.position_enu_m, strict=True)),
                    "orientation": {"x": x, "y": y, "z": z, "w": w},
                },
            }
            calibration = {
                "timestamp": _stamp(t_ns),
                "frame_id": "camera",
                "width": small.width_px,
                "height": small.height_px,
                "distortion_model": "plumb_bob",
                "D": [0.0] * 5,
                "K": [fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0],
            }
            tf = {
                "timestamp": _stamp(t_ns),
                "parent_frame_id": "enu",
                "child_frame_id": "camera",
                "translation": pose_msg["pose"]["position"],  # type: ignore[index]
                "rotation": pose_msg["pose"]["orientation"],  # type: ignore[index]
            }
            for ch, body in (
                (extra["/tf"], tf),
                (extra["/camera/calibration"], calibration),
                (img_ch, image),
                (pose_ch, pose_msg),
            ):
                writer.add_message(ch, t_ns, json.dumps(body).encode(), t_ns, seq)
        writer.finish()
    return out


def _copy_records(src: Path, writer: Writer) -> int:
    """Copy schemas, channels, messages and metadata; returns the last log time (ns)."""
    schema_ids: dict[int, int] = {}
    channel_ids: dict[int, int] = {}
    last_t = 0
    with open(src, "rb") as handle:
        try:
            for record in StreamReader(handle).records:
                if isinstance(record, Schema):
                    schema_ids[record.id] = writer.register_schema(
                        record.name, record.encoding, record.data
                    )
                elif isinstance(record, Channel):
                    channel_ids[record.id] = writer.register_channel(
                        record.topic,
                        record.message_encoding,
                        schema_ids.get(record.schema_id, 0),
                        dict(record.metadata),
                    )
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    writer.add_message(
                        channel_ids[record.channel_id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    last_t = max(last_t, record.log_time)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, dict(record.metadata))
        except (McapError, EOFError, ValueError, OSError, ZstdError, struct.error) as exc:
            log.info("%s: copied up to a torn end (%s)", src, exc)
    return last_t
