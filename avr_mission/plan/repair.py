"""Views for the faces the grids leave short of the quality targets.

The viewing grids cover each cluster from one plane; faces near cluster borders, next to
walls, under overhangs or behind occluders can end up with |kappa(f)| < t or Q(f) < Q*. This
stage finds those faces, groups them into patches, and proposes for each patch a fan of
candidate views at distance d around the patch normal: along the normal, tilted by angles
inside the useful triangulation range (so neighbouring candidates pair up well), and tilted
far enough to reach faces whose normal points where the vehicle cannot fly. Unsafe
candidates are dropped by the safety rules; the rest are chosen greedily by the deficient
area they see, within the view budget. Each patch becomes a small viewing rectangle of its
own (the plane of its fan), so the tour sweeps it like any other grid.

Faces that no ray can leave (enclosed by the proxy) are never repaired: no view sees them.
The same function finds views for the low-quality regions of a reconstruction (next visit).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from sklearn.cluster import KMeans

from avr_mission import quality
from avr_mission.config import CameraConfig
from avr_mission.model import Rectangle, View
from avr_mission.plan import safety
from avr_mission.plan.avr import plane_basis
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RepairSettings:
    """How patches and candidate fans are sized."""

    patch_area_factor: float = 1.0
    """One patch per this many d^2 of deficient area."""
    max_patches: int = 400
    """Most patches considered in one call."""
    fan_tilts_deg: tuple[float, ...] = (0.0, 12.5, 25.0, 40.0, 55.0, 70.0)
    """Tilts of the candidate views away from the patch normal, degrees. Small tilts pair up
    inside the useful triangulation range; large ones reach faces whose normal points where
    the vehicle cannot fly (under a canopy, close to the ground)."""
    fan_azimuths: int = 6
    """Candidate directions around the normal at each non-zero tilt."""


SETTINGS = RepairSettings()


def open_faces(index: SceneIndex, n_dirs: int = 48, seed: int = 0) -> NDArray[np.bool_]:
    """(F,) bool: faces from whose centre some direction in front of the face leaves the scene.

    A face that no ray can leave (inside a closed building, between touching parts) cannot be
    photographed from any position; the area of the open faces bounds what any plan can see.
    ``n_dirs`` random directions are tried (seeded), each cast from every face facing it.
    """
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(n_dirs, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    c, n = index.face_centers, index.face_normals
    out = np.zeros(len(c), dtype=bool)
    for direction in dirs:
        front = np.flatnonzero((n @ direction > 0.05) & ~out)
        if front.size == 0:
            continue
        origins = c[front] + 1e-3 * n[front]
        hit, _ = index.first_hit(origins, np.broadcast_to(direction, origins.shape))
        out[front[hit < 0]] = True
    return out


def deficient_faces(fq: quality.FaceQuality, t: int, q_star: float) -> NDArray[np.bool_]:
    """(F,) bool: faces with |kappa| < t or Q < Q*."""
    return (np.asarray(fq.kappa) < t) | (np.asarray(fq.quality) < q_star)


def candidate_fans(
    centers: FloatArray,
    normals: FloatArray,
    areas: FloatArray,
    mask: NDArray[np.bool_],
    d: float,
    seed: int,
) -> list[tuple[FloatArray, FloatArray, FloatArray]]:
    """Patches of deficient faces and their fans of candidate view positions.

    Returns
    -------
    list of (target (3,), normal (3,), positions (m, 3)): the patch centroid, its mean normal,
    and the candidate view positions at distance d from the centroid, along the normal and
    tilted away from it by :attr:`RepairSettings.fan_tilts_deg`.
    """
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    area = float(areas[idx].sum())
    k = int(
        np.clip(
            round(area / (SETTINGS.patch_area_factor * d * d)),
            1,
            min(SETTINGS.max_patches, len(idx)),
        )
    )
    km = KMeans(n_clusters=k, n_init=1, random_state=seed)
    labels = km.fit_predict(centers[idx], sample_weight=areas[idx])
    az = np.linspace(0.0, 2.0 * math.pi, SETTINGS.fan_azimuths, endpoint=False)
    fans = []
    for lab in range(k):
        members = idx[labels == lab]
        w = areas[members]
        if w.sum() <= 0:
            continue
        n = (normals[members] * w[:, None]).sum(axis=0)
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            continue
        n /= norm
        target = (centers[members] * w[:, None]).sum(axis=0) / w.sum()
        a, b = plane_basis(n)
        dirs = [n]
        for tilt_deg in SETTINGS.fan_tilts_deg:
            if tilt_deg <= 0:
                continue
            tilt = math.radians(tilt_deg)
            sideways = np.cos(az)[:, None] * a + np.sin(az)[:, None] * b
            dirs += list(math.cos(tilt) * n + math.sin(tilt) * sideways)
        fans.append((target, n, target + d * np.array(dirs)))
    return fans


def repair_views(
    index: SceneIndex,
    views: list[View],
    fq: quality.FaceQuality,
    camera: CameraConfig,
    d: float,
    eps_d: float,
    t: int,
    q_star: float,
    limits: safety.SafetyLimits,
    open_mask: NDArray[np.bool_],
    max_new: int,
    first_id: int,
    first_rect_id: int,
    seed: int = 0,
) -> tuple[list[View], list[Rectangle]]:
    """New views (and their small rectangles) for the faces short of t views or of Q*.

    Parameters
    ----------
    views
        The current views (their ids are not reused).
    fq
        Quality of every face under ``views``.
    open_mask
        (F,) bool, the faces that can be seen at all (:func:`open_faces`); only those are
        repaired.
    max_new
        Most views to add (what is left of the budget B).
    first_id, first_rect_id
        Ids given to the first new view and rectangle.

    Returns
    -------
    (new views, new rectangles); empty when nothing is deficient, nothing can be placed
    safely, or ``max_new`` is 0.
    """
    if max_new <= 0:
        return [], []
    mask = deficient_faces(fq, t, q_star) & open_mask
    fans = candidate_fans(index.face_centers, index.face_normals, index.face_areas, mask, d, seed)
    if not fans:
        return [], []
    cand: list[View] = []
    fan_of: list[int] = []
    for i, (target, _, positions) in enumerate(fans):
        for p in positions:
            look = target - p
            look /= np.linalg.norm(look)
            cand.append(View(id=len(cand), rect_id=-1, position_enu_m=_t3(p), look_enu=_t3(look)))
            fan_of.append(i)
    safe, _ = safety.check_views(index, cand, limits)
    if not safe:
        return [], []
    pos = np.array([v.position_enu_m for v in safe])
    look = np.array([v.look_enu for v in safe])
    vis = quality.visibility(index, pos, look, camera, d, eps_d).tocsc()
    weight = np.where(mask, index.face_areas, 0.0)
    need = np.maximum(t - np.asarray(fq.kappa), 0).astype(np.float64)
    need[mask & (need == 0)] = 1.0  # enough views but Q < Q*: one more helps the angle
    gain = np.asarray(vis.T @ (weight * np.minimum(need, 1.0))).ravel()
    chosen: list[int] = []
    seen_count = np.zeros(len(weight))
    for j in np.argsort(-gain):
        if len(chosen) >= max_new or gain[j] <= 0:
            break
        rows = vis.indices[vis.indptr[j] : vis.indptr[j + 1]]
        useful = rows[(seen_count[rows] < need[rows]) & mask[rows]]
        if useful.size == 0:
            continue
        seen_count[useful] += 1
        chosen.append(int(j))
    return _as_rect_views(
        [safe[j] for j in sorted(chosen)],
        [fan_of[safe[j].id] for j in sorted(chosen)],
        fans,
        d,
        first_id,
        first_rect_id,
    )


def _as_rect_views(
    chosen: list[View],
    fan_ids: list[int],
    fans: list[tuple[FloatArray, FloatArray, FloatArray]],
    d: float,
    first_id: int,
    first_rect_id: int,
) -> tuple[list[View], list[Rectangle]]:
    """Group chosen views by fan; each fan used becomes a rectangle in its fan plane."""
    rects: list[Rectangle] = []
    out: list[View] = []
    rect_of_fan: dict[int, int] = {}
    for v, f in zip(chosen, fan_ids, strict=True):
        if f not in rect_of_fan:
            target, n, positions = fans[f]
            a, b = plane_basis(n)
            rel = positions - (target + d * n)
            size_u = float(np.ptp(rel @ a)) or 1e-3
            size_v = float(np.ptp(rel @ b)) or 1e-3
            rect_of_fan[f] = first_rect_id + len(rects)
            rects.append(
                Rectangle(
                    id=rect_of_fan[f],
                    center_enu_m=_t3(target + d * n),
                    axis_u=_t3(a),
                    axis_v=_t3(b),
                    normal=_t3(n),
                    size_m=(size_u, size_v),
                )
            )
        out.append(
            View(
                id=first_id + len(out),
                rect_id=rect_of_fan[f],
                position_enu_m=v.position_enu_m,
                look_enu=v.look_enu,
            )
        )
    return out, rects


def _t3(p: FloatArray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))
