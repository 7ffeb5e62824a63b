"""Structure from motion with pycolmap on the CPU: features, spatial matching, mapping, ENU.

The steps, each a function over the COLMAP database (``database.db``):

1. :func:`extract` — SIFT on the photos the database does not have yet (one PINHOLE camera
   from photos.json's intrinsics, never refined), and each photo's logged position as a pose
   prior (``Database.write_pose_prior``, Cartesian ENU metres).
2. :func:`match` — spatial matching from those priors (``match_spatial``: each photo against
   its nearest logged neighbours), with COLMAP's watermark check off (it drops true nadir
   pairs). COLMAP skips pairs the database already holds, so a later visit matches only the
   new pairs.
3. :func:`map_and_align` — incremental mapping, the largest model kept, a Sim3 that aligns the
   camera centres to the logged positions (``align_reconstruction_to_locations``, RANSAC), then
   bundle adjustment in the mission's ENU frame.

Image names are ``<visit folder name>/<photo>``; the photos are reached through an image root
of symbolic links (one per visit) made for the run, so the visits may live anywhere.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from avr_mission.config import ReconConfig
from avr_mission.errors import ReconstructionError
from avr_mission.recon.visits import Photo, Visit
from avr_mission.render.camera import Intrinsics

log = logging.getLogger(__name__)


def quiet_glog() -> None:
    """glog errors only (pycolmap logs every step at INFO). Set again before every pycolmap
    call: a call can leave it lowered (measured: visit 2's extraction logged every photo
    after the first reconstruction's bundle adjustment)."""
    pycolmap.logging.minloglevel = 2


quiet_glog()


def link_image_root(visits: list[Visit], root: Path) -> Path:
    """An image folder whose ``<visit name>/`` entries link to each visit's ``photos/``."""
    root.mkdir(parents=True, exist_ok=True)
    for v in visits:
        link = root / v.name
        if not link.exists():
            os.symlink((v.folder / "photos").resolve(), link, target_is_directory=True)
    return root


def _camera_id(db: pycolmap.Database, camera: Intrinsics) -> int:
    """The database's camera with these intrinsics, written when there is none."""
    for cam in db.read_all_cameras():
        if (
            cam.model == pycolmap.CameraModelId.PINHOLE
            and (cam.width, cam.height) == (camera.width_px, camera.height_px)
            and np.allclose(cam.params, camera.params, rtol=0, atol=1e-6)
        ):
            return int(cam.camera_id)
    new = pycolmap.Camera(
        model="PINHOLE",
        width=camera.width_px,
        height=camera.height_px,
        params=camera.params,
    )
    new.has_prior_focal_length = True
    return int(db.write_camera(new))


def extract(
    db_path: Path, image_root: Path, photos: list[Photo], camera: Intrinsics, cfg: ReconConfig
) -> int:
    """SIFT features and pose priors for the photos the database lacks.

    Returns
    -------
    int
        How many photos had their features extracted (0 when the database had them all).
    """
    db = pycolmap.Database.open(db_path)
    try:
        known = {img.name for img in db.read_all_images() if db.exists_keypoints(img.image_id)}
        new = [p for p in photos if p.name not in known]
        if not new:
            return 0
        camera_id = _camera_id(db, camera)
    finally:
        db.close()
    reader = pycolmap.ImageReaderOptions(
        camera_model="PINHOLE",
        camera_params=",".join(repr(v) for v in camera.params),
        existing_camera_id=camera_id,
    )
    extraction = pycolmap.FeatureExtractionOptions(
        num_threads=cfg.num_threads, max_image_size=cfg.max_image_size_px
    )
    extraction.sift.max_num_features = cfg.max_num_features
    extraction.sift.first_octave = cfg.sift_first_octave
    quiet_glog()
    pycolmap.extract_features(
        db_path,
        image_root,
        image_names=[p.name for p in new],
        camera_mode=pycolmap.CameraMode.SINGLE,
        reader_options=reader,
        extraction_options=extraction,
        device=pycolmap.Device.cpu,
    )
    db = pycolmap.Database.open(db_path)
    try:
        by_name = {img.name: img for img in db.read_all_images()}
        missing = [p.name for p in new if p.name not in by_name]
        if missing:
            raise ReconstructionError(
                f"{image_root / missing[0]}: COLMAP could not read {len(missing)} photo(s); "
                "check that they are valid JPEGs"
            )
        with_prior = {pp.corr_data_id.id for pp in db.read_all_pose_priors()}
        for p in new:
            img = by_name[p.name]
            if img.image_id in with_prior:
                continue
            db.write_pose_prior(
                pycolmap.PosePrior(
                    position=np.asarray(p.prior_position_enu_m, dtype=np.float64),
                    position_covariance=np.eye(3) * cfg.align_max_error_m**2,
                    coordinate_system=pycolmap.PosePriorCoordinateSystem.CARTESIAN,
                    corr_data_id=img.data_id,
                )
            )
    finally:
        db.close()
    return len(new)


def match(db_path: Path, cfg: ReconConfig) -> int:
    """Spatial matching from the pose priors; returns the number of image pairs in the database."""
    matching = pycolmap.FeatureMatchingOptions(num_threads=cfg.num_threads)
    pairing = pycolmap.SpatialPairingOptions(
        ignore_z=False,
        max_num_neighbors=cfg.spatial_neighbors,
        max_distance=cfg.spatial_max_distance_m,
        num_threads=cfg.num_threads,
    )
    verification = pycolmap.TwoViewGeometryOptions(detect_watermark=False)
    quiet_glog()
    pycolmap.match_spatial(
        db_path,
        matching_options=matching,
        pairing_options=pairing,
        verification_options=verification,
        device=pycolmap.Device.cpu,
    )
    db = pycolmap.Database.open(db_path)
    try:
        return int(db.num_matched_image_pairs())
    finally:
        db.close()


@dataclass
class MappedModel:
    """The mapped, aligned and adjusted model and what each step took."""

    reconstruction: pycolmap.Reconstruction
    enu_from_model: pycolmap.Sim3d
    """The Sim3 that took the mapper's frame to ENU metres."""
    align_residual_m: float
    """RMS distance of the registered camera centres to their logged positions after BA."""
    times_s: dict[str, float]


def map_and_align(
    db_path: Path,
    image_root: Path,
    photos: list[Photo],
    work: Path,
    cfg: ReconConfig,
    earlier_model: Path | None = None,
) -> MappedModel:
    """Incremental mapping, Sim3 alignment to the logged positions, bundle adjustment.

    With ``earlier_model`` (the COLMAP model of an earlier reconstruction whose database this
    one extends) the mapper starts from it and registers only the new photos, instead of
    mapping every photo again.

    Raises
    ------
    ReconstructionError
        No model, fewer than ``cfg.min_registered_fraction`` of the photos registered, or no
        alignment to the logged positions.
    """
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    options = pycolmap.IncrementalPipelineOptions(
        num_threads=cfg.num_threads,
        ba_refine_focal_length=False,
        ba_refine_principal_point=False,
        ba_refine_extra_params=False,
        ignore_watermarks=True,
        random_seed=0,
        ba_global_frames_ratio=cfg.global_ba_growth,
        ba_global_points_ratio=cfg.global_ba_growth,
    )
    options.mapper.num_threads = cfg.num_threads
    options.mapper.random_seed = 0
    work.mkdir(parents=True, exist_ok=True)
    quiet_glog()
    start = str(earlier_model) if earlier_model is not None else ""
    models = pycolmap.incremental_mapping(
        db_path, image_root, work, options=options, input_path=start
    )
    times["map"] = time.perf_counter() - t0
    need = max(3, int(np.ceil(cfg.min_registered_fraction * len(photos))))
    where = ", ".join(dict.fromkeys(str(p.file.parent) for p in photos))
    rec = max(models.values(), key=lambda r: r.num_reg_images()) if models else None
    n_reg = rec.num_reg_images() if rec is not None else 0
    if rec is None or n_reg < need:
        raise ReconstructionError(
            f"{where}: only {n_reg} of {len(photos)} photos registered (need {need}, "
            f"recon.min_registered_fraction = {cfg.min_registered_fraction}); the photos "
            "overlap too little or lack texture, fly with more overlap"
        )
    t0 = time.perf_counter()
    priors = {p.name: p.prior_position_enu_m for p in photos}
    names = [img.name for img in rec.images.values() if img.has_pose and img.name in priors]
    locations = np.array([priors[n] for n in names], dtype=np.float64)
    ransac = pycolmap.RANSACOptions(max_error=cfg.align_max_error_m, random_seed=0)
    sim3 = pycolmap.align_reconstruction_to_locations(rec, names, locations, 3, ransac)
    if sim3 is None:
        raise ReconstructionError(
            f"{db_path}: the model cannot be aligned to the logged positions (no Sim3 with "
            f"3 cameras within recon.align_max_error_m = {cfg.align_max_error_m} m); check "
            "the photos' prior_position_enu_m"
        )
    rec.transform(sim3)
    times["align"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    ba = pycolmap.BundleAdjustmentOptions(
        refine_focal_length=False, refine_principal_point=False, refine_extra_params=False
    )
    ba.print_summary = False
    ba.ceres.solver_options.num_threads = cfg.num_threads
    quiet_glog()
    pycolmap.bundle_adjustment(rec, ba)
    times["ba"] = time.perf_counter() - t0
    centres = np.array([rec.find_image_with_name(n).projection_center() for n in names])
    residual = float(np.sqrt(np.mean(np.sum((centres - locations) ** 2, axis=1))))
    log.info("aligned %d cameras to their logged positions: RMS %.3f m", len(names), residual)
    return MappedModel(rec, sim3, residual, times)
