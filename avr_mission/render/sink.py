"""The capture hook: a :class:`~avr_mission.sim.camera.CaptureSink` that renders each photo.

Plugged into the simulated camera (``SimVehicle(capture_sinks=...)``, or ``avr-mission sim
--render-job JOB.json`` as ``fly --sitl --scene`` starts it), it turns every capture of the
camera component into a :class:`~avr_mission.render.shots.Shot` built from the two
CAMERA_IMAGE_CAPTURED the vehicle sends for it, quantised exactly as transmitted
(:func:`shots_for_capture`), and hands it to a worker process that renders it into the visit
folder. The simulator's thread only queues (a render takes about a second). ``close`` waits for
the queue to drain; after the flight, :func:`~avr_mission.render.visit.finish_visit` writes the
manifest from the log. Because ``render`` derives the same shots from the logged reports, the
photos are the same bytes either way.
"""

from __future__ import annotations

import json
import logging
from concurrent.futures import Future
from pathlib import Path
from typing import Any

from avr_mission.config import Config, config_from_dict, config_to_dict
from avr_mission.errors import ConfigError
from avr_mission.fileio import atomic_write_text
from avr_mission.geo import Origin
from avr_mission.render.shots import (
    AUTOPILOT_COMPID,
    CAMERA_COMPIDS,
    CameraReport,
    Shot,
    photo_name,
)
from avr_mission.render.visit import PHOTOS_DIR, RenderSetup, _worker_render, render_pool
from avr_mission.sim.camera import Capture, camera_captured_message, captured_message
from avr_mission.sim.gimbal import euler_to_quaternion

log = logging.getLogger(__name__)


def shot_for_capture(capture: Capture) -> Shot:
    """The shot of a camera-component capture, from the reports the vehicle transmits.

    The camera component's report (its true position, its earth-frame attitude, its
    ``time_utc``) and the autopilot's report of the same trigger (the estimated position, the
    commanded gimbal angles), both packed and unpacked as MAVLink carries them.
    """
    pose = capture.pose
    camera = CameraReport.from_message(capture.compid, camera_captured_message(capture))
    q_cmd = euler_to_quaternion(0.0, pose.commanded_pitch_deg, pose.commanded_yaw_deg)
    prior = CameraReport.from_message(
        AUTOPILOT_COMPID, captured_message(pose, q_cmd, 1, capture.image_index)
    )
    return Shot(photo_name(camera.image_index), camera, prior)


class PhotoSink:
    """Renders every camera-component photo into ``visit`` (see the module docstring).

    Parameters
    ----------
    scene_path
        The true mesh (PLY / OBJ / GLB / DAE or scene.json).
    visit
        The visit folder: photos go to ``visit/photos``, truth maps to ``visit/truth``.
    origin
        The mission's local frame origin (as the flight log's metadata records it).
    cfg
        Camera and render settings.
    """

    def __init__(self, scene_path: str | Path, visit: str | Path, origin: Origin, cfg: Config):
        self.visit = Path(visit)
        self.setup = RenderSetup(str(scene_path), cfg.camera, cfg.render, origin.to_json())
        self._pool = render_pool(self.setup, 1)
        self._futures: list[Future[str]] = []
        self.errors: list[str] = []

    def __call__(self, capture: Capture) -> str | None:
        if not CAMERA_COMPIDS[0] <= capture.compid <= CAMERA_COMPIDS[1]:
            return None
        shot = shot_for_capture(capture)
        self._futures.append(self._pool.submit(_worker_render, shot, str(self.visit)))
        return str((self.visit / PHOTOS_DIR / shot.name).resolve())

    @property
    def pending(self) -> int:
        return sum(not f.done() for f in self._futures)

    def close(self) -> list[str]:
        """Wait until every queued photo is written; returns their paths."""
        done: list[str] = []
        for f in self._futures:
            try:
                done.append(f.result())
            except Exception as exc:  # a failed photo is rendered again from the log
                self.errors.append(f"{type(exc).__name__}: {exc}")
                log.error("capture hook: a photo failed to render (%s)", exc)
        self._pool.shutdown()
        return done


# ------------------------------------------------------------------ the job file


def write_render_job(
    path: Path, scene_path: str | Path, visit: Path, origin: Origin, cfg: Config
) -> Path:
    """The file ``avr-mission sim --render-job`` reads: scene, visit folder, origin, config."""
    job = {
        "scene": str(Path(scene_path).resolve()),
        "visit": str(Path(visit).resolve()),
        "origin": origin.to_json(),
        "config": {k: config_to_dict(cfg)[k] for k in ("camera", "render")},
    }
    return atomic_write_text(path, json.dumps(job, indent=1))


def sink_from_job(path: str | Path) -> PhotoSink:
    """A :class:`PhotoSink` from a job file written by :func:`write_render_job`.

    Raises
    ------
    ConfigError
        When the file is missing or malformed.
    """
    p = Path(path)
    try:
        job: dict[str, Any] = json.loads(p.read_text(encoding="utf-8"))
        cfg = config_from_dict(job["config"], source=str(p))
        origin = Origin.from_json(job["origin"])
        return PhotoSink(job["scene"], job["visit"], origin, cfg)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"{p}: not a render job ({type(exc).__name__}: {exc})") from None
