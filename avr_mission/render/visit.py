"""``render``: a flight log and the true mesh in, a visit folder out (``docs/CONTRACTS.md`` 1).

The visit folder::

    VISIT/flight.mcap          the executor's flight log (copied in when it lies elsewhere)
    VISIT/photos/IMG_00001.jpg JPEG + EXIF + XMP (:mod:`avr_mission.render.photo`)
    VISIT/truth/IMG_00001.depth.npy, .faces.npy   ground truth beside each photo
    VISIT/flight-photos.mcap   a copy of the log with a downscaled foxglove.CompressedImage
                               per photo (:mod:`avr_mission.render.foxglove`)
    VISIT/photos.json          the manifest, written last

Shots come from the log's ``/camera/image_captured`` (:mod:`avr_mission.render.shots`); the
manifest's prior poses from ``/camera/capture`` (what the executor logged for the autopilot's
report). :func:`finish_visit` is the same stage after ``fly --scene``, keeping the photos the
capture hook already rendered.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avr_mission import logs
from avr_mission.config import CameraConfig, Config, RenderConfig
from avr_mission.errors import AvrMissionError
from avr_mission.fileio import atomic_open, atomic_write_bytes, atomic_write_text, file_sha256
from avr_mission.geo import LocalFrame, Origin
from avr_mission.render.camera import Intrinsics, yaw_pitch_roll_deg
from avr_mission.render.captures import PHOTOS_DIR, LogCaptures, capture_entry, read_captures
from avr_mission.render.foxglove import write_log_with_photos
from avr_mission.render.photo import jpeg_bytes
from avr_mission.render.renderer import Renderer
from avr_mission.render.scene import SceneAppearance, load_scene
from avr_mission.render.shots import (
    Shot,
)
from avr_mission.sim.camera import SENSOR_WIDTH_MM

log = logging.getLogger(__name__)

FORMAT = "avr-mission photos 1"
LOG_NAME = "flight.mcap"
TRUTH_DIR = "truth"
MANIFEST = "photos.json"
POOL_MIN_SHOTS_PER_WORKER = 4
"""Below this many photos per worker, render in this process."""
DETAIL_NOTE = (
    "simulation choice: every surface colour is multiplied by a deterministic 3D value noise "
    "attached to the surface (1 +- render.detail_amplitude), because the models' own textures "
    "are too coarse for SIFT"
)


class RenderError(AvrMissionError):
    """Photos cannot be rendered from this log and scene (no captures, bad pose)."""


@dataclass(frozen=True)
class RenderSetup:
    """Everything a worker needs to render shots (picklable)."""

    scene_path: str
    camera: CameraConfig
    render: RenderConfig
    origin: dict[str, Any]

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_fov(self.camera, self.render.width_px, self.render.height_px)

    @property
    def focal_mm(self) -> float:
        return self.intrinsics.fx_px * SENSOR_WIDTH_MM / self.render.width_px


def truth_paths(visit: Path, name: str) -> tuple[Path, Path]:
    stem = Path(name).stem
    return visit / TRUTH_DIR / f"{stem}.depth.npy", visit / TRUTH_DIR / f"{stem}.faces.npy"


def write_shot(renderer: Renderer, setup: RenderSetup, shot: Shot, visit: Path) -> Path:
    """Render one shot and write its JPEG and truth maps (each file atomically)."""
    frame = LocalFrame(Origin.from_json(setup.origin))
    intr = setup.intrinsics
    result = renderer.render(shot.pose(frame), intr)
    tags = shot.tags(frame, setup.focal_mm, SENSOR_WIDTH_MM)
    photo = visit / PHOTOS_DIR / shot.name
    atomic_write_bytes(photo, jpeg_bytes(result.rgb, tags, setup.render.jpeg_quality))
    depth_path, faces_path = truth_paths(visit, shot.name)
    for path, array in ((depth_path, result.depth_m), (faces_path, result.faces)):
        with atomic_open(path, "wb", encoding=None) as f:
            np.save(f, array)
    return photo


# ------------------------------------------------------------------ worker processes

_WORKER: dict[str, Any] = {}


def _worker_init(setup: RenderSetup, log_queue: Any, log_level: int) -> None:
    logs.worker_initializer(log_queue, log_level)
    scene = load_scene(setup.scene_path, setup.render.base_rgb)
    _WORKER["renderer"] = Renderer(scene, setup.render)
    _WORKER["setup"] = setup


def _worker_render(shot: Shot, visit: str) -> str:
    return str(write_shot(_WORKER["renderer"], _WORKER["setup"], shot, Path(visit)))


def render_pool(setup: RenderSetup, workers: int) -> ProcessPoolExecutor:
    """Worker processes that each hold the scene (Embree holds the GIL, so not threads); what
    they log reaches this process's handlers (:mod:`avr_mission.logs`)."""
    ctx = multiprocessing.get_context("spawn")
    level = logging.getLogger().getEffectiveLevel()
    return ProcessPoolExecutor(
        max_workers=workers,
        mp_context=ctx,
        initializer=_worker_init,
        initargs=(setup, logs.parent_queue(ctx), level),
    )


