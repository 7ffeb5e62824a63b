"""Structure from motion with pycolmap on the CPU: features, spatial matching, mapping, ENU.

The steps, each a function over the COLMAP database (``database.db``):

1. :func:`extract` — SIFT on the photos the database does not have yet (one PINHOLE camera
   from photos.json's intrinsics, never refined), and each photo's logged position as a pose
   prior (``Database.write_pose_prior``, Cartesian ENU metres).
2. :func:`match` — spatial matching from those priors (``match_spatial``: each photo against
   its nearest logged neighbours), with COLMAP's watermark check off (it drops true nadir
   pairs). COLMAP skips pairs the database already holds, so a later visit matches only the
   new pairs.
3. :func:`map_and_align` — mapping (``recon.mapper``: GLOMAP's global mapper, COLMAP's
   incremental one, or ``auto``: global, incremental where global registers too few photos
   or its model does not fit the logged positions, :func:`run_mapper`); every model the
   mapper makes is aligned by a Sim3 of its camera centres to their logged positions
   (``align_reconstruction_to_locations``, RANSAC) into the mission's ENU frame, and the
   models are joined into one (:mod:`avr_mission.recon.align`). No bundle adjustment follows
   the Sim3: the mapper's model is adjusted already, and a further one left the reprojection
   error as it was (0.1422 px before and after, on the plant) while it moved the model off its
   logged positions along the gauge (camera centres 0.25 -> 1.52 m RMS, scale 4.5 % off),
   which put most of its points outside the site.
   Photos that do not connect to the largest model (a run of low views under a deck, say)
   form models of their own; the logged positions put them in the same frame, so they are
   kept rather than dropped. A model whose camera centres lie nearly on one line is dropped:
   a Sim3 from them leaves the roll about that line free.

Image names are ``<visit folder name>/<photo>``; the photos are reached through an image root
of symbolic links (one per visit) made for the run, so the visits may live anywhere.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
from numpy.typing import ArrayLike

from avr_mission.config import ReconConfig
from avr_mission.errors import ReconstructionError
from avr_mission.recon.align import (
    camera_centres,
    global_misfit,
    join_model,
    logged_cameras,
    off_its_positions,
    rms_m,
    sim3_to_logged,
    unfit_to_align,
)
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


def _register_in_order(db: pycolmap.Database, camera_id: int, names: list[str]) -> None:
    """Write the photos the database lacks, each with its frame, in flight order, before
    extraction. The extractor's threads write new images in the order they finish, so the
    image ids (and with them the mapper's choices) would change from run to run; with the
    images there, it only adds their features."""
    sensor = pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=camera_id)
    rig = db.read_rig_with_sensor(sensor)
    if rig is None:
        new_rig = pycolmap.Rig()
        new_rig.add_ref_sensor(sensor)
        rig_id = int(db.write_rig(new_rig))
    else:
        rig_id = int(rig.rig_id)
    for name in names:
        if db.exists_image(name):
            continue
        image_id = db.write_image(pycolmap.Image(name=name, camera_id=camera_id))
        frame = pycolmap.Frame()
        frame.rig_id = rig_id
        frame.add_data_id(pycolmap.data_t(sensor_id=sensor, id=image_id))
        db.write_frame(frame)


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
        _register_in_order(db, camera_id, [p.name for p in new])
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
    # one thread: the two-view RANSAC's seeded generator is per thread, so with two the
    # inliers of a pair depend on which pairs that thread verified before (measured: 2 of
    # the truss zig-zag's 1102 pairs differed between two runs on two threads)
    matching = pycolmap.FeatureMatchingOptions(num_threads=1)
    pairing = pycolmap.SpatialPairingOptions(
        ignore_z=False,
        max_num_neighbors=cfg.spatial_neighbors,
        max_distance=cfg.spatial_max_distance_m,
        num_threads=cfg.num_threads,
    )
    verification = pycolmap.TwoViewGeometryOptions(detect_watermark=False)
    verification.ransac.random_seed = 0  # -1 (the default) seeds from the clock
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
class ModelPart:
    """One COLMAP model of a mapping run, as it was judged."""

    images: int
    kept: bool
    align_rms_m: float | None
    why: str
    """Why it was dropped; empty when kept."""

    def to_json(self) -> dict[str, Any]:
        rms = None if self.align_rms_m is None else round(self.align_rms_m, 4)
        return {"images": self.images, "kept": self.kept, "align_rms_m": rms, "why": self.why}


@dataclass
class MappedModel:
    """The mapped and aligned model and what each step took."""

    reconstruction: pycolmap.Reconstruction
    """Every kept model in ENU metres, joined."""
    align_residual_m: float
    """RMS distance of the registered camera centres to their logged positions in ENU."""
    times_s: dict[str, float]
    parts: list[ModelPart]
    """The mapper's models, largest first: the first is the one the others were joined to."""
    warnings: list[str]
    """What the user should know about the model (the largest one far from its positions)."""
    mapper: dict[str, Any] = field(default_factory=dict)
    """Which mapper ran and what each one tried registered (:func:`run_mapper`)."""


def incremental_models(
    db_path: Path, image_root: Path, work: Path, cfg: ReconConfig, earlier_model: Path | None
) -> dict[int, pycolmap.Reconstruction]:
    """COLMAP's incremental mapper over the database (from ``earlier_model`` when given)."""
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
    return dict(models)


GLOBAL_TRACKS_PER_VIEW = 200
"""The global mapper's positioning uses tracks until every photo has this many (GLOMAP's
``track_required_tracks_per_view``; all tracks by default); its retriangulation then
triangulates every match again, so the model keeps all its points. Measured on the village
bench (2 shared cores, load average 8-10): 150 photos 226.8 s with all tracks, 90.0 s with
200 per photo (the incremental mapper: 103.6 s), all registered, points 33,630 both times,
accuracy median / p90 1.7 / 8.6 mm both times; 40 photos 33-57 s -> 16.3 s (global
positioning took 38.7 of 55 s with all tracks)."""


def global_models(
    db_path: Path, image_root: Path, work: Path, cfg: ReconConfig
) -> dict[int, pycolmap.Reconstruction]:
    """GLOMAP (``pycolmap.global_mapping``) over every photo of the database: the camera
    fixed as the incremental mapper keeps it (no focal length, principal point or extra
    parameter refined), seeded, models of fewer than 10 photos left out (the incremental
    mapper's ``min_model_size``), positioning on :data:`GLOBAL_TRACKS_PER_VIEW` tracks per
    photo."""
    options = pycolmap.GlobalPipelineOptions(
        num_threads=cfg.num_threads, random_seed=0, ignore_watermarks=True, min_model_size=10
    )
    m = options.mapper
    m.num_threads = cfg.num_threads
    m.random_seed = 0
    m.rotation_averaging.random_seed = 0
    m.global_positioning.random_seed = 0
    m.retriangulation.random_seed = 0
    m.track_required_tracks_per_view = GLOBAL_TRACKS_PER_VIEW
    m.bundle_adjustment.refine_focal_length = False
    m.bundle_adjustment.refine_principal_point = False
    m.bundle_adjustment.refine_extra_params = False
    work.mkdir(parents=True, exist_ok=True)
    quiet_glog()
    return dict(pycolmap.global_mapping(db_path, image_root, work, options=options))


def _largest(models: dict[int, pycolmap.Reconstruction]) -> int:
    return max((int(r.num_reg_images()) for r in models.values()), default=0)


def run_mapper(
    db_path: Path,
    image_root: Path,
    priors: Mapping[str, ArrayLike],
    work: Path,
    cfg: ReconConfig,
    earlier_model: Path | None = None,
) -> tuple[dict[int, pycolmap.Reconstruction], dict[str, Any]]:
    """The models of ``cfg.mapper`` (see :class:`~avr_mission.config.ReconConfig`) over the
    photos whose logged positions are ``priors`` (name: ENU), and what ran: ``{"mapper":
    "global" | "incremental", "tried": [...], "global_registered", "global_models",
    "global_misfit" (why the global model does not fit the logged positions; empty where it
    does or was not checked), "incremental_registered" (None where that mapper did not run),
    "why": why ``auto`` fell back (empty when it did not), "times_s"}``."""
    info: dict[str, Any] = {
        "setting": cfg.mapper,
        "mapper": "",
        "global_registered": None,
        "global_models": None,
        "global_misfit": "",
        "incremental_registered": None,
        "incremental_models": None,
        "why": "",
        "times_s": {},
    }
    n_photos = len(priors)
    models: dict[int, pycolmap.Reconstruction] = {}
    if cfg.mapper in ("auto", "global"):
        t0 = time.perf_counter()
        models = global_models(db_path, image_root, work / "global", cfg)
        info["times_s"]["global"] = round(time.perf_counter() - t0, 3)
        info.update(mapper="global", global_registered=_largest(models))
        info["global_models"] = len(models)
        if cfg.mapper == "auto":
            need = cfg.global_min_registered_share * n_photos
            if models:
                largest = max(models.values(), key=lambda r: int(r.num_reg_images()))
                info["global_misfit"] = global_misfit(largest, priors, cfg)
            if len(models) > 1:
                info["why"] = f"the global mapper made {len(models)} models"
            elif _largest(models) < need:
                info["why"] = (
                    f"the global mapper registered {_largest(models)} of {n_photos} photos, "
                    f"fewer than recon.global_min_registered_share = "
                    f"{cfg.global_min_registered_share}"
                )
            elif info["global_misfit"]:
                info["why"] = f"the global mapper's model is {info['global_misfit']}"
    if cfg.mapper == "incremental" or info["why"]:
        if info["why"]:
            log.info("%s: the incremental mapper instead", info["why"])
        global_kept = models
        t0 = time.perf_counter()
        models = incremental_models(db_path, image_root, work / "incremental", cfg, earlier_model)
        info["times_s"]["incremental"] = round(time.perf_counter() - t0, 3)
        info.update(mapper="incremental", incremental_registered=_largest(models))
        info["incremental_models"] = len(models)
        if info["why"] and _largest(global_kept) > _largest(models):
            if info["global_misfit"] and info["global_misfit"] not in info["why"]:
                info["why"] += (
                    f"; its largest model, though larger than the incremental mapper's "
                    f"({_largest(models)}), is {info['global_misfit']}"
                )
            elif not info["global_misfit"]:
                info["why"] += (
                    f"; the global model kept, as the incremental mapper's largest holds "
                    f"{_largest(models)}"
                )
                log.info("the global mapper's models kept: %s", info["why"])
                models = global_kept
                info["mapper"] = "global"
    return models, info


def map_and_align(
    db_path: Path,
    image_root: Path,
    photos: list[Photo],
    work: Path,
    cfg: ReconConfig,
    earlier_model: Path | None = None,
) -> MappedModel:
    """Mapping (``cfg.mapper``: :func:`run_mapper`), a Sim3 of each model to the logged
    positions, and the models joined into one.

    With ``earlier_model`` (the COLMAP model of an earlier reconstruction whose database this
    one extends) the incremental mapper starts from it and registers only the new photos,
    instead of mapping every photo again; the global mapper maps every photo anyway.

    Raises
    ------
    ReconstructionError
        No model, fewer than ``cfg.min_registered_fraction`` of the photos registered, or no
        alignment of the largest model to the logged positions.
    """
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    priors = {p.name: p.prior_position_enu_m for p in photos}
    models, mapper = run_mapper(db_path, image_root, priors, work, cfg, earlier_model)
    times["map"] = time.perf_counter() - t0
    need = max(3, int(np.ceil(cfg.min_registered_fraction * len(photos))))
    where = ", ".join(dict.fromkeys(str(p.file.parent) for p in photos))
    ranked = sorted(models.values(), key=lambda r: r.num_reg_images(), reverse=True)

    def too_few(n_reg: int) -> ReconstructionError:
        return ReconstructionError(
            f"{where}: only {n_reg} of {len(photos)} photos registered (need {need}, "
            f"recon.min_registered_fraction = {cfg.min_registered_fraction}); the photos "
            "overlap too little or lack texture, fly with more overlap"
        )

    if not ranked:
        raise too_few(0)
    t_align = 0.0
    parts: list[ModelPart] = []
    warnings: list[str] = []
    kept: list[pycolmap.Reconstruction] = []
    for k, rec in enumerate(ranked):
        t0 = time.perf_counter()
        names, locations = logged_cameras(rec, priors)
        why = "" if k == 0 else unfit_to_align(locations)
        sim3 = None if why else sim3_to_logged(rec, names, locations, cfg)
        if sim3 is None:
            if k == 0:
                raise ReconstructionError(
                    f"{db_path}: the model cannot be aligned to the logged positions (no Sim3 "
                    f"with 3 cameras within recon.align_max_error_m = {cfg.align_max_error_m} "
                    "m); check the photos' prior_position_enu_m"
                )
            why = why or (
                f"no Sim3 with 3 cameras within recon.align_max_error_m = {cfg.align_max_error_m} m"
            )
            t_align += time.perf_counter() - t0
            parts.append(ModelPart(len(names), False, None, why))
            log.info("dropped a model of %d photos: %s", len(names), why)
            continue
        rec.transform(sim3)
        t_align += time.perf_counter() - t0
        centres = camera_centres(rec, names)
        rms = rms_m(centres, locations)
        misfit = off_its_positions(centres, locations, cfg.align_max_error_m)
        if misfit and k > 0:
            parts.append(ModelPart(len(names), False, rms, misfit))
            log.info("dropped a model of %d photos: %s", len(names), misfit)
            continue
        if misfit:
            warnings.append(
                f"the largest model ({len(names)} photos) is {misfit}: it is most likely "
                "wrong (repeated structure matched to the wrong side, or a bent chain); "
                "fly with more overlap or from fewer directions at a time"
            )
            log.warning(warnings[-1])
        parts.append(ModelPart(len(names), True, rms, ""))
        kept.append(rec)
    t0 = time.perf_counter()
    joined = kept[0]
    for other in kept[1:]:
        join_model(joined, other)
    times["align"] = t_align + time.perf_counter() - t0
    n_reg = joined.num_reg_images()
    if n_reg < need:
        raise too_few(n_reg)
    names = [img.name for img in joined.images.values() if img.has_pose and img.name in priors]
    locations = np.array([priors[n] for n in names], dtype=np.float64)
    residual = rms_m(camera_centres(joined, names), locations)
    log.info(
        "aligned %d cameras in %d model(s) to their logged positions: RMS %.3f m",
        len(names),
        len(kept),
        residual,
    )
    return MappedModel(joined, residual, times, parts, warnings, mapper)
