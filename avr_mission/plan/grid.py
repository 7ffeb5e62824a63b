"""Viewing grids on the adaptive viewing rectangles, and the orientation of each view.

Each rectangle P_i carries a grid of view points at resolution r (paper, "Viewing grid
method"): ``ceil(length / r)`` points along each side at the centres of equal cells, so
neighbours are at most r apart and the grid is centred on the rectangle; a side shorter than
r gets a single row. The paper points every camera along the rectangle's inward normal. We
start from that direction and then tilt the camera toward the faces of its own cluster that
its nominal frustum holds, so that no view looks past the edge of its surface:

- the nominal frustum is the cone around ``-normal`` with half-angle half of the camera's
  smaller field of view (the inscribed cone, valid for any camera roll);
- a cluster face is in the footprint of a grid point when its centre is inside that cone, it
  faces the point, and its distance lies in the paper's band [d - eps_d, d + eps_d]; if no face
  is in the band, faces in the cone up to 2 d deep are used instead;
- the camera looks at the area-weighted centroid of those faces;
- a grid point whose footprint holds no face of its cluster (only sky, or the back of the
  surface) is not a view.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numpy.typing import NDArray

from avr_mission.config import CameraConfig
from avr_mission.errors import PlanError
from avr_mission.model import Rectangle, View

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

_CHUNK_PAIRS = 2_000_000
"""Grid points x faces evaluated at once (bounds memory to ~100 MB)."""


def grid_points(rect: Rectangle, r: float, along_m: float | None = None) -> FloatArray:
    """The grid of view points on one rectangle.

    Parameters
    ----------
    rect : Rectangle
    r : float
        Grid resolution in metres (largest spacing between neighbouring rows).
    along_m : float, optional
        Largest spacing between neighbouring points along a row (the sweep direction u);
        default r (the paper's square grid).

    Returns
    -------
    (n, 3) float, ENU metres, rows along u ordered by v then u.
    """
    a, b = rect.size_m
    nu = max(1, math.ceil(a / (r if along_m is None else along_m) - 1e-9))
    nv = max(1, math.ceil(b / r - 1e-9))
    su = (np.arange(nu) + 0.5) * (a / nu) - a / 2
    sv = (np.arange(nv) + 0.5) * (b / nv) - b / 2
    vv, uu = np.meshgrid(sv, su, indexing="ij")
    c, u, v = (
        np.asarray(x, dtype=np.float64) for x in (rect.center_enu_m, rect.axis_u, rect.axis_v)
    )
    return c + uu.reshape(-1, 1) * u + vv.reshape(-1, 1) * v


def _aim(
    points: FloatArray,
    look0: FloatArray,
    centers: FloatArray,
    normals: FloatArray,
    areas: FloatArray,
    cos_half: float,
    d: float,
    eps_d: float,
) -> FloatArray:
    """Aim points for each grid point, NaN where the footprint holds no cluster face.

    points (g, 3), look0 (3,), centers/normals (f, 3), areas (f,) -> (g, 3).
    """
    out = np.full((len(points), 3), np.nan)
    step = max(1, _CHUNK_PAIRS // max(len(centers), 1))
    for s in range(0, len(points), step):
        p = points[s : s + step]
        rel = centers[None, :, :] - p[:, None, :]  # (g, f, 3)
        dist = np.linalg.norm(rel, axis=2)
        depth = rel @ look0
        in_cone = depth >= cos_half * dist
        facing = np.einsum("gfk,fk->gf", rel, normals) < 0
        base = in_cone & facing & (depth > 0)
        band = base & (np.abs(dist - d) <= eps_d)
        near = base & (depth <= 2.0 * d)
        use = np.where(band.any(axis=1, keepdims=True), band, near)
        w = use * areas[None, :]
        total = w.sum(axis=1)
        ok = total > 0
        aim = (w[ok] @ centers) / total[ok, None]
        block = out[s : s + step]
        block[ok] = aim
    return out


def build_views(
    rects: list[Rectangle],
    labels: IntArray,
    face_centers: FloatArray,
    face_normals: FloatArray,
    face_areas: FloatArray,
    camera: CameraConfig,
    d: float,
    eps_d: float,
    r: float,
    along_m: float | None = None,
) -> list[View]:
    """Views on the viewing grids of all rectangles, each aimed at its cluster's faces.

    Parameters
    ----------
    rects : list of Rectangle
    labels : (F,) int, rectangle id of each face
    face_centers : (F, 3) float, ENU metres
    face_normals : (F, 3) float, unit
    face_areas : (F,) float, m^2
    camera : CameraConfig
    d, eps_d, r : float
        Viewing distance, its tolerance and the grid resolution, metres.
    along_m : float, optional
        Photo spacing along each sweep row, metres (default r).

    Returns
    -------
    list of View, ids 0..n-1 in rectangle order, ``rect_id`` set, unit finite look vectors.
    """
    if not (d > 0 and eps_d >= 0 and r > 0):
        raise PlanError(
            f"build_views: d = {d}, eps_d = {eps_d}, r = {r}: need d > 0, eps_d >= 0, r > 0"
        )
    labels = np.asarray(labels, dtype=np.int64)
    centers = np.asarray(face_centers, dtype=np.float64)
    normals = np.asarray(face_normals, dtype=np.float64)
    areas = np.asarray(face_areas, dtype=np.float64)
    if not (len(labels) == len(centers) == len(normals) == len(areas)):
        raise PlanError("build_views: labels, centres, normals and areas differ in length")
    half = 0.5 * math.radians(min(camera.hfov_deg, camera.vfov_deg))
    cos_half = math.cos(half)
    order = np.argsort(labels, kind="stable")
    sorted_labels = labels[order]
    views: list[View] = []
    dropped = 0
    for rect in rects:
        lo, hi = np.searchsorted(sorted_labels, [rect.id, rect.id + 1])
        faces = order[lo:hi]
        pts = grid_points(rect, r, along_m)
        if len(faces) == 0:
            dropped += len(pts)
            continue
        look0 = -np.asarray(rect.normal, dtype=np.float64)
        aims = _aim(pts, look0, centers[faces], normals[faces], areas[faces], cos_half, d, eps_d)
        for p, target in zip(pts, aims, strict=True):
            look = target - p
            norm = float(np.linalg.norm(look))
            if not (math.isfinite(norm) and norm > 1e-9):
                dropped += 1
                continue
            look /= norm
            views.append(
                View(
                    id=len(views),
                    rect_id=rect.id,
                    position_enu_m=(float(p[0]), float(p[1]), float(p[2])),
                    look_enu=(float(look[0]), float(look[1]), float(look[2])),
                )
            )
    log.info(
        "%d views on %d rectangles (%d grid points saw no face of their cluster)",
        len(views),
        len(rects),
        dropped,
    )
    return views
