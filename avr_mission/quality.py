"""The paper's reconstruction quality model (section "Reconstruction Quality"), vectorised.

Vis(f, s) = 1 iff the view s has line of sight to the face centre C(f), the distance
|s C(f)| is in [d - eps_d, d + eps_d], C(f) is inside the camera frustum, and f faces the
camera. kappa(f) is the set of views that see f; Theta(f) the largest angle between two of
their rays s_i -> C(f); and Q(f) = sin(Theta(f)) / (|s_i C(f)| |s_j C(f)|) for that pair.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from avr_mission.config import CameraConfig
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class QualityTolerances:
    """Tolerances and batch sizes of the quality model."""

    line_of_sight_gap_fraction: float = 1e-3
    """A hit counts as occluding C(f) only if it is more than this fraction of d (plus 1 mm)
    before C(f): float32 ray casts must not find f itself."""
    views_per_batch: int = 32
    """Views culled together (bounds the candidate pairs held in memory)."""
    pair_elements_per_batch: int = 4_000_000
    """Face x view x view elements per batch in :func:`face_quality`."""


TOLERANCES = QualityTolerances()


@dataclass
class VisibilityStats:
    """What one :func:`visibility` call did (for benchmarks and logs)."""

    views: int = 0
    faces: int = 0
    pairs_tested: int = 0
    """Face-view pairs the culling considered (every ball-query candidate)."""
    rays_cast: int = 0
    """Line-of-sight rays cast (pairs that passed distance, frustum and facing)."""
    visible_pairs: int = 0


@dataclass(frozen=True)
class FaceQuality:
    """Per-face kappa, Theta and Q, as the paper defines them.

    Attributes
    ----------
    kappa : (F,) int
        |kappa(f)|, the number of views that see f.
    theta_deg : (F,) float
        Theta(f) in degrees: the largest angle between rays s_i -> C(f), s_j -> C(f) of two
        views that see f; 0 with fewer than two views.
    quality : (F,) float
        Q(f) = sin(Theta(f)) / (|s_i C(f)| |s_j C(f)|) in 1/m^2 for that pair; 0 with fewer
        than two views.
    best_pair : (F, 2) int
        View indices (columns of the visibility matrix) of the pair giving Theta(f); -1 when
        fewer than two views see f.
    pair_in_range : (F,) bool
        Some pair of views that see f meets at an angle inside the useful triangulation range
        (``theta_range_deg`` of :func:`face_quality`). Theta(f), the largest angle, leaves the
        range as soon as views surround a face, while matching needs one pair inside it; this
        is what a reconstruction needs, reported beside the paper's Theta.
    """

    kappa: IntArray
    theta_deg: FloatArray
    quality: FloatArray
    best_pair: IntArray
    pair_in_range: NDArray[np.bool_]


def camera_axes(looks: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Camera frame of each view: look, image-right and image-up axes, zero roll.

    The image x axis (right) is horizontal. For a vertical look the yaw is 0 (north), as
    :attr:`avr_mission.model.View.yaw_deg` reports it: right = east.

    Parameters
    ----------
    looks
        (m, 3) float look directions in ENU (need not be unit).

    Returns
    -------
    look, right, up : (m, 3) float unit vectors, ENU.
    """
    look = np.asarray(looks, dtype=np.float64).reshape(-1, 3)
    look = look / np.linalg.norm(look, axis=1, keepdims=True)
    right = np.column_stack([look[:, 1], -look[:, 0], np.zeros(len(look))])
    norm = np.linalg.norm(right, axis=1)
    vertical = norm < 1e-9
    right[vertical] = (1.0, 0.0, 0.0)
    right /= np.where(vertical, 1.0, norm)[:, None]
    up = np.cross(right, look)
    return look, right, up


