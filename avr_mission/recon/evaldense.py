"""The dense model against the truth: ``metrics.json``'s ``dense`` object (beside the sparse).

- **accuracy, precision, completeness, F-score** of ``dense/points.ply`` at every
  ``evaluate.dense_taus_m`` (50, 100, 200 mm), as :mod:`avr_mission.recon.evaluate` computes
  them for the SfM points (the same crop box and the same seeded samples of the true surface).
- **depth error** (mean, std, mm) and **pixel completeness** (%), the paper's: every photo's
  geometric depth map (the maps fusion read, in the photo's reconstructed camera) against the
  rendered truth depth at the same pixel, the truth taken at the depth map's size; the pixels
  of photos without a depth map count as missing. A tiled reconstruction keeps no depth
  map (they stay on the workers): both are None.
- **regions**: the true surface's samples classed by their face's normal and by whether
  something is above them (:func:`classify_regions`: roof, wall, under an overhang, ground,
  underside);
  per region, the share missing at ``evaluate.tau_m`` and why (:func:`views_per_sample`): not
  seen by any photo, seen by one only (no stereo possible), or seen by two or more with no
  dense match.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from avr_mission.config import EvaluateConfig
from avr_mission.raycast import SceneIndex
from avr_mission.recon import dense as dense_step
from avr_mission.recon.depthmaps import read_colmap_array
from avr_mission.recon.points import read_points_ply, stats_mm

FloatArray = NDArray[np.float64]

REGIONS = ("roof", "wall", "under_overhang", "ground", "underside")
"""Up-facing: roof, ground, or under an overhang (something above it); walls; downward-facing
(the underside of a canopy or roof overhang, the bottom of a closed mesh)."""
GROUND_BAND_M = 0.5
"""Up-facing true surface within this height (metres) of the ground level (the 5th percentile
of the up-facing samples' heights) is ground; higher, roof."""
WALL_MAX_NZ = 0.5
"""Faces whose normal's up component is below this (in size) are walls."""


def classify_regions(
    index: SceneIndex, mesh: trimesh.Trimesh, samples: FloatArray, sample_face: NDArray[np.int64]
) -> NDArray[np.int64]:
    """(n,) index into :data:`REGIONS` of every surface sample."""
    nz = np.asarray(mesh.face_normals)[sample_face, 2]
    up = np.tile([0.0, 0.0, 1.0], (len(samples), 1))
    lift = samples + 1e-3 * np.asarray(mesh.face_normals)[sample_face] + np.array([0, 0, 1e-3])
    covered = index.rays_blocked(lift, up, np.inf)
    region = np.full(len(samples), REGIONS.index("roof"))
    upward = nz >= WALL_MAX_NZ
    ground_z = float(np.percentile(samples[upward, 2], 5)) if upward.any() else 0.0
    region[upward & (samples[:, 2] <= ground_z + GROUND_BAND_M)] = REGIONS.index("ground")
    region[covered & upward] = REGIONS.index("under_overhang")
    region[np.abs(nz) < WALL_MAX_NZ] = REGIONS.index("wall")
    region[nz <= -WALL_MAX_NZ] = REGIONS.index("underside")
    return region


ENCLOSED_DIRS = 64
"""Directions tried (seeded, in the hemisphere in front of each sample) to tell whether any
camera could see a true surface sample at all."""


def enclosed_samples(
    index: SceneIndex, samples: FloatArray, normals: FloatArray, seed: int = 0
) -> NDArray[np.bool_]:
    """(n,) bool: true surface samples from which no ray in front of the surface leaves the
    scene (the ground under a closed building, the inside of a closed box): no photo from
    anywhere can see them, so they say nothing about the flights."""
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(ENCLOSED_DIRS, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = np.zeros(len(samples), dtype=bool)  # True: some ray left
    origins = samples + 1e-3 * normals
    for direction in dirs:
        todo = np.flatnonzero((normals @ direction > 0.05) & ~out)
        if todo.size == 0:
            continue
        blocked = index.rays_blocked(
            origins[todo], np.broadcast_to(direction, (todo.size, 3)), np.inf
        )
        out[todo[~blocked]] = True
    return ~out


def views_per_sample(
    samples: FloatArray,
    normals: FloatArray,
    photos: list[tuple[str, Path, dict[str, Any]]],
    camera: dict[str, Any],
) -> NDArray[np.int64]:
    """(n,) how many photos saw each surface sample: in the photo, facing it, and at the
    rendered truth depth of its pixel (within 2 % or 5 cm), through the photo's true pose."""
    K = np.array(
        [
            [camera["fx_px"], 0.0, camera["cx_px"]],
            [0.0, camera["fy_px"], camera["cy_px"]],
            [0.0, 0.0, 1.0],
        ]
    )
    count = np.zeros(len(samples), np.int64)
    for _, folder, e in photos:
        if not e.get("depth") or "render_R_enu_from_cam" not in e:
            continue
        path = folder / e["depth"]
        if not path.is_file():
            continue
        gt = np.load(path)
        R = np.asarray(e["render_R_enu_from_cam"], dtype=np.float64)  # columns: camera axes
        c = np.asarray(e["render_position_enu_m"], dtype=np.float64)
        cam = (samples - c) @ R
        z = cam[:, 2]
        front = (z > 1e-3) & (np.einsum("ni,ni->n", normals, c - samples) > 0)
        with np.errstate(all="ignore"):
            uv = cam @ K.T
            col = np.floor(uv[:, 0] / uv[:, 2])
            row = np.floor(uv[:, 1] / uv[:, 2])
        h, w = gt.shape
        ok = front & (col >= 0) & (col < w) & (row >= 0) & (row < h)
        idx = np.flatnonzero(ok)
        d = gt[row[idx].astype(np.int64), col[idx].astype(np.int64)]
        hit = np.isfinite(d) & (np.abs(d - z[idx]) <= np.maximum(0.05, 0.02 * z[idx]))
        count[idx[hit]] += 1
    return count


def depth_map_samples(
    recon: Path, photos: list[tuple[str, Path, dict[str, Any]]], max_depth_m: float
) -> dict[str, Any]:
    """The paper's depth error and pixel completeness from the geometric depth maps."""
    ws = recon / dense_step.DENSE_DIR
    errors: list[FloatArray] = []
    with_depth = valid_total = compared = total = 0
    if not (ws / "stereo").is_dir():  # a tiled reconstruction: its depth maps stayed on the workers
        return {
            "depth_error_mm": stats_mm(np.zeros(0)),
            "depth_pixels_compared": 0,
            "pixel_completeness": None,
            "depth_photos_compared": 0,
            "depth_photos_total": 0,
        }
    for name, folder, e in photos:
        if not e.get("depth") or not (folder / e["depth"]).is_file():
            continue
        gt_full = np.load(folder / e["depth"])
        path = dense_step.map_path(ws, "depth", name)
        total += 1
        if not path.is_file():
            valid_total += int((np.isfinite(gt_full) & (gt_full < max_depth_m)).sum())
            continue
        depth = read_colmap_array(path)
        h, w = depth.shape
        # the truth at the depth map's pixels: the centre of map pixel c is photo pixel
        # coordinate (c + 0.5) W / w (the workspace's cameras are shifted to that convention)
        H, W = gt_full.shape
        rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(np.int64), H - 1)
        cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(np.int64), W - 1)
        gt = gt_full[np.ix_(rows, cols)]
        valid = np.isfinite(gt) & (gt < max_depth_m)
        # pixel counts at the photo's size: each map pixel stands for (H / h) x (W / w)
        per = (H * W) / (h * w)
        valid_total += round(float(valid.sum()) * per)
        has = valid & (depth > 0)
        with_depth += round(float(has.sum()) * per)
        errors.append(np.abs(depth[has] - gt[has]).astype(np.float64))
        compared += 1
    err = np.concatenate(errors) if errors else np.zeros(0)
    return {
        "depth_error_mm": stats_mm(err),
        "depth_pixels_compared": len(err),
        "pixel_completeness": with_depth / valid_total if valid_total else None,
        "depth_photos_compared": compared,
        "depth_photos_total": total,
    }


