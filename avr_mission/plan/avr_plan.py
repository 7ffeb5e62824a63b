"""Ours: the ``plan`` stage as the paper's pipeline, on a loaded proxy.

Reads as the paper: clusters, adaptive viewing rectangles, viewing grids, safety, budget,
quality, repair, bridges, tour, re-routing. Each step is a call into its own module; what
ours shares with the baselines is :mod:`method_base`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission import config as cfgmod
from avr_mission.config import Config
from avr_mission.errors import PlanError
from avr_mission.model import Rectangle, View
from avr_mission.plan import bridges, budget, grid, reach, repair, routing, viewgraph
from avr_mission.plan.method_base import (
    PlanResult,
    Site,
    StageTimer,
    build_rectangles,
    drop_blind_views,
    evaluate_quality,
    fit_gimbal,
    path_and_open_report,
    prepare_site,
    site_plan,
    tour_and_route,
)
from avr_mission.plan.params import resolved_params

log = logging.getLogger(__name__)

BUDGET_FIT_SLACK = 0.25
"""``planning.fit_distance_to_budget``: d is raised where the safe grid views outnumber B by
more than this share. Under it, thinning to B drops overlapping views and leaves the plan
whole (the benchmark's gas station at d = 10 m: 161 views for B = 150, 150 of 151 photos in
one model); far over it, what is left is islands (the village: 356 for 150, three models of
109 photos; the bridge: 295 for 150)."""
MAX_FIT_PASSES = 3
"""At most this many plans from a raised d (the count does not fall exactly as 1 / d^2:
altitude limits, clearance and what a view sees change with d)."""


@dataclass
class SafeGrid:
    """The viewing grids of a proxy at the config's d, the unsafe and blind views dropped."""

    site: Site
    rects: list[Rectangle]
    labels: NDArray[np.int64]
    clusters: int
    views: list[View]
    dropped: list[dict[str, Any]]
    n_grid: int


def safe_grid(
    proxy: trimesh.Trimesh,
    cfg: Config,
    mesh_info: dict[str, Any] | None = None,
    timer: StageTimer | None = None,
) -> SafeGrid:
    """Clusters, rectangles and viewing grids at d, then the views that are safe and see a
    face from the band (the views the budget is weighed against)."""
    timer = timer or StageTimer()
    p = resolved_params(cfg)
    d, eps_d, r = p["d_m"], p["eps_d_m"], p["r_m"]
    site = prepare_site(proxy, cfg, timer, name=str((mesh_info or {}).get("path", "proxy")))
    index = site.index
    rects, labels, k = build_rectangles(index, cfg, timer)
    with timer.stage("grids"):
        views = grid.build_views(
            rects,
            labels,
            index.face_centers,
            index.face_normals,
            index.face_areas,
            cfg.camera,
            d,
            eps_d,
            r,
            along_m=p["photo_spacing_m"],
        )
    n_grid = len(views)
    with timer.stage("safety"):
        views, dropped = routing.check_views(index, views, site.limits)
    if not views:
        reasons = sorted({x["reason"].split(" ")[0] for x in dropped})
        raise PlanError(
            f"no view can be placed safely ({n_grid} grid views, all dropped: "
            f"{', '.join(reasons) or 'none generated'}); check planning.clearance_m, "
            "the altitude limits and the geofence"
        )
    with timer.stage("useful"):
        views = [fit_gimbal(v, cfg) for v in views]
        views, blind = drop_blind_views(index, views, cfg)
        dropped += blind
    if not views:
        raise PlanError(
            f"none of the {n_grid} grid views sees a face of the proxy from the "
            f"distance band d +- eps_d = {d:.2f} +- {eps_d:.2f} m; check "
            "planning.distance_m against the size of the proxy"
        )
    return SafeGrid(site, rects, labels, k, views, dropped, n_grid)


def raised_distance(n_safe: int, cfg: Config, fit: dict[str, Any]) -> Config | None:
    """``planning.fit_distance_to_budget``: the config to plan again from where ``n_safe``
    safe grid views outnumber B by more than :data:`BUDGET_FIT_SLACK` (d times
    sqrt(n_safe / B), recorded in ``fit``'s passes); None where d stays."""
    pl = cfg.planning
    d = resolved_params(cfg)["d_m"]
    if not (
        pl.fit_distance_to_budget
        and n_safe > (1.0 + BUDGET_FIT_SLACK) * pl.view_budget
        and len(fit.get("passes", [])) < MAX_FIT_PASSES
    ):
        return None
    d_next = d * math.sqrt(n_safe / pl.view_budget)
    fit.setdefault("asked_d_m", d)
    fit.setdefault("passes", []).append({"d_m": round(d, 3), "safe_views": n_safe})
    log.info(
        "%d safe grid views at d = %.2f m for B = %d: planning again at d = %.2f m",
        n_safe,
        d,
        pl.view_budget,
        d_next,
    )
    return cfgmod.replace(cfg, "planning", distance_m=d_next, gsd_cm=None)


