"""Adaptive viewing rectangles (the paper's AVR): face clusters lifted by d onto fitted planes.

Steps (paper, "Adaptive Viewing Rectangles" and "Implementation details"), with what this
module adds to them:

1. k-means on face centres, weighted by face area (:func:`cluster_faces`); k from the scene's
   area and d (:func:`auto_cluster_count`) unless given.
2. Clusters with mixed normals (a building corner: wall and roof in one cluster) are split by
   normal direction until at least 90 % of each part's area faces within 40 degrees of the
   part's mean normal, so every rectangle faces the surfaces it serves. This is our addition.
   A part is then split by the faces' height over it where its rectangle would leave at least
   0.1 r^2 of its surface outside the distance band d +- eps_d (a roof in one cluster with the
   ground around it), so that every face is in band from its own rectangle's grid (ours too).
3. Each cluster C_i is lifted by d along its area-weighted mean normal mu_N(C_i); a least-
   squares plane is fitted to the lifted centres, its normal oriented with mu_N (away from the
   scene). When the lifted centres do not span a plane (a pipe: points along a line; a blob),
   the plane normal is mu_N made orthogonal to the points' main axis, or mu_N itself.
4. The rectangle P_i is the minimum-area rectangle of the projections (shapely's
   ``minimum_rotated_rectangle``), u along its longer side. A side shorter than the grid
   resolution r is widened to r around the centre, so every rectangle holds at least one row
   of grid points r apart (the paper assumes widths larger than r).
5. Intersecting rectangles: the line where their planes meet cuts each into two pieces and each
   keeps its largest piece (paper). Our rectangles stay rectangles: a rectangle keeps the
   largest axis-aligned sub-rectangle of that piece. Near-parallel rectangles (< 20 degrees)
   that overlap in their common plane, within min(r / 2, eps_d) of each other's plane (farther
   apart, they serve surfaces in different bands and are both kept), are separated at the
   plane bisecting their centres, or, when more than half of the smaller one overlaps the
   larger, the smaller one is merged into the larger (its faces are relabelled). A rectangle
   trimmed below r/2 across is merged into the rectangle that cut it the same way.

Rectangles whose normal points down (under an overhang) are kept: their views look up.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray
from sklearn.cluster import KMeans

from avr_mission.config import SQRT2_MINUS_1_HALF
from avr_mission.errors import PlanError
from avr_mission.model import Rectangle

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

PATCH_SIDE_IN_D = 2.0
"""Automatic k aims at one cluster per square patch of side PATCH_SIDE_IN_D * d."""
MAX_AUTO_CLUSTERS = 400
"""Upper clamp of the automatic cluster count (k-means time grows with k)."""
SUBSAMPLE_ABOVE_FACES = 100_000
"""Above this many faces k-means is fitted on this many faces drawn at random (seeded)."""
COHERENT_COS = math.cos(math.radians(40.0))
"""A face agrees with its cluster when its normal is within 40 degrees of the mean normal
(a wall and a roof, 45 degrees each from their mean, do not)."""
COHERENT_SHARE = 0.9
"""A cluster is coherent when this share of its area agrees with its mean normal."""
PARALLEL_DEG = 20.0
"""Rectangles closer than this angle are treated as near-parallel when merging."""
BAND_SPLIT_MIN_AREA_IN_R2 = 0.1
"""A cluster is split by height over its surface where at least this many r^2 of its area lie
outside the distance band d +- eps_d of its rectangle (the village at d = 16.4 m: roofs 4-8 m
up in a cluster with the ground around them, 9-13 m from its views), and each part of the
split holds that much (a chimney stays)."""
BAND_SPLIT_DEPTH = 3
"""At most this many rounds of band splits per cluster."""


def auto_cluster_count(area_m2: float, d: float) -> int:
    """The number of k-means clusters for a surface of ``area_m2`` viewed from ``d``.

    One cluster per square patch of side 2 d (a rectangle then holds a 2 x 2 to 3 x 3 grid at
    r = d, small enough to stay close to its surface on curved or stepped geometry), clamped
    to [1, :data:`MAX_AUTO_CLUSTERS`].
    """
    if not (d > 0 and math.isfinite(d)):
        raise PlanError(f"viewing distance d = {d}: must be a positive number of metres")
    if not (area_m2 >= 0 and math.isfinite(area_m2)):
        raise PlanError(f"surface area {area_m2} m^2 is not a finite non-negative number")
    k = math.ceil(area_m2 / (PATCH_SIDE_IN_D * d) ** 2)
    return int(min(max(k, 1), MAX_AUTO_CLUSTERS))


def cluster_faces(
    face_centers: FloatArray, face_areas: FloatArray, k: int, seed: int = 0
) -> IntArray:
    """k-means on face centres, weighted by face area.

    Above :data:`SUBSAMPLE_ABOVE_FACES` faces the centres are fitted on a seeded random
    subsample of that size and every face then gets its nearest centre.

    Parameters
    ----------
    face_centers : (F, 3) float, ENU metres
    face_areas : (F,) float, m^2, used as sample weights
    k : int
        Number of clusters (clamped to F).
    seed : int

    Returns
    -------
    labels : (F,) int in [0, k') with every label used (k' <= k).
    """
    centers = np.asarray(face_centers, dtype=np.float64)
    areas = np.asarray(face_areas, dtype=np.float64)
    n = len(centers)
    if n == 0:
        raise PlanError("the proxy has no faces to cluster")
    if k < 1:
        raise PlanError(f"cluster count k = {k}: must be >= 1")
    k = min(k, n)
    if k == 1:
        return np.zeros(n, dtype=np.int64)
    model = KMeans(n_clusters=k, random_state=seed, n_init=1, max_iter=100)
    if n > SUBSAMPLE_ABOVE_FACES:
        # fit on a seeded subsample, then give every face its nearest centre: 1.1 M faces in
        # ~2 s on 2 cores, where MiniBatchKMeans took 6-10 s for the same clusters
        rng = np.random.default_rng(seed)
        sub = np.sort(rng.choice(n, SUBSAMPLE_ABOVE_FACES, replace=False))
        model.fit(centers[sub], sample_weight=areas[sub])
        labels = model.predict(centers)
    else:
        labels = model.fit_predict(centers, sample_weight=areas)
    _, compact = np.unique(labels, return_inverse=True)
    return compact.astype(np.int64)


# --------------------------------------------------------------------------- normal splits


def _split_by_normal(
    idx: IntArray, normals: FloatArray, areas: FloatArray, depth: int = 0
) -> list[IntArray]:
    """Split one cluster (face indices ``idx``) by normal until each part is coherent."""
    n, a = normals[idx], areas[idx]
    mean = (a[:, None] * n).sum(0)
    norm = np.linalg.norm(mean)
    agree = a[(n @ mean) >= COHERENT_COS * norm].sum() if norm > 1e-12 else 0.0
    if len(idx) < 4 or depth >= 6 or agree >= COHERENT_SHARE * a.sum():
        return [idx]
    # spherical 2-means seeded along the main axis of the normals' spread
    centred = n - mean / max(a.sum(), 1e-12)
    cov = (a[:, None] * centred).T @ centred
    axis = np.linalg.eigh(cov)[1][:, -1]
    side = centred @ axis > 0
    for _ in range(8):
        if side.all() or not side.any():
            return [idx]
        c1 = (a[side, None] * n[side]).sum(0)
        c0 = (a[~side, None] * n[~side]).sum(0)
        new = n @ c1 / max(np.linalg.norm(c1), 1e-12) > n @ c0 / max(np.linalg.norm(c0), 1e-12)
        if np.array_equal(new, side):
            break
        side = new
    if side.all() or not side.any():
        return [idx]
    return _split_by_normal(idx[side], normals, areas, depth + 1) + _split_by_normal(
        idx[~side], normals, areas, depth + 1
    )


def _split_by_band(
    idx: IntArray,
    centers: FloatArray,
    normals: FloatArray,
    areas: FloatArray,
    d: float,
    r: float,
    eps_d: float,
    depth: int = 0,
) -> list[_Rect]:
    """Fit one cluster's rectangle, split by the faces' height over it until every part's
    rectangle keeps its faces in band (none for a cluster of no area).

    The rectangle sits d over the cluster's mean plane; a face far above or below that plane
    (a roof over the ground) is out of the band d +- eps_d from every view of its grid. The
    faces are split in two by 2-means on their distance from the fitted rectangle, and each
    part gets its own rectangle.
    """
    a = areas[idx]
    if a.sum() <= 0:
        return []
    rect = _fit_rect(idx, centers, normals, areas, d, r)
    if depth >= BAND_SPLIT_DEPTH or len(idx) < 4:
        return [rect]
    s = (rect.c - centers[idx]) @ rect.n
    out = np.abs(s - d) > eps_d
    min_area = BAND_SPLIT_MIN_AREA_IN_R2 * r * r
    if a[out].sum() < min_area:
        return [rect]
    side = s > float((a * s).sum() / a.sum())
    for _ in range(16):
        if side.all() or not side.any():
            return [rect]
        mid = 0.5 * float(
            (a[side] * s[side]).sum() / a[side].sum() + (a[~side] * s[~side]).sum() / a[~side].sum()
        )
        new = s > mid
        if np.array_equal(new, side):
            break
        side = new
    if side.all() or not side.any() or min(a[side].sum(), a[~side].sum()) < min_area:
        return [rect]
    args = (centers, normals, areas, d, r, eps_d, depth + 1)
    return _split_by_band(idx[side], *args) + _split_by_band(idx[~side], *args)


# --------------------------------------------------------------------------- fitting


@dataclass
class _Rect:
    """Working rectangle: centre c, unit axes u/v, normal n, full sizes a (along u), b."""

    c: FloatArray
    u: FloatArray
    v: FloatArray
    n: FloatArray
    a: float
    b: float
    faces: IntArray
    alive: bool = True

    def corners(self) -> FloatArray:
        hu, hv = 0.5 * self.a * self.u, 0.5 * self.b * self.v
        return np.array([self.c - hu - hv, self.c + hu - hv, self.c + hu + hv, self.c - hu + hv])


def plane_basis(n: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Two unit vectors spanning the plane with normal ``n`` (u horizontal when possible)."""
    ref = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    u = np.cross(ref, n)
    u /= np.linalg.norm(u)
    return u, np.cross(n, u)


