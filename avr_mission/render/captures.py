"""What a flight log says about its photos (:class:`LogCaptures`, :func:`read_captures`), read
by the render stage (:mod:`avr_mission.render.visit`) and the log with photos
(:mod:`avr_mission.render.foxglove`)."""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from avr_mission.config import Config, config_from_dict
from avr_mission.errors import AvrMissionError, FlightLogError
from avr_mission.flight.log import FlightLog, read_flight_log
from avr_mission.flight.schemas import METADATA_NAME
from avr_mission.render.shots import (
    CameraReport,
    Shot,
    pair_reports,
    report_from_capture_entry,
)

log = logging.getLogger(__name__)

PHOTOS_DIR = "photos"
"""A visit folder's photos (``VISIT/photos/IMG_00001.jpg``)."""


@dataclass(frozen=True)
class LogCaptures:
    """What the log says about the photos."""

    origin: dict[str, Any]
    shots: list[Shot]
    entries: list[tuple[int, dict[str, Any]]]
    """``/camera/capture`` (log time ns, payload)."""
    config: Config | None
    """The config the flight was flown with (from the log metadata), when readable."""


def read_captures(log_path: Path) -> LogCaptures:
    """The shots of a flight log.

    Raises
    ------
    FlightLogError
        Missing or not an MCAP file, no flight metadata, or no photo captures at all.
    """
    flight: FlightLog = read_flight_log(log_path)
    meta = flight.metadata.get(METADATA_NAME)
    if meta is None or "origin" not in meta:
        raise FlightLogError(
            f"{log_path}: no avr-mission flight metadata (origin); render needs a log "
            "written by 'avr-mission fly'"
        )
    reports = [CameraReport.from_json(m) for _, m in flight.topic("/camera/image_captured")]
    entries = flight.topic("/camera/capture")
    if not any(r.is_camera for r in reports) and entries:
        # no camera component (PX4 SITL, a log from before the raw channel): the executor's
        # matched captures carry the camera heading (vehicle heading + gimbal yaw)
        reports = [report_from_capture_entry(m) for _, m in entries]
    shots = pair_reports(reports)
    if not shots:
        raise FlightLogError(
            f"{log_path}: the log holds no photo captures (no CAMERA_IMAGE_CAPTURED); "
            "nothing to render — was the mission flown to its photos?"
        )
    cfg = None
    raw_cfg = meta.get("config")
    if isinstance(raw_cfg, dict):
        try:
            cfg = config_from_dict(raw_cfg, source=f"{log_path} (metadata)")
        except AvrMissionError as exc:
            log.warning("%s: config in the log metadata not usable (%s)", log_path, exc)
    return LogCaptures(meta["origin"], shots, entries, cfg)


def capture_entry(caps: LogCaptures, report: CameraReport | None) -> tuple[int, dict[str, Any]]:
    if report is None:
        return 0, {}
    for t_ns, e in caps.entries:
        if (
            int(e.get("component_id", -1)) == report.component_id
            and int(e.get("image_index", -2)) == report.image_index
        ):
            return t_ns, e
    return 0, {}