# ------------------------------------------------------------------ the stage


def render_visit(
    log_path: str | Path,
    scene_path: str | Path,
    out: str | Path,
    cfg: Config,
    progress: bool = False,
    keep_existing: bool = False,
    scene: SceneAppearance | None = None,
) -> Path:
    """Render every photo of a flight log into a visit folder; returns ``photos.json``.

    Parameters
    ----------
    log_path
        Flight log written by ``fly``.
    scene_path
        The site's true mesh (PLY / OBJ / GLB / DAE, or a scene.json), metres.
    out
        The visit folder (created; the log is copied in as ``flight.mcap`` when elsewhere).
    cfg
        Camera (field of view) and render settings.
    keep_existing
        Keep photos already in ``out/photos`` (rendered by the capture hook during the
        flight) and render only the missing ones.
    scene
        The scene, already loaded (else it is loaded from ``scene_path``).

    Raises
    ------
    FlightLogError
        The log is missing, unreadable or holds no captures.
    MeshError
        The scene is missing, unreadable or in other units.
    """
    log_path, visit = Path(log_path), Path(out)
    caps = read_captures(log_path)
    if scene is None:
        scene = load_scene(scene_path, cfg.render.base_rgb)
    visit.mkdir(parents=True, exist_ok=True)
    setup = RenderSetup(str(scene_path), cfg.camera, cfg.render, caps.origin)
    todo = [s for s in caps.shots if not (keep_existing and _shot_complete(visit, s.name))]
    log.info(
        "%s: %d photos, %d to render at %dx%d",
        log_path,
        len(caps.shots),
        len(todo),
        cfg.render.width_px,
        cfg.render.height_px,
    )
    _remove_stale(visit, {s.name for s in caps.shots})
    _render_all(scene, setup, todo, visit, progress)
    local_log = visit / LOG_NAME
    if not local_log.exists() or not local_log.samefile(log_path):
        with atomic_open(local_log, "wb", encoding=None) as dst, open(log_path, "rb") as src:
            shutil.copyfileobj(src, dst)

    write_log_with_photos(local_log, visit, caps, cfg.render.preview_width_px, setup.intrinsics)
    manifest = visit / MANIFEST
    atomic_write_text(manifest, json.dumps(_manifest(caps, setup, scene, visit), indent=1))
    return manifest


def finish_visit(log_path: str | Path, scene_path: str | Path, cfg: Config) -> Path:
    """After ``fly --scene``: the visit folder is the log's folder; keep the hook's photos."""
    log_path = Path(log_path)
    return render_visit(log_path, scene_path, log_path.parent, cfg, keep_existing=True)


def _remove_stale(visit: Path, names: set[str]) -> None:
    """Delete photos and truth maps of an earlier render that this log does not have."""
    stems = {Path(n).stem for n in names}
    stale = [p for p in (visit / PHOTOS_DIR).glob("IMG_*.jpg") if p.name not in names]
    stale += [p for p in (visit / TRUTH_DIR).glob("IMG_*.npy") if p.name.split(".")[0] not in stems]
    if stale:
        log.warning("%s: removing %d files of an earlier render not in this log", visit, len(stale))
    for p in stale:
        p.unlink()


def _shot_complete(visit: Path, name: str) -> bool:
    depth, faces = truth_paths(visit, name)
    return (visit / PHOTOS_DIR / name).is_file() and depth.is_file() and faces.is_file()