def _fit_rect(
    idx: IntArray, centers: FloatArray, normals: FloatArray, areas: FloatArray, d: float, r: float
) -> _Rect:
    a = areas[idx]
    w = a / a.sum()
    mean_n = (w[:, None] * normals[idx]).sum(0)
    if np.linalg.norm(mean_n) < 1e-9:  # normals cancel: look from above
        mean_n = np.array([0.0, 0.0, 1.0])
    mean_n /= np.linalg.norm(mean_n)
    lifted = centers[idx] + d * mean_n
    p0 = (w[:, None] * lifted).sum(0)
    x = lifted - p0
    evals, evecs = np.linalg.eigh((w[:, None] * x).T @ x)  # ascending
    lam3, lam2, lam1 = evals
    if lam2 > 4.0 * lam3 + 1e-9 and lam1 > 1e-9:  # a well-defined plane
        n = evecs[:, 0]
    elif lam1 > 4.0 * lam2 + 1e-9:  # points along a line: keep mu_N, orthogonal to the line
        line = evecs[:, 2]
        n = mean_n - (mean_n @ line) * line
        n = n if np.linalg.norm(n) > 1e-6 else mean_n
    else:
        n = mean_n
    n = n / np.linalg.norm(n)
    if n @ mean_n < 0:
        n = -n
    bu, bv = plane_basis(n)
    uv = np.stack([x @ bu, x @ bv], 1)
    box = shapely.minimum_rotated_rectangle(shapely.MultiPoint(uv))
    if isinstance(box, shapely.Polygon) and box.area > 1e-12:
        ring = np.asarray(box.exterior.coords)[:4]
        centre2 = ring.mean(0)
        e1, e2 = ring[1] - ring[0], ring[2] - ring[1]
        l1, l2 = float(np.linalg.norm(e1)), float(np.linalg.norm(e2))
        if l2 > l1:
            e1, l1, l2 = e2, l2, l1
        dir2 = e1 / l1
    else:  # collinear or single projection: principal direction of the points
        centre2 = (uv.max(0) + uv.min(0)) / 2
        span = uv - centre2
        dir2 = np.linalg.eigh(span.T @ span)[1][:, -1] if len(uv) > 1 else np.array([1.0, 0])
        proj = span @ dir2
        l1, l2 = float(proj.max() - proj.min()), 0.0
        centre2 = centre2 + dir2 * (proj.max() + proj.min()) / 2
    u = dir2[0] * bu + dir2[1] * bv
    v = np.cross(n, u)
    c = p0 + centre2[0] * bu + centre2[1] * bv
    return _Rect(c=c, u=u, v=v, n=n, a=max(l1, r), b=max(l2, r), faces=idx)