def fitted_config(
    proxy: trimesh.Trimesh, cfg: Config, timer: StageTimer | None = None
) -> tuple[Config, dict[str, Any] | None]:
    """The config ``plan`` would plan this proxy from: d raised as :func:`plan_views` raises
    it (``planning.fit_distance_to_budget``), and what the fit did (plan.json's
    ``quality.distance_fit``; None where d stays). ``next`` judges and plans a site's photos
    in the band the site was planned in."""
    fit: dict[str, Any] = {}
    while True:
        try:
            g = safe_grid(proxy, cfg, None, timer)
        except PlanError:  # no safe grid view: nothing outnumbers B, d stays
            n_safe = 0
            break
        n_safe = len(g.views)
        raised = raised_distance(n_safe, cfg, fit)
        if raised is None:
            break
        cfg, proxy = raised, g.site.proxy  # as plan_views passes its remeshed proxy on
    if not fit:
        return cfg, None
    d = resolved_params(cfg)["d_m"]
    fit["passes"].append({"d_m": round(d, 3), "safe_views": n_safe})
    return cfg, {"asked_d_m": fit["asked_d_m"], "d_m": d, "passes": fit["passes"]}


def plan_views(
    proxy: trimesh.Trimesh,
    cfg: Config,
    mesh_info: dict[str, Any] | None = None,
    timer: StageTimer | None = None,
    fit: dict[str, Any] | None = None,
) -> PlanResult:
    """Plan views and a safe tour on an already loaded proxy mesh.

    Parameters
    ----------
    proxy
        Proxy mesh in local ENU metres (z up), as returned by :func:`mesh.load_mesh`.
    cfg
        The validated mission config.
    mesh_info
        Facts about the mesh file recorded in plan.json (see :func:`mesh.mesh_facts`).
    fit
        What the earlier passes of ``planning.fit_distance_to_budget`` found (this pass
        plans from their raised d); None on the first.
    """
    timer = timer or StageTimer()
    mesh_info = dict(mesh_info or {})
    p = resolved_params(cfg)
    d, eps_d, r = p["d_m"], p["eps_d_m"], p["r_m"]
    pl = cfg.planning
    g = safe_grid(proxy, cfg, mesh_info, timer)
    site, rects, k, views, dropped = g.site, g.rects, g.clusters, g.views, g.dropped
    n_grid = g.n_grid
    proxy, index, limits = site.proxy, site.index, site.limits
    home = site.home_enu_m
    n_safe = len(views)
    fit = dict(fit or {})
    raised = raised_distance(n_safe, cfg, fit)
    if raised is not None:
        return plan_views(proxy, raised, mesh_info, timer, fit)
    budget_report: dict[str, Any] = {}
    if len(views) > pl.view_budget:
        with timer.stage("budget"):
            kept, budget_report = budget.thin_views(
                index,
                views,
                rects,
                cfg.camera,
                d,
                eps_d,
                r,
                pl.min_views_per_face,
                p["q_star"],
                pl.triangulation_min_deg,
                pl.triangulation_max_deg,
                pl.view_budget,
            )
            kept_ids = {v.id for v in kept}
            dropped += [
                {
                    "id": v.id,
                    "position_enu_m": list(v.position_enu_m),
                    "reason": f"view budget B = {pl.view_budget}",
                }
                for v in views
                if v.id not in kept_ids
            ]
            views = kept
    with timer.stage("quality"):
        fq, qreport = evaluate_quality(index, views, cfg)
    with timer.stage("repair"):
        open_mask = repair.open_faces(index, seed=pl.seed)
        search = repair.repair_views(
            index,
            views,
            fq,
            cfg.camera,
            d,
            eps_d,
            pl.min_views_per_face,
            p["q_star"],
            limits,
            open_mask,
            max_new=pl.view_budget - len(views),
            first_id=max(v.id for v in views) + 1 + len(dropped) + n_grid,
            first_rect_id=max(rc.id for rc in rects) + 1,
            seed=pl.seed,
            pitch_range_deg=(cfg.gimbal.pitch_min_deg, cfg.gimbal.pitch_max_deg),
            theta_range_deg=(pl.triangulation_min_deg, pl.triangulation_max_deg),
        )
        new_views = [fit_gimbal(v, cfg) for v in search.views]
        n_repair = len(new_views)
        if new_views:
            views, rects = views + new_views, rects + search.rects
            fq, qreport = evaluate_quality(index, views, cfg)
    bridge_report: dict[str, Any] = {}
    if cfg.matching.bridge:
        with timer.stage("bridges"):
            views, rects, bridge_report = bridges.apply_bridges(
                index, views, rects, dropped, cfg, limits, pl.view_budget, in_band=True
            )
            views = [fit_gimbal(v, cfg) for v in views]
            if bridge_report["bridges"]:
                fq, qreport = evaluate_quality(index, views, cfg)
    with timer.stage("view graph"):
        graph = viewgraph.build_for_views(index, views, cfg)
    order, report, waypoints = tour_and_route(
        index, views, rects, cfg, limits, timer, links=graph.links
    )
    qreport["view_graph"] = graph.report([v.id for v in views], order)
    if fit:
        fit["passes"].append({"d_m": round(d, 3), "safe_views": n_safe})
        qreport["distance_fit"] = {"asked_d_m": fit["asked_d_m"], "d_m": d, "passes": fit["passes"]}
    qreport["bridges"] = bridge_report
    by_id = {v.id: v for v in views}
    qreport |= path_and_open_report(index, fq, waypoints, n_grid, n_repair, open_mask)
    home3 = (float(home[0]), float(home[1]), float(home[2]))
    qreport["reach"] = reach.reach_report(
        index, fq, open_mask, search, views, waypoints, home3, cfg, p["q_star"]
    )
    plan = site_plan(
        site,
        cfg,
        rects,
        [by_id[i] for i in order],
        waypoints,
        report,
        qreport,
        dropped,
        mesh_info,
        timer,
        clusters_used=k,
    )
    return PlanResult(
        plan=plan, proxy=proxy, index=index, face_quality=fq, budget_report=budget_report
    )
