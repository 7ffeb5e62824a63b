"""A mapper's models in the mission's frame: each aligned by a Sim3 of its camera centres to their
logged positions, judged by how well they then fit them, and joined into one.

:func:`avr_mission.recon.sfm.map_and_align` uses these on every model the mapper makes, and
:func:`avr_mission.recon.sfm.run_mapper` (:func:`global_misfit`) to judge the global mapper's.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pycolmap
from numpy.typing import ArrayLike

from avr_mission.config import ReconConfig

MIN_MODEL_SPREAD_M = 0.5
"""A model besides the largest is kept only when its logged camera positions spread at least
this far (RMS, metres) across their main line: a Sim3 fitted to a nearly straight row of
cameras cannot fix the model's roll about that row. (Measured on the truss bridge: a model of
11 low views with a spread of 0.77 m placed its shared photo 0.20 m and 2.9 deg from the
largest model's estimate of it.)"""


def logged_cameras(
    rec: pycolmap.Reconstruction, priors: Mapping[str, ArrayLike]
) -> tuple[list[str], np.ndarray]:
    """The names of ``rec``'s posed images with a logged position, and those (n, 3) positions."""
    names = [img.name for img in rec.images.values() if img.has_pose and img.name in priors]
    return names, np.array([priors[n] for n in names], dtype=np.float64).reshape(-1, 3)


def sim3_to_logged(
    rec: pycolmap.Reconstruction, names: list[str], locations: np.ndarray, cfg: ReconConfig
) -> pycolmap.Sim3d | None:
    """The Sim3 taking ``rec``'s cameras ``names`` to their logged ``locations`` (RANSAC within
    ``recon.align_max_error_m``, seeded); None where there is none. ``rec`` is not moved."""
    ransac = pycolmap.RANSACOptions(max_error=cfg.align_max_error_m, random_seed=0)
    return pycolmap.align_reconstruction_to_locations(rec, names, locations, 3, ransac)


def global_misfit(
    rec: pycolmap.Reconstruction, priors: Mapping[str, ArrayLike], cfg: ReconConfig
) -> str:
    """Why the global mapper's model ``rec`` does not fit the photos' logged positions
    ``priors`` (name: ENU), as :func:`avr_mission.recon.sfm.map_and_align` would find once it
    aligned the model; empty when it fits. ``rec`` is not moved."""
    names, locations = logged_cameras(rec, priors)
    sim3 = sim3_to_logged(rec, names, locations, cfg) if len(names) >= 3 else None
    if sim3 is None:
        return (
            f"not to be aligned to its logged positions (no Sim3 with 3 cameras within "
            f"recon.align_max_error_m = {cfg.align_max_error_m} m)"
        )
    return off_its_positions(sim3 * camera_centres(rec, names), locations, cfg.align_max_error_m)


FIT_SHARE = 0.9
"""An aligned model whose cameras lie within ``recon.align_max_error_m`` of their logged
positions for less than this share of its photos does not fit them. Measured: in all 24
models of the benchmark (three scenes, eight rows each) every camera lay within 1 m (at most
0.77 m). The truss bridge's structure scan, matched exhaustively, registered all 96 photos in
one model 22.4 m RMS from its positions (54 within 1 m; the inward-looking orbits matched the
truss's far side to its near side), and the plant's model moved along the gauge by a bundle
adjustment had 56 of 121 within 1 m."""


def off_its_positions(centres: np.ndarray, locations: np.ndarray, max_error_m: float) -> str:
    """Why a model's aligned camera ``centres`` do not fit their logged ``locations``; empty
    when at least :data:`FIT_SHARE` of them lie within ``max_error_m``."""
    d = np.linalg.norm(np.asarray(centres) - np.asarray(locations), axis=1)
    within = int((d <= max_error_m).sum())
    if within >= FIT_SHARE * len(d):
        return ""
    rms = float(np.sqrt(np.mean(d**2)))
    return (
        f"off its logged positions: {within} of {len(d)} cameras within "
        f"recon.align_max_error_m = {max_error_m} m, RMS {rms:.1f} m"
    )


def unfit_to_align(locations: np.ndarray) -> str:
    """Why a Sim3 from these logged camera positions would not fix a model; empty when it would."""
    if len(locations) < 3:
        return f"{len(locations)} photo(s) with a logged position, a Sim3 needs 3"
    spread = np.linalg.svd(locations - locations.mean(axis=0), compute_uv=False)
    across = float(spread[1] / np.sqrt(len(locations)))
    if across < MIN_MODEL_SPREAD_M:
        return (
            f"its cameras lie on a line ({across:.2f} m across it, MIN_MODEL_SPREAD_M = "
            f"{MIN_MODEL_SPREAD_M} m): the roll about it is free"
        )
    return ""


def camera_centres(rec: pycolmap.Reconstruction, names: list[str]) -> np.ndarray:
    """(n, 3) camera centres of the named images."""
    return np.array([rec.find_image_with_name(n).projection_center() for n in names])


def rms_m(centres: np.ndarray, locations: np.ndarray) -> float:
    """RMS distance (m) of camera ``centres`` to ``locations``."""
    return float(np.sqrt(np.mean(np.sum((centres - locations) ** 2, axis=1))))


def join_model(into: pycolmap.Reconstruction, other: pycolmap.Reconstruction) -> int:
    """Add ``other``'s registered images and its points to ``into`` (both in one frame).

    COLMAP's models may share a few images (``max_model_overlap``): ``into`` keeps its own
    pose of those, and ``other``'s points keep only their observations in the images they
    bring (a point left with fewer than two is not added). Returns the images added."""
    added = []
    for image_id, img in other.images.items():
        if not img.has_pose or into.exists_image(image_id):
            continue
        src = other.frames[img.frame_id]
        frame = pycolmap.Frame(
            frame_id=src.frame_id, rig_id=src.rig_id, rig_from_world=src.rig_from_world
        )
        for data_id in src.data_ids:
            frame.add_data_id(data_id)
        into.add_frame(frame)
        points2d = pycolmap.Point2DList([pycolmap.Point2D(p.xy) for p in img.points2D])
        copy = pycolmap.Image(
            name=img.name, points2D=points2d, camera_id=img.camera_id, image_id=image_id
        )
        copy.frame_id = img.frame_id
        into.add_image(copy)
        into.register_frame(src.frame_id)
        added.append(image_id)
    new = set(added)
    for point in other.points3D.values():
        track = [e for e in point.track.elements if e.image_id in new]
        if len(track) >= 2:
            into.add_point3D(point.xyz, pycolmap.Track(track), point.color)
    into.update_point_3d_errors()
    return len(added)
