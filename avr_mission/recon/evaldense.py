"""The dense model against the truth: ``metrics.json``'s ``dense`` object (beside the sparse).

- **accuracy, precision, completeness, F-score** of ``dense/points.ply`` at every
  ``evaluate.dense_taus_m`` (50, 100, 200 mm), as :mod:`avr_mission.recon.evaluate` computes
  them for the SfM points (the same crop box and the same seeded samples of the true surface).
- **depth error** (mean, std, mm) and **pixel completeness** (%), the paper's ("the ratio
  between the number of pixels that contain the depth from dense point clouds and that of the
  ground truth"): ``dense/points.ply`` rendered into every photo through its true pose, each
  point a splat the size of the gap to its neighbours (:func:`render_points`), against the
  rendered truth depth, at the truth's pixels (the simulated world's backdrop ground is
  rendered but is not the site). ``pixel_coverage`` counts every pixel with a depth, as the
  paper does; ``pixel_completeness`` only those whose point lies within the first
  ``evaluate.dense_taus_m`` (50 mm) of the true surface and not behind the pixel's truth, so
  that the cloud seen through a hole in the model, or a stray point in front of the surface,
  is not counted as reconstructed (:func:`rendered_samples`). Beside them, the same figures of
  the geometric depth maps themselves (``depth_map_*``: what each photo's own matching kept,
  in the photo's reconstructed camera, the truth taken at the depth map's size; the pixels of
  photos without a depth map count as missing). A tiled reconstruction keeps no depth map
  (they stay on the workers): its ``depth_map_*`` figures are None; the rendered ones need
  only the cloud.
- **placement**: the translation that best fits the cloud to the truth (point to plane, over
  points within ``PLACEMENT_INLIER_M`` of it), and the completeness at every tau with it
  removed (``at_tau_placed``). The model is placed by the logged positions alone, as a flight
  without ground control points is, so its figures carry the GNSS estimate's error: a
  translation of a few centimetres moves the 50 mm completeness by tens of points. This says
  how much of what is missing is placement and how much is shape.
- **regions**: the true surface's samples classed by their face's normal and by whether
  something is above them (:func:`classify_regions`: roof, wall, under an overhang, ground,
  underside);
  per region, the share missing at ``evaluate.tau_m`` and why (:func:`views_per_sample`): not
  seen by any photo, seen by one only (no stereo possible), or seen by two or more with no
  dense match.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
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
PLACEMENT_SAMPLE = 50_000
"""The placement is fitted on at most this many of the cloud's points (seeded)."""
PLACEMENT_INLIER_M = 0.3
"""Points farther than this from the truth (stray, or another surface) do not pull the fit."""
PLACEMENT_ROUNDS = 4
"""Rounds of nearest faces and least squares (the nearest face changes as the cloud moves)."""


def placement(index: SceneIndex, pts: FloatArray, seed: int = 0) -> tuple[FloatArray, int] | None:
    """(translation (3,) m that best fits ``pts`` to the truth, points it was fitted on).

    Point to plane: each point's signed distance to its nearest true face's plane along that
    face's normal, least squares over the points within :data:`PLACEMENT_INLIER_M`; None where
    fewer than 100 points are that close, or their normals do not fix all three axes (a flat
    site alone cannot say how far the model sits along it).
    """
    rng = np.random.default_rng(seed)
    p = (
        pts[rng.choice(len(pts), PLACEMENT_SAMPLE, replace=False)]
        if len(pts) > PLACEMENT_SAMPLE
        else pts
    )
    centres, normals = index.face_centers, index.face_normals
    t = np.zeros(3)
    used = 0
    for _ in range(PLACEMENT_ROUNDS):
        dist, face = index.closest_faces(p + t)
        near = dist <= PLACEMENT_INLIER_M
        used = int(near.sum())
        if used < 100:
            return None
        n = normals[face[near]]
        if np.linalg.svd(n, compute_uv=False)[-1] < 0.05 * np.sqrt(used):
            return None
        b = ((centres[face[near]] - (p[near] + t)) * n).sum(1)
        step, *_ = np.linalg.lstsq(n, b, rcond=None)
        t = t + step
        if np.linalg.norm(step) < 1e-4:
            break
    return t, used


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


