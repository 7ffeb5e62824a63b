"""``avr-mission evaluate RECON --truth TRUE.ply --out EVAL``: the reconstruction against truth.

Figures (``metrics.json``, ``docs/CONTRACTS.md`` section 4):

- **accuracy**: distance of every reconstructed point to the true surface (exact closest
  point), mm: mean, median, p90; **precision** at tau: share of points within tau. Both over
  the points inside the truth's bounding box grown by tau + ``evaluate.crop_margin_m`` (the
  crop box: a site's surroundings are not part of its truth).
- **completeness** at tau: share of the true surface area (area-uniform seeded samples) within
  tau of a reconstructed point, over the whole true mesh and over the part any photo saw
  (faces in the visits' ``truth/*.faces.npy``); **F-score** = 2 P R / (P + R) with the latter.
- **depth error** (the paper's): for every registered photo, the points it observes are
  projected through its *reconstructed* (ENU-aligned) pose; their depth is compared with the
  ground-truth depth map at the same pixel (pixels nearer than ``evaluate.max_depth_m`` whose
  rendered face is the truth's, not the simulated world's backdrop ground), mm:
  mean, std, median, p90. **Pixel completeness**: share of the ground-truth pixels of all photos
  taken that got a reconstructed depth. For a sparse model both are sparse by nature, and
  ``metrics.json`` says ``"model": "sparse"``.

These top-level figures are always the SfM points'. For a dense model ``metrics.json`` adds a
``dense`` object beside them (:mod:`avr_mission.recon.evaldense`): the same figures of
``dense/points.ply`` at every ``evaluate.dense_taus_m``, the depth error and pixel
completeness of the dense cloud rendered into every photo (and of the depth maps alone), and
the share missing per region of the truth and why.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from avr_mission import mesh as meshmod
from avr_mission.config import Config
from avr_mission.errors import ReconstructionError, VisitError
from avr_mission.fileio import StagedDir, atomic_write_text, read_json
from avr_mission.raycast import SceneIndex
from avr_mission.recon import dense as dense_step
from avr_mission.recon.evaldense import dense_metrics, truth_depth
from avr_mission.recon.points import read_points_ply, stats_mm
from avr_mission.recon.reconstruct import read_report

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
METRICS_FORMAT = "avr-mission evaluate 1"


@dataclass
class DepthSamples:
    """Reconstructed vs ground-truth depth at the same pixels, over all photos."""

    error_m: FloatArray
    """(n,) float, |reconstructed - true| depth, metres."""
    pixels_with_depth: int
    pixels_valid: int
    photos_compared: int
    photos_total: int


def _photos_of(report: dict[str, Any]) -> list[tuple[str, Path, dict[str, Any]]]:
    """(database name, visit folder, photos.json entry) of every photo the report lists."""
    out = []
    for visit in report.get("visits", []):
        folder = Path(visit)
        manifest = folder / "photos.json"
        raw = read_json(
            manifest, VisitError, "missing; evaluate reads the visits the reconstruction lists"
        )
        for e in raw.get("photos", []):
            out.append((f"{folder.name}/{e['name']}", folder, e))
    return out


def observed_faces(
    photos: list[tuple[str, Path, dict[str, Any]]], n_faces: int
) -> NDArray[np.bool_]:
    """(n_faces,) bool: faces of the true mesh that some photo's ``faces.npy`` shows."""
    seen = np.zeros(n_faces, dtype=bool)
    for _, folder, e in photos:
        path = folder / str(e.get("faces", ""))
        if not e.get("faces") or not path.is_file():
            continue
        ids = np.load(path)
        ids = ids[(ids >= 0) & (ids < n_faces)]
        seen[np.unique(ids)] = True
    return seen


def depth_samples(
    rec: pycolmap.Reconstruction,
    photos: list[tuple[str, Path, dict[str, Any]]],
    max_depth_m: float,
    n_truth_faces: int,
) -> DepthSamples:
    """The paper's depth comparison at the pixels where the model has a depth (of the truth's
    pixels, :func:`evaldense.truth_depth`)."""
    errors: list[FloatArray] = []
    with_depth = valid_total = compared = total = 0
    for name, folder, e in photos:
        if not e.get("depth") or not (folder / e["depth"]).is_file():
            continue
        gt, valid = truth_depth(folder, e, max_depth_m, n_truth_faces)
        total += 1
        valid_total += int(valid.sum())
        img = rec.find_image_with_name(name)
        if img is None or not img.has_pose:
            continue
        ids = [p.point3D_id for p in img.get_observation_points2D()]
        if not ids:
            continue
        xyz = np.array([rec.points3D[i].xyz for i in ids])
        P = img.cam_from_world().matrix()
        cam = (xyz @ P[:, :3].T) + P[:, 3]
        z = cam[:, 2]
        front = z > 0
        uv = np.asarray(rec.camera(img.camera_id).img_from_cam(cam[front]))
        z = z[front]
        col, row = np.floor(uv[:, 0]).astype(np.int64), np.floor(uv[:, 1]).astype(np.int64)
        h, w = gt.shape
        inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
        col, row, z = col[inside], row[inside], z[inside]
        ok = valid[row, col]
        col, row, z = col[ok], row[ok], z[ok]
        errors.append(np.abs(z - gt[row, col]).astype(np.float64))
        with_depth += len(np.unique(row * w + col))
        compared += 1
    err = np.concatenate(errors) if errors else np.zeros(0)
    return DepthSamples(err, with_depth, valid_total, compared, total)