def dense_metrics(
    recon: Path,
    report: dict[str, Any],
    true_mesh: trimesh.Trimesh,
    index: SceneIndex,
    samples: FloatArray,
    sample_face: NDArray[np.int64],
    seen: NDArray[np.bool_],
    photos: list[tuple[str, Path, dict[str, Any]]],
    ev: EvaluateConfig,
) -> tuple[dict[str, Any], FloatArray]:
    """``metrics.json``'s ``dense`` object, and the points' distances to the truth (m)."""
    pts = read_points_ply(recon / dense_step.POINTS)
    lo, hi = true_mesh.bounds
    grow = max(ev.dense_taus_m) + ev.crop_margin_m
    in_crop = np.all((pts >= lo - grow) & (pts <= hi + grow), axis=1)
    dist_m, _ = index.closest_faces(pts[in_crop]) if in_crop.any() else (np.zeros(0), None)
    gap_m, _ = cKDTree(pts).query(samples, workers=-1)
    normals = np.asarray(true_mesh.face_normals)[sample_face]
    enclosed = enclosed_samples(index, samples, normals)
    visible = ~enclosed
    at_tau = []
    for tau in ev.dense_taus_m:
        precision = float(np.mean(dist_m <= tau)) if len(dist_m) else 0.0
        covered = gap_m <= tau
        completeness = float(np.mean(covered))
        f = 2 * precision * completeness / (precision + completeness)
        at_tau.append(
            {
                "tau_m": tau,
                "precision": precision,
                "completeness": completeness,
                "completeness_observed": float(np.mean(covered[seen])) if seen.any() else None,
                "completeness_visible": float(np.mean(covered[visible])) if visible.any() else None,
                "f_score": f if precision + completeness > 0 else 0.0,
            }
        )
    region = classify_regions(index, true_mesh, samples, sample_face)
    views = views_per_sample(samples, normals, photos, report["camera"])
    missing = gap_m > ev.tau_m
    regions: dict[str, Any] = {"tau_m": ev.tau_m}
    for k, name in enumerate(REGIONS):
        here = region == k
        n = int(here.sum())
        miss = missing & here

        def share(mask: NDArray[np.bool_], n: int = n) -> float | None:
            return float(mask.sum() / n) if n else None

        regions[name] = {
            "area_share": float(n / len(samples)),
            "missing": share(miss),
            "enclosed": share(here & enclosed),
            "missing_not_seen": share(miss & (views == 0)),
            "missing_seen_once": share(miss & (views == 1)),
            "missing_seen_twice_no_dense_match": share(miss & (views >= 2)),
        }
    metrics = {
        "points": len(pts),
        "truth_enclosed_share": float(enclosed.mean()),
        "points_outside_crop": int((~in_crop).sum()),
        "accuracy_mm": stats_mm(dist_m),
        "at_tau": at_tau,
        **depth_map_samples(recon, photos, ev.max_depth_m),
        "regions": regions,
        "depth_maps": report.get("dense", {}).get("depth_maps"),
        "images_without_partner": report.get("dense", {}).get("images_without_partner"),
    }
    return metrics, dist_m