SPLAT_MAX_PX = 4
"""Largest splat radius (pixels) of a dense point rendered into a photo: a point stands for the
patch its neighbours leave (:func:`point_spacing`), drawn at that size up to this radius, so a
stray point far from the others does not cover a region of the photo."""


SPACING_CAP = 2.0
"""A point's splat is at most this many times the cloud's median spacing: a stray point far
from the others stands for no more surface than a point of the surface does."""


def point_spacing(tree: cKDTree) -> NDArray[np.float32]:
    """(n,) metres: each point's mean distance to its 3 nearest neighbours in the cloud, at
    most :data:`SPACING_CAP` times the median of that."""
    k = min(4, tree.n)
    if k < 2:
        return np.zeros(tree.n, np.float32)
    d, _ = tree.query(tree.data, k=k, workers=-1)
    spacing = d[:, 1:].mean(axis=1)
    return np.minimum(spacing, SPACING_CAP * np.median(spacing)).astype(np.float32)


CHUNK_M = 4.0
"""Side (metres) of the cubes the cloud is cut into so that a photo renders only the cubes in
front of it (:class:`PointChunks`)."""


class PointChunks:
    """A point cloud sorted into cubes of :data:`CHUNK_M`, with each cube's bounds, so that a
    photo's frustum selects its points without projecting the whole cloud."""

    def __init__(
        self, pts: NDArray[np.float32], spacing: NDArray[np.float32], level: NDArray[np.uint32]
    ) -> None:
        cell = np.floor((pts - pts.min(axis=0)) / CHUNK_M).astype(np.int64)
        _, chunk = np.unique(cell, axis=0, return_inverse=True)
        chunk = chunk.reshape(-1)
        order = np.argsort(chunk, kind="stable")
        self.pts = pts[order]
        self.spacing = spacing[order]
        self.level = level[order]
        self.chunk = chunk[order]
        n = int(self.chunk.max()) + 1 if len(self.chunk) else 0
        self.lo = np.full((n, 3), np.inf, np.float32)
        self.hi = np.full((n, 3), -np.inf, np.float32)
        np.minimum.at(self.lo, self.chunk, self.pts)
        np.maximum.at(self.hi, self.chunk, self.pts)

    def in_view(
        self, R: FloatArray, c: FloatArray, K: FloatArray, shape: tuple[int, int], margin_px: int
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.uint32]]:
        """The points (their spacings, their levels) of the cubes some part of which may be in
        the view: a cube is left out when its eight corners are all behind the camera or all
        beyond one side of the image (grown by ``margin_px``)."""
        h, w = shape
        corners = np.stack(
            [np.where(np.array(bits, bool), self.hi, self.lo) for bits in np.ndindex(2, 2, 2)],
            axis=1,
        )  # (n, 8, 3)
        cam = (corners - c) @ R
        x, y, z = cam[..., 0], cam[..., 1], cam[..., 2]
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        out = (
            np.all(z <= 1e-2, axis=1)
            | np.all(fx * x + (cx + margin_px) * z < 0, axis=1)  # left of the image
            | np.all(fx * x - (w - cx + margin_px) * z > 0, axis=1)  # right of it
            | np.all(fy * y + (cy + margin_px) * z < 0, axis=1)  # above it
            | np.all(fy * y - (h - cy + margin_px) * z > 0, axis=1)  # below it
        )
        keep = ~out[self.chunk]
        return self.pts[keep], self.spacing[keep], self.level[keep]