def evaluate(recon: Path, truth: Path, out: Path, cfg: Config, plot: bool = True) -> dict[str, Any]:
    """Evaluate ``recon`` against the true mesh; write ``metrics.json`` (+ PNGs) into ``out``.

    Raises
    ------
    MeshError
        The truth mesh is missing, unreadable or in other units (mm, km).
    ReconstructionError, VisitError
        Not a reconstruction folder, or its visits cannot be read.
    """
    ev = cfg.evaluate
    recon = Path(recon)
    report = read_report(recon)
    true_mesh = meshmod.load_mesh(truth)
    points_path = recon / "points.ply"
    if not points_path.is_file():
        raise ReconstructionError(f"{points_path}: missing; run `avr-mission reconstruct` again")
    pts = read_points_ply(points_path)
    if len(pts) == 0:
        raise ReconstructionError(f"{points_path}: no points to evaluate")
    sparse = recon / "sparse" / "0"
    try:
        rec = pycolmap.Reconstruction(sparse)
    except Exception as exc:  # pycolmap raises RuntimeError/ValueError for a bad model
        raise ReconstructionError(f"{sparse}: not a readable COLMAP model ({exc})") from None
    photos = _photos_of(report)
    index = SceneIndex(true_mesh)
    lo, hi = true_mesh.bounds
    grow = ev.tau_m + ev.crop_margin_m
    in_crop = np.all((pts >= lo - grow) & (pts <= hi + grow), axis=1)
    if not in_crop.any():
        raise ReconstructionError(
            f"{points_path}: none of its {len(pts)} points lies within {grow:.2f} m "
            f"(evaluate.tau_m + crop_margin_m) of the bounding box of {truth}; is the truth "
            "mesh in the mission's ENU frame and in metres?"
        )
    dist_m, _ = index.closest_faces(pts[in_crop])
    samples, sample_face = trimesh.sample.sample_surface(
        true_mesh, ev.surface_samples, seed=ev.seed
    )
    gap_m, _ = cKDTree(pts).query(samples, workers=-1)
    covered = gap_m <= ev.tau_m
    seen = observed_faces(photos, len(true_mesh.faces))[sample_face]
    sample_face = np.asarray(sample_face, dtype=np.int64)
    precision = float(np.mean(dist_m <= ev.tau_m))
    completeness = float(np.mean(covered))
    completeness_seen = float(np.mean(covered[seen])) if seen.any() else None
    # Recall over the whole true surface, as Tanks and Temples defines the F-score: over the
    # faces a method's own photos saw, a method that photographs little is judged on little
    # (gvs on the plant saw 9 % of the surface and scored the best F-score of all).
    recall = completeness
    f_score = 2 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    depth = depth_samples(rec, photos, ev.max_depth_m, len(true_mesh.faces))
    metrics: dict[str, Any] = {
        "format": METRICS_FORMAT,
        "model": report.get("model", "sparse"),
        "reconstruction": str(recon.resolve()),
        "truth": str(Path(truth).resolve()),
        "points": len(pts),
        "points_outside_crop": int((~in_crop).sum()),
        "crop_margin_m": ev.crop_margin_m,
        "images_registered": report.get("images_registered"),
        "images_total": report.get("images_total"),
        "tau_m": ev.tau_m,
        "accuracy_mm": stats_mm(dist_m),
        "precision": precision,
        "completeness": completeness,
        "completeness_observed": completeness_seen,
        "observed_area_share": float(np.mean(seen)),
        "f_score": f_score,
        "depth_error_mm": stats_mm(depth.error_m),
        "depth_pixels_compared": len(depth.error_m),
        "pixel_completeness": depth.pixels_with_depth / depth.pixels_valid
        if depth.pixels_valid
        else None,
        "depth_photos_compared": depth.photos_compared,
        "depth_photos_total": depth.photos_total,
        "max_depth_m": ev.max_depth_m,
    }
    if metrics["model"] == "sparse":
        metrics["note"] = (
            "sparse model: depth error and pixel completeness come from the SfM points each "
            "photo observes, not from dense depth maps"
        )
    else:
        dense_file = recon / dense_step.POINTS
        if not dense_file.is_file():
            raise ReconstructionError(
                f"{dense_file}: missing though report.json says the model is dense; run "
                "`avr-mission reconstruct ... --resume` on it again"
            )
        metrics["note"] = (
            "the top-level figures are the sparse model's (SfM points, points.ply); the "
            "dense model's (dense/points.ply and its depth maps) are under `dense`"
        )
        metrics["dense"], _ = dense_metrics(
            recon, report, true_mesh, index, samples, sample_face, seen, photos, ev
        )
    with StagedDir(out) as stage:
        atomic_write_text(stage.path / "metrics.json", json.dumps(metrics, indent=1) + "\n")
        if plot:
            from avr_mission.recon.evalplot import write_plots

            write_plots(stage.path, metrics, dist_m, samples, covered, seen, depth.error_m)
    return metrics