def _render_all(
    scene: SceneAppearance, setup: RenderSetup, shots: list[Shot], visit: Path, progress: bool
) -> None:
    if not shots:
        return
    from rich.progress import Progress

    workers = max(1, setup.render.workers)
    if len(shots) < POOL_MIN_SHOTS_PER_WORKER * workers:
        workers = 1  # starting worker processes costs more than it saves
    with Progress(disable=not progress, transient=False) as bar:
        task = bar.add_task("render", total=len(shots))
        if workers == 1:
            renderer = Renderer(scene, setup.render)
            for s in shots:
                write_shot(renderer, setup, s, visit)
                bar.advance(task)
            return
        with render_pool(setup, workers) as pool:
            futures = [pool.submit(_worker_render, s, str(visit)) for s in shots]
            for f in futures:
                f.result()
                bar.advance(task)


def _manifest(
    caps: LogCaptures, setup: RenderSetup, scene: SceneAppearance, visit: Path
) -> dict[str, Any]:
    frame = LocalFrame(Origin.from_json(caps.origin))
    photos = []
    for shot in caps.shots:
        t_ns, entry = capture_entry(caps, shot.prior)
        if not entry:
            t_ns, entry = capture_entry(caps, shot.render)
        pose = shot.pose(frame)
        prior_pos = entry.get("position_enu_m")
        if prior_pos is None:
            gps = shot.prior or shot.render
            prior_pos = [float(v) for v in frame.latlon_amsl_to_enu(gps.latlon_amsl)[0]]
        yaw, pitch, roll = yaw_pitch_roll_deg(pose.rotation)
        depth, faces = truth_paths(visit, shot.name)
        photos.append(
            {
                "name": shot.name,
                "capture_index": entry.get("capture_index"),
                "view_id": entry.get("view_id"),
                "t_ns": t_ns,
                "image_index": shot.render.image_index,
                "prior_position_enu_m": prior_pos,
                "prior_yaw_deg": entry.get("camera_yaw_deg"),
                "prior_pitch_deg": entry.get("gimbal_pitch_deg"),
                "prior_roll_deg": 0.0,
                "render_source": "camera" if shot.render.is_camera else "autopilot",
                "render_position_enu_m": list(pose.position_enu_m),
                "render_R_enu_from_cam": [list(r) for r in pose.R_enu_from_cam],
                "render_yaw_pitch_roll_deg": [yaw, pitch, roll],
                "depth": str(depth.relative_to(visit)),
                "faces": str(faces.relative_to(visit)),
            }
        )
    rc = setup.render
    return {
        "format": FORMAT,
        "origin": _origin_json(caps.origin),
        "camera": setup.intrinsics.to_json(),
        "scene": {
            "path": str(Path(setup.scene_path).resolve()),
            "sha256": scene.sha256,
            "faces": len(scene.mesh.faces),
            "textures": scene.texture_files,
        },
        "log": LOG_NAME,
        "log_sha256": file_sha256(visit / LOG_NAME),
        "log_with_photos": "flight-photos.mcap",
        "simulation": {
            "renderer": "avr_mission.render (Embree ray casting, one ray per pixel centre)",
            "detail_texture": DETAIL_NOTE,
            "detail_amplitude": rc.detail_amplitude,
            "detail_wavelength_m": rc.detail_wavelength_m,
            "detail_octaves": rc.detail_octaves,
            "detail_seed": rc.detail_seed,
            "sun_azimuth_deg": rc.sun_azimuth_deg,
            "sun_elevation_deg": rc.sun_elevation_deg,
            "ambient": rc.ambient,
            "shadows": rc.shadows,
            "focal_mm": setup.focal_mm,
            "sensor_width_mm": SENSOR_WIDTH_MM,
        },
        "photos": photos,
    }


def _origin_json(origin: dict[str, Any]) -> dict[str, Any]:
    """The contract's keys (lat_deg, lon_deg, alt_amsl_m) plus plan.json's own."""
    o = Origin.from_json(origin)
    return {
        "lat_deg": o.latitude_deg,
        "lon_deg": o.longitude_deg,
        "alt_amsl_m": o.height_amsl_m,
        **o.to_json(),
    }