def truth_depth(
    folder: Path, e: dict[str, Any], max_depth_m: float, n_truth_faces: int
) -> tuple[NDArray[np.float32], NDArray[np.bool_]]:
    """A photo's rendered truth depth, and its pixels that count: nearer than ``max_depth_m``
    and on the truth (face ids below ``n_truth_faces``, where the render wrote them: the
    backdrop ground of the simulated world is rendered but is not the site)."""
    gt = np.load(folder / e["depth"])
    valid = np.isfinite(gt) & (gt < max_depth_m)
    faces = folder / e["faces"] if e.get("faces") else None
    if faces is not None and faces.is_file():
        ids = np.load(faces)
        if ids.shape == gt.shape:
            valid &= (ids >= 0) & (ids < n_truth_faces)
    return gt, valid


LEVEL_BITS = 2
"""Low bits of a rendered depth's float32 pattern that carry the winning point's error level
(:func:`render_points`); changing them moves the depth by less than 1e-6 of itself."""


def render_points(
    pts: NDArray[np.float32],
    spacing: NDArray[np.float32],
    level: NDArray[np.uint32],
    R: FloatArray,
    c: FloatArray,
    K: FloatArray,
    shape: tuple[int, int],
) -> tuple[NDArray[np.float32], NDArray[np.uint32]]:
    """The points rendered into a camera: (h, w) depth along the optical axis of the point
    nearest the camera at each pixel (inf where none), and that point's ``level`` (below
    ``2 ** LEVEL_BITS``; the largest where none). Each point is a square splat of side its
    spacing at its depth, up to :data:`SPLAT_MAX_PX` in radius. ``R``: columns the camera axes
    in the world, ``c`` its centre, ``K`` its intrinsics at ``shape``. (The level rides in the
    depth's lowest bits: a positive float32's bit pattern orders as the float does, so one
    minimum over the patterns finds the nearest point and keeps its level.)"""
    h, w = shape
    m = SPLAT_MAX_PX
    cam = (pts - c.astype(np.float32)) @ R.astype(np.float32)
    z = cam[:, 2]
    front = z > 1e-2
    cam, z, spacing, level = cam[front], z[front], spacing[front], level[front]
    inv = 1.0 / z
    u = np.float32(K[0, 0]) * cam[:, 0] * inv + np.float32(K[0, 2])
    v = np.float32(K[1, 1]) * cam[:, 1] * inv + np.float32(K[1, 2])
    inside = (u >= -m) & (u < w + m) & (v >= -m) & (v < h + m)
    col = np.floor(u[inside]).astype(np.int32)
    row = np.floor(v[inside]).astype(np.int32)
    low = np.uint32((1 << LEVEL_BITS) - 1)
    key = (np.ascontiguousarray(z[inside]).view(np.uint32) & ~low) | level[inside]
    radius = np.ceil(np.float32(0.5 * K[0, 0]) * spacing[inside] * inv[inside] - 0.5)
    buf = np.full(h * w, np.iinfo(np.uint32).max, np.uint32)
    for r in range(m + 1):
        big = radius >= r
        if r and not big.any():
            break
        cb, rb, kb = (col, row, key) if r == 0 else (col[big], row[big], key[big])
        for dx in range(-r, r + 1):
            for dy in range(-r, r + 1):
                if max(abs(dx), abs(dy)) != r:
                    continue  # the ring at this radius; the smaller ones were drawn already
                x, y = cb + dx, rb + dy
                ok = (x >= 0) & (x < w) & (y >= 0) & (y < h)
                np.minimum.at(buf, y[ok] * w + x[ok], kb[ok])
    empty = buf == np.iinfo(np.uint32).max
    depth = (buf & ~low).view(np.float32)
    depth[empty] = np.inf
    return depth.reshape(h, w), (buf & low).reshape(h, w)


