"""Greedy View Selection (GVS), as the paper defines it ("Comparison Methods").

Candidates are views on our adaptive viewing rectangles (:func:`method_base.build_rectangles`,
:func:`grid.build_views`) at :data:`CANDIDATE_SPACING_M` along and across each rectangle
(coarser where the rectangles would give more than :data:`MAX_CANDIDATES`), kept only when
safe and seeing a face, as ours. From a random candidate (``planning.seed``) the next view is
the one, among the unselected candidates within :data:`NEIGHBOUR_RADIUS_M` of the current view,
with the largest marginal gain

    Gain(s, C) = sum of Q(f) over the faces f that s newly covers,

where a face is covered once its quality Q(f) (the paper's model, :mod:`avr_mission.quality`,
for the views C + s) reaches Q*; ties (a zero gain, e.g. before a face has two views) go to
the candidate that sees most faces not yet covered, then to the nearest. When no unselected
candidate lies within 1 m the radius doubles until one does (counted in plan.json as
``radius_expansions``). Selection stops at the target count (without one, at
``planning.view_budget``) or when every candidate is selected.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from avr_mission import quality
from avr_mission.config import Config
from avr_mission.errors import PlanError
from avr_mission.plan import grid, routing
from avr_mission.plan.method_base import (
    Candidate,
    Site,
    StageTimer,
    build_rectangles,
    drop_blind_views,
    fit_gimbal,
)
from avr_mission.plan.params import resolved_params

log = logging.getLogger(__name__)

NEIGHBOUR_RADIUS_M = 1.0
"""The paper's neighbourhood: the next view lies within this distance of the current one."""
CANDIDATE_SPACING_M = 1.0
"""Spacing of the candidate views on each rectangle, metres (the neighbourhood's scale)."""
MAX_CANDIDATES = 4000
"""Most candidate views; the spacing grows beyond CANDIDATE_SPACING_M to stay near it."""


def gvs(site: Site, cfg: Config, target: int | None, timer: StageTimer) -> Candidate:
    """Greedy view selection on our rectangles (see the module docstring)."""
    p = resolved_params(cfg)
    d, eps_d = p["d_m"], p["eps_d_m"]
    rects, labels, k = build_rectangles(site.index, cfg, timer)
    area = sum(rc.area_m2 for rc in rects)
    spacing = max(CANDIDATE_SPACING_M, math.sqrt(area / MAX_CANDIDATES))
    idx = site.index
    with timer.stage("gvs candidates"):
        cands = grid.build_views(
            rects,
            labels,
            idx.face_centers,
            idx.face_normals,
            idx.face_areas,
            cfg.camera,
            d,
            eps_d,
            spacing,
            along_m=spacing,
        )
        cands, _ = routing.check_views(idx, cands, site.limits)
        cands = [fit_gimbal(v, cfg) for v in cands]
        if cands:
            cands, _ = drop_blind_views(idx, cands, cfg)
    if not cands:
        raise PlanError("--method gvs: no candidate view on the rectangles is safe and sees a face")
    pos = np.array([v.position_enu_m for v in cands], dtype=np.float64)
    look = np.array([v.look_enu for v in cands], dtype=np.float64)
    want = min(target if target is not None else cfg.planning.view_budget, len(cands))
    with timer.stage("gvs visibility"):
        vis = sp.csr_matrix(quality.visibility(idx, pos, look, cfg.camera, d, eps_d), dtype=np.int8)
    with timer.stage("gvs selection"):
        chosen, expansions = select(
            vis, idx.face_centers, pos, p["q_star"], want, cfg, cfg.planning.seed
        )
    views = [cands[i] for i in chosen]
    info: dict[str, Any] = {
        "candidates": len(cands),
        "candidate_spacing_m": spacing,
        "neighbour_radius_m": NEIGHBOUR_RADIUS_M,
        "radius_expansions": expansions,
        "start_view_seed": cfg.planning.seed,
        "clusters_used": k,
    }
    why_not = ""
    if target is not None and len(views) < target:
        why_not = f"only {len(cands)} safe candidate views on the rectangles, fewer than {target}"
    log.info("gvs: %d of %d candidates, %d radius expansions", len(views), len(cands), expansions)
    return Candidate("gvs", views, "rects", info, rects=rects, why_not=why_not)


def select(
    vis: sp.csr_matrix,
    centers: np.ndarray,
    pos: np.ndarray,
    q_star: float,
    want: int,
    cfg: Config,
    seed: int,
) -> tuple[list[int], int]:
    """The greedy walk: candidate indices in selection order and the radius expansions.

    Parameters
    ----------
    vis : (F, m) int8 CSR, Vis(f, s) of every face and candidate
    centers : (F, 3) float, face centres
    pos : (m, 3) float, candidate positions
    """
    theta = (cfg.planning.triangulation_min_deg, cfg.planning.triangulation_max_deg)
    m = vis.shape[1]
    csc = vis.tocsc()
    tree = cKDTree(pos)
    span = float(np.linalg.norm(pos.max(axis=0) - pos.min(axis=0))) + NEIGHBOUR_RADIUS_M
    selected = np.zeros(m, dtype=bool)
    covered = np.zeros(vis.shape[0], dtype=bool)
    cur = int(np.random.default_rng(seed).integers(m))
    order, expansions = [cur], 0
    selected[cur] = True

    def faces_of(j: int) -> np.ndarray:
        return csc.indices[csc.indptr[j] : csc.indptr[j + 1]]

    def quality_with(j: int) -> tuple[np.ndarray, np.ndarray]:
        """Q of the faces j sees, for the selected views plus j."""
        f = faces_of(j)
        rows = vis[f].tocsr()
        keep = selected[rows.indices] | (rows.indices == j)
        rows.data = rows.data * keep
        rows.eliminate_zeros()
        fq = quality.quality_of_faces(rows, centers[f], pos, theta_range_deg=theta)
        return f, fq.quality

    f0, q0 = quality_with(cur)
    covered[f0[q0 >= q_star]] = True
    while len(order) < want:
        radius = NEIGHBOUR_RADIUS_M
        while True:
            near = [j for j in tree.query_ball_point(pos[cur], radius + 1e-9) if not selected[j]]
            if near or radius > span:
                break
            radius *= 2.0
        if not near:
            break
        if radius > NEIGHBOUR_RADIUS_M:
            expansions += 1
        near.sort(key=lambda j: float(np.linalg.norm(pos[j] - pos[cur])))
        best, best_key = near[0], (-1.0, -1)
        for j in near:
            f, q = quality_with(j)
            new = ~covered[f] & (q >= q_star)
            key = (float(q[new].sum()), int((~covered[f]).sum()))
            if key > best_key:
                best, best_key = j, key
        f, q = quality_with(best)
        selected[best] = True
        covered[f[q >= q_star]] = True
        order.append(best)
        cur = best
    return order, expansions