def visibility(
    index: SceneIndex,
    positions: ArrayLike,
    looks: ArrayLike,
    camera: CameraConfig,
    d: float,
    eps_d: float,
    stats: VisibilityStats | None = None,
    tol: QualityTolerances = TOLERANCES,
    faces: ArrayLike | None = None,
) -> sp.csr_matrix:
    """Vis(f, s) for every face (or the faces given) and view.

    Candidates are culled cheaply first (a k-d tree ball query of radius d + eps_d around each
    view over the face centres; then distance band, frustum and facing tests in numpy); line
    of sight is cast only for survivors, in Embree batches.

    Parameters
    ----------
    index
        The proxy's :class:`SceneIndex`.
    positions
        (m, 3) float, view positions s, ENU metres.
    looks
        (m, 3) float, optical axes (ENU), zero roll.
    camera
        Pinhole camera; its horizontal and vertical fields of view bound the frustum.
    d, eps_d
        Viewing distance and tolerance in metres.
    stats
        Filled with counts when given.
    faces
        (k,) int, evaluate only these faces (row i of the result is face ``faces[i]``);
        occlusion is still cast against the whole proxy. Default: every face.

    Returns
    -------
    scipy.sparse.csr_matrix, (F, m) bool (or (k, m) with ``faces``)
        True where face f is visible from view s.
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    look, right, up = (
        camera_axes(np.asarray(looks, dtype=np.float64).reshape(-1, 3))
        if len(pos)
        else (np.zeros((0, 3)),) * 3
    )
    if faces is None:
        tree = index.face_center_tree()
        centers, normals = index.face_centers, index.face_normals
    else:
        subset = np.asarray(faces, dtype=np.int64).reshape(-1)
        centers, normals = index.face_centers[subset], index.face_normals[subset]
        if len(subset) == 0:
            return sp.csr_matrix((0, len(pos)), dtype=bool)
        tree = cKDTree(centers)
    n_faces, n_views = len(centers), len(pos)
    st = stats if stats is not None else VisibilityStats()
    st.views, st.faces = n_views, n_faces
    tan_h = math.tan(math.radians(camera.hfov_deg) / 2.0)
    tan_v = math.tan(math.radians(camera.vfov_deg) / 2.0)
    gap = tol.line_of_sight_gap_fraction * d + 1e-3
    rows: list[IntArray] = []
    cols: list[IntArray] = []
    for start in range(0, n_views, tol.views_per_batch):
        vs = np.arange(start, min(start + tol.views_per_batch, n_views))
        lists = tree.query_ball_point(pos[vs], d + eps_d, workers=-1, return_sorted=False)
        parts = [
            _cull_view(
                int(j),
                np.asarray(cand, dtype=np.int64),
                pos,
                look,
                right,
                up,
                centers,
                normals,
                d,
                eps_d,
                tan_h,
                tan_v,
            )
            for j, cand in zip(vs, lists, strict=True)
        ]
        st.pairs_tested += sum(len(cand) for cand in lists)
        face = np.concatenate([p[0] for p in parts])
        v = np.concatenate([p[1] for p in parts])
        dist = np.concatenate([p[2] for p in parts])
        view = np.repeat(vs, [len(p[0]) for p in parts])
        st.rays_cast += len(face)
        blocked = index.rays_blocked(pos[view], v, dist - gap)
        rows.append(face[~blocked])
        cols.append(view[~blocked])
    r = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
    c = np.concatenate(cols) if cols else np.zeros(0, dtype=np.int64)
    st.visible_pairs = len(r)
    vis = sp.csr_matrix((np.ones(len(r), dtype=bool), (r, c)), shape=(n_faces, n_views))
    vis.sort_indices()
    log.debug(
        "visibility: %d views, %d pairs tested, %d rays, %d visible",
        n_views,
        st.pairs_tested,
        st.rays_cast,
        st.visible_pairs,
    )
    return vis


def _cull_view(
    j: int,
    cand: IntArray,
    pos: FloatArray,
    look: FloatArray,
    right: FloatArray,
    up: FloatArray,
    centers: FloatArray,
    normals: FloatArray,
    d: float,
    eps_d: float,
    tan_h: float,
    tan_v: float,
) -> tuple[IntArray, FloatArray, FloatArray]:
    """Frustum, distance-band and facing tests of one view's candidate faces.

    Returns the surviving faces, their vectors s -> C(f) (k, 3) and distances (k,).
    """
    v = np.take(centers, cand, axis=0) - pos[j]
    cam = v @ np.stack([right[j], up[j], look[j]]).T  # camera coordinates x, y, z
    z = cam[:, 2]
    sel = np.flatnonzero(
        (z > 0) & (np.abs(cam[:, 0]) <= tan_h * z) & (np.abs(cam[:, 1]) <= tan_v * z)
    )
    cand, v, cam = cand[sel], np.take(v, sel, axis=0), np.take(cam, sel, axis=0)
    dist = np.sqrt(np.einsum("ij,ij->i", cam, cam))
    facing = np.einsum("ij,ij->i", v, np.take(normals, cand, axis=0)) < 0
    sel = np.flatnonzero((np.abs(dist - d) <= eps_d) & facing)
    return cand[sel], np.take(v, sel, axis=0), dist[sel]


def face_quality(
    vis: sp.csr_matrix,
    index: SceneIndex,
    positions: ArrayLike,
    tol: QualityTolerances = TOLERANCES,
    theta_range_deg: tuple[float, float] = (5.0, 20.0),
) -> FaceQuality:
    """kappa, Theta and Q of every face from a visibility matrix.

    Faces are grouped by view count k and each group is evaluated as a (faces, k, k) block of
    ray-angle cosines, in batches; there is no loop over faces.

    Parameters
    ----------
    vis
        (F, m) bool, from :func:`visibility`.
    index
        The proxy's :class:`SceneIndex` (face centres).
    positions
        (m, 3) float, the view positions the columns of ``vis`` refer to, ENU metres.
    theta_range_deg
        (theta_min, theta_max) in degrees for :attr:`FaceQuality.pair_in_range`.
    """
    return quality_of_faces(
        sp.csr_matrix(vis),
        index.face_centers,
        np.asarray(positions, dtype=np.float64).reshape(-1, 3),
        tol,
        theta_range_deg,
    )


def quality_of_faces(
    vis: sp.csr_matrix,
    centers: FloatArray,
    positions: FloatArray,
    tol: QualityTolerances = TOLERANCES,
    theta_range_deg: tuple[float, float] = (5.0, 20.0),
) -> FaceQuality:
    """:func:`face_quality` for any set of faces: row i of ``vis`` belongs to ``centers[i]``.

    Parameters
    ----------
    vis
        (n, m) bool CSR, rows in the order of ``centers``.
    centers
        (n, 3) float, face centres C(f), ENU metres.
    positions
        (m, 3) float, view positions, ENU metres.
    """
    vis = vis.tocsr()
    vis.sort_indices()
    n = vis.shape[0]
    kappa = np.diff(vis.indptr).astype(np.int64)
    theta = np.zeros(n)
    qual = np.zeros(n)
    pair = np.full((n, 2), -1, dtype=np.int64)
    in_range = np.zeros(n, dtype=bool)
    cos_lo = math.cos(math.radians(theta_range_deg[0]))
    cos_hi = math.cos(math.radians(theta_range_deg[1]))
    for k in np.unique(kappa[kappa >= 2]):
        k = int(k)
        group = np.flatnonzero(kappa == k)
        per_batch = max(1, tol.pair_elements_per_batch // (k * k))
        for s in range(0, len(group), per_batch):
            faces = group[s : s + per_batch]
            views = vis.indices[vis.indptr[faces][:, None] + np.arange(k)[None, :]]
            ray = centers[faces][:, None, :] - positions[views]  # (nf, k, 3), s -> C(f)
            length = np.linalg.norm(ray, axis=2)
            unit = ray / length[..., None]
            cos = np.einsum("fik,fjk->fij", unit, unit)
            cos[:, np.tril(np.ones((k, k), dtype=bool))] = np.inf
            in_range[faces] = ((cos <= cos_lo) & (cos >= cos_hi)).any(axis=(1, 2))
            best = np.argmin(cos.reshape(len(faces), -1), axis=1)
            i, j = best // k, best % k
            rows = np.arange(len(faces))
            ui, uj = unit[rows, i], unit[rows, j]
            sin_t = np.linalg.norm(np.cross(ui, uj), axis=1)
            angle = np.arctan2(sin_t, np.einsum("ij,ij->i", ui, uj))
            theta[faces] = np.degrees(angle)
            qual[faces] = np.sin(angle) / (length[rows, i] * length[rows, j])
            pair[faces, 0] = views[rows, i]
            pair[faces, 1] = views[rows, j]
    return FaceQuality(
        kappa=kappa, theta_deg=theta, quality=qual, best_pair=pair, pair_in_range=in_range
    )


def quality_report(
    fq: FaceQuality,
    face_areas: ArrayLike,
    t: int,
    q_star: float,
    theta_min_deg: float,
    theta_max_deg: float,
) -> dict[str, float | int]:
    """Area-weighted coverage and quality shares.

    Returns
    -------
    dict
        "share_seen" (kappa >= 1), "share_kappa_ge_t", "share_theta_in_range"
        (theta_min <= Theta <= theta_max), "share_q_ge_qstar", "share_all" (the last three
        together), "share_pair_in_range" (some pair of views inside the range),
        "share_reconstructable" (|kappa| >= t, a pair in range and Q >= Q*: what matching
        and triangulation need), each a share of the total area in [0, 1]; "faces",
        "area_m2"; area-weighted medians "kappa_median", "q_median", "theta_median_deg";
        and the thresholds used ("t", "q_star", "theta_min_deg", "theta_max_deg"). Plain
        JSON-able numbers.
    """
    area = np.asarray(face_areas, dtype=np.float64)
    total = float(area.sum())
    kappa_ok = fq.kappa >= t
    theta_ok = (fq.theta_deg >= theta_min_deg) & (fq.theta_deg <= theta_max_deg)
    q_ok = fq.quality >= q_star

    def share(mask: NDArray[np.bool_]) -> float:
        return float(area[mask].sum() / total) if total > 0 else 0.0

    return {
        "share_seen": share(fq.kappa >= 1),
        "share_kappa_ge_t": share(kappa_ok),
        "share_theta_in_range": share(theta_ok),
        "share_q_ge_qstar": share(q_ok),
        "share_all": share(kappa_ok & theta_ok & q_ok),
        "share_pair_in_range": share(fq.pair_in_range),
        "share_reconstructable": share(kappa_ok & fq.pair_in_range & q_ok),
        "faces": len(area),
        "area_m2": total,
        "kappa_median": _weighted_median(fq.kappa.astype(np.float64), area),
        "q_median": _weighted_median(fq.quality, area),
        "theta_median_deg": _weighted_median(fq.theta_deg, area),
        "t": int(t),
        "q_star": float(q_star),
        "theta_min_deg": float(theta_min_deg),
        "theta_max_deg": float(theta_max_deg),
    }


def _weighted_median(values: FloatArray, weights: FloatArray) -> float:
    """The smallest value at which the cumulative weight reaches half the total."""
    if len(values) == 0 or weights.sum() <= 0:
        return 0.0
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    k = int(np.searchsorted(cum, cum[-1] / 2.0))
    return float(values[order][min(k, len(values) - 1)])