def rendered_samples(
    pts: NDArray[np.float32],
    tree: cKDTree,
    dist_m: NDArray[np.float64],
    photos: list[tuple[str, Path, dict[str, Any]]],
    camera: dict[str, Any],
    max_depth_m: float,
    taus_m: tuple[float, ...],
    n_truth_faces: int,
) -> dict[str, Any]:
    """The paper's depth error and pixel completeness of the dense point cloud: the cloud
    rendered into every photo through its true pose (:func:`render_points`) against the
    rendered truth depth, at the truth's pixels (:func:`truth_depth`).
    ``dist_m``: each point's distance to the true surface (inf for points far outside it).

    ``pixel_coverage``: the share of those pixels the cloud gives a depth (the paper's count,
    which takes the cloud seen through a hole, or a stray point in front of the surface, for a
    depth). ``pixel_completeness``: the share whose point is within the first of ``taus_m`` of
    the true surface and not behind the pixel's true depth by more than that (the cloud seen
    through a hole in the model), and ``pixel_completeness_at_tau`` at each of ``taus_m``
    (at most three). The point is judged by its distance to the surface, not by its depth's
    difference from the pixel's: on ground seen at a grazing angle, one pixel spans tens of
    centimetres of depth, and a splat a pixel wide would be wrong by that however exact its
    point."""
    if len(taus_m) >= 1 << LEVEL_BITS:
        raise ValueError(f"at most {(1 << LEVEL_BITS) - 1} taus, not {len(taus_m)}")
    level = np.searchsorted(np.asarray(taus_m), dist_m, side="left").astype(np.uint32)
    chunks = PointChunks(pts, point_spacing(tree), level)

    def one(folder: Path, e: dict[str, Any]) -> tuple[int, int, list[int], NDArray[np.float32]]:
        gt, valid = truth_depth(folder, e, max_depth_m, n_truth_faces)
        H, W = gt.shape
        sx, sy = W / camera["width_px"], H / camera["height_px"]
        K = np.array(
            [
                [camera["fx_px"] * sx, 0.0, camera["cx_px"] * sx],
                [0.0, camera["fy_px"] * sy, camera["cy_px"] * sy],
                [0.0, 0.0, 1.0],
            ]
        )
        R = np.asarray(e["render_R_enu_from_cam"], dtype=np.float64)
        c = np.asarray(e["render_position_enu_m"], dtype=np.float64)
        seen, spacing, lev = chunks.in_view(R, c, K, (H, W), SPLAT_MAX_PX)
        depth, got = render_points(seen, spacing, lev, R, c, K, (H, W))
        has = valid & np.isfinite(depth)
        diff = depth[has] - gt[has]
        near = [int(((got[has] <= k) & (diff <= t)).sum()) for k, t in enumerate(taus_m)]
        return int(valid.sum()), int(has.sum()), near, np.abs(diff)

    jobs = [
        (folder, e)
        for _, folder, e in photos
        if e.get("depth") and "render_R_enu_from_cam" in e and (folder / e["depth"]).is_file()
    ]
    errors: list[NDArray[np.float32]] = []
    valid_total = covered = 0
    within = np.zeros(len(taus_m), np.int64)
    # numpy lets go of the GIL in the projections, so threads share the cores
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        for n_valid, n_has, n_within, err in pool.map(lambda j: one(*j), jobs):
            valid_total += n_valid
            covered += n_has
            within += np.array(n_within, np.int64)
            errors.append(err)
    err_all = np.concatenate(errors).astype(np.float64) if errors else np.zeros(0)

    def share(n: int) -> float | None:
        return n / valid_total if valid_total else None

    return {
        "depth_error_mm": stats_mm(err_all),
        "depth_pixels_compared": len(err_all),
        "pixel_coverage": share(covered),
        "pixel_completeness": share(int(within[0])) if len(taus_m) else share(covered),
        "pixel_completeness_at_tau": [
            {"tau_m": t, "pixel_completeness": share(int(n))}
            for t, n in zip(taus_m, within, strict=True)
        ],
        "rendered_photos": len(jobs),
        "splat_max_px": SPLAT_MAX_PX,
    }