# --------------------------------------------------------------------------- merging


def _trim(rect: _Rect, p: FloatArray, m: FloatArray, side: float | None) -> float:
    """Keep the part of ``rect`` on one side of the plane (p, m), as an axis-aligned rectangle.

    ``side`` = +1/-1 keeps m . (x - p) >= 0 / <= 0; None keeps the larger piece. Returns the
    width of the kept rectangle across the cut (0 if nothing is left), and updates ``rect``.
    """
    s0, gu, gv = float(m @ (rect.c - p)), float(m @ rect.u), float(m @ rect.v)
    ha, hb = rect.a / 2, rect.b / 2
    if side is None:
        box = shapely.box(-ha, -hb, ha, hb)
        big = 4.0 * (ha + hb) + abs(s0) + 1.0
        g = np.array([gu, gv]) / max(math.hypot(gu, gv), 1e-12)
        foot = -s0 * g / max(math.hypot(gu, gv), 1e-12)
        t = np.array([-g[1], g[0]])
        half = shapely.Polygon(
            [foot + big * t, foot - big * t, foot - big * t + big * g, foot + big * t + big * g]
        )
        side = 1.0 if box.intersection(half).area >= box.area / 2 else -1.0
    h, gu_s, gv_s = side * s0, side * gu, side * gv
    best: tuple[float, float, float, FloatArray] | None = None
    for g_along, g_across, half_along, half_across, axis in (
        (gu_s, gv_s, ha, hb, rect.u),
        (gv_s, gu_s, hb, ha, rect.v),
    ):
        need = abs(g_across) * half_across - h  # g_along * t >= need for t along the axis
        lo, hi = -half_along, half_along
        if abs(g_along) < 1e-12:
            if need > 0:
                continue
        elif g_along > 0:
            lo = max(lo, need / g_along)
        else:
            hi = min(hi, need / g_along)
        if hi - lo <= 0:
            continue
        area = (hi - lo) * 2 * half_across
        if best is None or area > best[0]:
            best = (area, lo, hi, axis)
    if best is None:
        return 0.0
    _, lo, hi, axis = best
    rect.c = rect.c + axis * (lo + hi) / 2
    if axis is rect.u:
        rect.a = hi - lo
        return rect.a
    rect.b = hi - lo
    return rect.b


