"""The view budget B: thin a grid with more than B views, coarse to fine.

As in Peng & Isler's coarse-to-fine selection: first a coarse sub-grid of every rectangle's
viewing grid (every other grid point along both axes, or every 4th, 8th, ... when even that is
more than B), then views are added back one at a time, each time the one that most helps the
faces whose quality is lowest (|kappa| < t or Q < Q*), until there are B views.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from avr_mission.config import CameraConfig
from avr_mission.errors import PlanError
from avr_mission.model import Rectangle, View
from avr_mission.quality import face_quality, quality_of_faces, quality_report, visibility
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SETTLED_WEIGHT = 1e-3
"""Weight of faces that already meet |kappa| >= t and Q >= Q* (scaled by 1 / (1 + kappa)):
small, so views are added for them only once no view helps a low-quality face."""

QUALITY_KEYS = (
    "share_seen",
    "share_kappa_ge_t",
    "share_theta_in_range",
    "share_q_ge_qstar",
    "share_all",
)


def grid_coordinates(views: list[View], rects: list[Rectangle], r: float) -> IntArray:
    """(n, 2) int grid coordinates of each view on its rectangle.

    A view position is projected onto its rectangle's ``axis_u`` / ``axis_v`` and divided by
    the grid resolution ``r``; coordinates start at 0 per rectangle. A view whose rectangle is
    not in ``rects`` gets (0, 0).
    """
    by_id = {rect.id: rect for rect in rects}
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64).reshape(-1, 3)
    rect_ids = np.array([v.rect_id for v in views], dtype=np.int64)
    uv = np.zeros((len(views), 2))
    for rid in np.unique(rect_ids):
        sel = np.flatnonzero(rect_ids == rid)
        rect = by_id.get(int(rid))
        if rect is None:
            log.warning(
                "views %s refer to rectangle %d, which is not in the plan", sel[:5].tolist(), rid
            )
            continue
        rel = pos[sel] - np.asarray(rect.center_enu_m)
        uv[sel] = np.column_stack([rel @ np.asarray(rect.axis_u), rel @ np.asarray(rect.axis_v)])
        uv[sel] -= uv[sel].min(axis=0)
    return np.rint(uv / r).astype(np.int64)


def coarse_subgrid(coords: IntArray, budget: int) -> tuple[IntArray, int]:
    """Indices of the finest coarse sub-grid (stride 2, 4, 8, ...) with at most ``budget`` views.

    Returns the indices and the stride; an empty selection (stride 0) when even one view per
    rectangle is more than the budget.
    """
    stride = 2
    max_coord = int(coords.max()) if len(coords) else 0
    while True:
        sel = np.flatnonzero((coords % stride == 0).all(axis=1))
        if len(sel) <= budget:
            return sel, stride
        if stride > max_coord:
            return np.zeros(0, dtype=np.int64), 0
        stride *= 2


def thin_views(
    index: SceneIndex,
    views: list[View],
    rects: list[Rectangle],
    camera: CameraConfig,
    d: float,
    eps_d: float,
    r: float,
    t: int,
    q_star: float,
    theta_min_deg: float,
    theta_max_deg: float,
    budget: int,
) -> tuple[list[View], dict[str, Any]]:
    """At most ``budget`` views, chosen coarse to fine, and what thinning cost in quality.

    Parameters
    ----------
    index
        The proxy's :class:`SceneIndex`.
    views
        The (safe) grid views.
    rects
        The rectangles the views' ``rect_id`` refer to.
    camera, d, eps_d
        Camera and distance band of the visibility model.
    r
        Grid resolution in metres.
    t, q_star, theta_min_deg, theta_max_deg
        Quality thresholds: views per face, Q*, triangulation angle range.
    budget
        B, the largest number of views kept.

    Returns
    -------
    kept : list[View]
        The views kept, in input order.
    report : dict
        "thinned", "budget", "views_before", "views_after", "coarse_stride", "coarse_views",
        "added_views", "quality_before", "quality_after" (:func:`quality_report` dicts, None
        when nothing was thinned) and "cost" (share before minus share after, per share).

    Raises
    ------
    PlanError
        When the budget is smaller than t (no face could ever be covered) or the views kept
        cover no face with t views.
    """
    n = len(views)
    if budget < t:
        raise PlanError(
            f"planning.view_budget = {budget} is smaller than "
            f"planning.min_views_per_face = {t}: no face can be covered; raise "
            f"view_budget (the viewing grid has {n} views)"
        )
    report: dict[str, Any] = {
        "thinned": False,
        "budget": budget,
        "views_before": n,
        "views_after": n,
        "coarse_stride": 1,
        "coarse_views": n,
        "added_views": 0,
        "quality_before": None,
        "quality_after": None,
        "cost": {k: 0.0 for k in QUALITY_KEYS},
    }
    if n <= budget:
        return list(views), report
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64)
    look = np.array([v.look_enu for v in views], dtype=np.float64)
    vis = visibility(index, pos, look, camera, d, eps_d).tocsr()
    areas = index.face_areas
    before = quality_report(
        face_quality(vis, index, pos), areas, t, q_star, theta_min_deg, theta_max_deg
    )
    coarse, stride = coarse_subgrid(grid_coordinates(views, rects, r), budget)
    selected = np.zeros(n, dtype=bool)
    selected[coarse] = True
    _add_views(vis, index, pos, selected, budget, t, q_star)
    kept_idx = np.flatnonzero(selected)
    after = quality_report(
        face_quality(vis[:, kept_idx], index, pos[kept_idx]),
        areas,
        t,
        q_star,
        theta_min_deg,
        theta_max_deg,
    )
    if after["share_kappa_ge_t"] <= 0.0:
        raise PlanError(
            f"planning.view_budget = {budget} keeps {len(kept_idx)} of {n} views and "
            f"then no face is seen by t = {t} views; raise view_budget (towards "
            f"{n}) or lower planning.min_views_per_face"
        )
    report.update(
        {
            "thinned": True,
            "views_after": len(kept_idx),
            "coarse_stride": stride,
            "coarse_views": len(coarse),
            "added_views": len(kept_idx) - len(coarse),
            "quality_before": before,
            "quality_after": after,
            "cost": {k: float(before[k] - after[k]) for k in QUALITY_KEYS},
        }
    )
    log.info(
        "thinned %d views to %d (coarse stride %d: %d, added %d); share_all %.3f -> %.3f",
        n,
        len(kept_idx),
        stride,
        len(coarse),
        len(kept_idx) - len(coarse),
        before["share_all"],
        after["share_all"],
    )
    return [views[i] for i in kept_idx], report


def _face_weights(
    kappa: IntArray, quality: FloatArray, areas: FloatArray, t: int, q_star: float
) -> FloatArray:
    """How much one more view of each face is worth: low-quality faces first.

    area * ([kappa < t] / t + max(0, 1 - Q / Q*)) + a settled term for the other faces.
    """
    short = (kappa < t) / t
    q_gap = np.clip(1.0 - quality / q_star, 0.0, 1.0)
    return areas * (short + q_gap + SETTLED_WEIGHT / (1.0 + kappa))


def _add_views(
    vis: sp.csr_matrix,
    index: SceneIndex,
    pos: FloatArray,
    selected: NDArray[np.bool_],
    budget: int,
    t: int,
    q_star: float,
) -> None:
    """Greedily add views to ``selected`` (in place) until ``budget`` views are selected."""
    areas = index.face_areas
    centers = index.face_centers
    cols = vis.tocsc()
    sel_idx = np.flatnonzero(selected)
    fq = face_quality(vis[:, sel_idx], index, pos[sel_idx])
    kappa, quality = fq.kappa.copy(), fq.quality.copy()
    weight = _face_weights(kappa, quality, areas, t, q_star)
    gains = np.asarray(vis.T @ weight).ravel()
    while selected.sum() < budget:
        gains[selected] = -np.inf
        j = int(np.argmax(gains))
        if not gains[j] > 0:
            break  # no view left that sees any face
        selected[j] = True
        faces = cols.indices[cols.indptr[j] : cols.indptr[j + 1]]
        sel_idx = np.flatnonzero(selected)
        sub = quality_of_faces(vis[faces][:, sel_idx], centers[faces], pos[sel_idx])
        kappa[faces], quality[faces] = sub.kappa, sub.quality
        new_w = _face_weights(kappa[faces], quality[faces], areas[faces], t, q_star)
        delta = new_w - weight[faces]
        weight[faces] = new_w
        gains += np.asarray(vis[faces].T @ delta).ravel()