def depth_map_samples(
    recon: Path,
    photos: list[tuple[str, Path, dict[str, Any]]],
    max_depth_m: float,
    n_truth_faces: int,
) -> dict[str, Any]:
    """Depth error and pixel completeness of the geometric depth maps themselves (what each
    photo's own matching kept), against the truth at the same pixels."""
    ws = recon / dense_step.DENSE_DIR
    errors: list[FloatArray] = []
    with_depth = valid_total = compared = total = 0
    if not (ws / "stereo").is_dir():  # a tiled reconstruction: its depth maps stayed on the workers
        return {
            "depth_map_error_mm": stats_mm(np.zeros(0)),
            "depth_map_pixels_compared": 0,
            "depth_map_pixel_completeness": None,
            "depth_photos_compared": 0,
            "depth_photos_total": 0,
        }
    for name, folder, e in photos:
        if not e.get("depth") or not (folder / e["depth"]).is_file():
            continue
        gt_full, valid_full = truth_depth(folder, e, max_depth_m, n_truth_faces)
        path = dense_step.map_path(ws, "depth", name)
        total += 1
        if not path.is_file():
            valid_total += int(valid_full.sum())
            continue
        depth = read_colmap_array(path)
        h, w = depth.shape
        # the truth at the depth map's pixels: the centre of map pixel c is photo pixel
        # coordinate (c + 0.5) W / w (the workspace's cameras are shifted to that convention)
        H, W = gt_full.shape
        rows = np.minimum(((np.arange(h) + 0.5) * H / h).astype(np.int64), H - 1)
        cols = np.minimum(((np.arange(w) + 0.5) * W / w).astype(np.int64), W - 1)
        gt = gt_full[np.ix_(rows, cols)]
        valid = valid_full[np.ix_(rows, cols)]
        # pixel counts at the photo's size: each map pixel stands for (H / h) x (W / w)
        per = (H * W) / (h * w)
        valid_total += round(float(valid.sum()) * per)
        has = valid & (depth > 0)
        with_depth += round(float(has.sum()) * per)
        errors.append(np.abs(depth[has] - gt[has]).astype(np.float64))
        compared += 1
    err = np.concatenate(errors) if errors else np.zeros(0)
    return {
        "depth_map_error_mm": stats_mm(err),
        "depth_map_pixels_compared": len(err),
        "depth_map_pixel_completeness": with_depth / valid_total if valid_total else None,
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
    point_dist = np.full(len(pts), np.inf)
    point_dist[in_crop] = dist_m
    tree = cKDTree(pts)
    gap_m, _ = tree.query(samples, workers=-1)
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
    fitted = placement(index, pts[in_crop], seed=ev.seed) if len(dist_m) else None
    placed: dict[str, Any] | None = None
    if fitted is not None:
        shift, used = fitted
        gap_placed, _ = tree.query(samples - shift, workers=-1)
        placed = {
            "translation_m": [float(x) for x in shift],
            "offset_mm": float(1000 * np.linalg.norm(shift)),
            "points_fitted": used,
            "at_tau_placed": [
                {"tau_m": tau, "completeness": float(np.mean(gap_placed <= tau))}
                for tau in ev.dense_taus_m
            ],
        }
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
        "placement": placed,
        **rendered_samples(
            pts.astype(np.float32),
            tree,
            point_dist,
            photos,
            report["camera"],
            ev.max_depth_m,
            tuple(ev.dense_taus_m),
            len(true_mesh.faces),
        ),
        **depth_map_samples(recon, photos, ev.max_depth_m, len(true_mesh.faces)),
        "regions": regions,
        "depth_maps": report.get("dense", {}).get("depth_maps"),
        "images_without_partner": report.get("dense", {}).get("images_without_partner"),
    }
    return metrics, dist_m