def _segment_on_line(
    rect: _Rect, p: FloatArray, m: FloatArray, t: FloatArray
) -> tuple[float, float] | None:
    """Interval along direction t where the plane (p, m) crosses ``rect``, or None."""
    corners = rect.corners()
    s = (corners - p) @ m
    if s.max() <= 0 or s.min() >= 0:
        return None
    pts = []
    for i in range(4):
        s1, s2 = s[i], s[(i + 1) % 4]
        if (s1 > 0) != (s2 > 0):
            f = s1 / (s1 - s2)
            pts.append(corners[i] + f * (corners[(i + 1) % 4] - corners[i]))
    proj = [float(q @ t) for q in pts]
    return min(proj), max(proj)


def _overlap_in_plane(ri: _Rect, rj: _Rect) -> tuple[float, float]:
    """Area of rj's projection onto ri's plane overlapping ri, and the smaller rect's area."""
    ci = rj.corners() - ri.c
    poly_j = shapely.Polygon(np.stack([ci @ ri.u, ci @ ri.v], 1))
    poly_i = shapely.box(-ri.a / 2, -ri.b / 2, ri.a / 2, ri.b / 2)
    return poly_i.intersection(poly_j).area, min(ri.a * ri.b, rj.a * rj.b)


def _merge_into(src: _Rect, dst: _Rect) -> None:
    dst.faces = np.concatenate([dst.faces, src.faces])
    src.alive = False


def _resolve_pair(ri: _Rect, rj: _Rect, r: float, apart: float) -> bool:
    """Separate two rectangles if they intersect or overlap; True if anything changed.

    Near-parallel rectangles more than ``apart`` from each other's plane are both kept.
    """
    cos_angle = abs(float(ri.n @ rj.n))
    if cos_angle >= math.cos(math.radians(PARALLEL_DEG)):
        if abs(float(ri.n @ (rj.c - ri.c))) > apart or abs(float(rj.n @ (ri.c - rj.c))) > apart:
            return False
        overlap, smaller = _overlap_in_plane(ri, rj)
        if overlap <= 0.02 * smaller:
            return False
        if overlap > 0.5 * smaller:
            small, large = (ri, rj) if ri.a * ri.b <= rj.a * rj.b else (rj, ri)
            _merge_into(small, large)
            return True
        p = 0.5 * (ri.c + rj.c)
        m = rj.c - ri.c
        m = m - (m @ ri.n) * ri.n
        if np.linalg.norm(m) < 1e-9:
            return False
        m /= np.linalg.norm(m)
        cuts = [(ri, rj, _trim(ri, p, m, -1.0)), (rj, ri, _trim(rj, p, m, 1.0))]
    else:
        t = np.cross(ri.n, rj.n)
        t /= np.linalg.norm(t)
        seg_i = _segment_on_line(ri, rj.c, rj.n, t)
        seg_j = _segment_on_line(rj, ri.c, ri.n, t)
        if seg_i is None or seg_j is None:
            return False
        if min(seg_i[1], seg_j[1]) - max(seg_i[0], seg_j[0]) <= 1e-6:
            return False
        cuts = [(ri, rj, _trim(ri, rj.c, rj.n, None)), (rj, ri, _trim(rj, ri.c, ri.n, None))]
    for rect, other, width in cuts:
        if width < r / 2 and rect.alive and other.alive:
            _merge_into(rect, other)
    return True


def _merge_intersecting(rects: list[_Rect], r: float, apart: float, max_passes: int = 6) -> None:
    for _ in range(max_passes):
        alive = [x for x in rects if x.alive]
        if len(alive) < 2:
            return
        centres = np.array([x.c for x in alive])
        radius = np.array([0.5 * math.hypot(x.a, x.b) for x in alive])
        dist = np.linalg.norm(centres[:, None] - centres[None], axis=2)
        ii, jj = np.nonzero(np.triu(dist < radius[:, None] + radius[None], 1))
        changed = False
        for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
            if alive[i].alive and alive[j].alive:
                changed |= _resolve_pair(alive[i], alive[j], r, apart)
        if not changed:
            return
    log.debug("rectangle merging stopped after %d passes", max_passes)


# --------------------------------------------------------------------------- public


def build_rectangles(
    face_centers: FloatArray,
    face_normals: FloatArray,
    face_areas: FloatArray,
    labels: IntArray,
    d: float,
    r: float,
    eps_d: float | None = None,
) -> tuple[list[Rectangle], IntArray]:
    """Adaptive viewing rectangles from face clusters (see the module docstring).

    Parameters
    ----------
    face_centers : (F, 3) float, ENU metres
    face_normals : (F, 3) float, unit, pointing out of the surface
    face_areas : (F,) float, m^2
    labels : (F,) int, cluster of each face (from :func:`cluster_faces`)
    d : float
        Viewing distance in metres.
    r : float
        Grid resolution in metres.
    eps_d : float, optional
        Distance tolerance in metres (the band d +- eps_d); default the paper's cap,
        (sqrt(2) - 1) / 2 d.

    Returns
    -------
    rects : list of Rectangle, ids 0..K-1
    labels : (F,) int, the rectangle id of each face after splitting and merging
    """
    centers = np.asarray(face_centers, dtype=np.float64)
    normals = np.asarray(face_normals, dtype=np.float64)
    areas = np.asarray(face_areas, dtype=np.float64)
    labels = np.asarray(labels, dtype=np.int64)
    if not (len(centers) == len(normals) == len(areas) == len(labels)) or len(centers) == 0:
        raise PlanError(
            f"build_rectangles: {len(centers)} centres, {len(normals)} normals, "
            f"{len(areas)} areas and {len(labels)} labels; give one of each per face"
        )
    eps = SQRT2_MINUS_1_HALF * d if eps_d is None else eps_d
    if not (d > 0 and r > 0 and eps > 0):
        raise PlanError(f"build_rectangles: d = {d}, r = {r} and eps_d = {eps} must all be > 0")
    order = np.argsort(labels, kind="stable")
    bounds = np.flatnonzero(np.diff(labels[order])) + 1
    work: list[_Rect] = []
    for idx in np.split(order, bounds):
        for part in _split_by_normal(idx, normals, areas):
            work.extend(_split_by_band(part, centers, normals, areas, d, r, eps))
    _merge_intersecting(work, r, min(r / 2, eps))
    out_labels = np.full(len(centers), -1, dtype=np.int64)
    rects: list[Rectangle] = []
    for x in work:
        if not x.alive:
            continue
        rid = len(rects)
        out_labels[x.faces] = rid
        rects.append(
            Rectangle(
                id=rid,
                center_enu_m=_t3(x.c),
                axis_u=_t3(x.u),
                axis_v=_t3(x.v),
                normal=_t3(x.n),
                size_m=(float(x.a), float(x.b)),
                cluster_face_count=len(x.faces),
                cluster_area_m2=float(areas[x.faces].sum()),
            )
        )
    if (out_labels < 0).any():  # faces of zero-area groups: give them the nearest rectangle
        lost = np.flatnonzero(out_labels < 0)
        cc = np.array([x.center_enu_m for x in rects])
        out_labels[lost] = np.argmin(np.linalg.norm(centers[lost, None] - cc[None], axis=2), 1)
    log.info(
        "%d clusters -> %d rectangles after normal splits and merging",
        len(np.unique(labels)),
        len(rects),
    )
    return rects, out_labels


def _t3(a: FloatArray) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))
